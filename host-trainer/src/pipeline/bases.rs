//! What the network of a run learns on: the classical corrections fitted on the run's labels,
//! the base `--method auto` trains on top of, the references with that base taken out, and
//! the label masks.

use super::PipelineError;
use crate::classical::ResidualBases;
use crate::data::{self, Series};
use crate::folds::Folds;
use crate::run::RunInfo;
use crate::select;
use crate::train::TrainSettings;

/// The source's referenced training rows (what the source fits learn from).
fn source_rows(s: &Series) -> Vec<usize> {
    let s_split = data::Split::chronological(s.len(), &data::SplitFractions::default());
    s.referenced_in(s_split.train).collect()
}

/// Fits the classical corrections: the source's on its referenced training rows, the
/// target's on the target `rows` (each with a reference).
pub(super) fn classical_fits_on(
    s: &Series,
    t: &Series,
    rows: &[usize],
) -> Vec<crate::classical::Linear> {
    crate::classical::fit_all(s, &source_rows(s), t, rows)
}

/// The referenced target rows a run may learn and choose from, in cross-validation folds:
/// the labelled rows of the training part, then every reference of the validation part.
pub(super) fn pre_test_folds(t: &Series, train_labels: &[bool]) -> Folds {
    let split = data::Split::chronological(t.len(), &data::SplitFractions::default());
    let train: Vec<usize> = split
        .train
        .filter(|&r| train_labels[r] && t.reference[r].is_some())
        .collect();
    let validation: Vec<usize> = t.referenced_in(split.validation).collect();
    Folds::new(&train, &validation)
}

/// References at the given rows.
pub(super) fn references_at(t: &Series, rows: &[usize]) -> Vec<f64> {
    rows.iter()
        .map(|&r| f64::from(t.reference[r].unwrap_or(0.0)))
        .collect()
}

/// Every classical correction's out-of-fold values over the folds' rows: fold `k` predicted
/// by the corrections fitted on the folds before it (NaN on the first fold). One entry per
/// correction of `fits` (the same corrections fitted on other rows), in their order.
pub(super) fn classical_out_of_fold(
    s: &Series,
    t: &Series,
    folds: &Folds,
    fits: &[crate::classical::Linear],
) -> Vec<Vec<f64>> {
    let mut oof = vec![vec![f64::NAN; folds.rows.len()]; fits.len()];
    for k in folds.scored() {
        let fits = classical_fits_on(s, t, folds.before(k));
        for (values, fit) in oof.iter_mut().zip(&fits) {
            let predicted = fit.predict_rows(t, folds.fold(k));
            values[folds.span(k)].copy_from_slice(&predicted);
        }
    }
    oof
}

/// Appends to `fits` and their out-of-fold values `oof` the corrections that combine them:
/// the blend of those that cross-validation on `folds` (references `reference`) cannot tell
/// apart ([`select::blend`]), where there is one, and their stack ([`select::stack`]).
pub(super) fn with_combinations(
    fits: &mut Vec<crate::classical::Linear>,
    oof: &mut Vec<Vec<f64>>,
    folds: &Folds,
    reference: &[f64],
) {
    for combine in [select::blend, select::stack] {
        if let Some((fit, values)) = combine(folds, fits, oof, reference) {
            fits.push(fit);
            oof.push(values);
        }
    }
}

pub(super) fn residual_bases(
    s: &Series,
    t: &Series,
    train_labels: &[bool],
) -> Option<ResidualBases> {
    let labels: Vec<usize> = (0..t.len())
        .filter(|&r| train_labels[r] && t.reference[r].is_some())
        .collect();
    let mut fits = classical_fits_on(s, t, &labels);
    let folds = pre_test_folds(t, train_labels);
    let mut oof = classical_out_of_fold(s, t, &folds, &fits);
    let reference = references_at(t, &folds.rows);
    with_combinations(&mut fits, &mut oof, &folds, &reference);
    let named: Vec<(&str, Vec<f64>)> = fits.iter().map(|f| f.name.as_str()).zip(oof).collect();
    let target = fits[select::classical_choice(&folds, &named, &reference)?].clone();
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
    // Validation scores every reference its part holds, as test does. A validation part
    // without references (an analyser that was down) refuses nothing: the classical
    // corrections are cross-validated on the training labels, and the network, with no
    // fold out of sample, does not ship.
    if t.referenced_in(split.validation.clone()).next().is_none() {
        return Ok((train.labeled, vec![false; t.len()]));
    }
    let val = data::label_mask(
        t,
        split.validation,
        data::LabelBudget::All,
        data::LabelPolicy::RandomStratified,
        settings.seed.wrapping_add(1),
    )?;
    Ok((train.labeled, val.labeled))
}
