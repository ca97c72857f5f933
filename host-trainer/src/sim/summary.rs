//! Per-line summary of a simulated benchmark, as printed by `simulate` and `demo`.
//!
//! For each line: its size, the configured sensor distortions, and what an engineer would
//! measure without any model: the least-squares line of raw on reference in settled
//! operation, and the error of the uncorrected reading.

use crate::regime::Regime;
use crate::sim::{LineRecord, Plant};
use crate::stats::ols;

/// Rows whose reference has stayed within `band` units over the previous `window` rows,
/// outside high vibration: settled operation, where lag does not matter.
pub fn settled_rows(reference: &[f64], regime: &[Regime], window: usize, band: f64) -> Vec<usize> {
    (window..reference.len())
        .filter(|&i| {
            let w = &reference[i - window..=i];
            let (lo, hi) = w
                .iter()
                .fold((f64::MAX, f64::MIN), |(lo, hi), &v| (lo.min(v), hi.max(v)));
            regime[i] != Regime::HighVibration && hi - lo < band
        })
        .collect()
}

/// Root mean square of `raw - reference`.
pub fn raw_rmse(rec: &LineRecord) -> f64 {
    let n = rec.len() as f64;
    (rec.raw
        .iter()
        .zip(&rec.reference)
        .map(|(r, y)| (r - y) * (r - y))
        .sum::<f64>()
        / n)
        .sqrt()
}

/// The table printed after simulating.
pub fn table(bench: &Plant, lines: &[(String, &LineRecord)]) -> String {
    let mut out = String::new();
    out.push_str(
        "line  role    hours  samples  gain  offset  lag_s  hyst   fit_slope  fit_icpt  raw_rmse  regimes\n",
    );
    for (name, rec) in lines {
        let Some(p) = bench.line(name) else { continue };
        let window = (60.0 / bench.dt_s).round() as usize;
        let settled = settled_rows(&rec.reference, &rec.regime, window, 0.15);
        let (slope, icpt) = if settled.len() > 2 {
            let x: Vec<f64> = settled.iter().map(|&i| rec.reference[i]).collect();
            let y: Vec<f64> = settled.iter().map(|&i| rec.raw[i]).collect();
            ols(&x, &y)
        } else {
            (f64::NAN, f64::NAN)
        };
        let regimes = Regime::ALL
            .iter()
            .filter(|r| rec.regime.contains(r))
            .count();
        out.push_str(&format!(
            "{:<5} {:<7} {:>5.1} {:>8}  {:>4.2}  {:>6.2}  {:>5.0}  {:>4.2}   {:>9.3}  {:>8.3}  {:>8.3}  {}/5\n",
            name,
            format!("{:?}", p.role).to_lowercase(),
            bench.hours_of(p),
            rec.len(),
            p.gain,
            p.offset,
            p.dead_time_s + p.lag_s,
            p.hysteresis,
            slope,
            icpt,
            raw_rmse(rec),
            regimes
        ));
    }
    out
}
