//! `calib verify`: the integer engine against the float model on the run's target test
//! part, and the residual alarms on clean and on offset-injected streams.
//!
//! Accuracy: both predict every test row (the engine streams from a row aligned so that
//! its sample indices have the float model's phase, see [`replay::aligned_start`]); RMSE of
//! each against the references, and the distribution of |float - int| over all test rows.
//! Alarms: raise events on the clean test stream give the false-alarm rate; an unmodelled
//! offset added to the principal reading from a row on gives the detection delay, repeated
//! from [`INJECTIONS`] rows spread over the test part. Offsets are sized in the principal
//! reading's robust spread ([`principal_spread`]: 1.4826 median absolute deviations over the
//! target's training part), so that a step means the same on a sensor reading 1 or 1,000
//! units; every figure gives both sizes.

use serde::Serialize;
use std::path::{Path, PathBuf};

use firmware_core::Output;

use crate::ExportError;
use crate::accuracy::{Accuracy, float_values};
use crate::loaded::LoadedRun;
use crate::replay::{self, AnyEngine};

pub use crate::accuracy::{MAX_P99_SHARE, MAX_RMSE_RATIO};
pub use crate::inject::{
    HORIZON, INJECTIONS, Injection, OFFSET, OTHER_STEPS, Offset, PROMPT, RAMP_MINUTES, SWEEP,
    principal_spread,
};
use crate::inject::{inject, injection_points, signed3, stream_with_snapshots};
/// What `calib verify` reports.
#[derive(Clone, Debug, Serialize)]
pub struct VerifyReport {
    /// Test rows compared.
    pub rows: usize,
    /// Test rows with a reference value.
    pub labelled_rows: usize,
    /// The principal reading's robust spread ([`principal_spread`]), engineering units: the
    /// unit the injected offsets are sized in.
    pub spread: f32,
    /// RMSE of the float model against the references.
    pub rmse_float: f64,
    /// RMSE of the integer engine.
    pub rmse_int: f64,
    /// `rmse_int / rmse_float`.
    pub rmse_ratio: f64,
    /// 99th percentile of |float - int|.
    pub p99_abs_diff: f64,
    /// Largest |float - int|.
    pub max_abs_diff: f64,
    /// The bound on `p99_abs_diff`: [`MAX_P99_SHARE`] of the float values' standard deviation.
    pub p99_bound: f64,
    /// Mean of int - float (a systematic offset of the integer path).
    pub mean_diff: f64,
    /// Test rows the engine refused.
    pub refused_rows: usize,
    /// Whether both accuracy bounds hold.
    pub passed: bool,
    /// The float model the blob was quantized from: `run` (the run's network) or the student
    /// an export distilled from it (`RUN/students/`), which `rmse_float` and the bounds are
    /// measured against.
    pub float_model: String,
    /// The run's own float model's test RMSE, and `rmse_int` over it: what compression cost.
    pub rmse_run_float: f64,
    /// `rmse_int / rmse_run_float`.
    pub rmse_ratio_to_run: f64,
    /// Share of zero weights in the blob: a pruned (and fine-tuned) blob is a different model
    /// from the run's, so `p99_abs_diff` against the run's float model is not its criterion.
    pub sparsity: f64,
    /// Alarm raise events on the clean test stream.
    pub false_alarms: usize,
    /// Hours of clean test stream.
    pub clean_hours: f64,
    /// False alarms per 24 h of data.
    pub false_alarms_per_24h: f64,
    /// Detection of the injected offset: [`OFFSET`] spreads, or `verify --step` units.
    pub injected: Injection,
    /// The same for larger offsets ([`SWEEP`]): where detection starts.
    pub sweep: Vec<Injection>,
    /// Smaller and negative steps ([`OTHER_STEPS`]) and a slow ramp of [`OFFSET`].
    pub others: Vec<Injection>,
    /// Broken sensing paths ([`broken_paths`]): the reading stuck, saturated, decoupled.
    pub broken_paths: Vec<Injection>,
    /// False alarms on other recordings of the line (`--stream`), which the thresholds were
    /// not fitted on; None when none was given.
    pub held_out: Option<HeldOut>,
}

/// False alarms on held-out recordings of the run's line.
#[derive(Clone, Debug, Serialize)]
pub struct HeldOut {
    /// Recordings read.
    pub streams: usize,
    /// Hours of them.
    pub hours: f64,
    /// Alarm raise events (an alarm already raised at a stream's start is not one).
    pub false_alarms: usize,
    /// Per 24 h.
    pub false_alarms_per_24h: f64,
    /// Readings refused (beyond what the engine bridges).
    pub refused_rows: usize,
    /// Readings bridged.
    pub bridged_rows: usize,
    /// Raise events per alarm kind: relaxation, monotonicity, out of distribution, step,
    /// stuck, decoupled.
    pub by_kind: [usize; 6],
    /// A step of [`OFFSET`] (or `verify --step`) injected at [`INJECTIONS`] points of each
    /// stream.
    pub injected: Injection,
    /// Steps of the smaller and negative sizes ([`OTHER_STEPS`]) at the same points (on a
    /// line whose spread is above one unit, the smaller ones are the simulator's +0.6).
    pub others: Vec<Injection>,
    /// The broken sensing paths ([`broken_paths`]) at the same points.
    pub broken_paths: Vec<Injection>,
}

/// Raise events (none -> some) of the alarm bits in `mask` over the accepted outputs of a
/// stream; an alarm already raised at the start is not a new event.
fn raises<'o>(outputs: impl Iterator<Item = &'o Option<Output>>, mask: u8) -> usize {
    let mut before = true;
    let mut events = 0;
    for o in outputs.flatten() {
        let raised = o.alarms.0 & mask != 0;
        if raised && !before {
            events += 1;
        }
        before = raised;
    }
    events
}

/// Replays `blob` over each of `streams` (CSVs of the run's target line, read with its
/// schema) and counts false alarms; the injected step is `offset` spreads (the others
/// [`OTHER_STEPS`]), sized in `spread`, the run's [`principal_spread`].
pub fn held_out(
    run: &LoadedRun,
    bytes: &[u8],
    blob: &Path,
    streams: &[PathBuf],
    (offset, spread): (f32, f32),
) -> Result<HeldOut, ExportError> {
    let mut out = HeldOut {
        streams: streams.len(),
        hours: 0.0,
        false_alarms: 0,
        false_alarms_per_24h: 0.0,
        refused_rows: 0,
        bridged_rows: 0,
        by_kind: [0; 6],
        injected: Injection::none(Offset::Step(offset), spread),
        others: OTHER_STEPS
            .iter()
            .map(|&o| Injection::none(Offset::Step(o), spread))
            .collect(),
        broken_paths: broken_paths(run)
            .into_iter()
            .map(|o| Injection::none(o, 1.0))
            .collect(),
    };
    for path in streams {
        let series = crate::history::read_recording(path, run)?;
        let mut engine = AnyEngine::open(bytes, blob)?;
        let all = 0..series.len();
        let points = injection_points(&all, engine.receptive_field());
        let (outputs, snapshots) = stream_with_snapshots(&mut engine, &series, 0, &all, &points);
        let inject = |shape: Offset, spread: f32| {
            inject(&series, &snapshots, (&outputs, &all), shape, spread)
        };
        out.injected.add(&inject(Offset::Step(offset), spread));
        for (total, &size) in out.others.iter_mut().zip(&OTHER_STEPS) {
            total.add(&inject(Offset::Step(size), spread));
        }
        for total in &mut out.broken_paths {
            let shape = total.shape;
            total.add(&inject(shape, 1.0));
        }
        for (k, n) in out.by_kind.iter_mut().enumerate() {
            *n += raises(outputs.iter(), 1 << k);
        }
        out.false_alarms += raises(outputs.iter(), u8::MAX);
        out.refused_rows += outputs.iter().filter(|o| o.is_none()).count();
        out.bridged_rows += outputs
            .iter()
            .flatten()
            .filter(|o| o.bridged.is_some())
            .count();
        out.hours += series.len() as f64 * series.dt_s / 3600.0;
    }
    out.false_alarms_per_24h = out.false_alarms as f64 / out.hours.max(1e-9) * 24.0;
    Ok(out)
}

/// Verifies `blob` against the run in `run_dir`.
pub fn verify(run_dir: &Path, blob: &Path) -> Result<VerifyReport, ExportError> {
    verify_with(run_dir, blob, &[], None)
}

/// [`verify`], with the false alarms on held-out `streams` too, and the main injected step
/// `step` engineering units instead of [`OFFSET`] spreads when given.
pub fn verify_with(
    run_dir: &Path,
    blob: &Path,
    streams: &[PathBuf],
    step: Option<f32>,
) -> Result<VerifyReport, ExportError> {
    let run = LoadedRun::open(run_dir)?;
    let bytes = crate::read_blob(blob)?;
    let mut engine = run.engine(&bytes, blob)?;
    let test = run.prep.split.test.clone();
    let inspection = crate::inspect::inspect_bytes(&bytes).map_err(|error| ExportError::Blob {
        path: blob.to_path_buf(),
        error,
    })?;
    let dims = inspection.dims;
    let (d_model, cnn_width) = (dims.d_model, dims.cnn_width);
    let Some(own) = crate::compress::float_model_of(&run, dims)? else {
        return Err(ExportError::BadArgument(format!(
            "{}: the blob's network (d = {d_model}, CNN width {cnn_width}) is neither the run's nor a student kept in {}/students: export it from this run again",
            blob.display(),
            run_dir.display()
        )));
    };
    let is_run = own.config == run.model().config;
    let float_name = if is_run {
        "run".to_string()
    } else {
        crate::compress::student_name(&own.config)
    };
    let float_eng = float_values(&run, &own, test.clone());
    let float_run = if is_run {
        float_eng.clone()
    } else {
        float_values(&run, run.model(), test.clone())
    };
    let from = replay::aligned_start(
        &run.target,
        &test,
        engine.receptive_field(),
        engine.period(),
    );
    let points = injection_points(&test, engine.receptive_field());
    let (ints, snapshots) = stream_with_snapshots(&mut engine, &run.target, from, &test, &points);
    let a = Accuracy::of(&run, &float_eng, &ints, test.clone());
    let to_run = Accuracy::of(&run, &float_run, &ints, test.clone());
    // False alarms on the clean stream: raise events (none -> some).
    let false_alarms = raises(ints.iter(), u8::MAX);
    let dt_s = run.info().model.dt_s;
    let clean_hours = test.len() as f64 * dt_s / 3600.0;
    let spread = principal_spread(&run);
    let offset = match step {
        Some(units) if units.is_finite() && units != 0.0 => units / spread,
        Some(units) => {
            return Err(ExportError::BadArgument(format!(
                "--step {units}: the injected step must be a finite, non-zero size in the reading's units"
            )));
        }
        None => OFFSET,
    };
    let inject = |shape: Offset| inject(&run.target, &snapshots, (&ints, &test), shape, spread);
    Ok(VerifyReport {
        spread,
        rows: test.len(),
        labelled_rows: a.labelled_rows,
        rmse_float: a.rmse_float,
        rmse_int: a.rmse_int,
        rmse_ratio: a.rmse_int / a.rmse_float,
        p99_abs_diff: a.p99_abs_diff,
        max_abs_diff: a.max_abs_diff,
        mean_diff: a.mean_diff,
        refused_rows: a.refused_rows,
        p99_bound: a.p99_bound,
        passed: a.passed(true),
        float_model: float_name,
        rmse_run_float: to_run.rmse_float,
        rmse_ratio_to_run: to_run.rmse_int / to_run.rmse_float,
        sparsity: inspection.sparsity,
        false_alarms,
        clean_hours,
        false_alarms_per_24h: false_alarms as f64 / clean_hours.max(1e-9) * 24.0,
        injected: inject(Offset::Step(offset)),
        sweep: SWEEP.iter().map(|&o| inject(Offset::Step(o))).collect(),
        others: OTHER_STEPS
            .iter()
            .map(|&o| Offset::Step(o))
            .chain(std::iter::once(Offset::Ramp {
                total: OFFSET,
                samples: (RAMP_MINUTES * 60.0 / dt_s).round().max(1.0) as usize,
            }))
            .map(inject)
            .collect(),
        broken_paths: broken_paths(&run).into_iter().map(inject).collect(),
        held_out: if streams.is_empty() {
            None
        } else {
            Some(held_out(&run, &bytes, blob, streams, (offset, spread))?)
        },
    })
}

/// The broken sensing paths `verify` injects, sized on the target's training part: the
/// reading stuck at its last value, saturated at the highest reading there, and decoupled
/// from the process (its last value plus noise of its own sample-to-sample spread, 1.4826
/// MAD of its first differences).
pub fn broken_paths(run: &LoadedRun) -> [Offset; 3] {
    let x = crate::inject::training_principal(run);
    let level = x.iter().copied().fold(f32::MIN, f32::max);
    let steps: Vec<f64> = x.windows(2).map(|w| f64::from(w[1] - w[0])).collect();
    let (_, sigma) = host_trainer::stats::median_and_robust_sd(&steps);
    let sigma = if sigma.is_finite() && sigma > 0.0 {
        sigma as f32
    } else {
        0.01
    };
    [
        Offset::Stuck,
        Offset::Saturated {
            level: if level.is_finite() { level } else { 0.0 },
        },
        Offset::Decoupled { sigma },
    ]
}

impl VerifyReport {
    /// The human-readable summary.
    pub fn text(&self) -> String {
        let mut s = format!(
            "float vs int on {} test rows ({} labelled): RMSE float {:.4}, int {:.4} (ratio {:.4}, bound {MAX_RMSE_RATIO}); \
             |float - int| p99 {:.4}, max {:.4} (bound p99 {:.4}); refused rows {}: {}\n\
             float model: {}; against the run's float model (RMSE {:.4}): ratio {:.4}\n\
             alarms: {} false alarms in {:.1} h of clean test data ({:.2} per 24 h)\n",
            self.rows,
            self.labelled_rows,
            self.rmse_float,
            self.rmse_int,
            self.rmse_ratio,
            self.p99_abs_diff,
            self.max_abs_diff,
            self.p99_bound,
            self.refused_rows,
            if self.passed { "PASSED" } else { "FAILED" },
            self.float_model,
            self.rmse_run_float,
            self.rmse_ratio_to_run,
            self.false_alarms,
            self.clean_hours,
            self.false_alarms_per_24h,
        );
        s.push_str(&format!(
            "injected offsets in spreads of the principal reading (1.4826 MAD on the training part): 1 spread = {} units\n",
            signed3(self.spread).trim_start_matches('+')
        ));
        if let Some(h) = &self.held_out {
            s.push_str(&format!(
                "held out: {} stream(s), {:.1} h the thresholds were not fitted on: {} false alarms ({:.2} per 24 h; raised by relax/mono/ood/step/stuck/decoupled {:?}), {} readings bridged, {} refused\n",
                h.streams, h.hours, h.false_alarms, h.false_alarms_per_24h, h.by_kind, h.bridged_rows, h.refused_rows
            ));
            for i in std::iter::once(&h.injected)
                .chain(&h.others)
                .chain(&h.broken_paths)
            {
                s.push_str(&format!("held out, {}\n", i.line()));
            }
        }
        if self.sparsity > 0.05 {
            s.push_str(&format!(
                "note: {:.0} % of the blob's weights are pruned; |float - int| compares with the unpruned run, read rmse_int against rmse_float\n",
                100.0 * self.sparsity
            ));
        }
        for i in std::iter::once(&self.injected)
            .chain(&self.sweep)
            .chain(&self.others)
        {
            s.push_str(&format!("  {}\n", i.line()));
        }
        s.push_str("broken sensing paths (the reading replaced from the injection on):\n");
        for i in &self.broken_paths {
            s.push_str(&format!("  {}\n", i.line()));
        }
        s
    }
}
