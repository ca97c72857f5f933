#ifndef CALIB_H
#define CALIB_H

/* Generated from targets/c-abi/src/lib.rs by `cargo xtask c-header`: do not edit. */

#include <stddef.h>
#include <stdint.h>

// Success.
#define CALIB_OK 0

// A null pointer, an unknown preset, or a channel count the engine cannot take.
#define CALIB_ERR_ARGUMENT -1

// The state buffer is smaller than the preset's `CALIB_*_STATE_BYTES`.
#define CALIB_ERR_STATE_TOO_SMALL -2

// The state buffer is not aligned to `CALIB_STATE_ALIGN`.
#define CALIB_ERR_STATE_MISALIGNED -3

// The state buffer was not set up by `calib_init`.
#define CALIB_ERR_NOT_INITIALIZED -4

// The library was built without this preset's engine (cargo features `edge`, `paper`: each
// engine's empty image costs its state size in flash, so a build carries only those asked
// for).
#define CALIB_ERR_PRESET_NOT_BUILT -5

// The blob was refused: `CALIB_ERR_BLOB - k` for `BlobError` code `k` (0 truncated, 1
// trailing bytes, 2 bad magic, 3 unsupported version, 4 header corrupted, 5 payload
// corrupted, 6 over capacity, 7 inconsistent, 8 implausible, 10 undecodable). The state is
// left empty.
#define CALIB_ERR_BLOB -100

// The reading was refused: `CALIB_ERR_INPUT - k` for `InputError` code `k` (0 wrong channel
// count, 1 not finite, 2 out of range, 3 time not increasing, 4 gap: the engine restarted,
// push again, 5 no model, 6 clock backwards: the engine restarted, push again).
#define CALIB_ERR_INPUT -200

// The reference point was refused: `CALIB_ERR_REFERENCE - k` (0 no output at that time, 1
// not finite).
#define CALIB_ERR_REFERENCE -300

// The `edge` preset's engine (and `tiny`'s): 8 channels, d = 32.
#define CALIB_PRESET_EDGE 1

// The `paper` preset's engine: 8 channels, d = 128.
#define CALIB_PRESET_PAPER 2

// Alignment the state buffer needs, bytes.
#define CALIB_STATE_ALIGN 8

// Bytes of state an `edge` engine needs on a 32-bit target (checked at compile time: exact
// there, so that a buffer one word short is refused).
#define CALIB_EDGE_STATE_BYTES 29632

// Bytes of state a `paper` engine needs on a 32-bit target (checked at compile time: exact
// there).
#define CALIB_PAPER_STATE_BYTES 105472

// Most input channels a reading may have (`firmware_core::capacity::CHANNELS`).
#define CALIB_MAX_CHANNELS 8

// Confidence: not enough history since a start or a gap.
#define CALIB_CONFIDENCE_WARMING_UP 0

// Confidence: no alarm.
#define CALIB_CONFIDENCE_OK 1

// Confidence: an alarm is raised, or the reading was bridged.
#define CALIB_CONFIDENCE_DEGRADED 2

// Confidence: the calibration can no longer be trusted.
#define CALIB_CONFIDENCE_UNTRUSTED 3

// Alarm bit: the drift state does not relax as the device's physics says.
#define CALIB_ALARM_RELAXATION 1

// Alarm bit: the output no longer rises with the principal reading.
#define CALIB_ALARM_MONOTONICITY 2

// Alarm bit: the operating point is far from every training stratum.
#define CALIB_ALARM_OUT_OF_DISTRIBUTION 4

// Alarm bit: the principal reading jumped (latched until `calib_acknowledge`).
#define CALIB_ALARM_STEP 8

// Alarm bit: the principal reading has not changed for the blob's stuck length (a frozen
// transmitter; cleared by the next change).
#define CALIB_ALARM_STUCK 16

// Alarm bit: the principal reading no longer follows the process the other channels show (a
// sensing element come loose; latched until `calib_acknowledge`).
#define CALIB_ALARM_DECOUPLED 32

// What one accepted reading yields.
typedef struct CalibOutput {
  // Calibrated value, Q16.16 engineering units (divide by 65536.0).
  int32_t value_q16;
  // Lower bound of its prediction interval (nominal coverage from the blob, adapted by
  // reference points), Q16.16 engineering units.
  int32_t lower_q16;
  // Upper bound, Q16.16 engineering units.
  int32_t upper_q16;
  // Drift state, Q16.16 normalised units.
  int32_t delta_q16;
  // `CALIB_CONFIDENCE_*`.
  uint8_t confidence;
  // `CALIB_ALARM_*` bits raised.
  uint8_t alarms;
  // 1: an alarm is raised, take a reference measurement.
  uint8_t request_reference;
  // 0: the reading was used; `1 + k`: it was refused for `InputError` code `k` and bridged
  // (the last accepted reading held in its place).
  uint8_t bridged;
} CalibOutput;

// The correction fitted on reference points: `gain * value + offset`, and the factor on the
// interval's width that they adapt.
typedef struct CalibCorrection {
  // Gain, Q16.16.
  int32_t gain_q16;
  // Offset, Q16.16 engineering units.
  int32_t offset_q16;
  // Factor on the blob's interval half-width, Q16.16 (65536 until a reference point).
  int32_t width_q16;
} CalibCorrection;

#ifdef __cplusplus
extern "C" {
#endif // __cplusplus

// Bytes of state the preset's engine needs on this target (at most its
// `CALIB_*_STATE_BYTES`), or 0 for an unknown preset or one this build does not carry.
size_t calib_state_bytes(uint32_t preset);

// Sets up an engine of `preset` in `state` (`state_len` bytes) and loads the blob
// (`blob_len` bytes at `blob`) into it. The blob is read in place from then on: it must stay
// where it is, unchanged, while the engine is used. On a refused blob the state is left not
// set up (every other call returns `CALIB_ERR_NOT_INITIALIZED`).
//
// # Safety
// `state` points to `state_len` writable bytes and `blob` to `blob_len` readable bytes that
// outlive every later use of `state`.
int32_t calib_init(uint8_t *state,
                   size_t state_len,
                   uint32_t preset,
                   const uint8_t *blob,
                   size_t blob_len);

// Gives the engine one reading: `channels` values at `values` (the model's channel order,
// engineering units) taken at `time_ms`. On `CALIB_OK` the output is written to `out`.
//
// # Safety
// `state` was set up by [`calib_init`]; `values` points to `channels` floats; `out` is
// writable.
int32_t calib_push(uint8_t *state,
                   uint64_t time_ms,
                   const float *values,
                   size_t channels,
                   struct CalibOutput *out);

// Gives the engine a reference measurement `value` for the reading pushed at `time_ms`; the
// correction refitted on the recent points is written to `out`.
//
// # Safety
// `state` was set up by [`calib_init`]; `out` is writable.
int32_t calib_reference(uint8_t *state, uint64_t time_ms, float value, struct CalibCorrection *out);

// Acknowledges the latched alarms, step and decoupling (after the line was checked).
//
// # Safety
// `state` was set up by [`calib_init`].
int32_t calib_acknowledge(uint8_t *state);

// Announces maintenance (the sensor swapped, cleaned or re-mounted): the engine warms up
// again without an alarm and clears a latched one; the correction from reference points is
// kept and its points forgotten (give a reference point afterwards).
//
// # Safety
// `state` was set up by [`calib_init`].
int32_t calib_maintenance(uint8_t *state);

// Writes the current reference-point correction to `out` (to keep it across a restart).
//
// # Safety
// `state` was set up by [`calib_init`]; `out` is writable.
int32_t calib_get_correction(uint8_t *state, struct CalibCorrection *out);

// Restores a correction saved with [`calib_get_correction`] (`CALIB_ERR_ARGUMENT` when its
// gain or width factor is out of the engine's bounds: not one it wrote).
//
// # Safety
// `state` was set up by [`calib_init`]; `correction` is readable.
int32_t calib_set_correction(uint8_t *state, const struct CalibCorrection *correction);

#ifdef __cplusplus
}  // extern "C"
#endif  // __cplusplus

#endif  /* CALIB_H */
