//! The f64 reference estimator on frames with known truth: recovery of random
//! noise-free poses, clutter without false positives, value extremes and
//! markers cut by the frame border.

use proptest::prelude::*;
use quadmark_host::reference::estimator::{estimate_frame, EstimatorConfig};
use quadmark_host::reference::model::{Contrast, Params, Pose};
use quadmark_host::synth::{render, render_single, SceneConfig};
use quadmark_tests::{assert_border_case, checkerboard, flat, nearest};
use rand::SeedableRng;

fn marker(x: f64, y: f64, deg: f64, d: f64, ratio: f64, c: Contrast) -> Params {
    let sx = d / (1.0 + ratio);
    Params {
        pose: Pose {
            x,
            y,
            theta: deg.to_radians(),
            sx,
            sy: d - sx,
        },
        contrast: c,
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]

    /// A noise-free marker (8-bit quantised) is recovered to 0.01 px and 0.05
    /// degrees: the only error left is the quantisation, about 1e-3 px.
    #[test]
    fn recovers_random_noise_free_poses(
        fx in 0.0f64..1.0, fy in 0.0f64..1.0, deg in 0.0f64..180.0,
        d in 24.0f64..48.0, ratio in 0.75f64..1.0,
        xb in 0.0f64..0.1, yb in 0.0f64..0.2, xw in 0.9f64..1.0, yw in 0.8f64..1.0,
    ) {
        let t = marker(40.0 + fx, 40.0 + fy, deg, d, ratio, Contrast { xb, yb, xw, yw });
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        let img = render_single(&mut rng, &t, 81, 81, 0.0);
        let found = estimate_frame(&img, &EstimatorConfig::for_diameters(20.0, 56.0));
        prop_assert_eq!(found.len(), 1);
        let (_, pos, rot, scale) = nearest(&t, &found).unwrap();
        prop_assert!(pos < 0.01, "position error {pos}");
        prop_assert!(rot < 0.05, "rotation error {rot}");
        prop_assert!(scale < 1e-3, "scale error {scale}");
    }
}

#[test]
fn cluttered_frames_give_every_marker_and_no_false_positive() {
    let cfg = EstimatorConfig::for_diameters(20.0, 56.0);
    let (mut found_total, mut truth_total) = (0, 0);
    for seed in 0..3 {
        let scene = render(&SceneConfig {
            markers: 6,
            clutter: 25,
            lookalikes: 8,
            sigma: 0.08,
            light_gradient: 0.3,
            seed,
            ..SceneConfig::default()
        });
        let found = estimate_frame(&scene.image, &cfg);
        for e in &found {
            let close = scene
                .truth
                .iter()
                .any(|t| (t.pose.x - e.params.pose.x).hypot(t.pose.y - e.params.pose.y) < 1.0);
            assert!(close, "seed {seed}: false positive at {:?}", e.params.pose);
        }
        for t in &scene.truth {
            let (_, pos, rot, scale) = nearest(t, &found).expect("a marker");
            assert!(
                pos < 0.1 && rot < 1.0 && scale < 0.01,
                "seed {seed}: {pos} {rot} {scale}"
            );
        }
        found_total += found.len();
        truth_total += scene.truth.len();
    }
    assert_eq!(found_total, truth_total);
    assert!(truth_total >= 15);
}

#[test]
fn flat_frames_at_the_value_extremes_give_nothing() {
    let cfg = EstimatorConfig::default();
    for v in [0u8, 1, 128, 254, 255] {
        assert!(
            estimate_frame(&flat(320, 240, v), &cfg).is_empty(),
            "value {v}"
        );
    }
    // A frame smaller than any marker, and a single pixel.
    assert!(estimate_frame(&flat(5, 3, 0), &cfg).is_empty());
    assert!(estimate_frame(&flat(1, 1, 255), &cfg).is_empty());
}

#[test]
fn a_hard_clipped_marker_is_still_measured() {
    // The camera clips hard: everything below 0.3 is black, above 0.7 white.
    let c = Contrast {
        xb: 0.3,
        yb: 0.0,
        xw: 0.7,
        yw: 1.0,
    };
    let t = marker(40.4, 39.7, 61.0, 36.0, 1.0, c);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    let img = render_single(&mut rng, &t, 81, 81, 0.05);
    let found = estimate_frame(&img, &EstimatorConfig::for_diameters(20.0, 56.0));
    let (_, pos, rot, scale) = nearest(&t, &found).expect("found");
    assert!(
        pos < 0.05 && rot < 0.5 && scale < 0.005,
        "{pos} {rot} {scale}"
    );
}

/// Documented behaviour at the border: a marker is measured on the pixels it
/// has in the frame while at least `AcceptConfig::min_visible` (60 %) of its
/// mask is visible and its centre is at least the detector radius plus one
/// pixel inside; otherwise it is not reported. Never a wrong pose.
#[test]
fn markers_cut_by_the_border() {
    let cfg = EstimatorConfig::for_diameters(20.0, 56.0);
    let c = Contrast {
        xb: 0.05,
        yb: 0.1,
        xw: 0.95,
        yw: 0.9,
    };
    // A 36 px marker's mask reaches 23.4 px from its centre: at x = 12.3 a
    // fifth of it is cut off, at 6.2 a third (still measured), at 3.0 the
    // centre is too close to the edge for the detector (radius 4 px + 1).
    for (x, expect) in [(12.3, true), (6.2, true), (3.0, false), (-3.0, false)] {
        let t = marker(x, 40.6, 17.0, 36.0, 1.0, c);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let img = render_single(&mut rng, &t, 81, 81, 0.02);
        let found = estimate_frame(&img, &cfg);
        assert_border_case(x, expect, &t, &found);
        assert!(found.len() <= 1);
    }
}

/// A rotated checkerboard is nothing but look-alike X crossings (hundreds of
/// candidates): the ring and quiet-zone test rejects every one.
#[test]
fn a_checkerboard_gives_candidates_but_no_marker() {
    let (w, h) = (200, 150);
    let img = checkerboard(w, h);
    let cfg = EstimatorConfig::for_diameters(16.0, 96.0);
    let cands = quadmark_host::reference::detect::detect(&img.to_f64(), w, h, &cfg.detect);
    assert!(cands.len() > 50, "{} candidates", cands.len());
    assert!(estimate_frame(&img, &cfg).is_empty());
}
