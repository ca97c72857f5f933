//! The step detector's fit: a one-step predictor of the principal reading's difference and
//! a noise model of its innovation, both by least squares on the clean streams (the target's
//! training part and any `--history` recordings; references not needed), quantized into the
//! blob's monitors. Three passes over the streams, each keeping only bounded sums.

use std::ops::Range;
use std::path::Path;

use host_trainer::data::Series;
use host_trainer::linalg::NormalEquations;
use host_trainer::sketch::Sketch;

use crate::ExportError;
use crate::history::{CleanStreams, Part};
use crate::replay::{self, AnyEngine};

/// CUSUM allowance: four sigma per sample (Q8 sigma units). The process drifts and ramps: a
/// smaller allowance lets ordinary trends accumulate; a jump is one large innovation.
pub const STEP_K_Q8: i32 = 4 * 256;
/// Lowest CUSUM level that raises the step alarm on a day of clean stream or less, Q8 sigma
/// units: 3 sigma beyond the allowance, whatever the fit asks for (a few hours cannot show
/// the excursions of a day; without the floor held-out false alarms reached 2.7 a day on T3).
/// On longer streams the floor falls as one over the square root of the hours
/// ([`crate::thresholds::step_level_bounds`]).
pub const STEP_MIN_H_Q8: i32 = 3 * 256;
/// Highest CUSUM level, Q8 sigma units: a jump of the allowance plus this many sigma in one
/// sample always alarms, whatever excursion the fitting streams held (a maintenance reset in
/// a training part set levels of 13.5 sigma before, and missed two thirds of the steps).
pub const STEP_MAX_H_Q8: i32 = 6 * 256;

/// The diagonal load of both fits: a millionth per sample (so that a channel that never moves
/// gets weight 0, not a singular system).
fn ridge(samples: u64) -> f64 {
    1e-6 * samples as f64 + 1e-9
}

/// The fitted one-step predictor of the principal's difference.
pub(crate) struct StepPredictor {
    /// Weights in the engine's order (see `Monitors::step_predictor_q12`), Q12.
    pub(crate) weights_q12: Vec<i16>,
    /// The noise model (`Monitors::step_noise`).
    pub(crate) noise: Vec<i32>,
}

/// One sample of the fit: the predictor's features (the principal's three previous
/// differences, the other channels' current and previous differences), the principal's
/// difference, and the other channels' current values (the noise model's inputs).
pub(crate) struct Sample {
    features: Vec<f64>,
    target: f64,
    channels: Vec<f64>,
}

impl Sample {
    /// |difference - prediction| under predictor weights `ar`.
    fn innovation(&self, ar: &[f64]) -> f64 {
        let predicted: f64 = self.features.iter().zip(ar).map(|(a, b)| a * b).sum();
        (self.target - predicted).abs()
    }
}

/// Calls `each` on every sample of `rows` of `series` (five consecutive readings of one
/// gap-free segment, all accepted by the engine's quantizer).
fn samples_of(
    engine: &AnyEngine<'_>,
    series: &Series,
    rows: Range<usize>,
    each: &mut dyn FnMut(&Sample),
) {
    let channels = series.channels();
    let x: Vec<Option<Vec<f64>>> = rows
        .clone()
        .map(|row| {
            engine
                .quantize(&replay::readings(series, row))
                .ok()
                .map(|q| q.iter().map(|&v| f64::from(v)).collect())
        })
        .collect();
    let starts = series.segment_starts();
    for i in 4..x.len() {
        let row = rows.start + i;
        if starts.get(row - 4) != starts.get(row) {
            continue;
        }
        let (Some(a), Some(b), Some(c), Some(d), Some(e)) =
            (&x[i], &x[i - 1], &x[i - 2], &x[i - 3], &x[i - 4])
        else {
            continue;
        };
        let mut features = vec![b[0] - c[0], c[0] - d[0], d[0] - e[0]];
        for ch in 1..channels {
            features.push(a[ch] - b[ch]);
            features.push(b[ch] - c[ch]);
        }
        each(&Sample {
            features,
            target: a[0] - b[0],
            channels: a[1..channels].to_vec(),
        });
    }
}

/// A pass over every sample of the streams the predictor is fitted on.
pub(crate) type Pass<'a> = dyn FnMut(&mut dyn FnMut(&Sample)) -> Result<(), ExportError> + 'a;

/// Least squares of the principal's quantized difference on its three previous differences
/// and the other channels' current and previous differences over the training part and the
/// history (consecutive rows only), and the innovation's scale ([`fit_noise_model`]).
pub(crate) fn fit_step_predictor(
    bytes: &[u8],
    streams: &CleanStreams<'_>,
) -> Result<StepPredictor, ExportError> {
    let engine = AnyEngine::open(bytes, Path::new("<built blob>"))?;
    let channels = streams.run().target.channels();
    let width = 3 + 2 * channels.saturating_sub(1);
    let mut pass = |each: &mut dyn FnMut(&Sample)| {
        streams.visit(|series, rows, part| {
            if part != Part::Validation {
                samples_of(&engine, series, rows, each);
            }
            Ok(())
        })
    };
    // Least squares, then again without the samples whose innovation is beyond TRIM
    // medians (a maintenance reset or a fault in a long history would set the weights).
    let all = least_squares(&mut pass, width, |_| true)?;
    let median = median_innovation(&mut pass, &all)?;
    let ar = least_squares(&mut pass, width, |s| s.innovation(&all) <= TRIM * median)?;
    let noise = fit_noise_model(&mut pass, &ar, channels)?;
    let q12 = |a: &f64| (a * 4096.0).round().clamp(-32768.0, 32767.0) as i16;
    Ok(StepPredictor {
        weights_q12: ar.iter().map(q12).collect(),
        noise,
    })
}

/// Innovations beyond this many times their median are left out of the predictor's refit.
const TRIM: f64 = 8.0;

/// Least squares of the difference on the features over the samples `keep` accepts (zero
/// weights when the system is singular).
fn least_squares(
    pass: &mut Pass<'_>,
    width: usize,
    keep: impl Fn(&Sample) -> bool,
) -> Result<Vec<f64>, ExportError> {
    let mut ne = NormalEquations::new(width);
    let mut n = 0u64;
    pass(&mut |s| {
        if keep(s) {
            ne.add(&s.features, s.target);
            n += 1;
        }
    })?;
    Ok(ne.solve(|_| ridge(n)).unwrap_or_else(|| vec![0.0; width]))
}

/// The median |innovation| under predictor weights `ar` (to a bucket of a [`Sketch`]), with
/// the samples counted.
fn median_innovation(pass: &mut Pass<'_>, ar: &[f64]) -> Result<f64, ExportError> {
    let mut innovations = Sketch::new();
    pass(&mut |s| innovations.add(s.innovation(ar)))?;
    Ok(innovations.quantile(0.5).max(1e-9))
}

/// The innovation's scale as a linear function of the other channels' current values
/// (`Monitors::step_noise`): least squares of |innovation| (clipped at five times its median,
/// so that a few spikes do not set it) on a constant and the channels, times sqrt(pi / 2)
/// (the mean absolute value of a normal variable is sigma sqrt(2 / pi)); the floor is half the
/// pooled robust sigma, so that no operating point the training part lacks gets a tiny scale.
/// Two passes: the median, then the fit.
fn fit_noise_model(
    pass: &mut Pass<'_>,
    ar: &[f64],
    channels: usize,
) -> Result<Vec<i32>, ExportError> {
    let median = median_innovation(pass, ar)?;
    let width = channels.max(1);
    let mut ne = NormalEquations::new(width);
    let mut n = 0u64;
    pass(&mut |s| {
        let row: Vec<f64> = std::iter::once(1.0)
            .chain(s.channels.iter().copied())
            .collect();
        ne.add(&row, s.innovation(ar).min(5.0 * median));
        n += 1;
    })?;
    let mean_abs_to_sigma = (std::f64::consts::PI / 2.0).sqrt();
    let fit = ne.solve(|_| ridge(n)).unwrap_or_else(|| {
        let mut flat = vec![0.0; width];
        flat[0] = median;
        flat
    });
    let pooled = 1.4826 * median;
    let q = |v: f64| v.round().clamp(1.0, f64::from(i32::MAX)) as i32;
    let mut model = vec![
        q(0.5 * pooled * 256.0),
        (fit[0] * mean_abs_to_sigma * 256.0)
            .round()
            .clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32,
    ];
    model.extend(fit[1..].iter().map(|c| {
        (c * mean_abs_to_sigma * 65536.0)
            .round()
            .clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32
    }));
    Ok(model)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A deterministic normal draw (Box-Muller on a linear congruential sequence).
    fn normals(n: usize) -> Vec<f64> {
        let mut s: u64 = 12345;
        let mut u = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        };
        (0..n)
            .map(|_| (-2.0 * u().ln()).sqrt() * (2.0 * std::f64::consts::PI * u()).cos())
            .collect()
    }

    #[test]
    fn the_noise_model_recovers_a_scale_that_grows_with_a_channel() {
        // sigma = 40 + 0.05 x1 (x1 from 0 to 4000: a vibration channel), x2 irrelevant.
        let z = normals(40_000);
        let samples: Vec<Sample> = z
            .iter()
            .enumerate()
            .map(|(i, &z)| {
                let x1 = (i % 4001) as f64;
                let x2 = ((i * 7) % 1000) as f64 - 500.0;
                Sample {
                    features: vec![0.0],
                    target: z * (40.0 + 0.05 * x1),
                    channels: vec![x1, x2],
                }
            })
            .collect();
        let mut pass = |each: &mut dyn FnMut(&Sample)| {
            samples.iter().for_each(&mut *each);
            Ok(())
        };
        let m = fit_noise_model(&mut pass, &[0.0], 3).unwrap();
        assert_eq!(m.len(), 4);
        let bias = f64::from(m[1]) / 256.0;
        let w1 = f64::from(m[2]) / 65536.0;
        let w2 = f64::from(m[3]) / 65536.0;
        // The clipping at five medians costs a little of the tail: within 10 %.
        assert!((bias - 40.0).abs() < 4.0, "bias {bias}");
        assert!((w1 - 0.05).abs() < 0.005, "w1 {w1}");
        assert!(w2.abs() < 0.002, "w2 {w2}");
        // The floor: half the pooled robust sigma, positive.
        let floor = f64::from(m[0]) / 256.0;
        assert!(floor > 10.0 && floor < 100.0, "floor {floor}");
    }
}
