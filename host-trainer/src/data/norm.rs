//! Fixed input normalisation (robust: median and interquartile range).
//!
//! Statistics are fitted once, on the source line's training part, and stored with the run:
//! the target and the firmware apply the same affine map, so a target's different gain and
//! offset stay visible to the model instead of being normalised away.

use serde::{Deserialize, Serialize};
use std::ops::Range;

use super::series::Series;

/// Per-channel centre and scale, plus those of the reference value.
///
/// Robust statistics: the median and the interquartile range over 1.349 (the standard
/// deviation of a normal distribution), so that a few sentinel or spike cells (a 10000 in a
/// column of tens) neither shift the centre nor squash every other value towards zero. A
/// column whose quartiles coincide (mostly one value) falls back to its standard deviation,
/// a constant one to 1.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NormStats {
    /// Channel names the statistics belong to, in order.
    pub channels: Vec<String>,
    /// Centre (median) of each input channel.
    #[serde(alias = "mean")]
    pub center: Vec<f32>,
    /// Scale of each input channel (robust standard deviation, see above).
    #[serde(alias = "std")]
    pub scale: Vec<f32>,
    /// Centre of the reference value over labelled rows.
    #[serde(alias = "reference_mean")]
    pub reference_center: f32,
    /// Scale of the reference value.
    #[serde(alias = "reference_std")]
    pub reference_scale: f32,
}

/// Interquartile range of a normal distribution, in standard deviations.
const IQR_PER_SD: f64 = 1.349;

/// The centre and scale of `values` (see [`NormStats`]); non-finite values are skipped.
pub fn center_scale(values: impl Iterator<Item = f32>) -> (f32, f32) {
    let mut v: Vec<f64> = values.filter(|x| x.is_finite()).map(f64::from).collect();
    if v.is_empty() {
        return (0.0, 1.0);
    }
    v.sort_by(f64::total_cmp);
    let center = quantile_sorted(&v, 0.5);
    let iqr = quantile_sorted(&v, 0.75) - quantile_sorted(&v, 0.25);
    let tiny = 1e-9 * center.abs().max(1.0);
    let scale = if iqr / IQR_PER_SD > tiny {
        iqr / IQR_PER_SD
    } else {
        let mean = v.iter().sum::<f64>() / v.len() as f64;
        (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / v.len() as f64).sqrt()
    };
    (
        center as f32,
        if scale > tiny && scale.is_finite() {
            scale as f32
        } else {
            1.0
        },
    )
}

/// Linear-interpolated quantile of sorted, non-empty `v`.
fn quantile_sorted(v: &[f64], q: f64) -> f64 {
    let at = q * (v.len() - 1) as f64;
    let (lo, hi) = (at.floor() as usize, at.ceil() as usize);
    v[lo] + (v[hi] - v[lo]) * (at - lo as f64)
}

impl NormStats {
    /// Fits the statistics on `range` of `series` (normally the source's training part).
    pub fn fit(series: &Series, range: Range<usize>) -> NormStats {
        let (center, scale) = series
            .inputs
            .iter()
            .map(|channel| center_scale(channel[range.clone()].iter().copied()))
            .unzip();
        let (reference_center, reference_scale) =
            center_scale(series.reference[range].iter().filter_map(|r| *r));
        NormStats {
            channels: series.channel_names.clone(),
            center,
            scale,
            reference_center,
            reference_scale,
        }
    }

    /// Normalised copy of every input channel of `series`.
    pub fn apply(&self, series: &Series) -> Vec<Vec<f32>> {
        series
            .inputs
            .iter()
            .zip(self.center.iter().zip(&self.scale))
            .map(|(c, (&m, &s))| c.iter().map(|&v| (v - m) / s).collect())
            .collect()
    }

    /// Maps a reference value into the normalised target scale.
    pub fn normalize_reference(&self, value: f32) -> f32 {
        (value - self.reference_center) / self.reference_scale
    }

    /// Maps a normalised prediction back to engineering units.
    pub fn denormalize_reference(&self, value: f32) -> f32 {
        value * self.reference_scale + self.reference_center
    }
}
