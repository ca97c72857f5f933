/* The engine's C interface (targets/c-abi, include/calib.h) on a Cortex-M4: a blob written by
   `calib export --c-array model.h` and an input stream recorded by `calib record`
   (firmware_core::recording, embedded with .incbin) go through calib_push and
   calib_reference; every result is printed over semihosting in the format of the Rust
   firmware (targets/cortex-m4), for `cargo xtask firmware --c` to compare bit for bit with
   the host engine:
     o <i> <value_q16> <delta_q16> <confidence> <alarms> <lower_q16> <upper_q16> <ticks>
                                                                   an output
     e <i> <input error code> <ticks>                              a refused reading
     r <i> <gain_q16> <offset_q16> <width_q16> <ticks>             a refitted correction
     f <i> <reference error code> <ticks>                          a refused reference point
   then `checks ok` (the interface's own refusals), `stack <loading> <streaming>` (peak bytes),
   `actions <reference> <check line> <service sensor>` (outputs that asked for each),
   `maintenance ok` and `done <n>`. The part between `walk-through: begin` and `end` is what a
   user's firmware does, shown in docs/firmware.md as it is. ticks: SysTick ticks of the core clock in the call (40 instructions each
   under QEMU's -icount shift=0). Built by xtask with -DINPUT_PATH and -DOTHER_PRESET (the
   engine the library was built without); the preset and the state size come from model.h
   (CALIB_MODEL_PRESET, CALIB_MODEL_STATE_BYTES), as in a user's own firmware. */
#include <stddef.h>
#include <stdint.h>

#include "calib.h"
#include "model.h"

#define STATE_BYTES CALIB_MODEL_STATE_BYTES
#define PRESET CALIB_MODEL_PRESET

void semihost_write(const char *text);

__asm__(".section .rodata.input,\"a\"\n"
        ".balign 8\n"
        ".global input_start\n"
        "input_start:\n"
        ".incbin \"" INPUT_PATH "\"\n"
        ".global input_end\n"
        "input_end:\n"
        ".previous\n");
extern const uint8_t input_start[], input_end[];

/* walk-through: begin (docs/firmware.md shows this part as it is) */
/* The engine's memory: the caller's, sized and aligned as model.h and calib.h say
   (CALIB_MODEL_STATE_BYTES names the CALIB_*_STATE_BYTES of the engine the blob needs). */
static uint64_t state[CALIB_MODEL_STATE_BYTES / 8];

/* What one output asks of the application. */
typedef struct Actions {
    /* Measure the quantity with a reference instrument, then calib_on_reference. */
    uint8_t take_reference;
    /* The reading jumped: check the sensing path, then calib_on_line_checked (a reference
       point clears it too). */
    uint8_t check_line;
    /* The reading is stuck or no longer follows the process: service the sensor, then
       calib_on_maintenance. */
    uint8_t service_sensor;
} Actions;

/* Once at start-up. The blob is checked (format version, CRC, dimensions) and read in place
   from then on: keep it where it is. On a refusal (CALIB_ERR_BLOB - k) every other call
   returns CALIB_ERR_NOT_INITIALIZED: run uncalibrated and report it. */
int calib_start(void)
{
    return calib_init((uint8_t *)state, sizeof state, CALIB_MODEL_PRESET, calib_model_blob,
                      CALIB_MODEL_BLOB_BYTES);
}

/* Every CALIB_MODEL_DT_MS: one value per channel in model.h's order
   (CALIB_MODEL_CHANNEL_<NAME>), engineering units, the same kind of value (instantaneous or
   averaged) as the training file's rows. */
int calib_step(uint64_t time_ms, const float *values, CalibOutput *out, Actions *act)
{
    int status = calib_push((uint8_t *)state, time_ms, values, CALIB_MODEL_CHANNELS, out);
    if (status != CALIB_OK) {
        /* CALIB_ERR_INPUT - k, no output: a time not after the last one (k 3), a gap or a
           clock that went back (k 4, 6: the engine warms up again; push the reading again),
           a wrong channel count (k 0), or a reading not finite or outside its channel's
           range (CALIB_MODEL_CHANNEL_<i>_MIN/_MAX; k 1, 2) before any was accepted or for
           longer than the blob bridges. */
        return status;
    }
    /* out->value_q16 / 65536.0 is the value in CALIB_MODEL_UNIT, inside
       [lower_q16, upper_q16] at the blob's nominal coverage; out->bridged != 0: this reading
       was refused and the last accepted one held in its place. out->confidence:
       CALIB_CONFIDENCE_WARMING_UP (less than a window of history: show it as provisional),
       _OK, _DEGRADED (a residual over its threshold, or bridged: show it flagged),
       _UNTRUSTED (an alarm is raised: do not control on it). */
    act->take_reference = out->request_reference;
    act->check_line = (out->alarms & CALIB_ALARM_STEP) != 0;
    act->service_sensor =
        (out->alarms & (CALIB_ALARM_STUCK | CALIB_ALARM_DECOUPLED | CALIB_ALARM_MONOTONICITY)) != 0;
    return CALIB_OK;
}

/* A reference measurement `value` for the latest output (its time_ms): the output
   correction is refitted on the recent points (one moves the offset, points spread over the
   range the gain too) and a step alarm cleared. Keep *fitted in non-volatile memory and give
   it back after a restart (calib_set_correction). */
int calib_on_reference(uint64_t time_ms, float value, CalibCorrection *fitted)
{
    return calib_reference((uint8_t *)state, time_ms, value, fitted);
}

/* The operator checked the line after a step alarm. */
int calib_on_line_checked(void)
{
    return calib_acknowledge((uint8_t *)state);
}

/* The sensor was swapped, cleaned or re-mounted: the engine warms up again without an alarm;
   give a reference point afterwards. */
int calib_on_maintenance(void)
{
    return calib_maintenance((uint8_t *)state);
}
/* walk-through: end */

#define SYST_CSR (*(volatile uint32_t *)0xE000E010)
#define SYST_RVR (*(volatile uint32_t *)0xE000E014)
#define SYST_CVR (*(volatile uint32_t *)0xE000E018)
#define REFERENCE_FLAG (1ull << 63)
#define PAINT 0xA5A5A5A5u

extern uint32_t _ebss, _estack;

/* One output line under construction. */
static char line[128];
static size_t at;

static void put_str(const char *s)
{
    while (*s && at + 1 < sizeof line) {
        line[at++] = *s++;
    }
}

static void put_i64(int64_t v)
{
    char digits[24];
    int n = 0;
    uint64_t u = v < 0 ? (uint64_t)0 - (uint64_t)v : (uint64_t)v;
    do {
        digits[n++] = (char)('0' + u % 10);
        u /= 10;
    } while (u);
    if (v < 0) {
        put_str("-");
    }
    while (n) {
        char c[2] = {digits[--n], 0};
        put_str(c);
    }
}

static void put_field(int64_t v)
{
    put_str(" ");
    put_i64(v);
}

static void end_line(void)
{
    line[at++] = '\n';
    line[at] = 0;
    semihost_write(line);
    at = 0;
}

static uint32_t le32(const uint8_t *p)
{
    uint32_t v;
    __builtin_memcpy(&v, p, 4);
    return v;
}

static uint64_t le64(const uint8_t *p)
{
    uint64_t v;
    __builtin_memcpy(&v, p, 8);
    return v;
}

static uint32_t ticks_between(uint32_t before, uint32_t after)
{
    return (before - after) & 0x00FFFFFFu;
}

static uint32_t *stack_pointer(void)
{
    uint32_t *sp;
    __asm__ volatile("mov %0, sp" : "=r"(sp));
    return sp;
}

/* Paints the free RAM between .bss and 256 bytes below the stack pointer. */
static void paint_stack(void)
{
    for (uint32_t *p = &_ebss; p + 64 < stack_pointer(); p++) {
        *(volatile uint32_t *)p = PAINT;
    }
}

/* Bytes of stack ever used since the last paint. */
static uint32_t stack_peak(void)
{
    uint32_t *p = &_ebss;
    while (p < &_estack && *(volatile uint32_t *)p == PAINT) {
        p++;
    }
    return (uint32_t)((uintptr_t)&_estack - (uintptr_t)p);
}

static int fail(const char *why)
{
    put_str(why);
    end_line();
    return 1;
}

/* The interface refuses what it must, with its typed codes. */
static int interface_checks(void)
{
    CalibOutput out;
    float x[CALIB_MAX_CHANNELS] = {0};
    if (calib_push((uint8_t *)state, 0, x, CALIB_MODEL_CHANNELS, &out) !=
        CALIB_ERR_NOT_INITIALIZED) {
        return fail("push before init was not refused");
    }
    if (calib_init((uint8_t *)state, STATE_BYTES - 8, PRESET, calib_model_blob,
                   CALIB_MODEL_BLOB_BYTES) != CALIB_ERR_STATE_TOO_SMALL) {
        return fail("a small state was not refused");
    }
    if (calib_init((uint8_t *)state + 4, STATE_BYTES - 8, PRESET, calib_model_blob,
                   CALIB_MODEL_BLOB_BYTES) != CALIB_ERR_STATE_MISALIGNED) {
        return fail("a misaligned state was not refused");
    }
    if (calib_init((uint8_t *)state, STATE_BYTES, PRESET, calib_model_blob, 10) !=
        CALIB_ERR_BLOB - 0) {
        return fail("a truncated blob was not refused as truncated");
    }
    if (calib_init((uint8_t *)state, STATE_BYTES, 77, calib_model_blob,
                   CALIB_MODEL_BLOB_BYTES) != CALIB_ERR_ARGUMENT) {
        return fail("an unknown preset was not refused");
    }
    if (calib_init((uint8_t *)state, STATE_BYTES, OTHER_PRESET, calib_model_blob,
                   CALIB_MODEL_BLOB_BYTES) != CALIB_ERR_PRESET_NOT_BUILT) {
        return fail("a preset the library does not carry was not refused");
    }
    if (calib_state_bytes(PRESET) > STATE_BYTES) {
        return fail("the header's state size is smaller than the library's");
    }
    return 0;
}

int main(void)
{
    SYST_RVR = 0x00FFFFFF;
    SYST_CVR = 0;
    SYST_CSR = 5; /* enabled, core clock */
    paint_stack();
    if (interface_checks()) {
        return 1;
    }
    put_str("checks ok");
    end_line();
    paint_stack();
    int status = calib_start();
    if (status != CALIB_OK) {
        put_str("blob refused");
        put_field(status);
        end_line();
        return 1;
    }
    uint32_t load_stack = stack_peak();
    paint_stack();

    const uint8_t *in = input_start;
    size_t len = (size_t)(input_end - input_start);
    if (len < 10 || in[0] != 'P' || in[1] != 'I' || in[2] != 'I' || in[3] != 'N') {
        return fail("input stream refused");
    }
    uint32_t samples = le32(in + 4);
    uint32_t channels = (uint32_t)in[8] | (uint32_t)in[9] << 8;
    size_t stride = 8 + 4 * (size_t)channels;
    if (channels != CALIB_MODEL_CHANNELS || len != 10 + (size_t)samples * stride) {
        return fail("input stream refused");
    }
    uint32_t a = SYST_CVR, b = SYST_CVR;
    uint32_t overhead = ticks_between(a, b);
    uint32_t asked[3] = {0, 0, 0};
    uint64_t last_ms = 0;
    float last[CALIB_MAX_CHANNELS] = {0};
    for (uint32_t i = 0; i < samples; i++) {
        const uint8_t *s = in + 10 + (size_t)i * stride;
        uint64_t t = le64(s);
        float x[CALIB_MAX_CHANNELS];
        __builtin_memcpy(x, s + 8, 4 * (size_t)channels);
        uint32_t before = SYST_CVR;
        if (t & REFERENCE_FLAG) {
            CalibCorrection c;
            int r = calib_on_reference(t & ~REFERENCE_FLAG, x[0], &c);
            uint32_t ticks = ticks_between(before, SYST_CVR) - overhead;
            if (r == CALIB_OK) {
                put_str("r");
                put_field(i);
                put_field(c.gain_q16);
                put_field(c.offset_q16);
                put_field(c.width_q16);
            } else {
                put_str("f");
                put_field(i);
                put_field(CALIB_ERR_REFERENCE - r);
            }
            put_field(ticks);
        } else {
            CalibOutput o;
            Actions act;
            int r = calib_step(t, x, &o, &act);
            uint32_t ticks = ticks_between(before, SYST_CVR) - overhead;
            last_ms = t;
            __builtin_memcpy(last, x, sizeof last);
            if (r == CALIB_OK) {
                asked[0] += act.take_reference;
                asked[1] += act.check_line;
                asked[2] += act.service_sensor;
                put_str("o");
                put_field(i);
                put_field(o.value_q16);
                put_field(o.delta_q16);
                put_field(o.confidence);
                put_field(o.alarms);
                put_field(o.lower_q16);
                put_field(o.upper_q16);
            } else {
                put_str("e");
                put_field(i);
                put_field(CALIB_ERR_INPUT - r);
            }
            put_field(ticks);
        }
        end_line();
    }
    put_str("stack");
    put_field(load_stack);
    put_field(stack_peak());
    end_line();
    /* The walk-through's last two calls, after the stream (the host's replay has neither):
       a checked line is acknowledged, and after maintenance the engine warms up again. */
    put_str("actions");
    put_field(asked[0]);
    put_field(asked[1]);
    put_field(asked[2]);
    end_line();
    CalibOutput o;
    Actions act;
    if (calib_on_line_checked() != CALIB_OK || calib_on_maintenance() != CALIB_OK ||
        calib_step(last_ms + CALIB_MODEL_DT_MS, last, &o, &act) != CALIB_OK ||
        o.confidence != CALIB_CONFIDENCE_WARMING_UP || act.check_line || act.service_sensor) {
        return fail("maintenance did not restart the engine");
    }
    put_str("maintenance ok");
    end_line();
    put_str("done");
    put_field(samples);
    end_line();
    return 0;
}
