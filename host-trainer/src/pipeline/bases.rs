//! What the network of a run learns on: the classical corrections fitted on the run's labels,
//! the base `--method auto` trains on top of, the references with that base taken out, and
//! the label masks.

use super::PipelineError;
use crate::classical::ResidualBases;
use crate::data::{self, Series};
use crate::run::RunInfo;
use crate::select;
use crate::train::TrainSettings;

/// Fits the classical corrections on the run's labels: the source's on its referenced
/// training rows, the target's on the labelled target rows.
pub(super) fn classical_fits(
    s: &Series,
    t: &Series,
    train_labels: &[bool],
) -> Vec<crate::classical::Linear> {
    let s_split = data::Split::chronological(s.len(), &data::SplitFractions::default());
    let source_rows: Vec<usize> = s.referenced_in(s_split.train).collect();
    let labels: Vec<usize> = (0..t.len())
        .filter(|&r| train_labels[r] && t.reference[r].is_some())
        .collect();
    crate::classical::fit_all(s, &source_rows, t, &labels)
}

pub(super) fn residual_bases(
    s: &Series,
    t: &Series,
    train_labels: &[bool],
) -> Option<ResidualBases> {
    let fits = classical_fits(s, t, train_labels);
    let split = data::Split::chronological(t.len(), &data::SplitFractions::default());
    let rows: Vec<usize> = t.referenced_in(split.validation).collect();
    let reference: Vec<f64> = rows
        .iter()
        .map(|&r| f64::from(t.reference[r].unwrap_or(0.0)))
        .collect();
    let values: Vec<Vec<f64>> = fits.iter().map(|f| f.predict_rows(t, &rows)).collect();
    let target = select::best_classical(&fits, &values, &reference)?.clone();
    let source = fits.into_iter().find(|f| f.name == "source_mlr")?;
    Some(ResidualBases { source, target })
}

/// `series` with every reference replaced by what `base` leaves over.
pub(super) fn residualized(series: &Series, base: &crate::classical::Linear) -> Series {
    let mut out = series.clone();
    let values = base.predict(series, 0..series.len());
    for (r, c) in out.reference.iter_mut().zip(values) {
        if let Some(y) = r.as_mut() {
            *y = (f64::from(*y) - c) as f32;
        }
    }
    out
}

/// Source and target as the run's network learns them: the references themselves, or under
/// `auto` what the classical bases leave over.
pub(super) fn training_pair(info: &RunInfo, s: &Series, t: &Series) -> (Series, Series) {
    match &info.residual {
        Some(b) => (residualized(s, &b.source), residualized(t, &b.target)),
        None => (s.clone(), t.clone()),
    }
}

/// Label masks of the target's training and validation parts.
pub(super) fn masks(
    t: &Series,
    settings: &TrainSettings,
) -> Result<(Vec<bool>, Vec<bool>), PipelineError> {
    let split = data::Split::chronological(t.len(), &data::SplitFractions::default());
    let train = data::label_mask(
        t,
        split.train,
        settings.labels,
        settings.label_policy,
        settings.seed,
    )?;
    // Validation scores every reference its part holds, as test does.
    let val = data::label_mask(
        t,
        split.validation,
        data::LabelBudget::All,
        data::LabelPolicy::RandomStratified,
        settings.seed.wrapping_add(1),
    )?;
    Ok((train.labeled, val.labeled))
}
