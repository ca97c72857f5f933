//! The engine's dot-product kernels tested on the Cortex-M4 itself: the inline-assembly
//! versions (`SMLAD`, `SMLALD`, `SXTB16`, the hand-scheduled two-row loop) against the portable
//! loops, over seeded random lengths (0 to past `MAX_PACKED`), weight rows at every byte
//! alignment, rows longer than their input, and extreme values. The host never compiles the
//! assembly, so this is where a wrong kernel is caught kernel by kernel (the firmware's
//! whole-engine run catches it only as a changed output somewhere).
//!
//! Built with the `kernel-test` feature and run in QEMU by `cargo xtask test`. Lines:
//! `kernels <cases> cases, <macs> multiply-accumulates ok` and exit status 0, or `mismatch
//! <kernel> len <n> offset <o> ...` and a non-zero status. The same harness also runs on a
//! deliberately broken `dot_packed` (a row's last weight dropped on some lengths) and must
//! catch it;
//! otherwise the test fails too.
#![no_std]
#![no_main]

use cortex_m_rt::entry;
use cortex_m_semihosting::hprintln;
/// Exiting QEMU with a status (the firmware's own).
#[path = "../semihost.rs"]
mod semihost;
use semihost::exit;

use firmware_core::testing::kernels::{
    self, MAX_PACKED, Packed, pack_into, packed_words, portable,
};

/// Seeded xorshift32: the same cases on every run.
struct Rng(u32);

impl Rng {
    fn next(&mut self) -> u32 {
        let mut x = self.0;
        x ^= x << 13;
        x ^= x >> 17;
        x ^= x << 5;
        self.0 = x;
        x
    }

    fn below(&mut self, n: u32) -> u32 {
        self.next() % n.max(1)
    }

    /// A byte, extreme (0x80, 0x7f, 0xff, 0) a quarter of the time.
    fn byte(&mut self) -> u8 {
        match self.below(8) {
            0 => 0x80,
            1 => 0x7f,
            _ => self.next() as u8,
        }
    }

    /// An activation, extreme (i16::MIN, i16::MAX) a quarter of the time.
    fn act(&mut self) -> i16 {
        match self.below(8) {
            0 => i16::MIN,
            1 => i16::MAX,
            _ => self.next() as i16,
        }
    }
}

/// Two rows against one packed input.
type Dot2 = fn(&[u8], &[u8], &Packed<'_>) -> (i32, i32);

/// The kernels under test, as function pointers, so the harness can run a broken one too.
struct Kernels {
    dot: fn(&[u8], &[i16]) -> i32,
    packed: fn(&[u8], &Packed<'_>) -> i32,
    packed2: Dot2,
    dot16: fn(&[i16], &[i16]) -> i64,
}

const SHIPPED: Kernels = Kernels {
    dot: kernels::dot_i8_i16_i32,
    packed: kernels::dot_packed,
    packed2: kernels::dot2_packed,
    dot16: kernels::dot_i16_i16,
};

/// `dot_packed` with the row's last weight dropped whenever its length is 5 mod 8: the kind of
/// tail bug a kernel rewrite makes.
fn broken_packed(w: &[u8], x: &Packed<'_>) -> i32 {
    match w.len() % 8 {
        5 => kernels::dot_packed(&w[..w.len() - 1], x),
        _ => kernels::dot_packed(w, x),
    }
}

const BROKEN: Kernels = Kernels {
    packed: broken_packed,
    ..SHIPPED
};

/// One failed case.
struct Mismatch {
    kernel: &'static str,
    len: usize,
    offset: usize,
}

/// Cases per run.
const CASES: u32 = 1500;
/// Longest vector tried: past `MAX_PACKED`, where the engine takes the unpacked path.
const LONGEST: usize = MAX_PACKED + 9;

/// Runs every kernel of `k` on `CASES` seeded random cases against the portable loops;
/// returns the multiply-accumulates checked or the first mismatch.
fn check(k: &Kernels, seed: u32) -> Result<u64, Mismatch> {
    let mut rng = Rng(seed);
    let mut store = [0u8; LONGEST + 8 + 3];
    let mut store1 = [0u8; LONGEST + 8 + 3];
    let mut x = [0i16; LONGEST];
    let mut room = [0u32; packed_words(MAX_PACKED)];
    let mut macs = 0u64;
    for case in 0..CASES {
        // Every length up to 40 in turn, then random ones up to LONGEST.
        let n = if case < 41 {
            case as usize
        } else {
            rng.below(LONGEST as u32 + 1) as usize
        };
        // Rows at every byte offset (LDR reads unaligned words) and, every third case, longer
        // than the input (the row runs past the input's end, as `min` says).
        let offset = rng.below(4) as usize;
        let extra = if case % 3 == 0 {
            rng.below(9) as usize
        } else {
            0
        };
        for b in store.iter_mut().chain(store1.iter_mut()) {
            *b = rng.byte();
        }
        for v in x.iter_mut() {
            *v = rng.act();
        }
        let w0 = &store[offset..offset + n + extra];
        let w1 = &store1[3 - offset..3 - offset + n + extra];
        let x = &x[..n];
        let fail = |kernel| Mismatch {
            kernel,
            len: n,
            offset,
        };
        if (k.dot)(w0, x) != portable::dot_i8_i16_i32(w0, x) {
            return Err(fail("dot_i8_i16_i32"));
        }
        // Unequal lengths the other way (the input longer) for the unpacked kernel.
        let short = &w0[..n.saturating_sub(extra)];
        if (k.dot)(short, x) != portable::dot_i8_i16_i32(short, x) {
            return Err(fail("dot_i8_i16_i32 (short row)"));
        }
        let a: &[i16] = x;
        let b = &x[n / 3..];
        if (k.dot16)(a, b) != portable::dot_i16_i16(a, b) {
            return Err(fail("dot_i16_i16"));
        }
        if let Some(packed) = pack_into(x, &mut room) {
            let want0 = portable::dot_i8_i16_i32(w0, x);
            let want1 = portable::dot_i8_i16_i32(w1, x);
            if (k.packed)(w0, &packed) != want0 {
                return Err(fail("dot_packed"));
            }
            if (k.packed2)(w0, w1, &packed) != (want0, want1) {
                return Err(fail("dot2_packed"));
            }
        } else if n <= MAX_PACKED {
            return Err(fail("pack_into refused a short input"));
        }
        macs += 5 * n as u64;
    }
    Ok(macs)
}

#[entry]
fn main() -> ! {
    let ok = match check(&SHIPPED, 0x9E37_79B9) {
        Ok(macs) => {
            hprintln!("kernels {} cases, {} multiply-accumulates ok", CASES, macs);
            true
        }
        Err(m) => {
            hprintln!("mismatch {} len {} offset {}", m.kernel, m.len, m.offset);
            false
        }
    };
    // The harness must catch a broken kernel, or a pass above means nothing.
    let caught = match check(&BROKEN, 0x9E37_79B9) {
        Ok(_) => {
            hprintln!("the deliberately broken dot_packed was not caught");
            false
        }
        Err(m) => {
            hprintln!("broken dot_packed caught: len {}", m.len);
            m.kernel == "dot_packed"
        }
    };
    exit(ok && caught)
}

#[panic_handler]
fn panic(_: &core::panic::PanicInfo) -> ! {
    hprintln!("panic");
    exit(false)
}
