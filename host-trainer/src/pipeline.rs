//! The `train` and `evaluate` commands as library functions: resolve the data, build label
//! masks, train (or resume), write the run folder, score the target's test part.
//!
//! The CLI, the `demo` and the integration tests all go through here.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::data::{self, DataError, NormStats, Schema, Series};
use crate::metrics::{self, Report};
use crate::model::PiLongNet;
use crate::run::{
    DataRef, Eta, RUN_FORMAT_VERSION, RunDir, RunError, RunInfo, read_json, write_json,
};
use crate::select::{self, Interval, Scored, Selection, Shipped};
use crate::train::batch::Prepared;
use crate::train::predict::{Predictions, predict};
use crate::train::{
    Progress, SOURCE_DEVICE, TARGET_DEVICE, TrainData, TrainError, TrainSettings, train,
};

/// Everything that can stop `train` or `evaluate`.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    /// Bad input data.
    #[error(transparent)]
    Data(#[from] DataError),
    /// A run folder problem.
    #[error(transparent)]
    Run(#[from] RunError),
    /// Training stopped.
    #[error(transparent)]
    Train(#[from] TrainError),
    /// A line name that is neither in `--data DIR` nor a file.
    #[error("unknown line \"{name}\": {reason}")]
    UnknownLine {
        /// What was given.
        name: String,
        /// Why it does not resolve.
        reason: String,
    },
    /// Source and target do not have the same input channels.
    #[error(
        "source {source_path} has input channels [{source_channels}] but target {target_path} has [{target_channels}]: they must match (check the schema)"
    )]
    ChannelMismatch {
        /// Source file.
        source_path: PathBuf,
        /// Source channels.
        source_channels: String,
        /// Target file.
        target_path: PathBuf,
        /// Target channels.
        target_channels: String,
    },
    /// Source and target sampling intervals differ.
    #[error(
        "source samples every {source_dt} s but target every {target_dt} s: resample one of them"
    )]
    SamplingMismatch {
        /// Source dt.
        source_dt: f64,
        /// Target dt.
        target_dt: f64,
    },
    /// Neither a new run nor one to resume was given.
    #[error("nothing to train: give --source, --target and --out, or --resume RUN")]
    NothingToTrain,
    /// `--out` already holds a run.
    #[error("{0} already holds a run: continue it with --resume {0}, or choose another --out")]
    RunExists(PathBuf),
}

/// Resolves a line given as a name inside `data_dir` or as a path to a CSV.
pub fn resolve_line(data_dir: Option<&Path>, line: &str) -> Result<PathBuf, PipelineError> {
    if let Some(dir) = data_dir {
        let candidate = dir.join(format!("{line}.csv"));
        if candidate.is_file() {
            return Ok(candidate);
        }
    }
    let path = PathBuf::from(line);
    if path.is_file() {
        return Ok(path);
    }
    let reason = match data_dir {
        Some(dir) => {
            let mut present: Vec<String> = std::fs::read_dir(dir)
                .map(|rd| {
                    rd.filter_map(|e| e.ok())
                        .filter_map(|e| e.file_name().into_string().ok())
                        .filter_map(|n| n.strip_suffix(".csv").map(str::to_string))
                        .collect()
                })
                .unwrap_or_default();
            present.sort();
            format!(
                "no {}/{line}.csv and no such file (lines in {}: {})",
                dir.display(),
                dir.display(),
                if present.is_empty() {
                    "none".to_string()
                } else {
                    present.join(", ")
                }
            )
        }
        None => "no such file (give --data DIR to name lines of a simulated benchmark)".to_string(),
    };
    Err(PipelineError::UnknownLine {
        name: line.to_string(),
        reason,
    })
}

/// What `train` needs to start a run.
#[derive(Clone, Debug)]
pub struct TrainRequest {
    /// Source CSV.
    pub source: PathBuf,
    /// Target CSV.
    pub target: PathBuf,
    /// Schema of both files.
    pub schema: Schema,
    /// Settings.
    pub settings: TrainSettings,
    /// Run folder.
    pub out: PathBuf,
    /// Why `--preset auto` chose the preset, if it did.
    pub preset_reason: Option<String>,
    /// Further well-calibrated source units, merged with `source` into one domain.
    pub more_sources: Vec<PathBuf>,
}

/// Rows of each split part and how many carry a reference.
pub fn referenced_rows(series: &Series) -> ([usize; 3], [usize; 3]) {
    let split = data::Split::chronological(series.len(), &data::SplitFractions::default());
    let parts = [split.train, split.validation, split.test];
    (
        parts.clone().map(|p| p.len()),
        parts.map(|p| series.referenced_in(p).count()),
    )
}

/// What `--preset auto` sizes the model by, read from the files (every source unit), and
/// the channel count.
pub fn data_size(
    sources: &[PathBuf],
    target: &Path,
    schema: &Schema,
) -> Result<(crate::model::DataSize, usize), PipelineError> {
    let refs: Vec<DataRef> = sources
        .iter()
        .map(|p| DataRef {
            name: line_name(p),
            path: p.clone(),
            schema: schema.clone(),
        })
        .collect();
    let (first, more) = refs.split_first().ok_or(PipelineError::NothingToTrain)?;
    let s = read_sources(first, more)?;
    let t = data::read_series(target, schema)?;
    let (s_rows, s_ref) = referenced_rows(&s);
    let (t_rows, _) = referenced_rows(&t);
    Ok((
        crate::model::DataSize {
            dt_s: s.dt_s,
            source_train_rows: s_rows[0],
            target_train_rows: t_rows[0],
            source_referenced: s_ref[0],
        },
        s.channels(),
    ))
}

fn line_name(path: &Path) -> String {
    path.file_stem()
        .map_or("line".to_string(), |s| s.to_string_lossy().into_owned())
}

/// Refuses two lines with other channels or sampling intervals.
fn fit_together(s: &Series, t: &Series) -> Result<(), PipelineError> {
    if s.channel_names.len() != t.channel_names.len() {
        return Err(PipelineError::ChannelMismatch {
            source_path: s.source.clone(),
            source_channels: s.channel_names.join(", "),
            target_path: t.source.clone(),
            target_channels: t.channel_names.join(", "),
        });
    }
    if (s.dt_s - t.dt_s).abs() > 1e-6 * s.dt_s.max(1.0) {
        return Err(PipelineError::SamplingMismatch {
            source_dt: s.dt_s,
            target_dt: t.dt_s,
        });
    }
    Ok(())
}

/// Reads the source units (merged into one domain, see [`data::merge`]), each checked
/// against the first.
fn read_sources(first: &DataRef, more: &[DataRef]) -> Result<Series, PipelineError> {
    let mut units = vec![data::read_series(&first.path, &first.schema)?];
    for m in more {
        let u = data::read_series(&m.path, &m.schema)?;
        fit_together(&units[0], &u)?;
        units.push(u);
    }
    Ok(data::merge::merge_units(
        &units,
        &data::SplitFractions::default(),
    ))
}

/// Reads the source units and the target, checks they fit together and lists their strata.
fn load_pair(
    source: &DataRef,
    more_sources: &[DataRef],
    target: &DataRef,
) -> Result<(Series, Series, Vec<String>), PipelineError> {
    let s = read_sources(source, more_sources)?;
    let t = data::read_series(&target.path, &target.schema)?;
    fit_together(&s, &t)?;
    let mut strata = s.strata.names.clone();
    for name in &t.strata.names {
        if !strata.contains(name) {
            strata.push(name.clone());
        }
    }
    Ok((s, t, strata))
}

/// The classical corrections `--method auto` trains its network on top of: on the target
/// the one with the lowest RMSE on the referenced validation rows (fitted on the training
/// labels, before any network exists), on the source the source's own multi-linear fit.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ResidualBases {
    /// Subtracted from the source's references.
    pub source: crate::classical::Linear,
    /// Subtracted from the target's references; the shipped value adds it back.
    pub target: crate::classical::Linear,
}

/// Fits the classical corrections on the run's labels: the source's on its referenced
/// training rows, the target's on the labelled target rows.
fn classical_fits(s: &Series, t: &Series, train_labels: &[bool]) -> Vec<crate::classical::Linear> {
    let s_split = data::Split::chronological(s.len(), &data::SplitFractions::default());
    let source_rows: Vec<usize> = s.referenced_in(s_split.train).collect();
    let labels: Vec<usize> = (0..t.len())
        .filter(|&r| train_labels[r] && t.reference[r].is_some())
        .collect();
    crate::classical::fit_all(s, &source_rows, t, &labels)
}

fn residual_bases(s: &Series, t: &Series, train_labels: &[bool]) -> Option<ResidualBases> {
    let fits = classical_fits(s, t, train_labels);
    let split = data::Split::chronological(t.len(), &data::SplitFractions::default());
    let rows: Vec<usize> = t.referenced_in(split.validation).collect();
    let reference: Vec<f64> = rows
        .iter()
        .map(|&r| f64::from(t.reference[r].unwrap_or(0.0)))
        .collect();
    let values: Vec<Vec<f64>> = fits.iter().map(|f| f.predict_rows(t, &rows)).collect();
    let target = select::best_classical(&fits, &values, &reference)?.clone();
    let source = fits.into_iter().find(|f| f.name == "source_mlr")?;
    Some(ResidualBases { source, target })
}

/// `series` with every reference replaced by what `base` leaves over.
fn residualized(series: &Series, base: &crate::classical::Linear) -> Series {
    let mut out = series.clone();
    let values = base.predict(series, 0..series.len());
    for (r, c) in out.reference.iter_mut().zip(values) {
        if let Some(y) = r.as_mut() {
            *y = (f64::from(*y) - c) as f32;
        }
    }
    out
}

/// Source and target as the run's network learns them: the references themselves, or under
/// `auto` what the classical bases leave over.
fn training_pair(info: &RunInfo, s: &Series, t: &Series) -> (Series, Series) {
    match &info.residual {
        Some(b) => (residualized(s, &b.source), residualized(t, &b.target)),
        None => (s.clone(), t.clone()),
    }
}

/// Label masks of the target's training and validation parts.
fn masks(t: &Series, settings: &TrainSettings) -> Result<(Vec<bool>, Vec<bool>), PipelineError> {
    let split = data::Split::chronological(t.len(), &data::SplitFractions::default());
    let train = data::label_mask(
        t,
        split.train,
        settings.labels,
        settings.label_policy,
        settings.seed,
    )?;
    // Validation scores every reference its part holds, as test does.
    let val = data::label_mask(
        t,
        split.validation,
        data::LabelBudget::All,
        data::LabelPolicy::RandomStratified,
        settings.seed.wrapping_add(1),
    )?;
    Ok((train.labeled, val.labeled))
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
    let (dir, mut info, loaded) = match (request, resume) {
        (_, Some(run)) => {
            let dir = RunDir(run.to_path_buf());
            let info = dir.load_info()?;
            (dir, info, None)
        }
        (Some(req), None) => {
            let dir = RunDir(req.out.clone());
            if dir.info().exists() {
                return Err(PipelineError::RunExists(req.out.clone()));
            }
            let absolute = |p: &Path| std::fs::canonicalize(p).unwrap_or_else(|_| p.to_path_buf());
            let source = DataRef {
                name: line_name(&req.source),
                path: absolute(&req.source),
                schema: req.schema.clone(),
            };
            let target = DataRef {
                name: line_name(&req.target),
                path: absolute(&req.target),
                schema: req.schema.clone(),
            };
            let more_sources: Vec<DataRef> = req
                .more_sources
                .iter()
                .map(|p| DataRef {
                    name: line_name(p),
                    path: absolute(p),
                    schema: req.schema.clone(),
                })
                .collect();
            let (s, t, strata) = load_pair(&source, &more_sources, &target)?;
            let labels = masks(&t, &req.settings)?;
            let referenced = referenced_rows(&t).1;
            let residual = (req.settings.method == crate::train::Method::Auto)
                .then(|| residual_bases(&s, &t, &labels.0))
                .flatten();
            let mut settings = req.settings.clone();
            let norm = {
                let fit = match &residual {
                    Some(b) => residualized(&s, &b.source),
                    None => s.clone(),
                };
                NormStats::fit(
                    &fit,
                    data::Split::chronological(s.len(), &data::SplitFractions::default()).train,
                )
            };
            if let Some(b) = &residual {
                // The network learns y - c(x): its own slope may fall as far as -c'(x) before
                // the shipped value stops rising with the reading.
                settings.mono_floor = linear_sensitivity(&b.target, &norm) as f32;
            }
            let model = req
                .settings
                .preset
                .config(s.channels(), s.dt_s)
                .with_backbone(req.settings.method.recipe().backbone);
            std::fs::create_dir_all(&req.out).map_err(|e| RunError::File {
                path: req.out.clone(),
                message: e.to_string(),
            })?;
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
                referenced,
                preset_reason: req.preset_reason.clone(),
                selection: None,
                warnings: crate::run::few_reference_warnings(referenced),
                residual,
                more_sources,
            };
            write_json(&dir.info(), &info)?;
            (dir, info, Some((s, t, norm, strata, labels)))
        }
        (None, None) => return Err(PipelineError::NothingToTrain),
    };
    if info.finished {
        return Ok(info);
    }
    let (s, t, norm, strata, (train_labels, val_labels)) = match loaded {
        Some(l) => l,
        None => {
            let (s, t, strata) = load_pair(&info.source, &info.more_sources, &info.target)?;
            let labels = masks(&t, &info.settings)?;
            (s, t, dir.load_norm()?, strata, labels)
        }
    };
    let (source, target) = prepare_pair(&info, &s, &t, &norm, &strata);
    let data = TrainData {
        source: &source,
        target: &target,
        train_labels: &train_labels,
        val_labels: &val_labels,
        pretrain_cache,
    };
    let trained = train(&info.settings, &info.model, &data, &dir.0, progress)?;
    crate::train::checkpoint::save_record(
        burn::module::Module::into_record(trained.model.clone()),
        &dir.model(),
    )
    .map_err(|message| RunError::File {
        path: dir.model(),
        message,
    })?;
    let plain = info.settings.backend.device();
    write_json(&dir.eta(), &eta_of(&trained.model))?;
    write_json(
        &dir.residuals(),
        &residual_stats(&trained.model, &target, &strata, &plain),
    )?;
    info.lambdas = trained.lambdas;
    info.initial_scores = trained.initial_scores;
    info.stage_scores = trained.stage_scores;
    info.correction = trained.correction;
    let candidates = candidate_values(
        &info,
        &trained.model,
        &s,
        &t,
        &target,
        &norm,
        &train_labels,
        &plain,
    );
    let selection = select_shipped(&info, &t, candidates);
    info.selection = Some(selection);
    info.finished = true;
    write_json(&dir.info(), &info)?;
    let _ = std::fs::remove_dir_all(crate::train::checkpoint::Checkpoint::of(&dir.0).dir());
    Ok(info)
}

/// Device correction vectors of a model, `{"source": .., "target": ..}`.
pub fn eta_of(model: &PiLongNet) -> std::collections::BTreeMap<String, Eta> {
    let cfg = &model.config;
    let v = |t: burn::tensor::Tensor<1>| t.into_data().try_to_vec::<f32>().unwrap_or_default();
    let alpha = v(model.eta.alpha.val());
    let beta = v(model.eta.beta.val());
    let tau = v(model.eta.tau(cfg.tau_min_s, cfg.tau_max_s));
    let kappa = v(model.eta.kappa.val());
    [("source", SOURCE_DEVICE), ("target", TARGET_DEVICE)]
        .into_iter()
        .map(|(name, d)| {
            (
                name.to_string(),
                Eta {
                    alpha: f64::from(alpha[d]),
                    beta: f64::from(beta[d]),
                    tau_s: f64::from(tau[d]),
                    kappa: f64::from(kappa[d]),
                },
            )
        })
        .collect()
}

/// Summary of one residual, for alarm thresholds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ResidualSummary {
    /// Mean.
    pub mean: f64,
    /// Standard deviation.
    pub std: f64,
    /// 99th percentile of the absolute value.
    pub p99_abs: f64,
}

/// `residuals.json`: statistics of the alarm residuals on the target validation part.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ResidualStats {
    /// Relaxation residual of the drift head (normalised units).
    pub relax: ResidualSummary,
    /// Sensitivity to the principal reading (normalised units per unit).
    pub sensitivity: ResidualSummary,
    /// Distance of the fused feature to the nearest stratum centroid.
    pub ood_distance: ResidualSummary,
    /// Stratum names of the centroids.
    pub strata: Vec<String>,
    /// Centroid of the fused feature per stratum (target training rows), `[strata][d]`.
    pub centroids: Vec<Vec<f32>>,
}

/// Mean, (population) standard deviation and 99th percentile of the magnitude of `v`.
pub fn summary_of(v: &[f64]) -> ResidualSummary {
    let n = v.len().max(1) as f64;
    let mean = v.iter().sum::<f64>() / n;
    let std = (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n).sqrt();
    let abs: Vec<f64> = v.iter().map(|x| x.abs()).collect();
    ResidualSummary {
        mean,
        std,
        p99_abs: metrics::quantile(&abs, 0.99),
    }
}

/// Residual statistics of `model` on the target (centroids from training rows, statistics
/// from validation rows).
pub fn residual_stats(
    model: &PiLongNet,
    target: &Prepared,
    strata: &[String],
    device: &burn::tensor::Device,
) -> ResidualStats {
    let cfg = &model.config;
    let d = cfg.d_model;
    let train = predict(
        model,
        target,
        target.split.train.clone(),
        TARGET_DEVICE,
        None,
        true,
        device,
    );
    let mut names = Vec::new();
    let mut centroids: Vec<Vec<f32>> = Vec::new();
    let mut codes: Vec<u16> = target.strata[target.split.train.clone()].to_vec();
    codes.sort_unstable();
    codes.dedup();
    for code in codes.into_iter().filter(|&c| c != u16::MAX) {
        let rows: Vec<usize> = (0..target.split.train.len())
            .filter(|&i| target.strata[target.split.train.start + i] == code)
            .collect();
        let mut c = vec![0.0f32; d];
        for &i in &rows {
            for (k, v) in c.iter_mut().enumerate() {
                *v += train.z[i * d + k] / rows.len() as f32;
            }
        }
        names.push(strata[usize::from(code)].clone());
        centroids.push(c);
    }
    let val: Predictions = predict(
        model,
        target,
        target.split.validation.clone(),
        TARGET_DEVICE,
        Some(0.1),
        true,
        device,
    );
    let eta = eta_of(model);
    let e = &eta["target"];
    let a = (-cfg.dt_s / e.tau_s).exp();
    let start = target.split.validation.start;
    let temp = |i: usize| f64::from(target.inputs[(start + i) * target.channels + 1]);
    let relax: Vec<f64> = (1..val.delta.len())
        .map(|i| {
            f64::from(val.delta[i])
                - a * f64::from(val.delta[i - 1])
                - e.kappa * (temp(i) - temp(i - 1))
        })
        .collect();
    let ood: Vec<f64> = (0..val.y.len())
        .map(|i| {
            centroids
                .iter()
                .map(|c| {
                    c.iter()
                        .enumerate()
                        .map(|(k, v)| f64::from(val.z[i * d + k] - v).powi(2))
                        .sum::<f64>()
                        .sqrt()
                })
                .fold(f64::INFINITY, f64::min)
        })
        .collect();
    let sens: Vec<f64> = val.sensitivity.iter().map(|&s| f64::from(s)).collect();
    ResidualStats {
        relax: summary_of(&relax),
        sensitivity: summary_of(&sens),
        ood_distance: summary_of(&ood),
        strata: names,
        centroids,
    }
}

/// [`crate::train::fine_tune`] of a finished run's model on the run's own data, labels and
/// chosen weights: `constrain` is applied to the model after every step (pruning masks).
pub fn fine_tune_run(
    dir: &RunDir,
    steps: usize,
    constrain: &dyn Fn(PiLongNet) -> PiLongNet,
) -> Result<(PiLongNet, f64), PipelineError> {
    let info = dir.load_finished()?;
    let (s, t, strata) = load_pair(&info.source, &info.more_sources, &info.target)?;
    let (train_labels, val_labels) = masks(&t, &info.settings)?;
    let norm = dir.load_norm()?;
    let (source, target) = prepare_pair(&info, &s, &t, &norm, &strata);
    let data = TrainData {
        source: &source,
        target: &target,
        train_labels: &train_labels,
        val_labels: &val_labels,
        pretrain_cache: None,
    };
    let model = load_model(dir, &info, &info.settings.backend.device())?;
    let lambdas = info
        .lambdas
        .unwrap_or((info.settings.grid_align[0], info.settings.grid_physics[0]));
    Ok(crate::train::fine_tune(
        &info.settings,
        &info.model,
        &data,
        model,
        lambdas,
        steps,
        constrain,
    ))
}

/// Source and target of a run as its network trains on them (see [`training_pair`]),
/// normalised.
fn prepare_pair(
    info: &RunInfo,
    s: &Series,
    t: &Series,
    norm: &NormStats,
    strata: &[String],
) -> (Prepared, Prepared) {
    let (s, t) = training_pair(info, s, t);
    (
        Prepared::new(&info.source.name, &s, norm, strata),
        Prepared::new(&info.target.name, &t, norm, strata),
    )
}

/// Loads a finished run's model.
pub fn load_model(
    dir: &RunDir,
    info: &RunInfo,
    device: &burn::tensor::Device,
) -> Result<PiLongNet, PipelineError> {
    let record = burn::store::ModuleRecord::load(dir.model()).map_err(|e| RunError::File {
        path: dir.model(),
        message: e.to_string(),
    })?;
    let model = burn::module::Module::try_load_record(PiLongNet::new(&info.model, device), record)
        .map_err(|e| RunError::File {
            path: dir.model(),
            message: e.to_string(),
        })?;
    Ok(model)
}

/// Predictions of a finished run on the target's test part, in engineering units, with the
/// references and regime names of those rows.
pub struct TestPredictions {
    /// Predicted value (the shipped model).
    pub pred: Vec<f64>,
    /// Reference value.
    pub reference: Vec<f64>,
    /// Regime name.
    pub regime: Vec<String>,
    /// Sensitivity to the principal reading.
    pub sensitivity: Vec<f64>,
    /// Time of the row, seconds.
    pub time_s: Vec<f64>,
}

/// Whether a prediction also probes the sensitivity to the principal reading (a second
/// forward pass with the reading nudged).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Sensitivity {
    /// Values only.
    Skip,
    /// Values and sensitivities.
    Probe,
}

/// Predictions of a run's model on `range` of a prepared target line, as its method makes
/// them: the method's device correction, its classical correction if any, and with
/// [`Sensitivity::Probe`] the sensitivity to the principal reading.
pub fn predict_run(
    info: &RunInfo,
    model: &PiLongNet,
    prep: &Prepared,
    range: std::ops::Range<usize>,
    sensitivity: Sensitivity,
    device: &burn::tensor::Device,
) -> Predictions {
    let corrected = info.correction.as_ref().and_then(|c| c.inputs(prep));
    let mut p = predict(
        model,
        corrected.as_ref().unwrap_or(prep),
        range,
        info.settings.method.device(),
        (sensitivity == Sensitivity::Probe).then_some(info.settings.mono_eps),
        false,
        device,
    );
    if let Some(c) = &info.correction {
        c.outputs(&mut p);
    }
    p
}

/// The network's values (engineering units) and, with [`Sensitivity::Probe`], sensitivities
/// (normalised units; empty otherwise) on `range`.
pub fn network_values(
    info: &RunInfo,
    model: &PiLongNet,
    prep: &Prepared,
    norm: &NormStats,
    range: std::ops::Range<usize>,
    sensitivity: Sensitivity,
    device: &burn::tensor::Device,
) -> (Vec<f64>, Vec<f64>) {
    let p = predict_run(info, model, prep, range, sensitivity, device);
    (
        p.y.iter()
            .map(|&y| f64::from(norm.denormalize_reference(y)))
            .collect(),
        p.sensitivity.iter().map(|&v| f64::from(v)).collect(),
    )
}

/// Sensitivity of a classical correction to the principal reading, in the network's
/// normalised units (so that one monotonicity figure covers both).
fn linear_sensitivity(lin: &crate::classical::Linear, norm: &NormStats) -> f64 {
    let w = lin.weights[0] + lin.lags.iter().sum::<f64>();
    w * f64::from(norm.std[0]) / f64::from(norm.reference_std)
}

/// Values and (with [`Sensitivity::Probe`]; empty otherwise) sensitivities of what
/// `shipped` ships on `range` of the target (the network is run only when it takes part).
#[allow(clippy::too_many_arguments)]
pub fn shipped_values(
    info: &RunInfo,
    shipped: &Shipped,
    model: &PiLongNet,
    series: &Series,
    prep: &Prepared,
    norm: &NormStats,
    range: std::ops::Range<usize>,
    sensitivity: Sensitivity,
    device: &burn::tensor::Device,
) -> (Vec<f64>, Vec<f64>) {
    let (net, net_sens) = if shipped.uses_network() {
        network_values(info, model, prep, norm, range.clone(), sensitivity, device)
    } else {
        let probed = if sensitivity == Sensitivity::Probe {
            range.len()
        } else {
            0
        };
        (vec![0.0; range.len()], vec![0.0; probed])
    };
    let Some(lin) = shipped.linear() else {
        return (net, net_sens);
    };
    let lin_sens = linear_sensitivity(lin, norm);
    let classical = lin.predict(series, range);
    let values = net
        .iter()
        .zip(&classical)
        .map(|(&n, &c)| shipped.combine(n, c))
        .collect();
    let sens = net_sens
        .iter()
        .map(|&n| shipped.combine(n, lin_sens))
        .collect();
    (values, sens)
}

/// Every candidate of a finished model on the target's validation and test rows.
struct CandidateValues {
    /// The classical corrections fitted on the run's labels.
    fits: Vec<crate::classical::Linear>,
    /// Referenced validation and test rows.
    rows: [Vec<usize>; 2],
    /// Their references.
    reference: [Vec<f64>; 2],
    /// Each correction's values on those rows.
    classical: Vec<[Vec<f64>; 2]>,
    /// The network's values on those rows.
    network: [Vec<f64>; 2],
}

#[allow(clippy::too_many_arguments)]
fn candidate_values(
    info: &RunInfo,
    model: &PiLongNet,
    s: &Series,
    t: &Series,
    prep: &Prepared,
    norm: &NormStats,
    train_labels: &[bool],
    device: &burn::tensor::Device,
) -> CandidateValues {
    let fits = classical_fits(s, t, train_labels);
    let parts = [prep.split.validation.clone(), prep.split.test.clone()];
    let rows = parts
        .clone()
        .map(|p| t.referenced_in(p).collect::<Vec<_>>());
    let classical = fits
        .iter()
        .map(|f| [0, 1].map(|k| f.predict_rows(t, &rows[k])))
        .collect();
    let network = [0, 1].map(|k| {
        let (v, _) = network_values(
            info,
            model,
            prep,
            norm,
            parts[k].clone(),
            Sensitivity::Skip,
            device,
        );
        rows[k].iter().map(|&r| v[r - parts[k].start]).collect()
    });
    let reference = rows.clone().map(|r| {
        r.iter()
            .map(|&i| f64::from(t.reference[i].unwrap_or(0.0)))
            .collect()
    });
    CandidateValues {
        fits,
        rows,
        reference,
        classical,
        network,
    }
}

/// Chooses what a just-trained run ships from its candidates' values on the target `t` (see
/// [`crate::select`]), with the interval fitted on the shipped model's validation residuals.
fn select_shipped(info: &RunInfo, t: &Series, c: CandidateValues) -> Selection {
    let [validation, test] = c.reference;
    let [net_val, net_test] = c.network;
    let scored = Scored {
        classical: c
            .fits
            .iter()
            .zip(c.classical)
            .map(|(f, [v, te])| (f, v, te))
            .collect(),
        network: (net_val, net_test),
        base: info.residual.as_ref().map(|b| b.target.name.clone()),
        validation,
        test,
    };
    let auto = info.settings.method == crate::train::Method::Auto;
    let (mut selection, val) = select::choose(&scored, auto, info.settings.method.name());
    let residuals: Vec<f64> = val
        .iter()
        .zip(&scored.validation)
        .map(|(p, r)| p - r)
        .collect();
    // Per-stratum intervals only for strata the file names: `predict` sees a file block by
    // block and cannot derive strata the way a whole-file pass does.
    let strata: Vec<&str> = c.rows[0]
        .iter()
        .map(|&r| {
            if t.strata_derived {
                ""
            } else {
                t.strata.name_at(r)
            }
        })
        .collect();
    selection.interval = Interval::fit(&residuals, &strata);
    selection
}

/// A finished run with its normalisation and model, ready to predict.
pub struct Loaded {
    /// `run.json`.
    pub info: RunInfo,
    /// What it ships.
    pub selection: Selection,
    /// Input normalisation.
    pub norm: NormStats,
    /// The network.
    pub model: PiLongNet,
    /// Compute device.
    pub device: burn::tensor::Device,
}

/// Loads a finished run.
pub fn load_run(dir: &RunDir) -> Result<Loaded, PipelineError> {
    let info = dir.load_finished()?;
    let norm = dir.load_norm()?;
    let device = info.settings.backend.device();
    let model = load_model(dir, &info, &device)?;
    let selection = info.selection.clone().ok_or_else(|| RunError::File {
        path: dir.info(),
        message: "the run has no selection record: retrain it with this version".into(),
    })?;
    Ok(Loaded {
        info,
        selection,
        norm,
        model,
        device,
    })
}

/// Predicts the target's test part of a finished run with what it ships.
pub fn predict_test(dir: &RunDir) -> Result<(RunInfo, TestPredictions), PipelineError> {
    let run = load_run(dir)?;
    let info = &run.info;
    let t = data::read_series(&info.target.path, &info.target.schema)?;
    let prep = Prepared::new(&info.target.name, &t, &run.norm, &info.strata);
    let p = test_predictions(&run, &t, &prep);
    Ok((run.info, p))
}

/// What a loaded run ships on the referenced rows of its target `t`'s test part.
fn test_predictions(run: &Loaded, t: &Series, prep: &Prepared) -> TestPredictions {
    let info = &run.info;
    let test = prep.split.test.clone();
    let (values, sens) = shipped_values(
        info,
        &run.selection.shipped,
        &run.model,
        t,
        prep,
        &run.norm,
        test.clone(),
        Sensitivity::Probe,
        &run.device,
    );
    let mut out = TestPredictions {
        pred: Vec::new(),
        reference: Vec::new(),
        regime: Vec::new(),
        sensitivity: Vec::new(),
        time_s: Vec::new(),
    };
    for (i, row) in test.enumerate() {
        if let Some(r) = t.reference[row] {
            out.pred.push(values[i]);
            out.reference.push(f64::from(r));
            out.regime.push(t.strata.name_at(row).to_string());
            out.sensitivity.push(sens[i]);
            out.time_s.push(t.time_s[row]);
        }
    }
    out
}

/// The metrics of test predictions.
fn report_of(p: &TestPredictions) -> Report {
    let regimes: Vec<&str> = p.regime.iter().map(String::as_str).collect();
    metrics::report(&p.pred, &p.reference, &regimes, &p.sensitivity)
}

/// A finished run's test-part predictions and their metrics.
pub fn test_report(dir: &RunDir) -> Result<(TestPredictions, Report), PipelineError> {
    let (_, p) = predict_test(dir)?;
    let report = report_of(&p);
    Ok((p, report))
}

/// One candidate's figures in `report.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Scores {
    /// RMSE on the target's referenced test rows.
    pub rmse: f64,
    /// RMSE on its referenced validation rows (what `auto` chose by).
    pub validation_rmse: f64,
}

/// Measured coverage of the shipped model's prediction interval.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct IntervalReport {
    /// Nominal coverage.
    pub nominal: f64,
    /// Share of referenced test rows inside their interval.
    pub coverage: f64,
    /// Mean full width of the interval on those rows.
    pub mean_width: f64,
}

/// Referenced rows per part of the target, and labels used.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ReferencedRows {
    /// Referenced rows of the training part.
    pub train: usize,
    /// Of these, labels the run used.
    pub labels: usize,
    /// Referenced rows of the validation part.
    pub validation: usize,
    /// Referenced rows of the test part.
    pub test: usize,
}

/// `report.json`: the shipped model's metrics beside every candidate's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    /// The shipped model's test metrics (`rmse` etc.).
    #[serde(flatten)]
    pub metrics: Report,
    /// The shipped candidate.
    pub chosen: String,
    /// Why it was chosen.
    pub reason: String,
    /// The classical corrections, by name (see [`crate::classical`]).
    pub baselines: BTreeMap<String, Scores>,
    /// The network's own figures (under `auto`: on top of its classical base, weight 1).
    pub neural: Scores,
    /// Under `auto`, the network's correction shrunk by the weight that scores best on
    /// validation.
    pub neural_shrunk: Option<Scores>,
    /// The prediction interval's measured test coverage.
    pub interval: IntervalReport,
    /// Referenced rows and labels.
    pub referenced: ReferencedRows,
    /// What the reader should know: few rows, a shipped model beaten on test.
    pub warnings: Vec<String>,
}

/// Nominal coverage of the intervals `evaluate` measures.
pub const DEFAULT_COVERAGE: f64 = 0.9;

/// The interval's measured coverage on a run's test predictions.
pub fn interval_report(sel: &Selection, p: &TestPredictions, coverage: f64) -> IntervalReport {
    let (mut inside, mut width) = (0usize, 0.0);
    for i in 0..p.pred.len() {
        let h = sel.interval.half_width(&p.regime[i], coverage);
        inside += usize::from((p.pred[i] - p.reference[i]).abs() <= h);
        width += 2.0 * h;
    }
    let n = p.pred.len().max(1) as f64;
    IntervalReport {
        nominal: coverage,
        coverage: inside as f64 / n,
        mean_width: width / n,
    }
}

/// Scores a finished run on the target's test part, beside every classical correction on
/// the same rows and labels, and writes `report.json` and the PNG figures (see
/// [`crate::plots`]) into `out`.
pub fn evaluate(dir: &RunDir, out: &Path) -> Result<EvalReport, PipelineError> {
    let run = load_run(dir)?;
    let info = &run.info;
    let (s, t, strata) = load_pair(&info.source, &info.more_sources, &info.target)?;
    let (train_labels, _) = masks(&t, &info.settings)?;
    let prep = Prepared::new(&info.target.name, &t, &run.norm, &strata);
    let c = candidate_values(
        info,
        &run.model,
        &s,
        &t,
        &prep,
        &run.norm,
        &train_labels,
        &run.device,
    );
    // The run, its data and its model are loaded once, above, for every figure.
    let p = test_predictions(&run, &t, &prep);
    let metrics = report_of(&p);
    let rmse = |v: &[f64], r: &[f64]| metrics::rmse_of(v.iter().zip(r).map(|(a, b)| a - b));
    let scores = |[v, te]: &[Vec<f64>; 2]| Scores {
        rmse: rmse(te, &c.reference[1]),
        validation_rmse: rmse(v, &c.reference[0]),
    };
    let baselines: BTreeMap<String, Scores> = c
        .fits
        .iter()
        .zip(&c.classical)
        .map(|(f, v)| (f.name.clone(), scores(v)))
        .collect();
    // The network's own figure: on top of its classical base under auto.
    let base = info
        .residual
        .as_ref()
        .and_then(|b| c.fits.iter().position(|f| f.name == b.target.name));
    let network = match base {
        Some(i) => [0, 1].map(|k| {
            c.classical[i][k]
                .iter()
                .zip(&c.network[k])
                .map(|(a, b)| a + b)
                .collect::<Vec<f64>>()
        }),
        None => c.network.clone(),
    };
    let neural = scores(&network);
    let sel = &run.selection;
    let neural_shrunk = sel
        .candidates
        .iter()
        .find(|c| c.name == select::SHRUNK)
        .map(|c| Scores {
            rmse: c.test_rmse,
            validation_rmse: c.validation_rmse,
        });
    let mut warnings = crate::run::few_reference_warnings(info.referenced);
    let mut others: Vec<(&str, f64)> = baselines
        .iter()
        .map(|(k, v)| (k.as_str(), v.rmse))
        .collect();
    others.push((select::NEURAL, neural.rmse));
    if let Some((name, best)) = others
        .iter()
        .filter(|(name, _)| *name != sel.chosen)
        .min_by(|a, b| a.1.total_cmp(&b.1))
        && *best < metrics.rmse
    {
        warnings.push(format!(
            "the shipped model ({}) has test RMSE {:.4}, worse than {name} ({best:.4}) on the same rows",
            sel.chosen, metrics.rmse
        ));
    }
    let report = EvalReport {
        metrics,
        chosen: sel.chosen.clone(),
        reason: sel.reason.clone(),
        baselines,
        neural,
        neural_shrunk,
        interval: interval_report(sel, &p, DEFAULT_COVERAGE),
        referenced: ReferencedRows {
            train: info.referenced[0],
            labels: info.labels[0],
            validation: info.referenced[1],
            test: info.referenced[2],
        },
        warnings,
    };
    std::fs::create_dir_all(out).map_err(|e| RunError::File {
        path: out.to_path_buf(),
        message: e.to_string(),
    })?;
    write_json(&out.join("report.json"), &report)?;
    crate::plots::write_all(out, &p, &report.metrics).map_err(|message| RunError::File {
        path: out.to_path_buf(),
        message,
    })?;
    Ok(report)
}

/// Reads a report written by [`evaluate`].
pub fn read_report(path: &Path) -> Result<EvalReport, PipelineError> {
    Ok(read_json(path)?)
}
