//! The streaming engine behind a C interface, for controller firmware written in C (vendor
//! HALs, an RTOS, Zephyr): a static library and its header `include/calib.h` (generated from
//! this file by `cargo xtask c-header`; the test command checks it is current).
//!
//! No allocation: the caller gives the engine's memory (a state buffer of
//! `CALIB_EDGE_STATE_BYTES` or `CALIB_PAPER_STATE_BYTES`, aligned to `CALIB_STATE_ALIGN`) and
//! the blob (which must stay in place, unchanged, while the engine is used: the engine reads
//! its weights where they are, in flash or RAM). Every function returns a status: `CALIB_OK`
//! or a negative code; a refused blob, reading or reference point adds the Rust error's
//! code to a base (`CALIB_ERR_BLOB - code`, see `firmware_core::blob::BlobError::code` and
//! its siblings), so the cause survives the boundary.
//!
//! Not thread-safe: one engine per state buffer, used from one context at a time.
#![no_std]

use core::mem::{align_of, size_of};
use core::ptr;

use firmware_core::Recalibration;
use firmware_core::{EdgeEngine, Output, PaperEngine};

/// Success.
pub const CALIB_OK: i32 = 0;
/// A null pointer, an unknown preset, or a channel count the engine cannot take.
pub const CALIB_ERR_ARGUMENT: i32 = -1;
/// The state buffer is smaller than the preset's `CALIB_*_STATE_BYTES`.
pub const CALIB_ERR_STATE_TOO_SMALL: i32 = -2;
/// The state buffer is not aligned to `CALIB_STATE_ALIGN`.
pub const CALIB_ERR_STATE_MISALIGNED: i32 = -3;
/// The state buffer was not set up by `calib_init`.
pub const CALIB_ERR_NOT_INITIALIZED: i32 = -4;
/// The library was built without this preset's engine (cargo features `edge`, `paper`: each
/// engine's empty image costs its state size in flash, so a build carries only those asked
/// for).
pub const CALIB_ERR_PRESET_NOT_BUILT: i32 = -5;
/// The blob was refused: `CALIB_ERR_BLOB - k` for `BlobError` code `k` (0 truncated, 1
/// trailing bytes, 2 bad magic, 3 unsupported version, 4 header corrupted, 5 payload
/// corrupted, 6 over capacity, 7 inconsistent, 8 implausible, 10 undecodable). The state is
/// left empty.
pub const CALIB_ERR_BLOB: i32 = -100;
/// The reading was refused: `CALIB_ERR_INPUT - k` for `InputError` code `k` (0 wrong channel
/// count, 1 not finite, 2 out of range, 3 time not increasing, 4 gap: the engine restarted,
/// push again, 5 no model, 6 clock backwards: the engine restarted, push again).
pub const CALIB_ERR_INPUT: i32 = -200;
/// The reference point was refused: `CALIB_ERR_REFERENCE - k` (0 no output at that time, 1
/// not finite).
pub const CALIB_ERR_REFERENCE: i32 = -300;

/// The `edge` preset's engine (and `tiny`'s): 8 channels, d = 32.
pub const CALIB_PRESET_EDGE: u32 = 1;
/// The `paper` preset's engine: 8 channels, d = 128.
pub const CALIB_PRESET_PAPER: u32 = 2;

/// Alignment the state buffer needs, bytes.
pub const CALIB_STATE_ALIGN: usize = 8;
/// Bytes of state an `edge` engine needs on a 32-bit target (checked at compile time: exact
/// there, so that a buffer one word short is refused).
pub const CALIB_EDGE_STATE_BYTES: usize = 29_632;
/// Bytes of state a `paper` engine needs on a 32-bit target (checked at compile time: exact
/// there).
pub const CALIB_PAPER_STATE_BYTES: usize = 105_472;

/// Most input channels a reading may have (`firmware_core::capacity::CHANNELS`).
pub const CALIB_MAX_CHANNELS: usize = 8;

/// Confidence: not enough history since a start or a gap.
pub const CALIB_CONFIDENCE_WARMING_UP: u8 = 0;
/// Confidence: no alarm.
pub const CALIB_CONFIDENCE_OK: u8 = 1;
/// Confidence: an alarm is raised, or the reading was bridged.
pub const CALIB_CONFIDENCE_DEGRADED: u8 = 2;
/// Confidence: the calibration can no longer be trusted.
pub const CALIB_CONFIDENCE_UNTRUSTED: u8 = 3;

/// Alarm bit: the drift state does not relax as the device's physics says.
pub const CALIB_ALARM_RELAXATION: u8 = 1;
/// Alarm bit: the output no longer rises with the principal reading.
pub const CALIB_ALARM_MONOTONICITY: u8 = 2;
/// Alarm bit: the operating point is far from every training stratum.
pub const CALIB_ALARM_OUT_OF_DISTRIBUTION: u8 = 4;
/// Alarm bit: the principal reading jumped (latched until `calib_acknowledge`).
pub const CALIB_ALARM_STEP: u8 = 8;
/// Alarm bit: the principal reading has not changed for the blob's stuck length (a frozen
/// transmitter; cleared by the next change).
pub const CALIB_ALARM_STUCK: u8 = 16;
/// Alarm bit: the principal reading no longer follows the process the other channels show (a
/// sensing element come loose; latched until `calib_acknowledge`).
pub const CALIB_ALARM_DECOUPLED: u8 = 32;

/// What one accepted reading yields.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct CalibOutput {
    /// Calibrated value, Q16.16 engineering units (divide by 65536.0).
    pub value_q16: i32,
    /// Lower bound of its prediction interval (nominal coverage from the blob, adapted by
    /// reference points), Q16.16 engineering units.
    pub lower_q16: i32,
    /// Upper bound, Q16.16 engineering units.
    pub upper_q16: i32,
    /// Drift state, Q16.16 normalised units.
    pub delta_q16: i32,
    /// `CALIB_CONFIDENCE_*`.
    pub confidence: u8,
    /// `CALIB_ALARM_*` bits raised.
    pub alarms: u8,
    /// 1: an alarm is raised, take a reference measurement.
    pub request_reference: u8,
    /// 0: the reading was used; `1 + k`: it was refused for `InputError` code `k` and bridged
    /// (the last accepted reading held in its place).
    pub bridged: u8,
}

/// The correction fitted on reference points: `gain * value + offset`, and the factor on the
/// interval's width that they adapt.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct CalibCorrection {
    /// Gain, Q16.16.
    pub gain_q16: i32,
    /// Offset, Q16.16 engineering units.
    pub offset_q16: i32,
    /// Factor on the blob's interval half-width, Q16.16 (65536 until a reference point).
    pub width_q16: i32,
}

/// The first word of a set-up state buffer: which engine follows.
#[cfg(feature = "edge")]
const TAG_EDGE: u32 = u32::from_le_bytes(*b"EDGE");
#[cfg(feature = "paper")]
const TAG_PAPER: u32 = u32::from_le_bytes(*b"PAPR");

/// A state buffer's layout: the tag, then the engine.
#[repr(C, align(8))]
struct Slot<E> {
    tag: u32,
    engine: E,
}

const _: () = {
    assert!(CALIB_MAX_CHANNELS == firmware_core::capacity::CHANNELS);
    // The library is built for 32-bit targets only (its `.cargo/config.toml` and `cargo
    // xtask c-lib`), where these sizes are exact.
    assert!(size_of::<Slot<EdgeEngine<'static>>>() == CALIB_EDGE_STATE_BYTES);
    assert!(size_of::<Slot<PaperEngine<'static>>>() == CALIB_PAPER_STATE_BYTES);
    assert!(align_of::<Slot<EdgeEngine<'static>>>() <= CALIB_STATE_ALIGN);
    assert!(align_of::<Slot<PaperEngine<'static>>>() <= CALIB_STATE_ALIGN);
};

/// Bytes of state the preset's engine needs on this target (at most its
/// `CALIB_*_STATE_BYTES`), or 0 for an unknown preset or one this build does not carry.
#[unsafe(no_mangle)]
pub extern "C" fn calib_state_bytes(preset: u32) -> usize {
    match preset {
        #[cfg(feature = "edge")]
        CALIB_PRESET_EDGE => size_of::<Slot<EdgeEngine<'static>>>(),
        #[cfg(feature = "paper")]
        CALIB_PRESET_PAPER => size_of::<Slot<PaperEngine<'static>>>(),
        _ => 0,
    }
}

/// What the functions below do with either engine.
trait Api {
    fn push_reading(&mut self, time_ms: u64, values: &[f32], out: &mut CalibOutput) -> i32;
    fn reference_point(&mut self, time_ms: u64, value: f32, out: &mut CalibCorrection) -> i32;
    fn acknowledge_latched(&mut self);
    fn announce_maintenance(&mut self);
    fn correction(&self) -> CalibCorrection;
    fn set_correction(&mut self, c: Recalibration);
}

fn from_output(o: &Output) -> CalibOutput {
    CalibOutput {
        value_q16: o.value_q16,
        lower_q16: o.lower_q16,
        upper_q16: o.upper_q16,
        delta_q16: o.delta_q16,
        confidence: o.confidence.code(),
        alarms: o.alarms.0,
        request_reference: u8::from(o.request_reference),
        bridged: o.bridged.map_or(0, |e| 1 + e.code()),
    }
}

fn from_recalibration(r: Recalibration) -> CalibCorrection {
    CalibCorrection {
        gain_q16: r.gain_q16,
        offset_q16: r.offset_q16,
        width_q16: r.width_q16,
    }
}

/// The engine's correction of `c`, None when its gain or width factor is out of bounds.
fn to_recalibration(c: &CalibCorrection) -> Option<Recalibration> {
    let r = Recalibration {
        gain_q16: c.gain_q16,
        offset_q16: c.offset_q16,
        width_q16: c.width_q16,
    };
    r.is_valid().then_some(r)
}

impl<
    const C: usize,
    const D: usize,
    const CW: usize,
    const K: usize,
    const B: usize,
    const S: usize,
> Api for firmware_core::Engine<'static, C, D, CW, K, B, S>
{
    fn push_reading(&mut self, time_ms: u64, values: &[f32], out: &mut CalibOutput) -> i32 {
        match self.push(time_ms, values) {
            Ok(o) => {
                *out = from_output(&o);
                CALIB_OK
            }
            Err(e) => CALIB_ERR_INPUT - i32::from(e.code()),
        }
    }

    fn reference_point(&mut self, time_ms: u64, value: f32, out: &mut CalibCorrection) -> i32 {
        match self.reference(time_ms, value) {
            Ok(r) => {
                *out = from_recalibration(r);
                CALIB_OK
            }
            Err(e) => CALIB_ERR_REFERENCE - i32::from(e.code()),
        }
    }

    fn acknowledge_latched(&mut self) {
        self.acknowledge();
    }

    fn announce_maintenance(&mut self) {
        self.maintenance();
    }

    fn correction(&self) -> CalibCorrection {
        from_recalibration(self.recalibration())
    }

    fn set_correction(&mut self, c: Recalibration) {
        self.set_recalibration(c);
    }
}

/// The engine in a set-up state buffer, or the status that says why there is none.
///
/// # Safety
/// `state` is null or points to a buffer the caller set up with [`calib_init`] and does not
/// use elsewhere while the returned reference lives.
unsafe fn engine<'s>(state: *mut u8) -> Result<&'s mut dyn Api, i32> {
    if state.is_null() {
        return Err(CALIB_ERR_ARGUMENT);
    }
    if !(state as usize).is_multiple_of(CALIB_STATE_ALIGN) {
        return Err(CALIB_ERR_STATE_MISALIGNED);
    }
    // SAFETY: aligned and non-null; a buffer holds at least the tag word (calib_init checked
    // its length), and the tag says which engine calib_init wrote after it.
    unsafe {
        match ptr::read(state.cast::<u32>()) {
            #[cfg(feature = "edge")]
            TAG_EDGE => Ok(&mut (*state.cast::<Slot<EdgeEngine<'static>>>()).engine),
            #[cfg(feature = "paper")]
            TAG_PAPER => Ok(&mut (*state.cast::<Slot<PaperEngine<'static>>>()).engine),
            _ => Err(CALIB_ERR_NOT_INITIALIZED),
        }
    }
}

/// `f` of the engine in `state`, or the status that says why there is none.
///
/// # Safety
/// As for [`engine`].
unsafe fn with_engine(state: *mut u8, f: impl FnOnce(&mut dyn Api) -> i32) -> i32 {
    // SAFETY: the caller's promise.
    match unsafe { engine(state) } {
        Ok(e) => f(e),
        Err(status) => status,
    }
}

/// Writes an empty engine of type `E` (tag `tag`) into `state` and loads `blob` into it.
///
/// # Safety
/// `state` is aligned and valid for writes of `Slot<E>`; `blob` lives while the engine does.
unsafe fn init_slot<
    const C: usize,
    const D: usize,
    const CW: usize,
    const K: usize,
    const B: usize,
    const S: usize,
>(
    state: *mut u8,
    tag: u32,
    blob: &'static [u8],
) -> i32 {
    type E<
        const C: usize,
        const D: usize,
        const CW: usize,
        const K: usize,
        const B: usize,
        const S: usize,
    > = firmware_core::Engine<'static, C, D, CW, K, B, S>;
    let slot = state.cast::<Slot<E<C, D, CW, K, B, S>>>();
    // SAFETY: the caller checked size and alignment. The tag is written last, so a refused
    // blob leaves a buffer that every other function refuses as not set up.
    unsafe {
        ptr::write(state.cast::<u32>(), 0);
        ptr::addr_of_mut!((*slot).engine).write(E::<C, D, CW, K, B, S>::EMPTY);
        if let Err(e) = (*slot).engine.reload(blob) {
            return CALIB_ERR_BLOB - i32::from(e.code());
        }
        ptr::write(state.cast::<u32>(), tag);
    }
    CALIB_OK
}

/// Sets up an engine of `preset` in `state` (`state_len` bytes) and loads the blob
/// (`blob_len` bytes at `blob`) into it. The blob is read in place from then on: it must stay
/// where it is, unchanged, while the engine is used. On a refused blob the state is left not
/// set up (every other call returns `CALIB_ERR_NOT_INITIALIZED`).
///
/// # Safety
/// `state` points to `state_len` writable bytes and `blob` to `blob_len` readable bytes that
/// outlive every later use of `state`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn calib_init(
    state: *mut u8,
    state_len: usize,
    preset: u32,
    blob: *const u8,
    blob_len: usize,
) -> i32 {
    if state.is_null() || blob.is_null() {
        return CALIB_ERR_ARGUMENT;
    }
    if !(state as usize).is_multiple_of(CALIB_STATE_ALIGN) {
        return CALIB_ERR_STATE_MISALIGNED;
    }
    if !matches!(preset, CALIB_PRESET_EDGE | CALIB_PRESET_PAPER) {
        return CALIB_ERR_ARGUMENT;
    }
    let needed = calib_state_bytes(preset);
    if needed == 0 {
        return CALIB_ERR_PRESET_NOT_BUILT;
    }
    if state_len < needed {
        return CALIB_ERR_STATE_TOO_SMALL;
    }
    // SAFETY: the caller promises `blob_len` readable bytes that outlive the engine.
    let blob: &'static [u8] = unsafe { core::slice::from_raw_parts(blob, blob_len) };
    #[allow(unused_imports)]
    use firmware_core::capacity::{BLOCKS, CHANNELS, KERNEL, SLOTS, edge, paper};
    // SAFETY: size and alignment checked above.
    match preset {
        #[cfg(feature = "edge")]
        CALIB_PRESET_EDGE => unsafe {
            init_slot::<CHANNELS, { edge::D_MODEL }, { edge::CNN_WIDTH }, KERNEL, BLOCKS, SLOTS>(
                state, TAG_EDGE, blob,
            )
        },
        #[cfg(feature = "paper")]
        CALIB_PRESET_PAPER => unsafe {
            init_slot::<CHANNELS, { paper::D_MODEL }, { paper::CNN_WIDTH }, KERNEL, BLOCKS, SLOTS>(
                state, TAG_PAPER, blob,
            )
        },
        _ => CALIB_ERR_PRESET_NOT_BUILT,
    }
}

/// Gives the engine one reading: `channels` values at `values` (the model's channel order,
/// engineering units) taken at `time_ms`. On `CALIB_OK` the output is written to `out`.
///
/// # Safety
/// `state` was set up by [`calib_init`]; `values` points to `channels` floats; `out` is
/// writable.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn calib_push(
    state: *mut u8,
    time_ms: u64,
    values: *const f32,
    channels: usize,
    out: *mut CalibOutput,
) -> i32 {
    if values.is_null() || out.is_null() || channels > CALIB_MAX_CHANNELS {
        return CALIB_ERR_ARGUMENT;
    }
    // SAFETY: the caller's promises above.
    unsafe {
        let values = core::slice::from_raw_parts(values, channels);
        with_engine(state, |e| e.push_reading(time_ms, values, &mut *out))
    }
}

/// Gives the engine a reference measurement `value` for the reading pushed at `time_ms`; the
/// correction refitted on the recent points is written to `out`.
///
/// # Safety
/// `state` was set up by [`calib_init`]; `out` is writable.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn calib_reference(
    state: *mut u8,
    time_ms: u64,
    value: f32,
    out: *mut CalibCorrection,
) -> i32 {
    if out.is_null() {
        return CALIB_ERR_ARGUMENT;
    }
    // SAFETY: the caller's promises above.
    unsafe { with_engine(state, |e| e.reference_point(time_ms, value, &mut *out)) }
}

/// Acknowledges the latched alarms, step and decoupling (after the line was checked).
///
/// # Safety
/// `state` was set up by [`calib_init`].
#[unsafe(no_mangle)]
pub unsafe extern "C" fn calib_acknowledge(state: *mut u8) -> i32 {
    // SAFETY: the caller's promise above.
    unsafe {
        with_engine(state, |e| {
            e.acknowledge_latched();
            CALIB_OK
        })
    }
}

/// Announces maintenance (the sensor swapped, cleaned or re-mounted): the engine warms up
/// again without an alarm and clears a latched one; the correction from reference points is
/// kept and its points forgotten (give a reference point afterwards).
///
/// # Safety
/// `state` was set up by [`calib_init`].
#[unsafe(no_mangle)]
pub unsafe extern "C" fn calib_maintenance(state: *mut u8) -> i32 {
    // SAFETY: the caller's promise above.
    unsafe {
        with_engine(state, |e| {
            e.announce_maintenance();
            CALIB_OK
        })
    }
}

/// Writes the current reference-point correction to `out` (to keep it across a restart).
///
/// # Safety
/// `state` was set up by [`calib_init`]; `out` is writable.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn calib_get_correction(state: *mut u8, out: *mut CalibCorrection) -> i32 {
    if out.is_null() {
        return CALIB_ERR_ARGUMENT;
    }
    // SAFETY: the caller's promises above.
    unsafe {
        with_engine(state, |e| {
            *out = e.correction();
            CALIB_OK
        })
    }
}

/// Restores a correction saved with [`calib_get_correction`] (`CALIB_ERR_ARGUMENT` when its
/// gain or width factor is out of the engine's bounds: not one it wrote).
///
/// # Safety
/// `state` was set up by [`calib_init`]; `correction` is readable.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn calib_set_correction(
    state: *mut u8,
    correction: *const CalibCorrection,
) -> i32 {
    if correction.is_null() {
        return CALIB_ERR_ARGUMENT;
    }
    // SAFETY: the caller's promises above.
    let Some(c) = to_recalibration(unsafe { &*correction }) else {
        return CALIB_ERR_ARGUMENT;
    };
    // SAFETY: the caller's promises above.
    unsafe {
        with_engine(state, |e| {
            e.set_correction(c);
            CALIB_OK
        })
    }
}

/// Release builds cannot panic: the handler calls a function that does not exist, so the C
/// program links only if the optimiser removed every path to a panic.
#[cfg(not(test))]
#[panic_handler]
fn panic(_: &core::panic::PanicInfo) -> ! {
    unsafe extern "C" {
        /// Never defined: linking fails if the optimiser kept any path to a panic.
        fn calib_a_panic_path_is_reachable() -> !;
    }
    // SAFETY: never executed; the symbol does not exist.
    unsafe { calib_a_panic_path_is_reachable() }
}
