//! The f64 reference's blur stage (`quadmark_host::reference::blur`): on
//! markers seen through a blurring lens it refits the pose with the lens'
//! footprint in the model and removes most of the area-sampled model's
//! blur error; on sharp markers it keeps the exact fit, bit for bit.

use quadmark_host::reference::estimator::{estimate_frame, Estimate, EstimatorConfig};
use quadmark_host::reference::model::Params;
use quadmark_host::synth::{render, SceneConfig};

const D: (f64, f64) = (20.0, 56.0);

/// `(position error px, relative diameter error)` of the estimates matched
/// to a truth (within 2 px).
fn errors(est: &[Estimate], truth: &[Params]) -> Vec<(f64, f64)> {
    est.iter()
        .filter_map(|e| {
            let p = &e.params.pose;
            truth
                .iter()
                .find(|t| (t.pose.x - p.x).hypot(t.pose.y - p.y) < 2.0)
                .map(|t| {
                    let d = t.pose.sx + t.pose.sy;
                    (
                        (t.pose.x - p.x).hypot(t.pose.y - p.y),
                        ((p.sx + p.sy) - d).abs() / d,
                    )
                })
        })
        .collect()
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

fn run(cfg: &SceneConfig, on: bool) -> (Vec<Estimate>, Vec<(f64, f64)>) {
    let scene = render(cfg);
    let mut ec = EstimatorConfig::for_diameters(D.0, D.1);
    if !on {
        ec.blur.iters = 0;
    }
    let est = estimate_frame(&scene.image, &ec);
    let err = errors(&est, &scene.truth);
    (est, err)
}

/// A Gaussian lens blur of 1.5 px at sigma 0.02: with the stage the mean
/// position error is under 0.3 times, and the mean diameter error under a
/// tenth of, the exact model's (measured: 0.0410 -> 0.0046 px, 0.56 % ->
/// 0.026 %); every marker is still found.
#[test]
fn blurred_markers_are_fitted_with_the_lens_blur() {
    let (mut on, mut off) = (vec![], vec![]);
    for seed in 0..2 {
        let cfg = SceneConfig {
            blur: 1.5,
            sigma: 0.02,
            seed,
            ..SceneConfig::default()
        };
        let (e_on, err_on) = run(&cfg, true);
        let (e_off, err_off) = run(&cfg, false);
        assert_eq!(e_on.len(), e_off.len());
        assert_eq!(err_on.len(), e_on.len(), "an estimate off every marker");
        on.extend(err_on);
        off.extend(err_off);
    }
    let pos = |v: &[(f64, f64)]| mean(&v.iter().map(|e| e.0).collect::<Vec<_>>());
    let scale = |v: &[(f64, f64)]| mean(&v.iter().map(|e| e.1).collect::<Vec<_>>());
    eprintln!(
        "blur 1.5: position {:.4} -> {:.4} px, diameter {:.4} -> {:.4} %",
        pos(&off),
        pos(&on),
        100.0 * scale(&off),
        100.0 * scale(&on)
    );
    assert!(on.len() >= 14, "found {}", on.len());
    assert!(pos(&on) < 0.3 * pos(&off));
    assert!(scale(&on) < 0.1 * scale(&off));
    assert!(pos(&on) < 0.012);
}

/// Sharp (area-sampled) markers at sigma 0.02 and 0.2: the blurred model
/// never explains the pixels better than the exact one by the test's
/// margin, and the estimates are those of the stage switched off.
#[test]
fn sharp_markers_keep_the_exact_fit() {
    for (seed, sigma) in [(0, 0.02), (1, 0.02), (2, 0.2), (3, 0.2)] {
        let cfg = SceneConfig {
            sigma,
            seed,
            ..SceneConfig::default()
        };
        let (e_on, _) = run(&cfg, true);
        let (e_off, _) = run(&cfg, false);
        assert!(!e_on.is_empty());
        assert_eq!(e_on, e_off, "seed {seed}, sigma {sigma}");
    }
}
