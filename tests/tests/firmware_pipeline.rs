//! The firmware pipeline end to end (rows in, poses out) against the truth
//! and the f64 reference on the same frames.

use quadmark_firmware::error::Error;
use quadmark_firmware::format::Length;
use quadmark_firmware::pipeline::{candidate_work, Pipeline, PipelineConfig};
use quadmark_host::fixed_engine::{estimate_frame_fixed, estimate_frame_fixed_with, to_estimate};
use quadmark_host::reference::estimator::{estimate_frame, EstimatorConfig};
use quadmark_host::synth::{render, SceneConfig};
use quadmark_tests::{assert_border_case, checkerboard, nearest};

type Small = Pipeline<320, 136, 15, 64, 200>;

fn config(w: u16, h: u16) -> PipelineConfig {
    PipelineConfig::new(w, h, Length::from_num(24), Length::from_num(48), 32)
}

fn scene(seed: u64, sigma: f64) -> quadmark_host::synth::Scene {
    render(&SceneConfig {
        width: 320,
        height: 240,
        markers: 4,
        clutter: 8,
        lookalikes: 3,
        sigma,
        seed,
        ..SceneConfig::default()
    })
}

/// Fixed-point and f64 engines on the same frames: every marker found by
/// both, the fixed-point pose within a hair of the float one. The bound
/// 2e-3 px is a tenth of the position CRLB at sigma = 0.05 for these sizes;
/// the observed p99 is near 2e-5 px (the model's fixed-point rounding).
#[test]
fn fixed_point_engine_agrees_with_the_float_reference() {
    let (mut dx, mut dth, mut dd) = (Vec::new(), Vec::new(), Vec::new());
    for seed in 0..2 {
        let s = scene(seed, 0.05);
        let (fixed, stats) = estimate_frame_fixed(&s.image, 24.0, 48.0, 32).unwrap();
        let float = estimate_frame(&s.image, &EstimatorConfig::for_diameters(24.0, 48.0));
        assert_eq!(fixed.len(), s.truth.len(), "seed {seed}: {stats:?}");
        assert_eq!(float.len(), s.truth.len());
        for t in &s.truth {
            let (f, pos, rot, scale) = nearest(t, &fixed).expect("fixed found it");
            let (r, ..) = nearest(t, &float).expect("float found it");
            assert!(
                pos < 0.05 && rot < 0.5 && scale < 0.005,
                "{pos} {rot} {scale}"
            );
            let (pf, pr) = (&f.params.pose, &r.params.pose);
            dx.push((pf.x - pr.x).hypot(pf.y - pr.y));
            let d = (pf.theta_deg() - pr.theta_deg()).rem_euclid(180.0);
            dth.push(d.min(180.0 - d));
            dd.push((pf.diameter() - pr.diameter()).abs());
        }
    }
    let max = |v: &[f64]| v.iter().copied().fold(0.0, f64::max);
    eprintln!(
        "fixed vs float: max |dx| {:.2e} px, |dtheta| {:.2e} deg, |dd| {:.2e} px",
        max(&dx),
        max(&dth),
        max(&dd)
    );
    assert!(max(&dx) < 2e-3 && max(&dth) < 0.02 && max(&dd) < 2e-3);
}

#[test]
fn markers_are_emitted_while_the_frame_streams_in() {
    let s = scene(1, 0.05);
    let mut p: Box<Small> = Box::new(Pipeline::new(config(320, 240)).unwrap());
    let mut seen = Vec::new();
    for (k, row) in s.image.data.chunks_exact(320).enumerate() {
        p.push_row(row, |m| seen.push((k, to_estimate(m)))).unwrap();
    }
    assert_eq!(seen.len(), s.truth.len());
    let extent = config(320, 240).extent().unwrap() as usize;
    for (row, e) in &seen {
        // Emitted right after the rows of its box arrived, not at frame end.
        let band = e.params.pose.y.floor() as usize;
        assert!(
            *row <= band + extent + 2 || *row == 239,
            "row {row}, band {band}"
        );
    }
    assert!(
        seen.iter().any(|(row, _)| *row < 200),
        "some marker before the end"
    );
}

#[test]
fn bad_rows_are_refused_and_the_frame_goes_on() {
    let mut p: Box<Small> = Box::new(Pipeline::new(config(160, 120)).unwrap());
    let row = vec![128u8; 160];
    assert_eq!(
        p.push_row(&row[..100], |_| {}),
        Err(Error::RowLength {
            expected: 160,
            got: 100
        })
    );
    assert_eq!(
        p.push_row(&[0u8; 161], |_| {}),
        Err(Error::RowLength {
            expected: 160,
            got: 161
        })
    );
    for _ in 0..120 {
        p.push_row(&row, |_| panic!("no marker in a flat frame"))
            .unwrap();
    }
    assert_eq!(p.push_row(&row, |_| {}), Err(Error::TooManyRows));
    assert_eq!(p.stats().rows, 120);
    p.reset();
    assert_eq!(p.stats().rows, 0);
}

#[test]
fn flat_frames_at_the_extremes_cost_no_estimate() {
    for v in [0u8, 255] {
        let mut p: Box<Small> = Box::new(Pipeline::new(config(160, 120)).unwrap());
        for _ in 0..120 {
            p.push_row(&[v; 160], |_| panic!("no marker")).unwrap();
        }
        assert_eq!(p.stats().estimated, 0);
        assert_eq!(p.detect_work(), p.detect_work_bound());
    }
}

#[test]
fn the_estimate_budget_bounds_the_work() {
    let per = candidate_work(&config(200, 150)).unwrap();
    // A checkerboard: dozens of look-alike crossings. They pass the grid
    // screen (they are saddles) but not the scale ladder's start (no ring
    // and quiet zone around them): none takes a place in the budget or
    // costs a refinement.
    let (w, h) = (200usize, 150usize);
    let img = checkerboard(w, h).data;
    let mut cfg = config(200, 150);
    cfg.max_estimates = 5;
    let mut p: Box<Small> = Box::new(Pipeline::new(cfg).unwrap());
    for row in img.chunks_exact(w) {
        p.push_row(row, |_| panic!("a checkerboard holds no marker"))
            .unwrap();
    }
    let st = p.stats();
    assert_eq!((st.estimated, st.over_budget), (0, 0), "{st:?}");
    assert!(st.screened > 10, "{st:?}");
    // Every candidate is screened by one grid search (none when its window
    // leaves the frame) and, where that passes, one scale ladder.
    let all = u32::from(st.screened);
    assert!(st.grid_evals <= all * per.grid_evals, "{st:?}");
    assert_eq!(st.grid_evals % per.grid_evals, 0, "{st:?}");
    assert!(st.grid_evals >= 10 * per.grid_evals, "{st:?}");
    assert!(st.model_evals <= all * per.scale.0, "{st:?}");
    // Four markers and a budget of 2: the first two that pass the screens
    // are estimated (and reported), the others counted over the budget.
    let s = scene(3, 0.05);
    let mut cfg = config(320, 240);
    cfg.max_estimates = 2;
    let mut p: Box<Small> = Box::new(Pipeline::new(cfg).unwrap());
    let mut reported = 0;
    for row in s.image.data.chunks_exact(320) {
        p.push_row(row, |_| reported += 1).unwrap();
    }
    let st = p.stats();
    assert_eq!(s.truth.len(), 4);
    assert_eq!((st.estimated, reported), (2, 2), "{st:?}");
    assert_eq!(st.over_budget, 2, "{st:?}");
    let passed = u32::from(st.estimated + st.over_budget + st.screened);
    assert!(
        st.model_evals <= passed * per.scale.0 + 2 * (per.refine.0 + per.junction.0 + per.blur.0),
        "{st:?}"
    );
}

#[test]
fn configurations_the_buffers_cannot_hold_are_refused() {
    // A ring too short for the boxes of 48 px markers.
    assert!(Pipeline::<320, 40, 9, 64, 200>::new(config(320, 240)).is_err());
    // A frame wider than the buffers.
    assert!(Pipeline::<320, 136, 9, 64, 200>::new(config(321, 240)).is_err());
}

fn one_marker(
    x: f64,
    y: f64,
    c: quadmark_host::reference::model::Contrast,
    sigma: f64,
) -> (
    quadmark_host::reference::model::Params,
    quadmark_host::gray::Gray8,
) {
    use quadmark_host::reference::model::{Params, Pose};
    use rand::SeedableRng;
    let t = Params {
        pose: Pose {
            x,
            y,
            theta: 0.4,
            sx: 18.0,
            sy: 18.0,
        },
        contrast: c,
    };
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
    let img = quadmark_host::synth::render_single(&mut rng, &t, 81, 81, sigma);
    (t, img)
}

/// Border cuts behave as the reference documents: measured on the visible
/// pixels while enough of the mask is in the frame, otherwise not reported;
/// never a wrong pose.
#[test]
fn border_cut_and_clipped_markers_match_the_reference_behaviour() {
    use quadmark_host::reference::model::Contrast;
    let c = Contrast {
        xb: 0.05,
        yb: 0.1,
        xw: 0.95,
        yw: 0.9,
    };
    for (x, expect) in [(12.3, true), (6.2, true), (3.0, false), (-3.0, false)] {
        let (t, img) = one_marker(x, 40.6, c, 0.02);
        let (found, _) = estimate_frame_fixed(&img, 24.0, 48.0, 8).unwrap();
        assert_border_case(x, expect, &t, &found);
    }
    let hard = Contrast {
        xb: 0.3,
        yb: 0.0,
        xw: 0.7,
        yw: 1.0,
    };
    let (t, img) = one_marker(40.4, 39.7, hard, 0.05);
    let (found, _) = estimate_frame_fixed(&img, 24.0, 48.0, 8).unwrap();
    let (_, pos, rot, scale) = nearest(&t, &found).expect("clipped marker found");
    assert!(
        pos < 0.05 && rot < 0.5 && scale < 0.005,
        "{pos} {rot} {scale}"
    );
}

/// A dim marker (a corner of the frame where the light falls off, a print
/// in shadow) is reported by both engines while its fitted contrast `yw -
/// yb` reaches the floor of 0.08 of full scale (20.4 grey levels); below
/// it neither reports it, however well it fits (the one at 0.075 of full
/// scale fits with `r2` 0.997 at 18.8 levels; the detector's threshold
/// sees nothing below about 0.07). Before the floor was lowered from 0.15,
/// the 33-level marker here was lost.
#[test]
fn dim_markers_are_reported_down_to_the_contrast_floor() {
    use quadmark_host::reference::model::Contrast;
    for (span, expect) in [(0.13, true), (0.09, true), (0.075, false)] {
        let c = Contrast {
            xb: 0.05,
            yb: 0.05,
            xw: 0.95,
            yw: 0.05 + span,
        };
        let (t, img) = one_marker(40.4, 39.7, c, 0.05);
        let (fixed, _) = estimate_frame_fixed(&img, 24.0, 48.0, 8).unwrap();
        let float = estimate_frame(&img, &EstimatorConfig::for_diameters(24.0, 48.0));
        for (name, found) in [("fixed", &fixed), ("float", &float)] {
            let hit = nearest(&t, found);
            if expect {
                let (_, pos, rot, scale) = hit.unwrap_or_else(|| panic!("{name}: {span} lost"));
                // Noise sigma 0.05 on a step of `span`: the position CRLB
                // grows as 1 / span, about 0.01 px at 0.13 here.
                assert!(
                    pos < 0.06 && rot < 1.0 && scale < 0.01,
                    "{name} {span}: {pos} {rot} {scale}"
                );
            } else {
                assert!(hit.is_none(), "{name}: {span} reported");
            }
        }
        // The floor is what decides: without it the faintest one is found
        // too, and with the old 0.15 the 33-level one is not.
        let with_floor = |levels: f64| {
            estimate_frame_fixed_with(&img, 24.0, 48.0, 8, |cfg| {
                cfg.accept.min_contrast = quadmark_firmware::format::Level::from_num(levels);
            })
            .unwrap()
            .0
        };
        assert!(nearest(&t, &with_floor(0.0)).is_some(), "{span}");
        assert_eq!(
            nearest(&t, &with_floor(38.25)).is_some(),
            span > 0.15,
            "{span}"
        );
    }
}

/// A frame of heavy noise (sigma 0.2) with clutter. With the fixed
/// threshold (0.6) the noise makes dozens of detector candidates; the grid
/// screen turns them away before they spend the estimate budget, so the
/// markers low in the frame (whose bands come last) are still estimated
/// with a small budget. The default threshold follows the noise: it rises
/// above 1 and most of those candidates never appear, and every marker is
/// found all the same.
#[test]
fn noise_candidates_do_not_exhaust_the_budget() {
    let mut fixed_candidates = 0;
    for adaptive in [false, true] {
        let mut found = 0;
        let mut truth = 0;
        let mut screened = 0;
        let mut candidates = 0;
        for seed in [6u64, 7] {
            let s = render(&SceneConfig {
                markers: 8,
                clutter: 20,
                lookalikes: 8,
                sigma: 0.2,
                seed,
                ..SceneConfig::default()
            });
            let (est, st) = estimate_frame_fixed_with(&s.image, 20.0, 56.0, 24, |c| {
                if !adaptive {
                    c.detect.adaptive = None;
                }
            })
            .unwrap();
            assert!(st.estimated <= 24, "{st:?}");
            screened += st.screened;
            candidates +=
                u32::from(st.estimated) + u32::from(st.screened) + u32::from(st.duplicates);
            truth += s.truth.len();
            found += s
                .truth
                .iter()
                .filter(|t| nearest(t, &est).is_some_and(|(_, pos, ..)| pos < 0.5))
                .count();
            assert!(
                est.iter()
                    .all(|e| s.truth.iter().any(|t| (t.pose.x - e.params.pose.x)
                        .hypot(t.pose.y - e.params.pose.y)
                        < 2.0)),
                "false positive"
            );
        }
        eprintln!("adaptive {adaptive}: {candidates} candidates, {screened} screened");
        if adaptive {
            // 93 against 265 on these two frames (38 against 181 with the
            // inner circle alone: the outer one adds the noise's wider
            // saddles and the sector lines' ends).
            assert!(5 * candidates < 2 * fixed_candidates, "{candidates}");
        } else {
            assert!(screened > 20, "{screened}");
            fixed_candidates = candidates;
        }
        assert_eq!(found, truth);
    }
}

/// The top of the documented diameter range: markers of 80–94 px with the
/// pipeline configured for 16–96 px (refinement boxes of 159 px, a ring of
/// 162 rows) are found and measured to a small fraction of a pixel.
#[test]
fn large_markers_up_to_96_px_are_measured() {
    let s = render(&SceneConfig {
        width: 320,
        height: 240,
        markers: 2,
        d_min: 80.0,
        d_max: 94.0,
        sigma: 0.05,
        seed: 5,
        ..SceneConfig::default()
    });
    assert!(!s.truth.is_empty());
    let (fixed, stats) = estimate_frame_fixed(&s.image, 16.0, 96.0, 32).unwrap();
    assert_eq!(fixed.len(), s.truth.len(), "{stats:?}");
    for t in &s.truth {
        let (_, pos, rot, scale) = nearest(t, &fixed).expect("found");
        eprintln!(
            "d {:.1}: {pos:.4} px {rot:.3} deg {scale:.5}",
            t.pose.diameter()
        );
        assert!(
            pos < 0.02 && rot < 0.1 && scale < 0.002,
            "d {:.1}: {pos} px {rot} deg {scale}",
            t.pose.diameter()
        );
    }
}

/// Candidates on a reported marker's ring or quiet-zone edge (inside its
/// mask disk, 1.3 of the smaller semi-axis) are repeats: skipped before any
/// work, counted, and no marker is lost or added. The bench frame has 26
/// candidates at 0.64 to 0.74 semi-axes from a centre: the ends of the
/// sector lines, where the outer circle sees the white sector, the black
/// ring and the white quiet zone as four alternating regions (3 of them
/// with the inner circle alone). Those below their marker's centre come
/// after it (repeats); those above come first and are shadowed by their
/// stronger centre, in a later band and within `min(0.45 d_max, 1.3
/// d_min)`: neither costs
/// a grid search.
#[test]
fn ring_candidates_of_reported_markers_cost_nothing() {
    let s = render(&SceneConfig {
        markers: 8,
        clutter: 10,
        lookalikes: 4,
        seed: 11,
        ..SceneConfig::default()
    });
    let (fixed, stats) = estimate_frame_fixed(&s.image, 24.0, 48.0, 64).unwrap();
    let float = estimate_frame(&s.image, &EstimatorConfig::for_diameters(24.0, 48.0));
    assert_eq!(fixed.len(), s.truth.len(), "{stats:?}");
    assert_eq!(float.len(), s.truth.len());
    assert!(stats.duplicates >= 3, "{stats:?}");
    for t in &s.truth {
        let (_, pos, ..) = nearest(t, &fixed).expect("fixed found it");
        assert!(pos < 0.1, "{pos}");
    }
    assert!(stats.shadowed >= 8, "{stats:?}");
    // Every candidate is accounted for: estimated, screened, a repeat or
    // shadowed; only the first two cost a grid search.
    assert_eq!(
        u32::from(stats.estimated)
            + u32::from(stats.screened)
            + u32::from(stats.duplicates)
            + u32::from(stats.shadowed),
        38,
        "{stats:?}"
    );
    let per = candidate_work(&PipelineConfig::new(
        640,
        480,
        Length::from_num(24),
        Length::from_num(48),
        64,
    ))
    .unwrap();
    assert!(
        stats.grid_evals <= u32::from(stats.estimated + stats.screened) * per.grid_evals,
        "{stats:?}"
    );
}

/// Under a heavy motion blur a marker's smeared centre answers the detector
/// more weakly than the two ends of a sector line along the smear, which
/// stand about symmetrically about it; one of them, in a later band and more
/// than twice as strong, would shadow the centre, and then fail its own
/// screen: the marker was lost (2 of the robustness scene's 80, frames 6 and
/// 9, which the reference found). A candidate with such a pair about it is
/// estimated: every marker of those frames is found, by both engines.
#[test]
fn a_smeared_centre_between_its_line_ends_is_not_shadowed() {
    for seed in [6, 9] {
        let s = render(&SceneConfig {
            markers: 8,
            clutter: 20,
            lookalikes: 8,
            sigma: 0.05,
            motion_blur: 8.0,
            motion_angle: 30f64.to_radians(),
            seed,
            ..SceneConfig::default()
        });
        let (fixed, stats) = estimate_frame_fixed(&s.image, 20.0, 56.0, 64).unwrap();
        let float = estimate_frame(&s.image, &EstimatorConfig::for_diameters(20.0, 56.0));
        for t in &s.truth {
            let (_, pos, ..) = nearest(t, &fixed).expect("fixed found it");
            assert!(pos < 0.1, "seed {seed}: {pos} px, {stats:?}");
            let (_, pos, ..) = nearest(t, &float).expect("float found it");
            assert!(pos < 0.1, "seed {seed}: float {pos} px");
        }
        assert_eq!(fixed.len(), s.truth.len(), "seed {seed}: {stats:?}");
        // The rule still shadows the sector lines' ends above the centres.
        assert!(stats.shadowed >= 3, "seed {seed}: {stats:?}");
    }
}

/// The host keeps one pipeline per thread and resets it for the next frame
/// of the same geometry: a frame's results do not depend on the frames
/// before it, nor on whether the pipeline was built for it or reused.
#[test]
fn a_reused_pipeline_gives_what_a_fresh_one_gives() {
    let (a, b) = (scene(5, 0.05), scene(6, 0.2));
    let fresh = |img: &quadmark_host::gray::Gray8| {
        let img = img.clone();
        // A new thread: its pipeline is built for this frame.
        std::thread::spawn(move || estimate_frame_fixed(&img, 24.0, 48.0, 32).unwrap())
            .join()
            .unwrap()
    };
    let (fa, fb) = (fresh(&a.image), fresh(&b.image));
    assert!(!fa.0.is_empty() && !fb.0.is_empty());
    for img in [&a.image, &b.image, &a.image, &b.image] {
        let got = estimate_frame_fixed(img, 24.0, 48.0, 32).unwrap();
        let want = if std::ptr::eq(img, &a.image) {
            &fa
        } else {
            &fb
        };
        assert_eq!(got.0.len(), want.0.len());
        for (g, w) in got.0.iter().zip(&want.0) {
            assert_eq!(g.params, w.params);
            assert_eq!(g.l2, w.l2);
        }
        assert_eq!(format!("{:?}", got.1), format!("{:?}", want.1));
    }
    // Another geometry and another diameter range in between: rebuilt.
    let small = quadmark_host::gray::Gray8::filled(64, 48, 128);
    assert!(estimate_frame_fixed(&small, 16.0, 32.0, 8)
        .unwrap()
        .0
        .is_empty());
    let again = estimate_frame_fixed(&a.image, 24.0, 48.0, 32).unwrap();
    assert_eq!(again.0.len(), fa.0.len());
}

/// The robustness scenes of foreshortened markers (`sy / sx` down to 0.5,
/// with clutter and look-alikes) in which the scale ladder's former
/// criterion, the least mean squared residual, lost 4 of 32 markers: the
/// grid's angle is up to 10 degrees off, and on the `v` wedge of such a
/// marker a rung so large that it sees mostly flat background scored
/// better than the right one. With the highest `r2` both engines find
/// every marker, with its shape, and nothing else.
#[test]
fn foreshortened_markers_are_found_with_their_shape() {
    for seed in [0u64, 4, 5, 7] {
        let s = render(&SceneConfig {
            markers: 8,
            clutter: 20,
            lookalikes: 8,
            aniso: 0.5,
            sigma: 0.05,
            seed,
            ..SceneConfig::default()
        });
        let (fixed, stats) = estimate_frame_fixed(&s.image, 20.0, 56.0, 64).unwrap();
        let float = estimate_frame(&s.image, &EstimatorConfig::for_diameters(20.0, 56.0));
        for (engine, found) in [("fixed", &fixed), ("float", &float)] {
            for t in &s.truth {
                let (e, pos, rot, scale) = nearest(t, found)
                    .unwrap_or_else(|| panic!("{engine} seed {seed}: {t:?} lost ({stats:?})"));
                let (p, q) = (&e.params.pose, &t.pose);
                assert!(
                    pos < 0.05 && rot < 0.5 && scale < 0.005,
                    "{engine} seed {seed}: {pos} {rot} {scale}"
                );
                assert!(
                    (p.sy / p.sx - q.sy / q.sx).abs() < 0.01,
                    "{engine} {p:?} {q:?}"
                );
            }
            assert_eq!(
                found.len(),
                s.truth.len(),
                "{engine} seed {seed}: false positive"
            );
        }
    }
}

/// Ring-less look-alikes (2 x 2 checkerboards and sector disks) that the
/// marker model fits with `r2` above the acceptance threshold are turned
/// away by the ring test alone: their ring contrast on the sectors' scale
/// stays below 0.6 while every marker's is near 1. The scene is the one in
/// which such a fit (r2 0.515) was reported before the test existed.
/// The start's ring contrast, the screen before the refinement, is the
/// reference's statistic at the start's pose; every marker's start is above
/// 0.8, and of the other candidates that pass the start's `r2` screen most
/// (4 of 7) are turned away by the ring screen and cost no refinement.
#[test]
fn look_alikes_that_fit_well_fail_the_ring_test() {
    use quadmark_firmware::capture::{RowRing, Window};
    use quadmark_firmware::detect::Detector;
    use quadmark_firmware::grid::Grid;
    use quadmark_firmware::refine::refine;
    use quadmark_firmware::scale::{search_scale, ScaleSeed};
    use quadmark_host::fixed_engine::params_from_fixed;
    use quadmark_host::gray::Gray8;
    use quadmark_host::reference::estimator::ring_contrast;
    use quadmark_host::reference::refine::ImageView;
    struct Frame<'a>(&'a Gray8);
    impl Window for Frame<'_> {
        fn sample(&self, x: i32, y: i32) -> Option<u8> {
            self.0.get(i64::from(x), i64::from(y))
        }
    }
    let s = render(&SceneConfig {
        markers: 8,
        clutter: 20,
        lookalikes: 8,
        aniso: 0.4,
        sigma: 0.05,
        seed: 3,
        ..SceneConfig::default()
    });
    let cfg = PipelineConfig::new(640, 480, Length::from_num(20), Length::from_num(56), 64);
    let mut det: Box<Detector<640, 15, 1000>> =
        Box::new(Detector::new(640, 480, cfg.detect).unwrap());
    let mut ring: Box<RowRing<640, 16>> = Box::new(RowRing::new(640).unwrap());
    for row in s.image.data.chunks_exact(640) {
        ring.push(row).unwrap();
        det.push_row(&*ring).unwrap();
    }
    let mut grid: Box<Grid<700>> = Box::new(Grid::new(cfg.grid).unwrap());
    let w = Frame(&s.image);
    let pix = s.image.to_f64();
    let (mut good_fits, mut markers, mut passed, mut screened) = (0, 0, 0, 0);
    for c in det.candidates() {
        let (x, y) = (c.x.to_num::<f64>(), c.y.to_num::<f64>());
        let marker = s
            .truth
            .iter()
            .any(|t| (t.pose.x - x).hypot(t.pose.y - y) < 3.0);
        let Some(g) = grid.search(&w, c.x, c.y).unwrap() else {
            continue;
        };
        let Ok(st) = search_scale(&w, &ScaleSeed::from(&g), &cfg.scale) else {
            continue;
        };
        let view = ImageView {
            pix: &pix,
            width: 640,
            height: 480,
        };
        // The start's ring contrast (the screen before the refinement) is
        // the reference's statistic at the start's pose, where the start
        // fits with an `r2` of at least the grid's screen.
        let start_ring = st.ring.to_num::<f64>();
        let start_ref = ring_contrast(&view, &params_from_fixed(&st.params));
        assert!(
            st.r2 < cfg.accept.min_screen_r2 || (start_ring - start_ref).abs() < 0.03,
            "start at ({x}, {y}): {start_ring} {start_ref}, r2 {}",
            st.r2
        );
        if marker {
            assert!(
                start_ring > 0.8,
                "marker at ({x}, {y}): start ring {start_ring}"
            );
        } else if st.r2 >= cfg.accept.min_screen_r2 {
            passed += 1;
            screened += usize::from(st.ring < cfg.accept.min_screen_ring);
        }
        let Ok(f) = refine(&w, &st.params, &cfg.refine) else {
            continue;
        };
        let ring = f.ring.to_num::<f64>();
        // The reference's statistic at the same pose: the same to 0.01 (the
        // clear-pixel sets differ only at the thresholds; 0.005 observed).
        let ring_ref = ring_contrast(&view, &params_from_fixed(&f.params));
        // On fits the screens would pass (a clutter object fitted with r2
        // 0.07 differs by 0.031: no edge of its model is on the image, so
        // many pixels lie at the clear-pixel thresholds).
        assert!(
            f.r2 < cfg.accept.min_screen_r2 || (ring - ring_ref).abs() < 0.03,
            "({x}, {y}): {ring} {ring_ref}, r2 {}",
            f.r2
        );
        if marker {
            markers += 1;
            assert!(ring > 0.9, "marker at ({x}, {y}): ring {ring}");
        } else if f.r2 >= cfg.accept.min_r2 {
            good_fits += 1;
            assert!(
                f.ring < cfg.accept.min_ring,
                "look-alike at ({x}, {y}): ring {ring}"
            );
            assert!(ring < 0.55, "({x}, {y}): ring {ring}");
        }
    }
    eprintln!("{passed} others pass the r2 screen, {screened} of them the ring screen");
    assert!(markers >= 8, "{markers}");
    // Most of them never reach the refinement in the pipeline.
    assert!(screened * 2 > passed, "{screened} of {passed}");
    assert!(
        good_fits >= 1,
        "no look-alike fits well: the test tests nothing"
    );
}

/// Large markers at the grid's worst angle (10 degrees from either of its
/// 20 degree steps): the refinement turns them the whole way. With the 6
/// iterations that suffice up to 64 px, a 96 px marker kept 2 degrees of
/// its start error (70 times its std); the count now follows the
/// configuration's largest diameter (`refine::gn_iters_for`).
#[test]
fn large_markers_at_the_worst_start_angle_converge() {
    use quadmark_host::reference::model::{Contrast, Params, Pose};
    use quadmark_host::synth::render_single;
    use rand::SeedableRng;
    for (k, d) in [80.0f64, 88.0, 96.0].into_iter().enumerate() {
        for theta in [10.0f64, 50.3, 129.7] {
            let truth = Params {
                pose: Pose {
                    x: 70.3 + 0.1 * k as f64,
                    y: 69.8,
                    theta: theta.to_radians(),
                    sx: d / 2.0,
                    sy: d / 2.0,
                },
                contrast: Contrast {
                    xb: 0.05,
                    yb: 0.1,
                    xw: 0.95,
                    yw: 0.9,
                },
            };
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(k as u64);
            let img = render_single(&mut rng, &truth, 141, 141, 0.05);
            let (fixed, stats) = estimate_frame_fixed(&img, 16.0, 96.0, 8).unwrap();
            let (_, pos, rot, scale) = nearest(&truth, &fixed)
                .unwrap_or_else(|| panic!("d {d} theta {theta}: not found ({stats:?})"));
            assert!(
                pos < 0.02 && rot < 0.15 && scale < 0.002,
                "d {d} theta {theta}: {pos} px {rot} deg {scale}"
            );
        }
    }
}

/// Foreshortened markers at the ends of the diameter range (24–48 px): a
/// small one whose short semi-axis lies below the old bound `0.4 d_min` is
/// measured; a large one whose long semi-axis exceeds `0.6 d_max` (which
/// sizes the fit box) is turned away by both engines, where the firmware
/// used to report it held on the bound with its scale 3–4 % off.
#[test]
fn foreshortened_markers_at_the_range_ends_are_measured_or_refused() {
    use quadmark_host::reference::model::{Contrast, Params, Pose};
    use quadmark_host::synth::render_single;
    use rand::SeedableRng;
    let c = Contrast {
        xb: 0.05,
        yb: 0.1,
        xw: 0.95,
        yw: 0.9,
    };
    let cfg = EstimatorConfig::for_diameters(24.0, 48.0);
    for (k, (d, ratio, theta)) in [
        (24.5f64, 0.45f64, 20.0f64),
        (25.0, 0.5, 75.0),
        (47.0, 0.5, 10.0),
        (46.0, 0.55, 130.0),
    ]
    .into_iter()
    .enumerate()
    {
        let sx = d / (1.0 + ratio);
        let truth = Params {
            pose: Pose {
                x: 50.3,
                y: 49.8,
                theta: theta.to_radians(),
                sx,
                sy: d - sx,
            },
            contrast: c,
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(k as u64);
        let img = render_single(&mut rng, &truth, 101, 101, 0.05);
        let (fixed, _) = estimate_frame_fixed(&img, 24.0, 48.0, 8).unwrap();
        let float = estimate_frame(&img, &cfg);
        for (engine, found) in [("fixed", &fixed), ("float", &float)] {
            let hit = nearest(&truth, found).filter(|h| h.1 < 2.0);
            if sx < 0.6 * 48.0 {
                let (_, pos, _, scale) =
                    hit.unwrap_or_else(|| panic!("{engine}: d {d} ratio {ratio} not found"));
                assert!(
                    pos < 0.05 && scale < 0.005,
                    "{engine}: d {d} ratio {ratio}: {pos} px, scale {scale}"
                );
            } else {
                assert!(
                    hit.is_none(),
                    "{engine}: d {d} ratio {ratio} (sx {sx:.1} > 28.8) reported"
                );
            }
        }
    }
}

/// One marker alone in a window, the bench's (`tools/benches`, `one marker`:
/// the same seeds, poses, contrasts and noise): its sector lines' ends
/// (found by the detector's outer circle) are repeats or shadowed, so the
/// marker costs exactly one grid search, however large; with the
/// suppression off, the ends above the centre cost a grid search (and a
/// scale ladder) each. The shadow radius is `min(0.45 d_max, 1.3 d_min)`.
#[test]
fn a_lone_marker_costs_one_grid_search() {
    let cfg = PipelineConfig::new(75, 75, Length::from_num(24), Length::from_num(48), 8);
    assert!(
        (cfg.shadow.to_num::<f64>() - 21.6).abs() < 1e-3,
        "{}",
        cfg.shadow
    );
    let narrow = PipelineConfig::new(640, 480, Length::from_num(16), Length::from_num(96), 8);
    assert!(
        (narrow.shadow.to_num::<f64>() - 20.8).abs() < 1e-3,
        "{}",
        narrow.shadow
    );
    let per = candidate_work(&cfg).unwrap();
    let (mut extra, mut shadowed) = (0, 0);
    for d in [24.0, 36.0, 48.0, 56.0] {
        let (_, img) = quadmark_host::synth::single_window(d, 0.2);
        let (found, st) = estimate_frame_fixed(&img, 24.0, 48.0, 8).unwrap();
        assert_eq!(found.len(), 1, "d {d}: {st:?}");
        assert_eq!(st.grid_evals, per.grid_evals, "d {d}: {st:?}");
        shadowed += st.shadowed;
        let (_, off) = estimate_frame_fixed_with(&img, 24.0, 48.0, 8, |c| {
            c.shadow = Length::ZERO;
        })
        .unwrap();
        assert_eq!(off.shadowed, 0);
        extra += off.grid_evals / per.grid_evals - 1;
    }
    eprintln!("{shadowed} shadowed; {extra} more grid searches without the suppression");
    assert!(shadowed >= 2 && extra >= 2, "{shadowed} {extra}");
}

proptest::proptest! {
    #![proptest_config(proptest::test_runner::Config {
        cases: 48,
        rng_seed: proptest::test_runner::RngSeed::Fixed(0x7175_6164),
        failure_persistence: None,
        ..proptest::test_runner::Config::default()
    })]

    /// Random single markers under random camera conditions (26–46 px,
    /// foreshortened to `sy / sx >= 0.7`, noise sigma 0.01–0.1, no lens
    /// blur or one of 0.6–2 px, light fall-off up to 0.5; the contrast and
    /// the pose from the renderer's seed): both engines find the one marker
    /// within 0.2 px of the truth. Sharp, the fixed-point pose lies within
    /// 0.75 of the float reference's own standard error of the float one;
    /// blurred, within 0.1 px (centre and diameter) and 0.3 degrees: there
    /// the junction stage's move, the blur stage's acceptance and its
    /// gains' score test are threshold decisions that can fall apart
    /// between the engines (PARITY.md, FD-11 and FD-12), and the blur
    /// stage's trials leave some low-noise fits short of convergence, each
    /// engine at its own point. Measured on 400 cases of this seed: sharp,
    /// at most 0.46 / 0.40 / 0.40 std in position / angle / diameter (0.007
    /// px); blurred, at most 0.055 px, 0.13 degrees and 0.056 px in diameter
    /// (2.5 / 0.41 / 1.4 std; before the light plane of the blur stage 0.14
    /// px, 0.13 degrees and 0.12 px, 8.4 / 0.41 / 4.9 std, where the light
    /// fell off by 0.1–0.5 under a blur of 1–1.7 px). The fixed seed keeps
    /// the cases the same from run to run.
    #[test]
    fn random_markers_agree_with_the_float_reference(
        seed in 0u64..1 << 32,
        d in 26.0f64..46.0,
        aniso in 0.0f64..0.3,
        sigma in 0.01f64..0.1,
        blur in proptest::prop_oneof![proptest::strategy::Just(0.0), 0.6f64..2.0],
        light in 0.0f64..0.5,
    ) {
        let s = render(&SceneConfig {
            width: 100,
            height: 100,
            markers: 1,
            d_min: d,
            d_max: d + 0.01,
            aniso,
            sigma,
            blur,
            light_gradient: light,
            clutter: 0,
            lookalikes: 0,
            seed,
            ..SceneConfig::default()
        });
        proptest::prop_assume!(s.truth.len() == 1);
        let t = &s.truth[0];
        let (fixed, stats) = estimate_frame_fixed(&s.image, 24.0, 48.0, 8).unwrap();
        let float = estimate_frame(&s.image, &EstimatorConfig::for_diameters(24.0, 48.0));
        proptest::prop_assert_eq!(fixed.len(), 1, "{:?}", stats);
        proptest::prop_assert_eq!(float.len(), 1);
        let (f, pos_f, ..) = nearest(t, &fixed).unwrap();
        let (r, pos_r, ..) = nearest(t, &float).unwrap();
        proptest::prop_assert!(pos_f < 0.2 && pos_r < 0.2, "{} {}", pos_f, pos_r);
        let std = r.std.unwrap();
        let (pf, pr) = (&f.params.pose, &r.params.pose);
        let dc = (pf.x - pr.x).hypot(pf.y - pr.y);
        let dth = (pf.theta_deg() - pr.theta_deg()).rem_euclid(180.0);
        let dth = dth.min(180.0 - dth);
        let dd = (pf.diameter() - pr.diameter()).abs();
        if blur == 0.0 {
            proptest::prop_assert!(dc <= 0.75 * std.x.hypot(std.y) + 1e-3, "centre {} {:?}", dc, std);
            proptest::prop_assert!(dth <= 0.75 * std.theta_deg + 0.01, "angle {} {:?}", dth, std);
            proptest::prop_assert!(dd <= 0.75 * std.d + 1e-3, "diameter {} {:?}", dd, std);
        } else {
            proptest::prop_assert!(dc <= 0.1 && dd <= 0.1 && dth <= 0.3, "{} px {} px {} deg", dc, dd, dth);
        }
    }
}
