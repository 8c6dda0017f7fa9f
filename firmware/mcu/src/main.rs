//! The quadmark firmware on an emulated Cortex-M4F.
//!
//! Recomputes the digests of `quadmark_firmware::selftest` and compares them
//! with the values pinned on x86-64, then exits through semihosting with
//! status 0 when every digest matches and 1 otherwise. Run with
//! `cargo run --release` from this folder (QEMU `mps2-an386`).
//!
//! It also counts the Cortex-M4 instructions the pipeline takes on the test
//! vector: the runner gives QEMU `-icount shift=0` (virtual time advances one
//! step per instruction), SysTick measures virtual time, and a delay loop of
//! known length (`cortex_m::asm::delay(n)`: `n + 1` iterations of `subs` and
//! `bne`) calibrates ticks to instructions. Instructions, not cycles: QEMU
//! models no pipeline, flash wait states or caches.
//!
//! It runs the 640x480 configuration for diameters 16–96 px too (both
//! detector builds, `selftest::VgaPipeline` and `selftest::VgaPipeline7`,
//! on the VGA self-test frame), and the one for 16–64 px
//! (`selftest::VgaPipeline64`, whose RAM fits 128 KiB), and the 16–96 px
//! configuration's measured worst case (`selftest::large_digest`: its
//! largest marker, blurred under a light fall-off, alone in the frame),
//! checks their
//! digests, and measures the
//! stack they take: the free stack is painted with a pattern before the
//! frame and scanned for the deepest overwritten word after it. The state
//! (`RAM_BYTES`) plus that stack is the RAM the configuration needs. The
//! stages on the 96x96 vector report their own stack the same way.
#![no_std]
#![no_main]

use core::sync::atomic::{AtomicU32, Ordering};
use cortex_m::peripheral::{syst::SystClkSource, SYST};
use cortex_m_rt::{entry, exception, ExceptionFrame};
use cortex_m_semihosting::{debug, hprintln};
use quadmark_firmware::capture::{RowRing, Window};
use quadmark_firmware::detect::{DetectConfig, Detector};
use quadmark_firmware::format::Length;
use quadmark_firmware::grid::{Grid, GridConfig};
use quadmark_firmware::pipeline::{Pipeline, PipelineConfig};
use quadmark_firmware::refine::{refine, RefineConfig};
use quadmark_firmware::scale::{search_scale, ScaleConfig, ScaleSeed};
use quadmark_firmware::selftest::{self, VECTOR, VECTOR_HEIGHT, VECTOR_WIDTH};

/// SysTick wraps (24-bit down-counter) since it was started.
static WRAPS: AtomicU32 = AtomicU32::new(0);

#[exception]
fn SysTick() {
    WRAPS.fetch_add(1, Ordering::Relaxed);
}

/// SysTick ticks since it was started (wraps included).
fn ticks() -> u64 {
    loop {
        let w = WRAPS.load(Ordering::Relaxed);
        let v = SYST::get_current();
        if WRAPS.load(Ordering::Relaxed) == w {
            return (u64::from(w) << 24) | u64::from(0x00ff_ffff - v);
        }
    }
}

/// The whole test vector as a window (rows in place).
struct Vector;

impl Window for Vector {
    fn sample(&self, x: i32, y: i32) -> Option<u8> {
        self.row_samples(y)?.get(usize::try_from(x).ok()?).copied()
    }

    fn row_samples(&self, y: i32) -> Option<&[u8]> {
        let w = usize::from(VECTOR_WIDTH);
        let y = usize::try_from(y).ok()?;
        VECTOR.get(y.checked_mul(w)?..y.checked_add(1)?.checked_mul(w)?)
    }
}

/// Ticks of each stage on the test vector, run one by one: the detector over
/// the 96 rows, then the grid, the scale ladder and the refinement of its
/// strongest candidate (the stages the pipeline runs per candidate).
fn stage_ticks() -> Option<([u64; 4], [usize; 4])> {
    let (d_min, d_max) = (Length::lit("24"), Length::lit("48"));
    let mut ring: RowRing<96, 16> = RowRing::new(VECTOR_WIDTH).ok()?;
    let mut det: Detector<96, 15, 8> = Detector::new(
        VECTOR_WIDTH,
        VECTOR_HEIGHT,
        DetectConfig::for_diameters(d_min),
    )
    .ok()?;
    let mut grid: Grid<200> = Grid::new(GridConfig::for_diameters(d_min)).ok()?;
    // Each stage's stack below this frame: paint, run, scan.
    let sp = cortex_m::register::msp::read() as usize;
    let depth = |(lo, hi): (usize, usize)| sp.saturating_sub(stack_floor(lo, hi));
    let painted = paint_stack();
    let t0 = ticks();
    for row in VECTOR.chunks_exact(usize::from(VECTOR_WIDTH)) {
        ring.push(row).ok()?;
        det.push_row(&ring).ok()?;
    }
    let t1 = ticks();
    let s0 = depth(painted);
    let c = *det.candidates().first()?;
    let painted = paint_stack();
    let t1g = ticks();
    let g = grid.search(&Vector, c.x, c.y).ok()??;
    let t2 = ticks();
    let s1 = depth(painted);
    let seed = ScaleSeed::from(&g);
    let painted = paint_stack();
    let t2s = ticks();
    let start = search_scale(&Vector, &seed, &ScaleConfig::for_diameters(d_min, d_max)).ok()?;
    let t3 = ticks();
    let s2 = depth(painted);
    let painted = paint_stack();
    let t3s = ticks();
    refine(
        &Vector,
        &start.params,
        &RefineConfig::for_diameters(d_min, d_max),
    )
    .ok()?;
    let t4 = ticks();
    let s3 = depth(painted);
    Some(([t1 - t0, t2 - t1g, t3 - t2s, t4 - t3s], [s0, s1, s2, s3]))
}

/// Ticks of the detector over a 640x480 frame generated row by row (a
/// ramp with a checkerboard of 16 px squares: responses everywhere, a few
/// candidates), the detector of the 640x480 pipeline (`d_min = 16`).
fn vga_detector_ticks() -> Option<u64> {
    const W: usize = 640;
    let mut ring: RowRing<W, 16> = RowRing::new(640).ok()?;
    let mut det: Detector<W, 11, 64> =
        Detector::new(640, 480, DetectConfig::for_diameters(Length::lit("16"))).ok()?;
    let mut row = [0u8; W];
    let t0 = ticks();
    for y in 0..480usize {
        for (x, p) in row.iter_mut().enumerate() {
            let dark = ((x / 16) + (y / 16)) % 2 == 0;
            *p = if dark {
                (x / 8) as u8
            } else {
                255 - (y / 4) as u8
            };
        }
        ring.push(&row).ok()?;
        det.push_row(&ring).ok()?;
    }
    Some(ticks() - t0)
}

/// The word the free stack is painted with ([`paint_stack`]).
const PAINT: u32 = 0x5aa5_c33c;

extern "C" {
    /// The lowest address the stack may reach: the end of `.bss` and
    /// `.uninit` (cortex-m-rt's `link.x`).
    static _stack_end: u32;
}

/// Paints the free stack, from `_stack_end` up to 1 KiB below the current
/// stack pointer (the margin leaves the exception frames SysTick pushes
/// meanwhile alone), with [`PAINT`]; returns the painted range.
fn paint_stack() -> (usize, usize) {
    // Only the address of the linker symbol is taken (no read).
    let lo = core::ptr::addr_of!(_stack_end) as usize;
    let hi = (cortex_m::register::msp::read() as usize).saturating_sub(1024);
    let mut a = lo;
    while a < hi {
        // SAFETY: `lo..hi` is RAM below the live stack (the stack grows
        // down from the top of RAM, nothing above `_stack_end` but the
        // stack lives there); nothing reads it until `stack_floor`.
        unsafe { (a as *mut u32).write_volatile(PAINT) };
        a += 4;
    }
    (lo, hi)
}

/// The lowest address in `lo..hi` whose painted word has been overwritten
/// since [`paint_stack`]: the deepest the stack has reached (`hi` if it
/// never reached the painted range).
fn stack_floor(lo: usize, hi: usize) -> usize {
    let mut a = lo;
    // SAFETY: reads of the RAM `paint_stack` painted, word-aligned.
    while a < hi && unsafe { (a as *const u32).read_volatile() } == PAINT {
        a += 4;
    }
    a
}

/// Runs the VGA self-test frame ([`selftest::vga_digest`]; with `large`
/// the worst-case frame, [`selftest::large_digest`]) through `p`,
/// measuring its instructions and the stack it takes below this call's
/// frame (the pipeline's state lives in the caller's).
fn vga_run<const H: usize, const L: usize>(
    p: &mut Pipeline<640, H, L, 64, 51>,
    cfg: &PipelineConfig,
    cal: (u64, u64),
    large: bool,
) -> VgaRun {
    let (lo, hi) = paint_stack();
    let sp = cortex_m::register::msp::read() as usize;
    let t0 = ticks();
    let r = if large {
        selftest::large_digest(p, cfg)
    } else {
        selftest::vga_digest(p, cfg)
    }
    .ok();
    let t1 = ticks();
    let floor = stack_floor(lo, hi);
    (
        r,
        sp.saturating_sub(floor),
        t1.saturating_sub(t0) * cal.0 / cal.1,
    )
}

/// A VGA run: the digest, marker count and blur refits (`None` if the
/// pipeline refused the frame), the stack bytes and the instructions.
type VgaRun = (Option<(u32, u32, u32)>, usize, u64);

/// Builds the VGA pipeline of `L` detector lines for `cfg` (in this frame:
/// the state lives here, above the stack [`vga_run`] measures) and runs it;
/// the run and the state's bytes (`(None, 0, 0)` and 0 if refused).
fn vga_build_run<const H: usize, const L: usize>(
    cfg: &PipelineConfig,
    cal: (u64, u64),
    large: bool,
) -> (VgaRun, usize) {
    match Pipeline::<640, H, L, 64, 51>::new(*cfg) {
        Ok(mut p) => (
            vga_run(&mut p, cfg, cal, large),
            Pipeline::<640, H, L, 64, 51>::RAM_BYTES,
        ),
        Err(_) => ((None, 0, 0), 0),
    }
}

/// Instructions of the calibration loop.
const CAL_LOOPS: u32 = 4_000_000;

#[entry]
fn main() -> ! {
    if let Some(mut cp) = cortex_m::Peripherals::take() {
        cp.SYST.set_clock_source(SystClkSource::Core);
        cp.SYST.set_reload(0x00ff_ffff);
        cp.SYST.clear_current();
        cp.SYST.enable_interrupt();
        cp.SYST.enable_counter();
    }
    // Let the counter load its reload value (it starts at 0 after the clear).
    cortex_m::asm::delay(100);
    let t0 = ticks();
    cortex_m::asm::delay(CAL_LOOPS);
    let t1 = ticks();
    let pipeline = selftest::pipeline_digest();
    let t2 = ticks();
    // delay(n) runs n + 1 iterations of two instructions.
    let cal_insns = 2 * (u64::from(CAL_LOOPS) + 1);
    let cal_ticks = t1.saturating_sub(t0).max(1);
    let insns = t2.saturating_sub(t1) * cal_insns / cal_ticks;
    hprintln!(
        "pipeline on the 96x96 vector (detector, 1 marker estimated): {} Cortex-M4 instructions ({} SysTick ticks at {} instructions per tick)",
        insns,
        t2.saturating_sub(t1),
        cal_insns / cal_ticks
    );
    match stage_ticks() {
        Some((st, stack)) => {
            let [d, g, sc, r] = st.map(|t| t * cal_insns / cal_ticks);
            hprintln!(
                "stages on the 96x96 vector, Cortex-M4 instructions: detector {} ({} per pixel), grid {}, scale {}, refine {} (one candidate: {}); stack: detector {} B, grid {} B, scale {} B, refine {} B",
                d,
                d / (96 * 96),
                g,
                sc,
                r,
                g + sc + r,
                stack[0],
                stack[1],
                stack[2],
                stack[3]
            );
        }
        None => hprintln!("stages: the vector's candidate did not run through"),
    }
    match vga_detector_ticks() {
        Some(t) => {
            let n = t * cal_insns / cal_ticks;
            hprintln!(
                "detector on a generated 640x480 frame: {} Cortex-M4 instructions ({} per pixel, row generation included)",
                n,
                n / (640 * 480)
            );
        }
        None => hprintln!("detector on 640x480: refused"),
    }
    let mut vga_ok = true;
    let cal = (cal_insns, cal_ticks);
    for build in 0..3 {
        let (range, lines, want, (run, state)) = match build {
            0 => (
                "16-96",
                11,
                selftest::VGA_DIGEST,
                vga_build_run::<162, 11>(&selftest::vga_config(true), cal, false),
            ),
            1 => (
                "16-96",
                7,
                selftest::VGA7_DIGEST,
                vga_build_run::<162, 7>(&selftest::vga_config(false), cal, false),
            ),
            _ => (
                "16-64",
                11,
                selftest::VGA64_DIGEST,
                vga_build_run::<112, 11>(&selftest::vga_config_64(), cal, false),
            ),
        };
        match run {
            (Some((digest, markers, blurred)), stack, insns) => {
                let total = state + stack;
                // The 16–64 px build is the one whose RAM must fit 128 KiB.
                let pass = digest == want && (build != 2 || total <= 128 * 1024);
                vga_ok &= pass;
                hprintln!(
                    "VGA frame (640x480, d {}, {} detector lines): {} markers ({} refitted with the blur), {} Cortex-M4 instructions; state {} B + stack {} B = {} B ({} 128 KiB); digest {:#010x} (x86-64 {:#010x}) {}",
                    range,
                    lines,
                    markers,
                    blurred,
                    insns,
                    state,
                    stack,
                    total,
                    if total <= 128 * 1024 { "within" } else { "over" },
                    digest,
                    want,
                    if pass { "ok" } else { "MISMATCH" }
                );
            }
            _ => {
                vga_ok = false;
                hprintln!("VGA frame (d {}, {} detector lines): refused", range, lines);
            }
        }
    }
    // The worst case of one candidate in the 16–96 px configuration: its
    // largest marker, blurred, alone in a 640x480 frame.
    match vga_build_run::<162, 11>(&selftest::vga_config(true), cal, true).0 {
        (Some((digest, markers, blurred)), stack, insns) => {
            let pass = digest == selftest::LARGE_DIGEST;
            vga_ok &= pass;
            hprintln!(
                "worst-case frame (640x480, d 16-96, one marker of 88-92 px blurred 1.5 px, light falling off 0.3): {} marker(s) ({} refitted with the blur), {} Cortex-M4 instructions (the detector's share as on the generated frame above); stack {} B; digest {:#010x} (x86-64 {:#010x}) {}",
                markers,
                blurred,
                insns,
                stack,
                digest,
                selftest::LARGE_DIGEST,
                if pass { "ok" } else { "MISMATCH" }
            );
        }
        _ => {
            vga_ok = false;
            hprintln!("worst-case frame: refused");
        }
    }
    let pipeline = match pipeline {
        Ok((digest, markers)) => {
            hprintln!("pipeline: {} marker(s) in the 96x96 vector", markers);
            digest
        }
        Err(e) => {
            hprintln!("pipeline: error {}", e.kind());
            0
        }
    };
    let t3 = ticks();
    let blur = selftest::pipeline_blur_digest();
    let t4 = ticks();
    hprintln!(
        "pipeline on the blurred 96x96 vector (the blur stage's gain-free passes): {} Cortex-M4 instructions",
        t4.saturating_sub(t3) * cal_insns / cal_ticks
    );
    let blur = match blur {
        Ok((digest, markers, refitted)) => {
            hprintln!(
                "pipeline: {} marker(s) in the blurred vector, {} refitted with the blur",
                markers,
                refitted
            );
            digest
        }
        Err(e) => {
            hprintln!("pipeline (blurred): error {}", e.kind());
            0
        }
    };
    let checks = [
        ("sin_cos", selftest::trig_digest(), selftest::TRIG_DIGEST),
        ("pipeline", pipeline, selftest::PIPELINE_DIGEST),
        ("pipeline, blurred", blur, selftest::PIPELINE_BLUR_DIGEST),
    ];
    let mut ok = vga_ok;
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
