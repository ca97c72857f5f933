//! Ending a program under QEMU's semihosting: the exit status the host sees.

use cortex_m_semihosting::debug;

/// Exits QEMU with success or failure (a breakpoint loop if semihosting is absent).
pub fn exit(ok: bool) -> ! {
    debug::exit(if ok {
        debug::EXIT_SUCCESS
    } else {
        debug::EXIT_FAILURE
    });
    loop {
        cortex_m::asm::bkpt();
    }
}
