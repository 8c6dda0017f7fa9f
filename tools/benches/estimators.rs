//! Speed of the estimators: detector throughput on a 640x480 frame, the full
//! estimate of one marker (diameters 24–48 px), and a whole 640x480 frame with
//! 8 markers. Medians and ratios come from one run (`cargo bench -p
//! quadmark-tools`); the machines are shared, so compare within a run.

// criterion_group! generates an undocumented pub fn.
#![allow(missing_docs)]

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use quadmark_host::reference::detect::{detect, DetectConfig};
use quadmark_host::reference::estimator::{estimate_at, estimate_frame, EstimatorConfig};
use quadmark_host::reference::model::{Params, Pose};
use quadmark_host::synth::{render, render_single, ContrastRange, SceneConfig};
use rand::{Rng, SeedableRng};
use std::hint::black_box;

fn frame() -> quadmark_host::synth::Scene {
    render(&SceneConfig {
        markers: 8,
        clutter: 10,
        lookalikes: 4,
        seed: 11,
        ..SceneConfig::default()
    })
}

fn bench_detect(c: &mut Criterion) {
    let scene = frame();
    let pix = scene.image.to_f64();
    let cfg = DetectConfig::for_diameters(24.0, 48.0);
    let mut g = c.benchmark_group("detect 640x480");
    g.throughput(Throughput::Elements(640 * 480));
    g.bench_function("f64 reference", |b| {
        b.iter(|| detect(black_box(&pix), 640, 480, &cfg))
    });
    g.finish();
}

fn bench_marker(c: &mut Criterion) {
    let cfg = EstimatorConfig::for_diameters(24.0, 48.0);
    let mut g = c.benchmark_group("one marker");
    g.sample_size(20);
    for d in [24.0, 36.0, 48.0] {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(d as u64);
        let truth = Params {
            pose: Pose {
                x: 37.3,
                y: 36.8,
                theta: rng.gen_range(0.0..3.1),
                sx: 0.5 * d,
                sy: 0.5 * d,
            },
            contrast: ContrastRange::PROTOCOL.sample(&mut rng),
        };
        let img = render_single(&mut rng, &truth, 75, 75, 0.2);
        let pix = img.to_f64();
        g.bench_with_input(BenchmarkId::new("f64 reference", d), &pix, |b, pix| {
            b.iter(|| estimate_at(black_box(pix), 75, 75, 37.0, 37.0, &cfg, None))
        });
    }
    g.finish();
}

fn bench_frame(c: &mut Criterion) {
    let scene = frame();
    let cfg = EstimatorConfig::for_diameters(24.0, 48.0);
    let mut g = c.benchmark_group("frame 640x480, 8 markers");
    g.sample_size(10);
    g.bench_function("f64 reference", |b| {
        b.iter(|| estimate_frame(black_box(&scene.image), &cfg))
    });
    g.finish();
}

criterion_group!(benches, bench_detect, bench_marker, bench_frame);
criterion_main!(benches);
