//! The firmware core on a Cortex-M4: a blob from `calib export` and an input stream recorded
//! (`firmware_core::recording`, written by `calib record`)
//! from a simulated target's test part are embedded in flash; every sample goes through
//! `Engine::push`, and every output is written over semihosting, one line each, for the host
//! to compare with its own engine bit for bit.
//!
//! Lines: `o <i> <value_q16> <delta_q16> <confidence> <alarms> <lower_q16> <upper_q16>
//! <ticks>` for an output (`firmware_core::recording::OutputLine`),
//! `e <i> <fault> <ticks>` for a refused reading, then `stack <peak bytes while loading>
//! <peak bytes while streaming>` and `done <n>`.
//! `ticks` are SysTick ticks of the core clock spent in `push`; under QEMU's `-icount shift=0`
//! one tick is 40 instructions (25 MHz SysTick, one instruction per virtual nanosecond).
//! The process exits with status 0 after the last sample, non-zero when the blob or the input
//! stream is refused.
#![no_std]
#![no_main]

use core::ptr;

use cortex_m::peripheral::SYST;
use cortex_m::peripheral::syst::SystClkSource;
use cortex_m_rt::entry;
use cortex_m_semihosting::hprintln;
use firmware_core::recording::{Entry, OutputLine, Recording, ReferenceLine};
use firmware_core::{InputError, Output};
use semihost::exit;

/// Exiting QEMU with a status.
mod semihost;

/// Capacities sized for the `edge` preset (and smaller models).
#[cfg(not(feature = "paper"))]
type Engine = firmware_core::EdgeEngine<'static>;
#[cfg(feature = "paper")]
type Engine = firmware_core::PaperEngine<'static>;

static BLOB: &[u8] = include_bytes!(env!("FIRMWARE_BLOB"));
static INPUT: &[u8] = include_bytes!(env!("FIRMWARE_INPUT"));

/// Most input channels the recorded stream may have.
const MAX_CHANNELS: usize = 8;
/// Stack paint pattern.
const PAINT: u32 = 0xA5A5_A5A5;

unsafe extern "C" {
    /// End of static RAM (start of the unused region below the stack), from cortex-m-rt.
    static __sheap: u32;
    /// Top of the stack, from cortex-m-rt.
    static _stack_start: u32;
}

/// Fills the unused RAM between static data and the current stack with [`PAINT`].
fn paint_stack() {
    let bottom = ptr::addr_of!(__sheap) as usize;
    let sp = cortex_m::register::msp::read() as usize;
    let mut a = (bottom + 3) & !3;
    while a + 256 < sp {
        // SAFETY: the region between the end of static data and 256 bytes below the current
        // stack pointer is unused RAM (no heap in this firmware).
        unsafe { ptr::write_volatile(a as *mut u32, PAINT) };
        a += 4;
    }
}

/// Bytes of stack ever used: from the top down to the lowest overwritten paint word.
fn stack_peak() -> usize {
    let bottom = (ptr::addr_of!(__sheap) as usize + 3) & !3;
    let top = ptr::addr_of!(_stack_start) as usize;
    let mut a = bottom;
    // SAFETY: reads within RAM between static data and the stack top.
    while a < top && unsafe { ptr::read_volatile(a as *const u32) } == PAINT {
        a += 4;
    }
    top - a
}

fn ticks_between(before: u32, after: u32) -> u32 {
    before.wrapping_sub(after) & 0x00FF_FFFF
}

/// The engine, in static RAM from the start (a constant initialiser: no stack temporary).
static mut ENGINE: Engine = Engine::EMPTY;

/// Loads the blob into the engine in place.
#[inline(never)]
fn start() -> &'static mut Engine {
    // SAFETY: called once, from `main`, before anything else touches ENGINE; no interrupt
    // handler uses it.
    let engine = unsafe { &mut *ptr::addr_of_mut!(ENGINE) };
    if engine.reload(BLOB).is_err() {
        hprintln!("blob refused");
        exit(false)
    }
    engine
}

/// Streams every recorded sample through the engine, printing each output.
#[inline(never)]
fn run(engine: &mut Engine, stream: &Recording, overhead: u32) {
    let mut x = [0.0f32; MAX_CHANNELS];
    for i in 0..stream.samples() {
        let Some(entry) = stream.entry(i, &mut x) else {
            exit(false)
        };
        let before = SYST::get_current();
        match entry {
            Entry::Reading { time_ms } => {
                let r: Result<Output, InputError> =
                    engine.push(time_ms, x.get(..stream.channels()).unwrap_or(&x));
                let after = SYST::get_current();
                let ticks = ticks_between(before, after).saturating_sub(overhead);
                hprintln!("{} {}", OutputLine(i, &r), ticks);
            }
            Entry::Reference { time_ms, value } => {
                let r = engine.reference(time_ms, value);
                let after = SYST::get_current();
                let ticks = ticks_between(before, after).saturating_sub(overhead);
                hprintln!("{} {}", ReferenceLine(i, &r), ticks);
            }
        }
    }
}

#[entry]
fn main() -> ! {
    paint_stack();
    let Some(mut cp) = cortex_m::Peripherals::take() else {
        exit(false)
    };
    cp.SYST.set_clock_source(SystClkSource::Core);
    cp.SYST.set_reload(0x00FF_FFFF);
    cp.SYST.clear_current();
    cp.SYST.enable_counter();

    let Ok(stream) = Recording::parse(INPUT, MAX_CHANNELS) else {
        hprintln!("input stream refused");
        exit(false)
    };
    let engine = start();
    // Loading and streaming have their stack peaks measured apart.
    let load_stack = stack_peak();
    paint_stack();
    // The cost of reading the counter twice, subtracted from every measurement.
    let a = SYST::get_current();
    let b = SYST::get_current();
    let overhead = ticks_between(a, b);
    hprintln!("overhead {}", overhead);
    run(engine, &stream, overhead);
    hprintln!("stack {} {}", load_stack, stack_peak());
    hprintln!("done {}", stream.samples());
    exit(true)
}

/// Debug builds report a panic; release builds cannot have one (below).
#[cfg(debug_assertions)]
#[panic_handler]
fn panic(_: &core::panic::PanicInfo) -> ! {
    hprintln!("panic");
    exit(false)
}

/// Release builds: the handler calls a function that does not exist, so a release binary
/// links only if the optimiser removed every path to a panic (the panic-never technique).
#[cfg(not(debug_assertions))]
#[panic_handler]
fn panic(_: &core::panic::PanicInfo) -> ! {
    unsafe extern "C" {
        /// Never defined: linking fails if the optimiser kept any path to a panic.
        fn a_panic_path_is_reachable() -> !;
    }
    // SAFETY: never executed; the symbol does not exist, so a binary that could reach this
    // does not link.
    unsafe { a_panic_path_is_reachable() }
}
