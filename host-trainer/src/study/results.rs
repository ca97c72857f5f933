//! Aggregation of the study's cells into `results.json` and `results.md`.
//!
//! Spread is over seeds: for each seed the metric is averaged over the targets (or taken at
//! the one target), then the mean and sample standard deviation of those per-seed values
//! are reported. Every figure is on the targets' test parts, never on training rows.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt::Write;

use super::cells::CellResult;
use super::int_engine::LatencyPoint;
use super::perturb::{Point, Robustness};
use super::{StudyConfig, StudyDir};
use crate::run::{RunError, write_json};
use crate::train::Method;

/// The study's figures, in the order `results.md` shows them.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Figure {
    /// Test RMSE per target and method.
    RmsePerTarget,
    /// MAE against slope error.
    MaeVsSlope,
    /// Absolute error distribution.
    ErrorDistribution,
    /// RMSE against the share of labels.
    LabelEfficiency,
    /// RMSE per label policy.
    LabelPolicies,
    /// RMSE under injected noise.
    Noise,
    /// RMSE under auxiliary delay.
    Sync,
    /// RMSE under a body-temperature shift.
    Thermal,
    /// Donor x target RMSE.
    TransferMatrix,
    /// Latency against window.
    Latency,
    /// Step alarm detection after an offset jump.
    AlarmDelay,
}

impl Figure {
    /// Every figure, in order.
    pub const ALL: [Figure; 11] = [
        Figure::RmsePerTarget,
        Figure::MaeVsSlope,
        Figure::ErrorDistribution,
        Figure::LabelEfficiency,
        Figure::LabelPolicies,
        Figure::Noise,
        Figure::Sync,
        Figure::Thermal,
        Figure::TransferMatrix,
        Figure::Latency,
        Figure::AlarmDelay,
    ];

    /// Its file name in `figures/`.
    pub const fn file(self) -> &'static str {
        match self {
            Figure::RmsePerTarget => "rmse_per_target.png",
            Figure::MaeVsSlope => "mae_vs_slope.png",
            Figure::ErrorDistribution => "error_distribution.png",
            Figure::LabelEfficiency => "label_efficiency.png",
            Figure::LabelPolicies => "label_policies.png",
            Figure::Noise => "noise.png",
            Figure::Sync => "sync.png",
            Figure::Thermal => "thermal.png",
            Figure::TransferMatrix => "transfer_matrix.png",
            Figure::Latency => "latency.png",
            Figure::AlarmDelay => "alarm_delay.png",
        }
    }

    /// Its caption in `results.md`.
    pub const fn caption(self) -> &'static str {
        match self {
            Figure::RmsePerTarget => "RMSE per target and method",
            Figure::MaeVsSlope => "MAE against slope error",
            Figure::ErrorDistribution => "Absolute error distribution",
            Figure::LabelEfficiency => "Label efficiency",
            Figure::LabelPolicies => "Label policies",
            Figure::Noise => "Noise sensitivity",
            Figure::Sync => "Synchronisation error",
            Figure::Thermal => "RMSE under thermal shift",
            Figure::TransferMatrix => "Transfer matrix",
            Figure::Latency => "Latency against window",
            Figure::AlarmDelay => "Alarm detection after an offset jump",
        }
    }
}

/// Mean and spread over seeds.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Stat {
    /// Mean of the per-seed values.
    pub mean: f64,
    /// Sample standard deviation of the per-seed values (0 for one seed).
    pub std: f64,
    /// Seeds.
    pub seeds: usize,
}

/// Groups by seed, averages `f` within each seed, then takes mean and spread.
pub fn over_seeds(cells: &[&CellResult], f: impl Fn(&CellResult) -> f64) -> Stat {
    let mut by_seed: BTreeMap<u64, Vec<f64>> = BTreeMap::new();
    for c in cells {
        by_seed.entry(c.spec.seed).or_default().push(f(c));
    }
    let per: Vec<f64> = by_seed
        .values()
        .map(|v| v.iter().sum::<f64>() / v.len() as f64)
        .collect();
    let n = per.len();
    let mean = per.iter().sum::<f64>() / n.max(1) as f64;
    let std = if n > 1 {
        (per.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
    } else {
        0.0
    };
    Stat {
        mean: if n == 0 { f64::NAN } else { mean },
        std,
        seeds: n,
    }
}

/// The headline metrics of a group of cells.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// RMSE, units: mean over seeds.
    pub rmse_mean: f64,
    /// RMSE spread over seeds.
    pub rmse_std: f64,
    /// MAE, units.
    pub mae_mean: f64,
    /// |1 - slope| of prediction on reference.
    pub slope_error_mean: f64,
    /// Share of rows with negative sensitivity.
    pub violation_rate_mean: f64,
}

fn summary(cells: &[&CellResult]) -> Summary {
    let rmse = over_seeds(cells, |c| c.report.rmse);
    Summary {
        rmse_mean: rmse.mean,
        rmse_std: rmse.std,
        mae_mean: over_seeds(cells, |c| c.report.mae).mean,
        slope_error_mean: over_seeds(cells, |c| c.report.slope_error).mean,
        violation_rate_mean: over_seeds(cells, |c| c.report.violation_rate).mean,
    }
}

/// One method in the main protocol.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MethodResult {
    /// Over every target.
    #[serde(flatten)]
    pub all: Summary,
    /// Per target line.
    pub per_target: BTreeMap<String, Summary>,
    /// Absolute test error pooled over targets and seeds: 5th, 25th, 50th, 75th and 95th
    /// percentiles, units.
    pub abs_error_box: [f64; 5],
}

/// A point of a curve, mean and spread over seeds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CurvePoint {
    /// x (label share, noise, delay, heat).
    pub x: f64,
    /// Mean over seeds of the target-mean.
    pub mean: f64,
    /// Spread over seeds.
    pub std: f64,
}

/// One goal of the issue, measured.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Goal {
    /// What is asked.
    pub goal: String,
    /// What was measured.
    pub measured: String,
    /// Met or not.
    pub met: bool,
}

/// Int engine figures over the product's main cells.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct IntSummary {
    /// Mean RMSE ratio int / float.
    pub rmse_ratio_mean: f64,
    /// Largest p99 |float - int|, units.
    pub p99_abs_diff_max: f64,
    /// Mean false alarms per 24 h of clean test data.
    pub false_alarms_per_24h_mean: f64,
    /// Per offset size: share of injections detected and the mean of the median delays
    /// (samples, over the cells that detected any).
    pub alarm: Vec<AlarmSummary>,
}

/// Detection of one offset size.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AlarmSummary {
    /// Offset, units.
    pub offset: f64,
    /// Detected injections / injections.
    pub detected_share: f64,
    /// Mean median delay, samples (None: nothing detected).
    pub delay_median: Option<f64>,
}

/// Everything `results.json` holds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Results {
    /// What ran.
    pub config: StudyConfig,
    /// Main protocol per method name.
    pub methods: BTreeMap<String, MethodResult>,
    /// The goals.
    pub goals: Vec<Goal>,
    /// RMSE against label share per method.
    pub label_efficiency: BTreeMap<String, Vec<CurvePoint>>,
    /// RMSE per label policy per method.
    pub label_policies: BTreeMap<String, BTreeMap<String, Stat>>,
    /// RMSE against injected noise (units) per method.
    pub noise: BTreeMap<String, Vec<CurvePoint>>,
    /// RMSE against auxiliary delay (samples) per method.
    pub sync: BTreeMap<String, Vec<CurvePoint>>,
    /// Violation rate against thermal shift (degrees C) per method.
    pub thermal_violations: BTreeMap<String, Vec<CurvePoint>>,
    /// RMSE against thermal shift per method.
    pub thermal_rmse: BTreeMap<String, Vec<CurvePoint>>,
    /// RMSE of the product's method, donor -> target.
    pub transfer_matrix: BTreeMap<String, BTreeMap<String, Stat>>,
    /// The int engine on the product's main cells (None without the `export` program).
    pub int_engine: Option<IntSummary>,
    /// Step latency against window (None without the `export` program).
    pub latency: Option<Vec<LatencyPoint>>,
    /// Sum of the cells' wall seconds (training and scoring, this and earlier starts).
    pub cell_seconds: f64,
    /// Test coverage of the 90 % interval, mean over seeds, per method and target.
    #[serde(default)]
    pub interval_coverage: BTreeMap<String, BTreeMap<String, f64>>,
    /// What `auto` shipped per target, one entry per seed.
    #[serde(default)]
    pub auto_choices: BTreeMap<String, Vec<String>>,
}

fn pooled_box(cells: &[&CellResult]) -> [f64; 5] {
    let pooled: Vec<f64> = cells
        .iter()
        .flat_map(|c| c.abs_error_quantiles.iter().copied())
        .collect();
    [0.05, 0.25, 0.5, 0.75, 0.95].map(|q| crate::stats::quantile(&pooled, q))
}

/// A curve over seeds from per-cell point lists (`pick` chooses the sweep and the value).
fn curve(
    cells: &[&CellResult],
    pick: impl Fn(&Robustness) -> &Vec<Point>,
    value: impl Fn(&Point) -> f64,
) -> Vec<CurvePoint> {
    let with: Vec<&CellResult> = cells
        .iter()
        .copied()
        .filter(|c| c.robustness.is_some())
        .collect();
    let Some(first) = with.first().and_then(|c| c.robustness.as_ref()) else {
        return Vec::new();
    };
    (0..pick(first).len())
        .map(|i| {
            let s = over_seeds(&with, |c| {
                c.robustness
                    .as_ref()
                    .map_or(f64::NAN, |r| value(&pick(r)[i]))
            });
            CurvePoint {
                x: pick(first)[i].level,
                mean: s.mean,
                std: s.std,
            }
        })
        .collect()
}

/// The main cells of method `m`.
fn of_method<'c>(main: &[&'c CellResult], m: Method) -> Vec<&'c CellResult> {
    main.iter()
        .copied()
        .filter(|c| c.spec.method == m)
        .collect()
}

/// Every method's summary over its main cells, overall and per target.
fn method_results(config: &StudyConfig, main: &[&CellResult]) -> BTreeMap<String, MethodResult> {
    let mut methods = BTreeMap::new();
    for m in Method::ALL {
        let mc = of_method(main, m);
        if mc.is_empty() {
            continue;
        }
        let per_target = config
            .targets
            .iter()
            .map(|t| {
                let tc: Vec<&CellResult> =
                    mc.iter().copied().filter(|c| &c.spec.target == t).collect();
                (t.clone(), summary(&tc))
            })
            .collect();
        methods.insert(
            m.name().to_string(),
            MethodResult {
                all: summary(&mc),
                per_target,
                abs_error_box: pooled_box(&mc),
            },
        );
    }
    methods
}

/// RMSE against the label fraction, per efficiency method (the protocol's donor, random
/// stratified labels).
fn label_efficiency(
    config: &StudyConfig,
    cells: &[CellResult],
) -> BTreeMap<String, Vec<CurvePoint>> {
    let protocol = |c: &&CellResult| c.spec.donor == config.source;
    let mut label_efficiency = BTreeMap::new();
    for &m in &config.efficiency_methods {
        let points = config
            .label_fractions
            .iter()
            .map(|&f| {
                let fc: Vec<&CellResult> = cells
                    .iter()
                    .filter(protocol)
                    .filter(|c| {
                        c.spec.method == m
                            && c.spec.fraction == f
                            && c.spec.policy == crate::data::LabelPolicy::RandomStratified
                    })
                    .collect();
                let s = over_seeds(&fc, |c| c.report.rmse);
                CurvePoint {
                    x: f,
                    mean: s.mean,
                    std: s.std,
                }
            })
            .collect();
        label_efficiency.insert(m.name().to_string(), points);
    }
    label_efficiency
}

/// RMSE per label policy, per policy method (the protocol's donor, the main fraction).
fn label_policies(
    config: &StudyConfig,
    cells: &[CellResult],
) -> BTreeMap<String, BTreeMap<String, Stat>> {
    let protocol = |c: &&CellResult| c.spec.donor == config.source;
    let mut label_policies = BTreeMap::new();
    for &m in &config.policy_methods {
        let mut by = BTreeMap::new();
        for policy in std::iter::once(crate::data::LabelPolicy::RandomStratified)
            .chain(config.policies.iter().copied())
        {
            let pc: Vec<&CellResult> = cells
                .iter()
                .filter(protocol)
                .filter(|c| {
                    c.spec.method == m
                        && c.spec.policy == policy
                        && c.spec.fraction == super::MAIN_FRACTION
                })
                .collect();
            by.insert(
                policy.name().to_string(),
                over_seeds(&pc, |c| c.report.rmse),
            );
        }
        label_policies.insert(m.name().to_string(), by);
    }
    label_policies
}

/// The network's RMSE per (donor, target) pair, main fraction and policy.
fn transfer_matrix(cells: &[CellResult]) -> BTreeMap<String, BTreeMap<String, Stat>> {
    let mut pairs: BTreeMap<(&str, &str), Vec<&CellResult>> = BTreeMap::new();
    for c in cells.iter().filter(|c| {
        c.spec.method == Method::PiLongnetCnn
            && c.spec.fraction == super::MAIN_FRACTION
            && c.spec.policy == crate::data::LabelPolicy::RandomStratified
    }) {
        pairs
            .entry((c.spec.donor.as_str(), c.spec.target.as_str()))
            .or_default()
            .push(c);
    }
    let mut transfer_matrix: BTreeMap<String, BTreeMap<String, Stat>> = BTreeMap::new();
    for ((donor, target), pc) in pairs {
        transfer_matrix
            .entry(donor.to_string())
            .or_default()
            .insert(target.to_string(), over_seeds(&pc, |c| c.report.rmse));
    }
    transfer_matrix
}

/// The intervals' mean test coverage per method and target.
fn interval_coverage(
    config: &StudyConfig,
    main: &[&CellResult],
) -> BTreeMap<String, BTreeMap<String, f64>> {
    let mut interval_coverage: BTreeMap<String, BTreeMap<String, f64>> = BTreeMap::new();
    for m in Method::ALL {
        for t in &config.targets {
            let cov: Vec<f64> = of_method(main, m)
                .iter()
                .filter(|c| &c.spec.target == t)
                .filter_map(|c| c.interval_coverage)
                .collect();
            if !cov.is_empty() {
                interval_coverage
                    .entry(m.name().to_string())
                    .or_default()
                    .insert(t.clone(), cov.iter().sum::<f64>() / cov.len() as f64);
            }
        }
    }
    interval_coverage
}

/// Aggregates every cell of the study.
pub fn aggregate(
    config: &StudyConfig,
    cells: &[CellResult],
    latency: Option<Vec<LatencyPoint>>,
) -> Results {
    let main: Vec<&CellResult> = cells.iter().filter(|c| c.spec.is_main(config)).collect();
    let of = |m: Method| of_method(&main, m);
    let methods = method_results(config, &main);
    let mut noise = BTreeMap::new();
    let mut sync = BTreeMap::new();
    let mut thermal_violations = BTreeMap::new();
    let mut thermal_rmse = BTreeMap::new();
    for &m in &config.robustness_methods {
        let mc = of(m);
        let name = m.name().to_string();
        noise.insert(name.clone(), curve(&mc, |r| &r.noise, |p| p.rmse));
        sync.insert(name.clone(), curve(&mc, |r| &r.sync, |p| p.rmse));
        thermal_violations.insert(
            name.clone(),
            curve(&mc, |r| &r.thermal, |p| p.violation_rate),
        );
        thermal_rmse.insert(name, curve(&mc, |r| &r.thermal, |p| p.rmse));
    }
    let mut auto_choices: BTreeMap<String, Vec<String>> = BTreeMap::new();
    for c in of(Method::Auto) {
        if let Some(chosen) = &c.chosen {
            auto_choices
                .entry(c.spec.target.clone())
                .or_default()
                .push(chosen.clone());
        }
    }
    Results {
        config: config.clone(),
        goals: goals(&methods),
        methods,
        label_efficiency: label_efficiency(config, cells),
        label_policies: label_policies(config, cells),
        noise,
        sync,
        thermal_violations,
        thermal_rmse,
        transfer_matrix: transfer_matrix(cells),
        int_engine: int_summary(&of(Method::PiLongnetCnn)),
        latency,
        cell_seconds: cells.iter().map(|c| c.seconds).sum(),
        interval_coverage: interval_coverage(config, &main),
        auto_choices,
    }
}

fn int_summary(cells: &[&CellResult]) -> Option<IntSummary> {
    let v: Vec<&super::int_engine::Verified> =
        cells.iter().filter_map(|c| c.int_engine.as_ref()).collect();
    if v.is_empty() {
        return None;
    }
    let n = v.len() as f64;
    let offsets: Vec<f64> = v[0].sweep.iter().map(|p| p.offset).collect();
    let alarm = offsets
        .iter()
        .map(|&offset| {
            let points: Vec<&super::int_engine::AlarmPoint> = v
                .iter()
                .flat_map(|x| x.sweep.iter().filter(|p| p.offset == offset))
                .collect();
            let injections: u64 = points.iter().map(|p| p.injections).sum();
            let detected: u64 = points.iter().map(|p| p.detected).sum();
            let delays: Vec<f64> = points.iter().filter_map(|p| p.delay_median).collect();
            AlarmSummary {
                offset,
                detected_share: detected as f64 / injections.max(1) as f64,
                delay_median: (!delays.is_empty())
                    .then(|| delays.iter().sum::<f64>() / delays.len() as f64),
            }
        })
        .collect();
    Some(IntSummary {
        rmse_ratio_mean: v.iter().map(|x| x.rmse_ratio).sum::<f64>() / n,
        p99_abs_diff_max: v.iter().map(|x| x.p99_abs_diff).fold(0.0, f64::max),
        false_alarms_per_24h_mean: v.iter().map(|x| x.false_alarms_per_24h).sum::<f64>() / n,
        alarm,
    })
}

fn goals(methods: &BTreeMap<String, MethodResult>) -> Vec<Goal> {
    let get = |m: Method| methods.get(m.name()).map(|r| &r.all);
    let (Some(pi), Some(so)) = (get(Method::PiLongnetCnn), get(Method::SourceOnly)) else {
        return Vec::new();
    };
    let mut out = Vec::new();
    let best = methods
        .iter()
        .min_by(|a, b| a.1.all.rmse_mean.total_cmp(&b.1.all.rmse_mean))
        .map(|(n, r)| (n.clone(), r.all.rmse_mean));
    if let Some((name, rmse)) = best {
        out.push(Goal {
            goal: "pi-longnet-cnn has the best mean RMSE".into(),
            measured: format!(
                "best is {name} ({rmse:.4}); pi-longnet-cnn {:.4}",
                pi.rmse_mean
            ),
            met: name == Method::PiLongnetCnn.name(),
        });
    }
    let below = |other: &Summary, name: &str, want: f64| Goal {
        goal: format!("RMSE at least {:.0} % below {name}", 100.0 * want),
        measured: format!(
            "{:.1} % below ({:.4} vs {:.4}; paper: {})",
            100.0 * (1.0 - pi.rmse_mean / other.rmse_mean),
            pi.rmse_mean,
            other.rmse_mean,
            if name == "source-only" {
                "31.4 %"
            } else {
                "18.6 %"
            }
        ),
        met: 1.0 - pi.rmse_mean / other.rmse_mean >= want,
    };
    out.push(below(so, "source-only", 0.25));
    if let Some(tt) = get(Method::TransferTransformer) {
        out.push(below(tt, "transfer-transformer", 0.15));
    }
    out.push(Goal {
        goal: "slope error at most a third of source-only's".into(),
        measured: format!(
            "{:.4} vs {:.4} (ratio {:.2}; paper 0.031 vs 0.092)",
            pi.slope_error_mean,
            so.slope_error_mean,
            pi.slope_error_mean / so.slope_error_mean
        ),
        met: pi.slope_error_mean <= so.slope_error_mean / 3.0,
    });
    if let Some(np) = get(Method::NoPhysics) {
        out.push(Goal {
            goal: "no-physics has at least 3x the violation rate".into(),
            measured: format!(
                "{:.3} % vs {:.3} % (paper 7.6 % vs 1.8 %)",
                100.0 * np.violation_rate_mean,
                100.0 * pi.violation_rate_mean
            ),
            met: np.violation_rate_mean > 0.0
                && np.violation_rate_mean >= 3.0 * pi.violation_rate_mean,
        });
    }
    for m in Method::ALL.into_iter().filter(|m| m.is_ablation()) {
        if let Some(a) = get(m) {
            out.push(Goal {
                goal: format!("{} worse than the full model", m.name()),
                measured: format!(
                    "RMSE {:.4} vs {:.4} ({:+.1} %)",
                    a.rmse_mean,
                    pi.rmse_mean,
                    100.0 * (a.rmse_mean / pi.rmse_mean - 1.0)
                ),
                met: a.rmse_mean > pi.rmse_mean,
            });
        }
    }
    out
}

fn pm(s: &Stat) -> String {
    format!("{:.4} ± {:.4}", s.mean, s.std)
}

fn curve_table(
    out: &mut String,
    title: &str,
    x: &str,
    curves: &BTreeMap<String, Vec<CurvePoint>>,
    scale: f64,
) {
    let Some(first) = curves.values().find(|c| !c.is_empty()) else {
        return;
    };
    let _ = writeln!(out, "\n### {title}\n");
    let _ = write!(out, "| method |");
    for p in first {
        let _ = write!(out, " {x} {} |", p.x);
    }
    let _ = writeln!(out, "\n|---|{}", "---|".repeat(first.len()));
    for (m, c) in curves {
        let _ = write!(out, "| {m} |");
        for p in c {
            let _ = write!(out, " {:.4} ± {:.4} |", scale * p.mean, scale * p.std);
        }
        let _ = writeln!(out);
    }
}

/// The methods, lowest mean RMSE first.
fn by_rmse(r: &Results) -> Vec<(&String, &MethodResult)> {
    let mut order: Vec<(&String, &MethodResult)> = r.methods.iter().collect();
    order.sort_by(|a, b| a.1.all.rmse_mean.total_cmp(&b.1.all.rmse_mean));
    order
}

/// The main table and RMSE per target, methods by mean RMSE.
fn main_tables(s: &mut String, r: &Results) {
    let c = &r.config;
    let pi = r
        .methods
        .get(Method::PiLongnetCnn.name())
        .map(|m| m.all.rmse_mean);
    let order = by_rmse(r);
    for (name, m) in &order {
        let _ = writeln!(
            s,
            "| {name} | {:.4} ± {:.4} | {:.4} | {:.4} | {:.3} % | {} |",
            m.all.rmse_mean,
            m.all.rmse_std,
            m.all.mae_mean,
            m.all.slope_error_mean,
            100.0 * m.all.violation_rate_mean,
            pi.map_or("".into(), |p| format!(
                "{:+.1} %",
                100.0 * (m.all.rmse_mean / p - 1.0)
            ))
        );
    }
    let _ = writeln!(s, "\n### RMSE per target\n");
    let _ = write!(s, "| method |");
    for t in &c.targets {
        let _ = write!(s, " {t} |");
    }
    let _ = writeln!(s, "\n|---|{}", "---|".repeat(c.targets.len()));
    for (name, m) in &order {
        let _ = write!(s, "| {name} |");
        for t in &c.targets {
            let v = &m.per_target[t];
            let _ = write!(s, " {:.4} ± {:.4} |", v.rmse_mean, v.rmse_std);
        }
        let _ = writeln!(s);
    }
}

/// The goals and the pooled absolute-error distribution.
fn goals_and_errors(s: &mut String, r: &Results) {
    let order = by_rmse(r);
    let _ = writeln!(s, "\n### Goals\n");
    for g in &r.goals {
        let _ = writeln!(
            s,
            "- {} **{}**: {}",
            if g.met { "met" } else { "MISSED" },
            g.goal,
            g.measured
        );
    }
    let _ = writeln!(
        s,
        "\n### Absolute error distribution (units, pooled)\n\n| method | p5 | p25 | median | p75 | p95 |\n|---|---|---|---|---|---|"
    );
    for (name, m) in &order {
        let b = m.abs_error_box;
        let _ = writeln!(
            s,
            "| {name} | {:.4} | {:.4} | {:.4} | {:.4} | {:.4} |",
            b[0], b[1], b[2], b[3], b[4]
        );
    }
}

/// Label policies (RMSE), when the study ran them.
fn label_policy_table(s: &mut String, r: &Results) {
    if !r.label_policies.is_empty() {
        let _ = writeln!(s, "\n### Label policies (RMSE)\n");
        let policies: Vec<&String> = r
            .label_policies
            .values()
            .next()
            .map(|m| m.keys().collect())
            .unwrap_or_default();
        let _ = write!(s, "| method |");
        for p in &policies {
            let _ = write!(s, " {p} |");
        }
        let _ = writeln!(s, "\n|---|{}", "---|".repeat(policies.len()));
        for (m, by) in &r.label_policies {
            let _ = write!(s, "| {m} |");
            for p in &policies {
                let _ = write!(s, " {} |", pm(&by[*p]));
            }
            let _ = writeln!(s);
        }
    }
}

/// The transfer matrix, when the study ran it.
fn transfer_matrix_table(s: &mut String, r: &Results) {
    let c = &r.config;
    if !r.transfer_matrix.is_empty() {
        let lines = c.lines();
        let _ = writeln!(
            s,
            "\n### Transfer matrix (pi-longnet-cnn RMSE, donor row → target column)\n"
        );
        let _ = write!(s, "| donor |");
        for t in &lines {
            let _ = write!(s, " {t} |");
        }
        let _ = writeln!(s, "\n|---|{}", "---|".repeat(lines.len()));
        for d in &lines {
            let _ = write!(s, "| {d} |");
            for t in &lines {
                match r.transfer_matrix.get(d).and_then(|row| row.get(t)) {
                    Some(v) => {
                        let _ = write!(s, " {} |", pm(v));
                    }
                    None => {
                        let _ = write!(s, " – |");
                    }
                }
            }
            let _ = writeln!(s);
        }
    }
}

/// The integer engine and latency tables.
fn edge_tables(s: &mut String, r: &Results) {
    match &r.int_engine {
        Some(i) => {
            let _ = writeln!(
                s,
                "\n### Int engine (pi-longnet-cnn blobs, main cells)\n\nRMSE int / float {:.4} (mean), largest p99 |float − int| {:.4} units, {:.2} false alarms per 24 h of clean test data.\n\n| offset jump (principal spreads) | detected | median delay (samples) |\n|---|---|---|",
                i.rmse_ratio_mean, i.p99_abs_diff_max, i.false_alarms_per_24h_mean
            );
            for a in &i.alarm {
                let _ = writeln!(
                    s,
                    "| {} | {:.0} % | {} |",
                    a.offset,
                    100.0 * a.detected_share,
                    a.delay_median.map_or("–".into(), |d| format!("{d:.0}"))
                );
            }
        }
        None => {
            let _ = writeln!(
                s,
                "\n### Int engine\n\nNot measured: the study ran without the integer engine (the `calib study` command measures it)."
            );
        }
    }
    if let Some(l) = &r.latency {
        let _ = writeln!(
            s,
            "\n### Latency against window (edge size, one run, medians; 2 shared cores)\n\n| window (samples) | float full-window forward (ms) | int engine step (µs) | ratio |\n|---|---|---|---|"
        );
        for p in l {
            let _ = writeln!(
                s,
                "| {} | {:.3} | {:.1} | {:.0}x |",
                p.window,
                p.float_ms,
                p.int_us,
                1000.0 * p.float_ms / p.int_us
            );
        }
    }
}

/// What `auto` shipped and the intervals' coverage.
fn selection_tables(s: &mut String, r: &Results) {
    let c = &r.config;
    if !r.auto_choices.is_empty() {
        let _ = writeln!(
            s,
            "\n### What `auto` shipped\n\nChosen by rolling-origin cross-validation over each target's references before its test part among the classical corrections and the network trained on top of the best of them, full or shrunk (one entry per seed).\n\n| target | shipped |\n|---|---|"
        );
        for (t, v) in &r.auto_choices {
            let _ = writeln!(s, "| {t} | {} |", v.join(", "));
        }
    }
    if !r.interval_coverage.is_empty() {
        let _ = writeln!(
            s,
            "\n### Prediction interval: test coverage at 90 % nominal\n"
        );
        let _ = write!(s, "| method |");
        for t in &c.targets {
            let _ = write!(s, " {t} |");
        }
        let _ = writeln!(s, "\n|---|{}", "---|".repeat(c.targets.len()));
        for (m, per) in &r.interval_coverage {
            let _ = write!(s, "| {m} |");
            for t in &c.targets {
                let _ = write!(
                    s,
                    " {} |",
                    per.get(t)
                        .map_or("–".into(), |v| format!("{:.1} %", 100.0 * v))
                );
            }
            let _ = writeln!(s);
        }
    }
}

/// `results.md`: the tables, the goals and the figures.
pub fn markdown(r: &Results) -> String {
    let c = &r.config;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "Preset `{}`, steps {:?}, {} seed(s); donor {} to targets {}; 8 % random-stratified labels unless a sweep says otherwise; every figure on the targets' test parts. Mean ± spread over seeds (each seed averaged over targets).\n",
        c.preset.name(),
        c.steps,
        c.seeds,
        c.source,
        c.targets.join(", ")
    );
    let _ = writeln!(
        s,
        "### Main table\n\n| method | RMSE | MAE | slope error | violation rate | RMSE vs PI |\n|---|---|---|---|---|---|"
    );
    main_tables(&mut s, r);
    goals_and_errors(&mut s, r);
    curve_table(
        &mut s,
        "Label efficiency (RMSE)",
        "labels",
        &r.label_efficiency,
        1.0,
    );
    label_policy_table(&mut s, r);
    curve_table(
        &mut s,
        "Noise sensitivity (RMSE against injected noise, units)",
        "σ",
        &r.noise,
        1.0,
    );
    curve_table(
        &mut s,
        "Synchronisation error (RMSE against auxiliary delay, samples)",
        "k",
        &r.sync,
        1.0,
    );
    curve_table(
        &mut s,
        "Thermal shift: violation rate (%) against body-temperature offset (°C)",
        "+",
        &r.thermal_violations,
        100.0,
    );
    curve_table(
        &mut s,
        "Thermal shift: RMSE against body-temperature offset (°C)",
        "+",
        &r.thermal_rmse,
        1.0,
    );
    transfer_matrix_table(&mut s, r);
    edge_tables(&mut s, r);
    selection_tables(&mut s, r);
    let _ = writeln!(
        s,
        "\nCells took {:.0} s of wall time in total (summed over threads).",
        r.cell_seconds
    );
    let _ = writeln!(s, "\n### Figures\n");
    for fig in Figure::ALL {
        let _ = writeln!(s, "![{}](figures/{})", fig.caption(), fig.file());
    }
    s
}

/// Writes `results.json` and `results.md`.
pub fn write(dir: &StudyDir, r: &Results) -> Result<(), RunError> {
    write_json(&dir.0.join("results.json"), r)?;
    write_markdown(dir, r)
}

/// Writes `results.md` of `r` into `dir`.
pub fn write_markdown(dir: &StudyDir, r: &Results) -> Result<(), RunError> {
    let md = markdown(r);
    let path = dir.0.join("results.md");
    Ok(
        crate::files::write_atomic(&path, |w| std::io::Write::write_all(w, md.as_bytes()))
            .map_err(crate::files::FileError::io(&path))?,
    )
}
