//! The `train` and `evaluate` commands as library functions: resolve the data, build label
//! masks, train (or resume), write the run folder, score the target's test part.
//!
//! The CLI, the `demo` and the integration tests all go through here.

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

use crate::data::{self, DataError, NormStats, Schema, Series};
use crate::metrics::{self, Report};
use crate::model::PiLongNet;
use crate::run::{
    DataRef, Eta, RUN_FORMAT_VERSION, RunDir, RunError, RunInfo, read_json, write_json,
};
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
}

fn line_name(path: &Path) -> String {
    path.file_stem()
        .map_or("line".to_string(), |s| s.to_string_lossy().into_owned())
}

/// Reads both lines, checks they fit together, fits the normalisation and prepares them.
fn load_pair(
    source: &DataRef,
    target: &DataRef,
) -> Result<(Series, Series, NormStats, Vec<String>), PipelineError> {
    let s = data::read_series(&source.path, &source.schema)?;
    let t = data::read_series(&target.path, &target.schema)?;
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
    let split = data::Split::chronological(s.len(), &data::SplitFractions::default());
    let norm = NormStats::fit(&s, split.train);
    let mut strata = s.strata.names.clone();
    for name in &t.strata.names {
        if !strata.contains(name) {
            strata.push(name.clone());
        }
    }
    Ok((s, t, norm, strata))
}

/// Label masks of the target's training and validation parts.
fn masks(t: &Series, settings: &TrainSettings) -> Result<(Vec<bool>, Vec<bool>), PipelineError> {
    let split = data::Split::chronological(t.len(), &data::SplitFractions::default());
    let f = settings.label_fraction;
    let train = data::label_mask(t, split.train, f, settings.label_policy, settings.seed)?;
    // Validation labels are as sparse as training labels: a commissioning engineer has no
    // dense reference for model selection either.
    let val = data::label_mask(
        t,
        split.validation,
        f,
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
            let (s, t, norm, strata) = load_pair(&source, &target)?;
            let labels = masks(&t, &req.settings)?;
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
                settings: req.settings.clone(),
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
            let (s, t, _, strata) = load_pair(&info.source, &info.target)?;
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

fn summary_of(v: &[f64]) -> ResidualSummary {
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
    let (s, t, _, strata) = load_pair(&info.source, &info.target)?;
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

/// Source and target of a run, normalised for the model.
fn prepare_pair(
    info: &RunInfo,
    s: &Series,
    t: &Series,
    norm: &NormStats,
    strata: &[String],
) -> (Prepared, Prepared) {
    (
        Prepared::new(&info.source.name, s, norm, strata),
        Prepared::new(&info.target.name, t, norm, strata),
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
    /// Predicted value.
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

/// Predictions of a run's model on `range` of a prepared target line, as its method makes
/// them: the method's device correction, its classical correction if any, and the
/// sensitivity to the principal reading.
pub fn predict_run(
    info: &RunInfo,
    model: &PiLongNet,
    prep: &Prepared,
    range: std::ops::Range<usize>,
    device: &burn::tensor::Device,
) -> Predictions {
    let corrected = info.correction.as_ref().and_then(|c| c.inputs(prep));
    let mut p = predict(
        model,
        corrected.as_ref().unwrap_or(prep),
        range,
        info.settings.method.device(),
        Some(info.settings.mono_eps),
        false,
        device,
    );
    if let Some(c) = &info.correction {
        c.outputs(&mut p);
    }
    p
}

/// Predicts the target's test part of a finished run.
pub fn predict_test(dir: &RunDir) -> Result<(RunInfo, TestPredictions), PipelineError> {
    let info = dir.load_finished()?;
    let norm = dir.load_norm()?;
    let device = info.settings.backend.device();
    let model = load_model(dir, &info, &device)?;
    let t = data::read_series(&info.target.path, &info.target.schema)?;
    let prep = Prepared::new(&info.target.name, &t, &norm, &info.strata);
    let test = prep.split.test.clone();
    let p = predict_run(&info, &model, &prep, test.clone(), &device);
    let mut out = TestPredictions {
        pred: Vec::new(),
        reference: Vec::new(),
        regime: Vec::new(),
        sensitivity: Vec::new(),
        time_s: Vec::new(),
    };
    for (i, row) in test.enumerate() {
        if let Some(r) = t.reference[row] {
            out.pred.push(f64::from(norm.denormalize_reference(p.y[i])));
            out.reference.push(f64::from(r));
            out.regime.push(t.strata.name_at(row).to_string());
            out.sensitivity.push(f64::from(p.sensitivity[i]));
            out.time_s.push(t.time_s[row]);
        }
    }
    Ok((info, out))
}

/// A finished run's test-part predictions and their metrics.
pub fn test_report(dir: &RunDir) -> Result<(TestPredictions, Report), PipelineError> {
    let (_, p) = predict_test(dir)?;
    let regimes: Vec<&str> = p.regime.iter().map(String::as_str).collect();
    let report = metrics::report(&p.pred, &p.reference, &regimes, &p.sensitivity);
    Ok((p, report))
}

/// Scores a finished run on the target's test part and writes `report.json` and the PNG
/// figures (see [`crate::plots`]) into `out`.
pub fn evaluate(dir: &RunDir, out: &Path) -> Result<Report, PipelineError> {
    let (p, report) = test_report(dir)?;
    std::fs::create_dir_all(out).map_err(|e| RunError::File {
        path: out.to_path_buf(),
        message: e.to_string(),
    })?;
    write_json(&out.join("report.json"), &report)?;
    crate::plots::write_all(out, &p, &report).map_err(|message| RunError::File {
        path: out.to_path_buf(),
        message,
    })?;
    Ok(report)
}

/// Reads a report written by [`evaluate`].
pub fn read_report(path: &Path) -> Result<Report, PipelineError> {
    Ok(read_json(path)?)
}
