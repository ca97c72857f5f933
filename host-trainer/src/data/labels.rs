//! Label masks: which target positions keep their reference value.
//!
//! The product's promise is fewer reference measurements, so which few positions get a
//! label matters (the paper finds steady-only labels mislead). A mask keeps a budget of the
//! target training part's *referenced* rows (every one, a fraction, or at most N: real
//! references exist only on some rows), spread over the operating strata by a named policy,
//! and is reproducible by seed so that methods compared on one mask see the same labels.

use rand::SeedableRng;
use rand::seq::index::sample;
use rand_chacha::ChaCha8Rng;
use std::ops::Range;

use super::DataError;
use super::series::Series;
use crate::regime::Regime;

/// How the label budget is spread over the strata.
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "kebab-case")]
pub enum LabelPolicy {
    /// In proportion to each stratum's share of the referenced positions.
    RandomStratified,
    /// All labels from `steady_low_load`.
    SteadyOnly,
    /// All labels from `high_vibration`.
    HighVibrationOnly,
    /// 20 / 25 / 25 / 20 / 10 % over steady, ramped, cyclic, warm-up, high-vibration.
    Balanced,
}

impl LabelPolicy {
    /// The policy's command-line name.
    pub fn name(self) -> &'static str {
        match self {
            LabelPolicy::RandomStratified => "random-stratified",
            LabelPolicy::SteadyOnly => "steady-only",
            LabelPolicy::HighVibrationOnly => "high-vibration-only",
            LabelPolicy::Balanced => "balanced",
        }
    }

    /// Named strata with their weight; `None` = every stratum, weighted by its size.
    fn weights(self) -> Option<Vec<(Regime, f64)>> {
        match self {
            LabelPolicy::RandomStratified => None,
            LabelPolicy::SteadyOnly => Some(vec![(Regime::SteadyLowLoad, 1.0)]),
            LabelPolicy::HighVibrationOnly => Some(vec![(Regime::HighVibration, 1.0)]),
            LabelPolicy::Balanced => Some(
                Regime::ALL
                    .into_iter()
                    .zip([0.20, 0.25, 0.25, 0.20, 0.10])
                    .collect(),
            ),
        }
    }
}

/// How many of a part's referenced rows keep their label.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LabelBudget {
    /// Every referenced row.
    All,
    /// `round(f * referenced rows)`, at least one (the simulator protocol: 0.08).
    Fraction(f64),
    /// At most this many (all when there are fewer).
    Max(usize),
}

impl From<f64> for LabelBudget {
    fn from(f: f64) -> Self {
        LabelBudget::Fraction(f)
    }
}

impl LabelBudget {
    /// Short description, e.g. `8 % of the referenced rows`.
    pub fn describe(self) -> String {
        match self {
            LabelBudget::All => "every referenced row".to_string(),
            LabelBudget::Fraction(f) => format!("{} % of the referenced rows", 100.0 * f),
            LabelBudget::Max(n) => format!("at most {n} referenced rows"),
        }
    }

    /// Labels this budget keeps out of `available` referenced rows (errors for a bad budget).
    fn wanted(self, available: usize) -> Result<usize, DataError> {
        match self {
            LabelBudget::All => Ok(available),
            LabelBudget::Fraction(f) if f.is_finite() && f > 0.0 && f <= 1.0 => {
                Ok(((f * available as f64).round() as usize).max(1))
            }
            LabelBudget::Fraction(value) => Err(DataError::LabelFraction { value }),
            LabelBudget::Max(0) => Err(DataError::LabelFraction { value: 0.0 }),
            LabelBudget::Max(n) => Ok(n.min(available)),
        }
    }
}

/// A chosen set of labelled positions.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LabelMask {
    /// One flag per row of the series; only rows of the masked part can be set.
    pub labeled: Vec<bool>,
    /// Labelled rows, ascending.
    pub rows: Vec<usize>,
    /// Labels per stratum, indexed like `Series::strata.names`.
    pub per_stratum: Vec<usize>,
}

/// Splits `total` over `weights` by largest remainder (Hamilton's method).
fn apportion(total: usize, weights: &[f64]) -> Vec<usize> {
    let sum: f64 = weights.iter().sum();
    if sum <= 0.0 {
        return vec![0; weights.len()];
    }
    let exact: Vec<f64> = weights.iter().map(|w| total as f64 * w / sum).collect();
    let mut out: Vec<usize> = exact.iter().map(|e| e.floor() as usize).collect();
    let mut order: Vec<usize> = (0..weights.len()).collect();
    order.sort_by(|&a, &b| {
        (exact[b] - exact[b].floor())
            .total_cmp(&(exact[a] - exact[a].floor()))
            .then(a.cmp(&b))
    });
    let short = total - out.iter().sum::<usize>();
    for &i in order.iter().take(short) {
        out[i] += 1;
    }
    out
}

/// Chooses the `budget`'s share of the referenced rows of `part` by `policy`, reproducibly
/// for a given `seed`. Only rows with a reference value are eligible.
pub fn label_mask(
    series: &Series,
    part: Range<usize>,
    budget: impl Into<LabelBudget>,
    policy: LabelPolicy,
    seed: u64,
) -> Result<LabelMask, DataError> {
    let budget = budget.into();
    budget.wanted(1)?;
    let strata = &series.strata;
    let mut eligible: Vec<Vec<usize>> = vec![Vec::new(); strata.names.len()];
    for row in series.referenced_in(part.clone()) {
        eligible[usize::from(strata.codes[row])].push(row);
    }
    let available: usize = eligible.iter().map(Vec::len).sum();
    if available == 0 {
        return Err(DataError::NoLabels {
            path: series.source.clone(),
            part: format!("rows {}..{}", part.start, part.end),
        });
    }
    let wanted = budget.wanted(available)?;

    // Weight of each stratum under the policy.
    let weights: Vec<f64> = match policy.weights() {
        None => eligible.iter().map(|e| e.len() as f64).collect(),
        Some(named) => {
            let mut w = vec![0.0; strata.names.len()];
            for (regime, weight) in named {
                // A regime column's name, else the derived activity pattern's.
                let code = strata
                    .code_of(regime.name())
                    .or_else(|| strata.code_of(regime.activity_name()))
                    .ok_or_else(|| DataError::MissingStratum {
                        path: series.source.clone(),
                        policy: policy.name().to_string(),
                        stratum: regime.name().to_string(),
                        present: strata.names.join(", "),
                    })?;
                w[usize::from(code)] = weight;
            }
            w
        }
    };
    let capacity: usize = weights
        .iter()
        .zip(&eligible)
        .filter(|(w, _)| **w > 0.0)
        .map(|(_, e)| e.len())
        .sum();
    // "All" and "at most N" mean: of the rows the policy may use.
    let wanted = match budget {
        LabelBudget::Fraction(_) => wanted,
        LabelBudget::All | LabelBudget::Max(_) => wanted.min(capacity),
    };
    if wanted > capacity || wanted == 0 {
        return Err(DataError::NotEnoughLabels {
            path: series.source.clone(),
            policy: policy.name().to_string(),
            wanted,
            available: capacity,
        });
    }
    // Apportion, cap at what each stratum has, and hand the excess to strata with room.
    let mut quota = apportion(wanted, &weights);
    loop {
        let mut excess = 0;
        for (q, e) in quota.iter_mut().zip(&eligible) {
            if *q > e.len() {
                excess += *q - e.len();
                *q = e.len();
            }
        }
        if excess == 0 {
            break;
        }
        let room: Vec<f64> = weights
            .iter()
            .zip(quota.iter().zip(&eligible))
            .map(|(&w, (&q, e))| if w > 0.0 && q < e.len() { w } else { 0.0 })
            .collect();
        for (q, extra) in quota.iter_mut().zip(apportion(excess, &room)) {
            *q += extra;
        }
    }

    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut labeled = vec![false; series.len()];
    let mut rows = Vec::with_capacity(wanted);
    for (e, &q) in eligible.iter().zip(&quota) {
        for i in sample(&mut rng, e.len(), q) {
            labeled[e[i]] = true;
            rows.push(e[i]);
        }
    }
    rows.sort_unstable();
    Ok(LabelMask {
        labeled,
        rows,
        per_stratum: quota,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn apportion_is_exact_and_proportional() {
        assert_eq!(apportion(10, &[1.0, 1.0, 2.0]), vec![3, 2, 5]);
        assert_eq!(
            apportion(7, &[0.2, 0.25, 0.25, 0.2, 0.1])
                .iter()
                .sum::<usize>(),
            7
        );
        assert_eq!(apportion(3, &[0.0, 0.0]), vec![0, 0]);
    }
}
