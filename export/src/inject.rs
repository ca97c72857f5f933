//! Offsets injected into the principal reading to measure the alarms: their shapes and sizes
//! (in spreads of the reading, [`principal_spread`]), where they are injected, and how each is
//! detected (within how many samples, by which alarm, per regime).

use serde::Serialize;
use std::collections::BTreeMap;

use firmware_core::Output;
use host_trainer::stats::{median_and_robust_sd, quantile};

use crate::loaded::LoadedRun;
use crate::replay::{self, AnyEngine};

/// Injected offset, in spreads of the principal reading ([`principal_spread`]; the
/// simulator's lines have a spread near 1 unit, so this is about +0.6 there).
pub const OFFSET: f32 = 0.6;
/// Injection points over the test part.
pub const INJECTIONS: usize = 12;
/// Larger offsets tried to find where detection starts, in spreads.
pub const SWEEP: [f32; 4] = [1.2, 2.4, 4.8, 9.6];
/// Samples after an injection within which a detection counts.
pub const HORIZON: usize = 300;
/// Samples after a decoupled reading within which a detection counts: the decoupling alarm
/// needs the process to move, which on the simulated lines takes minutes to an hour.
pub const DECOUPLED_HORIZON: usize = 3_600;
/// Samples after an injection within which a detection is prompt (the goal for a step).
pub const PROMPT: usize = 10;
/// Smaller, negative and slow offsets reported beside [`OFFSET`], in spreads: steps of these
/// sizes and a ramp of [`OFFSET`] over [`RAMP_MINUTES`] (expected to pass unseen: it looks
/// like drift).
pub const OTHER_STEPS: [f32; 3] = [0.15, 0.3, -0.6];
/// Duration of the reported ramp, minutes.
pub const RAMP_MINUTES: f64 = 30.0;

/// What is done to the principal reading from an injection row on: an unmodelled offset
/// added to it, or a broken sensing path that replaces it.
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
    /// The reading frozen at its last value before the injection (a stuck transmitter).
    Stuck,
    /// The reading pinned at `level` (a saturated element or a railed input).
    Saturated {
        /// Engineering units: the training part's highest reading.
        level: f32,
    },
    /// The reading stops following the process: its last value before the injection plus
    /// white noise of `sigma` (a sensing element come loose, still alive).
    Decoupled {
        /// Engineering units: the reading's own sample-to-sample spread.
        sigma: f32,
    },
}

/// Seeded noise of unit variance for sample `k` after injection row `p` (uniform, so that a
/// decoupled reading never jumps far on its own).
fn noise(p: usize, k: usize) -> f32 {
    let mut z = (p as u64) << 32 ^ k as u64 ^ 0x9e37_79b9_7f4a_7c15;
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^= z >> 31;
    let u = (z >> 40) as f32 / (1u64 << 24) as f32;
    (2.0 * u - 1.0) * 3f32.sqrt()
}

impl Offset {
    /// The offset `k` samples after the injection (`k = 0` is the injection row); none for a
    /// broken path, which replaces the reading ([`Offset::apply`]).
    fn at(self, k: usize) -> f32 {
        match self {
            Offset::Step(o) => o,
            Offset::Ramp { total, samples } => {
                total * ((k + 1) as f32 / samples.max(1) as f32).min(1.0)
            }
            Offset::Stuck | Offset::Saturated { .. } | Offset::Decoupled { .. } => 0.0,
        }
    }

    /// The reading `k` samples after injection row `p`, whose clean value is `clean`; `held`
    /// is the last clean reading before the injection.
    fn apply(self, p: usize, k: usize, clean: f32, held: f32) -> f32 {
        match self {
            Offset::Step(_) | Offset::Ramp { .. } => clean + self.at(k),
            Offset::Stuck => held,
            Offset::Saturated { level } => level,
            Offset::Decoupled { sigma } => held + sigma * noise(p, k),
        }
    }

    /// A broken sensing path rather than an offset.
    pub fn is_fault(self) -> bool {
        matches!(
            self,
            Offset::Stuck | Offset::Saturated { .. } | Offset::Decoupled { .. }
        )
    }

    /// Samples after the injection within which a detection counts: [`HORIZON`] after the
    /// offset is complete.
    pub(crate) fn horizon(self) -> usize {
        match self {
            Offset::Ramp { samples, .. } => samples + HORIZON,
            Offset::Decoupled { .. } => DECOUPLED_HORIZON,
            _ => HORIZON,
        }
    }

    /// The final offset (none for a broken path).
    fn total(self) -> f32 {
        match self {
            Offset::Step(o) | Offset::Ramp { total: o, .. } => o,
            _ => 0.0,
        }
    }

    /// The same shape `k` times as large (a broken path is given in units already).
    fn scaled(self, k: f32) -> Offset {
        match self {
            Offset::Step(o) => Offset::Step(o * k),
            Offset::Ramp { total, samples } => Offset::Ramp {
                total: total * k,
                samples,
            },
            fault => fault,
        }
    }
}

/// The principal reading's robust spread over the target's training part: 1.4826 times its
/// median absolute deviation, engineering units (1 when the reading does not move).
pub fn principal_spread(run: &LoadedRun) -> f32 {
    let x: Vec<f64> = training_principal(run).into_iter().map(f64::from).collect();
    let (_, spread) = median_and_robust_sd(&x);
    if spread.is_finite() && spread > 0.0 {
        spread as f32
    } else {
        1.0
    }
}

/// The principal reading's finite values over the target's training part, in order: what
/// the injected offsets and broken paths are sized on.
pub(crate) fn training_principal(run: &LoadedRun) -> Vec<f32> {
    run.target
        .inputs
        .first()
        .and_then(|ch| ch.get(run.prep.split.train.clone()))
        .unwrap_or(&[])
        .iter()
        .copied()
        .filter(|v| v.is_finite())
        .collect()
}

/// `v` with three significant digits and its sign (`+0.586`, `+140`, `-0.00123`).
pub(crate) fn signed3(v: f32) -> String {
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
            Offset::Stuck => write!(f, "stuck at its last reading"),
            Offset::Saturated { level } => write!(f, "saturated at {}", signed3(level)),
            Offset::Decoupled { sigma } => write!(
                f,
                "decoupled: its last reading plus noise of {}",
                signed3(sigma).trim_start_matches('+')
            ),
        }
    }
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
    /// bridged as out of range (a fault the engine reports at once), the step alarm, the
    /// stuck alarm and the decoupling alarm.
    pub kinds: [usize; 7],
}

impl Injection {
    /// No injection yet of `shape` (in spreads) on a reading of `spread`.
    pub(crate) fn none(shape: Offset, spread: f32) -> Self {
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
            kinds: [0; 7],
        }
    }

    /// Pools `other`'s injections (of the same offset) into these.
    pub(crate) fn add(&mut self, other: &Injection) {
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
pub(crate) fn injection_points(
    rows: &std::ops::Range<usize>,
    receptive_field: usize,
) -> Vec<usize> {
    let first = (rows.start + receptive_field).min(rows.end);
    let last = rows.end.saturating_sub(HORIZON).max(first);
    (0..INJECTIONS)
        .map(|i| first + (last - first) * i / INJECTIONS)
        .collect()
}

/// Streams `series` from row `from` to the end of `rows`, keeping the outputs of `rows` and a
/// copy of the engine at each of `points` (before that row is pushed).
pub(crate) fn stream_with_snapshots<'b>(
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
pub(crate) fn inject(
    series: &host_trainer::data::Series,
    snapshots: &[(usize, AnyEngine<'_>)],
    (clean, test): (&[Option<Output>], &std::ops::Range<usize>),
    shape: Offset,
    spread: f32,
) -> Injection {
    let offset = shape.scaled(spread);
    let mut delays = Vec::new();
    let mut kinds = [0usize; 7];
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
        let held = series.principal()[..p]
            .iter()
            .rev()
            .copied()
            .find(|v| v.is_finite())
            .unwrap_or(0.0);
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
            |row, x| x[0] = offset.apply(p, row - p, x[0], held),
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
                if alarms.contains(firmware_core::Alarms::STUCK) {
                    kinds[5] += 1;
                }
                if alarms.contains(firmware_core::Alarms::DECOUPLED) {
                    kinds[6] += 1;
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

impl Injection {
    /// One line of the summary.
    pub(crate) fn line(&self) -> String {
        format!(
            "{} at {} points: {} detected within {PROMPT} samples, {} within {}, delay median {} max {} (by relax/mono/ood/refused/step/stuck/decoupled {:?})",
            if self.shape.is_fault() {
                self.shape.to_string()
            } else {
                format!("{:+.2} spread ({})", self.offset_spreads, self.shape)
            },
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
