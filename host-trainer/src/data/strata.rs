//! Operating strata for files without a regime column.
//!
//! Label masks are stratified and the alignment loss matches source and target within
//! strata, so every row needs one. When the schema names no regime column, each row gets
//! one of five activity patterns (the benchmark's five regimes' counterparts, named for the
//! reading, [`crate::regime::Regime::activity_name`]) from the trailing five minutes of its
//! principal reading `x` and body temperature `T` (window `W` samples, thresholds are
//! quantiles of the file itself, checked in this order):
//!
//! 1. `rough` (high vibration's): mean |second difference| of `x` over `W` in the file's top
//!    10 %;
//! 2. `temperature_change` (warm-up's): |T_t - T_{t-W}| in the top 20 %;
//! 3. `steady` (steady low load's): standard deviation of `x` over `W` in the bottom 40 %;
//! 4. `trend` (ramped load's): net change |x_t - x_{t-W}| over 2.5 standard deviations (a
//!    ramp's ratio is about 3.5, a plateau switch's about 2);
//! 5. `varying` (cyclic's): everything else.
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
    let names = Regime::ALL
        .iter()
        .map(|r| r.activity_name().to_string())
        .collect();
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_file_without_regimes_gets_activity_names_not_the_simulators() {
        // Two hours at 2 s: flat, then a steady ramp, then level, with a short noisy burst.
        let n = 3600;
        let x: Vec<f32> = (0..n)
            .map(|i| match i {
                0..1200 => 1.0,
                1200..2400 => 1.0 + (i - 1200) as f32 * 0.01,
                2400..3420 => 13.0,
                _ => 13.0 + if i % 2 == 0 { 0.5 } else { -0.5 },
            })
            .collect();
        let t = vec![20.0f32; n];
        let s = derive_strata(&x, &t, 2.0);
        assert_eq!(
            s.names,
            ["steady", "trend", "varying", "temperature_change", "rough"]
        );
        for simulator in ["steady_low_load", "high_vibration", "ramped_load"] {
            assert_eq!(s.code_of(simulator), None);
        }
        assert_eq!(s.name_at(600), "steady");
        assert_eq!(s.name_at(2000), "trend");
        assert_eq!(s.name_at(3590), "rough");
    }
}
