//! The junction stage (`quadmark_firmware::junction` and its f64
//! counterpart): on markers tilted in perspective it moves the centre to the
//! sector lines' crossing, the junction's image MARKER.md §2 asks for; on
//! markers that fit the affine model it moves nothing; the two engines agree.

use quadmark_firmware::pipeline::BLUR_OVER_JUNCTION;
use quadmark_host::fixed_engine::estimate_frame_fixed_with;
use quadmark_host::reference::estimator::{estimate_frame, Estimate, EstimatorConfig};
use quadmark_host::reference::model::Params;
use quadmark_host::synth::{render, Scene, SceneConfig};

const D: (f64, f64) = (20.0, 56.0);

fn scene(tilt_deg: f64, seed: u64) -> Scene {
    scene_at(tilt_deg, seed, 0.02)
}

fn scene_at(tilt_deg: f64, seed: u64, sigma: f64) -> Scene {
    render(&SceneConfig {
        tilt_deg,
        focal_px: 600.0,
        sigma,
        seed,
        ..SceneConfig::default()
    })
}

/// Position errors of the estimates matched to a truth (within 2 px).
fn errors(est: &[Estimate], truth: &[Params]) -> Vec<f64> {
    est.iter()
        .filter_map(|e| {
            let p = &e.params.pose;
            truth
                .iter()
                .map(|t| (t.pose.x - p.x).hypot(t.pose.y - p.y))
                .find(|d| *d < 2.0)
        })
        .collect()
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

fn fixed(img: &quadmark_host::gray::Gray8, on: bool) -> (Vec<Estimate>, u16) {
    let (est, st) = estimate_frame_fixed_with(img, D.0, D.1, 64, |c| {
        if !on {
            c.junction.iters = 0;
        }
    })
    .expect("a 640x480 frame");
    (est, st.junction_moves)
}

fn float(img: &quadmark_host::gray::Gray8, on: bool) -> Vec<Estimate> {
    let mut cfg = EstimatorConfig::for_diameters(D.0, D.1);
    if !on {
        cfg.junction.iters = 0;
    }
    estimate_frame(img, &cfg)
}

/// Position errors of both engines with the junction stage and without it.
#[derive(Default)]
struct OnOff {
    on_fx: Vec<f64>,
    off_fx: Vec<f64>,
    on_fl: Vec<f64>,
    off_fl: Vec<f64>,
}

impl OnOff {
    /// Scene `s`, whose fixed-engine estimates with the stage are `on`.
    fn add(&mut self, s: &Scene, on: &[Estimate]) {
        self.on_fx.extend(errors(on, &s.truth));
        self.off_fx
            .extend(errors(&fixed(&s.image, false).0, &s.truth));
        self.on_fl.extend(errors(&float(&s.image, true), &s.truth));
        self.off_fl
            .extend(errors(&float(&s.image, false), &s.truth));
    }

    /// At least 20 markers in each engine, whose mean errors with the stage
    /// lie below `max` and below a third of those without it.
    fn check(&self, label: &str, max: f64) {
        let (a, b) = (mean(&self.on_fx), mean(&self.off_fx));
        let (c, d) = (mean(&self.on_fl), mean(&self.off_fl));
        eprintln!("{label}: fixed {a:.4} px with the stage, {b:.4} without; float {c:.4} / {d:.4}");
        assert!(self.on_fx.len() >= 20 && self.on_fl.len() >= 20);
        assert!(a < max && c < max, "{a} {c}");
        assert!(3.0 * a < b && 3.0 * c < d, "{a} {b} {c} {d}");
    }
}

/// Tilted up to 40 degrees at f = 600 px (the ring's ellipse centre lies up
/// to half a pixel from the junction's image): with the stage, both engines
/// place the centre within a few hundredths of a pixel of the junction on
/// average, at least three times closer than the affine fit alone, and most
/// centres move.
#[test]
fn tilted_markers_are_placed_at_the_junction() {
    let mut e = OnOff::default();
    let (mut moves, mut found) = (0u32, 0usize);
    for seed in 0..3 {
        let s = scene(40.0, seed);
        let (on, m) = fixed(&s.image, true);
        moves += u32::from(m);
        found += on.len();
        e.add(&s, &on);
    }
    e.check("tilt 40", 0.04);
    eprintln!("tilt 40: {moves} of {found} centres moved");
    assert!(2 * moves as usize > found, "{moves} of {found}");
}

/// Tilted up to 35 degrees and seen through a 1.5 px lens blur: the blur
/// stage's fit wins, and its centre is the affine one, off the junction's
/// image; the crossing of the blurred lines (`junction_blurred`, on the
/// blur stage's fit) puts it back. In both engines the mean error falls
/// to under a third of the stage off's (0.025 against 0.11 px measured),
/// and most markers are refitted with the blur.
#[test]
fn tilted_blurred_markers_keep_the_junction() {
    let mut e = OnOff::default();
    let mut blurred = 0usize;
    for seed in 0..3 {
        let s = render(&SceneConfig {
            tilt_deg: 35.0,
            blur: 1.5,
            sigma: 0.02,
            seed,
            ..SceneConfig::default()
        });
        let on = fixed(&s.image, true).0;
        blurred += on.iter().filter(|e| e.blur_px.is_some()).count();
        e.add(&s, &on);
    }
    e.check("tilt 35, blur 1.5", 0.05);
    eprintln!(
        "tilt 35, blur 1.5: {blurred} of {} refitted with the blur",
        e.on_fx.len()
    );
    assert!(2 * blurred > e.on_fx.len(), "{blurred}");
}

/// Untilted markers fit the affine model: the tests move none of them, at
/// low noise and at the paper's sigma 0.2 (where the Hausman statistic alone
/// moved about 1 % of the centres and 3 % of the angles, most to a worse
/// estimate), so the estimates are those of the refinement, bit for bit in
/// the firmware.
#[test]
fn affine_markers_are_left_alone() {
    for (seed, sigma) in [
        (0, 0.02),
        (1, 0.02),
        (2, 0.02),
        (3, 0.2),
        (4, 0.2),
        (5, 0.2),
    ] {
        let s = scene_at(0.0, seed, sigma);
        let (on, moves) = fixed(&s.image, true);
        let (off, _) = fixed(&s.image, false);
        eprintln!("seed {seed}: {moves} moves");
        assert_eq!(on.len(), off.len());
        for (a, b) in on.iter().zip(&off) {
            assert_eq!(a.params.pose.x, b.params.pose.x);
            assert_eq!(a.params.pose.y, b.params.pose.y);
            assert_eq!(a.params.pose.theta, b.params.pose.theta);
        }
        let (fa, fb) = (float(&s.image, true), float(&s.image, false));
        assert_eq!(errors(&fa, &s.truth), errors(&fb, &s.truth), "seed {seed}");
    }
}

/// The engines' crossings agree: on the tilted frames, where both report a
/// marker, their centres lie within 0.05 px (a centre that moved in one
/// engine only, its test near the threshold, is at most the affine offset
/// away: within 0.5 px).
#[test]
fn fixed_and_float_crossings_agree() {
    let (mut close, mut n) = (0usize, 0usize);
    for seed in 0..3 {
        let s = scene(40.0, seed);
        let fx = fixed(&s.image, true).0;
        let fl = float(&s.image, true);
        for a in &fx {
            let Some(d) = fl
                .iter()
                .map(|b| {
                    (a.params.pose.x - b.params.pose.x).hypot(a.params.pose.y - b.params.pose.y)
                })
                .find(|d| *d < 2.0)
            else {
                continue;
            };
            n += 1;
            assert!(d < 0.5, "{d}");
            close += usize::from(d < 0.05);
        }
    }
    eprintln!("{close} of {n} centres within 0.05 px");
    assert!(n >= 20 && 10 * close >= 9 * n, "{close} of {n}");
}

/// The robustness scene `perspective 35 deg and blur 1.5 px` (sigma 0.05, 20
/// clutter objects and 8 look-alikes a frame), its frames 0, 2, 3 and 8:
/// there the junction stage moved four blurred markers' angle while the
/// blurred fit explained them 5 to 7 times better than the lines did. A
/// rule that asked for 8 times kept the sharp lines' fit, 0.19–0.26 px off;
/// with [`BLUR_OVER_JUNCTION`] (3) the blurred fit and its blurred lines
/// win, and every marker of those frames is within 0.15 px in both engines
/// (measured: 0.132 px; 0.257 px with 8).
#[test]
fn a_tilted_blurred_marker_is_not_left_to_the_sharp_lines() {
    assert_eq!(BLUR_OVER_JUNCTION, 3);
    let (mut fx, mut fl) = (vec![], vec![]);
    for seed in [0, 2, 3, 8] {
        let s = render(&SceneConfig {
            markers: 8,
            clutter: 20,
            lookalikes: 8,
            sigma: 0.05,
            tilt_deg: 35.0,
            focal_px: 600.0,
            blur: 1.5,
            seed,
            ..SceneConfig::default()
        });
        fx.extend(errors(&fixed(&s.image, true).0, &s.truth));
        fl.extend(errors(&float(&s.image, true), &s.truth));
    }
    let max = |v: &[f64]| v.iter().copied().fold(0.0, f64::max);
    eprintln!(
        "tilt 35, blur 1.5, sigma 0.05: max {:.4} / {:.4} px, mean {:.4} / {:.4} px over {} / {}",
        max(&fx),
        max(&fl),
        mean(&fx),
        mean(&fl),
        fx.len(),
        fl.len()
    );
    assert!(
        fx.len() == 32 && fl.len() == 32,
        "{} {}",
        fx.len(),
        fl.len()
    );
    assert!(max(&fx) < 0.15 && max(&fl) < 0.15);
}

/// A specular highlight on untilted markers leans the sector lines toward
/// it, and their crossing passes the stage's tests; but a round marker has
/// no perspective offset to correct, and the move is bounded by the tilt
/// (`JunctionConfig::tilt_move` times `sqrt(s_max^2 - s_min^2)`): with the
/// bound both engines refuse the largest of those moves and their mean
/// position error falls by at least a tenth (measured: 0.0725 -> 0.0599 px
/// in both, 23 -> 18 moves; 0.0447 px with a bound of 0.15), toward the
/// 0.015 px without the stage. The tilted markers of the tests above keep
/// their moves under the same bound.
#[test]
fn a_highlight_on_an_untilted_marker_moves_its_centre_less() {
    let unbounded = 1000.0;
    let (mut fx, mut fx_free, mut fl, mut fl_free) = (vec![], vec![], vec![], vec![]);
    let (mut moves, mut moves_free) = (0, 0);
    for seed in 0..3 {
        let s = render(&SceneConfig {
            highlight: 0.3,
            sigma: 0.02,
            seed,
            ..SceneConfig::default()
        });
        let (est, m) = fixed(&s.image, true);
        fx.extend(errors(&est, &s.truth));
        moves += m;
        let (est, st) = estimate_frame_fixed_with(&s.image, D.0, D.1, 64, |c| {
            c.junction.tilt_move = quadmark_firmware::format::Length::from_num(unbounded);
        })
        .expect("a 640x480 frame");
        fx_free.extend(errors(&est, &s.truth));
        moves_free += st.junction_moves;
        fl.extend(errors(&float(&s.image, true), &s.truth));
        let mut cfg = EstimatorConfig::for_diameters(D.0, D.1);
        cfg.junction.tilt_move = unbounded;
        fl_free.extend(errors(&estimate_frame(&s.image, &cfg), &s.truth));
    }
    let (a, b, c, d) = (mean(&fx), mean(&fx_free), mean(&fl), mean(&fl_free));
    eprintln!(
        "highlight: fixed {a:.4} px with the bound, {b:.4} without ({moves} / {moves_free} moves); float {c:.4} / {d:.4}"
    );
    assert!(fx.len() >= 20 && fl.len() >= 20 && fx.len() == fx_free.len());
    assert!(moves < moves_free, "{moves} {moves_free}");
    assert!(a < 0.9 * b && c < 0.9 * d, "{a} {b} {c} {d}");
}
