/* Start-up for the C example on a Cortex-M4F: the vector table, copying .data, zeroing .bss,
   enabling the FPU (the library uses single-precision instructions), then main. Semihosting
   (the debugger's console, which QEMU provides) carries the output and the exit status. */
#include <stdint.h>

extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss, _estack;
int main(void);
void semihost_exit(int ok);

void reset_handler(void)
{
    uint32_t *src = &_sidata;
    for (uint32_t *dst = &_sdata; dst < &_edata;) {
        *dst++ = *src++;
    }
    for (uint32_t *dst = &_sbss; dst < &_ebss;) {
        *dst++ = 0;
    }
    /* CPACR: full access to the coprocessors 10 and 11 (the FPU). */
    *(volatile uint32_t *)0xE000ED88 |= 0xFu << 20;
    __asm__ volatile("dsb\n isb");
    semihost_exit(main() == 0);
}

static void fault_handler(void)
{
    semihost_exit(0);
}

__attribute__((section(".vector_table"), used)) static const void *const vectors[16] = {
    &_estack,      reset_handler, fault_handler, fault_handler,
    fault_handler, fault_handler, fault_handler, 0,
    0,             0,             0,             fault_handler,
    fault_handler, 0,             fault_handler, fault_handler,
};

/* Semihosting call `op` with parameter `arg` (r0, r1; BKPT 0xAB). */
static int semihost(int op, const void *arg)
{
    register int r0 __asm__("r0") = op;
    register const void *r1 __asm__("r1") = arg;
    __asm__ volatile("bkpt 0xab" : "+r"(r0) : "r"(r1) : "memory");
    return r0;
}

/* Writes `text` to the host's standard output: SYS_OPEN of ":tt" for writing gives its
   handle (once), SYS_WRITE writes to it. */
void semihost_write(const char *text)
{
    static int handle = -1;
    if (handle < 0) {
        const uint32_t open_args[3] = {(uint32_t)(uintptr_t)":tt", 4, 3};
        handle = semihost(0x01, open_args);
    }
    uint32_t len = 0;
    while (text[len]) {
        len++;
    }
    const uint32_t write_args[3] = {(uint32_t)handle, (uint32_t)(uintptr_t)text, len};
    semihost(0x05, write_args);
}

void semihost_exit(int ok)
{
    /* SYS_EXIT: ADP_Stopped_ApplicationExit, or ADP_Stopped_RunTimeErrorUnknown. */
    semihost(0x18, (const void *)(uintptr_t)(ok ? 0x20026 : 0x20023));
    for (;;) {
    }
}
