//! The decoupling detector: does the principal reading still follow the process?
//!
//! A sensing element that comes loose keeps its level and its noise and merely stops following
//! the load. No one-step residual sees that: its innovation stays within the noise, the output
//! still rises with the reading, its features stay in range. Over minutes the other channels
//! do see it. The reading's slow band (its value minus a long low-pass) is predicted from the
//! other channels' bands (per channel: a short, a middle and no low-pass, each minus the long
//! one), and a CUSUM adds the log-likelihood ratio of "the reading does not move with the
//! prediction" against "it follows it", sample by sample: with the reading's band `Y` and the
//! residual `E = Y - P` in units of the residual's sigma, the increment is `rho(E) - rho(Y)`,
//! `rho` the Huber loss (quadratic up to [`CLIP_SIGMA`](crate::follow::CLIP_SIGMA), linear beyond: a process disturbance
//! the other channels do not see moves the reading alone, and must weigh as an outlier, not as
//! evidence). While the process is still, `P` is near 0 and nothing accumulates either way;
//! when it moves and the reading does not, `Y` stays near 0 and the sum grows by `rho(P)`.
//!
//! The state is three first-order low-passes per channel (time constants `2^s`, `2^(s+2)` and
//! `2^(s+4)` samples, `s` from the blob) and the CUSUM: no ring, `3 C + 2` words.

use crate::layers::I32s;

/// Low-passes per channel.
pub const FOLLOW_BANDS: usize = 3;

/// Largest base shift a blob may set (time constants up to `2^(8 + 4)` samples).
pub const FOLLOW_MAX_SHIFT: i32 = 8;

/// Where the Huber loss turns linear, sigma units: a process disturbance the other channels do
/// not see moves the reading alone and must not count as decoupling.
pub const CLIP_SIGMA: i64 = 4;

/// The Huber loss of `r` (Q8 sigma units), Q8: `r^2 / 2` within [`CLIP_SIGMA`], linear beyond.
fn huber_q8(r: i64) -> i64 {
    let c = CLIP_SIGMA << 8;
    let a = r.unsigned_abs().min(1 << 20) as i64;
    if a <= c {
        (a * a) >> 9
    } else {
        ((c * a) >> 8) - ((c * c) >> 9)
    }
}

/// Predictors of `channels` input channels: [`FOLLOW_BANDS`] per channel but the principal.
pub const fn follow_features(channels: usize) -> usize {
    FOLLOW_BANDS * channels.saturating_sub(1)
}

/// Length of the blob's `Monitors::follow` for `channels` channels: the base shift, the
/// residual's sigma (Q8 input units), the prediction's constant (Q8), then the weights (Q16).
pub const fn follow_len(channels: usize) -> usize {
    3 + follow_features(channels)
}

/// The detector's state over `C` channels.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Follow<const C: usize> {
    /// Per band, each channel's low-pass, Q8 int16 input units.
    lp: [[i32; C]; FOLLOW_BANDS],
    /// Samples filtered since the last restart (saturating).
    samples: u32,
    /// The CUSUM, Q8.
    cusum: i32,
}

impl<const C: usize> Default for Follow<C> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const C: usize> Follow<C> {
    /// No sample yet.
    pub const fn new() -> Self {
        Follow {
            lp: [[0; C]; FOLLOW_BANDS],
            samples: 0,
            cusum: 0,
        }
    }

    /// The CUSUM, Q8 (log-likelihood units).
    pub const fn cusum(&self) -> i32 {
        self.cusum
    }

    /// Restarts the CUSUM (an alarm raised or acknowledged), keeping the filters.
    pub fn restart_cusum(&mut self) {
        self.cusum = 0;
    }

    /// Feeds one accepted reading `x` (quantized) to the low-passes of base shift `shift`
    /// (1 to [`FOLLOW_MAX_SHIFT`]); the first sample after a restart sets them.
    pub fn filter(&mut self, shift: u8, x: &[i16]) {
        let first = self.samples == 0;
        let shift = u32::from(shift).clamp(1, FOLLOW_MAX_SHIFT as u32);
        for (b, lp) in self.lp.iter_mut().enumerate() {
            let s = shift + 2 * b as u32;
            for (cell, &v) in lp.iter_mut().zip(x) {
                let q = i32::from(v) << 8;
                *cell = if first {
                    q
                } else {
                    *cell + ((q - *cell + (1 << (s - 1))) >> s)
                };
            }
        }
        self.samples = self.samples.saturating_add(1);
    }

    /// Whether the long low-pass has run for its time constant since the restart (every
    /// band starts at 0 there and passes the same filters, so the prediction holds while they
    /// settle).
    pub fn warm(&self, shift: u8) -> bool {
        self.samples > 1u32 << (u32::from(shift).min(FOLLOW_MAX_SHIFT as u32) + 4)
    }

    /// Band `b` of channel `ch` at the reading `x` just filtered, Q8: the short (b = 0) or
    /// middle (1) low-pass, or the reading itself (2), minus the long low-pass.
    pub fn band(&self, ch: usize, b: usize, x: &[i16]) -> i32 {
        let long = self.lp[FOLLOW_BANDS - 1].get(ch).copied().unwrap_or(0);
        let v = match self.lp.get(b) {
            Some(lp) if b + 1 < FOLLOW_BANDS => lp.get(ch).copied().unwrap_or(0),
            _ => i32::from(x.get(ch).copied().unwrap_or(0)) << 8,
        };
        v - long
    }

    /// The principal's band as the other channels' bands predict it under `params` (see
    /// [`follow_len`]; the constant, then each band's Q16 weight), at the reading `x` just
    /// filtered, Q8.
    pub fn prediction(&self, params: &I32s<'_>, x: &[i16]) -> i64 {
        let aux = (params.len().saturating_sub(3)) / FOLLOW_BANDS;
        let mut acc = i64::from(params.get(2)) << 16;
        for ch in 1..=aux {
            for b in 0..FOLLOW_BANDS {
                let w = i64::from(params.get(3 + FOLLOW_BANDS * (ch - 1) + b));
                acc += w * i64::from(self.band(ch, b, x));
            }
        }
        acc >> 16
    }

    /// One accepted reading `x` under the blob's parameters `params` (see [`follow_len`];
    /// empty: off): filters it and, once warm, adds its log-likelihood ratio to the CUSUM.
    /// Returns the CUSUM, Q8.
    pub fn score(&mut self, params: &I32s<'_>, x: &[i16]) -> i32 {
        if params.is_empty() {
            return 0;
        }
        let shift = params.get(0).clamp(1, FOLLOW_MAX_SHIFT) as u8;
        self.filter(shift, x);
        if !self.warm(shift) {
            return 0;
        }
        let sigma = i64::from(params.get(1)).max(1);
        let p = self.prediction(params, x);
        let y = i64::from(self.band(0, FOLLOW_BANDS - 1, x));
        let in_sigma = |v: i64| (v << 8).checked_div(sigma).unwrap_or(0);
        let inc = huber_q8(in_sigma(y - p)) - huber_q8(in_sigma(y));
        self.cusum = (i64::from(self.cusum) + inc).clamp(0, 1 << 30) as i32;
        self.cusum
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;

    /// A slow process (a square wave of period 800 samples) seen by channel 1 and followed by
    /// the reading (channel 0) with noise, until `decouple_at`, where the reading holds.
    fn stream(n: usize, decouple_at: usize) -> impl Iterator<Item = [i16; 2]> {
        let mut seed = 12345u32;
        let mut noise = move || {
            seed = seed.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            ((seed >> 16) % 41) as i16 - 20
        };
        (0..n).map(move |i| {
            let process: i16 = if (i / 400) % 2 == 0 { 1000 } else { -1000 };
            let reading = if i < decouple_at { process } else { -1000 };
            [reading + noise(), process]
        })
    }

    /// Weights for the stream above: the reading's band equals channel 1's band.
    fn params() -> std::vec::Vec<u8> {
        [4, 30 << 8, 0, 0, 0, 1 << 16]
            .iter()
            .flat_map(|w: &i32| w.to_le_bytes())
            .collect()
    }

    #[test]
    fn a_reading_that_follows_its_process_stays_low_and_one_that_holds_climbs() {
        let p = params();
        let params = I32s(&p);
        let mut f = Follow::<2>::new();
        let clean_peak = stream(8_000, usize::MAX)
            .map(|x| f.score(&params, &x))
            .max()
            .unwrap();
        assert!(clean_peak < 20 << 8, "clean peak {clean_peak}");
        let mut f = Follow::<2>::new();
        let scores: std::vec::Vec<i32> =
            stream(8_000, 4_000).map(|x| f.score(&params, &x)).collect();
        let before = scores[..4_000].iter().copied().max().unwrap();
        assert!(before < 20 << 8, "{before}");
        // The process swings at 4,400: within a few hundred samples the evidence is large.
        let after = scores[4_000..5_000].iter().copied().max().unwrap();
        assert!(after > 200 << 8, "{after}");
    }

    #[test]
    fn off_without_parameters_and_silent_while_warming_up() {
        let mut f = Follow::<2>::new();
        assert_eq!(f.score(&I32s(&[]), &[100, 200]), 0);
        let p = params();
        let params = I32s(&p);
        for x in stream(1 << 8, 0) {
            assert_eq!(f.score(&params, &x), 0);
        }
    }
}
