//! Re-anchoring from reference points taken on the device: when an alarm says the calibration
//! can no longer be trusted (or after maintenance), a technician measures the true value once;
//! the engine turns that point into a correction of its own output, so the reading is right
//! again without a new blob. One point moves the offset; points spread over the range move the
//! gain too. Each point also scores the output's prediction interval (the blob's conformal
//! half-width) and widens it after a miss, narrows it after a hit (adaptive conformal
//! inference), so that its coverage stays near nominal as the line drifts. Integer only,
//! bounded, and a few bytes the caller can persist.

use serde::{Deserialize, Serialize};

use crate::fixed;
use crate::layers::I32s;

/// Points a correction is fitted on (the most recent ones).
pub const POINTS: usize = 8;
/// The gain is fitted only when the points' engine outputs spread at least this much (Q16.16
/// units, 0.25) and `GAIN_SPREAD_HALVES` interval half-widths: closer points cannot tell gain
/// from noise, and only move the offset.
pub const MIN_SPREAD_Q16: i64 = 1 << 14;
/// Interval half-widths the points must spread over for a gain: two points of noise `sigma`
/// fix a gain to about `sigma / spread`, and the half-width is 1.6 sigma at 90 %, so 16 of them
/// keep its error near 1/10 (with 0.25 units alone, hourly points on the simulator fitted gains
/// from noise and tripled the RMSE on T3).
pub const GAIN_SPREAD_HALVES: i64 = 16;
/// Bounds of a fitted gain (Q16.16): a sensor drifting further needs a new calibration.
pub const GAIN_BOUNDS_Q16: (i32, i32) = (1 << 15, 1 << 17);

/// One point's noise per interval half-width (Q16.16, 1 / 1.645): the blob's half-width is the
/// 90 % conformal one, 1.645 sigma of a normal error.
pub const SIGMA_PER_HALF_Q16: i64 = 39_842;

/// Bounds of the interval's width factor (Q16.16): a quarter to eight times the blob's.
pub const WIDTH_BOUNDS_Q16: (i32, i32) = (1 << 14, 8 << 16);
/// The adaptive step (Q16.16, 1/8): after a miss the width grows by this share times the
/// nominal coverage, after a hit it shrinks by this share times the nominal miss rate, so
/// that it settles where references miss at the nominal rate.
pub const WIDTH_STEP_Q16: i64 = 1 << 13;

/// The prediction interval a blob ships (format version 8): the shipped model's conformal
/// half-width at the nominal coverage, per strata centroid (the nearest centroid's applies)
/// or one for all, and the physical limits of the value (the schema's `[quantity]`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Interval<'a> {
    /// Half-widths, Q16.16 engineering units: one per centroid, or one; empty: no interval
    /// (the bounds equal the value).
    #[serde(borrow)]
    pub half_q16: I32s<'a>,
    /// The share of references the interval is meant to miss (1 - coverage), Q16.16.
    pub miss_q16: i32,
    /// Lowest value the output can take (a concentration: 0), Q16.16; `i32::MIN`: none.
    pub min_q16: i32,
    /// Highest value, Q16.16; `i32::MAX`: none.
    pub max_q16: i32,
}

impl Default for Interval<'_> {
    fn default() -> Self {
        Interval::NONE
    }
}

impl Interval<'_> {
    /// No interval, no limits.
    pub const NONE: Interval<'static> = Interval {
        half_q16: I32s(&[]),
        miss_q16: 0,
        min_q16: i32::MIN,
        max_q16: i32::MAX,
    };

    /// `v` within the limits, and whether it had to be moved.
    pub fn clamp(&self, v: i32) -> (i32, bool) {
        let c = v.clamp(self.min_q16, self.max_q16.max(self.min_q16));
        (c, c != v)
    }

    /// The blob's half-width next to centroid `stratum` (Q16.16; 0 without an interval).
    pub fn half(&self, stratum: u16) -> i32 {
        match self.half_q16.len() {
            0 => 0,
            1 => self.half_q16.get(0),
            _ => self.half_q16.get(usize::from(stratum)),
        }
    }
}

/// The output correction `value = gain * raw + offset`, in Q16.16 (`gain` 1.0 = 65536), and
/// the factor on the blob's interval half-width.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Recalibration {
    /// Gain, Q16.16.
    pub gain_q16: i32,
    /// Offset, Q16.16 engineering units.
    pub offset_q16: i32,
    /// Factor on the interval's half-width, Q16.16, within `WIDTH_BOUNDS_Q16`.
    pub width_q16: i32,
}

impl Recalibration {
    /// No correction.
    pub const IDENTITY: Recalibration = Recalibration {
        gain_q16: 1 << 16,
        offset_q16: 0,
        width_q16: 1 << 16,
    };

    /// The interval around corrected value `value_q16` for blob half-width `half_q16` (in the
    /// uncorrected output's units: the gain scales it, as it scales the output, and the width
    /// factor on top): (lower, upper), saturating.
    pub fn bounds(&self, value_q16: i32, half_q16: i32) -> (i32, i32) {
        let scaled = (i64::from(half_q16) * i64::from(self.gain_q16)) >> 16;
        let h = (scaled * i64::from(self.width_q16)) >> 16;
        let at = |v: i64| v.clamp(i64::from(i32::MIN), i64::from(i32::MAX)) as i32;
        (at(i64::from(value_q16) - h), at(i64::from(value_q16) + h))
    }

    /// `gain * raw + offset`, saturating.
    pub fn apply(&self, raw_q16: i32) -> i32 {
        let v =
            ((i64::from(self.gain_q16) * i64::from(raw_q16)) >> 16) + i64::from(self.offset_q16);
        v.clamp(i64::from(i32::MIN), i64::from(i32::MAX)) as i32
    }

    /// The 12 bytes to persist (little endian gain, offset, width factor).
    pub fn to_bytes(&self) -> [u8; 12] {
        let mut b = [0u8; 12];
        b[..4].copy_from_slice(&self.gain_q16.to_le_bytes());
        b[4..8].copy_from_slice(&self.offset_q16.to_le_bytes());
        b[8..].copy_from_slice(&self.width_q16.to_le_bytes());
        b
    }

    /// A correction from [`Recalibration::to_bytes`]; None when the gain or the width factor
    /// is outside its bounds (not bytes this engine wrote).
    pub fn from_bytes(b: [u8; 12]) -> Option<Recalibration> {
        let word = |i: usize| i32::from_le_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]]);
        let c = Recalibration {
            gain_q16: word(0),
            offset_q16: word(4),
            width_q16: word(8),
        };
        c.is_valid().then_some(c)
    }

    /// Whether the gain and the width factor are within their bounds.
    pub fn is_valid(&self) -> bool {
        (GAIN_BOUNDS_Q16.0..=GAIN_BOUNDS_Q16.1).contains(&self.gain_q16)
            && (WIDTH_BOUNDS_Q16.0..=WIDTH_BOUNDS_Q16.1).contains(&self.width_q16)
    }
}

/// Why a reference point was not used.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum ReferenceError {
    /// The engine has no output at that time (push the reading taken with the reference
    /// first, then give the reference with the same time).
    NoOutputAt {
        /// Time given, ms.
        time_ms: u64,
    },
    /// The reference value is NaN or infinite, or outside Q16.16.
    NotFinite,
}

impl ReferenceError {
    /// The error as a number (0 no output at that time, 1 not finite), for compact logs.
    pub const fn code(self) -> u8 {
        match self {
            ReferenceError::NoOutputAt { .. } => 0,
            ReferenceError::NotFinite => 1,
        }
    }
}

impl core::fmt::Display for ReferenceError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            ReferenceError::NoOutputAt { time_ms } => write!(
                f,
                "no output at {time_ms} ms: push the reading taken with the reference first"
            ),
            ReferenceError::NotFinite => {
                write!(f, "the reference value is not finite or outside Q16.16")
            }
        }
    }
}

impl core::error::Error for ReferenceError {}

/// The recent reference points and the correction fitted on them.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Anchor {
    /// (engine output before correction, reference), Q16.16, oldest first.
    points: [(i32, i32); POINTS],
    len: usize,
    correction: Recalibration,
}

impl Anchor {
    /// No points, no correction.
    pub const fn new() -> Anchor {
        Anchor {
            points: [(0, 0); POINTS],
            len: 0,
            correction: Recalibration::IDENTITY,
        }
    }

    /// The current correction.
    pub fn current(&self) -> Recalibration {
        self.correction
    }

    /// Starts from `c` (a persisted correction), with no points.
    pub fn set(&mut self, c: Recalibration) {
        *self = Anchor::new();
        self.correction = c;
    }

    /// Scores the interval against a reference (`hit`: the reference fell within it) and
    /// adapts its width factor: up by `WIDTH_STEP_Q16` times `1 - miss` after a miss, down
    /// by it times `miss` after a hit (`miss_q16`: the nominal miss rate), multiplicatively,
    /// within `WIDTH_BOUNDS_Q16`; the long-run miss rate settles at the nominal one.
    pub fn score(&mut self, hit: bool, miss_q16: i32) {
        let w = i64::from(self.correction.width_q16);
        let miss = i64::from(miss_q16.clamp(0, 1 << 16));
        let share = if hit { -miss } else { (1 << 16) - miss };
        let moved = w + ((((w * WIDTH_STEP_Q16) >> 16) * share) >> 16);
        self.correction.width_q16 =
            moved.clamp(i64::from(WIDTH_BOUNDS_Q16.0), i64::from(WIDTH_BOUNDS_Q16.1)) as i32;
    }

    /// A reference point for an output whose interval was `interval` (its bounds, Q16.16, and
    /// the nominal miss rate; None when the blob ships none): scores that interval
    /// ([`Anchor::score`]), then refits on the point ([`Anchor::add`]).
    pub fn reference(
        &mut self,
        raw_q16: i32,
        reference: f32,
        half_q16: i32,
        interval: Option<((i32, i32), i32)>,
    ) -> Result<Recalibration, ReferenceError> {
        let y = fixed::to_q16(reference).ok_or(ReferenceError::NotFinite)?;
        if let Some(((lo, hi), miss_q16)) = interval {
            self.score((lo..=hi).contains(&y), miss_q16);
        }
        self.add(raw_q16, reference, half_q16)
    }

    /// Forgets the points, keeping the correction: the calibration changed (a step alarm,
    /// announced maintenance), so earlier points no longer describe it.
    pub fn forget_points(&mut self) {
        self.set(self.correction);
    }

    /// Adds the point (`raw_q16`: the engine's output before correction at the reference's
    /// time, `reference`: the true value, `half_q16`: that output's interval half-width in the
    /// blob, 0 without one) and refits on the recent points: the gain when they spread enough
    /// (`MIN_SPREAD_Q16`, `GAIN_SPREAD_HALVES`), then the offset through their means, so
    /// that several points average their noise (on hourly points a newest-point offset carried
    /// each point's error into every later output: RMSE 0.58 against 0.18 without points on
    /// T4, 35.3 against 33.1 on UCI NO2 with daily points). With the gain at 1, the offset is
    /// shrunk by one point's noise `sigma` (`SIGMA_PER_HALF_Q16` of the half-width):
    /// `o - sigma^2 / o`, and 0 when `|o| <= sigma`, so that points agreeing with the
    /// calibration within their noise leave it alone, and a jump of several sigma moves it
    /// almost all the way. The points' errors are correlated (a regime, an hour of the day),
    /// so their mean is not `sqrt(n)` times surer than one point: with the full mean, hourly
    /// points on T4 and T5 raised the RMSE by 30 % and dropped the coverage to 83 %.
    pub fn add(
        &mut self,
        raw_q16: i32,
        reference: f32,
        half_q16: i32,
    ) -> Result<Recalibration, ReferenceError> {
        let y = fixed::to_q16(reference).ok_or(ReferenceError::NotFinite)?;
        if self.len == POINTS {
            self.points.rotate_left(1);
            self.len -= 1;
        }
        if let Some(p) = self.points.get_mut(self.len) {
            *p = (raw_q16, y);
            self.len += 1;
        }
        let pts = self.points.get(..self.len).unwrap_or(&[]);
        let n = pts.len() as i128;
        let (sx, sy) = pts.iter().fold((0i128, 0i128), |(a, b), &(x, y)| {
            (a + i128::from(x), b + i128::from(y))
        });
        let (lo, hi) = pts.iter().fold((i32::MAX, i32::MIN), |(lo, hi), &(x, _)| {
            (lo.min(x), hi.max(x))
        });
        let needed = MIN_SPREAD_Q16.max(GAIN_SPREAD_HALVES * i64::from(half_q16.max(0)));
        if n >= 2 && i64::from(hi) - i64::from(lo) >= needed {
            let (mut sxx, mut sxy) = (0i128, 0i128);
            for &(x, y) in pts {
                let dx = n * i128::from(x) - sx;
                sxx += dx * dx;
                sxy += dx * (n * i128::from(y) - sy);
            }
            if let Some(gain) = (sxy << 16).checked_div(sxx).filter(|_| sxx > 0) {
                self.correction.gain_q16 =
                    gain.clamp(i128::from(GAIN_BOUNDS_Q16.0), i128::from(GAIN_BOUNDS_Q16.1)) as i32;
            }
        }
        // offset = mean(y) - gain mean(x), rounded down like the engine's shifts.
        let gain = i128::from(self.correction.gain_q16);
        let mut offset = (sy - ((gain * sx) >> 16)).div_euclid(n.max(1));
        if self.correction.gain_q16 == 1 << 16 {
            let sigma = (i128::from(half_q16.max(0)) * i128::from(SIGMA_PER_HALF_Q16)) >> 16;
            offset = if offset.abs() <= sigma {
                0
            } else {
                offset - (sigma * sigma).checked_div(offset).unwrap_or(0)
            };
        }
        self.correction.offset_q16 =
            offset.clamp(i128::from(i32::MIN), i128::from(i32::MAX)) as i32;
        Ok(self.correction)
    }
}

impl Default for Anchor {
    fn default() -> Self {
        Anchor::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const ONE: i32 = 1 << 16;

    #[test]
    fn one_point_moves_the_offset_and_spread_points_the_gain() {
        let mut a = Anchor::new();
        // Output reads 2.0 where the truth is 2.5: offset +0.5, gain untouched.
        let c = a.add(2 * ONE, 2.5, 0).unwrap();
        assert_eq!(c.gain_q16, ONE);
        assert_eq!(c.offset_q16, ONE / 2);
        assert_eq!(c.apply(2 * ONE), 2 * ONE + ONE / 2);
        // A second point far away: truth = 1.2 raw + 0.1 through both.
        let mut b = Anchor::new();
        b.add(ONE, 1.3, 0).unwrap();
        let c = b.add(5 * ONE, 6.1, 0).unwrap();
        assert!((c.gain_q16 - (ONE * 6 / 5)).abs() <= 2, "{c:?}");
        assert!((c.apply(3 * ONE) - (ONE * 37 / 10)).abs() <= 8, "{c:?}");
        // Close points move the offset only.
        let mut d = Anchor::new();
        d.add(ONE, 1.0, 0).unwrap();
        let c = d.add(ONE + 100, 1.5, 0).unwrap();
        assert_eq!(c.gain_q16, ONE);
        // The gain stays within its bounds.
        let mut e = Anchor::new();
        e.add(0, 0.0, 0).unwrap();
        let c = e.add(ONE, 10.0, 0).unwrap();
        assert_eq!(c.gain_q16, GAIN_BOUNDS_Q16.1);
        assert_eq!(e.add(ONE, f32::NAN, 0), Err(ReferenceError::NotFinite));
    }

    #[test]
    fn a_correction_round_trips_through_its_bytes_and_saturates() {
        let c = Recalibration {
            gain_q16: ONE + 123,
            offset_q16: -456,
            width_q16: ONE * 3 / 2,
        };
        assert_eq!(Recalibration::from_bytes(c.to_bytes()), Some(c));
        assert_eq!(Recalibration::from_bytes([0xFF; 12]), None);
        let wide = Recalibration {
            width_q16: 9 * ONE,
            ..c
        };
        assert_eq!(Recalibration::from_bytes(wide.to_bytes()), None);
        let big = Recalibration {
            gain_q16: GAIN_BOUNDS_Q16.1,
            offset_q16: i32::MAX,
            width_q16: ONE,
        };
        assert_eq!(big.apply(i32::MAX), i32::MAX);
        let mut a = Anchor::new();
        for k in 0..20 {
            a.add(k * ONE / 4, (k as f32) * 0.25 + 1.0, 0).unwrap();
        }
        assert_eq!(a.current().gain_q16, ONE);
        assert_eq!(a.current().offset_q16, ONE);
    }

    #[test]
    fn several_points_average_their_noise_and_a_gain_needs_points_spread_over_the_noise() {
        // The truth is the output plus 0.5; four points with noise of +-0.1 around it.
        let mut a = Anchor::new();
        for (k, e) in [0.1f32, -0.1, 0.1, -0.1].iter().enumerate() {
            let x = ONE + (k as i32) * ONE / 8;
            a.add(x, (x as f32 / ONE as f32) + 0.5 + e, ONE / 10)
                .unwrap();
        }
        // The mean error 0.5, shrunk by one point's noise (0.1 / 1.645): 0.5 - sigma^2 / 0.5.
        let sigma = 0.1 / 1.6449;
        let shrunk = |o: f64| ((o - sigma * sigma / o) * 65536.0) as i32;
        let c = a.current();
        assert!((c.offset_q16 - shrunk(0.5)).abs() < 40, "{c:?}");
        // They spread 0.375, under 16 half-widths of 0.1: no gain from them.
        assert_eq!(c.gain_q16, ONE);
        // The same points with no interval (the 0.25-unit rule alone) fit one.
        let mut b = Anchor::new();
        for (k, e) in [0.1f32, -0.1, 0.1, -0.1].iter().enumerate() {
            let x = ONE + (k as i32) * ONE / 8;
            b.add(x, (x as f32 / ONE as f32) + 0.5 + e, 0).unwrap();
        }
        assert_ne!(b.current().gain_q16, ONE);
        // Forgetting the points keeps the correction; the next point alone sets the offset.
        a.forget_points();
        assert_eq!(a.current(), c);
        let c = a.add(2 * ONE, 3.0, ONE / 10).unwrap();
        assert!((c.offset_q16 - shrunk(1.0)).abs() < 40, "{c:?}");
        // Points that agree with the output within one point's noise leave it alone.
        let mut calm = Anchor::new();
        for e in [0.04f32, -0.02, 0.05, 0.03] {
            calm.add(ONE, 1.0 + e, ONE / 10).unwrap();
        }
        assert_eq!(calm.current().offset_q16, 0);
    }

    #[test]
    fn the_interval_widens_after_misses_narrows_after_hits_and_settles_at_the_nominal_rate() {
        let miss = ONE / 10;
        let mut a = Anchor::new();
        a.score(false, miss);
        assert_eq!(a.current().width_q16, ONE + ONE / 8 * 9 / 10);
        let mut b = Anchor::new();
        b.score(true, miss);
        assert_eq!(b.current().width_q16, ONE - ONE / 8 / 10 - 1);
        // Bounded both ways.
        for _ in 0..200 {
            a.score(false, miss);
            b.score(true, miss);
        }
        assert_eq!(a.current().width_q16, WIDTH_BOUNDS_Q16.1);
        assert_eq!(b.current().width_q16, WIDTH_BOUNDS_Q16.0);
        // Residuals uniform in [-1, 1] against a half-width of 0.5: nominal 90 % needs a
        // factor near 1.8; the factor settles there and the misses near 10 %.
        let mut c = Anchor::new();
        let (mut s, mut misses, n) = (12345u32, 0, 20_000);
        for i in 0..n {
            s = s.wrapping_mul(1_103_515_245).wrapping_add(12_345);
            let r = ((i64::from(s >> 8) - (1 << 23)) * i64::from(ONE)) >> 23;
            let (lo, hi) = c.current().bounds(0, ONE / 2);
            let hit = (i64::from(lo)..=i64::from(hi)).contains(&r);
            misses += usize::from(!hit && i >= n / 2);
            c.score(hit, miss);
        }
        let rate = misses as f64 / (n / 2) as f64;
        assert!((rate - 0.1).abs() < 0.02, "miss rate {rate}");
        let w = f64::from(c.current().width_q16) / f64::from(ONE);
        assert!((w - 1.8).abs() < 0.2, "width {w}");
        assert_eq!(Interval::NONE.half(3), 0);
        assert_eq!(Interval::default().clamp(i32::MIN), (i32::MIN, false));
        let nonneg = Interval {
            min_q16: 0,
            ..Interval::NONE
        };
        assert_eq!(nonneg.clamp(-5), (0, true));
        assert_eq!(nonneg.clamp(5), (5, false));
    }
}
