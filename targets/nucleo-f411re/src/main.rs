//! The firmware core on a real Cortex-M4F board, an ST NUCLEO-F411RE (STM32F411RE, 100 MHz,
//! 512 KiB flash, 128 KiB SRAM): the blob and a recorded input stream are embedded in flash,
//! every sample goes through `Engine::push` (reference points through `Engine::reference`),
//! and each result is logged over defmt/RTT with the core cycles it took, counted by the DWT
//! cycle counter around the call. At the end: the median and largest cycle counts.
//!
//! `cargo run --release` flashes it and prints the log (probe-rs; see the README). Without a
//! board it still builds and links (the test command checks that), so the cycle figures stay
//! QEMU instruction counts until someone runs it. The core runs from the reset clock (16 MHz
//! HSI, flash with zero wait states at that speed): cycle counts then have no wait states;
//! at 100 MHz the flash needs three, which the ART accelerator's cache and prefetch mostly
//! hide.
#![no_std]
#![no_main]

use core::ptr;

use cortex_m::peripheral::DWT;
use cortex_m_rt::entry;
use defmt_rtt as _;
use firmware_core::EdgeEngine;
use firmware_core::recording::{Entry, Recording};
use panic_probe as _;

static BLOB: &[u8] = include_bytes!(env!("FIRMWARE_BLOB_PATH"));
static INPUT: &[u8] = include_bytes!(env!("FIRMWARE_INPUT_PATH"));

/// Most input channels the recording may have.
const MAX_CHANNELS: usize = 8;
/// Cycle counts kept for the median.
const KEPT: usize = 512;

/// The engine, in static RAM from the start (a constant initialiser: no stack temporary).
static mut ENGINE: EdgeEngine<'static> = EdgeEngine::EMPTY;

#[entry]
fn main() -> ! {
    let Some(mut cp) = cortex_m::Peripherals::take() else {
        defmt::panic!("peripherals taken twice")
    };
    cp.DCB.enable_trace();
    cp.DWT.enable_cycle_counter();
    // SAFETY: `main` runs once and no interrupt handler touches the engine.
    let engine = unsafe { &mut *ptr::addr_of_mut!(ENGINE) };
    if let Err(e) = engine.reload(BLOB) {
        defmt::panic!("blob refused: {}", e);
    }
    let Ok(stream) = Recording::parse(INPUT, MAX_CHANNELS) else {
        defmt::panic!("input stream refused")
    };
    defmt::info!(
        "{} bytes of blob, {} samples of {} channels",
        BLOB.len(),
        stream.samples(),
        stream.channels()
    );
    let mut cycles = [0u32; KEPT];
    let mut kept = 0usize;
    let mut x = [0.0f32; MAX_CHANNELS];
    for i in 0..stream.samples() {
        let Some(entry) = stream.entry(i, &mut x) else {
            defmt::panic!("sample {} unreadable", i)
        };
        match entry {
            Entry::Reading { time_ms } => {
                let values = x.get(..stream.channels()).unwrap_or(&x);
                let before = DWT::cycle_count();
                let r = engine.push(time_ms, values);
                let spent = DWT::cycle_count().wrapping_sub(before);
                match r {
                    Ok(o) => defmt::info!(
                        "o {} {} {} {} {} cycles {}",
                        i,
                        o.value_q16,
                        o.delta_q16,
                        o.confidence.code(),
                        o.alarms.0,
                        spent
                    ),
                    Err(e) => defmt::info!("e {} {} cycles {}", i, e.code(), spent),
                }
                if let Some(c) = cycles.get_mut(kept) {
                    *c = spent;
                    kept += 1;
                }
            }
            Entry::Reference { time_ms, value } => match engine.reference(time_ms, value) {
                Ok(c) => defmt::info!("r {} {} {}", i, c.gain_q16, c.offset_q16),
                Err(e) => defmt::info!("f {} {}", i, e.code()),
            },
        }
    }
    let measured = cycles.get_mut(..kept).unwrap_or(&mut []);
    measured.sort_unstable();
    defmt::info!(
        "cycles per push: median {}, max {} over {} pushes",
        measured.get(kept / 2).copied().unwrap_or(0),
        measured.last().copied().unwrap_or(0),
        kept
    );
    loop {
        cortex_m::asm::bkpt();
    }
}
