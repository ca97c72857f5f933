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
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use firmware_core::Output;
use host_trainer::stats::quantile;

use crate::ExportError;
use crate::accuracy::{Accuracy, float_values};
use crate::loaded::LoadedRun;
use crate::replay::{self, AnyEngine};

pub use crate::accuracy::{MAX_P99_SHARE, MAX_RMSE_RATIO};
/// Injected offset, in spreads of the principal reading ([`principal_spread`]; the
/// simulator's lines have a spread near 1 unit, so this is about +0.6 there).
pub const OFFSET: f32 = 0.6;
/// Injection points over the test part.
pub const INJECTIONS: usize = 12;
/// Larger offsets tried to find where detection starts, in spreads.
pub const SWEEP: [f32; 4] = [1.2, 2.4, 4.8, 9.6];
/// Samples after an injection within which a detection counts.
pub const HORIZON: usize = 300;
/// Samples after an injection within which a detection is prompt (the goal for a step).
pub const PROMPT: usize = 10;
/// Smaller, negative and slow offsets reported beside [`OFFSET`], in spreads: steps of these
/// sizes and a ramp of [`OFFSET`] over [`RAMP_MINUTES`] (expected to pass unseen: it looks
/// like drift).
pub const OTHER_STEPS: [f32; 3] = [0.15, 0.3, -0.6];
/// Duration of the reported ramp, minutes.
pub const RAMP_MINUTES: f64 = 30.0;

/// An unmodelled offset added to the principal reading from an injection row on.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Offset {
    /// All of it at once.
    Step(f32),
    /// Growing linearly to `total` over `samples`, then held.
    Ramp {
        /// Final offset, engineering units.
        total: f32,
        /// Samples to reach it.
        samples: usize,
    },
}

impl Offset {
    /// The offset `k` samples after the injection (`k = 0` is the injection row).
    fn at(self, k: usize) -> f32 {
        match self {
            Offset::Step(o) => o,
            Offset::Ramp { total, samples } => {
                total * ((k + 1) as f32 / samples.max(1) as f32).min(1.0)
            }
        }
    }

    /// Samples after the injection within which a detection counts: [`HORIZON`] after the
    /// offset is complete.
    fn horizon(self) -> usize {
        match self {
            Offset::Step(_) => HORIZON,
            Offset::Ramp { samples, .. } => samples + HORIZON,
        }
    }

    /// The final offset.
    fn total(self) -> f32 {
        match self {
            Offset::Step(o) | Offset::Ramp { total: o, .. } => o,
        }
    }

    /// The same shape `k` times as large.
    fn scaled(self, k: f32) -> Offset {
        match self {
            Offset::Step(o) => Offset::Step(o * k),
            Offset::Ramp { total, samples } => Offset::Ramp {
                total: total * k,
                samples,
            },
        }
    }
}

/// The principal reading's robust spread over the target's training part: 1.4826 times its
/// median absolute deviation, engineering units (1 when the reading does not move).
pub fn principal_spread(run: &LoadedRun) -> f32 {
    let x: Vec<f64> = run
        .target
        .inputs
        .first()
        .map(|ch| {
            ch.get(run.prep.split.train.clone())
                .unwrap_or(&[])
                .iter()
                .filter(|v| v.is_finite())
                .map(|&v| f64::from(v))
                .collect()
        })
        .unwrap_or_default();
    let median = quantile(&x, 0.5);
    let deviations: Vec<f64> = x.iter().map(|v| (v - median).abs()).collect();
    let spread = 1.4826 * quantile(&deviations, 0.5);
    if spread.is_finite() && spread > 0.0 {
        spread as f32
    } else {
        1.0
    }
}

/// `v` with three significant digits and its sign (`+0.586`, `+140`, `-0.00123`).
fn signed3(v: f32) -> String {
    let digits = if v == 0.0 {
        2
    } else {
        (2 - v.abs().log10().floor() as i32).clamp(0, 9) as usize
    };
    format!("{v:+.digits$}")
}

impl std::fmt::Display for Offset {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match *self {
            Offset::Step(o) => write!(f, "step {}", signed3(o)),
            Offset::Ramp { total, samples } => {
                write!(f, "ramp {} over {samples} samples", signed3(total))
            }
        }
    }
}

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
    /// Share of zero weights in the blob: a pruned (and fine-tuned) blob is a different model
    /// from the run's, so `p99_abs_diff` against the run's float model is not its criterion.
    pub sparsity: f64,
    /// Alarm raise events on the clean test stream.
    pub false_alarms: usize,
    /// Hours of clean test stream.
    pub clean_hours: f64,
    /// False alarms per 24 h of data.
    pub false_alarms_per_24h: f64,
    /// Detection of the injected offset [`OFFSET`].
    pub injected: Injection,
    /// The same for larger offsets ([`SWEEP`]): where detection starts.
    pub sweep: Vec<Injection>,
    /// Smaller and negative steps ([`OTHER_STEPS`]) and a slow ramp of [`OFFSET`].
    pub others: Vec<Injection>,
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
    /// Raise events per alarm kind: relaxation, monotonicity, out of distribution, step.
    pub by_kind: [usize; 4],
    /// A step of [`OFFSET`] injected at [`INJECTIONS`] points of each stream.
    pub injected: Injection,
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
/// schema) and counts false alarms.
pub fn held_out(
    run: &LoadedRun,
    bytes: &[u8],
    blob: &Path,
    streams: &[PathBuf],
) -> Result<HeldOut, ExportError> {
    let spread = principal_spread(run);
    let schema = &run.info().target.schema;
    let mut out = HeldOut {
        streams: streams.len(),
        hours: 0.0,
        false_alarms: 0,
        false_alarms_per_24h: 0.0,
        refused_rows: 0,
        bridged_rows: 0,
        by_kind: [0; 4],
        injected: Injection::none(Offset::Step(OFFSET), spread),
    };
    for path in streams {
        let series = host_trainer::data::read_series(path, schema)
            .map_err(host_trainer::pipeline::PipelineError::from)?;
        if series.channel_names != run.target.channel_names {
            return Err(ExportError::BadArgument(format!(
                "{}: input channels [{}] but the run was trained on [{}]",
                path.display(),
                series.channel_names.join(", "),
                run.target.channel_names.join(", ")
            )));
        }
        let mut engine = AnyEngine::open(bytes, blob)?;
        let all = 0..series.len();
        let points = injection_points(&all, engine.receptive_field());
        let (outputs, snapshots) = stream_with_snapshots(&mut engine, &series, 0, &all, &points);
        out.injected.add(&inject(
            &series,
            &snapshots,
            (&outputs, &all),
            Offset::Step(OFFSET),
            spread,
        ));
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

/// Detection of one injected offset over the injection points.
#[derive(Clone, Debug, Serialize)]
pub struct Injection {
    /// Offset added to the principal reading (the final one of a ramp), engineering units.
    pub offset: f32,
    /// The same in spreads of the principal reading.
    pub offset_spreads: f32,
    /// Its shape.
    pub shape: Offset,
    /// Injections tried (points with no alarm raised just before).
    pub injections: usize,
    /// Injections detected within [`HORIZON`] samples (of a ramp's end).
    pub detected: usize,
    /// Injections detected within [`PROMPT`] samples.
    pub detected_promptly: usize,
    /// Per regime of the injection row (the record's regime column, or the derived strata):
    /// injections tried, and detected within [`PROMPT`] samples.
    pub by_regime: BTreeMap<String, [usize; 2]>,
    /// Samples from each detected injection to its alarm.
    #[serde(skip)]
    delays: Vec<usize>,
    /// Median samples from the injection to the alarm (detected injections).
    pub delay_median: Option<f64>,
    /// Largest such delay.
    pub delay_max: Option<usize>,
    /// What detected it, counted: relaxation, monotonicity, OOD alarms, readings refused or
    /// bridged as out of range (a fault the engine reports at once), and the step alarm.
    pub kinds: [usize; 5],
}

impl Injection {
    /// No injection yet of `shape` (in spreads) on a reading of `spread`.
    fn none(shape: Offset, spread: f32) -> Self {
        let shape_units = shape.scaled(spread);
        Injection {
            offset: shape_units.total(),
            offset_spreads: shape.total(),
            shape: shape_units,
            injections: 0,
            detected: 0,
            detected_promptly: 0,
            by_regime: BTreeMap::new(),
            delays: Vec::new(),
            delay_median: None,
            delay_max: None,
            kinds: [0; 5],
        }
    }

    /// Pools `other`'s injections (of the same offset) into these.
    fn add(&mut self, other: &Injection) {
        self.injections += other.injections;
        for (k, o) in self.kinds.iter_mut().zip(other.kinds) {
            *k += o;
        }
        self.delays.extend(&other.delays);
        for (regime, [tried, caught]) in &other.by_regime {
            let c = self.by_regime.entry(regime.clone()).or_default();
            c[0] += tried;
            c[1] += caught;
        }
        self.summarise();
    }

    /// The counts and delay figures from `delays`.
    fn summarise(&mut self) {
        let d = &self.delays;
        let as_f64: Vec<f64> = d.iter().map(|&v| v as f64).collect();
        self.detected = d.len();
        self.detected_promptly = d.iter().filter(|&&v| v < PROMPT).count();
        self.delay_median = (!d.is_empty()).then(|| quantile(&as_f64, 0.5));
        self.delay_max = d.iter().copied().max();
    }
}

/// Injection rows over `rows`: [`INJECTIONS`] of them, spread evenly after a full receptive
/// field, the last [`HORIZON`] samples before the end.
fn injection_points(rows: &std::ops::Range<usize>, receptive_field: usize) -> Vec<usize> {
    let first = (rows.start + receptive_field).min(rows.end);
    let last = rows.end.saturating_sub(HORIZON).max(first);
    (0..INJECTIONS)
        .map(|i| first + (last - first) * i / INJECTIONS)
        .collect()
}

/// Streams `series` from row `from` to the end of `rows`, keeping the outputs of `rows` and a
/// copy of the engine at each of `points` (before that row is pushed).
fn stream_with_snapshots<'b>(
    engine: &mut AnyEngine<'b>,
    series: &host_trainer::data::Series,
    from: usize,
    rows: &std::ops::Range<usize>,
    points: &[usize],
) -> (Vec<Option<Output>>, Vec<(usize, AnyEngine<'b>)>) {
    let mut outputs: Vec<Option<Output>> = vec![None; rows.len()];
    let mut snapshots = Vec::new();
    let mut at = from;
    for &p in points.iter().chain(std::iter::once(&rows.end)) {
        replay::replay(
            engine,
            series,
            at..p.max(at),
            |row, out| {
                if rows.contains(&row) {
                    outputs[row - rows.start] = out;
                }
            },
            |_, _| {},
        );
        at = p.max(at);
        if p < rows.end {
            snapshots.push((p, engine.clone()));
        }
    }
    (outputs, snapshots)
}

/// Streams `offset` injected from each snapshot's row on and records the first alarm.
fn inject(
    series: &host_trainer::data::Series,
    snapshots: &[(usize, AnyEngine<'_>)],
    (clean, test): (&[Option<Output>], &std::ops::Range<usize>),
    shape: Offset,
    spread: f32,
) -> Injection {
    let offset = shape.scaled(spread);
    let mut delays = Vec::new();
    let mut kinds = [0usize; 5];
    let mut tried = 0;
    let mut by_regime: BTreeMap<String, [usize; 2]> = BTreeMap::new();
    for (p, snap) in snapshots {
        let p = *p;
        let clean_raised = clean
            .get(p.saturating_sub(1).saturating_sub(test.start))
            .copied()
            .flatten()
            .is_some_and(|o| !o.alarms.is_empty());
        if clean_raised {
            continue;
        }
        tried += 1;
        let regime = series
            .strata
            .codes
            .get(p)
            .and_then(|&c| series.strata.names.get(usize::from(c)))
            .cloned()
            .unwrap_or_default();
        let counts = by_regime.entry(regime).or_default();
        counts[0] += 1;
        let mut e = snap.clone();
        let mut hit = None;
        replay::replay(
            &mut e,
            series,
            p..(p + offset.horizon()).min(test.end),
            |row, out| {
                if hit.is_none() {
                    match out {
                        // Refused, or bridged (refused and held): the engine flagged the reading.
                        None => hit = Some((row - p, None)),
                        Some(o) if o.bridged.is_some() => hit = Some((row - p, None)),
                        Some(o) if !o.alarms.is_empty() => hit = Some((row - p, Some(o.alarms))),
                        Some(_) => {}
                    }
                }
            },
            |row, x| x[0] += offset.at(row - p),
        );
        if hit.is_some_and(|(delay, _)| delay < PROMPT) {
            counts[1] += 1;
        }
        match hit {
            Some((delay, Some(alarms))) => {
                delays.push(delay);
                for (k, kind) in kinds.iter_mut().take(3).enumerate() {
                    if alarms.0 & (1 << k) != 0 {
                        *kind += 1;
                    }
                }
                if alarms.contains(firmware_core::Alarms::STEP) {
                    kinds[4] += 1;
                }
            }
            Some((delay, None)) => {
                delays.push(delay);
                kinds[3] += 1;
            }
            None => {}
        }
    }
    let mut out = Injection {
        injections: tried,
        kinds,
        delays,
        by_regime,
        ..Injection::none(shape, spread)
    };
    out.summarise();
    out
}

/// Verifies `blob` against the run in `run_dir`.
pub fn verify(run_dir: &Path, blob: &Path) -> Result<VerifyReport, ExportError> {
    verify_with(run_dir, blob, &[])
}

/// [`verify`], with the false alarms on held-out `streams` too.
pub fn verify_with(
    run_dir: &Path,
    blob: &Path,
    streams: &[PathBuf],
) -> Result<VerifyReport, ExportError> {
    let run = LoadedRun::open(run_dir)?;
    let bytes = crate::read_blob(blob)?;
    let mut engine = run.engine(&bytes, blob)?;
    let test = run.prep.split.test.clone();
    let float_eng = float_values(&run, run.model(), test.clone());
    let from = replay::aligned_start(
        &run.target,
        &test,
        engine.receptive_field(),
        engine.period(),
    );
    let points = injection_points(&test, engine.receptive_field());
    let (ints, snapshots) = stream_with_snapshots(&mut engine, &run.target, from, &test, &points);
    let a = Accuracy::of(&run, &float_eng, &ints, test.clone());
    // False alarms on the clean stream: raise events (none -> some).
    let false_alarms = raises(ints.iter(), u8::MAX);
    let dt_s = run.info().model.dt_s;
    let clean_hours = test.len() as f64 * dt_s / 3600.0;
    let spread = principal_spread(&run);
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
        sparsity: crate::inspect::inspect_bytes(&bytes).map_or(0.0, |i| i.sparsity),
        false_alarms,
        clean_hours,
        false_alarms_per_24h: false_alarms as f64 / clean_hours.max(1e-9) * 24.0,
        injected: inject(Offset::Step(OFFSET)),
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
        held_out: if streams.is_empty() {
            None
        } else {
            Some(held_out(&run, &bytes, blob, streams)?)
        },
    })
}

impl VerifyReport {
    /// The human-readable summary.
    pub fn text(&self) -> String {
        let mut s = format!(
            "float vs int on {} test rows ({} labelled): RMSE float {:.4}, int {:.4} (ratio {:.4}, bound {MAX_RMSE_RATIO}); \
             |float - int| p99 {:.4}, max {:.4} (bound p99 {:.4}); refused rows {}: {}\n\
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
                "held out: {} stream(s), {:.1} h the thresholds were not fitted on: {} false alarms ({:.2} per 24 h; raised by relax/mono/ood/step {:?}), {} readings bridged, {} refused\n",
                h.streams, h.hours, h.false_alarms, h.false_alarms_per_24h, h.by_kind, h.bridged_rows, h.refused_rows
            ));
            s.push_str(&format!("held out, {}\n", h.injected.line()));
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
        s
    }
}

impl Injection {
    /// One line of the summary.
    fn line(&self) -> String {
        format!(
            "{:+.2} spread ({}) at {} points: {} detected within {PROMPT} samples, {} within {}, delay median {} max {} (by relax/mono/ood/refused/step {:?})",
            self.offset_spreads,
            self.shape,
            self.injections,
            self.detected_promptly,
            self.detected,
            self.shape.horizon(),
            self.delay_median
                .map_or("-".to_string(), |d| format!("{d:.0}")),
            self.delay_max.map_or("-".to_string(), |d| d.to_string()),
            self.kinds,
        ) + &if self.by_regime.len() > 1 {
            let parts: Vec<String> = self
                .by_regime
                .iter()
                .map(|(r, [tried, caught])| format!("{r} {caught}/{tried}"))
                .collect();
            format!("; promptly by regime: {}", parts.join(", "))
        } else {
            String::new()
        }
    }
}
