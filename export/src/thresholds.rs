//! Alarm thresholds from the engine's own residual scores on the clean streams (the target's
//! parts and any `--history` recordings), set for a false-alarm budget per day.

use std::ops::Range;
use std::path::Path;

use firmware_core::Scores;
use firmware_core::model::Monitors;
use host_trainer::data::Series;
use host_trainer::sketch::Sketch;
use serde::Serialize;

use crate::ExportError;
use crate::history::{CleanStreams, Part};
use crate::replay::{self, AnyEngine};
use crate::step_fit::{STEP_MAX_H_Q8, STEP_MIN_H_Q8};

/// Consecutive samples over threshold that raise an alarm.
pub const RAISE_AFTER: u16 = 3;
/// Consecutive samples under threshold that clear it.
pub const CLEAR_AFTER: u16 = 10;
/// Thresholds sit this factor further from the median than the budget's level, on a day of
/// clean stream or less; the margin shrinks as the hours grow ([`margin`]).
pub const THRESHOLD_MARGIN: f64 = 1.5;
/// The smallest drop of the sensitivity below its clean median that alarms, as a share of
/// the median: a path that still passes half its slope is not broken.
pub const MIN_SENSITIVITY_DROP: f64 = 0.5;
/// Hours of clean stream at which the margin starts to shrink.
pub const MARGIN_HOURS: f64 = 24.0;
/// Residuals that share the false-alarm budget: relaxation, monotonicity, distance, step,
/// decoupling.
pub const RESIDUALS: usize = 5;
/// Lowest CUSUM level of the decoupling alarm on a day of clean stream or less, Q8
/// log-likelihood units, falling as the step detector's floor does
/// ([`follow_level_bounds`]): a few hours of a line hold few of the process's large moves, and
/// a level fitted on them set 250 (T5) to 1,860 (T2) and raised up to 5 false alarms a day on
/// held-out streams; on 257 hours the fitted levels were 550 to 820.
pub const FOLLOW_MIN_H_Q8: f64 = 1024.0 * 256.0;

/// The margin for what the fitting streams cannot show: [`THRESHOLD_MARGIN`] up to
/// [`MARGIN_HOURS`], then its excess over 1 shrinking as one over the square root of the hours
/// (the tail's fitted scale is a mean of excesses: its error falls that way).
pub fn margin(hours: f64) -> f64 {
    1.0 + (THRESHOLD_MARGIN - 1.0) * (MARGIN_HOURS / hours.max(1e-9)).sqrt().min(1.0)
}

/// The range the step level is held in after `hours` of clean stream, Q8 sigma units:
/// [`STEP_MIN_H_Q8`] (times the square root of [`MARGIN_HOURS`] over the hours beyond them)
/// to [`STEP_MAX_H_Q8`].
pub fn step_level_bounds(hours: f64) -> (f64, f64) {
    (
        f64::from(STEP_MIN_H_Q8) * floor_shrink(hours),
        f64::from(STEP_MAX_H_Q8),
    )
}

/// The range the decoupling level is held in after `hours` of clean stream, Q8:
/// [`FOLLOW_MIN_H_Q8`] (falling as the step level's floor) and up.
pub fn follow_level_bounds(hours: f64) -> (f64, f64) {
    (FOLLOW_MIN_H_Q8 * floor_shrink(hours), f64::from(i32::MAX))
}

/// How a level's floor falls beyond [`MARGIN_HOURS`]: as one over the square root of the hours.
fn floor_shrink(hours: f64) -> f64 {
    (MARGIN_HOURS / hours.max(1e-9)).sqrt().min(1.0)
}

/// Calls `each(row, output)` (None: refused) for each of `rows` of `series`, streamed from
/// the aligned start before them.
pub(crate) fn each_output(
    bytes: &[u8],
    series: &Series,
    rows: Range<usize>,
    mut each: impl FnMut(usize, Option<firmware_core::Output>),
) -> Result<(), ExportError> {
    let mut engine = AnyEngine::open(bytes, Path::new("<built blob>"))?;
    let from = replay::aligned_start(series, &rows, engine.receptive_field(), engine.period());
    replay::replay(
        &mut engine,
        series,
        from..rows.end,
        |row, out| {
            if rows.contains(&row) {
                each(row, out);
            }
        },
        |_, _| {},
    );
    Ok(())
}

/// The engine's output (None: refused) on each of `rows` of `series`.
pub(crate) fn part_outputs(
    bytes: &[u8],
    series: &Series,
    rows: Range<usize>,
) -> Result<Vec<Option<firmware_core::Output>>, ExportError> {
    let mut outputs = vec![None; rows.len()];
    let start = rows.start;
    each_output(bytes, series, rows, |row, out| outputs[row - start] = out)?;
    Ok(outputs)
}

/// The false-alarm budget the thresholds are set for.
#[derive(Clone, Copy, Debug)]
pub struct Budget {
    /// Alarm raise events per day on clean data, all residuals together (`calib export
    /// --false-alarms-per-day`); each of the [`RESIDUALS`] residuals gets its share.
    pub per_day: f64,
    /// Samples per day at the run's sampling interval.
    pub samples_per_day: f64,
}

impl Budget {
    /// One residual's share of the budget, as a share of samples.
    fn per_sample(&self) -> f64 {
        self.per_day / RESIDUALS as f64 / self.samples_per_day.max(1.0)
    }
}

/// The clean scores the thresholds are fitted on, in bounded memory: the relaxation residual
/// on the validation part and the history (the network was fitted to the training part, where
/// it is optimistic); the distance to the strata, the sensitivity and the step detector on
/// every clean stream (the distance fitted on the validation part alone, a few hours, raised
/// 1.2 to 2.4 false alarms per day on held-out streams of T2 and T4 once inputs were
/// normalised robustly).
#[derive(Clone, Debug)]
pub struct FitScores {
    relax: Sketch,
    dist: Sketch,
    sens: Sketch,
    /// The step CUSUM's peaks per excursion above zero: the step alarm raises once per
    /// excursion, so its budget is spent on excursions, not on the samples of one.
    step: Excursions,
    /// The decoupling CUSUM's, likewise.
    follow: Excursions,
    /// Samples scored, all streams.
    pub samples: u64,
    /// Rows visited: of the target's parts, of the `--history` recordings.
    pub rows: [usize; 2],
}

impl Default for FitScores {
    fn default() -> Self {
        FitScores {
            relax: Sketch::new(),
            dist: Sketch::new(),
            sens: Sketch::new(),
            step: Excursions::default(),
            follow: Excursions::default(),
            samples: 0,
            rows: [0; 2],
        }
    }
}

impl FitScores {
    /// Adds the scores of one warmed-up sample of `part`.
    pub fn add(&mut self, s: &Scores, part: Part) {
        if part != Part::Training {
            self.relax.add(f64::from(s.relax_q16).abs());
        }
        self.dist.add((s.ood_sq as f64).sqrt());
        self.sens.add(f64::from(s.sensitivity_q16));
        self.step.add(f64::from(s.step_q8));
        self.follow.add(f64::from(s.follow_q8));
        self.samples += 1;
    }

    /// Closes the CUSUMs' excursions under way (at a stream's end).
    pub fn end_of_excursion(&mut self) {
        self.step.close();
        self.follow.close();
    }

    /// The scores of blob `bytes` on every warmed-up row of the clean `streams`.
    pub fn of(bytes: &[u8], streams: &CleanStreams<'_>) -> Result<FitScores, ExportError> {
        let mut fit = FitScores::default();
        streams.visit(|series, rows, part| {
            fit.rows[usize::from(part == Part::History)] += rows.len();
            each_output(bytes, series, rows, |_, out| {
                if let Some(o) =
                    out.filter(|o| o.confidence != firmware_core::Confidence::WarmingUp)
                {
                    fit.add(&o.scores, part);
                }
            })?;
            fit.end_of_excursion();
            Ok(())
        })?;
        Ok(fit)
    }
}

/// A CUSUM's excursions above zero: their peaks, and the one under way.
#[derive(Clone, Debug, Default)]
struct Excursions {
    peaks: Sketch,
    open: f64,
}

impl Excursions {
    /// One sample's CUSUM value.
    fn add(&mut self, v: f64) {
        if v > 0.0 {
            self.open = self.open.max(v);
        } else {
            self.close();
        }
    }

    /// Closes the excursion under way (at its return to zero or a stream's end).
    fn close(&mut self) {
        if self.open > 0.0 {
            self.peaks.add(self.open);
            self.open = 0.0;
        }
    }

    /// The CUSUM level for a budget of `p` raises per sample over `samples` samples, held in
    /// `lo..=hi`, and the raises per sample the fitted tail expects at it: the budget's share
    /// of samples is a share `samples / excursions` times larger of excursions.
    fn level(&self, p: f64, samples: u64, margin: f64, (lo, hi): (f64, f64)) -> (f64, f64) {
        let per_excursion = samples as f64 / (self.peaks.len() as f64).max(1.0);
        let level = budget_level(&self.peaks, (p * per_excursion).min(1.0), margin)
            .map_or(0.0, |(t, _)| t)
            .clamp(lo, hi);
        let rate = self
            .peaks
            .tail()
            .map_or(0.0, |t| t.rate(level) / per_excursion);
        (level, rate)
    }
}

/// What the thresholds expect on clean streams like the ones they were fitted on: raise events
/// per day per residual (relaxation, monotonicity, distance, step, decoupling), from each one's fitted tail
/// at its threshold. An upper bound for the first three, which need [`RAISE_AFTER`]
/// consecutive samples over threshold to raise.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Expected {
    /// Per residual, raise events per day.
    pub per_day: [f64; RESIDUALS],
    /// Hours of clean stream the thresholds were fitted on.
    pub hours: f64,
    /// The margin used ([`margin`]).
    pub margin: f64,
}

impl Expected {
    /// All residuals together, per day.
    pub fn total(&self) -> f64 {
        self.per_day.iter().sum()
    }
}

/// One residual's threshold on clean `values` (larger is worse): the level the budget's
/// share `p` extrapolates to ([`Sketch::tail_level`]), at least the level that share of the
/// clean values exceeds (on a stream shorter than one budgeted alarm, its largest value: a
/// clean value it reached never alarms; on a longer one, no more of its values than the budget
/// allows), then `margin` times as far from the median (for what the fitting streams cannot
/// show); with the rate the fitted tail gives at it.
fn budget_level(values: &Sketch, p: f64, margin: f64) -> Option<(f64, f64)> {
    let top = values.max();
    if !top.is_finite() {
        return None;
    }
    let seen = values.quantile(1.0 - p);
    let mid = values.quantile(0.5);
    let tail = values.tail();
    let level = tail.and_then(|t| t.level(p)).map_or(seen, |l| l.max(seen));
    let threshold = mid + margin * (level - mid);
    Some((threshold, tail.map_or(0.0, |t| t.rate(threshold))))
}

/// Thresholds for `budget` (`budget_level` of each residual of `fit`: relaxation |r|, the
/// distance to the strata, the sensitivity's drop below its median, per probe, and the step
/// detector's CUSUM on its excursions' peaks, held in [`step_level_bounds`], and the
/// decoupling detector's likewise, held in [`follow_level_bounds`]), with what they expect;
/// every other field (scales, probe interval, the detectors' parameters) is the provisional
/// blob's.
pub fn thresholds(
    fit: &FitScores,
    provisional: &Monitors<'static>,
    budget: &Budget,
) -> (Monitors<'static>, Expected) {
    let p = budget.per_sample();
    let hours = fit.samples as f64 / budget.samples_per_day.max(1.0) * 24.0;
    let margin = margin(hours);
    let s_mid = fit.sens.quantile(0.5);
    let drop = fit.sens.reflected(s_mid);
    // A probe's value stands for `probe_every` samples: one low probe is one raise.
    let probe_every = f64::from(provisional.probe_every.max(1));
    let none = |t: f64| (t, 0.0);
    let (relax_t, relax_r) =
        budget_level(&fit.relax, p, margin).unwrap_or(none(f64::from(i32::MAX)));
    let (drop_t, sens_r) = budget_level(&drop, p * probe_every, margin).unwrap_or(none(f64::MAX));
    // A slope that never varies on the clean streams (a linear correction) would put the
    // threshold at the slope itself: a drop counts from [`MIN_SENSITIVITY_DROP`] of it.
    let drop_t = drop_t.max(MIN_SENSITIVITY_DROP * s_mid.abs());
    let (dist_t, dist_r) = budget_level(&fit.dist, p, margin).unwrap_or(none(1e9));
    let (step_t, step_r) = fit
        .step
        .level(p, fit.samples, margin, step_level_bounds(hours));
    let (follow_t, follow_r) = fit
        .follow
        .level(p, fit.samples, margin, follow_level_bounds(hours));
    let per_day = budget.samples_per_day;
    let expected = Expected {
        per_day: [
            relax_r * per_day,
            sens_r * per_day / probe_every,
            dist_r * per_day,
            step_r * per_day,
            follow_r * per_day,
        ],
        hours,
        margin,
    };
    let monitors = Monitors {
        relax_q16: relax_t.clamp(1.0, f64::from(i32::MAX)) as i32,
        sensitivity_min_q16: if s_mid.is_finite() {
            s_mid - drop_t
        } else {
            f64::MIN
        }
        .clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32,
        ood_sq: (dist_t * dist_t).min(u64::MAX as f64) as u64,
        raise_after: RAISE_AFTER,
        clear_after: CLEAR_AFTER,
        step_h_q8: step_t.min(f64::from(i32::MAX)) as i32,
        follow_h_q8: follow_t.min(f64::from(i32::MAX)) as i32,
        ..*provisional
    };
    (monitors, expected)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_margin_and_the_step_floor_shrink_with_the_hours_and_the_cap_holds() {
        assert_eq!(margin(6.0), THRESHOLD_MARGIN);
        assert_eq!(margin(MARGIN_HOURS), THRESHOLD_MARGIN);
        assert!((margin(4.0 * MARGIN_HOURS) - 1.25).abs() < 1e-12);
        assert_eq!(
            step_level_bounds(12.0),
            (f64::from(STEP_MIN_H_Q8), f64::from(STEP_MAX_H_Q8))
        );
        let (lo, hi) = step_level_bounds(4.0 * MARGIN_HOURS);
        assert_eq!(
            (lo, hi),
            (f64::from(STEP_MIN_H_Q8) / 2.0, f64::from(STEP_MAX_H_Q8))
        );
    }

    /// Clean scores: a CUSUM that leaves zero in `excursions` excursions of three samples
    /// with peaks `peak(i)`, over `samples` samples.
    fn scored(samples: u64, excursions: u64, peak: impl Fn(u64) -> i32) -> FitScores {
        let mut fit = FitScores::default();
        let every = samples / excursions.max(1);
        for i in 0..samples {
            let (e, at) = (i / every, i % every);
            let step_q8 = if at < 3 && e < excursions {
                peak(e) / (3 - at as i32)
            } else {
                0
            };
            fit.add(
                &Scores {
                    relax_q16: 100,
                    sensitivity_q16: 65536,
                    ood_sq: 4,
                    step_q8,
                    follow_q8: 0,
                    stratum: 0,
                },
                Part::History,
            );
        }
        fit.end_of_excursion();
        fit
    }

    #[test]
    fn the_step_level_spends_the_budget_on_excursions_not_on_their_samples() {
        let budget = Budget {
            per_day: 1.0,
            samples_per_day: 43_200.0,
        };
        let provisional = firmware_core::model::Monitors::default();
        // Ten days, one excursion an hour, peaks spread from 1 to 8 sigma: a quarter of a
        // raise a day is 2.5 of the 240 excursions, so the level sits near the third highest
        // peak (times the margin), not at the highest, and never outside the bounds.
        let fit = scored(432_000, 240, |e| 256 + (e as i32 * 7 * 256) / 239);
        assert_eq!(fit.step.peaks.len(), 240);
        let (m, expected) = thresholds(&fit, &provisional, &budget);
        let (lo, hi) = step_level_bounds(240.0);
        let level = f64::from(m.step_h_q8);
        assert!(level >= lo && level <= hi, "{level}");
        assert!(level < 8.0 * 256.0 * expected.margin, "{level}");
        assert!(expected.per_day[3] <= 0.2 + 1e-9, "{expected:?}");
        // A few hours of a calm line: the floor.
        let calm = scored(7_200, 2, |_| 256);
        let (m, _) = thresholds(&calm, &provisional, &budget);
        assert_eq!(m.step_h_q8, STEP_MIN_H_Q8);
        // A maintenance reset in a short part would set the level at its peak: the cap.
        let reset = scored(7_200, 1, |_| 40 * 256);
        let (m, _) = thresholds(&reset, &provisional, &budget);
        assert_eq!(m.step_h_q8, STEP_MAX_H_Q8);
    }
}
