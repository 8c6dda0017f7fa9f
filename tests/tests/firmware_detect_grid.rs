//! The firmware's detect and grid stages (fixed point, streaming) against the
//! f64 reference (`quadmark_host::reference::{detect, grid}`).
//!
//! Run with `--nocapture` to see the statistics each test prints.

use quadmark_firmware::capture::RowRing;
use quadmark_firmware::capture::Window;
use quadmark_firmware::detect::{Candidate, DetectConfig as FwDetectConfig, DetectWork, Detector};
use quadmark_firmware::format::{Angle, Coord, Length, RESPONSE_PER_UNIT};
use quadmark_firmware::grid::{grid_work, Grid, GridConfig as FwGridConfig, GridPoint};
use quadmark_host::gray::Gray8;
use quadmark_host::reference::detect::{detect, response, row_thresholds, DetectConfig};
use quadmark_host::reference::grid::{halfplane_coverage, search, GridConfig};
use quadmark_host::reference::model::{rotation_error_deg, Contrast, Params, Pose};
use quadmark_host::reference::refine::ImageView;
use quadmark_host::synth::{render, render_single, ContrastRange, SceneConfig};
use quadmark_tests::flat;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Frame size of the scenes (the `SceneConfig` default).
const W: usize = 640;
const H: usize = 480;
/// Line buffers for `d_min = 24` (`radius = nms_radius = 4`: `2 * 4 + 1`).
const LINES: usize = 15;
/// The reference's `max_candidates`.
const CAP: usize = 1000;
type Det = Detector<W, LINES, CAP>;

/// Window pixels of the default grid window at `d_min = 24`
/// (`grid::window_capacity`).
const WIN: usize = 134;

/// Half an LSB of Q16.16: the rounding of the firmware's quadratic peak.
const PEAK_ROUNDING_PX: f64 = 0.5 / 65536.0;
/// Relative agreement of the responses: `R9 / 20655` is exact in the
/// firmware; the reference's f64 sums of 16 + 9 box means of 9 samples each
/// carry relative errors of a few 1e-16.
const RESPONSE_REL_TOL: f64 = 1e-9;

fn d_min() -> Length {
    Length::from_num(24)
}

fn run_detector(det: &mut Det, img: &Gray8) {
    det.reset();
    // The detector reads its raw rows from a ring (the pipeline's, here one
    // of its own with room for the 3 rows it reads).
    let mut ring = Box::new(RowRing::<W, 16>::new(img.width as u16).expect("width"));
    for row in img.data.chunks(img.width) {
        ring.push(row).expect("row");
        det.push_row(&*ring).expect("row");
    }
    assert!(det.is_complete());
}

fn new_detector() -> Box<Det> {
    let cfg = FwDetectConfig::for_diameters(d_min());
    Box::new(Det::new(W as u16, H as u16, cfg).expect("config"))
}

fn scenes() -> Vec<(String, Gray8)> {
    let mut out = Vec::new();
    for seed in 0..4u64 {
        for sigma in [0.05, 0.2] {
            let scene = render(&SceneConfig {
                markers: 10,
                clutter: 25,
                lookalikes: 8,
                sigma,
                light_gradient: 0.3,
                border_cut: seed % 2 == 1,
                aniso: 0.3,
                seed,
                ..SceneConfig::default()
            });
            out.push((format!("seed {seed} sigma {sigma}"), scene.image));
        }
    }
    out
}

/// The detector equals the reference: same candidates in the same order,
/// positions to the Q16.16 rounding, responses to float rounding.
#[test]
fn detector_candidates_equal_the_reference() {
    let mut det = new_detector();
    let cfg_ref = DetectConfig::for_diameters(24.0, 48.0);
    assert_eq!(usize::from(det.config().radius), cfg_ref.radius);
    assert_eq!(usize::from(det.config().outer_radius), cfg_ref.outer_radius);
    assert_eq!((cfg_ref.radius, cfg_ref.outer_radius), (4, 7));
    assert_eq!(usize::from(det.config().nms_radius), cfg_ref.nms_radius);
    assert_eq!(
        f64::from(det.config().threshold),
        cfg_ref.threshold * f64::from(RESPONSE_PER_UNIT)
    );
    let (mut total, mut worst_pos, mut worst_resp, mut closest_to_threshold): (
        usize,
        f64,
        f64,
        f64,
    ) = (0, 0.0, 0.0, f64::INFINITY);
    let mut raised = 0;
    for (name, img) in scenes() {
        run_detector(&mut det, &img);
        let want = detect(&img.to_f64(), W, H, &cfg_ref);
        // The adaptive threshold: the same integer bookkeeping in both (the
        // firmware's last rows use the whole frame's histogram).
        let thr = row_thresholds(&response(&img.to_f64(), W, H, &cfg_ref), W, H, &cfg_ref);
        let last = H - 2 - cfg_ref.reach();
        assert_eq!(i64::from(det.threshold()), thr[last], "{name}");
        if det.threshold() > det.config().threshold {
            raised += 1;
        }
        let got: &[Candidate] = det.candidates();
        assert!(want.len() < CAP, "{name}: the reference truncated");
        assert_eq!(det.dropped(), 0, "{name}");
        assert_eq!(got.len(), want.len(), "{name}");
        assert!(got.len() >= 10, "{name}: {} candidates", got.len());
        for (k, (g, r)) in got.iter().zip(&want).enumerate() {
            let (gx, gy) = (g.x.to_num::<f64>(), g.y.to_num::<f64>());
            let pos = (gx - r.x).abs().max((gy - r.y).abs());
            let resp = f64::from(g.response) / f64::from(RESPONSE_PER_UNIT);
            let rel = (resp - r.response).abs() / r.response.abs();
            assert!(
                pos <= 1e-3 && rel <= RESPONSE_REL_TOL,
                "{name}: candidate {k}: firmware ({gx}, {gy}, {resp}) reference ({}, {}, {})",
                r.x,
                r.y,
                r.response
            );
            worst_pos = worst_pos.max(pos);
            worst_resp = worst_resp.max(rel);
        }
        // How close the integer responses came to the threshold and to ties:
        // the only places where float rounding could make the two differ.
        for g in got {
            let row = g.y.round().to_num::<usize>();
            closest_to_threshold = closest_to_threshold.min(g.response as f64 - thr[row] as f64);
        }
        total += got.len();
    }
    println!(
        "detect: {total} candidates in 8 frames, all equal; worst position {worst_pos:.2e} px \
         (Q16.16 rounding {PEAK_ROUNDING_PX:.2e}), worst response {worst_resp:.2e} relative, \
         smallest margin above the threshold {closest_to_threshold} LSB"
    );
    assert!(worst_pos <= PEAK_ROUNDING_PX + 1e-12, "{worst_pos}");
    // The sigma 0.2 frames raise the threshold above the fixed one.
    assert_eq!(raised, 4, "frames with a raised threshold");
}

/// A candidate exactly at the threshold and two equal neighbouring responses
/// are decided identically: the firmware's integers are exact, and the
/// reference's floats (`R9 / 20655` up to a few ulp) keep the order of
/// integers that differ by one LSB (`4.8e-5`), so only EXACT integer
/// equalities could differ. This test finds, over all scenes, the responses
/// that tie with a window neighbour or sit on the threshold, and shows that
/// the reference resolved each as the firmware did (the equality test above
/// passes) — or reports that none occurred.
#[test]
fn exact_ties_and_threshold_hits_are_accounted_for() {
    let cfg = FwDetectConfig::for_diameters(d_min());
    let cfg_ref = DetectConfig::for_diameters(24.0, 48.0);
    let (mut on_threshold, mut tied, mut split) = (0usize, 0usize, 0usize);
    for (_, img) in scenes() {
        let resp = quadmark_host::reference::detect::response(&img.to_f64(), W, H, &cfg_ref);
        let r9: Vec<i64> = resp
            .iter()
            .map(|v| (v * f64::from(RESPONSE_PER_UNIT)).round() as i64)
            .collect();
        // The f64 response is R9 / 20655 to far better than half an LSB.
        for (v, q) in resp.iter().zip(&r9) {
            assert!((v * f64::from(RESPONSE_PER_UNIT) - *q as f64).abs() < 1e-6);
        }
        let n = i64::from(cfg.nms_radius);
        for j in 0..H as i64 {
            for i in 0..W as i64 {
                let v = r9[j as usize * W + i as usize];
                if v < i64::from(cfg.threshold) {
                    continue;
                }
                if v == i64::from(cfg.threshold) {
                    on_threshold += 1;
                }
                for dj in -n..=n {
                    for di in -n..=n {
                        let (ii, jj) = (i + di, j + dj);
                        let k = jj as usize * W + ii as usize;
                        if (di, dj) != (0, 0)
                            && (0..W as i64).contains(&ii)
                            && (0..H as i64).contains(&jj)
                            && r9[k] == v
                        {
                            tied += 1;
                            if resp[k] != resp[j as usize * W + i as usize] {
                                split += 1;
                            }
                        }
                    }
                }
            }
        }
    }
    println!(
        "detect: {on_threshold} responses exactly on the threshold, {tied} exact integer ties \
         within the window of an above-threshold response, {split} of them split by f64 \
         rounding (none changed a candidate: see the equality test)"
    );
}

/// The detector's work is a function of the frame size and configuration:
/// the same counts on every frame, equal to `DetectWork::bound`.
#[test]
fn detector_work_does_not_depend_on_the_pixels() {
    let mut det = new_detector();
    let bound = DetectWork::bound(W as u16, H as u16, det.config());
    // Each box sum a ring reads once: columns and rows 1 ..= 638 / 478.
    assert_eq!(bound.box_sums, 638 * 478);
    // Where the inner circle (radius 4) fits, a margin of 5; where the
    // outer one (radius 7) fits too, a margin of 8.
    assert_eq!(bound.responses, (640 - 10) * (480 - 10));
    assert_eq!(bound.outer_responses, (640 - 16) * (480 - 16));
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let noise = Gray8 {
        width: W,
        height: H,
        data: (0..W * H).map(|_| rng.gen()).collect(),
    };
    let mut frames = vec![flat(W, H, 0), flat(W, H, 255), noise];
    frames.extend(scenes().into_iter().map(|(_, img)| img).take(3));
    for img in &frames {
        run_detector(&mut det, img);
        assert_eq!(det.work(), bound);
    }
    println!("detect work per 640x480 frame: {bound:?}");
}

/// The firmware's `Window` over a host frame.
struct View<'a>(&'a Gray8);

impl Window for View<'_> {
    fn sample(&self, x: i32, y: i32) -> Option<u8> {
        self.0.get(i64::from(x), i64::from(y))
    }
}

/// The reference grid's score at every grid point, a transcription of
/// `reference::grid::search` (same window, levels and model), indexed
/// `(ka * n + kv) * n + ku`.
fn reference_scores(img: &ImageView, x0: f64, y0: f64, cfg: &GridConfig) -> Option<Vec<f64>> {
    let r = cfg.window;
    let (ci, cj) = (x0.round() as i64, y0.round() as i64);
    let ri = r.ceil() as i64 + 1;
    let mut win = Vec::new();
    for dj in -ri..=ri {
        for di in -ri..=ri {
            let (i, j) = (ci + di, cj + dj);
            if ((i as f64 - x0).powi(2) + (j as f64 - y0).powi(2)).sqrt() <= r {
                win.push((i as f64, j as f64, img.get(i, j)?));
            }
        }
    }
    let mut vals: Vec<f64> = win.iter().map(|w| w.2).collect();
    vals.sort_by(f64::total_cmp);
    let med = vals[vals.len() / 2];
    let mean = |f: &dyn Fn(f64) -> bool| {
        let v: Vec<f64> = vals.iter().copied().filter(|&v| f(v)).collect();
        v.iter().sum::<f64>() / v.len() as f64
    };
    let (lo, hi) = (mean(&|v| v < med), mean(&|v| v >= med));
    let (n, na) = (cfg.positions_per_axis(), cfg.angles());
    let mut out = Vec::with_capacity(n * n * na);
    for ka in 0..na {
        let (s, c) = (ka as f64 * cfg.angle_step_deg).to_radians().sin_cos();
        for kv in 0..n {
            let ov = -cfg.half_range + kv as f64 * cfg.step;
            for ku in 0..n {
                let ou = -cfg.half_range + ku as f64 * cfg.step;
                let (x, y) = (x0 + c * ou - s * ov, y0 + s * ou + c * ov);
                let mut score = 0.0;
                for &(px, py, o) in &win {
                    let (dx, dy) = (px - x, py - y);
                    let a = halfplane_coverage(c * dx + s * dy, c, s);
                    let b = halfplane_coverage(-s * dx + c * dy, -s, c);
                    let m = lo + (hi - lo) * (a * b + (1.0 - a) * (1.0 - b));
                    score += (m - o) * (m - o);
                }
                out.push(score);
            }
        }
    }
    Some(out)
}

/// An a-priori bound on `|S_fw - S_ref|` at one grid point, intensity units
/// squared, from the firmware's quantisation:
///
/// - the line through the trial centre is rotated by `dtheta` (the binary
///   angle rounded down from `ka * 20` deg, plus the `sin_cos` table's
///   `3e-7` on each of `c`, `s`, counted twice as angle and as norm) about
///   the candidate (the firmware places the lines at exact offsets along
///   their own normals), plus `2^-16.5` px: inside a pixel at distance
///   `rho` from the candidate the line moves by at most
///   `(rho + 0.71) dtheta + 2^-16.5`, so a coverage changes by at most
///   `sqrt(2)` times that (the longest chord of the unit square), plus the
///   arithmetic's 4 LSB of 2^-30; pixels whose square the line does not come
///   near do not change;
/// - `w = ab + (1-a)(1-b)` moves by at most `|da| + |db|`; the model value
///   by `(hi - lo) dw` plus the rounding of `lo`, `hi` and the product
///   (2^-22 levels);
/// - then `|S_fw - S_ref| <= sum 2 |e| E + E^2` over the window, plus the
///   rounding of each square to 2^-22 levels^2.
fn score_bound(img: &ImageView, x0: f64, y0: f64, cfg: &GridConfig, k: GridPoint) -> f64 {
    let r = cfg.window;
    let (ci, cj) = (x0.round() as i64, y0.round() as i64);
    let ri = r.ceil() as i64 + 1;
    let theta = f64::from(k.ka) * cfg.angle_step_deg.to_radians();
    let fw_theta = f64::from(Angle::from_fraction(u32::from(k.ka), 9).unwrap().0)
        * std::f64::consts::PI
        / 65536.0;
    let dtheta = (theta - fw_theta).abs() + 2.0 * 3e-7 * std::f64::consts::SQRT_2;
    let shift = 2f64.powf(-16.5);
    let (s, c) = theta.sin_cos();
    let ou = -cfg.half_range + f64::from(k.ku) * cfg.step;
    let ov = -cfg.half_range + f64::from(k.kv) * cfg.step;
    let (x, y) = (x0 + c * ou - s * ov, y0 + s * ou + c * ov);
    // Levels from the window, as the reference.
    let mut win = Vec::new();
    for dj in -ri..=ri {
        for di in -ri..=ri {
            let (i, j) = (ci + di, cj + dj);
            if ((i as f64 - x0).powi(2) + (j as f64 - y0).powi(2)).sqrt() <= r {
                win.push((i as f64, j as f64, img.get(i, j).unwrap()));
            }
        }
    }
    let mut vals: Vec<f64> = win.iter().map(|w| w.2).collect();
    vals.sort_by(f64::total_cmp);
    let med = vals[vals.len() / 2];
    let lo = vals.iter().filter(|&&v| v < med).sum::<f64>()
        / vals.iter().filter(|&&v| v < med).count() as f64;
    let hi = vals.iter().filter(|&&v| v >= med).sum::<f64>()
        / vals.iter().filter(|&&v| v >= med).count() as f64;
    let level_lsb = 2f64.powi(-22) / 255.0;
    let mut bound = 0.0;
    for &(px, py, o) in &win {
        let (dx, dy) = (px - x, py - y);
        // The firmware's lines sit at exact offsets along their own
        // normals: the rotation error acts about the candidate.
        let rho = (px - x0).hypot(py - y0);
        let moved = (rho + 0.71) * dtheta + shift;
        let dcov = |d: f64| {
            if d.abs() > 0.71 + moved {
                0.0
            } else {
                std::f64::consts::SQRT_2 * moved + 4.0 * 2f64.powi(-30)
            }
        };
        let dw = dcov(c * dx + s * dy) + dcov(-s * dx + c * dy);
        let a = halfplane_coverage(c * dx + s * dy, c, s);
        let b = halfplane_coverage(-s * dx + c * dy, -s, c);
        let e = (lo + (hi - lo) * (a * b + (1.0 - a) * (1.0 - b)) - o).abs();
        let ee = (hi - lo) * dw + 2.0 * level_lsb;
        bound += 2.0 * e * ee + ee * ee + 0.5 * 2f64.powi(-22) / (255.0 * 255.0);
    }
    bound
}

/// One random single-marker case.
struct Case {
    img: Gray8,
    x0: Coord,
    y0: Coord,
    /// The marker's true orientation, radians.
    theta: f64,
}

fn random_case(rng: &mut ChaCha8Rng, sigma: f64) -> Case {
    let d = rng.gen_range(24.0..48.0);
    let params = Params {
        pose: Pose {
            x: 40.0 + rng.gen_range(0.0..1.0),
            y: 40.0 + rng.gen_range(0.0..1.0),
            theta: rng.gen_range(0.0..std::f64::consts::PI),
            sx: 0.5 * d,
            sy: 0.5 * d,
        },
        contrast: ContrastRange::PROTOCOL.sample(rng),
    };
    // The candidate, as the detector would give it: within half a pixel.
    let x0 = Coord::from_num(params.pose.x + rng.gen_range(-0.5..0.5));
    let y0 = Coord::from_num(params.pose.y + rng.gen_range(-0.5..0.5));
    let img = render_single(rng, &params, 81, 81, sigma);
    Case {
        img,
        x0,
        y0,
        theta: params.pose.theta,
    }
}

/// The fixed-point grid agrees with the reference grid: the same grid point
/// in the large majority of cases, and where not, the reference's score at
/// the firmware's point exceeds the reference minimum by less than the
/// quantisation bound (`score_bound` at both points), which itself is a
/// small fraction of the minimum.
#[test]
fn grid_agrees_with_the_reference() {
    let fw_cfg = FwGridConfig::for_diameters(d_min());
    let mut grid = Grid::<WIN>::new(fw_cfg).expect("config");
    // The reference with the firmware's window radius (they differ by less
    // than 2^-16 px, which could move a pixel across the window's edge).
    let ref_cfg = GridConfig {
        window: fw_cfg.window.to_num::<f64>(),
        ..GridConfig::for_diameters(24.0, 48.0)
    };
    assert_eq!(ref_cfg.positions_per_axis(), usize::from(fw_cfg.positions));
    assert_eq!(ref_cfg.angles(), usize::from(fw_cfg.angles));
    let n = usize::from(fw_cfg.positions);
    let scale = 255.0 * 255.0;
    let mut rng = ChaCha8Rng::seed_from_u64(2024);
    let mut report = Vec::new();
    for sigma in [0.0, 0.05, 0.2] {
        let cases = 100;
        let (mut same, mut worst_excess, mut worst_bound_ratio, mut worst_diff, mut tightness): (
            usize,
            f64,
            f64,
            f64,
            f64,
        ) = (0, 0.0, 0.0, 0.0, 0.0);
        // The tolerance the bound states: (B(fw) + B(ref)) / S_min.
        let mut stated: f64 = 0.0;
        let mut worst_r2: f64 = 0.0;
        // Orientation errors against the truth (degrees): the grid point's,
        // the sub-step's; and the sub-step's engine difference.
        let (mut err_grid, mut err_sub, mut worst_sub, mut worst_dsub) = (0.0, 0.0, 0.0f64, 0.0f64);
        let deg = |a: f64, b: f64| rotation_error_deg(a.to_degrees(), b.to_degrees());
        for _ in 0..cases {
            let case = random_case(&mut rng, sigma);
            let pix = case.img.to_f64();
            let view = ImageView {
                pix: &pix,
                width: case.img.width,
                height: case.img.height,
            };
            let (x0, y0) = (case.x0.to_num::<f64>(), case.y0.to_num::<f64>());
            let want = search(&view, x0, y0, &ref_cfg).expect("reference window");
            let before = grid.evaluations();
            let got = grid
                .search(&View(&case.img), case.x0, case.y0)
                .expect("capacity")
                .expect("firmware window");
            assert_eq!(grid.evaluations() - before, grid_work(&fw_cfg));
            assert_eq!(grid_work(&fw_cfg), 21 * 21 * 9 + 9 * 9);
            let scores = reference_scores(&view, x0, y0, &ref_cfg).expect("window");
            // The transcription reproduces the reference's minimum.
            let idx =
                |p: GridPoint| (usize::from(p.ka) * n + usize::from(p.kv)) * n + usize::from(p.ku);
            // The reference's winner back on the grid: its offset along the
            // marker axes of its angle.
            let (sw, cw) = want.theta.sin_cos();
            let (wx, wy) = (want.x - x0, want.y - y0);
            let ref_point = GridPoint {
                ku: ((cw * wx + sw * wy + 1.0) / 0.1).round() as u16,
                kv: ((cw * wy - sw * wx + 1.0) / 0.1).round() as u16,
                ka: (want.theta.to_degrees() / 20.0).round() as u16,
            };
            assert!((scores[idx(ref_point)] - want.score).abs() <= 1e-12 * want.score.max(1e-9));
            // Firmware and reference levels.
            assert!((got.lo.to_num::<f64>() / 255.0 - want.lo).abs() < 1e-6);
            assert!((got.hi.to_num::<f64>() / 255.0 - want.hi).abs() < 1e-6);
            // Firmware scores at every grid point against the reference's.
            let mut diff: f64 = 0.0;
            for ka in 0..fw_cfg.angles {
                for kv in 0..fw_cfg.positions {
                    for ku in 0..fw_cfg.positions {
                        let p = GridPoint { ku, kv, ka };
                        let fw = grid.score_at(p).expect("loaded").to_num::<f64>() / scale;
                        diff = diff.max((fw - scores[idx(p)]).abs());
                    }
                }
            }
            let min = want.score;
            worst_diff = worst_diff.max(diff / min);
            // r2 = 1 - S / SST with an exact SST on both sides: it differs by
            // |S_fw - S_ref| / SST = |S_fw - S_ref| (1 - r2) / S, plus the
            // Q2.30 rounding.
            let b_both = score_bound(&view, x0, y0, &ref_cfg, got.point)
                + score_bound(&view, x0, y0, &ref_cfg, ref_point);
            let dr2 = (got.r2.to_num::<f64>() - want.r2).abs();
            assert!(dr2 <= b_both * (1.0 - want.r2) / min + 1e-9, "r2 {dr2}");
            worst_r2 = worst_r2.max(dr2);
            // The a-priori bound holds where it matters, at both minima.
            for p in [got.point, ref_point] {
                let fw = grid.score_at(p).expect("loaded").to_num::<f64>() / scale;
                let d = (fw - scores[idx(p)]).abs();
                let bound = score_bound(&view, x0, y0, &ref_cfg, p);
                assert!(
                    d <= bound,
                    "sigma {sigma}: |S_fw - S_ref| {d:.3e} > bound {bound:.3e}"
                );
                tightness = tightness.max(d / bound);
                stated = stated.max(2.0 * bound / min);
            }
            let sub = f64::from(got.theta_sub.0) / 65536.0 * std::f64::consts::PI;
            let grid_angle = f64::from(got.theta.0) / 65536.0 * std::f64::consts::PI;
            err_grid += deg(grid_angle, case.theta);
            err_sub += deg(sub, case.theta);
            worst_sub = worst_sub.max(deg(sub, case.theta));
            if got.point == ref_point {
                same += 1;
                worst_dsub = worst_dsub.max(deg(sub, want.theta_sub));
            } else {
                let excess = scores[idx(got.point)] - min;
                // S_ref(fw) <= S_fw(fw) + D <= S_fw(ref) + D <= S_ref(ref) + 2D.
                assert!(excess <= 2.0 * diff + 1e-12, "{excess} > 2 * {diff}");
                let bound = score_bound(&view, x0, y0, &ref_cfg, got.point)
                    + score_bound(&view, x0, y0, &ref_cfg, ref_point);
                assert!(
                    excess <= bound,
                    "sigma {sigma}: excess {excess:.3e} above the quantisation bound {bound:.3e}"
                );
                worst_excess = worst_excess.max(excess / min);
                worst_bound_ratio = worst_bound_ratio.max(bound / min);
            }
        }
        report.push(format!(
            "sigma {sigma}: same grid point {same}/{cases}; where different, reference excess \
             <= {worst_excess:.2e} of the minimum (quantisation bound <= {worst_bound_ratio:.2e}); \
             max |S_fw - S_ref| over the grid {worst_diff:.2e} of the minimum, at most \
             {tightness:.2} of the a-priori bound at the minima; stated tolerance \
             (B(fw) + B(ref)) / S_min <= {stated:.2e}; worst |r2_fw - r2_ref| {worst_r2:.1e}"
        ));
        // The sub-step angle: within 0.01 degrees of the reference's where
        // both picked the same grid point; on average under a third of the
        // grid point's error, 5 degrees at most (half the grid's step).
        let (err_grid, err_sub) = (err_grid / cases as f64, err_sub / cases as f64);
        report.push(format!(
            "sigma {sigma}: orientation error mean {err_grid:.2} deg at the grid point, \
             {err_sub:.2} deg (max {worst_sub:.2}) at the sub-step angle; sub-step angles \
             within {worst_dsub:.1e} deg of the reference's"
        ));
        assert!(worst_dsub < 0.01, "sigma {sigma}: {worst_dsub}");
        assert!(
            err_sub * 3.0 < err_grid,
            "sigma {sigma}: {err_sub} {err_grid}"
        );
        assert!(worst_sub < 5.0, "sigma {sigma}: {worst_sub}");
        // The large majority: at least 90 % on the same point.
        assert!(
            same * 10 >= cases * 9,
            "sigma {sigma}: only {same}/{cases} agree"
        );
        // The quantisation costs at most 1 % of the minimum score.
        assert!(worst_excess <= 1e-2, "sigma {sigma}: {worst_excess}");
    }
    for line in report {
        println!("grid: {line}");
    }
}

/// Where a reference window leaves the frame, both return nothing; a flat
/// window (no contrast) too.
#[test]
fn grid_refusals_match_the_reference() {
    let fw_cfg = FwGridConfig::for_diameters(d_min());
    let mut grid = Grid::<WIN>::new(fw_cfg).expect("config");
    let ref_cfg = GridConfig {
        window: fw_cfg.window.to_num::<f64>(),
        ..GridConfig::for_diameters(24.0, 48.0)
    };
    let params = Params {
        pose: Pose {
            x: 20.3,
            y: 20.6,
            theta: 0.4,
            sx: 15.0,
            sy: 15.0,
        },
        contrast: Contrast::IDENTITY,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let img = render_single(&mut rng, &params, 41, 41, 0.05);
    let pix = img.to_f64();
    let view = ImageView {
        pix: &pix,
        width: 41,
        height: 41,
    };
    for (x0, y0) in [
        (20.3, 20.6),
        (4.0, 20.0),
        (20.0, 36.0),
        (6.9, 6.9),
        (34.2, 20.0),
    ] {
        let (cx, cy) = (Coord::from_num(x0), Coord::from_num(y0));
        let r = search(&view, cx.to_num(), cy.to_num(), &ref_cfg);
        let f = grid.search(&View(&img), cx, cy).expect("capacity");
        assert_eq!(r.is_some(), f.is_some(), "({x0}, {y0})");
    }
    let flat = flat(41, 41, 200);
    assert!(grid
        .search(&View(&flat), Coord::from_num(20), Coord::from_num(20))
        .expect("capacity")
        .is_none());
    let flat_pix = flat.to_f64();
    let flat_view = ImageView {
        pix: &flat_pix,
        width: 41,
        height: 41,
    };
    assert!(search(&flat_view, 20.0, 20.0, &ref_cfg).is_none());
}

/// The coarse screen before the grid decides alike in both engines: on
/// windows of pure noise (which it turns away) and on markers at every
/// noise level of the cross-check (which it passes), both engines return
/// nothing or both search, and with the screen off both search every
/// window.
#[test]
fn the_coarse_screen_decides_as_the_reference() {
    let fw_cfg = FwGridConfig::for_diameters(d_min());
    let mut grid = Grid::<WIN>::new(fw_cfg).expect("config");
    let mut grid_off = Grid::<WIN>::new(FwGridConfig {
        coarse_r2: None,
        ..fw_cfg
    })
    .expect("config");
    let ref_cfg = GridConfig {
        window: fw_cfg.window.to_num::<f64>(),
        ..GridConfig::for_diameters(24.0, 48.0)
    };
    let ref_off = GridConfig {
        coarse_r2: None,
        ..ref_cfg
    };
    let mut rng = ChaCha8Rng::seed_from_u64(14);
    let (mut noise_away, mut markers_kept) = (0, 0);
    for case in 0..120 {
        let (img, x0, y0) = if case % 2 == 0 {
            let mut img = flat(41, 41, 0);
            for p in &mut img.data {
                *p = rng.gen_range(60..200);
            }
            (img, Coord::from_num(20.0), Coord::from_num(20.3))
        } else {
            let sigma = [0.0, 0.05, 0.2][case % 3];
            let c = random_case(&mut rng, sigma);
            (c.img, c.x0, c.y0)
        };
        let pix = img.to_f64();
        let view = ImageView {
            pix: &pix,
            width: img.width,
            height: img.height,
        };
        let (xf, yf) = (x0.to_num::<f64>(), y0.to_num::<f64>());
        let r = search(&view, xf, yf, &ref_cfg);
        let f = grid.search(&View(&img), x0, y0).expect("capacity");
        assert_eq!(r.is_some(), f.is_some(), "case {case}");
        assert!(search(&view, xf, yf, &ref_off).is_some(), "case {case}");
        assert!(grid_off
            .search(&View(&img), x0, y0)
            .expect("capacity")
            .is_some());
        if case % 2 == 0 {
            noise_away += usize::from(f.is_none());
        } else {
            markers_kept += usize::from(f.is_some());
        }
    }
    assert_eq!((noise_away, markers_kept), (60, 60));
}

/// RAM of the detector's line buffers for the frame sizes of the report.
#[test]
fn line_buffer_ram() {
    use quadmark_firmware::detect::line_buffer_bytes;
    let mut rows = Vec::new();
    for (w, d) in [(640usize, 16), (640, 24), (1920, 16), (1920, 24)] {
        let lines = FwDetectConfig::for_diameters(Length::from_num(d)).lines();
        rows.push(format!(
            "{w} px, d_min {d}: L = {lines}, {} bytes",
            line_buffer_bytes(w, lines)
        ));
    }
    assert_eq!(Det::LINE_BUFFER_BYTES, 640 * (4 * 15 + 4));
    println!("detector line buffers: {}", rows.join("; "));
}
