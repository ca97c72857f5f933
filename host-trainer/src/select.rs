//! What a run ships, why, and how far to trust each value.
//!
//! Every run measures the classical corrections ([`crate::classical`]) beside its neural
//! transfer on the same validation and test rows. `--method auto` then ships whichever has the
//! lowest *validation* RMSE (test figures are recorded, never used to choose): a classical
//! correction, the neural transfer, or the neural transfer shrunk onto the best classical
//! correction (`c + w (n - c)`, `w` chosen on validation), so that the neural model's worst
//! case is the line fit and its best case beats it. Any other method ships its model as
//! trained. The interval around each value is split-conformal on the shipped model's
//! validation residuals, per stratum where the stratum has enough rows.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

use crate::classical::Linear;
use crate::metrics::rmse_of;

/// Weights tried for the shrunk neural candidate (0 is the classical candidate itself, 1 the
/// neural one: both are candidates of their own).
pub const BLEND_WEIGHTS: [f64; 3] = [0.25, 0.5, 0.75];

/// Fewest validation rows a stratum needs for an interval of its own.
pub const MIN_STRATUM_ROWS: usize = 30;

/// Name of the neural transfer's candidate.
pub const NEURAL: &str = "neural";

/// Name of the shrunk neural candidate.
pub const BLEND: &str = "neural_blend";

/// One candidate's scores (engineering units).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Candidate {
    /// Name: a classical correction, [`NEURAL`] or [`BLEND`].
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
    /// `base + weight * (neural - base)`.
    Blend {
        /// The classical correction the network is shrunk onto.
        base: Linear,
        /// Weight of the network's departure from it.
        weight: f64,
    },
}

impl Shipped {
    /// True when the network takes part in the value.
    pub fn uses_network(&self) -> bool {
        !matches!(self, Shipped::Classical { .. })
    }

    /// The shipped value from the network's value `neural` (when it takes part) and the
    /// classical value `classical` of the correction this holds.
    pub fn combine(&self, neural: f64, classical: f64) -> f64 {
        match self {
            Shipped::Neural => neural,
            Shipped::Classical { .. } => classical,
            Shipped::Blend { weight, .. } => classical + weight * (neural - classical),
        }
    }

    /// The classical correction this holds, if any.
    pub fn linear(&self) -> Option<&Linear> {
        match self {
            Shipped::Neural => None,
            Shipped::Classical { correction } => Some(correction),
            Shipped::Blend { base, .. } => Some(base),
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
    pub neural: (Vec<f64>, Vec<f64>),
    /// References of the validation rows.
    pub validation: Vec<f64>,
    /// References of the test rows.
    pub test: Vec<f64>,
}

fn rmse(pred: &[f64], reference: &[f64]) -> f64 {
    rmse_of(pred.iter().zip(reference).map(|(p, r)| p - r))
}

fn blend(base: &[f64], neural: &[f64], w: f64) -> Vec<f64> {
    base.iter()
        .zip(neural)
        .map(|(c, n)| c + w * (n - c))
        .collect()
}

/// Scores every candidate and chooses: by validation RMSE when `auto`, else the network.
/// Returns the selection without its interval (see [`Interval::fit`]) and the shipped model's
/// validation values.
pub fn choose(scored: &Scored<'_>, auto: bool, method: &str) -> (Selection, Vec<f64>) {
    let mut candidates = Vec::new();
    let mut values: Vec<(Shipped, Vec<f64>)> = Vec::new();
    for (lin, val, test) in &scored.classical {
        candidates.push(Candidate {
            name: lin.name.clone(),
            validation_rmse: rmse(val, &scored.validation),
            test_rmse: rmse(test, &scored.test),
        });
        values.push((
            Shipped::Classical {
                correction: (*lin).clone(),
            },
            val.clone(),
        ));
    }
    let best_classical = (0..scored.classical.len()).min_by(|&a, &b| {
        candidates[a]
            .validation_rmse
            .total_cmp(&candidates[b].validation_rmse)
    });
    let (nv, nt) = &scored.neural;
    candidates.push(Candidate {
        name: NEURAL.into(),
        validation_rmse: rmse(nv, &scored.validation),
        test_rmse: rmse(nt, &scored.test),
    });
    values.push((Shipped::Neural, nv.clone()));
    if let Some(b) = best_classical {
        let (lin, cv, ct) = &scored.classical[b];
        let w = BLEND_WEIGHTS
            .into_iter()
            .min_by(|&x, &y| {
                rmse(&blend(cv, nv, x), &scored.validation)
                    .total_cmp(&rmse(&blend(cv, nv, y), &scored.validation))
            })
            .unwrap_or(0.5);
        candidates.push(Candidate {
            name: BLEND.into(),
            validation_rmse: rmse(&blend(cv, nv, w), &scored.validation),
            test_rmse: rmse(&blend(ct, nt, w), &scored.test),
        });
        values.push((
            Shipped::Blend {
                base: (*lin).clone(),
                weight: w,
            },
            blend(cv, nv, w),
        ));
    }
    let by_validation = |i: &usize, j: &usize| {
        candidates[*i]
            .validation_rmse
            .total_cmp(&candidates[*j].validation_rmse)
    };
    let mut order: Vec<usize> = (0..candidates.len()).collect();
    order.sort_by(by_validation);
    let neural_index = scored.classical.len();
    let pick = if auto { order[0] } else { neural_index };
    let c = &candidates[pick];
    let describe = |i: usize| {
        let name = match &values[i].0 {
            Shipped::Blend { base, weight } => {
                format!("{BLEND} ({} + {weight} x network)", base.name)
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
            c.validation_rmse,
            describe(order[0])
        )
    };
    let (shipped, val) = values.swap_remove(pick);
    (
        Selection {
            chosen: c.name.clone(),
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
            neural: (off(0.4), off(0.1)),
            validation: reference.clone(),
            test: reference.clone(),
        };
        let (s, val) = choose(&scored, true, "auto");
        assert_eq!(s.chosen, "mlr_labels", "{}", s.reason);
        assert_eq!(val, off(0.2));
        assert_eq!(s.candidates.len(), 4);
        assert!((s.candidates[0].test_rmse - 0.0).abs() < 1e-12);
        // The blend of mlr_labels (+0.2) and the network (+0.4) is worse than either's best.
        let blend = s.candidates.iter().find(|c| c.name == BLEND).unwrap();
        assert!((blend.validation_rmse - 0.25).abs() < 1e-9, "{blend:?}");
        // Without auto the network ships, whatever the scores.
        let (s, _) = choose(&scored, false, "pi-longnet-cnn");
        assert_eq!((s.chosen.as_str(), &s.shipped), (NEURAL, &Shipped::Neural));
    }

    #[test]
    fn a_blend_wins_where_network_and_line_err_in_opposite_directions() {
        let a = lin("slope_bias");
        let reference = vec![0.0, 1.0, 2.0, 3.0];
        let off = |d: f64| reference.iter().map(|r| r + d).collect::<Vec<_>>();
        let scored = Scored {
            classical: vec![(&a, off(-0.3), off(-0.3))],
            neural: (off(0.3), off(0.3)),
            validation: reference.clone(),
            test: reference,
        };
        let (s, _) = choose(&scored, true, "auto");
        assert_eq!(s.chosen, BLEND);
        assert_eq!(s.shipped.combine(1.3, 0.7), 1.0);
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
