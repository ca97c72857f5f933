//! The step detector's fit: a one-step predictor of the principal reading's difference and
//! a noise model of its innovation, both by least squares on the clean streams (the target's
//! training part and any `--history` recordings; references not needed), quantized into the
//! blob's monitors. Eleven passes over the streams, each keeping only bounded sums.

use std::ops::Range;
use std::path::Path;

use host_trainer::data::Series;
use host_trainer::linalg::NormalEquations;
use host_trainer::sketch::Sketch;

use crate::ExportError;
use crate::history::{CleanStreams, Part};
use crate::replay::{self, AnyEngine};
use firmware_core::STEP_LAGS;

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
pub(crate) fn ridge(samples: u64) -> f64 {
    1e-6 * samples as f64 + 1e-9
}

/// The fitted one-step predictor of the principal's difference.
pub(crate) struct StepPredictor {
    /// Weights in the engine's order (see `Monitors::step_predictor_q16`), Q16: the constant
    /// ones, then those times the noise ratio, then those times its square.
    pub(crate) weights_q16: Vec<i32>,
    /// The noise model (`Monitors::step_noise`).
    pub(crate) noise: Vec<i32>,
}

/// One sample of the fit: the predictor's features (the principal's [`STEP_LAGS`] previous
/// differences, the other channels' current and previous differences), the principal's
/// difference, and the other channels' current values (the noise model's inputs).
pub(crate) struct Sample {
    features: Vec<f64>,
    target: f64,
    channels: Vec<f64>,
}

/// A predictor in reals: weights over the features, or, gated by a noise model, over the
/// features, the features times the noise ratio `s` and times `s^2` (the engine's
/// `step_innovation`).
struct Predictor<'a> {
    weights: &'a [f64],
    gate: Option<&'a [i32]>,
}

impl Predictor<'_> {
    /// The features the weights apply to for sample `s`.
    fn design(&self, s: &Sample) -> Vec<f64> {
        match self.gate {
            None => s.features.clone(),
            Some(noise) => gated(&s.features, noise_ratio(noise, &s.channels)),
        }
    }
    /// |difference - prediction| on sample `s` (the plain design read in place: this runs
    /// on every sample of every trimmed pass).
    fn innovation(&self, s: &Sample) -> f64 {
        let dot = |row: &[f64]| -> f64 { row.iter().zip(self.weights).map(|(a, b)| a * b).sum() };
        let predicted = match self.gate {
            None => dot(&s.features),
            Some(_) => dot(&self.design(s)),
        };
        (s.target - predicted).abs()
    }
}

/// The predictor of weights `weights` on the features alone.
fn plain(weights: &[f64]) -> Predictor<'_> {
    Predictor {
        weights,
        gate: None,
    }
}

/// `[f, f s, f s^2]`.
fn gated(features: &[f64], s: f64) -> Vec<f64> {
    let mut row = features.to_vec();
    row.extend(features.iter().map(|f| f * s));
    row.extend(features.iter().map(|f| f * s * s));
    row
}

/// The noise ratio the engine computes from the quantized noise model `noise` at the other
/// channels' values `channels` (sigma over the floor, 1 to 16; in reals, the engine's Q8).
fn noise_ratio(noise: &[i32], channels: &[f64]) -> f64 {
    let floor = f64::from(noise[0].max(1));
    let weighted: f64 = noise[2..]
        .iter()
        .zip(channels)
        .map(|(&w, x)| f64::from(w) * x / 256.0)
        .sum();
    ((f64::from(noise[1]) + weighted).max(floor) / floor).clamp(1.0, 16.0)
}

/// Calls `each` on every sample of `rows` of `series` (`STEP_LAGS + 2` consecutive readings
/// of one gap-free segment, all accepted by the engine's quantizer).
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
    let span = STEP_LAGS + 1;
    for i in span..x.len() {
        let row = rows.start + i;
        if starts.get(row - span) != starts.get(row) {
            continue;
        }
        // x[i - age] for age 0..=span, all accepted.
        let Some(window) = (0..=span)
            .map(|age| x[i - age].as_deref())
            .collect::<Option<Vec<&[f64]>>>()
        else {
            continue;
        };
        let (now, before) = (window[0], window[1]);
        let mut features: Vec<f64> = (1..=STEP_LAGS)
            .map(|age| window[age][0] - window[age + 1][0])
            .collect();
        for ch in 1..channels {
            features.push(now[ch] - before[ch]);
            features.push(before[ch] - window[2][ch]);
        }
        each(&Sample {
            features,
            target: now[0] - before[0],
            channels: now[1..channels].to_vec(),
        });
    }
}

/// A pass over every sample of the streams the predictor is fitted on.
pub(crate) type Pass<'a> = dyn FnMut(&mut dyn FnMut(&Sample)) -> Result<(), ExportError> + 'a;

/// Least squares of the principal's quantized difference on its previous differences and the
/// other channels' current and previous differences over the training part and the history
/// (consecutive rows only), and the innovation's scale ([`fit_noise_model`]); then the same
/// with the weights following the noise ratio ([`Predictor`]), refitted once on the ratio of
/// its own noise model so that the weights and the ratio the engine computes agree.
pub(crate) fn fit_step_predictor(
    bytes: &[u8],
    streams: &CleanStreams<'_>,
) -> Result<StepPredictor, ExportError> {
    let engine = AnyEngine::open(bytes, Path::new("<built blob>"))?;
    let channels = streams.run().target.channels();
    let width = firmware_core::step_features(channels);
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
    let all = least_squares(&mut pass, &plain(&[]), width, |_| true)?;
    let median = median_innovation(&mut pass, &plain(&all))?;
    let clean = |s: &Sample| plain(&all).innovation(s) <= TRIM * median;
    let ar = least_squares(&mut pass, &plain(&[]), width, clean)?;
    let mut noise = fit_noise_model(&mut pass, &plain(&ar), channels)?;
    let mut weights = Vec::new();
    for _ in 0..2 {
        let gate = Predictor {
            weights: &[],
            gate: Some(&noise),
        };
        weights = least_squares(&mut pass, &gate, 3 * width, clean)?;
        let fitted = Predictor {
            weights: &weights,
            gate: Some(&noise),
        };
        noise = fit_noise_model(&mut pass, &fitted, channels)?;
    }
    let q16 = |a: &f64| (a * 65536.0).round().clamp(-2e9, 2e9) as i32;
    Ok(StepPredictor {
        weights_q16: weights.iter().map(q16).collect(),
        noise,
    })
}

/// Innovations beyond this many times their median are left out of the predictor's refit.
const TRIM: f64 = 8.0;

/// Least squares of the difference on `design`'s features (its weights unused) over the
/// samples `keep` accepts (zero weights when the system is singular).
fn least_squares(
    pass: &mut Pass<'_>,
    design: &Predictor<'_>,
    width: usize,
    keep: impl Fn(&Sample) -> bool,
) -> Result<Vec<f64>, ExportError> {
    let mut ne = NormalEquations::new(width);
    let mut n = 0u64;
    pass(&mut |s| {
        if keep(s) {
            ne.add(&design.design(s), s.target);
            n += 1;
        }
    })?;
    Ok(ne.solve(|_| ridge(n)).unwrap_or_else(|| vec![0.0; width]))
}

/// The median |innovation| under `predictor` (to a bucket of a [`Sketch`]).
fn median_innovation(pass: &mut Pass<'_>, predictor: &Predictor<'_>) -> Result<f64, ExportError> {
    let mut innovations = Sketch::new();
    pass(&mut |s| innovations.add(predictor.innovation(s)))?;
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
    predictor: &Predictor<'_>,
    channels: usize,
) -> Result<Vec<i32>, ExportError> {
    let median = median_innovation(pass, predictor)?;
    let width = channels.max(1);
    let mut ne = NormalEquations::new(width);
    let mut n = 0u64;
    pass(&mut |s| {
        let row: Vec<f64> = std::iter::once(1.0)
            .chain(s.channels.iter().copied())
            .collect();
        ne.add(&row, predictor.innovation(s).min(5.0 * median));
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

/// The step detector in words: predictor (its constant weights), noise model, CUSUM level.
pub(crate) fn describe(step: &StepPredictor, level_q8: i32) -> String {
    let real = |v: &i32, one: f64| (f64::from(*v) / one * 1e4).round() / 1e4;
    let width = step.weights_q16.len() / 3;
    format!(
        "predictor {:?} (+ terms in the noise ratio and its square), noise sigma = max({:.1}, {:.1} + {:?} . x) int16 units, CUSUM level {:.1} sigma",
        step.weights_q16[..width]
            .iter()
            .map(|v| real(v, 65536.0))
            .collect::<Vec<_>>(),
        f64::from(step.noise[0]) / 256.0,
        f64::from(step.noise[1]) / 256.0,
        step.noise[2..]
            .iter()
            .map(|v| real(v, 65536.0))
            .collect::<Vec<_>>(),
        f64::from(level_q8) / 256.0
    )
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
    fn gated_weights_follow_the_noise_ratio_where_fixed_ones_cannot() {
        // Noise model: floor 1, sigma = 1 + x (x the one other channel, 0 to 7), so the
        // ratio is 1 + x; the difference follows its feature by 0.5 - 0.1 s.
        let noise = [256, 256, 65536];
        let samples: Vec<Sample> = (0..4000)
            .map(|i| {
                let x = (i % 8) as f64;
                let f = ((i * 37) % 101) as f64 - 50.0;
                let s = noise_ratio(&noise, &[x]);
                assert_eq!(s, 1.0 + x);
                Sample {
                    features: vec![f],
                    target: f * (0.5 - 0.1 * s),
                    channels: vec![x],
                }
            })
            .collect();
        let mut pass = |each: &mut dyn FnMut(&Sample)| {
            samples.iter().for_each(&mut *each);
            Ok(())
        };
        let design = Predictor {
            weights: &[],
            gate: Some(&noise),
        };
        let w = least_squares(&mut pass, &design, 3, |_| true).unwrap();
        assert!(
            (w[0] - 0.5).abs() < 1e-3 && (w[1] + 0.1).abs() < 1e-3 && w[2].abs() < 1e-3,
            "{w:?}"
        );
        let fixed = least_squares(&mut pass, &plain(&[]), 1, |_| true).unwrap();
        let worst = |p: &Predictor<'_>| samples.iter().map(|s| p.innovation(s)).fold(0.0, f64::max);
        let gated_fit = Predictor {
            weights: &w,
            gate: Some(&noise),
        };
        assert!(worst(&gated_fit) < 0.1, "{}", worst(&gated_fit));
        assert!(worst(&plain(&fixed)) > 5.0, "{}", worst(&plain(&fixed)));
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
        let none = Predictor {
            weights: &[0.0],
            gate: None,
        };
        let m = fit_noise_model(&mut pass, &none, 3).unwrap();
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
