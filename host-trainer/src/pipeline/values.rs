//! What a run's model and its candidates give on a series: network values, the shipped
//! correction's values, and the choice among the candidates.

use super::bases::classical_fits;
use crate::data::{NormStats, Series};
use crate::model::PiLongNet;
use crate::run::RunInfo;
use crate::select::{self, Interval, Scored, Selection, Shipped};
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

/// Values and (with [`Sensitivity::Probe`]; empty otherwise) sensitivities of what
/// `shipped` ships on `range` of the target (the network is run only when it takes part).
#[allow(clippy::too_many_arguments)]
pub fn shipped_values(
    info: &RunInfo,
    shipped: &Shipped,
    model: &PiLongNet,
    series: &Series,
    prep: &Prepared,
    norm: &NormStats,
    range: std::ops::Range<usize>,
    sensitivity: Sensitivity,
    device: &burn::tensor::Device,
) -> (Vec<f64>, Vec<f64>) {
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

/// Every candidate of a finished model on the target's validation and test rows.
pub(super) struct CandidateValues {
    /// The classical corrections fitted on the run's labels.
    pub(super) fits: Vec<crate::classical::Linear>,
    /// Referenced validation and test rows.
    pub(super) rows: [Vec<usize>; 2],
    /// Their references.
    pub(super) reference: [Vec<f64>; 2],
    /// Each correction's values on those rows.
    pub(super) classical: Vec<[Vec<f64>; 2]>,
    /// The network's values on those rows.
    pub(super) network: [Vec<f64>; 2],
}

#[allow(clippy::too_many_arguments)]
pub(super) fn candidate_values(
    info: &RunInfo,
    model: &PiLongNet,
    s: &Series,
    t: &Series,
    prep: &Prepared,
    norm: &NormStats,
    train_labels: &[bool],
    device: &burn::tensor::Device,
) -> CandidateValues {
    let fits = classical_fits(s, t, train_labels);
    let parts = [prep.split.validation.clone(), prep.split.test.clone()];
    let rows = parts
        .clone()
        .map(|p| t.referenced_in(p).collect::<Vec<_>>());
    let classical = fits
        .iter()
        .map(|f| [0, 1].map(|k| f.predict_rows(t, &rows[k])))
        .collect();
    let network = [0, 1].map(|k| {
        let (v, _) = network_values(
            info,
            model,
            prep,
            norm,
            parts[k].clone(),
            Sensitivity::Skip,
            device,
        );
        rows[k].iter().map(|&r| v[r - parts[k].start]).collect()
    });
    let reference = rows.clone().map(|r| {
        r.iter()
            .map(|&i| f64::from(t.reference[i].unwrap_or(0.0)))
            .collect()
    });
    CandidateValues {
        fits,
        rows,
        reference,
        classical,
        network,
    }
}

/// Chooses what a just-trained run ships from its candidates' values on the target `t` (see
/// [`crate::select`]), with the interval fitted on the shipped model's validation residuals.
pub(super) fn select_shipped(info: &RunInfo, t: &Series, c: CandidateValues) -> Selection {
    let [validation, test] = c.reference;
    let [net_val, net_test] = c.network;
    let scored = Scored {
        classical: c
            .fits
            .iter()
            .zip(c.classical)
            .map(|(f, [v, te])| (f, v, te))
            .collect(),
        network: (net_val, net_test),
        base: info.residual.as_ref().map(|b| b.target.name.clone()),
        validation,
        test,
    };
    let auto = info.settings.method == crate::train::Method::Auto;
    let (mut selection, val) = select::choose(&scored, auto, info.settings.method.name());
    let residuals: Vec<f64> = val
        .iter()
        .zip(&scored.validation)
        .map(|(p, r)| p - r)
        .collect();
    // Per-stratum intervals only for strata the file names: `predict` sees a file block by
    // block and cannot derive strata the way a whole-file pass does.
    let strata: Vec<&str> = c.rows[0]
        .iter()
        .map(|&r| {
            if t.strata_derived {
                ""
            } else {
                t.strata.name_at(r)
            }
        })
        .collect();
    selection.interval = Interval::fit(&residuals, &strata);
    selection
}
