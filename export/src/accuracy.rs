//! The integer engine against the float model on rows of the run's target: what `verify`
//! reports on the test part and `export` checks on the validation part before it writes a
//! blob.

use serde::Serialize;

use firmware_core::Output;
use host_trainer::pipeline;
use host_trainer::stats::quantile;
use host_trainer::train::predict::predict;

use crate::loaded::LoadedRun;

/// `rmse_int` may exceed `rmse_float` by this factor at most.
pub const MAX_RMSE_RATIO: f64 = 1.02;
/// The 99th percentile of |float - int| may not exceed this share of the standard deviation of
/// the float values (or of the references, when they spread more) on the compared rows: about
/// 0.02 units on the simulator's lines, whose values spread 1.2 units; the integer path's
/// precision is relative to the signal's scale.
pub const MAX_P99_SHARE: f64 = 0.016;

/// What the run ships on `rows` of its target, in float, with `model` as its network: the
/// network, a classical correction, or a network on top of one.
pub fn float_values(
    run: &LoadedRun,
    model: &host_trainer::model::PiLongNet,
    rows: std::ops::Range<usize>,
) -> Vec<f64> {
    match &run.info().selection {
        Some(sel) => {
            pipeline::shipped_values(
                pipeline::Trained {
                    info: run.info(),
                    model,
                    norm: run.norm(),
                    device: run.device(),
                },
                &sel.shipped,
                (&run.target, &run.prep),
                rows,
                pipeline::Sensitivity::Skip,
            )
            .0
        }
        None => predict(
            model,
            &run.prep,
            rows,
            run.sensor,
            None,
            false,
            run.device(),
        )
        .y
        .iter()
        .map(|&y| f64::from(run.norm().denormalize_reference(y)))
        .collect(),
    }
}

/// The integer engine's outputs against the float values on some rows of the target.
#[derive(Clone, Debug, Serialize)]
pub struct Accuracy {
    /// Rows with a reference value.
    pub labelled_rows: usize,
    /// RMSE of the float values against the references.
    pub rmse_float: f64,
    /// RMSE of the engine.
    pub rmse_int: f64,
    /// 99th percentile of |float - int|.
    pub p99_abs_diff: f64,
    /// RMS of float - int over every compared row (labelled or not).
    pub rms_diff: f64,
    /// Largest |float - int|.
    pub max_abs_diff: f64,
    /// [`MAX_P99_SHARE`] of the float values' (or the references') standard deviation.
    pub p99_bound: f64,
    /// Mean of int - float.
    pub mean_diff: f64,
    /// Rows the engine refused.
    pub refused_rows: usize,
}

impl Accuracy {
    /// Compares `ints` (the engine's outputs on `rows`) with `float` (the same rows).
    pub fn of(
        run: &LoadedRun,
        float: &[f64],
        ints: &[Option<Output>],
        rows: std::ops::Range<usize>,
    ) -> Accuracy {
        let mut diffs = Vec::new();
        let mut labelled = Vec::new();
        let mut refused = 0;
        let mut signed_sum = 0.0;
        for (i, row) in rows.enumerate() {
            let (Some(Some(o)), Some(&f)) = (ints.get(i), float.get(i)) else {
                refused += 1;
                continue;
            };
            let v = f64::from(o.value());
            diffs.push((v - f).abs());
            signed_sum += v - f;
            if let Some(r) = run.target.reference[row] {
                labelled.push((f, v, f64::from(r)));
            }
        }
        // The signal's scale: the float values', or the references' where the model barely
        // varies (an untrained or a very smooth one).
        let refs: Vec<f64> = labelled.iter().map(|&(_, _, r)| r).collect();
        let reference_spread = if refs.len() > 1 {
            pipeline::summary_of(&refs).std
        } else {
            0.0
        };
        Accuracy {
            labelled_rows: labelled.len(),
            rmse_float: rmse(labelled.iter().map(|&(f, _, r)| (f, r))),
            rmse_int: rmse(labelled.iter().map(|&(_, v, r)| (v, r))),
            p99_abs_diff: quantile(&diffs, 0.99),
            max_abs_diff: diffs.iter().copied().fold(0.0, f64::max),
            rms_diff: (diffs.iter().map(|d| d * d).sum::<f64>() / diffs.len().max(1) as f64).sqrt(),
            p99_bound: MAX_P99_SHARE * pipeline::summary_of(float).std.max(reference_spread),
            mean_diff: signed_sum / diffs.len().max(1) as f64,
            refused_rows: refused,
        }
    }

    /// Whether the bounds hold: the RMSE ratio, no refused row, and (`exact`) the p99 bound.
    /// A pruned blob is another model than the float one, and is held to the RMSE only.
    pub fn passed(&self, exact: bool) -> bool {
        self.rmse_int <= MAX_RMSE_RATIO * self.rmse_float
            && self.refused_rows == 0
            && (!exact || self.p99_abs_diff <= self.p99_bound)
    }
}

fn rmse(pairs: impl Iterator<Item = (f64, f64)>) -> f64 {
    let (mut n, mut s) = (0usize, 0.0);
    for (a, b) in pairs {
        n += 1;
        s += (a - b).powi(2);
    }
    (s / n.max(1) as f64).sqrt()
}
