//! Dot products, the engine's inner loops: int8 weights with int16 activations (every matrix
//! product) and int16 with int16 (attention's `q . k`).
//!
//! With the cargo feature `dsp` (Cortex-M4, M7, M33: `thumbv7em` and `thumbv8m.main` parts
//! with the DSP extension; the firmware in `targets/` turns it on) they use the dual 16-bit
//! multiply-accumulates:
//! `SMLAD` adds two products to a 32-bit accumulator in one instruction, `SMLALD` to a 64-bit
//! one, and `SXTB16` widens two of four packed int8 weights to int16 pairs, so the weights are
//! read as stored in the blob (CMSIS-NN's s8 kernels work the same way). Elsewhere a portable
//! loop computes the same sums. The two are bit-exact by construction: every sum is exact
//! integer arithmetic in the same accumulator width (int32 within a block of
//! [`ACC_BLOCK`](crate::layers::ACC_BLOCK) columns, where it cannot overflow, then int64), so
//! the order of the additions does not matter; the QEMU run checks it output by output.
//!
//! The inline assembly is this crate's only `unsafe` code, in two kinds:
//! - three one-instruction wrappers (`SMLAD`, `SMLALD`, `SXTB16`), each a pure function of its
//!   registers: no memory, no stack. `SMLAD` would set the sticky Q flag if its accumulation
//!   overflowed; the callers keep every int32 sum within one accumulator block, where it cannot,
//!   which is what its `preserves_flags` relies on;
//! - one hand-scheduled loop, `dot2_packed`, that reads memory: through the pointers of its two
//!   weight rows (`LDR`, 4 bytes a load, any alignment, which the M4 allows for `LDR`) and of the
//!   packed activations (`LDRD`, 8 bytes a load, which needs word alignment: they are a `[u32]`),
//!   post-incremented. Its pass count is the smallest of the three slices' lengths over what one
//!   pass reads (8 bytes of each row, 16 of the pairs), so every load is inside its slice; it
//!   writes only registers and the flags (declared: `readonly`, `nostack`, no
//!   `preserves_flags`). The host tests never compile this module; the test command runs it on
//!   the Cortex-M4 in QEMU twice: the kernel test (`targets/cortex-m4/src/bin/kernels.rs`)
//!   against the portable loops over random shapes, lengths, alignments and extreme values,
//!   and the firmware's whole-engine run output by output against the host.

/// `sum w[i] x[i]` over `min(w.len(), x.len())` elements, in int32 (the caller keeps the
/// length within one accumulator block).
#[inline]
pub fn dot_i8_i16_i32(w: &[u8], x: &[i16]) -> i32 {
    imp::dot_i8_i16_i32(w, x)
}

/// Most activations [`pack_into`] takes (the widest input of the presets: the `paper` fusion
/// gate's `2 d = 256`); longer inputs take the unpacked path.
pub const MAX_PACKED: usize = 256;

/// Words of room [`pack_into`] needs for `n` activations.
pub const fn packed_words(n: usize) -> usize {
    n / 2
}

/// An input vector prepared by [`pack_into`] (on the Cortex-M4 its activations regrouped
/// into the pairs the widened weights meet; elsewhere the slice itself).
pub use imp::Packed;

/// `x` prepared in `room` for [`dot_packed`] and [`dot2_packed`] against every row of a
/// matrix: `None` when `x` is longer than [`MAX_PACKED`] or the room smaller than
/// [`packed_words`] of its length.
#[inline]
pub fn pack_into<'p>(x: &'p [i16], room: &'p mut [u32]) -> Option<Packed<'p>> {
    if x.len() > MAX_PACKED || room.len() < packed_words(x.len()) {
        return None;
    }
    Some(imp::pack_into(x, room))
}

/// `sum w[i] x[i]` of a packed `x` and a row `w` at least as long as it (a matrix row against
/// its input: the engine's only use), in int32. A shorter `w` reads nothing out of bounds
/// and never panics, but its sum is unspecified.
#[inline]
pub fn dot_packed(w: &[u8], x: &Packed<'_>) -> i32 {
    imp::dot_packed(w, x)
}

/// [`dot_packed`] of two rows at once (each at least as long as `x`): every pass over the
/// input feeds both.
#[inline]
pub fn dot2_packed(w0: &[u8], w1: &[u8], x: &Packed<'_>) -> (i32, i32) {
    imp::dot2_packed(w0, w1, x)
}

/// `sum a[i] b[i]` of two int16 vectors in int64.
#[inline]
pub fn dot_i16_i16(a: &[i16], b: &[i16]) -> i64 {
    imp::dot_i16_i16(a, b)
}

#[cfg(all(feature = "dsp", not(target_arch = "arm")))]
compile_error!(
    "the `dsp` feature is for Arm targets with the DSP extension (thumbv7em, thumbv8m.main)"
);

/// The loops for any target: what the Cortex-M4 version must equal (the on-chip kernel test,
/// `targets/cortex-m4/src/bin/kernels.rs`, compares the two through the `testing` feature).
#[cfg_attr(feature = "dsp", allow(dead_code))]
pub mod portable {
    /// `sum w[i] x[i]` over the shorter length, int32 wrapping.
    pub fn dot_i8_i16_i32(w: &[u8], x: &[i16]) -> i32 {
        w.iter()
            .zip(x)
            .map(|(&a, &b)| i32::from(a as i8) * i32::from(b))
            .fold(0i32, i32::wrapping_add)
    }

    /// The input as it is.
    pub struct Packed<'x>(&'x [i16]);

    /// Nothing to prepare.
    pub fn pack_into<'p>(x: &'p [i16], _room: &'p mut [u32]) -> Packed<'p> {
        Packed(x)
    }

    /// [`dot_i8_i16_i32`] of the input.
    pub fn dot_packed(w: &[u8], x: &Packed<'_>) -> i32 {
        dot_i8_i16_i32(w, x.0)
    }

    /// [`dot_packed`] of two rows.
    pub fn dot2_packed(w0: &[u8], w1: &[u8], x: &Packed<'_>) -> (i32, i32) {
        (dot_i8_i16_i32(w0, x.0), dot_i8_i16_i32(w1, x.0))
    }

    /// `sum a[i] b[i]` over the shorter length, int64.
    pub fn dot_i16_i16(a: &[i16], b: &[i16]) -> i64 {
        a.iter()
            .zip(b)
            .map(|(&p, &q)| i64::from(p) * i64::from(q))
            .sum()
    }
}

#[cfg(not(feature = "dsp"))]
use portable as imp;

#[cfg(feature = "dsp")]
use m4 as imp;

/// The Cortex-M4 loops: four columns per step, two dual multiply-accumulates per row.
#[cfg(feature = "dsp")]
#[allow(unsafe_code)]
mod m4 {
    use core::arch::asm;

    /// `acc + lo(a) lo(b) + hi(a) hi(b)` over signed 16-bit halves (SMLAD).
    #[inline(always)]
    fn smlad(a: u32, b: u32, acc: i32) -> i32 {
        let out: i32;
        // SAFETY: one register-to-register instruction; no memory or stack. It sets the Q flag
        // only on an overflowing accumulation, which the callers' block size rules out.
        unsafe {
            asm!("smlad {0}, {1}, {2}, {3}", lateout(reg) out, in(reg) a, in(reg) b, in(reg) acc,
                 options(pure, nomem, nostack, preserves_flags));
        }
        out
    }

    /// `acc + lo(a) lo(b) + hi(a) hi(b)` into 64 bits (SMLALD).
    #[inline(always)]
    fn smlald(a: u32, b: u32, acc: i64) -> i64 {
        let (mut lo, mut hi) = (acc as u32, (acc >> 32) as u32);
        // SAFETY: as for SMLAD; the accumulator is the register pair it reads and writes.
        unsafe {
            asm!("smlald {0}, {1}, {2}, {3}", inout(reg) lo, inout(reg) hi, in(reg) a, in(reg) b,
                 options(pure, nomem, nostack, preserves_flags));
        }
        (i64::from(hi) << 32) | i64::from(lo)
    }

    /// Bytes 0 and 2 of `w`, sign-extended into the low and high halves (SXTB16).
    #[inline(always)]
    fn sxtb16(w: u32) -> u32 {
        let out: u32;
        // SAFETY: one register-to-register instruction.
        unsafe {
            asm!("sxtb16 {0}, {1}", lateout(reg) out, in(reg) w,
                 options(pure, nomem, nostack, preserves_flags));
        }
        out
    }

    /// Bytes 1 and 3 of `w`, sign-extended into the low and high halves (SXTB16, ROR #8).
    #[inline(always)]
    fn sxtb16_ror8(w: u32) -> u32 {
        let out: u32;
        // SAFETY: one register-to-register instruction.
        unsafe {
            asm!("sxtb16 {0}, {1}, ror #8", lateout(reg) out, in(reg) w,
                 options(pure, nomem, nostack, preserves_flags));
        }
        out
    }

    /// Four weight bytes as one word (zero if `b` is shorter: never, for the chunks below;
    /// written without indexing so that no panic path is left to link).
    #[inline(always)]
    fn word(b: &[u8]) -> u32 {
        <[u8; 4]>::try_from(b).map_or(0, u32::from_le_bytes)
    }

    /// Two activations as one word, the first in the low half.
    #[inline(always)]
    fn pair(x: &[i16]) -> u32 {
        match x {
            [a, b, ..] => u32::from(*a as u16) | (u32::from(*b as u16) << 16),
            _ => 0,
        }
    }

    /// Activations `x[0..4]` as the two pairs SXTB16's outputs meet: `(x0, x2)`, `(x1, x3)`.
    #[inline(always)]
    fn pairs_for_sxtb16(x: &[i16]) -> (u32, u32) {
        let (x01, x23) = (pair(x), pair(x.get(2..).unwrap_or(&[])));
        (
            (x01 & 0xFFFF) | (x23 << 16),
            (x01 >> 16) | (x23 & 0xFFFF_0000),
        )
    }

    pub fn dot_i8_i16_i32(w: &[u8], x: &[i16]) -> i32 {
        // Both cut to the shorter first: the chunk remainders below must meet.
        let n = w.len().min(x.len());
        let (w, x) = (w.get(..n).unwrap_or(&[]), x.get(..n).unwrap_or(&[]));
        let mut acc = 0i32;
        let mut ws = w.chunks_exact(4);
        let mut xs = x.chunks_exact(4);
        for (wq, xq) in (&mut ws).zip(&mut xs) {
            let (even, odd) = pairs_for_sxtb16(xq);
            let q = word(wq);
            acc = smlad(sxtb16(q), even, acc);
            acc = smlad(sxtb16_ror8(q), odd, acc);
        }
        for (&a, &b) in ws.remainder().iter().zip(xs.remainder()) {
            acc = acc.wrapping_add(i32::from(a as i8) * i32::from(b));
        }
        acc
    }

    /// The input's activations by fours as `(x0, x2), (x1, x3)` words (what `SXTB16` and
    /// `SXTB16 ROR #8` of four weights meet), and the last `len % 4` as they are.
    pub struct Packed<'x> {
        pairs: &'x [u32],
        tail: &'x [i16],
    }

    pub fn pack_into<'p>(x: &'p [i16], room: &'p mut [u32]) -> Packed<'p> {
        let quads = x.chunks_exact(4);
        let tail = quads.remainder();
        let words = 2 * (x.len() / 4);
        for (p, xq) in room.chunks_exact_mut(2).zip(quads) {
            let (even, odd) = pairs_for_sxtb16(xq);
            if let [e, o] = p {
                *e = even;
                *o = odd;
            }
        }
        let pairs = room.get(..words).unwrap_or(&[]);
        Packed { pairs, tail }
    }

    pub fn dot_packed(w: &[u8], x: &Packed<'_>) -> i32 {
        let pairs = x.pairs;
        let mut acc = 0i32;
        // Eight columns per iteration (four SMLADs), then one group of four, then the tail.
        let mut w8 = w.chunks_exact(8);
        let mut p4 = pairs.chunks_exact(4);
        for (wq, p) in (&mut w8).zip(&mut p4) {
            if let ([a, b, c, d, e, f, g, h], [even0, odd0, even1, odd1]) = (wq, p) {
                let q0 = u32::from_le_bytes([*a, *b, *c, *d]);
                let q1 = u32::from_le_bytes([*e, *f, *g, *h]);
                acc = smlad(sxtb16(q0), *even0, acc);
                acc = smlad(sxtb16_ror8(q0), *odd0, acc);
                acc = smlad(sxtb16(q1), *even1, acc);
                acc = smlad(sxtb16_ror8(q1), *odd1, acc);
            }
        }
        let done = 4 * (pairs.len() / 4);
        if let (Some(wq), [even, odd]) = (w.get(2 * done..2 * done + 4), p4.remainder()) {
            let q = word(wq);
            acc = smlad(sxtb16_ror8(q), *odd, smlad(sxtb16(q), *even, acc));
        }
        let rest = w.get(2 * pairs.len()..).unwrap_or(&[]);
        for (&a, &b) in rest.iter().zip(x.tail) {
            acc = acc.wrapping_add(i32::from(a as i8) * i32::from(b));
        }
        acc
    }

    /// Two rows against one packed input, eight columns per step in a hand-scheduled loop
    /// (the compiler's own spills registers at two rows): per step two `LDRD`s of activation
    /// pairs, four weight words, eight `SXTB16`s and eight `SMLAD`s for 16 multiply-accumulates.
    pub fn dot2_packed(w0: &[u8], w1: &[u8], x: &Packed<'_>) -> (i32, i32) {
        let pairs = x.pairs;
        let groups = (pairs.len() / 4).min(w0.len() / 8).min(w1.len() / 8);
        debug_assert!(4 * groups <= pairs.len() && 8 * groups <= w0.len().min(w1.len()));
        debug_assert!(
            pairs.as_ptr().align_offset(4) == 0,
            "LDRD needs word alignment"
        );
        let (mut a0, mut a1) = (0i32, 0i32);
        if groups > 0 {
            // SAFETY: the loop runs `groups` times and reads 8 bytes of each row and 16 bytes
            // of `pairs` per pass, so it reads `8 groups <= len` bytes of each row and
            // `16 groups <= 4 len` bytes of `pairs`, all inside the slices; weight words may
            // be unaligned (LDR allows that on the M4), the pairs are u32-aligned (LDRD needs
            // word alignment). Only registers and the flags are written.
            unsafe {
                asm!(
                    "2:",
                    "ldrd {e}, {o}, [{p}], #8",
                    "ldr {a}, [{w0}], #4",
                    "ldr {b}, [{w1}], #4",
                    "sxtb16 {t}, {a}",
                    "smlad {acc0}, {t}, {e}, {acc0}",
                    "sxtb16 {t}, {a}, ror #8",
                    "smlad {acc0}, {t}, {o}, {acc0}",
                    "sxtb16 {t}, {b}",
                    "smlad {acc1}, {t}, {e}, {acc1}",
                    "sxtb16 {t}, {b}, ror #8",
                    "smlad {acc1}, {t}, {o}, {acc1}",
                    "ldrd {e}, {o}, [{p}], #8",
                    "ldr {a}, [{w0}], #4",
                    "ldr {b}, [{w1}], #4",
                    "sxtb16 {t}, {a}",
                    "smlad {acc0}, {t}, {e}, {acc0}",
                    "sxtb16 {t}, {a}, ror #8",
                    "smlad {acc0}, {t}, {o}, {acc0}",
                    "sxtb16 {t}, {b}",
                    "smlad {acc1}, {t}, {e}, {acc1}",
                    "sxtb16 {t}, {b}, ror #8",
                    "smlad {acc1}, {t}, {o}, {acc1}",
                    "subs {n}, {n}, #1",
                    "bne 2b",
                    p = inout(reg) pairs.as_ptr() => _,
                    w0 = inout(reg) w0.as_ptr() => _,
                    w1 = inout(reg) w1.as_ptr() => _,
                    n = inout(reg) groups => _,
                    acc0 = inout(reg) a0,
                    acc1 = inout(reg) a1,
                    e = out(reg) _,
                    o = out(reg) _,
                    a = out(reg) _,
                    b = out(reg) _,
                    t = out(reg) _,
                    options(nostack, readonly),
                );
            }
        }
        let rest = Packed {
            pairs: pairs.get(4 * groups..).unwrap_or(&[]),
            tail: x.tail,
        };
        if rest.pairs.is_empty() && rest.tail.is_empty() {
            return (a0, a1);
        }
        let r0 = dot_packed(w0.get(8 * groups..).unwrap_or(&[]), &rest);
        let r1 = dot_packed(w1.get(8 * groups..).unwrap_or(&[]), &rest);
        (a0.wrapping_add(r0), a1.wrapping_add(r1))
    }

    pub fn dot_i16_i16(a: &[i16], b: &[i16]) -> i64 {
        let n = a.len().min(b.len());
        let (a, b) = (a.get(..n).unwrap_or(&[]), b.get(..n).unwrap_or(&[]));
        let mut acc = 0i64;
        let mut pa = a.chunks_exact(2);
        let mut pb = b.chunks_exact(2);
        for (x, y) in (&mut pa).zip(&mut pb) {
            acc = smlald(pair(x), pair(y), acc);
        }
        for (&x, &y) in pa.remainder().iter().zip(pb.remainder()) {
            acc += i64::from(x) * i64::from(y);
        }
        acc
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;

    /// The naive sums every version must give.
    fn reference(w: &[u8], x: &[i16]) -> i32 {
        let mut acc = 0i64;
        for (&a, &b) in w.iter().zip(x) {
            acc += i64::from(a as i8) * i64::from(b);
        }
        acc as i32
    }

    #[test]
    fn every_length_and_extreme_value_gives_the_exact_sum() {
        // Extremes of both types and every length up to a few quads, odd tails included.
        let w: [u8; 19] = [
            0x80, 0x7f, 0x01, 0xff, 0x00, 0x80, 0x80, 0x7f, 0x12, 0xee, 0x40, 0xc0, 0x7f, 0x7f,
            0x81, 0x02, 0xfe, 0x33, 0xcc,
        ];
        let x: [i16; 19] = [
            i16::MIN,
            i16::MAX,
            -1,
            1,
            12345,
            -12345,
            i16::MIN,
            i16::MIN,
            7,
            -300,
            32000,
            -32000,
            i16::MAX,
            i16::MAX,
            0,
            5,
            -5,
            999,
            -999,
        ];
        let mut room = [0u32; packed_words(MAX_PACKED)];
        assert!(pack_into(&[0; MAX_PACKED + 1], &mut room).is_none());
        assert!(pack_into(&[0; 8], &mut room[..3]).is_none());
        for n in 0..=19 {
            assert_eq!(
                dot_i8_i16_i32(&w[..n], &x[..n]),
                reference(&w[..n], &x[..n])
            );
            let mut room = [0u32; packed_words(MAX_PACKED)];
            let packed = pack_into(&x[..n], &mut room).unwrap();
            assert_eq!(dot_packed(&w[..n], &packed), reference(&w[..n], &x[..n]));
            let other: std::vec::Vec<u8> = w[..n].iter().map(|b| b.wrapping_mul(3)).collect();
            assert_eq!(
                dot2_packed(&w[..n], &other, &packed),
                (reference(&w[..n], &x[..n]), reference(&other, &x[..n]))
            );
            let a: std::vec::Vec<i16> = w[..n].iter().map(|&b| i16::from(b as i8) * 200).collect();
            let want: i64 = a
                .iter()
                .zip(&x)
                .map(|(&p, &q)| i64::from(p) * i64::from(q))
                .sum();
            assert_eq!(dot_i16_i16(&a, &x[..n]), want);
        }
    }
}
