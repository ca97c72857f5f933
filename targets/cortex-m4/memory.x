/* Sized like a real Cortex-M4 part (e.g. an STM32F4 with 1 MiB flash, 192 KiB SRAM), placed
   where QEMU's mps2-an386 has memory: code at 0x0, SRAM at 0x2000_0000. */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 1024K
  RAM   : ORIGIN = 0x20000000, LENGTH = 192K
}
