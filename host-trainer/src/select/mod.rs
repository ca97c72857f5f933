//! What a run ships, why, and how far to trust each value.
//!
//! Every run measures the classical corrections ([`crate::classical`]) beside its network on
//! the same rows. Under `--method auto` the network does not start from nothing: it is trained
//! on what the classical correction chosen below leaves over, `y - c(x)`, and its value is
//! `c(x) + w r(x)`; `w = 1` is the candidate `neural`, `neural_shrunk` the best `w < 1`.
//!
//! Selection survives few references by rolling-origin cross-validation ([`crate::folds`]): each
//! candidate is refitted on the folds before each fold and scored on it. The classical
//! corrections form two nested families ([`FAMILIES`]: the target's own fits, the source's fit
//! adapted); in each the one-standard-error rule on paired folds keeps the member with fewest
//! parameters within one error of the family's lowest score ([`representatives`]). Where the
//! families' choices are within one paired error of each other too, cross-validation cannot
//! tell them apart and their mean ships, [`BLEND`]; else the lower score ([`classical_pick`]).
//! On a few hundred references either is as likely to be the better on the months that
//! follow, and their mean errs less than a pick (measured on short cuts of a real record,
//! `cargo xtask bench-short`, docs/real-data.md). Beside them, [`STACK`] combines every
//! correction with weights fitted on their out-of-fold values (scored out of fold itself);
//! it fits the most, so it ships only where it beats that pick by more than the standard error
//! of its advantage. The network on top of it ships only where
//! its advantage over it on the validation folds (the only ones out of sample for the
//! network) exceeds the standard error of that advantage. The shipped model's classical part
//! is refitted on every referenced row before the test part (the network ships as trained);
//! test figures are recorded, never used to choose. Any method other than `auto` ships its
//! network as trained.
//!
//! The interval around each value is conformal on the shipped candidate's out-of-fold
//! residuals (never on the rows that fitted it), weighted toward the later folds so that a
//! drifting record widens it, per stratum where the file names strata and a stratum has
//! enough rows.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

use crate::classical::Linear;
use crate::folds::{self, CvScore, Folds};
use crate::stats::rmse_of;

/// Fewest out-of-fold rows a stratum needs for an interval of its own.
pub const MIN_STRATUM_ROWS: usize = 30;

/// Name of the mean of the classical corrections that cross-validation cannot tell apart.
pub const BLEND: &str = "classical_blend";

/// Name of the convex combination of the classical corrections fitted on their out-of-fold
/// values ([`stack`]).
pub const STACK: &str = "classical_stack";

/// The corrections that combine the others ([`BLEND`], [`STACK`]), never members of either.
pub const COMBINED: [&str; 2] = [BLEND, STACK];

/// The classical corrections from the simplest to the most fitted, by the parameters each
/// fits on the target's references (0, 0, 2, 2, one per kept channel and the constant, one per channel
/// and the constant, one per PDS tap and the constant): of two with the same score the simpler ships
/// (names not listed come last).
pub const SIMPLICITY: [&str; 7] = [
    "uncorrected",
    "source_mlr",
    "slope_bias",
    "source_mlr_slope_bias",
    "mlr_selected",
    "mlr_labels",
    "pds",
];

/// Name of the neural transfer's candidate.
pub const NEURAL: &str = "neural";

/// Name of the shrunk network's candidate.
pub const SHRUNK: &str = "neural_shrunk";

/// One candidate's scores (engineering units).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Candidate {
    /// Name: a classical correction, [`NEURAL`] or [`SHRUNK`].
    pub name: String,
    /// Mean out-of-fold RMSE over its cross-validation folds (what selection looks at).
    #[serde(deserialize_with = "crate::stats::nan_as_null::one")]
    pub validation_rmse: f64,
    /// RMSE on the target's referenced test rows (reported, never used to choose; NaN when the
    /// test part has none).
    #[serde(deserialize_with = "crate::stats::nan_as_null::one")]
    pub test_rmse: f64,
    /// The cross-validation folds behind `validation_rmse` (absent in runs of older versions).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cv: Option<folds::CvScore>,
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

/// Conformal prediction intervals: the sorted absolute out-of-fold residuals of the shipped
/// model with their weights, overall and per stratum.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Interval {
    /// Sorted |residual| of every out-of-fold row.
    pub all: Vec<f64>,
    /// Weight of each entry of `all` (empty: all equal, as runs of older versions were).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub all_weights: Vec<f64>,
    /// Sorted |residual| per stratum with at least [`MIN_STRATUM_ROWS`] rows.
    pub per_stratum: BTreeMap<String, Vec<f64>>,
    /// Weights of `per_stratum`'s entries, as `all_weights`.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub per_stratum_weights: BTreeMap<String, Vec<f64>>,
}

/// The `ceil((n + 1) q)`-th smallest of `sorted` (infinite when `n` is too small for `q`).
pub fn conformal_quantile(sorted: &[f64], q: f64) -> f64 {
    weighted_conformal_quantile(sorted, &[], q)
}

/// The weighted conformal quantile of `sorted` with `weights` (empty: equal weights): the
/// smallest value whose share of the weight, the new point's counted as the largest weight
/// standing at infinity, reaches `q`; infinite when no value does (too few rows for `q`).
pub fn weighted_conformal_quantile(sorted: &[f64], weights: &[f64], q: f64) -> f64 {
    let w = |i: usize| weights.get(i).copied().unwrap_or(1.0);
    let new_point = (0..sorted.len()).map(w).fold(1.0_f64, f64::max);
    let total = (0..sorted.len()).map(w).sum::<f64>() + new_point;
    let mut acc = 0.0;
    for (i, &v) in sorted.iter().enumerate() {
        acc += w(i);
        // A small tolerance: the share of k equal weights must reach q at k = ceil((n+1) q).
        if acc >= q * total - 1e-9 * total {
            return v;
        }
    }
    if q <= 0.0 { 0.0 } else { f64::INFINITY }
}

/// Sorts `(|residual|, weight)` pairs by residual; returns both columns.
fn sorted_pairs(pairs: impl Iterator<Item = (f64, f64)>) -> (Vec<f64>, Vec<f64>) {
    let mut v: Vec<(f64, f64)> = pairs.map(|(r, w)| (r.abs(), w)).collect();
    v.sort_by(|a, b| a.0.total_cmp(&b.0));
    v.into_iter().unzip()
}

impl Interval {
    /// Fits the interval from out-of-fold residuals, their strata (an empty name: no stratum,
    /// the row counts only overall) and their weights.
    pub fn fit(residuals: &[f64], strata: &[&str], weights: &[f64]) -> Interval {
        let mut groups: BTreeMap<String, Vec<(f64, f64)>> = BTreeMap::new();
        for ((r, s), w) in residuals.iter().zip(strata).zip(weights) {
            if !s.is_empty() {
                groups.entry(s.to_string()).or_default().push((*r, *w));
            }
        }
        let (all, all_weights) =
            sorted_pairs(residuals.iter().copied().zip(weights.iter().copied()));
        let mut iv = Interval {
            all,
            all_weights,
            ..Interval::default()
        };
        for (name, v) in groups
            .into_iter()
            .filter(|(_, v)| v.len() >= MIN_STRATUM_ROWS)
        {
            let (r, w) = sorted_pairs(v.into_iter());
            iv.per_stratum.insert(name.clone(), r);
            iv.per_stratum_weights.insert(name, w);
        }
        iv
    }

    /// Half-width of the interval at nominal `coverage` for a row of `stratum`.
    pub fn half_width(&self, stratum: &str, coverage: f64) -> f64 {
        match self.per_stratum.get(stratum) {
            Some(v) => weighted_conformal_quantile(
                v,
                self.per_stratum_weights
                    .get(stratum)
                    .map_or(&[][..], Vec::as_slice),
                coverage,
            ),
            None => weighted_conformal_quantile(&self.all, &self.all_weights, coverage),
        }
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

/// One classical correction's values for selection.
pub struct ClassicalValues<'a> {
    /// The correction refitted on every referenced row before the test part (what ships).
    pub fit: &'a Linear,
    /// Out-of-fold values at each position of the folds' rows: fold `k` predicted by the
    /// correction fitted on the folds before it (NaN on the first fold).
    pub oof: Vec<f64>,
    /// Test values of `fit`.
    pub test: Vec<f64>,
}

/// Every candidate's values on the cross-validation folds and the test rows.
pub struct Scored<'a> {
    /// The referenced rows before the test part, in folds.
    pub folds: &'a Folds,
    /// References at each position of the folds' rows.
    pub reference: Vec<f64>,
    /// Stratum of each position of the folds' rows (empty: none named by the file).
    pub strata: Vec<&'a str>,
    /// The classical corrections.
    pub classical: Vec<ClassicalValues<'a>>,
    /// The network's values at each position of the folds' rows (only its validation folds
    /// are scored) and on the test rows.
    pub network: (Vec<f64>, Vec<f64>),
    /// The network's cross-fitted values at each position of the folds' rows
    /// ([`crate::train::cross_fit`]): on each validation fold, those of the checkpoint that
    /// scored best on the others. The interval of a shipped network is sized by these, not
    /// by the values of the checkpoint those very folds chose (empty: by those).
    pub network_held_out: Vec<f64>,
    /// The correction the network was trained on top of (`auto`), refitted as the classical
    /// candidates are (out of fold on the folds, on every row before the test part for what
    /// ships).
    pub base: Option<ClassicalValues<'a>>,
    /// References of the test rows.
    pub test: Vec<f64>,
}

fn rmse(pred: &[f64], reference: &[f64]) -> f64 {
    rmse_of(pred.iter().zip(reference).map(|(p, r)| p - r))
}

fn on_top(base: &[f64], network: &[f64], w: f64) -> Vec<f64> {
    base.iter().zip(network).map(|(c, n)| c + w * n).collect()
}

fn rank(name: &str) -> usize {
    SIMPLICITY
        .iter()
        .position(|s| *s == name)
        .unwrap_or(SIMPLICITY.len())
}

/// The classical corrections as nested families, each from the fewest parameters fitted on
/// the target's references to the most, each adding to the one before: the target's own
/// fits (the reading unchanged, a line in it, multi-linear in the kept channels, in all of
/// them) and the source's fit adapted to the target (unchanged, re-lined, its reading mapped
/// by PDS). Names in no family make one of their own.
pub const FAMILIES: [&[&str]; 2] = [
    &["uncorrected", "slope_bias", "mlr_selected", "mlr_labels"],
    &["source_mlr", "source_mlr_slope_bias", "pds"],
];

fn family(name: &str) -> usize {
    FAMILIES
        .iter()
        .position(|f| f.contains(&name))
        .unwrap_or(FAMILIES.len())
}

/// True when `scores[i]` is within one paired standard error of `scores[best]`: its excess
/// over it, fold by fold, is within that excess's own standard error. All scores are on the
/// same folds: two corrections that fail together on one hard fold differ by much less than
/// either's spread over the folds, which is why the error is the paired one.
fn within_error(scores: &[CvScore], i: usize, best: usize) -> bool {
    let (excess, se) = scores[i].excess_over(&scores[best]);
    i == best || excess <= se
}

/// Candidates `i` and `j` in order of score, the simpler first (by [`SIMPLICITY`]) on a tie.
fn by_score(names: &[&str], scores: &[CvScore], i: usize, j: usize) -> std::cmp::Ordering {
    scores[i]
        .mean
        .total_cmp(&scores[j].mean)
        .then(rank(names[i]).cmp(&rank(names[j])))
}

/// Each family's representative ([`FAMILIES`], in their order): of the members within one
/// paired error of the family's lowest score, the one with fewest parameters (by [`SIMPLICITY`]);
/// none for a family without a finite score. Within a family the rule trades a little fit
/// for fewer parameters, which is what few references ask for.
pub fn representatives(names: &[&str], scores: &[CvScore]) -> Vec<usize> {
    let order = |&i: &usize, &j: &usize| by_score(names, scores, i, j);
    (0..=FAMILIES.len())
        .filter_map(|f| {
            let members: Vec<usize> = (0..scores.len())
                .filter(|&i| {
                    scores[i].mean.is_finite() && family(names[i]) == f && names[i] != STACK
                })
                .collect();
            let best = *members.iter().min_by(|a, b| order(a, b))?;
            members
                .into_iter()
                .filter(|&i| within_error(scores, i, best))
                .min_by(|&i, &j| rank(names[i]).cmp(&rank(names[j])).then(order(&i, &j)))
        })
        .collect()
}

/// The classical corrections cross-validation cannot tell apart: the family representatives
/// ([`representatives`]) within one paired error of the lowest of them, the lowest first;
/// empty when no score is finite. Across families the score decides, never the parameter
/// count, which would prefer the source's unadapted fit to a target fit merely for fitting
/// less.
pub fn indistinguishable(names: &[&str], scores: &[CvScore]) -> Vec<usize> {
    let reps = representatives(names, scores);
    let Some(best) = reps
        .iter()
        .copied()
        .min_by(|&i, &j| by_score(names, scores, i, j))
    else {
        return Vec::new();
    };
    let near = |&i: &usize| i != best && within_error(scores, i, best);
    std::iter::once(best)
        .chain(reps.iter().copied().filter(near))
        .collect()
}

/// The score of each of `oof` (out-of-fold values over `folds`' rows) against `reference` on
/// every scored fold ([`Folds::scored`]): what every classical choice compares.
fn scores_on<'a>(
    folds: &Folds,
    oof: impl IntoIterator<Item = &'a Vec<f64>>,
    reference: &[f64],
) -> Vec<CvScore> {
    oof.into_iter()
        .map(|o| CvScore::of(folds, o, reference, folds.scored()))
        .collect()
}

/// The mean of the classical corrections `fits` (out-of-fold values `oof` over `folds`' rows,
/// references `reference`) that cross-validation cannot tell apart ([`indistinguishable`]),
/// named [`BLEND`], with its out-of-fold values; None unless there are two at least.
pub fn blend(
    folds: &Folds,
    fits: &[Linear],
    oof: &[Vec<f64>],
    reference: &[f64],
) -> Option<(Linear, Vec<f64>)> {
    let names: Vec<&str> = fits.iter().map(|f| f.name.as_str()).collect();
    let scores = scores_on(folds, oof, reference);
    let members = indistinguishable(&names, &scores);
    if members.len() < 2 {
        return None;
    }
    let chosen: Vec<&Linear> = members.iter().map(|&i| &fits[i]).collect();
    let n = members.len() as f64;
    let values = (0..reference.len())
        .map(|r| members.iter().map(|&i| oof[i][r]).sum::<f64>() / n)
        .collect();
    Some((Linear::mean_of(BLEND, &chosen), values))
}

/// The classical correction to ship of `names` scored `scores`: the blend ([`blend`]) where
/// there is one, else the lowest score; then the stack ([`stack`]) instead where it beats that
/// one by more than the paired standard error of its advantage on two folds at least (it fits
/// the most, so the one-standard-error rule asks the most of it); None when no score is finite.
pub fn classical_pick(names: &[&str], scores: &[CvScore]) -> Option<usize> {
    let pick = plain_pick(names, scores);
    let stack = names
        .iter()
        .position(|n| *n == STACK)
        .filter(|&i| scores[i].mean.is_finite());
    match (pick, stack) {
        (Some(p), Some(s)) if stack_pays(&scores[s], &scores[p]) => Some(s),
        (None, s) => s,
        (p, _) => p,
    }
}

/// The blend where there is one, else the lowest score of [`indistinguishable`].
fn plain_pick(names: &[&str], scores: &[CvScore]) -> Option<usize> {
    names
        .iter()
        .position(|n| *n == BLEND)
        .filter(|&i| scores[i].mean.is_finite())
        .or_else(|| indistinguishable(names, scores).first().copied())
}

/// True when `stack`'s advantage over `pick`, fold by fold, exceeds its standard error on two
/// folds at least.
fn stack_pays(stack: &CvScore, pick: &CvScore) -> bool {
    let (excess, se) = stack.excess_over(pick);
    stack.folds.len() >= 2 && -excess > se
}

/// The convex combination of the classical corrections `fits` (out-of-fold values `oof` over
/// `folds`' rows, references `reference`; [`COMBINED`] and `uncorrected` left out) whose
/// weights fit their out-of-fold values on every scored fold best
/// ([`crate::linalg::simplex_least_squares`]), named [`STACK`], with out-of-fold values of its
/// own: each scored fold predicted with the weights fitted on the scored folds before it (the
/// first, with none before it, by the correction that would ship without the stack). None with
/// fewer than two members or no scored fold.
///
/// On a few hundred references the best single correction on the months that follow is a
/// different one from run to run; a combination fitted out of fold errs less than a pick
/// where the corrections err differently (measured on the simulator's lines, its sparse case
/// and short cuts of a real record, docs/real-data.md).
pub fn stack(
    folds: &Folds,
    fits: &[Linear],
    oof: &[Vec<f64>],
    reference: &[f64],
) -> Option<(Linear, Vec<f64>)> {
    let members: Vec<usize> = (0..fits.len())
        .filter(|&i| !COMBINED.contains(&fits[i].name.as_str()) && fits[i].name != "uncorrected")
        .collect();
    let scored = folds.scored();
    if members.len() < 2 || scored.is_empty() {
        return None;
    }
    let first = folds.span(scored.start).start;
    // The weights fitted on the out-of-fold values of rows `first..end` (equal ones on none).
    let weights_on = |end: usize| {
        let columns: Vec<Vec<f64>> = members
            .iter()
            .map(|&i| oof[i][first..end].to_vec())
            .collect();
        crate::linalg::simplex_least_squares(&columns, &reference[first..end])
            .unwrap_or_else(|| vec![1.0 / members.len() as f64; members.len()])
    };
    // Before any scored fold there is nothing to fit weights on: there the stack is what
    // would ship without it ([`plain_pick`]), so that fold neither favours nor penalises it.
    let names: Vec<&str> = fits.iter().map(|f| f.name.as_str()).collect();
    let prior = plain_pick(&names, &scores_on(folds, oof, reference));
    let mut values = vec![f64::NAN; reference.len()];
    for k in scored.clone() {
        let w = weights_on(folds.span(k).start);
        for r in folds.span(k) {
            values[r] = match prior {
                Some(p) if k == scored.start => oof[p][r],
                _ => members.iter().zip(&w).map(|(&i, w)| w * oof[i][r]).sum(),
            };
        }
    }
    let w = weights_on(folds.span(scored.end - 1).end);
    let chosen: Vec<&Linear> = members.iter().map(|&i| &fits[i]).collect();
    Some((Linear::weighted_mean_of(STACK, &chosen, &w), values))
}

/// The classical correction `auto` ships (and trains its network on top of), by
/// [`classical_pick`] over every fold with one before it.
pub fn classical_choice(
    folds: &Folds,
    classical: &[(&str, Vec<f64>)],
    reference: &[f64],
) -> Option<usize> {
    let names: Vec<&str> = classical.iter().map(|(n, _)| *n).collect();
    let scores = scores_on(folds, classical.iter().map(|(_, oof)| oof), reference);
    classical_pick(&names, &scores)
}

/// The network's advantage over the chosen classical correction on the validation folds:
/// per fold `classical RMSE - network RMSE`, its mean and standard error.
#[derive(Clone, Debug, PartialEq)]
struct Advantage {
    weight: f64,
    score: CvScore,
    mean: f64,
    se: f64,
}

/// Weights tried for the network on top of its base (1 is `neural`, the best other one
/// `neural_shrunk`).
const WEIGHTS: [f64; 4] = [1.0, 0.75, 0.5, 0.25];

/// The weight of the network on its base where the folds cannot tell the two apart: their
/// mean, as `classical_blend` is of two classical corrections.
const HALF: f64 = 0.5;

impl Advantage {
    /// Ahead by more than the standard error of the advantage, on two folds at least.
    fn pays(&self) -> bool {
        self.score.folds.len() >= 2 && self.mean > self.se && self.mean > 0.0
    }

    /// Ahead, on two folds at least, but within that error: the folds cannot tell the
    /// network on top from its base.
    fn indistinct(&self) -> bool {
        self.score.folds.len() >= 2 && self.mean > 0.0 && !self.pays()
    }

    /// Whether the mean of the network on top and the classical correction `pick` ships:
    /// they are indistinct and `pick` is the network's base (the mean is then the base
    /// plus [`HALF`] the network).
    fn halves(&self, scored: &Scored<'_>, pick: usize) -> bool {
        self.indistinct()
            && scored
                .base
                .as_ref()
                .is_some_and(|b| b.fit.name == scored.classical[pick].fit.name)
    }
}

/// A candidate's out-of-fold values, the folds they are scored on, and its score there.
struct OutOfFold {
    values: Vec<f64>,
    folds: std::ops::Range<usize>,
    score: CvScore,
    /// What the interval is fitted on, if not `values` on `folds`: values whose residuals
    /// no fold chose, and their folds.
    calibration: Option<(Vec<f64>, std::ops::Range<usize>)>,
}

/// The candidates scored so far, each with what it ships and its out-of-fold values.
#[derive(Default)]
struct Board {
    candidates: Vec<Candidate>,
    shipped_by: Vec<(Shipped, OutOfFold)>,
}

impl Board {
    /// Records candidate `name`, shipping `shipped`, scored `oof`, with `test_rmse` on the
    /// test part (reported, never used to choose).
    fn push(&mut self, name: &str, shipped: Shipped, oof: OutOfFold, test_rmse: f64) {
        self.candidates.push(Candidate {
            name: name.into(),
            validation_rmse: oof.score.mean,
            test_rmse,
            cv: Some(oof.score.clone()),
        });
        self.shipped_by.push((shipped, oof));
    }

    fn index_of(&self, name: &str) -> Option<usize> {
        self.candidates.iter().position(|c| c.name == name)
    }

    /// "name mean ± se".
    fn describe(&self, i: usize) -> String {
        let c = &self.candidates[i];
        let se = c.cv.as_ref().map_or(0.0, |s| s.se);
        format!("{} {:.4} ± {:.4}", c.name, c.validation_rmse, se)
    }
}

/// Every classical correction onto the board, scored on every fold; returns the index of the
/// lowest score (none when no fold could be scored).
fn classical_candidates(scored: &Scored<'_>, board: &mut Board) -> Option<usize> {
    let folds = scored.folds;
    let names: Vec<&str> = scored
        .classical
        .iter()
        .map(|c| c.fit.name.as_str())
        .collect();
    let oof = scored.classical.iter().map(|c| &c.oof);
    let scores = scores_on(folds, oof, &scored.reference);
    let pick = classical_pick(&names, &scores);
    for (c, cv) in scored.classical.iter().zip(scores) {
        let shipped = Shipped::Classical {
            correction: c.fit.clone(),
        };
        let oof = OutOfFold {
            values: c.oof.clone(),
            folds: folds.scored(),
            score: cv,
            calibration: None,
        };
        board.push(&c.fit.name, shipped, oof, rmse(&c.test, &scored.test));
    }
    pick
}

/// The network onto the board (alone, or on its base at full weight and at the best
/// shrunk weight, scored on the validation folds); returns its advantage over the classical
/// `pick` on those folds, when it has a base and there is a pick.
fn network_candidates(
    scored: &Scored<'_>,
    pick: Option<usize>,
    board: &mut Board,
) -> Option<Advantage> {
    let folds = scored.folds;
    let reference = &scored.reference;
    let (nv, nt) = &scored.network;
    let held_out = (!scored.network_held_out.is_empty()).then_some(&scored.network_held_out);
    let Some(b) = scored.base.as_ref() else {
        let cv = CvScore::of(folds, nv, reference, folds.validation());
        let oof = OutOfFold {
            values: nv.clone(),
            folds: folds.validation(),
            score: cv,
            calibration: held_out.map(|h| (h.clone(), folds.validation())),
        };
        board.push(NEURAL, Shipped::Neural, oof, rmse(nt, &scored.test));
        return None;
    };
    let against = pick.map(|i| {
        CvScore::of(
            folds,
            &scored.classical[i].oof,
            reference,
            folds.validation(),
        )
    });
    let tried: Vec<Advantage> = WEIGHTS
        .iter()
        .map(|&weight| {
            let on = on_top(&b.oof, nv, weight);
            let score = CvScore::of(folds, &on, reference, folds.validation());
            let (mean, se) = match &against {
                Some(a) => a.excess_over(&score),
                None => (f64::NAN, f64::NAN),
            };
            Advantage {
                weight,
                score,
                mean,
                se,
            }
        })
        .collect();
    let full = &tried[0];
    let best_shrunk = tried[1..]
        .iter()
        .min_by(|x, y| x.score.mean.total_cmp(&y.score.mean))
        .unwrap_or(full);
    // The better of the two (the full network on a tie): against one classical score, the
    // largest advantage is the lowest network score.
    let better = [full, best_shrunk]
        .into_iter()
        .filter(|a| a.mean.is_finite())
        .min_by(|x, y| x.score.mean.total_cmp(&y.score.mean))
        .cloned();
    // Where the folds cannot tell it from its base, the shrunk network is their mean.
    let shrunk = match (&better, pick) {
        (Some(a), Some(i)) if a.halves(scored, i) => {
            tried.iter().find(|t| t.weight == HALF).unwrap_or(full)
        }
        _ => best_shrunk,
    };
    for (name, a) in [(NEURAL, full), (SHRUNK, shrunk)] {
        let shipped = Shipped::Residual {
            base: b.fit.clone(),
            weight: a.weight,
        };
        let oof = OutOfFold {
            values: on_top(&b.oof, nv, a.weight),
            folds: folds.validation(),
            score: a.score.clone(),
            calibration: Some(scaled_base(
                scored,
                b,
                &on_top(&b.oof, held_out.unwrap_or(nv), a.weight),
            )),
        };
        let test = rmse(&on_top(&b.test, nt, a.weight), &scored.test);
        board.push(name, shipped, oof, test);
    }
    better
}

/// What `auto` ships, and why: the lowest cross-validated classical correction (the line
/// through the references when no fold could be scored), the network on top where its
/// advantage over it exceeds its standard error on two folds at least, or their mean where
/// the network is ahead within that error. The mean was replayed on the runs'
/// `candidates.csv` before it was kept: 98 short UCI cuts 0.791 -> 0.790 of the best single
/// correction (geometric mean; 17 changed, 10 better), the long UCI CO runs 1.061 / 1.034
/// -> 0.989 / 0.982, the simulator's sparse case unchanged.
fn decide(
    scored: &Scored<'_>,
    board: &Board,
    pick: Option<usize>,
    advantage: Option<&Advantage>,
) -> (usize, String) {
    let folds = scored.folds;
    let rows = folds.rows.len();
    let names: Vec<&str> = scored
        .classical
        .iter()
        .map(|c| c.fit.name.as_str())
        .collect();
    // No fold to score (a handful of references): the line through them, if two.
    let fallback = if rows >= 2 {
        "slope_bias"
    } else {
        "uncorrected"
    };
    let classical = pick
        .or_else(|| names.iter().position(|n| *n == fallback))
        .unwrap_or(0);
    let why_classical = match pick {
        None => format!(
            "no fold could be scored on {rows} referenced rows before the test part (every fold needs one before it): {} ships",
            board.candidates[classical].name
        ),
        Some(i) if names[i] == STACK => {
            let scores: Vec<CvScore> = (0..names.len())
                .filter_map(|j| board.candidates[j].cv.clone())
                .collect();
            let beaten = plain_pick(&names, &scores).unwrap_or(i);
            let (excess, se) = scores[i].excess_over(&scores[beaten]);
            format!(
                "the convex combination of the classical corrections fitted on their out-of-fold values, {}, ahead of the one the one-standard-error rule keeps, {}, by {:.4} ± {:.4} RMSE on {} folds ({rows} referenced rows before the test part)",
                board.describe(i),
                board.describe(beaten),
                -excess,
                se,
                folds.scored().len(),
            )
        }
        Some(i) if names[i] == BLEND => {
            // The members, as `blend` chose them: the single corrections' scores.
            let singles: Vec<usize> = (0..names.len())
                .filter(|&j| !COMBINED.contains(&names[j]))
                .collect();
            let single_names: Vec<&str> = singles.iter().map(|&j| names[j]).collect();
            let scores: Vec<CvScore> = singles
                .iter()
                .filter_map(|&j| board.candidates[j].cv.clone())
                .collect();
            let members: Vec<usize> = indistinguishable(&single_names, &scores)
                .into_iter()
                .map(|k| singles[k])
                .collect();
            let listed: Vec<&str> = members.iter().map(|&j| names[j]).collect();
            format!(
                "the mean of the {} classical corrections that cross-validation cannot tell apart (each family's fewest parameters within one paired standard error of its lowest, and those within one paired standard error of the lowest of them, {}; {} folds, {rows} referenced rows before the test part): {}, {}",
                members.len(),
                members
                    .first()
                    .map_or(String::new(), |&j| board.describe(j)),
                folds.scored().len(),
                listed.join(" + "),
                board.describe(i)
            )
        }
        Some(i) => format!(
            "lowest cross-validated RMSE of the classical corrections each family keeps (its fewest parameters within one paired standard error of its lowest; no other family's within one paired standard error of it; {} folds, {rows} referenced rows before the test part): {}",
            folds.scored().len(),
            board.describe(i)
        ),
    };
    let base = scored.base.as_ref().map_or("", |b| b.fit.name.as_str());
    match advantage {
        Some(a) if a.pays() => {
            let name = if a.weight == 1.0 { NEURAL } else { SHRUNK };
            let i = board.index_of(name).unwrap_or(classical);
            (
                i,
                format!(
                    "network ({base} + {} x network) beats the best classical correction {} on {} validation folds by {:.4} ± {:.4} RMSE; {why_classical}",
                    a.weight,
                    board.candidates[classical].name,
                    a.score.folds.len(),
                    a.mean,
                    a.se
                ),
            )
        }
        Some(a) if a.halves(scored, classical) => (
            board.index_of(SHRUNK).unwrap_or(classical),
            format!(
                "network ({base} + {HALF} x network): the mean of the network on top and the best classical correction {base}, which the folds cannot tell apart (the network ahead on {} validation folds by {:.4} ± {:.4} RMSE, within one standard error); {why_classical}",
                a.score.folds.len(),
                a.mean,
                a.se
            ),
        ),
        Some(a) => (
            classical,
            format!(
                "{why_classical}; the network on top does not pay: its advantage over the best classical correction on {} validation folds is {:.4} ± {:.4} RMSE (shipped only above one standard error, with two folds at least)",
                a.score.folds.len(),
                a.mean,
                a.se
            ),
        ),
        None => (classical, why_classical),
    }
}

/// What the interval of the network on top of its base `b` is fitted on, given its values
/// `on` (cross-fitted where the run has them): the base's out-of-fold residuals on every
/// scored fold, scaled by the network's RMSE over the base's on the validation folds, where
/// both are out of sample. The validation folds alone hold a few dozen residuals one fold
/// past the network's training labels; the base's hold every fold's, the earliest and the
/// hardest too. Replayed on 93 runs (short UCI cuts, the simulator's lines, fleets, the
/// sparse case, the long UCI runs) the test coverage came nearer 90 % (mean distance 8.0
/// points against 9.3, 52 runs within 85-95 % against 47). Without a finite ratio: `on`
/// itself on the validation folds.
fn scaled_base(
    scored: &Scored<'_>,
    b: &ClassicalValues<'_>,
    on: &[f64],
) -> (Vec<f64>, std::ops::Range<usize>) {
    let folds = scored.folds;
    let reference = &scored.reference;
    let validation_rmse = |v: &[f64]| {
        rmse_of(
            folds
                .validation()
                .flat_map(|k| folds.span(k))
                .filter(|&i| v[i].is_finite() && b.oof[i].is_finite())
                .map(|i| v[i] - reference[i]),
        )
    };
    let ratio = validation_rmse(on) / validation_rmse(&b.oof);
    if !ratio.is_finite() {
        return (on.to_vec(), folds.validation());
    }
    let scaled = b
        .oof
        .iter()
        .zip(reference)
        .map(|(c, r)| r + ratio * (c - r))
        .collect();
    (scaled, folds.scored())
}

/// The interval fitted on a candidate's out-of-fold residuals `oof` on folds `which`.
fn fitted_interval(scored: &Scored<'_>, oof: &[f64], which: std::ops::Range<usize>) -> Interval {
    let folds = scored.folds;
    let (mut residuals, mut strata, mut weights) = (Vec::new(), Vec::new(), Vec::new());
    for k in which {
        for i in folds.span(k) {
            if oof[i].is_finite() {
                residuals.push(oof[i] - scored.reference[i]);
                strata.push(scored.strata.get(i).copied().unwrap_or(""));
                // Later folds count more, as in the scores: their fits are closer to the
                // shipped one, and a drifting record widens the interval.
                weights.push(folds.before(k).len() as f64);
            }
        }
    }
    Interval::fit(&residuals, &strata, &weights)
}

/// Scores every candidate and chooses: by cross-validation when `auto`, else the network.
/// The interval is fitted on the shipped candidate's out-of-fold residuals.
pub fn choose(scored: &Scored<'_>, auto: bool, method: &str) -> Selection {
    let mut board = Board::default();
    let pick = classical_candidates(scored, &mut board);
    let n_classical = scored.classical.len();
    let advantage = network_candidates(scored, pick, &mut board);
    let (pick, reason) = if auto {
        decide(scored, &board, pick, advantage.as_ref())
    } else {
        (
            n_classical,
            format!(
                "--method {method} ships its network; cross-validated RMSE {:.4}",
                board.candidates[n_classical].validation_rmse
            ),
        )
    };
    let chosen = board.candidates[pick].name.clone();
    let (shipped, oof) = board.shipped_by.swap_remove(pick);
    Selection {
        chosen,
        interval: match &oof.calibration {
            Some((values, folds)) => fitted_interval(scored, values, folds.clone()),
            None => fitted_interval(scored, &oof.values, oof.folds),
        },
        candidates: board.candidates,
        reason,
        shipped,
    }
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

    /// 20 training and 20 validation rows: four folds each, fold 0 never scored.
    fn folds() -> Folds {
        Folds::new(&(0..20).collect::<Vec<_>>(), &(20..40).collect::<Vec<_>>())
    }

    /// References 0, 1, 2, ... and values off by `error(fold)` (NaN on fold 0).
    fn off(error: impl Fn(usize) -> f64) -> Vec<f64> {
        (0..40)
            .map(|i| {
                if i < 5 {
                    f64::NAN
                } else {
                    i as f64 + error(i / 5)
                }
            })
            .collect()
    }

    fn scored<'a>(
        f: &'a Folds,
        classical: Vec<(&'a Linear, Vec<f64>, f64)>,
        network: Vec<f64>,
        base: Option<&'a Linear>,
    ) -> Scored<'a> {
        Scored {
            folds: f,
            reference: (0..40).map(f64::from).collect(),
            strata: vec![""; 40],
            classical: classical
                .into_iter()
                .map(|(fit, oof, test_error)| ClassicalValues {
                    fit,
                    oof,
                    test: vec![test_error; 4],
                })
                .collect(),
            network: (network, vec![0.0; 4]),
            network_held_out: Vec::new(),
            base: base.map(|fit| ClassicalValues {
                fit,
                oof: off(|_| 0.4),
                test: vec![0.0; 4],
            }),
            test: vec![0.0; 4],
        }
    }

    #[test]
    fn auto_chooses_by_cross_validation_and_never_by_test() {
        let (a, b) = (lin("slope_bias"), lin("mlr_labels"));
        let f = folds();
        // mlr_labels is better on every fold, slope_bias on test: the folds win.
        let s = scored(
            &f,
            vec![(&a, off(|_| 0.5), 0.0), (&b, off(|_| 0.2), 0.9)],
            vec![0.0; 40],
            None,
        );
        let sel = choose(&s, true, "auto");
        assert_eq!(sel.chosen, "mlr_labels", "{}", sel.reason);
        assert_eq!(sel.candidates.len(), 3);
        let cv = sel.candidates[1].cv.as_ref().unwrap();
        assert_eq!((cv.first_fold, cv.folds.len()), (1, 7));
        assert!((sel.candidates[1].validation_rmse - 0.2).abs() < 1e-12);
        assert!((sel.candidates[0].test_rmse - 0.0).abs() < 1e-12);
        // The interval is the shipped candidate's out-of-fold residuals: 35 rows of 0.2.
        assert_eq!(sel.interval.all.len(), 35);
        assert!((sel.interval.half_width("", 0.9) - 0.2).abs() < 1e-12);
        // Without auto the network ships, whatever the scores.
        let sel = choose(&s, false, "pi-longnet-cnn");
        assert_eq!(
            (sel.chosen.as_str(), &sel.shipped),
            (NEURAL, &Shipped::Neural)
        );
    }

    #[test]
    fn the_lowest_weighted_mean_ships() {
        let (a, b) = (lin("slope_bias"), lin("pds"));
        let f = folds();
        // pds is worse on the early folds (fits on few rows), better on the later ones (fits
        // on many): weighted by the rows each fit learnt from, it wins.
        let late = |k: usize| if k < 4 { 0.8 } else { 0.3 };
        let s = scored(
            &f,
            vec![(&b, off(late), 0.0), (&a, off(|_| 0.45), 0.0)],
            vec![0.0; 40],
            None,
        );
        let sel = choose(&s, true, "auto");
        assert_eq!(sel.chosen, "pds", "{}", sel.reason);
        let cv = sel.candidates[0].cv.as_ref().unwrap();
        assert!(
            cv.mean < 0.45 && cv.folds.iter().sum::<f64>() / 7.0 > 0.45,
            "{cv:?}"
        );
    }

    #[test]
    fn corrections_within_one_paired_error_ship_as_their_mean() {
        let with_intercept = |name: &str, intercept: f64| Linear {
            intercept,
            ..lin(name)
        };
        let fits = vec![
            with_intercept("mlr_labels", 0.0),
            with_intercept("mlr_selected", 0.3),
            with_intercept("source_mlr", 0.6),
            with_intercept("pds", 9.0),
        ];
        let f = folds();
        fn base(k: usize) -> f64 {
            0.2 + 0.1 * (k % 2) as f64
        }
        // mlr_selected trails mlr_labels by a little that changes sign fold to fold, the
        // source's fit by more, also within its paired error; pds by 0.3 on every fold.
        fn near(k: usize) -> f64 {
            base(k) + if k.is_multiple_of(2) { 0.10 } else { -0.06 }
        }
        fn further(k: usize) -> f64 {
            base(k) + if k.is_multiple_of(2) { 0.16 } else { -0.08 }
        }
        let oof = vec![off(base), off(near), off(further), off(|k| base(k) + 0.3)];
        let reference: Vec<f64> = (0..40).map(f64::from).collect();
        let scores: Vec<CvScore> = oof
            .iter()
            .map(|o| CvScore::of(&f, o, &reference, f.scored()))
            .collect();
        let names: Vec<&str> = fits.iter().map(|f| f.name.as_str()).collect();
        // Each family keeps its fewest parameters within one error (mlr_selected; the
        // source's fit), and the two are within one error of each other.
        assert_eq!(representatives(&names, &scores), vec![1, 2]);
        assert_eq!(indistinguishable(&names, &scores), vec![1, 2]);
        let (mean, values) = blend(&f, &fits, &oof, &reference).unwrap();
        assert_eq!(mean.name, BLEND);
        assert!((mean.intercept - 0.45).abs() < 1e-12 && mean.weights == vec![1.0]);
        assert!(values[0].is_nan());
        assert!((values[5] - (5.0 + (near(1) + further(1)) / 2.0)).abs() < 1e-12);
        // With the blend among the candidates it ships, and the reason names its members.
        let s = scored(
            &f,
            fits.iter()
                .chain(std::iter::once(&mean))
                .zip(oof.iter().chain(std::iter::once(&values)))
                .map(|(fit, o)| (fit, o.clone(), 0.0))
                .collect(),
            vec![0.0; 40],
            None,
        );
        let sel = choose(&s, true, "auto");
        assert_eq!(sel.chosen, BLEND, "{}", sel.reason);
        assert!(
            sel.reason.contains("mlr_selected + source_mlr"),
            "{}",
            sel.reason
        );
        // A clear lead (the same excess on every fold) of one family over the other: no
        // blend, the lower ships alone.
        let oof = vec![off(base), off(|k| base(k) + 0.02)];
        let fits = [fits[0].clone(), fits[2].clone()];
        assert!(blend(&f, &fits, &oof, &reference).is_none());
        let s = scored(
            &f,
            vec![
                (&fits[0], oof[0].clone(), 0.0),
                (&fits[1], oof[1].clone(), 0.0),
            ],
            vec![0.0; 40],
            None,
        );
        assert_eq!(choose(&s, true, "auto").chosen, "mlr_labels");
    }

    #[test]
    fn the_stack_ships_where_it_beats_the_pick_by_more_than_its_error() {
        let with_intercept = |name: &str, intercept: f64| Linear {
            intercept,
            ..lin(name)
        };
        let f = folds();
        let reference: Vec<f64> = (0..40).map(f64::from).collect();
        let zero_mean = |i: usize| [0.1, -0.1, 0.2, -0.2, 0.0][i % 5];
        let values = |error: &dyn Fn(usize) -> f64| -> Vec<f64> {
            (0..40)
                .map(|i| if i < 5 { f64::NAN } else { i as f64 + error(i) })
                .collect()
        };
        let ship = |fits: &[Linear], oof: Vec<Vec<f64>>| {
            let (mut fits, mut oof) = (fits.to_vec(), oof);
            let (fit, v) = stack(&f, &fits, &oof, &reference).unwrap();
            fits.push(fit);
            oof.push(v);
            let s = scored(
                &f,
                fits.iter()
                    .zip(&oof)
                    .map(|(fit, o)| (fit, o.clone(), 0.0))
                    .collect(),
                vec![0.0; 40],
                None,
            );
            (choose(&s, true, "auto"), fits)
        };
        // Two corrections that err the opposite way row by row: their mean is exact, and the
        // stack, fitted out of fold, finds it on every fold.
        let fits = [
            with_intercept("uncorrected", 5.0),
            with_intercept("slope_bias", 1.0),
            with_intercept("source_mlr", -1.0),
        ];
        let oof = vec![
            values(&|_| 3.0),
            values(&|i| 0.5 + zero_mean(i)),
            values(&|i| -0.5 - zero_mean(i)),
        ];
        let (sel, fits) = ship(&fits, oof);
        assert_eq!(sel.chosen, STACK, "{}", sel.reason);
        assert!(sel.reason.contains("convex combination"), "{}", sel.reason);
        // Half of each, nothing of the uncorrected reading (never a member).
        assert!(fits[3].intercept.abs() < 1e-9, "{:?}", fits[3]);
        // Its first scored fold is the plain pick's (nothing to fit weights on before it),
        // every later one exact.
        let cv = sel.candidates[3].cv.as_ref().unwrap();
        assert!(cv.folds.len() == 7 && cv.folds[0] > 0.4, "{cv:?}");
        assert!(cv.folds[1..].iter().all(|&e| e < 1e-9), "{cv:?}");
        // One correction right up to noise, the other off by a constant: the stack is that
        // one alone, no better, and the one-standard-error rule keeps the plain pick.
        let fits = [
            with_intercept("slope_bias", 0.0),
            with_intercept("pds", 2.0),
        ];
        let oof = vec![values(&zero_mean), values(&|i| 1.0 + zero_mean(i))];
        let (sel, fits) = ship(&fits, oof);
        assert_eq!(sel.chosen, "slope_bias", "{}", sel.reason);
        assert!(fits[2].intercept.abs() < 1e-9, "{:?}", fits[2]);
        // Fewer than two members: no stack.
        let one = [
            with_intercept("uncorrected", 0.0),
            with_intercept("pds", 0.0),
        ];
        assert!(
            stack(
                &f,
                &one,
                &[values(&zero_mean), values(&zero_mean)],
                &reference
            )
            .is_none()
        );
    }

    #[test]
    fn the_network_ships_only_where_its_advantage_exceeds_its_error() {
        let a = lin("slope_bias");
        let f = folds();
        // The network's values by fold (NaN on the training folds 0..=3), on a base 0.4 high
        // on every fold, chosen by `auto`.
        let by_fold = |value: fn(usize) -> f64| -> Vec<f64> {
            (0..40)
                .map(|i| if i < 20 { f64::NAN } else { value(i / 5) })
                .collect()
        };
        let on_line = |network: Vec<f64>| {
            let s = scored(&f, vec![(&a, off(|_| 0.4), 0.0)], network, Some(&a));
            choose(&s, true, "auto")
        };
        // The network takes off the base's 0.4 on every validation fold (rows 20..40): it
        // pays on all four of them.
        let s = scored(
            &f,
            vec![(&a, off(|_| 0.4), 0.0)],
            by_fold(|_| -0.4),
            Some(&a),
        );
        let sel = choose(&s, true, "auto");
        assert_eq!(sel.chosen, NEURAL, "{}", sel.reason);
        assert_eq!(
            sel.shipped,
            Shipped::Residual {
                base: a.clone(),
                weight: 1.0
            }
        );
        // Its interval is the base's residuals on every scored fold (35 rows), scaled by the
        // network's RMSE over the base's on the validation folds: exact, so 0.
        assert_eq!(sel.interval.all.len(), 35);
        assert!(sel.interval.half_width("", 0.9) < 1e-12);
        // With cross-fitted values (0.3 off on every validation row) the same network ships,
        // chosen by its own values, and the scale is theirs: 0.4 x 0.3 / 0.4.
        let mut held = s;
        held.network_held_out = by_fold(|_| -0.1);
        let sel = choose(&held, true, "auto");
        assert_eq!(sel.chosen, NEURAL, "{}", sel.reason);
        assert_eq!(sel.interval.all.len(), 35);
        assert!((sel.interval.half_width("", 0.9) - 0.3).abs() < 1e-12);
        // The base 0.4 off on the training folds and 0.8 on the validation folds, where the
        // network brings it to 0.2: the scale is a quarter, the training folds' residuals 0.1.
        let mut drifting = held;
        let base_oof = off(|k| if k < 4 { 0.4 } else { 0.8 });
        drifting.base.as_mut().unwrap().oof = base_oof.clone();
        drifting.classical[0].oof = base_oof;
        drifting.network.0 = by_fold(|_| -0.6);
        drifting.network_held_out = drifting.network.0.clone();
        let sel = choose(&drifting, true, "auto");
        assert_eq!(sel.chosen, NEURAL, "{}", sel.reason);
        let iv = &sel.interval;
        // The training folds weigh 150 of 735 (the later folds count more).
        assert!((iv.half_width("", 0.1) - 0.1).abs() < 1e-12, "{iv:?}");
        assert!((iv.half_width("", 0.9) - 0.2).abs() < 1e-12, "{iv:?}");
        // Twice too strong: the half weight is exact.
        let sel = on_line(by_fold(|_| -0.8));
        assert_eq!(sel.chosen, SHRUNK, "{}", sel.reason);
        assert_eq!(
            sel.shipped,
            Shipped::Residual {
                base: a.clone(),
                weight: 0.5
            }
        );
        assert!((sel.shipped.combine(-0.8, 1.4) - 1.0).abs() < 1e-12);
        // Helping on one fold and hurting on the others: the line ships.
        let sel = on_line(by_fold(|k| if k == 5 { -0.4 } else { 0.3 }));
        assert_eq!(sel.chosen, "slope_bias", "{}", sel.reason);
        assert!(sel.reason.contains("does not pay"), "{}", sel.reason);
        // Exact on three validation folds, 1.2 off on the fourth: ahead, but within the error
        // (the later folds weigh more), so the folds cannot tell it from the line and the
        // mean of the two ships.
        let sel = on_line(by_fold(|k| if k == 7 { 0.8 } else { -0.4 }));
        assert_eq!(sel.chosen, SHRUNK, "{}", sel.reason);
        assert_eq!(
            sel.shipped,
            Shipped::Residual {
                base: a.clone(),
                weight: HALF
            }
        );
        assert!(sel.reason.contains("cannot tell apart"), "{}", sel.reason);
        assert!(sel.reason.contains("0.0182 ± 0.3316"), "{}", sel.reason);
    }

    #[test]
    fn later_folds_weigh_more_in_the_interval() {
        // Ten small residuals with weight 1, ten large with weight 3: the 90 % quantile is a
        // large one; with equal weights too (half the rows), and the 40 % one a small one
        // only with equal weights.
        let r: Vec<f64> = (0..20).map(|i| if i < 10 { 0.1 } else { 1.0 }).collect();
        let w: Vec<f64> = (0..20).map(|i| if i < 10 { 1.0 } else { 3.0 }).collect();
        let weighted = Interval::fit(&r, &[""; 20], &w);
        let equal = Interval::fit(&r, &[""; 20], &[1.0; 20]);
        assert_eq!(equal.half_width("", 0.4), 0.1);
        assert_eq!(weighted.half_width("", 0.4), 1.0);
        assert_eq!(weighted.half_width("", 0.9), 1.0);
        assert!(weighted.half_width("", 0.99).is_infinite());
        assert_eq!(weighted_conformal_quantile(&[1.0, 2.0], &[], 0.0), 1.0);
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
        let iv = Interval::fit(&residuals, &strata, &[1.0; 100]);
        assert_eq!(iv.per_stratum.keys().collect::<Vec<_>>(), ["calm"]);
        assert_eq!(iv.half_width("calm", 0.9), 0.1);
        assert_eq!(
            iv.half_width("few", 0.9),
            1.0,
            "too few rows: the overall interval"
        );
    }
}
