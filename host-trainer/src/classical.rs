//! The classical corrections every run is measured against, and that `--method auto` may ship.
//!
//! A neural transfer is only worth shipping where it beats what an instrument engineer would do
//! with the same reference points, so each of these is fitted on exactly the labels the model
//! saw (the target's labelled training rows; the source's referenced training rows for the
//! source fits) and scored on the same validation and test rows. All are one shape, a
//! [`Linear`] map of the current inputs and the principal reading's recent past, in
//! engineering units, so that the host, `predict` and (later) the firmware run them alike:
//!
//! | name | fit |
//! |---|---|
//! | `uncorrected` | the principal reading as the value |
//! | `slope_bias` | `a + b x` on the target labels |
//! | `mlr_labels` | multi-linear in every input channel on the target labels (ridge) |
//! | `mlr_selected` | multi-linear in the channels that forward-chaining cross-validation over the target labels keeps ([`selected_channels`]) |
//! | `source_mlr` | the source's multi-linear fit, unchanged |
//! | `source_mlr_slope_bias` | the source's fit followed by a target `a + b y` |
//! | `pds` | piecewise direct standardisation: the target reading's last [`PDS_TAPS`] samples mapped onto the source reading's scale, then the source's fit |
//!
//! Selection adds two more of the same shape: `classical_blend`, the mean of those that
//! cross-validation cannot tell apart ([`crate::select::blend`]), and `classical_stack`, their
//! convex combination fitted on their out-of-fold values ([`crate::select::stack`]).

use serde::{Deserialize, Serialize};
use std::ops::Range;

use crate::data::Series;
use crate::folds::{CvScore, Folds};
use crate::linalg::NormalEquations;

/// Readings (the current one included) the PDS map combines.
pub const PDS_TAPS: usize = 8;

/// Ridge weight (per row, on standardised features) of the multi-linear and PDS fits: keeps
/// them defined when labels are few or channels collinear, and negligible otherwise.
const RIDGE: f64 = 1e-3;

/// `y = intercept + weights . inputs(t) + lags . principal(t-1 .. t-k)`, engineering units;
/// the principal's history does not reach before the row's gap-free segment (the oldest
/// reading of the segment is repeated).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Linear {
    /// Candidate name (see the module table).
    pub name: String,
    /// Constant term.
    pub intercept: f64,
    /// One weight per input channel (principal, temperature, auxiliaries).
    pub weights: Vec<f64>,
    /// Weights of the principal's previous readings, newest first (PDS only).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub lags: Vec<f64>,
}

impl Linear {
    /// The value at `row` of `series`, whose segment starts at `segment_start`.
    pub fn at(&self, series: &Series, row: usize, segment_start: usize) -> f64 {
        let mut y = self.intercept;
        for (w, ch) in self.weights.iter().zip(&series.inputs) {
            y += w * f64::from(ch[row]);
        }
        let x = series.principal();
        for (k, w) in self.lags.iter().enumerate() {
            y += w * f64::from(x[row.saturating_sub(k + 1).max(segment_start)]);
        }
        y
    }

    /// Values at every row of `range`.
    pub fn predict(&self, series: &Series, range: Range<usize>) -> Vec<f64> {
        let starts = series.segment_starts();
        range.map(|r| self.at(series, r, starts[r])).collect()
    }

    /// The mean of `members` (their values averaged row by row: the weights, lags and
    /// intercepts averaged, a shorter lag list counting as zeros), named `name`.
    pub fn mean_of(name: &str, members: &[&Linear]) -> Linear {
        Linear::weighted_mean_of(name, members, &vec![1.0; members.len()])
    }

    /// The mean of `members` weighted by `weights` (`sum w_i m_i / sum w_i`, term by term, a
    /// shorter lag list counting as zeros), named `name`.
    pub fn weighted_mean_of(name: &str, members: &[&Linear], weights: &[f64]) -> Linear {
        let total: f64 = weights.iter().sum();
        let n = if total > 0.0 { total } else { 1.0 };
        let mean = |at: &dyn Fn(&Linear) -> f64| {
            members
                .iter()
                .zip(weights)
                .map(|(m, w)| w * at(m))
                .sum::<f64>()
                / n
        };
        let mean_of_lists = |list: fn(&Linear) -> &Vec<f64>| {
            let len = members.iter().map(|m| list(m).len()).max().unwrap_or(0);
            (0..len)
                .map(|i| mean(&|m| list(m).get(i).copied().unwrap_or(0.0)))
                .collect()
        };
        Linear {
            name: name.into(),
            intercept: mean(&|m| m.intercept),
            weights: mean_of_lists(|m| &m.weights),
            lags: mean_of_lists(|m| &m.lags),
        }
    }

    /// `a + b * self`.
    fn then_line(&self, name: &str, a: f64, b: f64) -> Linear {
        Linear {
            name: name.into(),
            intercept: a + b * self.intercept,
            weights: self.weights.iter().map(|w| b * w).collect(),
            lags: self.lags.iter().map(|w| b * w).collect(),
        }
    }
}

/// Ridge regression of `y` on the rows of `x` with an unpenalised intercept; features are
/// standardised for the penalty and the result given back in the original units as
/// `(intercept, weights)`. A feature without spread gets weight 0.
pub fn ridge(x: &[Vec<f64>], y: &[f64], ridge: f64) -> (f64, Vec<f64>) {
    let n = y.len().max(1) as f64;
    let d = x.first().map_or(0, Vec::len);
    let mean: Vec<f64> = (0..d)
        .map(|j| x.iter().map(|r| r[j]).sum::<f64>() / n)
        .collect();
    let sd: Vec<f64> = (0..d)
        .map(|j| (x.iter().map(|r| (r[j] - mean[j]).powi(2)).sum::<f64>() / n).sqrt())
        .collect();
    let ym = y.iter().sum::<f64>() / n;
    let z = |r: &[f64], j: usize| {
        if sd[j] > 0.0 {
            (r[j] - mean[j]) / sd[j]
        } else {
            0.0
        }
    };
    let mut ne = NormalEquations::new(d);
    for (r, &yv) in x.iter().zip(y) {
        let zr: Vec<f64> = (0..d).map(|j| z(r, j)).collect();
        ne.add(&zr, yv - ym);
    }
    let w_std = ne
        .solve(|i| ridge * n + if sd[i] > 0.0 { 0.0 } else { 1.0 })
        .unwrap_or_else(|| vec![0.0; d]);
    let weights: Vec<f64> = (0..d)
        .map(|j| if sd[j] > 0.0 { w_std[j] / sd[j] } else { 0.0 })
        .collect();
    let intercept = ym - weights.iter().zip(&mean).map(|(w, m)| w * m).sum::<f64>();
    (intercept, weights)
}

/// Least-squares line `y = a + b x` as `(a, b)` ([`crate::stats::ols`]); `b = 1` and the
/// offset of the means when `x` has no spread.
pub fn line_fit(x: &[f64], y: &[f64]) -> (f64, f64) {
    let (slope, intercept) = crate::stats::ols(x, y);
    if slope.is_finite() {
        return (intercept, slope);
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    (mean(y) - mean(x), 1.0)
}

fn references(s: &Series, rows: &[usize]) -> Vec<f64> {
    rows.iter()
        .map(|&r| f64::from(s.reference[r].unwrap_or(0.0)))
        .collect()
}

/// Fits every classical candidate: the source fits on the source's referenced `source_rows`,
/// the target fits on the target's labelled `labels` (rows with a reference).
pub fn fit_all(
    source: &Series,
    source_rows: &[usize],
    target: &Series,
    labels: &[usize],
) -> Vec<Linear> {
    let channels = target.channels();
    let one_hot = |j: usize, w: f64| {
        (0..channels)
            .map(|c| if c == j { w } else { 0.0 })
            .collect()
    };
    let y = references(target, labels);
    let x0: Vec<f64> = labels
        .iter()
        .map(|&r| f64::from(target.principal()[r]))
        .collect();
    let (a, b) = line_fit(&x0, &y);
    let all: Vec<usize> = (0..channels).collect();
    let source_mlr = mlr_on("source_mlr", source, source_rows, &all);
    let on_labels = source_mlr.predict_rows(target, labels);
    let (sa, sb) = line_fit(&on_labels, &y);
    vec![
        Linear {
            name: "uncorrected".into(),
            intercept: 0.0,
            weights: one_hot(0, 1.0),
            lags: Vec::new(),
        },
        Linear {
            name: "slope_bias".into(),
            intercept: a,
            weights: one_hot(0, b),
            lags: Vec::new(),
        },
        mlr_on("mlr_labels", target, labels, &all),
        mlr_on(
            "mlr_selected",
            target,
            labels,
            &selected_channels(target, labels),
        ),
        source_mlr.then_line("source_mlr_slope_bias", sa, sb),
        fit_pds(source, source_rows, target, labels, &source_mlr),
        source_mlr,
    ]
}

/// The ridge multi-linear fit of the references at `rows` on the input `channels` of `s`
/// (every other channel weighs 0).
fn mlr_on(name: &str, s: &Series, rows: &[usize], channels: &[usize]) -> Linear {
    let x: Vec<Vec<f64>> = rows
        .iter()
        .map(|&r| {
            channels
                .iter()
                .map(|&c| f64::from(s.inputs[c][r]))
                .collect()
        })
        .collect();
    let (intercept, kept) = ridge(&x, &references(s, rows), RIDGE);
    let mut weights = vec![0.0; s.channels()];
    for (&c, w) in channels.iter().zip(kept) {
        weights[c] = w;
    }
    Linear {
        name: name.into(),
        intercept,
        weights,
        lags: Vec::new(),
    }
}

/// Forward-chaining cross-validated RMSE ([`CvScore`]) of the multi-linear fit on `channels`
/// over `folds` (references `truth` at its rows): each fold predicted by the fit on the folds
/// before it. None when the folds are fewer than two.
fn chained_score(s: &Series, folds: &Folds, truth: &[f64], channels: &[usize]) -> Option<f64> {
    if folds.scored().is_empty() {
        return None;
    }
    let mut oof = vec![f64::NAN; folds.rows.len()];
    for k in folds.scored() {
        let fit = mlr_on("", s, folds.before(k), channels);
        oof[folds.span(k)].copy_from_slice(&fit.predict_rows(s, folds.fold(k)));
    }
    Some(CvScore::of(folds, &oof, truth, folds.scored()).mean)
}

/// The channels `mlr_selected` fits on: the principal reading, then, one at a time, the
/// channel whose addition lowers its forward-chained score the most, until no addition lowers it.
/// A channel that drifts with time (an ambient temperature over one season) fits the labels'
/// drift and extrapolates it beyond them; scoring each fit on references later than its own
/// keeps such a channel out unless it predicts forward. The principal alone when the rows
/// are too few to score (fewer than two folds). Run inside each fold of the run's own
/// cross-validation, so the choice is never scored on the rows that made it.
pub fn selected_channels(s: &Series, rows: &[usize]) -> Vec<usize> {
    let folds = Folds::new(rows, &[]);
    let truth = references(s, &folds.rows);
    let score = |channels: &[usize]| chained_score(s, &folds, &truth, channels);
    let mut kept = vec![0];
    let Some(mut best) = score(&kept) else {
        return kept;
    };
    loop {
        let trial = (1..s.channels())
            .filter(|c| !kept.contains(c))
            .filter_map(|c| {
                let mut with = kept.clone();
                with.push(c);
                score(&with).map(|v| (v, c))
            })
            .min_by(|a, b| a.0.total_cmp(&b.0));
        match trial {
            // Lower by more than rounding: an exact fit stays as it is.
            Some((score, c)) if score < best * (1.0 - 1e-9) => {
                best = score;
                kept.push(c);
            }
            _ => return kept,
        }
    }
}

impl Linear {
    /// Values at the given rows.
    pub fn predict_rows(&self, series: &Series, rows: &[usize]) -> Vec<f64> {
        let starts = series.segment_starts();
        rows.iter()
            .map(|&r| self.at(series, r, starts[r]))
            .collect()
    }
}

/// PDS (see the module doc). Classical PDS needs the same standard samples measured on both
/// instruments; a co-location record has none, so the "standard" source reading of a labelled
/// target row is the source sensor's own line (reading against reference, fitted on the
/// source's referenced training rows) evaluated at that row's reference value.
fn fit_pds(
    source: &Series,
    source_rows: &[usize],
    target: &Series,
    labels: &[usize],
    source_mlr: &Linear,
) -> Linear {
    let reading: Vec<f64> = source_rows
        .iter()
        .map(|&r| f64::from(source.principal()[r]))
        .collect();
    let (o, g) = line_fit(&references(source, source_rows), &reading);
    let starts = target.segment_starts();
    let x = target.principal();
    let windows: Vec<Vec<f64>> = labels
        .iter()
        .map(|&r| {
            (0..PDS_TAPS)
                .map(|k| f64::from(x[r.saturating_sub(k).max(starts[r])]))
                .collect()
        })
        .collect();
    let standard: Vec<f64> = references(target, labels)
        .iter()
        .map(|v| o + g * v)
        .collect();
    let (bias, taps) = ridge(&windows, &standard, RIDGE);
    // y = c + w0 (bias + taps . window) + sum_{j>0} wj xj.
    let w0 = source_mlr.weights[0];
    let mut weights = source_mlr.weights.clone();
    weights[0] = w0 * taps[0];
    Linear {
        name: "pds".into(),
        intercept: source_mlr.intercept + w0 * bias,
        weights,
        lags: taps[1..].iter().map(|t| w0 * t).collect(),
    }
}

/// The classical corrections `--method auto` trains its network on top of: on the target
/// the one with the lowest RMSE on the referenced validation rows (fitted on the training
/// labels, before any network exists), on the source the source's own multi-linear fit.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ResidualBases {
    /// Subtracted from the source's references.
    pub source: Linear,
    /// Subtracted from the target's references; the shipped value adds it back.
    pub target: Linear,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::Categorical;
    use std::path::PathBuf;

    /// A three-channel series whose reference is `2 + 3 x0 - x1` (plus `noise * x2` where
    /// `x2` is a nuisance channel).
    fn series(n: usize, gain: f32, offset: f32) -> Series {
        let x1: Vec<f32> = (0..n).map(|i| ((i * 7) % 13) as f32 / 13.0).collect();
        let truth: Vec<f32> = (0..n).map(|i| ((i * 5) % 17) as f32 / 4.0).collect();
        let reference: Vec<f32> = truth.iter().zip(&x1).map(|(t, a)| t - a).collect();
        // Reading x0 with the reference = 2 + 3 x0 - x1 on the source scale.
        let x0: Vec<f32> = truth
            .iter()
            .map(|t| gain * ((t - 2.0) / 3.0) + offset)
            .collect();
        Series {
            source: PathBuf::from("x.csv"),
            time_s: (0..n).map(|i| i as f64).collect(),
            dt_s: 1.0,
            channel_names: vec!["x0".into(), "x1".into(), "x2".into()],
            inputs: vec![x0, x1, (0..n).map(|i| (i % 3) as f32).collect()],
            reference: reference.into_iter().map(Some).collect(),
            strata: Categorical {
                names: vec!["a".into()],
                codes: vec![0; n],
            },
            strata_derived: true,
            device: None,
            segments: vec![0..n],
            rows_without_inputs: 0,
        }
    }

    fn by_name<'a>(fits: &'a [Linear], name: &str) -> &'a Linear {
        fits.iter().find(|f| f.name == name).unwrap()
    }

    #[test]
    fn each_fit_recovers_what_it_can_see() {
        let source = series(400, 1.0, 0.0);
        let target = series(400, 0.5, 0.3);
        let rows: Vec<usize> = (0..400).collect();
        let labels: Vec<usize> = (0..400).step_by(9).collect();
        let fits = fit_all(&source, &rows, &target, &labels);
        let names: Vec<&str> = fits.iter().map(|f| f.name.as_str()).collect();
        assert_eq!(
            names,
            [
                "uncorrected",
                "slope_bias",
                "mlr_labels",
                "mlr_selected",
                "source_mlr_slope_bias",
                "pds",
                "source_mlr"
            ]
        );
        let rmse = |f: &Linear, s: &Series| {
            let p = f.predict(s, 0..s.len());
            let e: f64 = p
                .iter()
                .zip(&s.reference)
                .map(|(a, b)| (a - f64::from(b.unwrap())).powi(2))
                .sum::<f64>();
            (e / s.len() as f64).sqrt()
        };
        // The source's own fit is exact on the source, wrong on the rescaled target.
        assert!(rmse(by_name(&fits, "source_mlr"), &source) < 0.02);
        assert!(rmse(by_name(&fits, "source_mlr"), &target) > 0.5);
        // Multi-linear on the target labels is exact; the source fit re-lined is close.
        assert!(rmse(by_name(&fits, "mlr_labels"), &target) < 0.02);
        // Forward-chained selection keeps the channel the reference depends on and leaves
        // out the nuisance, with the same exact fit.
        assert_eq!(selected_channels(&target, &labels), [0, 1]);
        let selected = by_name(&fits, "mlr_selected");
        assert!(rmse(selected, &target) < 0.02 && selected.weights[2] == 0.0);
        // Too few rows to score a fold: the principal alone.
        assert_eq!(selected_channels(&target, &labels[..6]), [0]);
        assert!(rmse(by_name(&fits, "source_mlr_slope_bias"), &target) < 0.5);
        // PDS maps the target reading onto the source's scale through the source's own
        // reading-on-reference line, which x1 confounds here: better than the source fit
        // unchanged, not exact.
        let pds = rmse(by_name(&fits, "pds"), &target);
        assert!(
            pds < 0.5 * rmse(by_name(&fits, "source_mlr"), &target),
            "{pds}"
        );
        // A line in x0 alone cannot see x1.
        let sb = rmse(by_name(&fits, "slope_bias"), &target);
        assert!(sb > 0.1 && sb < rmse(by_name(&fits, "uncorrected"), &target));
    }

    #[test]
    fn ridge_and_line_fit_recover_exact_relations() {
        let x: Vec<Vec<f64>> = (0..50)
            .map(|i| vec![i as f64, ((i * 3) % 7) as f64, 5.0])
            .collect();
        let y: Vec<f64> = x.iter().map(|r| 1.0 + 2.0 * r[0] - 0.5 * r[1]).collect();
        let (c, w) = ridge(&x, &y, 0.0);
        assert!((c - 1.0).abs() < 1e-9 && (w[0] - 2.0).abs() < 1e-9 && (w[1] + 0.5).abs() < 1e-9);
        assert_eq!(w[2], 0.0, "a constant feature gets no weight");
        assert_eq!(line_fit(&[2.0, 2.0], &[1.0, 3.0]), (0.0, 1.0));
    }

    #[test]
    fn a_mean_of_corrections_is_their_mean_value_on_every_row() {
        let s = series(40, 1.5, 2.0);
        let line = Linear {
            name: "slope_bias".into(),
            intercept: 1.0,
            weights: vec![2.0, 0.0, 0.0],
            lags: Vec::new(),
        };
        let pds = Linear {
            name: "pds".into(),
            intercept: -3.0,
            weights: vec![0.5, 1.0, -1.0],
            lags: vec![0.25, -0.5],
        };
        let mean = Linear::mean_of("classical_blend", &[&line, &pds]);
        assert_eq!(mean.lags, vec![0.125, -0.25]);
        let starts = s.segment_starts();
        for r in 0..s.len() {
            let each = (line.at(&s, r, starts[r]) + pds.at(&s, r, starts[r])) / 2.0;
            assert!((mean.at(&s, r, starts[r]) - each).abs() < 1e-9, "row {r}");
        }
    }
}
