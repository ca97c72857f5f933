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
   then `checks ok` (the interface's own refusals), `stack <loading> <streaming>` (peak bytes)
   and `done <n>`. ticks: SysTick ticks of the core clock in the call (40 instructions each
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

/* The engine's memory: the caller's, sized and aligned as the header says. */
static uint64_t state[STATE_BYTES / 8];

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
    int status = calib_init((uint8_t *)state, sizeof state, PRESET, calib_model_blob,
                            CALIB_MODEL_BLOB_BYTES);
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
    if (channels > CALIB_MAX_CHANNELS || len != 10 + (size_t)samples * stride) {
        return fail("input stream refused");
    }
    uint32_t a = SYST_CVR, b = SYST_CVR;
    uint32_t overhead = ticks_between(a, b);
    for (uint32_t i = 0; i < samples; i++) {
        const uint8_t *s = in + 10 + (size_t)i * stride;
        uint64_t t = le64(s);
        float x[CALIB_MAX_CHANNELS];
        __builtin_memcpy(x, s + 8, 4 * (size_t)channels);
        uint32_t before = SYST_CVR;
        if (t & REFERENCE_FLAG) {
            CalibCorrection c;
            int r = calib_reference((uint8_t *)state, t & ~REFERENCE_FLAG, x[0], &c);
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
            int r = calib_push((uint8_t *)state, t, x, channels, &o);
            uint32_t ticks = ticks_between(before, SYST_CVR) - overhead;
            if (r == CALIB_OK) {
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
    put_str("done");
    put_field(samples);
    end_line();
    return 0;
}
