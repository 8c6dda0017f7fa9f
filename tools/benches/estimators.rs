//! Speed of the estimators, the f64 reference beside the fixed-point firmware
//! pipeline in every group: detector throughput on a 640x480 frame, the full
//! estimate of one marker (diameters 24–48 px), and a whole 640x480 frame with
//! 8 markers. Medians and ratios come from one run (`cargo bench -p
//! quadmark-tools`); the machines are shared, so compare within a run.
//!
//! What each entry times:
//! - `detect 640x480`: the reference `detect` on the frame's intensities, and
//!   the firmware `Detector<640, 15, 1000>` (boxed, reset each frame, its raw rows read from a 16-row `RowRing`) fed its
//!   480 rows; and the firmware on a checkerboard of 8 px squares with
//!   random levels (its worst case: thousands of candidates for 1000
//!   places);
//! - `one marker`: the reference `estimate_at` seeded at the window centre (no
//!   detector), the reference `estimate_frame` on the 75x75 window (detector
//!   included), and the firmware pipeline `estimate_frame_fixed` on the same
//!   window (its own detector, pipeline set-up, every candidate it confirms,
//!   at most 8); diameters 24, 36, 48 and 56 (the worst case of the
//!   24–48 configuration: the largest pose its box allows, the most edge
//!   pixels);
//! - `one marker, blur 1.5 px`: the reference `estimate_at` seeded at the
//!   true centre and the firmware pipeline on a 75x75 window holding one
//!   marker of 24, 36 or 48 px through a 1.5 px Gaussian lens blur (sigma
//!   0.2): the worst case of an estimate (the blur stage's whole fit and
//!   the blurred junction on top of the other stages);
//! - `frame 640x480, 8 markers`: `estimate_frame` and `estimate_frame_fixed`
//!   (diameters 24..48, at most 64 estimates);
//! - `frame 640x480, 8 markers, noise sigma 0.2`: the firmware pipeline on
//!   the same scene under heavy noise, with its default (noise-following)
//!   detector threshold and with it fixed at its floor (0.4);
//! - `frame 640x480, 8 markers, blur 1.5 px`: the same scene through a
//!   Gaussian lens blur, both engines (every marker takes the blur stage's
//!   full ten-parameter fit), and the firmware with the stage off.
//!
//! The groups of slow entries (tens to hundreds of ms per iteration) sample
//! flat (the same iteration count per sample), so `--measurement-time 3`
//! is enough for 20 (10) samples; criterion's linear sampling would need
//! `n (n + 1) / 2` iterations at least.

// criterion_group! generates an undocumented pub fn.
#![allow(missing_docs)]

use criterion::measurement::WallTime;
use criterion::{
    criterion_group, criterion_main, BenchmarkGroup, BenchmarkId, Criterion, SamplingMode,
    Throughput,
};
use quadmark_firmware::capture::RowRing;
use quadmark_firmware::detect::{DetectConfig as FixedDetectConfig, Detector};

type Ring = RowRing<640, 16>;
use quadmark_firmware::format::Length;
use quadmark_firmware::pipeline::PipelineConfig;
use quadmark_host::fixed_engine::{estimate_frame_fixed, estimate_frame_fixed_with};
use quadmark_host::gray::Gray8;
use quadmark_host::reference::detect::{detect, DetectConfig};
use quadmark_host::reference::estimator::{estimate_at, estimate_frame, EstimatorConfig};
use quadmark_host::synth::{render, single_window, SceneConfig};
use std::hint::black_box;

const FLOAT: &str = "f64 reference";
const FLOAT_WINDOW: &str = "f64 reference, whole window";
const FIXED: &str = "fixed firmware";
const FIXED_WORST: &str = "fixed firmware, checkerboard (worst case)";

fn frame() -> quadmark_host::synth::Scene {
    frame_with(|_| {})
}

/// The benchmark frame (8 markers, 10 clutter objects, 4 look-alikes,
/// seed 11) with `adjust`'s camera effect.
fn frame_with(adjust: impl FnOnce(&mut SceneConfig)) -> quadmark_host::synth::Scene {
    let mut cfg = SceneConfig {
        markers: 8,
        clutter: 10,
        lookalikes: 4,
        seed: 11,
        ..SceneConfig::default()
    };
    adjust(&mut cfg);
    render(&cfg)
}

/// A frame group of 10 flat samples timing both whole-frame engines on
/// `img` (diameters 24–48 px, at most 64 estimates); the caller may add
/// more functions before `finish`.
fn both_engines<'a>(
    c: &'a mut Criterion,
    name: &str,
    img: &'a Gray8,
) -> BenchmarkGroup<'a, WallTime> {
    let cfg = EstimatorConfig::for_diameters(24.0, 48.0);
    let mut g = c.benchmark_group(name);
    g.sample_size(10).sampling_mode(SamplingMode::Flat);
    g.bench_function(FLOAT, |b| b.iter(|| estimate_frame(black_box(img), &cfg)));
    g.bench_function(FIXED, |b| {
        b.iter(|| estimate_frame_fixed(black_box(img), 24.0, 48.0, 64))
    });
    g
}

fn bench_detect(c: &mut Criterion) {
    let scene = frame();
    let pix = scene.image.to_f64();
    let cfg = DetectConfig::for_diameters(24.0, 48.0);
    let fcfg = FixedDetectConfig::for_diameters(Length::from_num(24));
    // About 53 KB of line buffers and candidates: on the heap.
    let mut det: Box<Detector<640, 15, 1000>> =
        Box::new(Detector::new(640, 480, fcfg).expect("the detector takes 640x480"));
    // Its raw rows: a ring of 16 rows (it reads the last 3), as the
    // pipeline's ring provides them.
    let mut ring: Box<Ring> = Box::new(Ring::new(640).expect("640 wide"));
    let run_fixed = |det: &mut Detector<640, 15, 1000>, ring: &mut Ring| {
        det.reset();
        ring.reset();
        for row in scene.image.data.chunks_exact(640) {
            ring.push(black_box(row)).expect("640 samples a row");
            det.push_row(&*ring).expect("the ring holds the rows");
        }
        det.candidates().len()
    };
    eprintln!(
        "detect 640x480: {} reference candidates, {} firmware candidates",
        detect(&pix, 640, 480, &cfg).len(),
        run_fixed(&mut det, &mut ring)
    );
    let mut g = c.benchmark_group("detect 640x480");
    g.throughput(Throughput::Elements(640 * 480));
    g.bench_function(FLOAT, |b| {
        b.iter(|| detect(black_box(&pix), 640, 480, &cfg))
    });
    g.bench_function(FIXED, |b| b.iter(|| run_fixed(&mut det, &mut ring)));
    // Worst case for the firmware: a checkerboard of 8 px squares, every
    // square's level drawn at random (dark or bright by parity), so that
    // nearly every corner passes the threshold with its own response: far
    // more candidates than the capacity, most of them inserted and evicted.
    let mut state = 0x2545_f491_4f6c_dd1du64;
    let mut level = |bright: bool| {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        let v = (state >> 56) as u8 / 4;
        if bright {
            191 + v
        } else {
            v
        }
    };
    let levels: Vec<u8> = (0..80 * 60)
        .map(|k| level((k % 80 + k / 80) % 2 == 1))
        .collect();
    let board: Vec<u8> = (0..640 * 480)
        .map(|k| levels[(k / 640 / 8) * 80 + (k % 640) / 8])
        .collect();
    let run_board = |det: &mut Detector<640, 15, 1000>, ring: &mut Ring| {
        det.reset();
        ring.reset();
        for row in board.chunks_exact(640) {
            ring.push(black_box(row)).expect("640 samples a row");
            det.push_row(&*ring).expect("the ring holds the rows");
        }
        det.candidates().len()
    };
    let kept = run_board(&mut det, &mut ring);
    eprintln!(
        "detect 640x480, checkerboard: {kept} firmware candidates kept, {} dropped, work {:?}",
        det.dropped(),
        det.work()
    );
    g.bench_function(FIXED_WORST, |b| b.iter(|| run_board(&mut det, &mut ring)));
    g.finish();
}

fn bench_marker(c: &mut Criterion) {
    let cfg = EstimatorConfig::for_diameters(24.0, 48.0);
    let mut g = c.benchmark_group("one marker");
    g.sample_size(20).sampling_mode(SamplingMode::Flat);
    // d 56 is past the configured 48 px, near the largest pose the
    // refinement's box allows (semi-axes 0.6 d_max): the most edge pixels a
    // candidate of this configuration can meet, so its worst case.
    for d in [24.0, 36.0, 48.0, 56.0] {
        let (_, img) = single_window(d, 0.2);
        let pix = img.to_f64();
        let (est, stats) = estimate_frame_fixed(&img, 24.0, 48.0, 8).expect("75x75, d 24..48");
        eprintln!(
            "one marker d {d}: firmware estimated {} candidates, reported {}; reference \
             reported {} on the window",
            stats.estimated,
            est.len(),
            estimate_frame(&img, &cfg).len()
        );
        g.bench_with_input(BenchmarkId::new(FLOAT, d), &pix, |b, pix| {
            b.iter(|| estimate_at(black_box(pix), 75, 75, 37.0, 37.0, &cfg, None))
        });
        g.bench_with_input(BenchmarkId::new(FLOAT_WINDOW, d), &img, |b, img| {
            b.iter(|| estimate_frame(black_box(img), &cfg))
        });
        g.bench_with_input(BenchmarkId::new(FIXED, d), &img, |b, img| {
            b.iter(|| estimate_frame_fixed(black_box(img), 24.0, 48.0, 8))
        });
    }
    g.finish();
}

/// One marker through a 1.5 px Gaussian lens blur (sigma 0.2): the worst
/// case of an estimate, the blur stage's whole fit and the blurred
/// junction on top of the sharp marker's stages.
fn bench_marker_blurred(c: &mut Criterion) {
    let cfg = EstimatorConfig::for_diameters(24.0, 48.0);
    let mut g = c.benchmark_group("one marker, blur 1.5 px");
    g.sample_size(20).sampling_mode(SamplingMode::Flat);
    for d in [24.0, 36.0, 48.0] {
        let scene = render(&SceneConfig {
            width: 75,
            height: 75,
            markers: 1,
            d_min: d,
            d_max: d + 0.01,
            sigma: 0.2,
            blur: 1.5,
            clutter: 0,
            lookalikes: 0,
            seed: 5,
            ..SceneConfig::default()
        });
        let img = scene.image;
        let t = scene.truth.first().expect("one marker fits 75x75").pose;
        let pix = img.to_f64();
        let (est, stats) = estimate_frame_fixed(&img, 24.0, 48.0, 8).expect("75x75, d 24..48");
        eprintln!(
            "one marker d {d}, blur 1.5 px: firmware estimated {} candidates, reported {} \
             ({} refitted with the blur)",
            stats.estimated,
            est.len(),
            stats.blur_fits
        );
        g.bench_with_input(BenchmarkId::new(FLOAT, d), &pix, |b, pix| {
            b.iter(|| estimate_at(black_box(pix), 75, 75, t.x, t.y, &cfg, None))
        });
        g.bench_with_input(BenchmarkId::new(FIXED, d), &img, |b, img| {
            b.iter(|| estimate_frame_fixed(black_box(img), 24.0, 48.0, 8))
        });
    }
    g.finish();
}

fn bench_frame(c: &mut Criterion) {
    let scene = frame();
    let cfg = EstimatorConfig::for_diameters(24.0, 48.0);
    let (est, stats) = estimate_frame_fixed(&scene.image, 24.0, 48.0, 64).expect("640x480");
    eprintln!(
        "frame 640x480: {} true markers; firmware estimated {} candidates ({} over \
         budget), reported {}; reference reported {}",
        scene.truth.len(),
        stats.estimated,
        stats.over_budget,
        est.len(),
        estimate_frame(&scene.image, &cfg).len()
    );
    both_engines(c, "frame 640x480, 8 markers", &scene.image).finish();
}

/// The same frame under noise sigma 0.2: the noise's own saddles are
/// detector candidates; the default threshold follows the noise, the
/// fixed 0.4 lets dozens of them through to the grid screen.
fn bench_noisy_frame(c: &mut Criterion) {
    let scene = frame_with(|s| s.sigma = 0.2);
    let fixed_threshold = |cfg: &mut PipelineConfig| cfg.detect.adaptive = None;
    for (name, adaptive) in [("adaptive threshold", true), ("fixed threshold 0.4", false)] {
        let (est, st) = estimate_frame_fixed_with(&scene.image, 24.0, 48.0, 64, |c| {
            if !adaptive {
                fixed_threshold(c)
            }
        })
        .expect("640x480");
        eprintln!(
            "noisy frame, {name}: {} true markers; {} candidates ({} screened, {} estimated), \
             reported {}",
            scene.truth.len(),
            u32::from(st.screened) + u32::from(st.estimated) + u32::from(st.duplicates),
            st.screened,
            st.estimated,
            est.len()
        );
    }
    let mut g = c.benchmark_group("frame 640x480, 8 markers, noise sigma 0.2");
    g.sample_size(10).sampling_mode(SamplingMode::Flat);
    g.bench_function("fixed firmware, adaptive threshold", |b| {
        b.iter(|| estimate_frame_fixed(black_box(&scene.image), 24.0, 48.0, 64))
    });
    g.bench_function("fixed firmware, fixed threshold 0.4", |b| {
        b.iter(|| {
            estimate_frame_fixed_with(black_box(&scene.image), 24.0, 48.0, 64, fixed_threshold)
        })
    });
    g.finish();
}

/// The frame through a lens blur of 1.5 px: the blur stage's worst case
/// (every marker refitted with the blur), and the firmware without it.
fn bench_blurred_frame(c: &mut Criterion) {
    let scene = frame_with(|s| s.blur = 1.5);
    let off = |c: &mut PipelineConfig| c.blur.iters = 0;
    let (est, st) = estimate_frame_fixed(&scene.image, 24.0, 48.0, 64).expect("640x480");
    eprintln!(
        "blurred frame: {} true markers; firmware reported {}, {} refitted with the blur",
        scene.truth.len(),
        est.len(),
        st.blur_fits
    );
    let mut g = both_engines(c, "frame 640x480, 8 markers, blur 1.5 px", &scene.image);
    g.bench_function("fixed firmware, blur stage off", |b| {
        b.iter(|| estimate_frame_fixed_with(black_box(&scene.image), 24.0, 48.0, 64, off))
    });
    g.finish();
}

criterion_group!(
    benches,
    bench_detect,
    bench_marker,
    bench_marker_blurred,
    bench_frame,
    bench_noisy_frame,
    bench_blurred_frame
);
criterion_main!(benches);
