//! Fixed input normalisation.
//!
//! Statistics are fitted once, on the source line's training part, and stored with the run:
//! the target and the firmware apply the same affine map, so a target's different gain and
//! offset stay visible to the model instead of being normalised away.

use serde::{Deserialize, Serialize};
use std::ops::Range;

use super::series::Series;

/// Per-channel mean and standard deviation, plus those of the reference value.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NormStats {
    /// Channel names the statistics belong to, in order.
    pub channels: Vec<String>,
    /// Mean of each input channel.
    pub mean: Vec<f32>,
    /// Standard deviation of each input channel (1 for a constant channel).
    pub std: Vec<f32>,
    /// Mean of the reference value over labelled rows.
    pub reference_mean: f32,
    /// Standard deviation of the reference value (1 if constant).
    pub reference_std: f32,
}

fn mean_std(values: impl Iterator<Item = f32> + Clone) -> (f32, f32) {
    let (mut n, mut sum) = (0usize, 0.0f64);
    for v in values.clone() {
        n += 1;
        sum += f64::from(v);
    }
    if n == 0 {
        return (0.0, 1.0);
    }
    let mean = sum / n as f64;
    let var = values.map(|v| (f64::from(v) - mean).powi(2)).sum::<f64>() / n as f64;
    let std = var.sqrt();
    (mean as f32, if std > 1e-9 { std as f32 } else { 1.0 })
}

impl NormStats {
    /// Fits the statistics on `range` of `series` (normally the source's training part).
    pub fn fit(series: &Series, range: Range<usize>) -> NormStats {
        let (mut mean, mut std) = (Vec::new(), Vec::new());
        for channel in &series.inputs {
            let (m, s) = mean_std(channel[range.clone()].iter().copied());
            mean.push(m);
            std.push(s);
        }
        let (reference_mean, reference_std) =
            mean_std(series.reference[range].iter().filter_map(|r| *r));
        NormStats {
            channels: series.channel_names.clone(),
            mean,
            std,
            reference_mean,
            reference_std,
        }
    }

    /// Normalised copy of every input channel of `series`.
    pub fn apply(&self, series: &Series) -> Vec<Vec<f32>> {
        series
            .inputs
            .iter()
            .zip(self.mean.iter().zip(&self.std))
            .map(|(c, (&m, &s))| c.iter().map(|&v| (v - m) / s).collect())
            .collect()
    }

    /// Maps a reference value into the normalised target scale.
    pub fn normalize_reference(&self, value: f32) -> f32 {
        (value - self.reference_mean) / self.reference_std
    }

    /// Maps a normalised prediction back to engineering units.
    pub fn denormalize_reference(&self, value: f32) -> f32 {
        value * self.reference_std + self.reference_mean
    }
}
