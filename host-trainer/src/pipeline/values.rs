//! What a run's model and its candidates give on a series: network values, the shipped
//! correction's values, and the choice among the candidates.

use super::bases::{
    classical_fits_on, classical_out_of_fold, pre_test_folds, references_at, with_combinations,
};
use crate::data::{NormStats, Series};
use crate::folds::Folds;
use crate::model::PiLongNet;
use crate::run::RunInfo;
use crate::select::{self, ClassicalValues, Scored, Selection, Shipped};
use crate::train::batch::Prepared;
use crate::train::predict::{Predictions, predict};

/// Whether a prediction also probes the sensitivity to the principal reading (a second
/// forward pass with the reading nudged).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Sensitivity {
    /// Values only.
    Skip,
    /// Values and sensitivities.
    Probe,
}

/// Predictions of a run's model on `range` of a prepared target line, as its method makes
/// them: the method's device correction, its classical correction if any, and with
/// [`Sensitivity::Probe`] the sensitivity to the principal reading.
pub fn predict_run(
    info: &RunInfo,
    model: &PiLongNet,
    prep: &Prepared,
    range: std::ops::Range<usize>,
    sensitivity: Sensitivity,
    device: &burn::tensor::Device,
) -> Predictions {
    let corrected = info.correction.as_ref().and_then(|c| c.inputs(prep));
    let mut p = predict(
        model,
        corrected.as_ref().unwrap_or(prep),
        range,
        info.settings.method.sensor(),
        (sensitivity == Sensitivity::Probe).then_some(info.settings.mono_eps),
        false,
        device,
    );
    if let Some(c) = &info.correction {
        c.outputs(&mut p);
    }
    p
}

/// The network's values (engineering units) and, with [`Sensitivity::Probe`], sensitivities
/// (normalised units; empty otherwise) on `range`.
pub fn network_values(
    info: &RunInfo,
    model: &PiLongNet,
    prep: &Prepared,
    norm: &NormStats,
    range: std::ops::Range<usize>,
    sensitivity: Sensitivity,
    device: &burn::tensor::Device,
) -> (Vec<f64>, Vec<f64>) {
    let p = predict_run(info, model, prep, range, sensitivity, device);
    (
        p.y.iter()
            .map(|&y| f64::from(norm.denormalize_reference(y)))
            .collect(),
        p.sensitivity.iter().map(|&v| f64::from(v)).collect(),
    )
}

/// Sensitivity of a classical correction to the principal reading, in the network's
/// normalised units (so that one monotonicity figure covers both).
pub(super) fn linear_sensitivity(lin: &crate::classical::Linear, norm: &NormStats) -> f64 {
    let w = lin.weights[0] + lin.lags.iter().sum::<f64>();
    w * f64::from(norm.scale[0]) / f64::from(norm.reference_scale)
}

/// A trained network as the values need it: the run's description, the model, the
/// normalisation it reads and writes through, the device it runs on.
#[derive(Clone, Copy)]
pub struct Trained<'a> {
    /// The run's description (settings, model configuration).
    pub info: &'a RunInfo,
    /// The network.
    pub model: &'a PiLongNet,
    /// The run's normalisation.
    pub norm: &'a NormStats,
    /// Where the network runs.
    pub device: &'a burn::tensor::Device,
}

/// Values and (with [`Sensitivity::Probe`]; empty otherwise) sensitivities of what
/// `shipped` ships on `range` of the target `series` (prepared as `prep`; the network is run
/// only when it takes part), the values held within the schema's `[quantity]` limits as the
/// engine holds them.
pub fn shipped_values(
    net: Trained<'_>,
    shipped: &Shipped,
    rows: (&Series, &Prepared),
    range: std::ops::Range<usize>,
    sensitivity: Sensitivity,
) -> (Vec<f64>, Vec<f64>) {
    let quantity = &net.info.target.schema.quantity;
    let (mut values, sens) = unlimited_values(net, shipped, rows, range, sensitivity);
    for v in &mut values {
        *v = quantity.clamp(*v).0;
    }
    (values, sens)
}

/// [`shipped_values`] before the limits.
fn unlimited_values(
    net: Trained<'_>,
    shipped: &Shipped,
    (series, prep): (&Series, &Prepared),
    range: std::ops::Range<usize>,
    sensitivity: Sensitivity,
) -> (Vec<f64>, Vec<f64>) {
    let Trained {
        info,
        model,
        norm,
        device,
    } = net;
    let (net, net_sens) = if shipped.uses_network() {
        network_values(info, model, prep, norm, range.clone(), sensitivity, device)
    } else {
        let probed = if sensitivity == Sensitivity::Probe {
            range.len()
        } else {
            0
        };
        (vec![0.0; range.len()], vec![0.0; probed])
    };
    let Some(lin) = shipped.linear() else {
        return (net, net_sens);
    };
    let lin_sens = linear_sensitivity(lin, norm);
    let classical = lin.predict(series, range);
    let values = net
        .iter()
        .zip(&classical)
        .map(|(&n, &c)| shipped.combine(n, c))
        .collect();
    let sens = net_sens
        .iter()
        .map(|&n| shipped.combine(n, lin_sens))
        .collect();
    (values, sens)
}

/// Every candidate of a finished model on the target's cross-validation folds and test rows.
pub(super) struct CandidateValues {
    /// The referenced rows before the test part, in folds.
    pub(super) folds: Folds,
    /// References of the folds' rows and of the test rows.
    pub(super) reference: [Vec<f64>; 2],
    /// The classical corrections refitted on every row of the folds (what would ship).
    pub(super) fits: Vec<crate::classical::Linear>,
    /// Each correction's out-of-fold values over the folds' rows and its test values.
    pub(super) classical: Vec<[Vec<f64>; 2]>,
    /// The network's values over the folds' rows (NaN in the training part, where it is
    /// not out of sample) and on the test rows.
    pub(super) network: [Vec<f64>; 2],
    /// The network's cross-fitted values over the folds' rows, that a shipped network's
    /// interval is sized by (empty: its own values are).
    pub(super) network_held_out: Vec<f64>,
    /// The target's referenced test rows.
    pub(super) test_rows: Vec<usize>,
}

impl CandidateValues {
    /// `candidates.csv`: every referenced row before and in the test part (target row, time
    /// in the file's seconds, fold or `test`, reference) with each classical correction's
    /// out-of-fold value (on test: the refitted one's) and the network's own output (under
    /// `auto` what it adds to its base; empty where it is not out of sample) and its
    /// cross-fitted output there (the values the interval is sized by), so that a user can
    /// recompute every cross-validated score and test figure the selection reports.
    pub(super) fn write_rows(&self, t: &Series, path: &std::path::Path) -> std::io::Result<()> {
        use std::io::Write;
        let cell = |v: f64| {
            if v.is_finite() {
                format!("{v}")
            } else {
                String::new()
            }
        };
        crate::files::write_atomic(path, |w| {
            write!(w, "row,time_s,part,reference")?;
            for f in &self.fits {
                write!(w, ",{}", f.name)?;
            }
            writeln!(w, ",network,network_held_out")?;
            let folds = (0..self.folds.count())
                .flat_map(|k| self.folds.span(k).map(move |i| (format!("fold {k}"), 0, i)));
            let test = (0..self.test_rows.len()).map(|i| ("test".to_string(), 1, i));
            for (part, side, i) in folds.chain(test) {
                let row = [&self.folds.rows, &self.test_rows][side][i];
                let reference = self.reference[side][i];
                write!(w, "{row},{},{part},{}", t.time_s[row], cell(reference))?;
                for c in &self.classical {
                    write!(w, ",{}", cell(c[side][i]))?;
                }
                let held_out = match side {
                    0 => self.network_held_out.get(i).copied().unwrap_or(f64::NAN),
                    _ => f64::NAN,
                };
                writeln!(w, ",{},{}", cell(self.network[side][i]), cell(held_out))?;
            }
            Ok(())
        })
    }
}

/// The candidates' values of a run (see [`CandidateValues`]).
pub(super) struct CandidateInputs<'a> {
    /// The run.
    pub(super) info: &'a RunInfo,
    /// Its network.
    pub(super) model: &'a PiLongNet,
    /// Source and target series.
    pub(super) lines: (&'a Series, &'a Series),
    /// The target prepared for the network.
    pub(super) prep: &'a Prepared,
    /// Normalisation.
    pub(super) norm: &'a NormStats,
    /// Training-part label mask.
    pub(super) train_labels: &'a [bool],
    /// Compute device.
    pub(super) device: &'a burn::tensor::Device,
}

/// The network's `values` on the folds' `rows` with the run's cross-fitted ones where it has
/// them ([`crate::train::cross_fit`]); empty when it has none, or when the method corrects
/// the network's output after training (its picks were made before that correction).
fn held_out(info: &RunInfo, norm: &NormStats, rows: &[usize], values: &[f64]) -> Vec<f64> {
    if info.correction.is_some() || info.cross_fitted.is_empty() {
        return Vec::new();
    }
    let at: std::collections::HashMap<usize, f32> = info.cross_fitted.iter().copied().collect();
    rows.iter()
        .zip(values)
        .map(|(r, &v)| {
            at.get(r)
                .map_or(v, |&y| f64::from(norm.denormalize_reference(y)))
        })
        .collect()
}

pub(super) fn candidate_values(c: &CandidateInputs<'_>) -> CandidateValues {
    let (s, t) = c.lines;
    let folds = pre_test_folds(t, c.train_labels);
    let mut fits = classical_fits_on(s, t, &folds.rows);
    let test_part = c.prep.split.test.clone();
    let test_rows: Vec<usize> = t.referenced_in(test_part.clone()).collect();
    let mut oof = classical_out_of_fold(s, t, &folds, &fits);
    let reference = [references_at(t, &folds.rows), references_at(t, &test_rows)];
    with_combinations(&mut fits, &mut oof, &folds, &reference[0]);
    let classical = fits
        .iter()
        .zip(oof)
        .map(|(f, o)| [o, f.predict_rows(t, &test_rows)])
        .collect();
    let on = |part: std::ops::Range<usize>, rows: &[usize]| {
        let (v, _) = network_values(
            c.info,
            c.model,
            c.prep,
            c.norm,
            part.clone(),
            Sensitivity::Skip,
            c.device,
        );
        rows.iter()
            .map(|&r| {
                if part.contains(&r) {
                    v[r - part.start]
                } else {
                    f64::NAN
                }
            })
            .collect::<Vec<f64>>()
    };
    let network = [
        on(c.prep.split.validation.clone(), &folds.rows),
        on(test_part, &test_rows),
    ];
    let network_held_out = held_out(c.info, c.norm, &folds.rows, &network[0]);
    CandidateValues {
        folds,
        reference,
        fits,
        classical,
        network,
        network_held_out,
        test_rows,
    }
}

/// Chooses what a just-trained run ships from its candidates' values on the target `t` (see
/// [`crate::select`]), with the interval fitted on the shipped model's out-of-fold residuals.
pub(super) fn select_shipped(info: &RunInfo, t: &Series, c: &CandidateValues) -> Selection {
    // Per-stratum intervals only for strata the file names: `predict` sees a file block by
    // block and cannot derive strata the way a whole-file pass does.
    let strata: Vec<&str> = c
        .folds
        .rows
        .iter()
        .map(|&r| {
            if t.strata_derived {
                ""
            } else {
                t.strata.name_at(r)
            }
        })
        .collect();
    let scored = Scored {
        folds: &c.folds,
        reference: c.reference[0].clone(),
        strata,
        classical: c
            .fits
            .iter()
            .zip(&c.classical)
            .map(|(fit, [oof, test])| ClassicalValues {
                fit,
                oof: oof.clone(),
                test: test.clone(),
            })
            .collect(),
        network: (c.network[0].clone(), c.network[1].clone()),
        network_held_out: c.network_held_out.clone(),
        // The base refitted as every classical candidate is: out of fold on the folds, on
        // every row before the test part for what ships (on a drifting record the later
        // references move it toward the test part).
        base: info.residual.as_ref().and_then(|b| {
            let i = c.fits.iter().position(|f| f.name == b.target.name)?;
            Some(ClassicalValues {
                fit: &c.fits[i],
                oof: c.classical[i][0].clone(),
                test: c.classical[i][1].clone(),
            })
        }),
        test: c.reference[1].clone(),
    };
    let auto = info.settings.method == crate::train::Method::Auto;
    select::choose(&scored, auto, info.settings.method.name())
}
