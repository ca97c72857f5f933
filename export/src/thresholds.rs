//! Alarm thresholds from the engine's own residual scores on the target's clean parts, set
//! for a false-alarm budget per day.

use std::ops::Range;
use std::path::Path;

use firmware_core::Scores;
use firmware_core::model::Monitors;
use host_trainer::stats::{quantile, tail_level};

use crate::ExportError;
use crate::loaded::LoadedRun;
use crate::replay::{self, AnyEngine};
use crate::step_fit::STEP_MIN_H_Q8;

/// Consecutive samples over threshold that raise an alarm.
pub const RAISE_AFTER: u16 = 3;
/// Consecutive samples under threshold that clear it.
pub const CLEAR_AFTER: u16 = 10;
/// Thresholds sit this factor beyond the validation residuals' 99.9th percentile.
pub const THRESHOLD_MARGIN: f64 = 1.5;

/// The engine's output (None: refused) on each of `rows` of the target, streamed from the
/// aligned start before them.
pub(crate) fn part_outputs(
    bytes: &[u8],
    run: &LoadedRun,
    rows: Range<usize>,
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
pub(crate) fn part_scores(
    bytes: &[u8],
    run: &LoadedRun,
    rows: Range<usize>,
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
