//! `calib export` and `calib inspect`: a finished run to a checked blob, and a blob back to
//! a table a person can read.
//!
//! Build = load the run → calibrate activation ranges on target rows → prune and quantize →
//! serialize → run the engine over the target's validation part to set the alarm thresholds
//! from the engine's own residuals → serialize again → write atomically. Every step is
//! deterministic, so the same run and options give the same bytes.

use std::path::{Path, PathBuf};

use firmware_core::Scores;
use firmware_core::blob::{self, BlobError, Dims};
use firmware_core::layers::Linear;
use firmware_core::model::{LayerName, Model, Monitors};
use host_trainer::data;
use host_trainer::model::PiLongNet;
use host_trainer::model::SensorId;
use host_trainer::pipeline::{self, ResidualStats, eta_of};
use host_trainer::run::{RunDir, read_json};
use host_trainer::stats::{quantile, tail_level};
use host_trainer::train::batch::Prepared;
use serde::Serialize;

use crate::ExportError;
use crate::accuracy::{Accuracy, float_values};
use crate::calibrate;
use crate::loaded::LoadedRun;
use crate::quantize::{QCorrection, QModel, QuantizeInputs};
use crate::replay::{self, AnyEngine};

/// Rows of calibration data used at most (spread over the part).
pub const MAX_CALIBRATION_ROWS: usize = 20_000;
/// Consecutive samples over threshold that raise an alarm.
pub const RAISE_AFTER: u16 = 3;
/// Consecutive samples under threshold that clear it.
pub const CLEAR_AFTER: u16 = 10;
/// Thresholds sit this factor beyond the validation residuals' 99.9th percentile.
pub const THRESHOLD_MARGIN: f64 = 1.5;

/// What `calib export` is asked.
#[derive(Clone, Debug)]
pub struct BuildRequest {
    /// The run folder.
    pub run: PathBuf,
    /// Share of weights pruned per matrix (0 = none).
    pub prune: f64,
    /// A CSV (same schema as the target) to calibrate activation ranges on, instead of the
    /// target's training part.
    pub calib: Option<PathBuf>,
    /// Fine-tuning steps under the pruning masks (when `prune > 0`; 0 = prune only).
    pub fine_tune: usize,
    /// Alarm raise events per day on clean data the thresholds are set for
    /// ([`DEFAULT_FALSE_ALARMS_PER_DAY`] by default).
    pub false_alarms_per_day: f64,
    /// Consecutive refused readings the engine bridges
    /// ([`crate::quantize::DEFAULT_BRIDGE_MAX`] by default).
    pub bridge_max: u8,
    /// Write the blob even when the integer engine misses the accuracy bounds on the
    /// validation part (`--allow-inexact`).
    pub allow_inexact: bool,
}

/// The false-alarm budget `calib export` sets thresholds for unless told otherwise.
pub const DEFAULT_FALSE_ALARMS_PER_DAY: f64 = 1.0;

impl BuildRequest {
    /// The blob of `run` as it is: no pruning, calibrated on the target's training part, the
    /// default false-alarm budget.
    pub fn of(run: &Path) -> Self {
        BuildRequest {
            run: run.to_path_buf(),
            prune: 0.0,
            calib: None,
            fine_tune: 0,
            false_alarms_per_day: DEFAULT_FALSE_ALARMS_PER_DAY,
            bridge_max: crate::quantize::DEFAULT_BRIDGE_MAX,
            allow_inexact: false,
        }
    }
}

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

/// Calibrates `model` (the run's, or one with the run's weights in another shape) on
/// `calib` rows (at most `max_rows`) and quantizes it with the run's normalisation, device
/// correction and strata centroids.
pub fn quantize_run(
    run: &LoadedRun,
    model: &PiLongNet,
    residuals: &ResidualStats,
    calib: (&Prepared, std::ops::Range<usize>),
    prune: f64,
    max_rows: usize,
) -> QModel {
    let (calib_prep, calib_range) = calib;
    // Ranges from the readings the engine will take: isolated glitches bridged, as it does.
    let mut calib_prep = calib_prep.clone();
    let in_calib = calibrate::bridge_outliers(&mut calib_prep, calib_range.clone());
    let mut train_prep = run.prep.clone();
    let in_train = calibrate::bridge_outliers(&mut train_prep, run.prep.split.train.clone());
    if in_calib + in_train > 0 {
        eprintln!(
            "export: isolated outlier readings left out of the ranges (the engine refuses and bridges such a reading): {in_calib} in the calibration rows, {in_train} in the training part"
        );
    }
    let calib_prep = &calib_prep;
    let mut ranges = calibrate::Ranges::default();
    for rows in calibration_rows(calib_range.clone(), max_rows) {
        let r = calibrate::ranges(model, calib_prep, rows, run.sensor, &run.device);
        for (tap, m) in r.0 {
            let e = ranges.0.entry(tap).or_insert(0.0);
            *e = e.max(m);
        }
    }
    let limits = calibrate::input_limits(&[
        (calib_prep, calib_range),
        (&train_prep, run.prep.split.train.clone()),
    ]);
    let eta = eta_of(model);
    let e = &eta[if run.sensor == SensorId::TARGET {
        "target"
    } else {
        "source"
    }];
    let center: Vec<f64> = run.norm.center.iter().map(|&v| f64::from(v)).collect();
    let scale: Vec<f64> = run.norm.scale.iter().map(|&v| f64::from(v)).collect();
    let q = QuantizeInputs {
        center: &center,
        scale: &scale,
        reference: (
            f64::from(run.norm.reference_center),
            f64::from(run.norm.reference_scale),
        ),
        input_limit: &limits,
        eta: [e.alpha, e.beta, e.tau_s, e.kappa],
        dt_s: run.info.model.dt_s,
        nudge: f64::from(run.info.settings.mono_eps),
        centroids: &residuals.centroids,
        sparsity: prune,
    };
    let mut qm = QModel::build(model, &ranges, &q);
    if let Some(sel) = &run.info.selection {
        // An int16 input x stands for center + x * input_scale * scale (engineering units).
        let unit: Vec<f64> = qm
            .input_scale
            .iter()
            .zip(&scale)
            .map(|(s, d)| s * d)
            .collect();
        qm.correction = QCorrection::of(&sel.shipped, &center, &unit);
    }
    qm
}

/// Largest engineering magnitude the engine's Q16.16 interface holds.
const Q16_MAX_ABS: f64 = i32::MAX as f64 / 65_536.0;

/// Refuses a run whose training readings or references (isolated glitches bridged, as the
/// engine does) the engine's Q16.16 interface cannot hold: every such reading would saturate.
fn within_edge_reach(dir: &Path, run: &LoadedRun) -> Result<(), ExportError> {
    let mut prep = run.prep.clone();
    let train = run.prep.split.train.clone();
    calibrate::bridge_outliers(&mut prep, train.clone());
    let c = prep.channels;
    let norm = &run.norm;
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

/// Builds the blob of a finished run.
pub fn build(req: &BuildRequest) -> Result<Vec<u8>, ExportError> {
    if !(req.false_alarms_per_day > 0.0 && req.false_alarms_per_day.is_finite()) {
        return Err(ExportError::BadArgument(format!(
            "--false-alarms-per-day {} is not a positive number (e.g. 1, or 0.1 for one in ten days)",
            req.false_alarms_per_day
        )));
    }
    if !(0.0..1.0).contains(&req.prune) {
        return Err(ExportError::BadArgument(format!(
            "--prune {} is not a share in [0, 1)",
            req.prune
        )));
    }
    let run = LoadedRun::open(&req.run)?;
    // The engine's clock counts whole milliseconds: a sampling interval it cannot hold would
    // make every time check wrong on the device.
    let dt_ms = run.info.model.dt_s * 1000.0;
    if !(dt_ms >= 1.0
        && (dt_ms - dt_ms.round()).abs() <= 1e-6 * dt_ms
        && dt_ms <= f64::from(u32::MAX) / 2.0)
    {
        return Err(ExportError::BadArgument(format!(
            "{}: the run samples every {} s, which the engine's millisecond clock cannot hold (it needs a whole number of milliseconds, at least 1): resample the data to whole milliseconds and retrain",
            req.run.display(),
            run.info.model.dt_s
        )));
    }
    within_edge_reach(&req.run, &run)?;
    let residuals: ResidualStats = read_json(&RunDir(req.run.clone()).residuals())?;
    let calib_prep = match &req.calib {
        Some(path) => {
            let s = data::read_series(path, &run.info.target.schema)
                .map_err(pipeline::PipelineError::from)?;
            Prepared::new("calibration", &s, &run.norm, &run.info.strata)
        }
        None => run.prep.clone(),
    };
    let calib_range = match &req.calib {
        Some(_) => 0..calib_prep.len(),
        None => run.prep.split.train.clone(),
    };
    let tuned = if req.prune > 0.0 && req.fine_tune > 0 {
        let masks = crate::prune::masks(&run.model, req.prune);
        eprintln!(
            "export: fine-tuning {} steps with {:.0} % of the weights pruned",
            req.fine_tune,
            100.0 * req.prune
        );
        let (model, score) =
            pipeline::fine_tune_run(&RunDir(req.run.clone()), req.fine_tune, &|m| {
                crate::prune::apply(m, &masks)
            })?;
        eprintln!("export: fine-tuned, validation score {score:.4}");
        Some(model)
    } else {
        None
    };
    let mut qm = quantize_run(
        &run,
        tuned.as_ref().unwrap_or(&run.model),
        &residuals,
        (&calib_prep, calib_range),
        req.prune,
        MAX_CALIBRATION_ROWS,
    );
    qm.bridge_max = req.bridge_max;
    qm.run_id = run.info.inputs.as_ref().map_or(0, |i| i.id());
    // The step detector's predictor from the training part (no reference needed), then every
    // alarm threshold from the engine's own residuals on the validation part.
    let step = fit_step_predictor(&serialize(&qm.view()), &run)?;
    qm.step_predictor = step
        .weights_q12
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    qm.step_noise = step.noise.iter().flat_map(|v| v.to_le_bytes()).collect();
    qm.monitors.step_k_q8 = STEP_K_Q8;
    let provisional = serialize(&qm.view());
    let validation = part_scores(&provisional, &run, run.prep.split.validation.clone())?;
    let mut longer = part_scores(&provisional, &run, run.prep.split.train.clone())?;
    longer.extend_from_slice(&validation);
    let budget = Budget {
        per_day: req.false_alarms_per_day,
        samples_per_day: 86_400.0 / run.info.model.dt_s.max(1e-6),
    };
    let fit = FitScores {
        validation: &validation,
        longer: &longer,
    };
    let monitors = thresholds(&fit, &qm.monitors, &budget);
    eprintln!(
        "export: step detector: predictor {:?} (Q12), noise sigma = max({:.1}, {:.1} + {:?} . x) int16 units, CUSUM level {:.1} sigma",
        step.weights_q12,
        f64::from(step.noise[0]) / 256.0,
        f64::from(step.noise[1]) / 256.0,
        step.noise[2..]
            .iter()
            .map(|&v| (f64::from(v) / 65536.0 * 1e4).round() / 1e4)
            .collect::<Vec<_>>(),
        f64::from(monitors.step_h_q8) / 256.0
    );
    qm.monitors = monitors;
    let bytes = serialize(&qm.view());
    // The blob against the float model it was quantized from, on the validation part, before
    // anyone gets it.
    let model = tuned.as_ref().unwrap_or(&run.model);
    let check = validation_accuracy(&run, model, &bytes)?;
    let exact = req.prune == 0.0;
    eprintln!(
        "export: float vs int on {} validation rows: RMSE {:.4} vs {:.4}, |float - int| p99 {:.4} (bound {:.4}{}), {} refused: {}",
        run.prep.split.validation.len(),
        check.rmse_float,
        check.rmse_int,
        check.p99_abs_diff,
        check.p99_bound,
        if exact {
            ""
        } else {
            ", not applied to a pruned blob"
        },
        check.refused_rows,
        if check.passed(exact) {
            "within bounds"
        } else {
            "OUTSIDE the bounds"
        }
    );
    if !check.passed(exact) && !req.allow_inexact {
        return Err(ExportError::Inexact {
            run: req.run.clone(),
            accuracy: Box::new(check),
        });
    }
    Ok(bytes)
}

/// The blob `bytes` against `model` (the float network it was quantized from) on the target's
/// validation part.
fn validation_accuracy(
    run: &LoadedRun,
    model: &PiLongNet,
    bytes: &[u8],
) -> Result<Accuracy, ExportError> {
    let rows = run.prep.split.validation.clone();
    let ints = part_outputs(bytes, run, rows.clone())?;
    let float = float_values(run, model, rows.clone());
    Ok(Accuracy::of(run, &float, &ints, rows))
}

/// CUSUM allowance: four sigma per sample (Q8 sigma units). The process drifts and ramps: a
/// smaller allowance lets ordinary trends accumulate; a jump is one large innovation.
pub const STEP_K_Q8: i32 = 4 * 256;
/// Lowest CUSUM level that raises the step alarm, Q8 sigma units: 3 sigma beyond the
/// allowance, whatever the fit on the clean parts asks for (the level itself is the larger of
/// this and the clean parts' budget level, see [`thresholds`]).
pub const STEP_MIN_H_Q8: i32 = 3 * 256;

/// The fitted one-step predictor of the principal's difference.
struct StepPredictor {
    /// Weights in the engine's order (see `Monitors::step_predictor_q12`), Q12.
    weights_q12: Vec<i16>,
    /// The noise model (`Monitors::step_noise`).
    noise: Vec<i32>,
}

/// Least squares of the principal's quantized difference on its three previous differences
/// and the other channels' current and previous differences over the target's training part
/// (consecutive rows only), and the innovation's scale ([`fit_noise_model`]).
fn fit_step_predictor(bytes: &[u8], run: &LoadedRun) -> Result<StepPredictor, ExportError> {
    let engine = AnyEngine::open(bytes, Path::new("<built blob>"))?;
    let rows = run.prep.split.train.clone();
    let channels = run.target.channels();
    let x: Vec<Option<Vec<f64>>> = rows
        .clone()
        .map(|row| {
            engine
                .quantize(&replay::readings(&run.target, row))
                .ok()
                .map(|q| q.iter().map(|&v| f64::from(v)).collect())
        })
        .collect();
    let starts = run.target.segment_starts();
    let width = 3 + 2 * channels.saturating_sub(1);
    // (predictor features, the principal's difference, the other channels' current values)
    let mut samples: Vec<(Vec<f64>, f64, Vec<f64>)> = Vec::new();
    for i in 4..x.len() {
        let row = rows.start + i;
        // Five consecutive rows of one gap-free segment.
        if starts.get(row - 4) != starts.get(row) {
            continue;
        }
        let (Some(a), Some(b), Some(c), Some(d), Some(e)) =
            (&x[i], &x[i - 1], &x[i - 2], &x[i - 3], &x[i - 4])
        else {
            continue;
        };
        let mut f = vec![b[0] - c[0], c[0] - d[0], d[0] - e[0]];
        for ch in 1..channels {
            f.push(a[ch] - b[ch]);
            f.push(b[ch] - c[ch]);
        }
        samples.push((f, a[0] - b[0], a[1..channels].to_vec()));
    }
    let mut ata = vec![vec![0.0; width]; width];
    let mut atb = vec![0.0; width];
    for (f, y, _) in &samples {
        for i in 0..width {
            atb[i] += f[i] * y;
            for j in 0..width {
                ata[i][j] += f[i] * f[j];
            }
        }
    }
    for (i, row) in ata.iter_mut().enumerate() {
        row[i] += 1e-6 * samples.len() as f64 + 1e-9;
    }
    let ar = host_trainer::classical::solve(ata, atb).unwrap_or_else(|| vec![0.0; width]);
    let noise = fit_noise_model(&samples, &ar);
    let q12 = |a: &f64| (a * 4096.0).round().clamp(-32768.0, 32767.0) as i16;
    Ok(StepPredictor {
        weights_q12: ar.iter().map(q12).collect(),
        noise,
    })
}

/// The innovation's scale as a linear function of the other channels' current values
/// (`Monitors::step_noise`): least squares of |innovation| (clipped at five times its median,
/// so that a few spikes do not set it) on a constant and the channels, times sqrt(pi / 2)
/// (the mean absolute value of a normal variable is sigma sqrt(2 / pi)); the floor is half the
/// pooled robust sigma, so that no operating point the training part lacks gets a tiny scale.
fn fit_noise_model(samples: &[(Vec<f64>, f64, Vec<f64>)], ar: &[f64]) -> Vec<i32> {
    let innovations: Vec<f64> = samples
        .iter()
        .map(|(f, y, _)| (y - f.iter().zip(ar).map(|(a, b)| a * b).sum::<f64>()).abs())
        .collect();
    let median = quantile(&innovations, 0.5).max(1e-9);
    let width = 1 + samples.first().map_or(0, |s| s.2.len());
    let mut ata = vec![vec![0.0; width]; width];
    let mut atb = vec![0.0; width];
    for ((_, _, x), &e) in samples.iter().zip(&innovations) {
        let row: Vec<f64> = std::iter::once(1.0).chain(x.iter().copied()).collect();
        let e = e.min(5.0 * median);
        for i in 0..width {
            atb[i] += row[i] * e;
            for j in 0..width {
                ata[i][j] += row[i] * row[j];
            }
        }
    }
    for (i, row) in ata.iter_mut().enumerate() {
        row[i] += 1e-6 * samples.len() as f64 + 1e-9;
    }
    let mean_abs_to_sigma = (std::f64::consts::PI / 2.0).sqrt();
    let fit = host_trainer::classical::solve(ata, atb).unwrap_or_else(|| {
        let mut flat = vec![0.0; width];
        flat[0] = median;
        flat
    });
    let pooled = 1.4826 * median;
    let q = |v: f64| v.round().clamp(1.0, f64::from(i32::MAX)) as i32;
    let mut model = vec![
        q(0.5 * pooled * 256.0),
        (fit[0] * mean_abs_to_sigma * 256.0)
            .round()
            .clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32,
    ];
    model.extend(fit[1..].iter().map(|c| {
        (c * mean_abs_to_sigma * 65536.0)
            .round()
            .clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32
    }));
    model
}

/// The engine's output (None: refused) on each of `rows` of the target, streamed from the
/// aligned start before them.
fn part_outputs(
    bytes: &[u8],
    run: &LoadedRun,
    rows: std::ops::Range<usize>,
) -> Result<Vec<Option<firmware_core::Output>>, ExportError> {
    let mut engine = AnyEngine::open(bytes, Path::new("<built blob>"))?;
    let from = replay::aligned_start(
        &run.target,
        &rows,
        engine.receptive_field(),
        engine.period(),
    );
    let mut outputs = vec![None; rows.len()];
    replay::replay(
        &mut engine,
        &run.target,
        from..rows.end,
        |row, out| {
            if rows.contains(&row) {
                outputs[row - rows.start] = out;
            }
        },
        |_, _| {},
    );
    Ok(outputs)
}

/// The engine's residual scores on every warmed-up row of `rows` of the target.
fn part_scores(
    bytes: &[u8],
    run: &LoadedRun,
    rows: std::ops::Range<usize>,
) -> Result<Vec<Scores>, ExportError> {
    Ok(part_outputs(bytes, run, rows)?
        .into_iter()
        .flatten()
        .filter(|o| o.confidence != firmware_core::Confidence::WarmingUp)
        .map(|o| o.scores)
        .collect())
}

/// The false-alarm budget the thresholds are set for.
#[derive(Clone, Copy, Debug)]
pub struct Budget {
    /// Alarm raise events per day on clean data, all residuals together (`calib export
    /// --false-alarms-per-day`); each of the four residuals gets a quarter.
    pub per_day: f64,
    /// Samples per day at the run's sampling interval.
    pub samples_per_day: f64,
}

impl Budget {
    /// One residual's share of the budget, as a share of samples.
    fn per_sample(&self) -> f64 {
        self.per_day / 4.0 / self.samples_per_day.max(1.0)
    }
}

/// The clean scores the thresholds are fitted on: the validation part for the residuals the
/// network was fitted to (relaxation, distance: optimistic on the training part), and the
/// training and validation parts for the sensitivity and the step detector (properties of the
/// model's slope and of the reading's noise; the longer the stream, the more operating points).
pub struct FitScores<'s> {
    /// Validation part.
    pub validation: &'s [Scores],
    /// Training and validation parts.
    pub longer: &'s [Scores],
}

/// One residual's threshold on clean `values` (larger is worse): the level the budget's
/// share `p` extrapolates to ([`tail_level`]), at least the largest clean value, then
/// [`THRESHOLD_MARGIN`] further from the median (for what the fitting stream cannot show).
fn budget_level(values: &[f64], p: f64) -> Option<f64> {
    let top = values.iter().copied().fold(f64::NAN, f64::max);
    if !top.is_finite() {
        return None;
    }
    let mid = quantile(values, 0.5);
    let level = tail_level(values, p).map_or(top, |l| l.max(top));
    Some(mid + THRESHOLD_MARGIN * (level - mid))
}

/// Thresholds for `budget` ([`budget_level`] of each residual: relaxation |r| on the
/// validation part; the distance to the strata, the sensitivity's drop below its median, per
/// probe, and the step detector's CUSUM on the longer stream (training and validation: the
/// distance fitted on the validation part alone, a few hours, raised 1.2 to 2.4 false alarms
/// per day on held-out streams of T2 and T4 once inputs were normalised robustly); the step level at least
/// [`STEP_MIN_H_Q8`]); every other field (scales, probe interval, the step predictor) is the
/// provisional blob's.
pub fn thresholds(
    fit: &FitScores<'_>,
    provisional: &Monitors<'static>,
    budget: &Budget,
) -> Monitors<'static> {
    let p = budget.per_sample();
    let relax: Vec<f64> = fit
        .validation
        .iter()
        .map(|s| f64::from(s.relax_q16).abs())
        .collect();
    let dist: Vec<f64> = fit
        .longer
        .iter()
        .map(|s| (s.ood_sq as f64).sqrt())
        .collect();
    let sens: Vec<f64> = fit
        .longer
        .iter()
        .map(|s| f64::from(s.sensitivity_q16))
        .collect();
    let s_mid = quantile(&sens, 0.5);
    let drop: Vec<f64> = sens.iter().map(|s| s_mid - s).collect();
    // A probe's value stands for `probe_every` samples: one low probe is one raise.
    let per_probe = p * f64::from(provisional.probe_every.max(1));
    let step: Vec<f64> = fit.longer.iter().map(|s| f64::from(s.step_q8)).collect();
    let relax_t = budget_level(&relax, p).unwrap_or(f64::from(i32::MAX));
    let sens_t = budget_level(&drop, per_probe).map_or(f64::from(i32::MIN), |d| s_mid - d);
    let dist_t = budget_level(&dist, p).unwrap_or(1e9);
    let step_t = budget_level(&step, p).unwrap_or(0.0);
    Monitors {
        relax_q16: relax_t.clamp(1.0, f64::from(i32::MAX)) as i32,
        sensitivity_min_q16: sens_t.clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32,
        ood_sq: (dist_t * dist_t).min(u64::MAX as f64) as u64,
        raise_after: RAISE_AFTER,
        clear_after: CLEAR_AFTER,
        step_h_q8: step_t.clamp(f64::from(STEP_MIN_H_Q8), f64::from(i32::MAX)) as i32,
        ..*provisional
    }
}

/// One matrix of an inspected blob.
#[derive(Clone, Debug, Serialize)]
pub struct LayerRow {
    /// Layer name.
    pub name: String,
    /// Output rows.
    pub rows: usize,
    /// Input columns.
    pub cols: usize,
    /// `dense` or `pruned`.
    pub storage: &'static str,
    /// Non-zero weights.
    pub nonzero: usize,
    /// Bytes the layer's arrays take in the blob.
    pub bytes: usize,
}

/// `calib inspect`.
#[derive(Clone, Debug, Serialize)]
pub struct Inspection {
    /// Blob format version.
    pub format_version: u16,
    /// Bytes of the whole blob.
    pub blob_bytes: usize,
    /// Bytes of the same layers as f32, dense (weights and biases).
    pub f32_dense_bytes: usize,
    /// Share of zero weights over all matrices.
    pub sparsity: f64,
    /// Header dimensions.
    pub dims: Dims,
    /// CRC-32 of the payload, hex.
    pub payload_crc32: String,
    /// Receptive field, samples.
    pub receptive_field: usize,
    /// Sampling interval, ms.
    pub dt_ms: u32,
    /// The id of the run the blob was exported from (0: unknown).
    pub run_id: u64,
    /// Alarm thresholds.
    pub alarms: AlarmJson,
    /// Multiply-accumulates of one evaluated position (`Model::macs_per_position`).
    pub macs_per_position: usize,
    /// Multiply-accumulates of one `push`, the probe's share included (`Model::macs_per_step`).
    pub macs_per_step: usize,
    /// Fully connected layers.
    pub layers: Vec<LayerRow>,
}

/// Alarm settings, for JSON.
#[derive(Clone, Debug, Serialize)]
pub struct AlarmJson {
    /// Relaxation threshold, normalised units.
    pub relax: f64,
    /// Lowest accepted sensitivity.
    pub sensitivity_min: f64,
    /// Distance threshold, int16 units of the fused feature.
    pub ood_distance: f64,
    /// Samples over threshold to raise.
    pub raise_after: u16,
    /// Samples under threshold to clear.
    pub clear_after: u16,
    /// Strata centroids.
    pub centroids: usize,
}

fn linear_bytes(l: &Linear<'_>) -> usize {
    l.w.values.len() + l.w.mask.len() + l.w.row_start.0.len() + l.bias.0.len() + l.mult.0.len()
}

fn layer_name(n: LayerName) -> String {
    match n {
        LayerName::Pointwise(i) => format!("cnn.stream{i}.pointwise"),
        LayerName::Project => "cnn.project".into(),
        LayerName::Qkv(i) => format!("block{i}.qkv"),
        LayerName::Out(i) => format!("block{i}.out"),
        LayerName::FfIn(i) => format!("block{i}.ff_in"),
        LayerName::FfOut(i) => format!("block{i}.ff_out"),
        LayerName::FusionGate => "fusion.gate".into(),
        LayerName::Value => "head.value".into(),
        LayerName::ResidualIn => "head.residual_in".into(),
        LayerName::ResidualOut => "head.residual_out".into(),
        LayerName::Drift => "head.drift".into(),
    }
}

/// Reads a blob file and checks it (header, CRCs, every shape) without capacity limits.
pub fn inspect(path: &Path) -> Result<Inspection, ExportError> {
    let bytes = crate::read_blob(path)?;
    inspect_bytes(&bytes).map_err(|error| ExportError::Blob {
        path: path.to_path_buf(),
        error,
    })
}

/// [`inspect`] on bytes in memory.
pub fn inspect_bytes(bytes: &[u8]) -> Result<Inspection, BlobError> {
    let unlimited = Dims {
        channels: u16::MAX,
        cnn_width: u16::MAX,
        kernel_max: u16::MAX,
        d_model: u16::MAX,
        heads: u16::MAX,
        blocks: u16::MAX,
        max_slots: u16::MAX,
        window: u16::MAX,
    };
    let b = blob::open(bytes, &unlimited)?;
    let model: Model<'_> = b.decode()?;
    model.check(
        &b.dims,
        &firmware_core::model::Capacity {
            dims: unlimited,
            concat: u16::MAX,
        },
    )?;
    let mut layers = Vec::new();
    let mut f32_params = 0usize;
    model.for_each_linear(|name, l| {
        f32_params += l.rows() * l.cols() + l.rows();
        layers.push(LayerRow {
            name: layer_name(name),
            rows: l.rows(),
            cols: l.cols(),
            storage: if l.w.is_sparse() { "pruned" } else { "dense" },
            nonzero: l.w.nonzeros(),
            bytes: linear_bytes(l),
        });
    });
    for s in &model.streams {
        f32_params += s.depthwise.w.len() + usize::from(s.depthwise.channels);
        f32_params += 2 * usize::from(s.affine.channels);
    }
    for blk in &model.blocks {
        f32_params += blk.slot_bias.len();
    }
    let (dense, nonzero) = model.weight_counts();
    let m = &model.monitors;
    let crc = blob::payload_crc(bytes).unwrap_or(0);
    let d = b.dims;
    Ok(Inspection {
        format_version: blob::FORMAT_VERSION,
        blob_bytes: bytes.len(),
        f32_dense_bytes: 4 * f32_params,
        sparsity: if dense == 0 {
            0.0
        } else {
            1.0 - nonzero as f64 / dense as f64
        },
        dims: d,
        payload_crc32: format!("{crc:08x}"),
        receptive_field: model.receptive_field(),
        dt_ms: model.input.dt_ms,
        run_id: model.run_id,
        alarms: AlarmJson {
            relax: f64::from(m.relax_q16) / 65536.0,
            sensitivity_min: f64::from(m.sensitivity_min_q16) / 65536.0,
            ood_distance: (m.ood_sq as f64).sqrt(),
            raise_after: m.raise_after,
            clear_after: m.clear_after,
            centroids: model.centroids(),
        },
        macs_per_position: model.macs_per_position(),
        macs_per_step: model.macs_per_step(),
        layers,
    })
}

impl Inspection {
    /// The human-readable table.
    pub fn table(&self) -> String {
        let mut s = format!(
            "blob format {}: {} bytes (f32 dense {} bytes, {:.1}x smaller), payload CRC-32 {}\n\
             dims: {} channels, CNN width {}, kernels up to {}, d {}, {} heads, {} blocks, \
             up to {} key slots, receptive field {} samples, dt {} ms\n\
             weights: {:.1} % zero; {} multiply-accumulates per position, {} per step (the probe's share included)\n\
             alarms: relaxation > {:.5}, sensitivity < {:.4}, distance > {:.0}; raise after {}, \
             clear after {} samples; {} strata centroids\n\n",
            self.format_version,
            self.blob_bytes,
            self.f32_dense_bytes,
            self.f32_dense_bytes as f64 / self.blob_bytes.max(1) as f64,
            self.payload_crc32,
            self.dims.channels,
            self.dims.cnn_width,
            self.dims.kernel_max,
            self.dims.d_model,
            self.dims.heads,
            self.dims.blocks,
            self.dims.max_slots,
            self.receptive_field,
            self.dt_ms,
            100.0 * self.sparsity,
            self.macs_per_position,
            self.macs_per_step,
            self.alarms.relax,
            self.alarms.sensitivity_min,
            self.alarms.ood_distance,
            self.alarms.raise_after,
            self.alarms.clear_after,
            self.alarms.centroids,
        );
        s.push_str(&format!(
            "{:<24} {:>5} {:>5} {:>7} {:>8} {:>7}\n",
            "layer", "rows", "cols", "storage", "nonzero", "bytes"
        ));
        for l in &self.layers {
            s.push_str(&format!(
                "{:<24} {:>5} {:>5} {:>7} {:>8} {:>7}\n",
                l.name, l.rows, l.cols, l.storage, l.nonzero, l.bytes
            ));
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A deterministic normal draw (Box-Muller on a linear congruential sequence).
    fn normals(n: usize) -> Vec<f64> {
        let mut s: u64 = 12345;
        let mut u = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        };
        (0..n)
            .map(|_| (-2.0 * u().ln()).sqrt() * (2.0 * std::f64::consts::PI * u()).cos())
            .collect()
    }

    #[test]
    fn the_noise_model_recovers_a_scale_that_grows_with_a_channel() {
        // sigma = 40 + 0.05 x1 (x1 from 0 to 4000: a vibration channel), x2 irrelevant.
        let z = normals(40_000);
        let samples: Vec<(Vec<f64>, f64, Vec<f64>)> = z
            .iter()
            .enumerate()
            .map(|(i, &z)| {
                let x1 = (i % 4001) as f64;
                let x2 = ((i * 7) % 1000) as f64 - 500.0;
                (vec![0.0], z * (40.0 + 0.05 * x1), vec![x1, x2])
            })
            .collect();
        let m = fit_noise_model(&samples, &[0.0]);
        assert_eq!(m.len(), 4);
        let bias = f64::from(m[1]) / 256.0;
        let w1 = f64::from(m[2]) / 65536.0;
        let w2 = f64::from(m[3]) / 65536.0;
        // The clipping at five medians costs a little of the tail: within 10 %.
        assert!((bias - 40.0).abs() < 4.0, "bias {bias}");
        assert!((w1 - 0.05).abs() < 0.005, "w1 {w1}");
        assert!(w2.abs() < 0.002, "w2 {w2}");
        // The floor: half the pooled robust sigma, positive.
        let floor = f64::from(m[0]) / 256.0;
        assert!(floor > 10.0 && floor < 100.0, "floor {floor}");
    }
}
