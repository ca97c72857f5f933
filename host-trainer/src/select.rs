//! What a run ships, why, and how far to trust each value.
//!
//! Every run measures the classical corrections ([`crate::classical`]) beside its network on
//! the same validation and test rows. Under `--method auto` the network does not start from
//! nothing: it is trained on what the best classical correction (by validation RMSE, before
//! any network exists) leaves over, `y - c(x)`, and its value is `c(x) + w r(x)`. `w = 1` is
//! the candidate `neural`; `neural_shrunk` takes the `w < 1` that scores best on validation (a
//! prior that shrinks the network to the line where its labels do not support it). The run
//! then ships whichever candidate has the lowest *validation* RMSE (test figures are recorded,
//! never used to choose), so its worst case is the classical correction. Any other method
//! ships its network as trained. The interval around each value is split-conformal on the
//! shipped model's validation residuals, per stratum where the file names strata and a
//! stratum has enough rows.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

use crate::classical::Linear;
use crate::stats::rmse_of;

/// Weights tried for the shrunk network (0 is the classical correction itself, 1 the full
/// network: both are candidates of their own).
pub const SHRINK_WEIGHTS: [f64; 3] = [0.25, 0.5, 0.75];

/// Fewest validation rows a stratum needs for an interval of its own.
pub const MIN_STRATUM_ROWS: usize = 30;

/// Name of the neural transfer's candidate.
pub const NEURAL: &str = "neural";

/// Name of the shrunk network's candidate.
pub const SHRUNK: &str = "neural_shrunk";

/// One candidate's scores (engineering units).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Candidate {
    /// Name: a classical correction, [`NEURAL`] or [`SHRUNK`].
    pub name: String,
    /// RMSE on the target's referenced validation rows (what selection looks at).
    pub validation_rmse: f64,
    /// RMSE on the target's referenced test rows (reported, never used to choose).
    pub test_rmse: f64,
}

/// The model a run ships.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum Shipped {
    /// The trained network.
    Neural,
    /// A classical correction.
    Classical {
        /// The correction.
        correction: Linear,
    },
    /// `base + weight * network`: a network trained on what `base` leaves over.
    Residual {
        /// The classical correction the network corrects.
        base: Linear,
        /// Weight of the network's correction.
        weight: f64,
    },
}

impl Shipped {
    /// True when the network takes part in the value.
    pub fn uses_network(&self) -> bool {
        !matches!(self, Shipped::Classical { .. })
    }

    /// The shipped value from the network's value `network` (when it takes part) and the
    /// value `classical` of the correction this holds.
    pub fn combine(&self, network: f64, classical: f64) -> f64 {
        match self {
            Shipped::Neural => network,
            Shipped::Classical { .. } => classical,
            Shipped::Residual { weight, .. } => classical + weight * network,
        }
    }

    /// The classical correction this holds, if any.
    pub fn linear(&self) -> Option<&Linear> {
        match self {
            Shipped::Neural => None,
            Shipped::Classical { correction } => Some(correction),
            Shipped::Residual { base, .. } => Some(base),
        }
    }
}

/// Split-conformal prediction intervals: the sorted absolute validation residuals of the
/// shipped model, overall and per stratum.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Interval {
    /// Sorted |residual| of every validation row.
    pub all: Vec<f64>,
    /// Sorted |residual| per stratum with at least [`MIN_STRATUM_ROWS`] rows.
    pub per_stratum: BTreeMap<String, Vec<f64>>,
}

/// The `ceil((n + 1) q)`-th smallest of `sorted` (infinite when `n` is too small for `q`).
pub fn conformal_quantile(sorted: &[f64], q: f64) -> f64 {
    let n = sorted.len();
    let k = ((n as f64 + 1.0) * q).ceil() as usize;
    if k == 0 {
        0.0
    } else if k > n {
        f64::INFINITY
    } else {
        sorted[k - 1]
    }
}

impl Interval {
    /// Fits the interval from validation residuals and their strata (an empty name: no
    /// stratum, the row counts only overall).
    pub fn fit(residuals: &[f64], strata: &[&str]) -> Interval {
        let sorted = |v: Vec<f64>| {
            let mut v: Vec<f64> = v.into_iter().map(f64::abs).collect();
            v.sort_by(f64::total_cmp);
            v
        };
        let mut groups: BTreeMap<String, Vec<f64>> = BTreeMap::new();
        for (r, s) in residuals.iter().zip(strata).filter(|(_, s)| !s.is_empty()) {
            groups.entry(s.to_string()).or_default().push(*r);
        }
        Interval {
            all: sorted(residuals.to_vec()),
            per_stratum: groups
                .into_iter()
                .filter(|(_, v)| v.len() >= MIN_STRATUM_ROWS)
                .map(|(k, v)| (k, sorted(v)))
                .collect(),
        }
    }

    /// Half-width of the interval at nominal `coverage` for a row of `stratum`.
    pub fn half_width(&self, stratum: &str, coverage: f64) -> f64 {
        let v = self.per_stratum.get(stratum).unwrap_or(&self.all);
        conformal_quantile(v, coverage)
    }
}

/// `run.json`'s record of what the run ships and why.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Selection {
    /// Every candidate with its validation and test RMSE.
    pub candidates: Vec<Candidate>,
    /// Name of the shipped candidate.
    pub chosen: String,
    /// Why it was chosen, in words.
    pub reason: String,
    /// The shipped model.
    pub shipped: Shipped,
    /// Its interval.
    pub interval: Interval,
}

/// Values of each candidate on the validation and test rows, with the references.
pub struct Scored<'a> {
    /// Classical corrections and their values on the validation and test rows.
    pub classical: Vec<(&'a Linear, Vec<f64>, Vec<f64>)>,
    /// The network's values on the validation and test rows.
    pub network: (Vec<f64>, Vec<f64>),
    /// The correction the network was trained on top of (`auto`), by name.
    pub base: Option<String>,
    /// References of the validation rows.
    pub validation: Vec<f64>,
    /// References of the test rows.
    pub test: Vec<f64>,
}

fn rmse(pred: &[f64], reference: &[f64]) -> f64 {
    rmse_of(pred.iter().zip(reference).map(|(p, r)| p - r))
}

fn on_top(base: &[f64], network: &[f64], w: f64) -> Vec<f64> {
    base.iter().zip(network).map(|(c, n)| c + w * n).collect()
}

/// The classical correction with the lowest validation RMSE (what `auto` trains its network
/// on top of), from each correction's validation values.
pub fn best_classical<'a>(
    fits: &'a [Linear],
    values: &[Vec<f64>],
    reference: &[f64],
) -> Option<&'a Linear> {
    fits.iter()
        .zip(values)
        .map(|(f, v)| (f, rmse(v, reference)))
        .filter(|(_, r)| r.is_finite())
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(f, _)| f)
}

/// Scores every candidate and chooses: by validation RMSE when `auto`, else the network.
/// Returns the selection without its interval (see [`Interval::fit`]) and the shipped model's
/// validation values.
pub fn choose(scored: &Scored<'_>, auto: bool, method: &str) -> (Selection, Vec<f64>) {
    let mut candidates = Vec::new();
    let mut values: Vec<(Shipped, Vec<f64>)> = Vec::new();
    let mut push = |name: &str, shipped: Shipped, val: Vec<f64>, test: &[f64]| {
        candidates.push(Candidate {
            name: name.into(),
            validation_rmse: rmse(&val, &scored.validation),
            test_rmse: rmse(test, &scored.test),
        });
        values.push((shipped, val));
    };
    for (lin, val, test) in &scored.classical {
        let shipped = Shipped::Classical {
            correction: (*lin).clone(),
        };
        push(&lin.name, shipped, val.clone(), test);
    }
    let (nv, nt) = &scored.network;
    let base = scored
        .base
        .as_ref()
        .and_then(|name| scored.classical.iter().find(|(l, _, _)| &l.name == name));
    match base {
        None => push(NEURAL, Shipped::Neural, nv.clone(), nt),
        Some((lin, cv, ct)) => {
            let residual = |weight: f64| Shipped::Residual {
                base: (*lin).clone(),
                weight,
            };
            push(
                NEURAL,
                residual(1.0),
                on_top(cv, nv, 1.0),
                &on_top(ct, nt, 1.0),
            );
            let w = SHRINK_WEIGHTS
                .into_iter()
                .min_by(|&x, &y| {
                    rmse(&on_top(cv, nv, x), &scored.validation)
                        .total_cmp(&rmse(&on_top(cv, nv, y), &scored.validation))
                })
                .unwrap_or(0.5);
            push(SHRUNK, residual(w), on_top(cv, nv, w), &on_top(ct, nt, w));
        }
    }
    let mut order: Vec<usize> = (0..candidates.len()).collect();
    order.sort_by(|&i, &j| {
        candidates[i]
            .validation_rmse
            .total_cmp(&candidates[j].validation_rmse)
    });
    let neural_index = scored.classical.len();
    let pick = if auto { order[0] } else { neural_index };
    let describe = |i: usize| {
        let name = match &values[i].0 {
            Shipped::Residual { base, weight } => {
                format!(
                    "{} ({} + {weight} x network)",
                    candidates[i].name, base.name
                )
            }
            _ => candidates[i].name.clone(),
        };
        format!("{name} {:.4}", candidates[i].validation_rmse)
    };
    let reason = if auto {
        format!(
            "lowest validation RMSE of {} candidates on {} referenced validation rows: {}; next {}",
            candidates.len(),
            scored.validation.len(),
            describe(order[0]),
            order.get(1).map_or("none".to_string(), |&i| describe(i)),
        )
    } else {
        format!(
            "--method {method} ships its network; validation RMSE {:.4} (best candidate: {})",
            candidates[pick].validation_rmse,
            describe(order[0])
        )
    };
    let chosen = candidates[pick].name.clone();
    let (shipped, val) = values.swap_remove(pick);
    (
        Selection {
            chosen,
            candidates,
            reason,
            shipped,
            interval: Interval::default(),
        },
        val,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lin(name: &str) -> Linear {
        Linear {
            name: name.into(),
            intercept: 0.0,
            weights: vec![1.0],
            lags: Vec::new(),
        }
    }

    #[test]
    fn auto_chooses_by_validation_and_never_by_test() {
        let (a, b) = (lin("slope_bias"), lin("mlr_labels"));
        let reference = vec![0.0, 1.0, 2.0, 3.0];
        let off = |d: f64| reference.iter().map(|r| r + d).collect::<Vec<_>>();
        // mlr_labels is better on validation, slope_bias on test: validation wins.
        let scored = Scored {
            classical: vec![(&a, off(0.5), off(0.0)), (&b, off(0.2), off(0.9))],
            network: (vec![0.2; 4], vec![0.2; 4]),
            base: None,
            validation: reference.clone(),
            test: reference.clone(),
        };
        let (s, val) = choose(&scored, true, "auto");
        assert_eq!(s.chosen, "mlr_labels", "{}", s.reason);
        assert_eq!(val, off(0.2));
        assert_eq!(s.candidates.len(), 3);
        assert!((s.candidates[0].test_rmse - 0.0).abs() < 1e-12);
        // Without auto the network ships, whatever the scores.
        let (s, _) = choose(&scored, false, "pi-longnet-cnn");
        assert_eq!((s.chosen.as_str(), &s.shipped), (NEURAL, &Shipped::Neural));
        assert_eq!(
            best_classical(&[a, b], &[off(0.5), off(0.2)], &reference)
                .unwrap()
                .name,
            "mlr_labels"
        );
    }

    #[test]
    fn the_network_corrects_its_base_and_is_shrunk_where_that_scores_better() {
        let a = lin("slope_bias");
        let reference = vec![0.0, 1.0, 2.0, 3.0];
        let off = |d: f64| reference.iter().map(|r| r + d).collect::<Vec<_>>();
        // The base is 0.4 high; the network's correction is -0.8 (twice too strong).
        let scored = Scored {
            classical: vec![(&a, off(0.4), off(0.4))],
            network: (vec![-0.8; 4], vec![-0.8; 4]),
            base: Some("slope_bias".into()),
            validation: reference.clone(),
            test: reference,
        };
        let (s, _) = choose(&scored, true, "auto");
        assert_eq!(s.chosen, SHRUNK, "{}", s.reason);
        assert_eq!(
            s.shipped,
            Shipped::Residual {
                base: a.clone(),
                weight: 0.5
            }
        );
        assert!((s.shipped.combine(-0.8, 1.4) - 1.0).abs() < 1e-12);
        let full = s.candidates.iter().find(|c| c.name == NEURAL).unwrap();
        assert!((full.validation_rmse - 0.4).abs() < 1e-12);
        assert!(s.candidates.last().unwrap().test_rmse < 1e-12);
    }

    #[test]
    fn conformal_quantiles_and_strata() {
        let v: Vec<f64> = (1..=9).map(f64::from).collect();
        assert_eq!(conformal_quantile(&v, 0.9), 9.0);
        assert_eq!(conformal_quantile(&v, 0.5), 5.0);
        assert!(conformal_quantile(&v[..3], 0.9).is_infinite());
        let residuals: Vec<f64> = (0..100).map(|i| if i < 60 { 0.1 } else { -1.0 }).collect();
        let strata: Vec<&str> = (0..100)
            .map(|i| {
                if i < 60 {
                    "calm"
                } else if i < 80 {
                    "few"
                } else {
                    "x"
                }
            })
            .collect();
        let iv = Interval::fit(&residuals, &strata);
        assert_eq!(iv.per_stratum.keys().collect::<Vec<_>>(), ["calm"]);
        assert_eq!(iv.half_width("calm", 0.9), 0.1);
        assert_eq!(
            iv.half_width("few", 0.9),
            1.0,
            "too few rows: the overall interval"
        );
    }
}
