//! The classical calibration-transfer corrections the `bias-slope` and `pds` baselines fit on
//! the labelled target training rows after the source model is trained (chemometrics'
//! standardisation methods; the paper's "traditional standardization" comparison).
//!
//! - bias/slope: `y' = a + b y` on the source model's output, least squares on the labels;
//! - piecewise direct standardisation (PDS): the target's raw principal reading at `t` is
//!   mapped into the source's reading scale by a ridge-regressed linear combination of the
//!   target's last [`PDS_WINDOW`] readings plus a bias. Classical PDS needs the same standard
//!   samples measured on both instruments; our lines run different processes, so the
//!   "standard" source reading of a labelled target row is the source sensor's own
//!   calibration line (reading against reference, least squares on the source's training
//!   rows) evaluated at that row's reference value.
//!
//! Everything is in normalised units (the run's normalisation).

use serde::{Deserialize, Serialize};

use super::TrainData;
use super::batch::Prepared;
use super::predict::Predictions;
use crate::classical::{line_fit, ridge};

/// Readings (the current one included) the PDS map combines.
pub const PDS_WINDOW: usize = 8;

/// Ridge weight of the PDS fit, per labelled row (standardised readings).
const PDS_RIDGE: f64 = 1e-3;

/// A fitted correction, stored in the run's `info.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum Correction {
    /// `y' = intercept + slope * y` (normalised reference units).
    BiasSlope {
        /// Intercept `a`.
        intercept: f64,
        /// Slope `b`.
        slope: f64,
    },
    /// `principal'(t) = bias + sum_k weights[k] * principal(t - k)` (normalised units).
    Pds {
        /// Weights of the current and the previous readings, newest first.
        weights: Vec<f64>,
        /// Bias.
        bias: f64,
    },
}

/// Fits bias/slope from the source model's predictions `pred` of the target rows
/// `range_start..` against their normalised references on the labelled rows `rows`.
pub fn fit_bias_slope(
    pred: &[f32],
    range_start: usize,
    target: &Prepared,
    rows: &[usize],
) -> Correction {
    let x: Vec<f64> = rows
        .iter()
        .map(|&r| f64::from(pred[r - range_start]))
        .collect();
    let y: Vec<f64> = rows
        .iter()
        .map(|&r| f64::from(target.reference[r]))
        .collect();
    let (intercept, slope) = line_fit(&x, &y);
    Correction::BiasSlope { intercept, slope }
}

/// The readings `principal(t), principal(t-1), ..` of row `t` within its segment (the oldest
/// available one repeated before the segment start).
fn window(p: &Prepared, row: usize, segment_start: usize) -> [f64; PDS_WINDOW] {
    std::array::from_fn(|k| {
        let r = row.saturating_sub(k).max(segment_start);
        f64::from(p.inputs[r * p.channels])
    })
}

fn segment_start(p: &Prepared, row: usize) -> usize {
    p.segments
        .iter()
        .find(|s| s.contains(&row))
        .map_or(row, |s| s.start)
}

/// Fits PDS on the labelled target training rows (see the module doc).
pub fn fit_pds(data: &TrainData<'_>) -> Correction {
    let s = data.source;
    let src_rows: Vec<usize> = s.split.train.clone().filter(|&r| s.has_ref[r]).collect();
    let reading: Vec<f64> = src_rows
        .iter()
        .map(|&r| f64::from(s.inputs[r * s.channels]))
        .collect();
    let reference: Vec<f64> = src_rows
        .iter()
        .map(|&r| f64::from(s.reference[r]))
        .collect();
    let (o, g) = line_fit(&reference, &reading);
    let t = data.target;
    let rows: Vec<usize> = t
        .split
        .train
        .clone()
        .filter(|&r| data.train_labels[r] && t.has_ref[r])
        .collect();
    let windows: Vec<Vec<f64>> = rows
        .iter()
        .map(|&r| window(t, r, segment_start(t, r)).to_vec())
        .collect();
    let standard: Vec<f64> = rows
        .iter()
        .map(|&r| o + g * f64::from(t.reference[r]))
        .collect();
    let (bias, weights) = ridge(&windows, &standard, PDS_RIDGE);
    Correction::Pds { weights, bias }
}

impl Correction {
    /// The line as the model should see it (PDS maps the raw reading; bias/slope leaves the
    /// inputs alone).
    pub fn inputs(&self, p: &Prepared) -> Option<Prepared> {
        let Correction::Pds { weights, bias } = self else {
            return None;
        };
        let mut out = p.clone();
        for seg in &p.segments {
            for row in seg.clone() {
                let w = window(p, row, seg.start);
                let v = bias + weights.iter().zip(w).map(|(a, x)| a * x).sum::<f64>();
                out.inputs[row * p.channels] = v as f32;
            }
        }
        Some(out)
    }

    /// Applies the output side of the correction to predictions.
    pub fn outputs(&self, p: &mut Predictions) {
        if let Correction::BiasSlope { intercept, slope } = *self {
            for y in &mut p.y {
                *y = (intercept + slope * f64::from(*y)) as f32;
            }
            for s in &mut p.sensitivity {
                *s = (slope * f64::from(*s)) as f32;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::{Split, SplitFractions};
    use rand::{Rng, SeedableRng};

    /// A two-channel line whose principal reading is `gain * reference + offset`.
    fn line(reference: &[f32], gain: f32, offset: f32) -> Prepared {
        let n = reference.len();
        Prepared {
            name: "x".into(),
            inputs: reference
                .iter()
                .flat_map(|&r| [gain * r + offset, 0.0])
                .collect(),
            channels: 2,
            reference: reference.to_vec(),
            has_ref: vec![true; n],
            strata: vec![0; n],
            split: Split::chronological(n, &SplitFractions::default()),
            segments: vec![0..n],
        }
    }

    #[test]
    fn pds_maps_the_target_reading_onto_the_source_scale() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let r: Vec<f32> = (0..3000).map(|_| rng.random_range(-1.0..1.0)).collect();
        let source = line(&r, 2.0, 1.0);
        let target = line(&r, 0.5, -0.1);
        let labels: Vec<bool> = (0..r.len()).map(|i| i % 5 == 0).collect();
        let data = TrainData {
            source: &source,
            target: &target,
            train_labels: &labels,
            val_labels: &labels,
            pretrain_cache: None,
        };
        let Correction::Pds { weights, bias } = fit_pds(&data) else {
            panic!("not a PDS correction");
        };
        // standard = 2 r + 1 and r = 2 (reading + 0.1): 4 reading + 1.4.
        assert!((weights[0] - 4.0).abs() < 0.1, "{weights:?}");
        assert!(weights[1..].iter().all(|w| w.abs() < 0.05), "{weights:?}");
        assert!((bias - 1.4).abs() < 0.05, "{bias}");
        let mapped = fit_pds(&data).inputs(&target).unwrap();
        let worst = (0..r.len())
            .map(|i| (mapped.inputs[2 * i] - source.inputs[2 * i]).abs())
            .fold(0.0f32, f32::max);
        assert!(worst < 0.1, "{worst}");
        assert_eq!(
            mapped.inputs[1], target.inputs[1],
            "other channels untouched"
        );
    }

    #[test]
    fn bias_slope_corrects_outputs_and_sensitivities() {
        let r: Vec<f32> = (0..100).map(|i| i as f32 / 50.0).collect();
        let t = line(&r, 1.0, 0.0);
        let pred: Vec<f32> = r.iter().map(|v| 0.5 * v - 0.2).collect();
        let rows: Vec<usize> = (0..100).step_by(3).collect();
        let c = fit_bias_slope(&pred, 0, &t, &rows);
        let mut p = Predictions {
            y: pred.clone(),
            sensitivity: vec![0.5; 100],
            ..Predictions::default()
        };
        c.outputs(&mut p);
        assert!(p.y.iter().zip(&r).all(|(a, b)| (a - b).abs() < 1e-4));
        assert!(p.sensitivity.iter().all(|s| (s - 1.0).abs() < 1e-4));
        assert!(c.inputs(&t).is_none());
    }
}
