//! Operating strata for files without a regime column.
//!
//! Label masks are stratified and the alignment loss matches source and target within
//! strata, so every row needs one. When the schema names no regime column, each row gets
//! one of the five benchmark regime names from the trailing five minutes of its principal
//! reading `x` and body temperature `T` (window `W` samples, thresholds are quantiles of the
//! file itself, checked in this order):
//!
//! 1. `high_vibration`: mean |second difference| of `x` over `W` in the file's top 10 %;
//! 2. `warm_up`: |T_t - T_{t-W}| in the top 20 %;
//! 3. `steady_low_load`: standard deviation of `x` over `W` in the bottom 40 %;
//! 4. `ramped_load`: net change |x_t - x_{t-W}| over 2.5 standard deviations (a ramp's
//!    ratio is about 3.5, a plateau switch's about 2);
//! 5. `cyclic`: everything else.
//!
//! This is a heuristic: it finds activity patterns, not the process's real modes. Supply a
//! regime column where the regimes are known.

use super::series::Categorical;
use crate::regime::Regime;
use crate::stats::quantile;

/// Trailing-window length used for the derived strata, seconds.
pub const WINDOW_S: f64 = 300.0;

/// Derives a stratum for every row (see the module documentation).
pub fn derive_strata(principal: &[f32], temperature: &[f32], dt_s: f64) -> Categorical {
    let n = principal.len();
    let names = Regime::ALL.iter().map(|r| r.name().to_string()).collect();
    if n == 0 {
        return Categorical {
            names,
            codes: Vec::new(),
        };
    }
    let w = if dt_s > 0.0 {
        ((WINDOW_S / dt_s).round() as usize).max(3)
    } else {
        3
    };
    let x: Vec<f64> = principal.iter().map(|&v| f64::from(v)).collect();
    // Prefix sums for trailing-window mean, variance and second-difference roughness.
    let mut s1 = vec![0.0; n + 1];
    let mut s2 = vec![0.0; n + 1];
    let mut r1 = vec![0.0; n + 1];
    for i in 0..n {
        s1[i + 1] = s1[i] + x[i];
        s2[i + 1] = s2[i] + x[i] * x[i];
        let d2 = if i >= 2 {
            (x[i] - 2.0 * x[i - 1] + x[i - 2]).abs()
        } else {
            0.0
        };
        r1[i + 1] = r1[i] + d2;
    }
    let mut std = vec![0.0; n];
    let mut rough = vec![0.0; n];
    let mut trend = vec![0.0; n];
    let mut heat = vec![0.0; n];
    for i in 0..n {
        let a = (i + 1).saturating_sub(w);
        let len = (i + 1 - a) as f64;
        let mean = (s1[i + 1] - s1[a]) / len;
        std[i] = ((s2[i + 1] - s2[a]) / len - mean * mean).max(0.0).sqrt();
        rough[i] = (r1[i + 1] - r1[a]) / len;
        trend[i] = (x[i] - x[a]).abs();
        heat[i] = (f64::from(temperature[i]) - f64::from(temperature[a])).abs();
    }
    let rough_hi = quantile(&rough, 0.9);
    let heat_hi = quantile(&heat, 0.8);
    let std_lo = quantile(&std, 0.4);
    let codes = (0..n)
        .map(|i| {
            let r = if rough[i] > rough_hi {
                Regime::HighVibration
            } else if heat[i] > heat_hi {
                Regime::WarmUp
            } else if std[i] <= std_lo {
                Regime::SteadyLowLoad
            } else if trend[i] > 2.5 * std[i] {
                Regime::RampedLoad
            } else {
                Regime::Cyclic
            };
            r.index() as u16
        })
        .collect();
    Categorical { names, codes }
}
