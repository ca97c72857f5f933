//! `calib export`: a finished run to a checked blob.
//!
//! Build = load the run → calibrate activation ranges on target rows → prune and quantize →
//! fit the step detector on the training part (`step_fit.rs`) → run the engine over the
//! target's clean parts to set the alarm thresholds from its own residuals (`thresholds.rs`) →
//! serialize → check the blob against the float model on the validation part. Every step is
//! deterministic, so the same run and options give the same bytes. What was done is returned
//! as a [`BuildReport`] for the caller to show, never printed here.

use std::path::Path;

use firmware_core::blob::{self, Dims};
use firmware_core::model::Model;
use host_trainer::data;
use host_trainer::model::PiLongNet;
use host_trainer::pipeline::{self, ResidualStats, eta_of};
use host_trainer::run::read_json;
use host_trainer::train::batch::Prepared;

use crate::ExportError;
use crate::accuracy::{Accuracy, float_values};
use crate::calibrate;
use crate::history::CleanStreams;
use crate::loaded::LoadedRun;
use crate::quantize::{QCorrection, QModel, QuantizeInputs};
use crate::step_fit::{STEP_K_Q8, fit_step_predictor};
use crate::thresholds::{Budget, FitScores, part_outputs, thresholds};

mod choose;
mod report;
mod request;
pub use report::{BuildReport, MonitorsFit};
pub use request::{BuildRequest, DEFAULT_FALSE_ALARMS_PER_DAY};

/// Rows of calibration data used at most (spread over the part).
pub const MAX_CALIBRATION_ROWS: usize = 20_000;

/// Serializes a payload into a blob (header + postcard), growing the buffer as needed.
pub fn serialize(model: &Model<'_>) -> Vec<u8> {
    let dims: Dims = model.dims();
    let mut size = 64 * 1024;
    loop {
        let mut buf = vec![0u8; size];
        match blob::write(&dims, model, &mut buf) {
            Ok(n) => {
                buf.truncate(n);
                return buf;
            }
            Err(_) => size *= 2,
        }
    }
}

/// Rows spread evenly over `range`, at most `max` of them, as contiguous runs of 256.
fn calibration_rows(range: std::ops::Range<usize>, max: usize) -> Vec<std::ops::Range<usize>> {
    const RUN: usize = 256;
    let n = range.len();
    if n <= max {
        return vec![range];
    }
    let runs = max / RUN;
    (0..runs)
        .map(|i| {
            let s = range.start + i * (n - RUN) / runs.max(1);
            s..s + RUN
        })
        .collect()
}

/// A quantized model and what its calibration left out.
pub struct Quantized {
    /// The model.
    pub model: QModel,
    /// Isolated outlier readings left out of the ranges: calibration rows, training part.
    pub outliers_left_out: (usize, usize),
}

/// Rows of a prepared series as the engine will read them: isolated outlier readings on
/// `rows` bridged by the channel's previous reading, as the engine bridges a refused one.
pub struct Bridged {
    /// The series, bridged on `rows`.
    pub prep: Prepared,
    /// The rows that count.
    pub rows: std::ops::Range<usize>,
    /// Readings bridged.
    pub outliers: usize,
}

impl Bridged {
    /// `prep` bridged on `rows`, in place.
    pub fn new(mut prep: Prepared, rows: std::ops::Range<usize>) -> Self {
        let outliers = calibrate::bridge_outliers(&mut prep, rows.clone());
        Bridged {
            prep,
            rows,
            outliers,
        }
    }

    /// The run's target, bridged on its training part (one copy of the series).
    pub fn training_part(run: &LoadedRun) -> Self {
        Bridged::new(run.prep.clone(), run.prep.split.train.clone())
    }
}

/// Calibrates `model` (the run's, or one with the run's weights in another shape) on the
/// `calib` rows (the `train`ing part when none; at most `max_rows`) and quantizes it with the
/// run's normalisation, device correction and strata centroids; the input limits cover both.
pub fn quantize_run(
    run: &LoadedRun,
    model: &PiLongNet,
    residuals: &ResidualStats,
    (train, calib): (&Bridged, Option<&Bridged>),
    prune: f64,
    max_rows: usize,
) -> Quantized {
    let cal = calib.unwrap_or(train);
    let mut ranges = calibrate::Ranges::default();
    for rows in calibration_rows(cal.rows.clone(), max_rows) {
        let r = calibrate::ranges(model, &cal.prep, rows, run.sensor, run.device());
        for (tap, m) in r.0 {
            let e = ranges.0.entry(tap).or_insert(0.0);
            *e = e.max(m);
        }
    }
    let limits = calibrate::input_limits(&[
        (&cal.prep, cal.rows.clone()),
        (&train.prep, train.rows.clone()),
    ]);
    let eta = eta_of(model);
    let e = eta.of(run.sensor);
    let center: Vec<f64> = run.norm().center.iter().map(|&v| f64::from(v)).collect();
    let scale: Vec<f64> = run.norm().scale.iter().map(|&v| f64::from(v)).collect();
    let q = QuantizeInputs {
        center: &center,
        scale: &scale,
        reference: (
            f64::from(run.norm().reference_center),
            f64::from(run.norm().reference_scale),
        ),
        input_limit: &limits,
        eta: [e.alpha, e.beta, e.tau_s, e.kappa],
        dt_s: run.info().model.dt_s,
        nudge: f64::from(run.info().settings.mono_eps),
        centroids: &residuals.centroids,
        sparsity: prune,
    };
    let mut qm = QModel::build(model, &ranges, &q);
    if let Some(sel) = &run.info().selection {
        // An int16 input x stands for center + x * input_scale * scale (engineering units).
        let unit: Vec<f64> = qm
            .input_scale
            .iter()
            .zip(&scale)
            .map(|(s, d)| s * d)
            .collect();
        qm.correction = QCorrection::of(&sel.shipped, &center, &unit);
    }
    Quantized {
        model: qm,
        outliers_left_out: (cal.outliers, train.outliers),
    }
}

/// Largest engineering magnitude the engine's Q16.16 interface holds.
const Q16_MAX_ABS: f64 = i32::MAX as f64 / 65_536.0;

/// Refuses a run whose training readings or references (isolated glitches bridged, as the
/// engine does) the engine's Q16.16 interface cannot hold: every such reading would saturate.
fn within_edge_reach(dir: &Path, run: &LoadedRun, bridged: &Bridged) -> Result<(), ExportError> {
    let (prep, train) = (&bridged.prep, bridged.rows.clone());
    let c = prep.channels;
    let norm = run.norm();
    let mut worst: Option<(String, f64)> = None;
    let mut consider = |name: &str, v: f64| {
        if v.abs() > Q16_MAX_ABS && worst.as_ref().is_none_or(|(_, w)| v.abs() > w.abs()) {
            worst = Some((name.to_string(), v));
        }
    };
    for row in train.clone() {
        for ch in 0..c {
            let x = f64::from(prep.inputs[row * c + ch]);
            consider(
                &norm.channels[ch],
                f64::from(norm.center[ch]) + x * f64::from(norm.scale[ch]),
            );
        }
        if prep.has_ref[row] {
            let r = f64::from(prep.reference[row]);
            consider(
                "reference",
                f64::from(norm.reference_center) + r * f64::from(norm.reference_scale),
            );
        }
    }
    match worst {
        Some((column, value)) => Err(ExportError::BeyondEdgeReach {
            run: dir.to_path_buf(),
            column,
            value,
        }),
        None => Ok(()),
    }
}

/// Refuses a run whose sampling interval the engine's millisecond clock cannot hold: it
/// would make every time check wrong on the device.
fn within_the_clock(dir: &Path, run: &LoadedRun) -> Result<(), ExportError> {
    let dt_ms = run.info().model.dt_s * 1000.0;
    if dt_ms >= 1.0
        && (dt_ms - dt_ms.round()).abs() <= 1e-6 * dt_ms
        && dt_ms <= f64::from(u32::MAX) / 2.0
    {
        return Ok(());
    }
    Err(ExportError::BadArgument(format!(
        "{}: the run samples every {} s, which the engine's millisecond clock cannot hold (it needs a whole number of milliseconds, at least 1): resample the data to whole milliseconds and retrain",
        dir.display(),
        run.info().model.dt_s
    )))
}

/// The rows `--calib` gives to calibrate activation ranges on (bridged), or none: the
/// target's training part.
fn calibration_part(req: &BuildRequest, run: &LoadedRun) -> Result<Option<Bridged>, ExportError> {
    let Some(path) = &req.calib else {
        return Ok(None);
    };
    let info = run.info();
    let s = data::read_series(path, &info.target.schema).map_err(pipeline::PipelineError::from)?;
    let prep = Prepared::new("calibration", &s, run.norm(), &info.strata);
    let rows = 0..prep.len();
    Ok(Some(Bridged::new(prep, rows)))
}

/// The network fine-tuned under the pruning masks, when asked (`--prune` and `--fine-tune`).
fn fine_tuned(
    req: &BuildRequest,
    run: &LoadedRun,
    report: &mut BuildReport,
) -> Result<Option<PiLongNet>, ExportError> {
    if !req.fine_tunes() {
        return Ok(None);
    }
    let masks = crate::prune::masks(run.model(), req.prune);
    let (model, score) =
        pipeline::fine_tune_run(&run.run, req.fine_tune, &|m| crate::prune::apply(m, &masks))?;
    report.fine_tuned_score = Some(score);
    Ok(Some(model))
}

/// The step detector's predictor from the clean streams (the training part and `--history`;
/// no reference needed), then every alarm threshold from the engine's own residuals on them,
/// set into `qm`.
fn fit_monitors(
    qm: &mut QModel,
    run: &LoadedRun,
    req: &BuildRequest,
    report: &mut BuildReport,
) -> Result<(), ExportError> {
    let streams = CleanStreams::new(run, &req.history);
    let step = fit_step_predictor(&serialize(&qm.view()), &streams)?;
    qm.step_predictor = step
        .weights_q16
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    qm.step_noise = step.noise.iter().flat_map(|v| v.to_le_bytes()).collect();
    qm.monitors.step_k_q8 = STEP_K_Q8;
    let longest_run = crate::stuck_fit::longest_clean_run(&serialize(&qm.view()), &streams)?;
    qm.monitors.stuck_after = crate::stuck_fit::stuck_after(longest_run);
    let follow = crate::follow_fit::fit_follow(&serialize(&qm.view()), &streams)?;
    qm.follow = match &follow {
        Some(f) if f.ships() => f.params.iter().flat_map(|v| v.to_le_bytes()).collect(),
        _ => Vec::new(),
    };
    let fit = FitScores::of(&serialize(&qm.view()), &streams)?;
    let budget = Budget {
        per_day: req.false_alarms_per_day,
        samples_per_day: 86_400.0 / run.info().model.dt_s.max(1e-6),
    };
    let (mut monitors, mut expected) = thresholds(&fit, &qm.monitors, &budget);
    // `thresholds` sees the monitors without their slices (they live in `qm`): whether the
    // decoupling detector ships is known here.
    if qm.follow.is_empty() {
        monitors.follow_h_q8 = i32::MAX;
        expected.per_day[4] = 0.0;
    }
    report.step_detector = crate::step_fit::describe(&step, monitors.step_h_q8);
    report.decoupling_detector = crate::follow_fit::describe(follow.as_ref(), monitors.follow_h_q8);
    let hours = |rows: usize| rows as f64 * run.info().model.dt_s / 3600.0;
    report.monitors = Some(MonitorsFit {
        target_hours: hours(fit.rows[0]),
        history_hours: hours(fit.rows[1]),
        history_files: req.history.len(),
        expected,
        longest_unchanged_run: longest_run,
        stuck_after: monitors.stuck_after,
    });
    qm.monitors = monitors;
    Ok(())
}

/// Nominal coverage of the interval a blob ships (`predict`'s default too).
pub const INTERVAL_COVERAGE: f64 = 0.9;

/// The shipped model's conformal half-width at [`INTERVAL_COVERAGE`] per strata centroid (the
/// run's per-stratum interval where it has one for the centroid's stratum, the pooled one
/// otherwise; one pooled value when no stratum has its own), Q16.16 little endian, and the
/// nominal miss rate, Q16.16.
fn interval(run: &LoadedRun, residuals: &ResidualStats) -> (Vec<u8>, i32) {
    let iv = &run.run.selection.interval;
    let names: Vec<&str> = if iv.per_stratum.is_empty() {
        vec![""]
    } else {
        residuals.strata.iter().map(String::as_str).collect()
    };
    let q16 = |h: f64| (h * 65_536.0).round().clamp(0.0, f64::from(i32::MAX)) as i32;
    let half: Vec<u8> = names
        .iter()
        .map(|n| q16(iv.half_width(n, INTERVAL_COVERAGE)))
        .flat_map(i32::to_le_bytes)
        .collect();
    let miss = ((1.0 - INTERVAL_COVERAGE) * 65_536.0).round() as i32;
    (half, miss)
}

/// Builds the blob of a finished run.
pub fn build(req: &BuildRequest) -> Result<Vec<u8>, ExportError> {
    build_reported(req).map(|(bytes, _)| bytes)
}

/// What every candidate blob of one run is built from.
pub(crate) struct Inputs<'a> {
    pub(crate) req: &'a BuildRequest,
    pub(crate) run: &'a LoadedRun,
    train: &'a Bridged,
    calib: Option<&'a Bridged>,
}

impl Inputs<'_> {
    /// The blob of `model` (with its `residuals`: the strata centroids of its own features)
    /// with everything the engine needs, and its check against `model` on the validation part.
    pub(crate) fn blob(
        &self,
        (model, residuals): (&PiLongNet, &ResidualStats),
        report: &mut BuildReport,
    ) -> Result<(Vec<u8>, Accuracy), ExportError> {
        let (req, run) = (self.req, self.run);
        let quantized = quantize_run(
            run,
            model,
            residuals,
            (self.train, self.calib),
            req.prune,
            MAX_CALIBRATION_ROWS,
        );
        report.outliers_left_out = quantized.outliers_left_out;
        let mut qm = quantized.model;
        qm.bridge_max = req.bridge_max;
        qm.run_id = run.info().inputs.as_ref().map_or(0, |i| i.id());
        (qm.interval_half, qm.interval_miss_q16) = interval(run, residuals);
        let quantity = &run.info().target.schema.quantity;
        let limit = |v: Option<f64>, none: i32| {
            v.map_or(none, |v| {
                (v * 65_536.0)
                    .round()
                    .clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32
            })
        };
        qm.limits_q16 = (
            limit(quantity.lower_limit, i32::MIN),
            limit(quantity.upper_limit, i32::MAX),
        );
        fit_monitors(&mut qm, run, req, report)?;
        let bytes = serialize(&qm.view());
        // The blob against the float model it was quantized from, on the validation part,
        // before anyone gets it.
        let check = validation_accuracy(run, model, &bytes)?;
        Ok((bytes, check))
    }
}

/// [`build`], with what it did.
pub fn build_reported(req: &BuildRequest) -> Result<(Vec<u8>, BuildReport), ExportError> {
    req.check()?;
    let run = LoadedRun::open(&req.run)?;
    within_the_clock(&req.run, &run)?;
    let train = Bridged::training_part(&run);
    within_edge_reach(&req.run, &run, &train)?;
    let residuals: ResidualStats = read_json(&run.run.dir.residuals())?;
    let calib = calibration_part(req, &run)?;
    let inputs = Inputs {
        req,
        run: &run,
        train: &train,
        calib: calib.as_ref(),
    };
    let mut report = BuildReport::default();
    let tuned = fine_tuned(req, &run, &mut report)?;
    let model = tuned.as_ref().unwrap_or(run.model());
    let (mut bytes, mut check) = inputs.blob((model, &residuals), &mut report)?;
    if req.compresses() {
        let choice;
        (bytes, check, choice) = choose::choose(&inputs, (bytes, check), &mut report)?;
        report.compression = Some(choice);
    }
    let exact = req.prune == 0.0;
    report.validation_rows = run.prep.split.validation.len();
    report.accuracy = Some((check.clone(), exact));
    if !check.passed(exact) && !req.allow_inexact {
        return Err(ExportError::Inexact {
            run: req.run.clone(),
            accuracy: Box::new(check),
        });
    }
    Ok((bytes, report))
}

/// The blob `bytes` against `model` (the float network it was quantized from) on the target's
/// validation part.
fn validation_accuracy(
    run: &LoadedRun,
    model: &PiLongNet,
    bytes: &[u8],
) -> Result<Accuracy, ExportError> {
    let rows = run.prep.split.validation.clone();
    let ints = part_outputs(bytes, &run.target, rows.clone())?;
    let float = float_values(run, model, rows.clone());
    Ok(Accuracy::of(run, &float, &ints, rows))
}
