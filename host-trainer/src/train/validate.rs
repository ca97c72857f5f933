//! Validation: the score each stage keeps its best model by.

use burn::module::Module;

use super::predict::predict;
use super::{Stage, Trainer};
use crate::model::{PiLongNet, SensorId};

/// One validation pass: the score and, for a target stage, the values and errors on the
/// validation references that [`super::cross_fit::CrossFit`] picks from.
pub(super) struct Pass {
    /// RMSE plus the monotonicity penalty (lower is better).
    pub score: f64,
    /// Values on the validation references (normalised units; empty in phase 1).
    pub values: Vec<f32>,
    /// Value minus reference on them.
    pub errors: Vec<f64>,
    /// The label-free part of the score.
    pub penalty: f64,
}

impl Trainer<'_> {
    /// Validation score of `model` for `stage` (lower is better).
    pub(super) fn validate(&self, model: &PiLongNet, stage: Stage) -> f64 {
        self.pass(model, stage).score
    }

    /// A validation pass of `model` for `stage`.
    pub(super) fn pass(&self, model: &PiLongNet, stage: Stage) -> Pass {
        let d = self.data;
        let m = model.valid();
        let plain = self.settings.backend.device();
        if stage.phase == 1 {
            // Source validation RMSE on (at most) the first 2048 validation rows.
            let v = &d.source.split.validation;
            let range = v.start..v.end.min(v.start + 2048);
            let p = predict(
                &m,
                d.source,
                range.clone(),
                SensorId::SOURCE,
                None,
                false,
                &plain,
            );
            let rows: Vec<usize> = range.filter(|&r| d.source.has_ref[r]).collect();
            let score = rmse_rows(
                &p.y,
                &d.source.reference,
                &rows,
                d.source.split.validation.start,
            );
            return Pass {
                score,
                values: Vec::new(),
                errors: Vec::new(),
                penalty: 0.0,
            };
        }
        let v = d.target.split.validation.clone();
        let p = predict(
            &m,
            d.target,
            v.clone(),
            SensorId::TARGET,
            Some(self.settings.mono_eps),
            false,
            &plain,
        );
        let rows = &self.val_rows;
        let values: Vec<f32> = rows.iter().map(|&r| p.y[r - v.start]).collect();
        let errors: Vec<f64> = rows
            .iter()
            .zip(&values)
            .map(|(&r, &y)| f64::from(y) - f64::from(d.target.reference[r]))
            .collect();
        let rmse = if rows.is_empty() {
            f64::INFINITY
        } else {
            crate::stats::rmse_of(errors.iter().copied())
        };
        let floor = -self.settings.mono_floor;
        let violations = p.sensitivity.iter().filter(|&&x| x < floor).count() as f64
            / p.sensitivity.len().max(1) as f64;
        let penalty = self.settings.violation_weight * violations;
        Pass {
            score: rmse + penalty,
            values,
            errors,
            penalty,
        }
    }
}

/// The target rows validation scores (labelled for validation, with a reference), ascending.
pub(super) fn validation_rows(d: &super::TrainData<'_>) -> Vec<usize> {
    d.target
        .split
        .validation
        .clone()
        .filter(|&r| d.val_labels[r] && d.target.has_ref[r])
        .collect()
}

/// The cross-validation folds of the validation `rows` (index ranges into them), cut as
/// [`crate::folds::Folds`] cuts the validation part.
pub(super) fn validation_folds(rows: &[usize]) -> Vec<std::ops::Range<usize>> {
    let f = crate::folds::Folds::new(&[], rows);
    (0..f.count()).map(|k| f.span(k)).collect()
}

impl Trainer<'_> {
    /// The target model's values on every row of the validation part (no labels needed).
    pub(super) fn validation_values(&self, model: &PiLongNet) -> Vec<f32> {
        let v = self.data.target.split.validation.clone();
        let plain = self.settings.backend.device();
        predict(
            &model.valid(),
            self.data.target,
            v,
            SensorId::TARGET,
            None,
            false,
            &plain,
        )
        .y
    }

    /// How far `model` is from `reference` (values on every validation row, as
    /// [`Trainer::validation_values`] gives them): the RMS difference, labels unused.
    pub(super) fn disagreement(&self, model: &PiLongNet, reference: &[f32]) -> f64 {
        let y = self.validation_values(model);
        if y.is_empty() {
            return f64::INFINITY;
        }
        crate::stats::rmse_of(
            y.iter()
                .zip(reference)
                .map(|(&a, &b)| f64::from(a) - f64::from(b)),
        )
    }
}

/// RMSE of predictions `pred` (starting at row `offset`) against `target` on `rows`;
/// infinite without rows, so that such a score never wins early stopping.
fn rmse_rows(pred: &[f32], target: &[f32], rows: &[usize], offset: usize) -> f64 {
    if rows.is_empty() {
        return f64::INFINITY;
    }
    crate::stats::rmse_of(
        rows.iter()
            .map(|&r| f64::from(pred[r - offset]) - f64::from(target[r])),
    )
}
