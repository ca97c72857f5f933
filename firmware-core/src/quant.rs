//! Fixed-point requantization, the integer dot products of the network layers and the
//! standardisation step of layer norm.
//!
//! The scheme is TensorFlow Lite Micro's and CMSIS-NN's: a real rescale factor `s` (input
//! scale times weight scale over output scale) is stored as a Q31 `multiplier` in
//! [2^30, 2^31) and a power-of-two `shift`, so `round(acc * s)` becomes an integer
//! rounding-doubling high multiply and a rounding right shift. Weights are int8 (one
//! multiplier per output channel), activations int16, accumulators int64 (an int16 x int8
//! product sums of a few hundred terms exceed i32 only for pathological inputs, but the M4's
//! `SMLALD` makes i64 accumulation nearly free, so overflow is ruled out rather than argued).
//! Every function here is total: saturating, no panics, no division by zero.

use serde::{Deserialize, Serialize};

/// `real ~= multiplier * 2^(shift - 31)`, with `multiplier` in `[2^30, 2^31)` (or 0).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Multiplier {
    /// Q31 mantissa.
    pub multiplier: i32,
    /// Power-of-two exponent.
    pub shift: i8,
}

impl Multiplier {
    /// The multiplier of zero.
    pub const ZERO: Multiplier = Multiplier {
        multiplier: 0,
        shift: 0,
    };

    /// The multiplier of a non-negative real scale (host side, at export). Scales outside
    /// what 31 bits of shift can express saturate; zero, negative and non-finite give zero.
    pub fn from_real(real: f64) -> Multiplier {
        if !(real.is_finite() && real > 0.0) {
            return Multiplier {
                multiplier: 0,
                shift: 0,
            };
        }
        // Normalise to [0.5, 1) by powers of two (frexp without libm).
        let (mut m, mut shift) = (real, 0i32);
        while m >= 1.0 {
            m /= 2.0;
            shift += 1;
        }
        while m < 0.5 {
            m *= 2.0;
            shift -= 1;
        }
        let mut q = (m * (1u64 << 31) as f64 + 0.5) as i64;
        if q == 1i64 << 31 {
            q /= 2;
            shift += 1;
        }
        if shift < -31 {
            return Multiplier {
                multiplier: 0,
                shift: 0,
            };
        }
        Multiplier {
            multiplier: q as i32,
            shift: shift.min(30) as i8,
        }
    }

    /// The real value this multiplier stands for (host-side checks).
    pub fn to_real(self) -> f64 {
        let mut v = self.multiplier as f64 / (1u64 << 31) as f64;
        let mut s = self.shift;
        while s > 0 {
            v *= 2.0;
            s -= 1;
        }
        while s < 0 {
            v /= 2.0;
            s += 1;
        }
        v
    }

    /// `round(acc * real)`, saturated to `i32`.
    #[inline]
    pub fn apply(self, acc: i64) -> i32 {
        match i32::try_from(acc) {
            Ok(small) => self.apply_i32(small),
            Err(_) => self.apply_wide(acc),
        }
    }

    /// [`Multiplier::apply`] of a 32-bit accumulator: `|acc * multiplier| < 2^62`, an
    /// unsigned 32 x 32 -> 64-bit product of the magnitudes (one UMULL on the M4, no i128
    /// call) rounded half away from zero, the sign put back after, in 32-bit operations.
    #[inline]
    pub fn apply_i32(self, acc: i32) -> i32 {
        // The shift is clamped so that a multiplier decoded from a corrupt blob cannot make
        // the shift amount leave 1..=62.
        let total_shift = (31 - i32::from(self.shift.clamp(-31, 30))) as u32;
        let negative = (acc < 0) != (self.multiplier < 0);
        let magnitude = u64::from(acc.unsigned_abs()) * u64::from(self.multiplier.unsigned_abs());
        let (high, low) = ((magnitude >> 32) as u32, magnitude as u32);
        let q: u32 = if total_shift >= 33 {
            // A multiplier below 1/2 (the usual case): the rounding bit and every bit kept lie
            // in the high word, and the quotient is below 2^31.
            let s = total_shift - 32;
            (high + (1 << (s - 1))) >> s
        } else {
            // 1..=32: add the rounding bit to the 64-bit magnitude (it cannot carry out: the
            // magnitude is below 2^62), then keep bits s.. of it.
            let (low, carry) = low.overflowing_add(1 << (total_shift - 1));
            let high = high + u32::from(carry);
            if total_shift == 32 {
                high
            } else if high >> total_shift != 0 {
                u32::MAX
            } else {
                (low >> total_shift) | (high << (32 - total_shift))
            }
        };
        // Saturate: |result| <= i32::MAX (and i32::MIN for a negative one).
        if negative {
            if q > 1 << 31 {
                i32::MIN
            } else {
                (q as i32).wrapping_neg()
            }
        } else {
            q.min(i32::MAX as u32) as i32
        }
    }

    /// [`Multiplier::apply_i32`] saturated to int16, with a shortcut for the usual multiplier
    /// (positive, below 1/2, shift in `-31..=-2`: the rounding bit and the result lie in the
    /// product's high word, and saturation bounds the quotient); equal to
    /// `saturate_i16(self.apply_i32(acc))` for every input (a proptest checks it).
    #[inline]
    pub fn apply_i32_to_i16(self, acc: i32) -> i16 {
        if self.multiplier > 0 && (-31..=-2).contains(&self.shift) {
            // total shift 31 - shift = 32 + s with s = -1 - shift in 1..=30.
            let s = (-1 - i32::from(self.shift)) as u32;
            let high =
                ((u64::from(acc.unsigned_abs()) * u64::from(self.multiplier as u32)) >> 32) as u32;
            let q = (high + (1 << (s - 1))) >> s;
            return if acc < 0 {
                (q.min(32768) as i32).wrapping_neg() as i16
            } else {
                q.min(32767) as i16
            };
        }
        saturate_i16(self.apply_i32(acc))
    }

    /// [`Multiplier::apply`] beyond 32 bits, in 128 (rare: kept out of the hot loops).
    #[cold]
    #[inline(never)]
    fn apply_wide(self, acc: i64) -> i32 {
        let total_shift = 31 - i32::from(self.shift.clamp(-31, 30));
        let prod = i128::from(acc) * i128::from(self.multiplier);
        let round = 1i128 << (total_shift - 1);
        // Round half away from zero, as TFLite's reference does for the final shift.
        let v = if prod >= 0 {
            (prod + round) >> total_shift
        } else {
            -((-prod + round) >> total_shift)
        };
        v.clamp(i128::from(i32::MIN), i128::from(i32::MAX)) as i32
    }

    /// [`Multiplier::apply`] saturated to the int16 activation range.
    #[inline]
    pub fn apply_i16(self, acc: i64) -> i16 {
        saturate_i16(self.apply(acc))
    }
}

/// Saturates to the int16 activation range.
pub fn saturate_i16(v: i32) -> i16 {
    v.clamp(i32::from(i16::MIN), i32::from(i16::MAX)) as i16
}

/// Dot product of int8 weights (stored as bytes, as the blob borrows them) with int16
/// activations; extra elements of the longer slice are ignored.
pub fn dot(weights: &[u8], x: &[i16]) -> i64 {
    weights
        .iter()
        .zip(x)
        .map(|(&w, &v)| i64::from(w as i8) * i64::from(v))
        .sum()
}

/// Dense layer `out[r] = requant_r(bias[r] + sum_c w[r, c] x[c])` with row-major int8
/// weights `[rows, cols]`. Rows beyond `out`, `bias` or `multipliers` are not computed;
/// returns the number of rows written.
pub fn dense(
    weights: &[u8],
    bias: &[i32],
    multipliers: &[Multiplier],
    x: &[i16],
    out: &mut [i16],
) -> usize {
    let cols = x.len();
    if cols == 0 {
        return 0;
    }
    let mut written = 0;
    for (((row, &b), &m), o) in weights
        .chunks_exact(cols)
        .zip(bias)
        .zip(multipliers)
        .zip(out.iter_mut())
    {
        *o = saturate_i16(m.apply(i64::from(b) + dot(row, x)));
        written += 1;
    }
    written
}

/// Integer square root: the largest `r` with `r * r <= n`.
pub fn isqrt(n: u64) -> u32 {
    if n == 0 {
        return 0;
    }
    // Bit-by-bit method: exact, no division, 32 iterations at most.
    let mut rem = n;
    let mut root: u64 = 0;
    // The highest power of four not above n (what shifting down from 2^62 reaches).
    let mut bit: u64 = 1 << ((63 - n.leading_zeros()) & !1);
    while bit != 0 {
        if rem >= root + bit {
            rem -= root + bit;
            root = (root >> 1) + bit;
        } else {
            root >>= 1;
        }
        bit >>= 2;
    }
    root as u32
}

/// Fractional bits of [`normalize`]'s output (Q11: range +-16 standard deviations).
pub const NORM_FRAC_BITS: u32 = 11;

/// Most elements [`normalize`] standardises (the engines' widths are at most 256).
pub const NORM_MAX: usize = 1024;

/// The standardisation step of layer norm: `out[i] = (x[i] - mean) / sqrt(var + eps)` in
/// Q11, with `eps` in squared input units. The input scale cancels, so no multiplier is
/// needed; `eps` of at least 1 keeps the divisor positive. Extra elements of the longer
/// slice, and any beyond [`NORM_MAX`], are ignored; an empty input writes nothing.
pub fn normalize(x: &[i16], eps: u64, out: &mut [i16]) {
    let n = x.len().min(out.len()).min(NORM_MAX);
    if n == 0 {
        return;
    }
    let x = &x[..n];
    // Work in units of 1/n to keep the mean exact: d_i = n x_i - sum. With n <= 2^10 both
    // terms are within 2^25, so d fits 32 bits, d^2 < 2^52, and the sum of squares of up to
    // 2^10 of them fits 64 bits: exact in 32-bit arithmetic with 64-bit products (SMLAL).
    let sum: i32 = x.iter().map(|&v| i32::from(v)).sum();
    let nn = n as i32;
    let sq: u64 = x
        .iter()
        .map(|&v| {
            let d = nn * i32::from(v) - sum;
            (i64::from(d) * i64::from(d)) as u64
        })
        .sum();
    // var * n^2 = sq / n; sigma * n = sqrt(sq / n + eps n^2).
    let n2 = (nn * nn) as u64;
    // Widths are usually powers of two: a shift then does the 64-bit division exactly.
    let var_n2 = if n.is_power_of_two() {
        sq >> n.trailing_zeros()
    } else {
        sq / n as u64
    };
    let sigma_n = u64::from(isqrt(var_n2.saturating_add(eps.max(1).saturating_mul(n2)))).max(1);
    for (o, &v) in out.iter_mut().zip(x) {
        let d = nn * i32::from(v) - sum;
        let q = shifted_div(i64::from(d), sigma_n);
        *o = q.clamp(i64::from(i16::MIN), i64::from(i16::MAX)) as i16;
    }
}

/// `(d << NORM_FRAC_BITS) / s` for `s >= 1`, truncated toward zero exactly as the 64-bit
/// division, but with two 32-bit divisions when the operands allow (the Cortex-M4 divides
/// 32-bit numbers in hardware and 64-bit ones in a library call of a hundred instructions):
/// with `|d| = a s + b`, `floor(|d| 2^F / s) = a 2^F + floor(b 2^F / s)`, and `b 2^F` fits 32
/// bits when `s < 2^(32 - F)`.
#[inline]
pub fn shifted_div(d: i64, s: u64) -> i64 {
    let magnitude = d.unsigned_abs();
    if let (Ok(m), Ok(s32)) = (u32::try_from(magnitude), u32::try_from(s))
        && s32 > 0
        && s32 < 1 << (32 - NORM_FRAC_BITS)
    {
        let (a, b) = (m / s32, m % s32);
        let q = (u64::from(a) << NORM_FRAC_BITS) + u64::from((b << NORM_FRAC_BITS) / s32);
        return if d < 0 { -(q as i64) } else { q as i64 };
    }
    (d << NORM_FRAC_BITS) / (s.max(1) as i64)
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn multipliers_represent_their_scale() {
        for &s in &[1.0e-6, 0.00390625, 0.0123, 0.5, 0.999_999, 1.0, 3.7, 1234.5] {
            let m = Multiplier::from_real(s);
            assert!((m.to_real() / s - 1.0).abs() < 1e-9, "{s}: {m:?}");
            assert!(m.multiplier >= 1 << 30);
        }
        assert_eq!(Multiplier::from_real(0.0).apply(12345), 0);
        assert_eq!(Multiplier::from_real(f64::NAN).multiplier, 0);
    }

    #[test]
    fn apply_rounds_like_the_real_product() {
        let m = Multiplier::from_real(0.25);
        assert_eq!(m.apply(6), 2); // 1.5 rounds away from zero
        assert_eq!(m.apply(-6), -2);
        assert_eq!(m.apply(5), 1);
        assert_eq!(Multiplier::from_real(1.0e6).apply(i64::MAX / 4), i32::MAX);
        let wild = Multiplier {
            multiplier: i32::MAX,
            shift: i8::MIN,
        };
        assert_eq!(wild.apply(1 << 40), 512); // shift clamped to -31: 2^40 * 2^31 / 2^62
        let wild = Multiplier {
            multiplier: i32::MIN,
            shift: i8::MAX,
        };
        assert_eq!(wild.apply(i64::MIN), i32::MAX);
    }

    #[test]
    fn dense_matches_a_float_reference() {
        let w: std::vec::Vec<u8> = (0..12)
            .map(|i| ((i * 29 % 255) as i8).wrapping_sub(100) as u8)
            .collect();
        let x = [300i16, -1200, 77, 4000];
        let bias = [10, -20, 30];
        let scale = 0.0031;
        let mults = [Multiplier::from_real(scale); 3];
        let mut out = [0i16; 3];
        assert_eq!(dense(&w, &bias, &mults, &x, &mut out), 3);
        for r in 0..3 {
            let acc: f64 = bias[r] as f64
                + (0..4)
                    .map(|c| (w[r * 4 + c] as i8) as f64 * x[c] as f64)
                    .sum::<f64>();
            let want = (acc * scale).round();
            assert!(
                (out[r] as f64 - want).abs() <= 1.0,
                "row {r}: {} vs {want}",
                out[r]
            );
        }
    }

    #[test]
    fn isqrt_is_exact_at_the_edges() {
        for n in [0u64, 1, 2, 3, 4, 15, 16, 17, 1 << 40, u64::MAX] {
            let r = u64::from(isqrt(n));
            assert!(
                r * r <= n && (r + 1).checked_mul(r + 1).is_none_or(|s| s > n),
                "{n}"
            );
        }
    }

    #[test]
    fn normalize_matches_float_layer_norm() {
        let x = [1200i16, -340, 77, 5000, -4100, 0, 15, 900];
        let mut out = [0i16; 8];
        normalize(&x, 1, &mut out);
        let mean = x.iter().map(|&v| v as f64).sum::<f64>() / 8.0;
        let var = x.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / 8.0;
        for (o, &v) in out.iter().zip(&x) {
            let want = (v as f64 - mean) / (var + 1.0).sqrt() * 2048.0;
            assert!((*o as f64 - want).abs() <= 2.0, "{o} vs {want}");
        }
        // A constant input normalises to zero instead of dividing by zero.
        let mut flat = [7i16; 4];
        normalize(&[5, 5, 5, 5], 0, &mut flat);
        assert_eq!(flat, [0; 4]);
    }

    proptest! {
        #[test]
        fn normalize_never_panics(x in proptest::collection::vec(any::<i16>(), 0..300), eps in any::<u64>()) {
            let mut out = [0i16; 300];
            normalize(&x, eps, &mut out);
        }

        #[test]
        fn the_32_bit_division_equals_the_64_bit_one(d in -(1i64 << 40)..(1i64 << 40), s in 1u64..(1 << 24)) {
            prop_assert_eq!(shifted_div(d, s), (d << NORM_FRAC_BITS) / s as i64);
        }

        #[test]
        fn the_32_bit_division_at_its_edges(d in any::<i32>(), s in 1u64..(1 << 21)) {
            let d = i64::from(d) * 2;
            prop_assert_eq!(shifted_div(d, s), (d << NORM_FRAC_BITS) / s as i64);
        }

        #[test]
        fn isqrt_floor(n in any::<u64>()) {
            let r = u64::from(isqrt(n));
            prop_assert!(r * r <= n);
            prop_assert!((r + 1).checked_mul(r + 1).is_none_or(|s| s > n));
        }

        #[test]
        fn the_int16_shortcut_equals_the_general_path(acc in any::<i32>(), m in any::<i32>(), shift in -40i8..40) {
            let mult = Multiplier { multiplier: m, shift };
            prop_assert_eq!(mult.apply_i32_to_i16(acc), saturate_i16(mult.apply_i32(acc)));
        }

        #[test]
        fn the_32_bit_path_equals_the_128_bit_one(acc in any::<i32>(), m in any::<i32>(), shift in any::<i8>()) {
            let mult = Multiplier { multiplier: m, shift };
            prop_assert_eq!(mult.apply_i32(acc), mult.apply_wide(i64::from(acc)));
        }

        #[test]
        fn the_i64_path_equals_the_i128_one(acc in any::<i32>(), m in any::<i32>(), shift in any::<i8>()) {
            // Reference: the general path, forced by an accumulator one step outside i32 and
            // scaled back (exact for the comparison below: both round the same real number).
            let mult = Multiplier { multiplier: m, shift };
            let total_shift = 31 - i32::from(shift.clamp(-31, 30));
            let prod = i128::from(acc) * i128::from(m);
            let round = 1i128 << (total_shift - 1);
            let want = if prod >= 0 { (prod + round) >> total_shift } else { -((-prod + round) >> total_shift) };
            let want = want.clamp(i128::from(i32::MIN), i128::from(i32::MAX)) as i32;
            prop_assert_eq!(mult.apply(i64::from(acc)), want);
        }

        #[test]
        fn apply_is_within_one_of_the_real_product(acc in -(1i64 << 40)..(1i64 << 40), s in 1e-7f64..4.0) {
            let m = Multiplier::from_real(s);
            let want = (acc as f64 * m.to_real()).round();
            let got = m.apply(acc) as f64;
            if want.abs() < i32::MAX as f64 {
                prop_assert!((got - want).abs() <= 1.0, "{} vs {}", got, want);
            }
        }
    }
}
