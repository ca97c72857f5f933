//! Table-driven nonlinearities: sigmoid (gated activations, fusion gate) and the exponential
//! of the integer softmax.
//!
//! A table has 257 int16 entries sampling a function over the whole int16 input range
//! (entry `i` at input `256 i - 32768`); a value between two entries is interpolated
//! linearly. The export tool fills each table for the input scale of the layer that uses it,
//! so the kernel itself knows nothing about scales. Softmax then needs only integer
//! arithmetic: subtract the maximum, look the exponentials up, divide by their sum.

use crate::quant::Multiplier;

/// Entries of every lookup table.
pub const LUT_LEN: usize = 257;

/// Interpolated table lookup; a table shorter than [`LUT_LEN`] yields 0 rather than panicking.
pub fn lookup(table: &[i16], x: i16) -> i16 {
    lookup_with(|i| table.get(i).copied().unwrap_or(0), x)
}

/// Interpolated lookup in a table read entry by entry (a table stored as bytes in a blob).
#[inline]
pub fn lookup_with(entry: impl Fn(usize) -> i16, x: i16) -> i16 {
    let u = (i32::from(x) + 32768) as u32; // 0..=65535
    let i = (u >> 8) as usize;
    let frac = (u & 0xff) as i32;
    let (a, b) = (i32::from(entry(i)), i32::from(entry(i + 1)));
    (a + (((b - a) * frac + 128) >> 8)) as i16
}

/// Builds a table of `f` over inputs `x * scale` (host side, at export), with outputs
/// `round(f * out_scale)` saturated to int16.
pub fn build(f: impl Fn(f64) -> f64, scale: f64, out_scale: f64) -> [i16; LUT_LEN] {
    let mut t = [0i16; LUT_LEN];
    for (i, e) in t.iter_mut().enumerate() {
        let x = (i as f64 * 256.0 - 32768.0) * scale;
        let y = f(x) * out_scale;
        let r = if y >= 0.0 { y + 0.5 } else { y - 0.5 };
        *e = r.clamp(i16::MIN as f64, i16::MAX as f64) as i16;
    }
    t
}

/// Integer softmax over `scores` into Q15 probabilities `out` (same length; extra entries of
/// the longer slice are ignored). `to_table` maps a score difference (always <= 0) into the
/// exponential table's input; `exp_table` holds `exp` in Q15 for inputs <= 0. The result sums
/// to 32768 within rounding; an empty input writes nothing.
pub fn softmax_q15(scores: &[i32], to_table: Multiplier, exp_table: &[i16], out: &mut [i16]) {
    softmax_q15_with(scores, to_table, |x| lookup(exp_table, x), out);
}

/// [`softmax_q15`] with the exponential given as a function of the table input.
#[inline]
pub fn softmax_q15_with(
    scores: &[i32],
    to_table: Multiplier,
    exp: impl Fn(i16) -> i16,
    out: &mut [i16],
) {
    let n = scores.len().min(out.len());
    let Some(&max) = scores[..n].iter().max() else {
        return;
    };
    let mut sum: u32 = 0;
    for (o, &s) in out.iter_mut().zip(&scores[..n]) {
        let d = to_table.apply(i64::from(s) - i64::from(max));
        let e = exp(d.clamp(-32768, 0) as i16).max(0);
        *o = e;
        sum = sum.saturating_add(e as u32);
    }
    if sum == 0 {
        return;
    }
    // 32-bit arithmetic, exact: every e is in 0..=32767, so e 2^15 + sum / 2 < 2^31 for the
    // at most 2^15 entries a softmax here has. Each probability is at most 32767 and they
    // sum to at most 32768 + n (one rounding step each), which bounds p v sums by 2^31.
    for o in out.iter_mut().take(n) {
        *o = ((*o as u32 * 32768 + sum / 2) / sum).min(i16::MAX as u32) as i16;
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use proptest::prelude::*;

    fn sigmoid(x: f64) -> f64 {
        1.0 / (1.0 + (-x).exp())
    }

    #[test]
    fn sigmoid_table_is_accurate() {
        // Inputs in Q12 (scale 1/4096, range +-8), output Q15.
        let t = build(sigmoid, 1.0 / 4096.0, 32767.0);
        let mut worst = 0.0f64;
        for x in (-32768..=32767).step_by(7) {
            let got = lookup(&t, x as i16) as f64 / 32767.0;
            worst = worst.max((got - sigmoid(x as f64 / 4096.0)).abs());
        }
        assert!(worst < 2e-3, "worst sigmoid error {worst}");
        assert_eq!(lookup(&t[..10], 0), 0, "short table must not panic");
    }

    #[test]
    fn softmax_matches_float() {
        // Scores in Q8; exp table over [-16, 0] (scale 16/32768) in Q15.
        let to_table = Multiplier::from_real((1.0 / 256.0) / (16.0 / 32768.0));
        let t = build(
            |x| if x <= 0.0 { x.exp() } else { 1.0 },
            16.0 / 32768.0,
            32767.0,
        );
        let scores = [512i32, 256, -300, 700, 0];
        let mut out = [0i16; 5];
        softmax_q15(&scores, to_table, &t, &mut out);
        let ex: std::vec::Vec<f64> = scores.iter().map(|&s| (s as f64 / 256.0).exp()).collect();
        let z: f64 = ex.iter().sum();
        for (o, e) in out.iter().zip(&ex) {
            assert!(
                (*o as f64 / 32768.0 - e / z).abs() < 2e-3,
                "{o} vs {}",
                e / z
            );
        }
        let total: i32 = out.iter().map(|&v| i32::from(v)).sum();
        assert!((total - 32768).abs() <= 5, "sum {total}");
    }

    proptest! {
        #[test]
        fn softmax_never_panics(scores in proptest::collection::vec(any::<i32>(), 0..40), shift in any::<i8>(), m in any::<i32>()) {
            let t = build(|x| if x <= 0.0 { x.exp() } else { 1.0 }, 16.0 / 32768.0, 32767.0);
            let mut out = [0i16; 40];
            softmax_q15(&scores, Multiplier { multiplier: m, shift }, &t, &mut out);
            prop_assert!(out.iter().all(|&v| v >= 0));
        }
    }
}
