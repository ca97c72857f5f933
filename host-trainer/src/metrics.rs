//! Calibration metrics, in engineering units, as `report.json` and the README define them.
//!
//! - `rmse`, `mae`: of prediction minus reference;
//! - `slope_error = |1 - b|` and `intercept = a` of the OLS line `prediction = a + b reference`;
//! - `bland_altman`: mean of prediction minus reference and the 95 % limits `mean -+ 1.96 sd`;
//! - `drift_overshoot_p95`: 95th percentile of |error| over the `warm_up` rows (thermal
//!   ramping), the error a drifting calibration shows while the sensor body heats (NaN, null
//!   in JSON, when the test part has no `warm_up` rows);
//! - `violation_rate`: share of rows where raising the principal reading lowers the
//!   prediction (negative finite-difference sensitivity);
//! - `regime_rmse`: RMSE per regime.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

use crate::stats::{ols, quantile, rmse_of};

/// Bland-Altman agreement summary.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BlandAltman {
    /// Mean difference (bias).
    pub mean: f64,
    /// Lower 95 % limit of agreement.
    pub lo: f64,
    /// Upper 95 % limit of agreement.
    pub hi: f64,
}

/// Everything `evaluate` reports.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Report {
    /// Root mean square error.
    pub rmse: f64,
    /// Mean absolute error.
    pub mae: f64,
    /// |1 - OLS slope of prediction on reference|.
    pub slope_error: f64,
    /// OLS intercept of prediction on reference.
    pub intercept: f64,
    /// Bland-Altman bias and limits.
    pub bland_altman: BlandAltman,
    /// 95th percentile |error| in warm-up rows (NaN when the part has none).
    pub drift_overshoot_p95: f64,
    /// Share of rows with negative sensitivity to the principal reading.
    pub violation_rate: f64,
    /// RMSE per regime name.
    pub regime_rmse: BTreeMap<String, f64>,
    /// Rows scored.
    pub rows: usize,
}

/// Computes the report from per-row predictions, references, regime names and sensitivities.
pub fn report(pred: &[f64], reference: &[f64], regime: &[&str], sensitivity: &[f64]) -> Report {
    let n = pred.len();
    let err: Vec<f64> = pred.iter().zip(reference).map(|(p, r)| p - r).collect();
    let rmse = rmse_of(err.iter().copied());
    let mae = err.iter().map(|e| e.abs()).sum::<f64>() / n as f64;
    let (slope, intercept) = ols(reference, pred);
    let mean = err.iter().sum::<f64>() / n as f64;
    let sd = (err.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / (n.max(2) - 1) as f64).sqrt();
    let warm: Vec<f64> = err
        .iter()
        .zip(regime)
        .filter(|(_, r)| crate::regime::Regime::is_warm_up(r))
        .map(|(e, _)| e.abs())
        .collect();
    let mut regime_rmse = BTreeMap::new();
    for name in regime
        .iter()
        .copied()
        .collect::<std::collections::BTreeSet<_>>()
    {
        let e = err
            .iter()
            .zip(regime)
            .filter(|(_, r)| **r == name)
            .map(|(e, _)| *e);
        regime_rmse.insert(name.to_string(), rmse_of(e));
    }
    Report {
        rmse,
        mae,
        slope_error: (1.0 - slope).abs(),
        intercept,
        bland_altman: BlandAltman {
            mean,
            lo: mean - 1.96 * sd,
            hi: mean + 1.96 * sd,
        },
        drift_overshoot_p95: quantile(&warm, 0.95),
        violation_rate: sensitivity.iter().filter(|&&s| s < 0.0).count() as f64 / n.max(1) as f64,
        regime_rmse,
        rows: n,
    }
}

/// Predictions of a finished run on the target's test part, in engineering units, with the
/// references and regime names of those rows.
pub struct TestPredictions {
    /// Predicted value (the shipped model).
    pub pred: Vec<f64>,
    /// Reference value.
    pub reference: Vec<f64>,
    /// Regime name.
    pub regime: Vec<String>,
    /// Sensitivity to the principal reading.
    pub sensitivity: Vec<f64>,
    /// Time of the row, seconds.
    pub time_s: Vec<f64>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_perfect_prediction_scores_zero_and_a_scaled_one_its_slope() {
        let r: Vec<f64> = (0..100).map(|i| 2.0 + 0.06 * i as f64).collect();
        let regimes = vec!["warm_up"; 100];
        let ok = report(&r, &r, &regimes, &vec![1.0; 100]);
        assert!(ok.rmse < 1e-12 && ok.slope_error < 1e-12 && ok.intercept.abs() < 1e-9);
        assert_eq!(ok.violation_rate, 0.0);
        let scaled: Vec<f64> = r.iter().map(|v| 1.1 * v + 0.2).collect();
        let s = report(
            &scaled,
            &r,
            &regimes,
            &[vec![-1.0; 25], vec![1.0; 75]].concat(),
        );
        assert!((s.slope_error - 0.1).abs() < 1e-9 && (s.intercept - 0.2).abs() < 1e-9);
        assert!((s.violation_rate - 0.25).abs() < 1e-12);
        assert!(s.bland_altman.lo < s.bland_altman.mean && s.bland_altman.mean < s.bland_altman.hi);
        assert_eq!(s.regime_rmse.len(), 1);
        assert!((s.regime_rmse["warm_up"] - s.rmse).abs() < 1e-12);
        // A file without a regime column calls warm-up `temperature_change`: still warm-up;
        // other strata are not.
        let derived = report(
            &scaled,
            &r,
            &vec!["temperature_change"; 100],
            &vec![1.0; 100],
        );
        assert_eq!(derived.drift_overshoot_p95, s.drift_overshoot_p95);
        let steady = report(&scaled, &r, &vec!["steady"; 100], &vec![1.0; 100]);
        assert!(steady.drift_overshoot_p95.is_nan());
    }

    #[test]
    fn quantile_interpolates() {
        assert_eq!(quantile(&[1.0, 2.0, 3.0, 4.0, 5.0], 0.5), 3.0);
        assert!((quantile(&[0.0, 10.0], 0.95) - 9.5).abs() < 1e-12);
        assert!(quantile(&[], 0.5).is_nan());
    }
}
