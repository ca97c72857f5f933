//! Training a run: the request, the classical bases `--method auto` trains on top of, the
//! loop started or resumed, and the run folder written.

use std::path::Path;

use super::PipelineError;
use super::bases::{masks, residual_bases, residualized};
use super::lines::{TrainRequest, line_name, load_pair, referenced_rows};
use super::model::eta_of;
use super::model::prepare_pair;
use super::residuals::residual_stats;
use super::values::{CandidateInputs, candidate_values, linear_sensitivity, select_shipped};
use crate::classical::ResidualBases;
use crate::data::{self, NormStats};
use crate::outputs::OutputFolder;
use crate::run::{DataRef, RUN_FORMAT_VERSION, RunDir, RunError, RunInfo, write_json};
use crate::train::{Progress, TrainData, train};

/// What `check` would flag in a line (stuck channels, outliers, references in one regime),
/// for the run's warnings: training goes on, but the run says so.
fn data_warnings(role: &str, series: &data::Series) -> Vec<String> {
    let columns = data::profile::profile(series);
    columns
        .iter()
        .filter_map(data::profile::ColumnProfile::warning)
        .chain(
            data::profile::references_in_one_stratum(series)
                .map(|s| format!("every reference is in the stratum \"{s}\"")),
        )
        .map(|w| format!("{role}: {w}"))
        .collect()
}

/// The lines a run trains on, read and prepared once.
struct RunData {
    source: data::Series,
    target: data::Series,
    norm: NormStats,
    strata: Vec<String>,
    /// Label masks of the target's training and validation parts.
    labels: (Vec<bool>, Vec<bool>),
}

/// Starts a new run (refusing an existing one) or, with `resume`, continues `out`.
///
/// `pretrain_cache` is a folder of phase-1 models shared between runs (see
/// [`crate::train::pretrain_key`]); None trains phase 1 in the run itself.
pub fn run_training(
    request: Option<&TrainRequest>,
    resume: Option<&Path>,
    pretrain_cache: Option<&Path>,
    progress: &dyn Progress,
) -> Result<RunInfo, PipelineError> {
    // A new run reads its data once here; a resumed one below.
    let (dir, info, loaded) = match (request, resume) {
        (_, Some(run)) => {
            let (dir, info) = resumed(run)?;
            (dir, info, None)
        }
        (Some(req), None) => {
            let (dir, info, data) = started(req)?;
            (dir, info, Some(data))
        }
        (None, None) => return Err(PipelineError::NothingToTrain),
    };
    if info.finished {
        return Ok(info);
    }
    let data = match loaded {
        Some(l) => l,
        None => {
            let (source, target, strata) =
                load_pair(&info.source, &info.more_sources, &info.target)?;
            let labels = masks(&target, &info.settings)?;
            RunData {
                source,
                target,
                norm: dir.load_norm()?,
                strata,
                labels,
            }
        }
    };
    finish(&dir, info, &data, pretrain_cache, progress)
}

/// A run to resume: refused when its inputs changed since it started.
fn resumed(run: &Path) -> Result<(RunDir, RunInfo), PipelineError> {
    let dir = RunDir(run.to_path_buf());
    let info = dir.load_info()?;
    if !info.finished
        && let Some(inputs) = &info.inputs
        && let Some(path) = inputs.changed().map_err(RunError::from)?
    {
        return Err(RunError::InputChanged { path }.into());
    }
    Ok((dir, info))
}

/// The request's lines as the run records them (absolute paths, the schema).
fn data_refs(req: &TrainRequest) -> (DataRef, DataRef, Vec<DataRef>) {
    let absolute = |p: &Path| std::fs::canonicalize(p).unwrap_or_else(|_| p.to_path_buf());
    let data_ref = |p: &Path| DataRef {
        name: line_name(p),
        path: absolute(p),
        schema: req.schema.clone(),
    };
    let more = req.more_sources.iter().map(|p| data_ref(p)).collect();
    (data_ref(&req.source), data_ref(&req.target), more)
}

/// The normalisation, fitted on the source's training part (of its residual from the
/// classical base when the network learns on top of one).
fn fitted_norm(s: &data::Series, residual: Option<&ResidualBases>) -> NormStats {
    let fit = match residual {
        Some(b) => residualized(s, &b.source),
        None => s.clone(),
    };
    NormStats::fit(
        &fit,
        data::Split::chronological(s.len(), &data::SplitFractions::default()).train,
    )
}

/// A replaced run starts clean: its checkpoint and log are the old run's.
fn clear_replaced(req: &TrainRequest, dir: &RunDir) -> Result<(), PipelineError> {
    crate::train::checkpoint::Checkpoint::of(&req.out)
        .remove()
        .map_err(RunError::from)?;
    if dir.log().exists() {
        std::fs::remove_file(dir.log())
            .map_err(crate::files::FileError::io(dir.log()))
            .map_err(RunError::from)?;
    }
    Ok(())
}

/// A new run: its folder claimed, its lines read, its normalisation and `run.json` written.
fn started(req: &TrainRequest) -> Result<(RunDir, RunInfo, RunData), PipelineError> {
    let dir = RunDir(req.out.clone());
    if dir.info().exists() && !req.force {
        return Err(PipelineError::RunExists(req.out.clone()));
    }
    // The folder must be new or empty, or (--force) hold only what a train wrote: refused
    // before any data is read; created when the first file is listed.
    let mut folder = OutputFolder::claim(&req.out, "train", req.force).map_err(RunError::from)?;
    let (source, target, more_sources) = data_refs(req);
    let (s, t, strata) = load_pair(&source, &more_sources, &target)?;
    let labels = masks(&t, &req.settings)?;
    let referenced = referenced_rows(&t).1;
    let residual = (req.settings.method == crate::train::Method::Auto)
        .then(|| residual_bases(&s, &t, &labels.0))
        .flatten();
    let mut settings = req.settings.clone();
    let norm = fitted_norm(&s, residual.as_ref());
    if let Some(b) = &residual {
        // The network learns y - c(x): its own slope may fall as far as -c'(x) before the
        // shipped value stops rising with the reading.
        settings.mono_floor = linear_sensitivity(&b.target, &norm) as f32;
    }
    let model = req
        .settings
        .model_config(s.channels(), s.dt_s)
        .with_backbone(req.settings.method.recipe().backbone);
    folder.files(&RunDir::FILES).map_err(RunError::from)?;
    clear_replaced(req, &dir)?;
    write_json(&dir.norm(), &norm)?;
    let info = RunInfo {
        format_version: RUN_FORMAT_VERSION,
        settings,
        model,
        source,
        target,
        strata: strata.clone(),
        labels: [
            labels.0.iter().filter(|&&l| l).count(),
            labels.1.iter().filter(|&&l| l).count(),
        ],
        lambdas: None,
        finished: false,
        initial_scores: Vec::new(),
        stage_scores: Vec::new(),
        correction: None,
        cross_fitted: Vec::new(),
        referenced,
        preset_reason: req.preset_reason.clone(),
        selection: None,
        warnings: crate::run::few_reference_warnings(referenced)
            .into_iter()
            .chain(crate::run::label_budget_warning(
                req.settings.labels,
                labels.0.iter().filter(|&&l| l).count(),
                referenced[0],
            ))
            .chain(data_warnings("source", &s))
            .chain(data_warnings("target", &t))
            .collect(),
        residual,
        more_sources,
        inputs: None,
    };
    let info = RunInfo {
        inputs: Some(crate::run::Inputs::of(&info).map_err(RunError::from)?),
        ..info
    };
    write_json(&dir.info(), &info)?;
    let data = RunData {
        source: s,
        target: t,
        norm,
        strata,
        labels,
    };
    Ok((dir, info, data))
}

/// Trains the run on `data` to the end, selects what it ships and marks it finished.
fn finish(
    dir: &RunDir,
    mut info: RunInfo,
    data: &RunData,
    pretrain_cache: Option<&Path>,
    progress: &dyn Progress,
) -> Result<RunInfo, PipelineError> {
    let (s, t, norm) = (&data.source, &data.target, &data.norm);
    let (train_labels, val_labels) = &data.labels;
    let (source, target) = prepare_pair(&info, s, t, norm, &data.strata);
    let train_data = TrainData {
        source: &source,
        target: &target,
        train_labels,
        val_labels,
        pretrain_cache,
    };
    let trained = train(&info.settings, &info.model, &train_data, &dir.0, progress)?;
    crate::train::checkpoint::save_record(
        burn::module::Module::into_record(trained.model.clone()),
        &dir.model(),
    )
    .map_err(RunError::from)?;
    let plain = info.settings.backend.device();
    write_json(&dir.eta(), &eta_of(&trained.model))?;
    write_json(
        &dir.residuals(),
        &residual_stats(&trained.model, &target, &data.strata, &plain),
    )?;
    info.lambdas = trained.lambdas;
    info.initial_scores = trained.initial_scores;
    info.stage_scores = trained.stage_scores;
    info.correction = trained.correction;
    info.cross_fitted = trained.cross_fitted;
    let candidates = candidate_values(&CandidateInputs {
        info: &info,
        model: &trained.model,
        lines: (s, t),
        prep: &target,
        norm,
        train_labels,
        device: &plain,
    });
    let selection = select_shipped(&info, t, &candidates);
    info.selection = Some(selection);
    info.finished = true;
    write_json(&dir.info(), &info)?;
    // The checkpoint's own files only: anything else in that folder stays.
    crate::train::checkpoint::Checkpoint::of(&dir.0)
        .remove()
        .map_err(RunError::from)?;
    Ok(info)
}
