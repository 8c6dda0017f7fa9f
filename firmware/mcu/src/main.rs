//! The quadmark firmware on an emulated Cortex-M4F.
//!
//! Recomputes the digests of `quadmark_firmware::selftest` and compares them
//! with the values pinned on x86-64, then exits through semihosting with
//! status 0 when every digest matches and 1 otherwise. Run with
//! `cargo run --release` from this folder (QEMU `mps2-an386`).
#![no_std]
#![no_main]

use cortex_m_rt::{entry, exception, ExceptionFrame};
use cortex_m_semihosting::{debug, hprintln};
use quadmark_firmware::selftest;

#[entry]
fn main() -> ! {
    let pipeline = match selftest::pipeline_digest() {
        Ok((digest, markers)) => {
            hprintln!("pipeline: {} marker(s) in the 96x96 vector", markers);
            digest
        }
        Err(e) => {
            hprintln!("pipeline: error {}", e.kind());
            0
        }
    };
    let checks = [
        ("sin_cos", selftest::trig_digest(), selftest::TRIG_DIGEST),
        ("pipeline", pipeline, selftest::PIPELINE_DIGEST),
    ];
    let mut ok = true;
    for (name, got, want) in checks {
        let pass = got == want;
        ok &= pass;
        hprintln!(
            "{}: {:#010x} (x86-64 {:#010x}) {}",
            name,
            got,
            want,
            if pass { "ok" } else { "MISMATCH" }
        );
    }
    hprintln!("{}", if ok { "PASS" } else { "FAIL" });
    debug::exit(if ok {
        debug::EXIT_SUCCESS
    } else {
        debug::EXIT_FAILURE
    });
    #[allow(clippy::empty_loop)]
    loop {}
}

// SAFETY: cortex-m-rt requires the HardFault handler to be an `unsafe fn`; it
// reads nothing from the exception frame and only ends the emulation.
#[exception]
unsafe fn HardFault(_ef: &ExceptionFrame) -> ! {
    debug::exit(debug::EXIT_FAILURE);
    #[allow(clippy::empty_loop)]
    loop {}
}

#[panic_handler]
fn panic(_: &core::panic::PanicInfo) -> ! {
    debug::exit(debug::EXIT_FAILURE);
    #[allow(clippy::empty_loop)]
    loop {}
}
