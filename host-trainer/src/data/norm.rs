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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_wild_value_moves_neither_the_centre_nor_the_scale() {
        let clean: Vec<f32> = (0..1000).map(|i| 3.0 + 0.01 * (i % 50) as f32).collect();
        let (c0, s0) = center_scale(clean.iter().copied());
        let mut spiky = clean.clone();
        spiky[500] = 10_000.0;
        let (c1, s1) = center_scale(spiky.iter().copied());
        // (A mean would move by 10, a standard deviation to 316.)
        assert!(
            (c1 - c0).abs() < 0.01 && (s1 / s0 - 1.0).abs() < 0.01,
            "{c0} {s0} / {c1} {s1}"
        );
        // A normal sample: the scale is its standard deviation.
        let normal: Vec<f32> = (1..2000)
            .map(|i| {
                // Inverse-CDF points of N(5, 2^2) (Acklam-free: the logit approximation).
                let p = i as f64 / 2000.0;
                (5.0 + 2.0 * (p / (1.0 - p)).ln() / 1.702) as f32
            })
            .collect();
        let (c, s) = center_scale(normal.iter().copied());
        assert!((c - 5.0).abs() < 0.01 && (s - 2.0).abs() < 0.1, "{c} {s}");
        // Mostly one value: the quartiles coincide, the standard deviation stands in; a
        // constant column scales by 1.
        let mut flat = vec![1.0f32; 100];
        flat[3] = 2.0;
        let (_, s) = center_scale(flat.iter().copied());
        assert!((s - 0.0995).abs() < 1e-3, "{s}");
        assert_eq!(center_scale([4.0f32; 10].into_iter()), (4.0, 1.0));
    }
}
