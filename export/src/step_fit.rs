//! The step detector's fit: a one-step predictor of the principal reading's difference and
//! a noise model of its innovation, both by least squares on the target's training part
//! (references not needed), quantized into the blob's monitors.

use std::path::Path;

use host_trainer::linalg::NormalEquations;
use host_trainer::stats::quantile;

use crate::ExportError;
use crate::loaded::LoadedRun;
use crate::replay::{self, AnyEngine};

/// CUSUM allowance: four sigma per sample (Q8 sigma units). The process drifts and ramps: a
/// smaller allowance lets ordinary trends accumulate; a jump is one large innovation.
pub const STEP_K_Q8: i32 = 4 * 256;
/// Lowest CUSUM level that raises the step alarm, Q8 sigma units: 3 sigma beyond the
/// allowance, whatever the fit on the clean parts asks for (the level itself is the larger of
/// this and the clean parts' budget level, see [`thresholds`]).
pub const STEP_MIN_H_Q8: i32 = 3 * 256;

/// The diagonal load of both fits: a millionth per sample (so that a channel that never moves
/// gets weight 0, not a singular system).
fn ridge(samples: usize) -> f64 {
    1e-6 * samples as f64 + 1e-9
}

/// The fitted one-step predictor of the principal's difference.
pub(crate) struct StepPredictor {
    /// Weights in the engine's order (see `Monitors::step_predictor_q12`), Q12.
    pub(crate) weights_q12: Vec<i16>,
    /// The noise model (`Monitors::step_noise`).
    pub(crate) noise: Vec<i32>,
}

/// Least squares of the principal's quantized difference on its three previous differences
/// and the other channels' current and previous differences over the target's training part
/// (consecutive rows only), and the innovation's scale ([`fit_noise_model`]).
pub(crate) fn fit_step_predictor(
    bytes: &[u8],
    run: &LoadedRun,
) -> Result<StepPredictor, ExportError> {
    let engine = AnyEngine::open(bytes, Path::new("<built blob>"))?;
    let rows = run.prep.split.train.clone();
    let channels = run.target.channels();
    let x: Vec<Option<Vec<f64>>> = rows
        .clone()
        .map(|row| {
            engine
                .quantize(&replay::readings(&run.target, row))
                .ok()
                .map(|q| q.iter().map(|&v| f64::from(v)).collect())
        })
        .collect();
    let starts = run.target.segment_starts();
    let width = 3 + 2 * channels.saturating_sub(1);
    // (predictor features, the principal's difference, the other channels' current values)
    let mut samples: Vec<(Vec<f64>, f64, Vec<f64>)> = Vec::new();
    for i in 4..x.len() {
        let row = rows.start + i;
        // Five consecutive rows of one gap-free segment.
        if starts.get(row - 4) != starts.get(row) {
            continue;
        }
        let (Some(a), Some(b), Some(c), Some(d), Some(e)) =
            (&x[i], &x[i - 1], &x[i - 2], &x[i - 3], &x[i - 4])
        else {
            continue;
        };
        let mut f = vec![b[0] - c[0], c[0] - d[0], d[0] - e[0]];
        for ch in 1..channels {
            f.push(a[ch] - b[ch]);
            f.push(b[ch] - c[ch]);
        }
        samples.push((f, a[0] - b[0], a[1..channels].to_vec()));
    }
    let mut ne = NormalEquations::new(width);
    for (f, y, _) in &samples {
        ne.add(f, *y);
    }
    let ar = ne
        .solve(|_| ridge(samples.len()))
        .unwrap_or_else(|| vec![0.0; width]);
    let noise = fit_noise_model(&samples, &ar);
    let q12 = |a: &f64| (a * 4096.0).round().clamp(-32768.0, 32767.0) as i16;
    Ok(StepPredictor {
        weights_q12: ar.iter().map(q12).collect(),
        noise,
    })
}

/// The innovation's scale as a linear function of the other channels' current values
/// (`Monitors::step_noise`): least squares of |innovation| (clipped at five times its median,
/// so that a few spikes do not set it) on a constant and the channels, times sqrt(pi / 2)
/// (the mean absolute value of a normal variable is sigma sqrt(2 / pi)); the floor is half the
/// pooled robust sigma, so that no operating point the training part lacks gets a tiny scale.
fn fit_noise_model(samples: &[(Vec<f64>, f64, Vec<f64>)], ar: &[f64]) -> Vec<i32> {
    let innovations: Vec<f64> = samples
        .iter()
        .map(|(f, y, _)| (y - f.iter().zip(ar).map(|(a, b)| a * b).sum::<f64>()).abs())
        .collect();
    let median = quantile(&innovations, 0.5).max(1e-9);
    let width = 1 + samples.first().map_or(0, |s| s.2.len());
    let mut ne = NormalEquations::new(width);
    for ((_, _, x), &e) in samples.iter().zip(&innovations) {
        let row: Vec<f64> = std::iter::once(1.0).chain(x.iter().copied()).collect();
        ne.add(&row, e.min(5.0 * median));
    }
    let mean_abs_to_sigma = (std::f64::consts::PI / 2.0).sqrt();
    let fit = ne.solve(|_| ridge(samples.len())).unwrap_or_else(|| {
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
    model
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
        let samples: Vec<(Vec<f64>, f64, Vec<f64>)> = z
            .iter()
            .enumerate()
            .map(|(i, &z)| {
                let x1 = (i % 4001) as f64;
                let x2 = ((i * 7) % 1000) as f64 - 500.0;
                (vec![0.0], z * (40.0 + 0.05 * x1), vec![x1, x2])
            })
            .collect();
        let m = fit_noise_model(&samples, &[0.0]);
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
