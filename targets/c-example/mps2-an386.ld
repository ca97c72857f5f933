/* The C example on QEMU's mps2-an386 (Cortex-M4): code at 0x0, SRAM at 0x2000_0000, sized like
   a real part (e.g. an STM32F4 with 1 MiB flash and 192 KiB SRAM), as targets/cortex-m4. */
MEMORY
{
  FLASH (rx)  : ORIGIN = 0x00000000, LENGTH = 1024K
  RAM   (rwx) : ORIGIN = 0x20000000, LENGTH = 192K
}

ENTRY(reset_handler)

SECTIONS
{
  .vector_table : { KEEP(*(.vector_table)) } > FLASH
  .text : { *(.text*) } > FLASH
  .rodata : { *(.rodata*) . = ALIGN(8); } > FLASH
  .ARM.exidx : { *(.ARM.exidx*) } > FLASH
  .data : { _sdata = .; *(.data*) . = ALIGN(4); _edata = .; } > RAM AT > FLASH
  _sidata = LOADADDR(.data);
  .bss (NOLOAD) : { _sbss = .; *(.bss*) *(COMMON) . = ALIGN(4); _ebss = .; } > RAM
  _estack = ORIGIN(RAM) + LENGTH(RAM);
}
