//! Cross-fitted early stopping: the network's values on each validation fold from a
//! checkpoint that fold did not choose.
//!
//! Early stopping and the weight grid keep the checkpoint that scores lowest on every
//! validation reference, so its residuals there are smaller than on rows it was not chosen
//! on, and an interval fitted on them is too narrow. Here fold `k`'s values come from the
//! checkpoint (of every pass of every final-phase stage, every cell) that scores lowest on the
//! *other* validation folds; the interval of a shipped network is sized by those residuals
//! (`select::scaled_base`, docs/design.md 5.3). The shipped network stays the one best on
//! all folds, and selection still scores it by its own values: scored by these, it shipped
//! less often and the short cuts lost more than they gained (docs/real-data.md). The picks
//! live in the checkpoint's state, so a resumed run picks as an uninterrupted one.

use serde::{Deserialize, Serialize};
use std::ops::Range;

/// The best checkpoint so far for one fold, judged without it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Pick {
    /// Its score on the other folds (RMSE plus the monotonicity penalty).
    pub score: f64,
    /// Its values on the fold's rows.
    pub values: Vec<f32>,
}

/// One pick per validation fold (None until a pass could be judged without that fold).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CrossFit {
    /// Per fold, in time order.
    pub picks: Vec<Option<Pick>>,
}

impl CrossFit {
    /// Takes one validation pass: `values` and `errors` (value minus reference) on the
    /// validation rows, cut by `folds` (index ranges into them), and the pass's
    /// label-free `penalty`. Fold `k` keeps the pass if its score without fold `k` is lower
    /// than its pick's (the earlier pass on a tie). One fold: nothing to judge by.
    pub fn take(&mut self, folds: &[Range<usize>], values: &[f32], errors: &[f64], penalty: f64) {
        if folds.len() < 2 {
            return;
        }
        self.picks.resize(folds.len(), None);
        let squares: Vec<f64> = folds
            .iter()
            .map(|f| errors[f.clone()].iter().map(|e| e * e).sum())
            .collect();
        let total: f64 = squares.iter().sum();
        for (k, fold) in folds.iter().enumerate() {
            let rows = errors.len() - fold.len();
            if rows == 0 {
                continue;
            }
            let score = ((total - squares[k]).max(0.0) / rows as f64).sqrt() + penalty;
            if self.picks[k].as_ref().is_none_or(|p| score < p.score) {
                self.picks[k] = Some(Pick {
                    score,
                    values: values[fold.clone()].to_vec(),
                });
            }
        }
    }

    /// The cross-fitted values on the `n` validation rows (NaN on a fold without a pick);
    /// empty when no fold has one.
    pub fn values(&self, folds: &[Range<usize>], n: usize) -> Vec<f32> {
        if self.picks.iter().all(Option::is_none) {
            return Vec::new();
        }
        let mut out = vec![f32::NAN; n];
        for (fold, pick) in folds.iter().zip(&self.picks) {
            if let Some(p) = pick {
                out[fold.clone()].copy_from_slice(&p.values);
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_fold_takes_the_pass_best_without_it() {
        let folds = [0..2, 2..4];
        let mut cf = CrossFit::default();
        // Pass A: perfect on fold 0, bad on fold 1. Pass B: the reverse, less so.
        cf.take(&folds, &[1.0; 4], &[0.0, 0.0, 3.0, 3.0], 0.0);
        cf.take(&folds, &[2.0; 4], &[3.0, 3.0, 0.5, 0.5], 0.0);
        // Fold 0 is judged on fold 1, where B is best; fold 1 on fold 0, where A is.
        assert_eq!(cf.values(&folds, 4), vec![2.0, 2.0, 1.0, 1.0]);
        // The penalty counts against a pass (0 + 0.5 ties B's 0.5: the earlier stays).
        cf.take(&folds, &[3.0; 4], &[0.0; 4], 0.5);
        assert_eq!(cf.values(&folds, 4), vec![2.0, 2.0, 1.0, 1.0]);
        // A pass better than B on fold 1 and worse than A on fold 0 replaces B only.
        cf.take(&folds, &[4.0; 4], &[0.1; 4], 0.0);
        assert_eq!(cf.values(&folds, 4), vec![4.0, 4.0, 1.0, 1.0]);
        // One fold: no pass can be judged without it.
        let mut one = CrossFit::default();
        one.take(&[0..4], &[1.0; 4], &[0.0; 4], 0.0);
        assert!(one.values(&[0..4], 4).is_empty());
    }
}
