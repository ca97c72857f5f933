//! Rolling-origin (forward-chaining) cross-validation over the referenced rows a run may use.
//!
//! With a few dozen references, one validation slice decides by noise, and a record that
//! drifts rewards whatever fits its last weeks. So every referenced row before the test part
//! (the training labels, then every validation reference) is cut into folds in time order; a
//! candidate is fitted on the folds before fold `k` and scored on fold `k`, for every `k` but
//! the first. A candidate's score is the weighted mean of its fold RMSEs with its standard
//! error, which [`crate::select::choose`] and [`crate::classical::selected_channels`] read. No fold straddles the border between
//! the training and the validation part: the network has learnt from the training labels, so
//! only the folds of the validation part are out of sample for it.

use serde::{Deserialize, Serialize};

/// Fewest rows a fold holds (a part with fewer rows is one fold).
pub const MIN_FOLD_ROWS: usize = 5;

/// Most folds a part (training, validation) is cut into.
pub const MAX_FOLDS_PER_PART: usize = 5;

/// Referenced rows in time order, cut into folds.
#[derive(Clone, Debug, PartialEq)]
pub struct Folds {
    /// Row indices of the series, ascending.
    pub rows: Vec<usize>,
    /// Fold `k` is `rows[bounds[k]..bounds[k + 1]]`.
    bounds: Vec<usize>,
    /// Index of the first fold of the validation part (= the fold count when it has none).
    first_validation: usize,
}

/// Cuts `n` items into at most [`MAX_FOLDS_PER_PART`] near-equal folds of at least
/// [`MIN_FOLD_ROWS`] (one fold when `n` is smaller; none when `n` is 0); returns the sizes.
fn cut(n: usize) -> Vec<usize> {
    if n == 0 {
        return Vec::new();
    }
    let k = (n / MIN_FOLD_ROWS).clamp(1, MAX_FOLDS_PER_PART);
    (0..k).map(|i| (i + 1) * n / k - i * n / k).collect()
}

impl Folds {
    /// Folds over the training part's labelled rows followed by the validation part's
    /// referenced rows (each ascending, every training row before every validation row).
    pub fn new(train: &[usize], validation: &[usize]) -> Folds {
        let mut bounds = vec![0];
        for size in cut(train.len()) {
            bounds.push(bounds.last().copied().unwrap_or(0) + size);
        }
        let first_validation = bounds.len() - 1;
        for size in cut(validation.len()) {
            bounds.push(bounds.last().copied().unwrap_or(0) + size);
        }
        Folds {
            rows: train.iter().chain(validation).copied().collect(),
            bounds,
            first_validation,
        }
    }

    /// Number of folds.
    pub fn count(&self) -> usize {
        self.bounds.len() - 1
    }

    /// Index range into [`Folds::rows`] of fold `k`.
    pub fn span(&self, k: usize) -> std::ops::Range<usize> {
        self.bounds[k]..self.bounds[k + 1]
    }

    /// Rows of fold `k`.
    pub fn fold(&self, k: usize) -> &[usize] {
        &self.rows[self.span(k)]
    }

    /// Rows of every fold before `k` (what a candidate scored on fold `k` is fitted on).
    pub fn before(&self, k: usize) -> &[usize] {
        &self.rows[..self.bounds[k]]
    }

    /// Folds a refitted candidate is scored on: every fold with one before it.
    pub fn scored(&self) -> std::ops::Range<usize> {
        1.min(self.count())..self.count()
    }

    /// Folds of the validation part (out of sample for the network too), never the first.
    pub fn validation(&self) -> std::ops::Range<usize> {
        self.first_validation.max(1).min(self.count())..self.count()
    }
}

/// A candidate's cross-validated score: its RMSE on each scored fold, their weighted mean and
/// the standard error of that mean. A fold weighs as many rows as its candidate was fitted on:
/// a fold scored by a fit on a tenth of the rows says less about the shipped fit, made on all
/// of them, than one scored by a fit on nine tenths.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CvScore {
    /// Index of the first fold scored.
    pub first_fold: usize,
    /// RMSE on each scored fold, in time order.
    #[serde(deserialize_with = "crate::stats::nan_as_null::many")]
    pub folds: Vec<f64>,
    /// Weight of each fold (the rows its fit learnt from).
    #[serde(default)]
    pub weights: Vec<f64>,
    /// Weighted mean of `folds`.
    #[serde(deserialize_with = "crate::stats::nan_as_null::one")]
    pub mean: f64,
    /// Standard error of `mean` (0 for one fold).
    #[serde(deserialize_with = "crate::stats::nan_as_null::one")]
    pub se: f64,
}

/// Weighted mean of `v` with `w` (empty `w`: equal weights) and its standard error, with
/// Kish's effective count of values (NaN mean when empty, 0 error for one value).
pub fn mean_se(v: &[f64], w: &[f64]) -> (f64, f64) {
    let weight = |i: usize| w.get(i).copied().unwrap_or(1.0);
    let total: f64 = (0..v.len()).map(weight).sum();
    if v.is_empty() || total <= 0.0 {
        return (f64::NAN, f64::NAN);
    }
    let mean = (0..v.len()).map(|i| weight(i) * v[i]).sum::<f64>() / total;
    let n_eff = total * total / (0..v.len()).map(|i| weight(i).powi(2)).sum::<f64>();
    if n_eff <= 1.0 + 1e-9 {
        return (mean, 0.0);
    }
    let var = (0..v.len())
        .map(|i| weight(i) * (v[i] - mean).powi(2))
        .sum::<f64>()
        / total
        * n_eff
        / (n_eff - 1.0);
    (mean, (var / n_eff).sqrt())
}

impl CvScore {
    /// The score of out-of-fold values `oof` (one per position of `folds.rows`, NaN where not
    /// predicted) against `reference` on the folds `which`.
    pub fn of(
        folds: &Folds,
        oof: &[f64],
        reference: &[f64],
        which: std::ops::Range<usize>,
    ) -> CvScore {
        let first_fold = which.start;
        let per_fold: Vec<f64> = which
            .clone()
            .map(|k| crate::stats::rmse_of(folds.span(k).map(|i| oof[i] - reference[i])))
            .collect();
        let weights: Vec<f64> = which.map(|k| folds.before(k).len() as f64).collect();
        let (mean, se) = mean_se(&per_fold, &weights);
        CvScore {
            first_fold,
            folds: per_fold,
            weights,
            mean,
            se,
        }
    }

    /// Weighted mean and standard error of this score's excess over `other`'s, fold by fold
    /// (both on the same folds).
    pub fn excess_over(&self, other: &CvScore) -> (f64, f64) {
        let d: Vec<f64> = self
            .folds
            .iter()
            .zip(&other.folds)
            .map(|(a, b)| a - b)
            .collect();
        mean_se(&d, &self.weights)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn folds_follow_time_and_never_straddle_the_parts() {
        let train: Vec<usize> = (0..144).map(|i| i * 30).collect();
        let validation: Vec<usize> = (0..24).map(|i| 4320 + i * 30).collect();
        let f = Folds::new(&train, &validation);
        assert_eq!(f.count(), 5 + 4);
        assert_eq!(f.validation(), 5..9);
        assert_eq!(f.scored(), 1..9);
        for k in 0..f.count() {
            let rows = f.fold(k);
            assert!(rows.len() >= MIN_FOLD_ROWS);
            assert!(
                rows.iter().all(|&r| r < 4320) || rows.iter().all(|&r| r >= 4320),
                "fold {k} straddles"
            );
            assert!(f.before(k).iter().all(|&r| r < rows[0]));
        }
        assert_eq!(f.rows.len(), 168);
        // Few rows: one fold per part; no validation: nothing out of sample for the network.
        let f = Folds::new(&[1, 2, 3], &[9]);
        assert_eq!((f.count(), f.validation(), f.scored()), (2, 1..2, 1..2));
        let f = Folds::new(&[1, 2, 3, 4, 5, 6, 7, 8, 9, 10], &[]);
        assert_eq!((f.count(), f.validation()), (2, 2..2));
        assert_eq!(Folds::new(&[], &[]).scored(), 0..0);
    }

    #[test]
    fn scores_are_fold_means_with_their_standard_error() {
        let f = Folds::new(&(0..10).collect::<Vec<_>>(), &(10..20).collect::<Vec<_>>());
        let reference = vec![0.0; 20];
        // Error 1 on the second fold, 3 on the third, 2 on the fourth.
        let oof: Vec<f64> = (0..20)
            .map(|i| match i / 5 {
                0 => f64::NAN,
                1 => 1.0,
                2 => -3.0,
                _ => 2.0,
            })
            .collect();
        let s = CvScore::of(&f, &oof, &reference, f.scored());
        assert_eq!(s.folds, vec![1.0, 3.0, 2.0]);
        // Weighed by the rows fitted on: 5, 10, 15.
        assert_eq!(s.weights, vec![5.0, 10.0, 15.0]);
        assert!((s.mean - (5.0 + 30.0 + 30.0) / 30.0).abs() < 1e-12);
        // Equal weights: the plain mean and standard error.
        let (mean, se) = mean_se(&[1.0, 3.0, 2.0], &[]);
        assert!((mean - 2.0).abs() < 1e-12);
        assert!((se - (1.0f64 / 3.0).sqrt()).abs() < 1e-12);
        assert_eq!(mean_se(&[4.0], &[]), (4.0, 0.0));
        assert_eq!(mean_se(&[4.0, 5.0], &[1.0, 0.0]), (4.0, 0.0));
        let other = CvScore::of(&f, &[0.5; 20], &reference, f.scored());
        let (d, _) = s.excess_over(&other);
        assert!((d - (s.mean - 0.5)).abs() < 1e-12);
    }
}
