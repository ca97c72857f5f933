//! Residual statistics of a trained model on the target, from which the blob's alarm
//! thresholds are set.

use serde::{Deserialize, Serialize};

use super::model::eta_of;
use crate::model::PiLongNet;
use crate::model::SensorId;
use crate::train::batch::Prepared;
use crate::train::predict::{Predictions, predict};

/// Summary of one residual, for alarm thresholds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ResidualSummary {
    /// Mean.
    pub mean: f64,
    /// Standard deviation.
    pub std: f64,
    /// 99th percentile of the absolute value.
    pub p99_abs: f64,
}

/// `residuals.json`: statistics of the alarm residuals on the target validation part.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ResidualStats {
    /// Relaxation residual of the drift head (normalised units).
    pub relax: ResidualSummary,
    /// Sensitivity to the principal reading (normalised units per unit).
    pub sensitivity: ResidualSummary,
    /// Distance of the fused feature to the nearest stratum centroid.
    pub ood_distance: ResidualSummary,
    /// Stratum names of the centroids.
    pub strata: Vec<String>,
    /// Centroid of the fused feature per stratum (target training rows), `[strata][d]`.
    pub centroids: Vec<Vec<f32>>,
}

/// Mean, (population) standard deviation and 99th percentile of the magnitude of `v`.
pub fn summary_of(v: &[f64]) -> ResidualSummary {
    let n = v.len().max(1) as f64;
    let mean = v.iter().sum::<f64>() / n;
    let std = (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n).sqrt();
    let abs: Vec<f64> = v.iter().map(|x| x.abs()).collect();
    ResidualSummary {
        mean,
        std,
        p99_abs: crate::stats::quantile(&abs, 0.99),
    }
}

/// Residual statistics of `model` on the target (centroids from training rows, statistics
/// from validation rows).
pub fn residual_stats(
    model: &PiLongNet,
    target: &Prepared,
    strata: &[String],
    device: &burn::tensor::Device,
) -> ResidualStats {
    let cfg = &model.config;
    let d = cfg.d_model;
    let train = predict(
        model,
        target,
        target.split.train.clone(),
        SensorId::TARGET,
        None,
        true,
        device,
    );
    let mut names = Vec::new();
    let mut centroids: Vec<Vec<f32>> = Vec::new();
    let mut codes: Vec<u16> = target.strata[target.split.train.clone()].to_vec();
    codes.sort_unstable();
    codes.dedup();
    for code in codes.into_iter().filter(|&c| c != u16::MAX) {
        let rows: Vec<usize> = (0..target.split.train.len())
            .filter(|&i| target.strata[target.split.train.start + i] == code)
            .collect();
        let mut c = vec![0.0f32; d];
        for &i in &rows {
            for (k, v) in c.iter_mut().enumerate() {
                *v += train.z[i * d + k] / rows.len() as f32;
            }
        }
        names.push(strata[usize::from(code)].clone());
        centroids.push(c);
    }
    let val: Predictions = predict(
        model,
        target,
        target.split.validation.clone(),
        SensorId::TARGET,
        Some(0.1),
        true,
        device,
    );
    let eta = eta_of(model);
    let e = &eta.target;
    let a = (-cfg.dt_s / e.tau_s).exp();
    let start = target.split.validation.start;
    let temp = |i: usize| f64::from(target.inputs[(start + i) * target.channels + 1]);
    let relax: Vec<f64> = (1..val.delta.len())
        .map(|i| {
            f64::from(val.delta[i])
                - a * f64::from(val.delta[i - 1])
                - e.kappa * (temp(i) - temp(i - 1))
        })
        .collect();
    let ood: Vec<f64> = (0..val.y.len())
        .map(|i| {
            centroids
                .iter()
                .map(|c| {
                    c.iter()
                        .enumerate()
                        .map(|(k, v)| f64::from(val.z[i * d + k] - v).powi(2))
                        .sum::<f64>()
                        .sqrt()
                })
                .fold(f64::INFINITY, f64::min)
        })
        .collect();
    let sens: Vec<f64> = val.sensitivity.iter().map(|&s| f64::from(s)).collect();
    ResidualStats {
        relax: summary_of(&relax),
        sensitivity: summary_of(&sens),
        ood_distance: summary_of(&ood),
        strata: names,
        centroids,
    }
}
