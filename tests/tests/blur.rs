//! The blur stage (`quadmark_firmware::blur` and its f64 counterpart
//! `quadmark_host::reference::blur`): on markers seen through a blurring
//! lens it refits the pose with the lens' footprint in the model and
//! removes most of the area-sampled model's blur error; on sharp markers it
//! keeps the exact fit, bit for bit; the two engines agree; the firmware
//! counts the stage's whole work on every accepted fit.

use quadmark_firmware::blur::{blur_work, BlurConfig};
use quadmark_firmware::format::Length;
use quadmark_firmware::junction::{junction_work, JunctionConfig};
use quadmark_firmware::pipeline::{Marker, Pipeline, PipelineConfig};
use quadmark_firmware::refine::{refine_work, RefineConfig};
use quadmark_host::fixed_engine::estimate_frame_fixed_with;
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

/// The default scene (8 markers of 24–48 px on the synthetic surround)
/// through a lens blur of `blur` px, noise `sigma`.
fn scene(blur: f64, sigma: f64, seed: u64) -> SceneConfig {
    SceneConfig {
        blur,
        sigma,
        seed,
        ..SceneConfig::default()
    }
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

/// The firmware engine on the same scene: estimates, errors, stage fits.
fn run_fixed(cfg: &SceneConfig, on: bool) -> (Vec<Estimate>, Vec<(f64, f64)>, u16) {
    let scene = render(cfg);
    let (est, st) = estimate_frame_fixed_with(&scene.image, D.0, D.1, 64, |c| {
        if !on {
            c.blur.iters = 0;
        }
    })
    .expect("a 640x480 frame");
    let err = errors(&est, &scene.truth);
    (est, err, st.blur_fits)
}

/// A Gaussian lens blur of 1.5 px at sigma 0.02: with the stage the mean
/// position error is under 0.3 times, and the mean diameter error under a
/// tenth of, the exact model's (measured: 0.0410 -> 0.0046 px, 0.56 % ->
/// 0.026 %); every marker is still found.
#[test]
fn blurred_markers_are_fitted_with_the_lens_blur() {
    let (mut on, mut off) = (vec![], vec![]);
    for seed in 0..2 {
        let cfg = scene(1.5, 0.02, seed);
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
        let cfg = scene(0.0, sigma, seed);
        let (e_on, _) = run(&cfg, true);
        let (e_off, _) = run(&cfg, false);
        assert!(!e_on.is_empty());
        assert_eq!(e_on, e_off, "seed {seed}, sigma {sigma}");
    }
}

/// The firmware's stage on the blurred frames: the same gains as the f64
/// one (measured: position 0.0240 -> 0.0046 px, diameter 0.74 -> 0.028 %),
/// every marker fitted with the blur, and the two engines' poses within a
/// few thousandths of a pixel and the lens' blur within 2 %.
#[test]
fn the_firmware_stage_matches_the_reference() {
    let (mut on, mut off, mut dpos, mut dblur) = (vec![], vec![], vec![], vec![]);
    for seed in 0..2 {
        let cfg = scene(1.5, 0.02, seed);
        let (e_on, err_on, fits) = run_fixed(&cfg, true);
        let (_, err_off, none) = run_fixed(&cfg, false);
        assert_eq!(none, 0);
        assert_eq!(usize::from(fits), e_on.len(), "every marker is blurred");
        on.extend(err_on);
        off.extend(err_off);
        let (e_fl, _) = run(&cfg, true);
        for f in &e_on {
            let p = &f.params.pose;
            let r = e_fl
                .iter()
                .find(|r| (r.params.pose.x - p.x).hypot(r.params.pose.y - p.y) < 1.0)
                .expect("the float engine found it");
            dpos.push((r.params.pose.x - p.x).hypot(r.params.pose.y - p.y));
            let (bf, br) = (f.blur_px.expect("fixed"), r.blur_px.expect("float"));
            dblur.push((bf - br).abs() / br);
        }
    }
    let pos = |v: &[(f64, f64)]| mean(&v.iter().map(|e| e.0).collect::<Vec<_>>());
    let scale = |v: &[(f64, f64)]| mean(&v.iter().map(|e| e.1).collect::<Vec<_>>());
    let max = |v: &[f64]| v.iter().copied().fold(0.0, f64::max);
    eprintln!(
        "fixed, blur 1.5: position {:.4} -> {:.4} px, diameter {:.4} -> {:.4} %; \
         vs float: max |dc| {:.4} px, max blur {:.4}",
        pos(&off),
        pos(&on),
        100.0 * scale(&off),
        100.0 * scale(&on),
        max(&dpos),
        max(&dblur)
    );
    assert!(on.len() >= 14);
    assert!(pos(&on) < 0.3 * pos(&off));
    assert!(scale(&on) < 0.15 * scale(&off));
    assert!(max(&dpos) < 0.01, "{dpos:?}");
    assert!(max(&dblur) < 0.02, "{dblur:?}");
}

/// Sharp frames: the firmware's gate keeps every fit bit for bit.
#[test]
fn the_firmware_keeps_sharp_fits() {
    for (seed, sigma) in [(0, 0.02), (2, 0.2)] {
        let cfg = scene(0.0, sigma, seed);
        let (e_on, _, fits) = run_fixed(&cfg, true);
        let (e_off, _, _) = run_fixed(&cfg, false);
        assert!(!e_on.is_empty());
        assert_eq!(fits, 0);
        assert_eq!(e_on, e_off, "seed {seed}, sigma {sigma}");
    }
}

/// Every accepted fit counts the refinement's, the junction's (twice: the
/// exact lines and the blurred ones) and the blur stage's whole work, on a
/// sharp marker (which the gate stops after its first pass) as on a
/// blurred one (which runs every trial); every blurred marker is refitted
/// with the blur, no sharp one is, and the junction moves none of these
/// untilted markers.
#[test]
fn accepted_fits_count_the_whole_work() {
    let (d0, d1) = (Length::from_num(24), Length::from_num(48));
    let cfg = PipelineConfig::new(320, 240, d0, d1, 16);
    let r = RefineConfig::for_diameters(d0, d1);
    let want = refine_work(&r).unwrap();
    let (j, b) = (
        junction_work(&JunctionConfig::for_s_max(r.s_max)),
        blur_work(&BlurConfig::for_s_max(r.s_max)),
    );
    assert_eq!(b.model_evals, 9);
    // The junction twice: the exact lines' and the blurred lines' (run
    // where the blur stage's fit wins, counted on every accepted fit).
    let evals = want.model_evals + 2 * j.model_evals + b.model_evals;
    let visits = want.pixel_visits + 2 * j.pixel_visits + b.pixel_visits;
    let mut accepted = [0usize; 2];
    for blur in [0.0, 1.5] {
        let scene = render(&SceneConfig {
            width: 320,
            height: 240,
            markers: 3,
            blur,
            sigma: 0.02,
            seed: 4,
            ..SceneConfig::default()
        });
        let mut p: Box<Pipeline<320, 136, 15, 64, 200>> = Box::new(Pipeline::new(cfg).unwrap());
        let mut out: Vec<Marker> = Vec::new();
        for row in scene.image.data.chunks_exact(320) {
            p.push_row(row, |m| out.push(*m)).unwrap();
        }
        assert_eq!(out.len(), scene.truth.len(), "blur {blur}");
        for m in &out {
            assert_eq!(m.fit.work.model_evals, evals, "blur {blur}");
            assert_eq!(m.fit.work.pixel_visits, visits, "blur {blur}");
            // Sharp: neither stage changes an untilted marker; blurred: the
            // blur stage's fit, whose blurred lines move nothing on an
            // untilted marker either.
            let moved = m.junction.moved_centre || m.junction.moved_theta;
            accepted[usize::from(blur > 0.0)] += usize::from(m.blur.accepted || moved);
            assert!(!moved, "blur {blur}: {:?}", m.junction);
        }
    }
    assert_eq!(accepted, [0, 3]);
}

/// The firmware's normal distribution (`normal_table`): at its 769 nodes
/// and between them, within `1e-7` of `libm`'s, exactly 0 / 1 / 0 beyond
/// `|z| = 6`.
#[test]
fn the_normal_table_matches_libm() {
    use quadmark_firmware::normal_table::normal_q30;
    let q = 2f64.powi(30);
    let mut worst: (f64, f64) = (0.0, 0.0);
    for k in -384 * 8..=384 * 8 {
        // Nodes every 8th step, the rest between them (1/512 apart).
        let z = f64::from(k) / 512.0;
        let (c, p) = normal_q30((z * q).round() as i64);
        let zr = ((z * q).round()) / q;
        let cdf = 0.5 * libm::erfc(-zr / std::f64::consts::SQRT_2);
        let pdf = (-0.5 * zr * zr).exp() / (2.0 * std::f64::consts::PI).sqrt();
        worst.0 = worst.0.max((c as f64 / q - cdf).abs());
        worst.1 = worst.1.max((p as f64 / q - pdf).abs());
    }
    eprintln!(
        "normal table: worst cdf {:.2e}, pdf {:.2e}",
        worst.0, worst.1
    );
    assert!(worst.0 < 1e-7 && worst.1 < 1e-7, "{worst:?}");
    assert_eq!(normal_q30(-(6 << 30)), (0, 0));
    assert_eq!(normal_q30(6 << 30), (1 << 30, 0));
    assert_eq!(normal_q30(i64::MIN), (0, 0));
    assert_eq!(normal_q30(i64::MAX), (1 << 30, 0));
}

/// A 3 px lens on the synthetic scenes' darker surround (reflectance 0.35
/// to 0.75 beyond the quiet zone): the footprint spreads it over the
/// whole quiet zone, and the stage's surround term keeps the ring's size.
/// Measured, fixed engine, 16 markers: mean diameter error 0.13 %, largest
/// 0.45 % (with the surround taken as white, as before the term: 0.93 % and
/// 2.08 %); the float engine 0.11 % and 0.36 %.
#[test]
fn a_strong_blur_over_a_dark_surround_keeps_the_ring_size() {
    let (mut fixed, mut float) = (vec![], vec![]);
    for seed in 0..2 {
        let cfg = scene(3.0, 0.02, seed);
        let (_, err, fits) = run_fixed(&cfg, true);
        assert!(
            usize::from(fits) >= err.len().saturating_sub(1),
            "{fits} of {}",
            err.len()
        );
        fixed.extend(err);
        float.extend(run(&cfg, true).1);
    }
    let scale: Vec<f64> = fixed.iter().map(|e| 100.0 * e.1).collect();
    let scale_fl: Vec<f64> = float.iter().map(|e| 100.0 * e.1).collect();
    let max = |v: &[f64]| v.iter().copied().fold(0.0, f64::max);
    eprintln!(
        "blur 3 px: fixed {} markers, diameter error mean {:.3} % max {:.3} %; float mean {:.3} % max {:.3} %",
        scale.len(),
        mean(&scale),
        max(&scale),
        mean(&scale_fl),
        max(&scale_fl)
    );
    assert!(scale.len() >= 14);
    assert!(mean(&scale) < 0.4, "{scale:?}");
    assert!(max(&scale) < 1.0, "{scale:?}");
    assert!((mean(&scale) - mean(&scale_fl)).abs() < 0.1);
}

/// Light falling off across the frame (by 0.8 from corner to corner, up to
/// 10 % across one of these markers) under a 1.5 px lens blur: a blurred
/// edge's half-level point moves toward the darker side, which the
/// gain-free model takes for a shift. The gains' score test frees the
/// light plane on most markers (measured: all 24), and both engines' mean
/// position errors fall below 0.4 times the gain-free ones (measured: fixed
/// 0.0442 -> 0.0112 px, f64 0.0427 -> 0.0106 px); the engines stay within
/// 0.02 px of each other (measured: 0.0097 px). Under an even light the
/// test leaves the gains at 0 (measured: on none of 16 blurred fits).
#[test]
fn a_light_gradient_under_blur_is_fitted_with_the_light_plane() {
    let (mut fx, mut fl) = ([vec![], vec![]], [vec![], vec![]]);
    let (mut gains, mut fits, mut dpos) = (0u16, 0u16, vec![]);
    for seed in 0..3 {
        let cfg = SceneConfig {
            light_gradient: 0.8,
            ..scene(1.5, 0.02, seed)
        };
        let img = render(&cfg);
        for (k, free) in [false, true].into_iter().enumerate() {
            let (est, st) = estimate_frame_fixed_with(&img.image, D.0, D.1, 64, |c| {
                if !free {
                    c.blur.gain_iters = 0;
                }
            })
            .expect("a 640x480 frame");
            fx[k].extend(errors(&est, &img.truth));
            let mut ec = EstimatorConfig::for_diameters(D.0, D.1);
            if !free {
                ec.blur.gain_iters = 0;
            }
            let efl = estimate_frame(&img.image, &ec);
            fl[k].extend(errors(&efl, &img.truth));
            if free {
                gains += st.blur_gains;
                fits += st.blur_fits;
                for f in &est {
                    let p = &f.params.pose;
                    if let Some(r) = efl
                        .iter()
                        .find(|r| (r.params.pose.x - p.x).hypot(r.params.pose.y - p.y) < 1.0)
                    {
                        dpos.push((r.params.pose.x - p.x).hypot(r.params.pose.y - p.y));
                    }
                }
            }
        }
    }
    let pos = |v: &[(f64, f64)]| mean(&v.iter().map(|e| e.0).collect::<Vec<_>>());
    let max = |v: &[f64]| v.iter().copied().fold(0.0, f64::max);
    eprintln!(
        "light 0.8, blur 1.5: fixed {:.4} -> {:.4} px, f64 {:.4} -> {:.4} px; \
         gains freed on {gains} of {fits} blurred fits; max |dc| {:.4} px over {}",
        pos(&fx[0]),
        pos(&fx[1]),
        pos(&fl[0]),
        pos(&fl[1]),
        max(&dpos),
        dpos.len()
    );
    assert!(fx[1].len() >= 22 && fl[1].len() >= 22);
    assert!(4 * gains >= 3 * fits && fits >= 20, "{gains} of {fits}");
    assert!(pos(&fx[1]) < 0.4 * pos(&fx[0]));
    assert!(pos(&fl[1]) < 0.4 * pos(&fl[0]));
    assert!(max(&dpos) < 0.02, "{dpos:?}");
    let (mut even, mut blurred) = (0u16, 0u16);
    for seed in 0..2 {
        let img = render(&scene(1.5, 0.02, seed));
        let (_, st) = estimate_frame_fixed_with(&img.image, D.0, D.1, 64, |_| {}).expect("a frame");
        even += st.blur_gains;
        blurred += st.blur_fits;
    }
    assert!(blurred >= 14 && even <= 1, "{even} of {blurred}");
}
