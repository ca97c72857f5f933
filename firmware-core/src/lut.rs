//! Table-driven nonlinearities: sigmoid (gated activations, fusion gate), tanh (residual
//! head) and the exponential of the integer softmax.
//!
//! The tables are the engine's, not the blob's (format 9): three fixed 257-entry int16 tables
//! in flash, each sampling its function over the whole int16 input range (entry `i` at input
//! `256 i - 32768`), a value between two entries interpolated linearly. A layer brings its
//! input onto a table's fixed input scale with one [`crate::quant::Multiplier`] (CMSIS-NN
//! does the same for its Q3.12 sigmoid and tanh), so a blob carries 8 bytes per
//! nonlinearity instead of a 514-byte table. Softmax needs only integer arithmetic: subtract
//! the maximum, look the exponentials up, divide by their sum.

use crate::quant::Multiplier;

/// Entries of every lookup table.
pub const LUT_LEN: usize = 257;

/// The input scale of [`SIGMOID`] and [`TANH`]: Q12, so the int16 range covers ±8.
pub const INPUT_SCALE: f64 = 1.0 / 4096.0;

/// The input scale of [`EXP`]: Q11, so the int16 range covers ±16.
pub const EXP_INPUT_SCALE: f64 = 16.0 / 32768.0;

/// The multiplier that brings an input of real scale `scale` onto [`SIGMOID`]'s and
/// [`TANH`]'s input (host side, at export).
pub fn to_input(scale: f64) -> Multiplier {
    Multiplier::from_real(scale / INPUT_SCALE)
}

/// Interpolated table lookup; a table shorter than [`LUT_LEN`] yields 0 rather than panicking.
#[inline]
pub fn lookup(table: &[i16], x: i16) -> i16 {
    let u = (i32::from(x) + 32768) as u32; // 0..=65535
    let i = (u >> 8) as usize;
    let frac = (u & 0xff) as i32;
    let entry = |i: usize| i32::from(table.get(i).copied().unwrap_or(0));
    let (a, b) = (entry(i), entry(i + 1));
    (a + (((b - a) * frac + 128) >> 8)) as i16
}

/// `x * to_input` rounded and saturated to int16, in 32 bits: the multiplier's top 16 bits
/// are plenty for a table sampled every 256 input steps (a relative error of 2^-15) and keep
/// the product exact, `|x m| <= 2^30`. Meant for the multipliers of [`to_input`] from 2^-16
/// to 2^14 (a layer covering ±1/8 to ±2^17 real units); any other is still total.
#[inline]
pub fn onto_table(to_input: Multiplier, x: i16) -> i16 {
    let m = to_input.multiplier >> 16;
    let s = (15 - i32::from(to_input.shift)).clamp(1, 31) as u32;
    // Round half up without overflow: shift one bit short, add one, drop it.
    let q = (((i32::from(x) * m) >> (s - 1)) + 1) >> 1;
    q.clamp(i32::from(i16::MIN), i32::from(i16::MAX)) as i16
}

/// `sigmoid` in Q15 of an input that `to_input` brings onto [`SIGMOID`]'s scale.
#[inline]
pub fn sigmoid(to_input: Multiplier, x: i16) -> i16 {
    lookup(&SIGMOID, onto_table(to_input, x))
}

/// `tanh` in Q15 of an input that `to_input` brings onto [`TANH`]'s scale.
#[inline]
pub fn tanh(to_input: Multiplier, x: i16) -> i16 {
    lookup(&TANH, onto_table(to_input, x))
}

/// Integer softmax over `scores` into Q15 probabilities `out` (same length; extra entries of
/// the longer slice are ignored). `to_table` maps a score difference (always <= 0) onto
/// [`EXP`]'s input. The result sums to 32768 within rounding; an empty input writes nothing.
pub fn softmax_q15(scores: &[i32], to_table: Multiplier, out: &mut [i16]) {
    let n = scores.len().min(out.len());
    let Some(&max) = scores[..n].iter().max() else {
        return;
    };
    let mut sum: u32 = 0;
    for (o, &s) in out.iter_mut().zip(&scores[..n]) {
        let d = to_table.apply(i64::from(s) - i64::from(max));
        let e = lookup(&EXP, d.clamp(-32768, 0) as i16).max(0);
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

// The tables: `round(f(x) * 32767)` at the 257 inputs, saturated to int16 (the tests below
// rebuild them from the functions).

/// `sigmoid(x / 4096)` in Q15: input Q12 (±8), entry `i` at input `256 i - 32768`.
pub const SIGMOID: [i16; LUT_LEN] = [
    11, 12, 12, 13, 14, 15, 16, 17, 18, 19, 21, 22, 23, 25, 26, 28, 30, 32, 34, 36, 38, 41, 43, 46,
    49, 52, 56, 59, 63, 67, 72, 76, 81, 86, 92, 98, 104, 111, 118, 125, 133, 142, 151, 161, 171,
    182, 194, 206, 219, 233, 248, 264, 281, 299, 318, 338, 360, 383, 407, 433, 461, 490, 521, 554,
    589, 627, 666, 708, 753, 800, 851, 904, 960, 1020, 1084, 1152, 1223, 1299, 1379, 1464, 1554,
    1649, 1750, 1856, 1969, 2088, 2213, 2346, 2486, 2633, 2788, 2952, 3124, 3305, 3496, 3696, 3906,
    4126, 4357, 4598, 4851, 5115, 5391, 5678, 5978, 6289, 6613, 6949, 7297, 7658, 8031, 8416, 8812,
    9221, 9641, 10071, 10512, 10963, 11424, 11893, 12371, 12856, 13347, 13844, 14346, 14852, 15361,
    15872, 16384, 16895, 17406, 17915, 18421, 18923, 19420, 19911, 20396, 20874, 21343, 21804,
    22255, 22696, 23126, 23546, 23955, 24351, 24736, 25109, 25470, 25818, 26154, 26478, 26789,
    27089, 27376, 27652, 27916, 28169, 28410, 28641, 28861, 29071, 29271, 29462, 29643, 29815,
    29979, 30134, 30281, 30421, 30554, 30679, 30798, 30911, 31017, 31118, 31213, 31303, 31388,
    31468, 31544, 31615, 31683, 31747, 31807, 31863, 31916, 31967, 32014, 32059, 32101, 32140,
    32178, 32213, 32246, 32277, 32306, 32334, 32360, 32384, 32407, 32429, 32449, 32468, 32486,
    32503, 32519, 32534, 32548, 32561, 32573, 32585, 32596, 32606, 32616, 32625, 32634, 32642,
    32649, 32656, 32663, 32669, 32675, 32681, 32686, 32691, 32695, 32700, 32704, 32708, 32711,
    32715, 32718, 32721, 32724, 32726, 32729, 32731, 32733, 32735, 32737, 32739, 32741, 32742,
    32744, 32745, 32746, 32748, 32749, 32750, 32751, 32752, 32753, 32754, 32755, 32755, 32756,
];

/// `tanh(x / 4096)` in Q15: input Q12 (±8).
pub const TANH: [i16; LUT_LEN] = [
    -32767, -32767, -32767, -32767, -32767, -32767, -32767, -32767, -32767, -32767, -32767, -32767,
    -32767, -32767, -32767, -32767, -32767, -32767, -32767, -32767, -32767, -32767, -32767, -32767,
    -32767, -32767, -32767, -32767, -32767, -32767, -32767, -32767, -32767, -32767, -32766, -32766,
    -32766, -32766, -32766, -32766, -32766, -32766, -32766, -32765, -32765, -32765, -32765, -32764,
    -32764, -32764, -32763, -32763, -32762, -32761, -32761, -32760, -32759, -32758, -32757, -32755,
    -32754, -32752, -32750, -32748, -32745, -32742, -32739, -32735, -32731, -32726, -32720, -32714,
    -32707, -32699, -32690, -32680, -32669, -32656, -32641, -32624, -32605, -32583, -32559, -32531,
    -32500, -32465, -32425, -32380, -32328, -32270, -32205, -32131, -32047, -31952, -31845, -31725,
    -31588, -31435, -31261, -31066, -30846, -30599, -30321, -30009, -29659, -29267, -28829, -28340,
    -27796, -27190, -26518, -25775, -24955, -24053, -23065, -21986, -20812, -19541, -18173, -16706,
    -15142, -13486, -11742, -9919, -8025, -6073, -4075, -2045, 0, 2045, 4075, 6073, 8025, 9919,
    11742, 13486, 15142, 16706, 18173, 19541, 20812, 21986, 23065, 24053, 24955, 25775, 26518,
    27190, 27796, 28340, 28829, 29267, 29659, 30009, 30321, 30599, 30846, 31066, 31261, 31435,
    31588, 31725, 31845, 31952, 32047, 32131, 32205, 32270, 32328, 32380, 32425, 32465, 32500,
    32531, 32559, 32583, 32605, 32624, 32641, 32656, 32669, 32680, 32690, 32699, 32707, 32714,
    32720, 32726, 32731, 32735, 32739, 32742, 32745, 32748, 32750, 32752, 32754, 32755, 32757,
    32758, 32759, 32760, 32761, 32761, 32762, 32763, 32763, 32764, 32764, 32764, 32765, 32765,
    32765, 32765, 32766, 32766, 32766, 32766, 32766, 32766, 32766, 32766, 32766, 32767, 32767,
    32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767,
    32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767,
    32767, 32767, 32767, 32767, 32767, 32767,
];

/// `exp(x / 2048)` for `x <= 0` in Q15 (1 above 0): input Q11, `[-16, 0]`.
pub const EXP: [i16; LUT_LEN] = [
    0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0,
    0, 0, 0, 0, 0, 0, 0, 0, 1, 1, 1, 1, 1, 1, 1, 1, 1, 2, 2, 2, 2, 3, 3, 4, 4, 5, 5, 6, 7, 8, 9,
    10, 11, 12, 14, 16, 18, 21, 23, 26, 30, 34, 38, 43, 49, 56, 63, 72, 81, 92, 104, 118, 134, 152,
    172, 195, 221, 250, 283, 321, 364, 412, 467, 530, 600, 680, 771, 873, 989, 1121, 1271, 1440,
    1631, 1849, 2095, 2374, 2690, 3048, 3454, 3913, 4435, 5025, 5694, 6452, 7311, 8285, 9388,
    10638, 12054, 13659, 15478, 17539, 19874, 22520, 25519, 28917, 32767, 32767, 32767, 32767,
    32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767,
    32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767,
    32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767,
    32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767,
    32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767,
    32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767,
    32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767,
    32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767,
    32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767,
    32767, 32767, 32767, 32767, 32767, 32767, 32767, 32767,
];

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use proptest::prelude::*;

    /// A table of `f` over inputs `x * scale`, outputs `round(f * 32767)` saturated.
    fn build(f: impl Fn(f64) -> f64, scale: f64) -> [i16; LUT_LEN] {
        let mut t = [0i16; LUT_LEN];
        for (i, e) in t.iter_mut().enumerate() {
            let y = f((i as f64 * 256.0 - 32768.0) * scale) * 32767.0;
            let r = if y >= 0.0 { y + 0.5 } else { y - 0.5 };
            *e = r.clamp(i16::MIN as f64, i16::MAX as f64) as i16;
        }
        t
    }

    fn sigmoid_f(x: f64) -> f64 {
        1.0 / (1.0 + (-x).exp())
    }

    fn exp_f(x: f64) -> f64 {
        x.min(0.0).exp()
    }

    #[test]
    fn the_tables_sample_their_functions() {
        // Within one unit of the last place: the constants are the definition, another
        // machine's libm may round a half differently.
        type Case<'a> = (&'a [i16; LUT_LEN], fn(f64) -> f64, f64);
        let cases: [Case; 3] = [
            (&SIGMOID, sigmoid_f, INPUT_SCALE),
            (&TANH, f64::tanh, INPUT_SCALE),
            (&EXP, exp_f, EXP_INPUT_SCALE),
        ];
        for (table, f, scale) in cases {
            let want = build(f, scale);
            for (i, (&got, &w)) in table.iter().zip(&want).enumerate() {
                assert!(
                    (i32::from(got) - i32::from(w)).abs() <= 1,
                    "entry {i}: {got} vs {w}"
                );
            }
        }
    }

    #[test]
    fn sigmoid_and_tanh_are_accurate_at_any_input_scale() {
        for scale in [1.0 / 65536.0, 1.0 / 4096.0, 1.0 / 1024.0, 1.0 / 256.0] {
            let m = to_input(scale);
            let (mut worst_s, mut worst_t) = (0.0f64, 0.0f64);
            for x in (-32768..=32767).step_by(7) {
                let real = x as f64 * scale;
                let s = f64::from(sigmoid(m, x as i16)) / 32767.0;
                let t = f64::from(tanh(m, x as i16)) / 32767.0;
                worst_s = worst_s.max((s - sigmoid_f(real)).abs());
                worst_t = worst_t.max((t - real.tanh()).abs());
            }
            assert!(
                worst_s < 1e-3,
                "scale {scale}: worst sigmoid error {worst_s}"
            );
            assert!(worst_t < 2e-3, "scale {scale}: worst tanh error {worst_t}");
        }
        assert_eq!(lookup(&SIGMOID[..10], 0), 0, "short table must not panic");
    }

    #[test]
    fn onto_table_rounds_like_the_real_product() {
        for scale in [1.0 / 65536.0, 1.0 / 8192.0, 3.3 / 4096.0, 1.0 / 300.0, 2.0] {
            let m = to_input(scale);
            let real = scale / INPUT_SCALE;
            for x in (-32768..=32767).step_by(13) {
                let want = (f64::from(x) * real).clamp(-32768.0, 32767.0);
                let got = f64::from(onto_table(m, x as i16));
                // One unit for the rounding, 2^-15 of the value for the mantissa kept.
                assert!(
                    (got - want).abs() <= 1.0 + want.abs() / 32768.0,
                    "{scale} {x}: {got} vs {want}"
                );
            }
        }
    }

    #[test]
    fn softmax_matches_float() {
        // Scores in Q8; the exponential's input Q11.
        let to_table = Multiplier::from_real((1.0 / 256.0) / EXP_INPUT_SCALE);
        let scores = [512i32, 256, -300, 700, 0];
        let mut out = [0i16; 5];
        softmax_q15(&scores, to_table, &mut out);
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
            let mut out = [0i16; 40];
            softmax_q15(&scores, Multiplier { multiplier: m, shift }, &mut out);
            prop_assert!(out.iter().all(|&v| v >= 0));
        }

        #[test]
        fn activations_never_panic(x in any::<i16>(), shift in any::<i8>(), m in any::<i32>()) {
            let to = Multiplier { multiplier: m, shift };
            prop_assert!(sigmoid(to, x) >= 0);
            let _ = tanh(to, x);
        }
    }
}
