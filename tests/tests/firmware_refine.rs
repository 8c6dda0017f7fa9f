//! The fixed-point firmware model, scale search and refinement against the
//! f64 reference (`quadmark_host::reference`): coverage error per pixel,
//! agreement of the final estimates, and accuracy against the Cramér–Rao
//! bound on the seed paper's protocol.

use quadmark_firmware::format::{Coord, FineAngle, Length};
use quadmark_firmware::junction::{junction, junction_work, JunctionConfig};
use quadmark_firmware::model::{MarkerFrame as FxFrame, Pose as FxPose};
use quadmark_host::reference::model::{MarkerFrame, Pose};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A 32-bit binary angle (2^32 = 180 deg) as radians.
fn fine_to_rad(a: FineAngle) -> f64 {
    f64::from(a.0) / 4_294_967_296.0 * std::f64::consts::PI
}

/// Radians (any value) as the nearest 32-bit binary angle, modulo 180 deg.
fn rad_to_fine(t: f64) -> FineAngle {
    let turns = t / std::f64::consts::PI;
    let frac = turns - turns.floor();
    FineAngle(((frac * 4_294_967_296.0).round() as u64 & 0xffff_ffff) as u32)
}

/// A random pose whose values are exact in both worlds.
fn random_pose(rng: &mut ChaCha8Rng, s_lo: f64, s_hi: f64) -> (FxPose, Pose) {
    let fx = FxPose {
        x: Coord::from_num(40.0 + rng.gen_range(0.0..1.0)),
        y: Coord::from_num(40.0 + rng.gen_range(0.0..1.0)),
        theta: FineAngle(rng.gen()),
        sx: Length::from_num(rng.gen_range(s_lo..s_hi)),
        sy: Length::from_num(rng.gen_range(s_lo..s_hi)),
    };
    let f = Pose {
        x: fx.x.to_num(),
        y: fx.y.to_num(),
        theta: fine_to_rad(fx.theta),
        sx: fx.sx.to_num(),
        sy: fx.sy.to_num(),
    };
    (fx, f)
}

/// Largest [`quadmark_firmware::format::sin_cos_fine`] error (its own test).
const SIN_COS_ERR: f64 = 3e-7;

/// The model's coverage error bound on a marker of largest semi-axis `s`
/// pixels, full scale 1. The sine and cosine errors (each `<= 3e-7`) shear the
/// marker by at most `2 * 3e-7` of a radius, moving an edge at radius 1.3 by
/// `<= 1.3 * s * 6e-7` px; a straight edge crossing a unit square moves its
/// coverage by at most `sqrt(2)` times that. Everything else (30-bit corners,
/// 60-bit areas, CORDIC angles to 4.7e-10 rad) stays below `1e-6` of full
/// scale per pixel.
fn coverage_bound(s: f64) -> f64 {
    std::f64::consts::SQRT_2 * 1.3 * s * 2.0 * SIN_COS_ERR + 1e-6
}

#[test]
fn fixed_coverage_matches_the_f64_reference() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let (mut worst_ratio, mut worst, mut sum2, mut n_edge, mut n_inside_diff) =
        (0.0f64, 0.0f64, 0.0f64, 0usize, 0usize);
    let (mut worst_fit, mut sum2_fit) = (0.0f64, 0.0f64);
    for trial in 0..60 {
        let (s_lo, s_hi) = if trial % 3 == 0 {
            (2.0, 6.0)
        } else {
            (6.0, 30.0)
        };
        let (fx, f) = random_pose(&mut rng, s_lo, s_hi);
        let ff = FxFrame::new(&fx).unwrap();
        let rf = MarkerFrame::new(&f);
        let s = f.sx.max(f.sy);
        let bound = coverage_bound(s);
        let half = (1.35 * s).ceil() as i32 + 1;
        for j in 40 - half..=41 + half {
            for i in 40 - half..=41 + half {
                let a = ff.coverage(i, j);
                let b = rf.coverage(f64::from(i), f64::from(j));
                let ew = (a.white.to_num::<f64>() - b.white).abs();
                let em = (a.mask.to_num::<f64>() - b.mask).abs();
                let e = ew.max(em);
                worst = worst.max(e);
                worst_ratio = worst_ratio.max(e / bound);
                if b.white > 0.0 && b.white < 1.0 {
                    sum2 += ew * ew;
                    n_edge += 1;
                }
                if a.inside != b.inside {
                    n_inside_diff += 1;
                    // Only a corner within rounding of the mask circle may disagree.
                    assert!(b.mask > 0.999_999, "inside differs at ({i}, {j}) of {f:?}");
                }
                // The fit's value: the quiet zone continues beyond the mask,
                // and a pixel one edge crosses takes the single-edge path
                // (second order in pixel / radius: the firmware's bounds).
                if b.inside {
                    let w = ff.white(i, j).to_num::<f64>();
                    let e = (w - b.white).abs();
                    // By the ring's tightest image radius of curvature
                    // rho = min^2 / max, as the diameter 2 rho of a round
                    // marker (the path is not used below 2 rho = 16).
                    let d = 2.0 * f.sx.min(f.sy).powi(2) / f.sx.max(f.sy);
                    let single = if d < 24.0 {
                        2e-3
                    } else if d < 48.0 {
                        1.5e-3
                    } else {
                        5e-4
                    };
                    assert!(e <= bound + single, "white at ({i}, {j}) of {f:?}: {e:.3e}");
                    worst_fit = worst_fit.max(e);
                    if b.white > 0.0 && b.white < 1.0 {
                        sum2_fit += e * e;
                    }
                }
            }
        }
    }
    let rms = (sum2 / n_edge as f64).sqrt();
    eprintln!(
        "model vs f64: max {worst:.3e}, rms over {n_edge} edge pixels {rms:.3e}, \
         worst / bound {worst_ratio:.3}, inside flags differing {n_inside_diff}; \
         fit value: max {worst_fit:.3e}, rms {:.3e}",
        (sum2_fit / n_edge as f64).sqrt()
    );
    assert!(
        worst_ratio <= 1.0,
        "worst {worst:.3e} is {worst_ratio:.2}x its bound"
    );
    assert!(rms < 1e-5, "rms {rms:.3e}");
    assert!(n_inside_diff <= 2);
}

#[test]
fn angle_conversions_round_trip() {
    for t in [0.0, 0.1, 1.0, 3.0, -0.5] {
        let a = rad_to_fine(t);
        let back = fine_to_rad(a);
        let d = (back - t).rem_euclid(std::f64::consts::PI);
        assert!(d.min(std::f64::consts::PI - d) < 1e-9);
    }
}

// ---------------------------------------------------------------------------
// Refinement on the seed paper's protocol, against the reference and the CRLB.
// ---------------------------------------------------------------------------

use quadmark_firmware::capture::Window;
use quadmark_firmware::format::{Cover, Level};
use quadmark_firmware::grid::{Grid, GridConfig};
use quadmark_firmware::model::{Contrast as FxContrast, Params as FxParams};
use quadmark_firmware::refine::{refine, refine_work, Fit, RefineConfig};
use quadmark_firmware::scale::{scale_work, search_scale, ScaleConfig, ScaleSeed};
use quadmark_host::gray::Gray8;
use quadmark_host::reference::crlb::{crlb, Crlb};
use quadmark_host::reference::detect::detect;
use quadmark_host::reference::estimator::{estimate_at, Estimate, EstimatorConfig};
use quadmark_host::reference::grid::{search as ref_grid, search_scale as ref_scale};
use quadmark_host::reference::model::{rotation_error_deg, Params};
use quadmark_host::reference::refine::ImageView;
use quadmark_host::synth::{random_marker, render_single, ContrastRange, SceneConfig};
use std::time::Instant;

/// An 8-bit frame as the firmware's pixel source.
struct Frame<'a>(&'a Gray8);

impl Window for Frame<'_> {
    fn sample(&self, x: i32, y: i32) -> Option<u8> {
        self.0.get(i64::from(x), i64::from(y))
    }
}

/// Reference parameters (intensities `0..1`) in the firmware's formats
/// (grey levels on the output side of the contrast curve).
fn to_fx(p: &Params) -> FxParams {
    FxParams {
        pose: FxPose {
            x: Coord::from_num(p.pose.x),
            y: Coord::from_num(p.pose.y),
            theta: rad_to_fine(p.pose.theta),
            sx: Length::from_num(p.pose.sx),
            sy: Length::from_num(p.pose.sy),
        },
        contrast: FxContrast {
            xb: Cover::from_num(p.contrast.xb),
            yb: Level::from_num(p.contrast.yb * 255.0),
            xw: Cover::from_num(p.contrast.xw),
            yw: Level::from_num(p.contrast.yw * 255.0),
        },
    }
}

fn from_fx(p: &FxParams) -> Params {
    quadmark_host::fixed_engine::params_from_fixed(p)
}

/// Position, rotation (deg) and relative diameter error of `e` against `t`.
fn errors(e: &Params, t: &Params) -> (f64, f64, f64) {
    (
        (e.pose.x - t.pose.x).hypot(e.pose.y - t.pose.y),
        rotation_error_deg(e.pose.theta_deg(), t.pose.theta_deg()),
        (e.pose.diameter() - t.pose.diameter()).abs() / t.pose.diameter(),
    )
}

/// One trial of the protocol (as `quadmark_tools::montecarlo::run_trial`):
/// truth, bound, the reference estimate, and the firmware chain from the same
/// detector candidate: firmware grid, firmware scale search, firmware
/// refinement.
struct Trial {
    index: u64,
    truth: Params,
    bound: Crlb,
    reference: Estimate,
    firmware: Fit,
    /// Wall time of the firmware's grid, scale search and refinement, s.
    fw_seconds: [f64; 3],
}

const D_MIN: f64 = 24.0;
const D_MAX: f64 = 48.0;

fn firmware_config() -> RefineConfig {
    RefineConfig::for_diameters(Length::from_num(D_MIN), Length::from_num(D_MAX))
}

fn scale_config() -> ScaleConfig {
    ScaleConfig::for_diameters(Length::from_num(D_MIN), Length::from_num(D_MAX))
}

/// Window capacity of the firmware grid for `d_min = 24` (134 suffice).
const GRID_N: usize = 160;

/// A protocol image: truth, frame, intensities and the detector candidate
/// nearest the window centre.
fn protocol_image(
    sigma: f64,
    seed: u64,
    index: u64,
) -> Option<(Params, Gray8, Vec<f64>, f64, f64)> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(index);
    let side = (1.3 * D_MAX + 12.0).ceil() as usize;
    let c = (side as f64 - 1.0) / 2.0;
    let (x, y) = (c + rng.gen_range(-0.5..0.5), c + rng.gen_range(-0.5..0.5));
    let scene = SceneConfig {
        width: side,
        height: side,
        markers: 1,
        d_min: D_MIN,
        d_max: D_MAX,
        aniso: 0.0,
        sigma,
        contrast: ContrastRange::PROTOCOL,
        ..SceneConfig::default()
    };
    let truth = random_marker(&mut rng, &scene, x, y);
    let img = render_single(&mut rng, &truth, side, side, sigma);
    let pix = img.to_f64();
    let ecfg = EstimatorConfig::for_diameters(D_MIN, D_MAX);
    let cand = detect(&pix, side, side, &ecfg.detect)
        .into_iter()
        .min_by(|a, b| {
            (a.x - c)
                .hypot(a.y - c)
                .total_cmp(&(b.x - c).hypot(b.y - c))
        })?;
    Some((truth, img, pix, cand.x, cand.y))
}

/// The firmware chain from a detector candidate: grid, scale search, refine,
/// junction.
fn firmware_chain(img: &Gray8, x0: f64, y0: f64, cfg: &RefineConfig) -> Option<Fit> {
    firmware_chain_timed(img, x0, y0, cfg).map(|(f, _)| f)
}

/// [`firmware_chain`] and the wall time of its three stages, seconds.
fn firmware_chain_timed(
    img: &Gray8,
    x0: f64,
    y0: f64,
    cfg: &RefineConfig,
) -> Option<(Fit, [f64; 3])> {
    let t0 = Instant::now();
    let mut grid = Grid::<GRID_N>::new(GridConfig::for_diameters(Length::from_num(D_MIN))).ok()?;
    let g = grid
        .search(&Frame(img), Coord::from_num(x0), Coord::from_num(y0))
        .ok()??;
    let t1 = Instant::now();
    let start = search_scale(&Frame(img), &ScaleSeed::from(&g), &scale_config()).ok()?;
    let t2 = Instant::now();
    let fit = refine(&Frame(img), &start.params, cfg).ok()?;
    // The junction stage, as the pipeline runs it on an accepted fit.
    let jcfg = JunctionConfig::for_s_max(cfg.s_max);
    let (fit, _) = junction(&Frame(img), &fit, &jcfg);
    let t3 = Instant::now();
    Some((
        fit,
        [
            (t1 - t0).as_secs_f64(),
            (t2 - t1).as_secs_f64(),
            (t3 - t2).as_secs_f64(),
        ],
    ))
}

fn run_trial(sigma: f64, seed: u64, index: u64, cfg: &RefineConfig) -> Option<Trial> {
    let (truth, img, pix, x0, y0) = protocol_image(sigma, seed, index)?;
    let side = img.width;
    let ecfg = EstimatorConfig::for_diameters(D_MIN, D_MAX);
    let reference = estimate_at(&pix, side, side, x0, y0, &ecfg, None)?;
    let (firmware, fw_seconds) = firmware_chain_timed(&img, x0, y0, cfg)?;
    Some(Trial {
        index,
        truth,
        bound: crlb(&truth, sigma)?,
        reference,
        firmware,
        fw_seconds,
    })
}

/// The `q` quantile (nearest rank) of `v`.
fn quantile(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((q * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1]
}

/// Relative standard deviation of a Rayleigh-like error magnitude (the
/// position error of an isotropic 2-D Gaussian): `sqrt(4 / pi - 1)`. For the
/// absolute value of a 1-D Gaussian (rotation, scale): `sqrt(pi / 2 - 1)`.
const CV_POS: f64 = 0.523;
const CV_ABS: f64 = 0.756;

/// The statistics of one protocol run and its assertions.
struct Summary {
    n: usize,
    /// Mean error / mean CRLB-predicted error, firmware and reference:
    /// (position, rotation, scale).
    fw_ratio: (f64, f64, f64),
    ref_ratio: (f64, f64, f64),
    /// p99 of |firmware - reference|: position px, rotation deg, diameter px.
    p99_delta: (f64, f64, f64),
    /// Mean CRLB std over the trials: (x px, theta deg, d px).
    crlb_std: (f64, f64, f64),
    max_scale_err: f64,
    /// Mean wall time per candidate of grid, scale search, refinement, ms.
    fw_ms: [f64; 3],
    /// Median of firmware std / reference std: (x, theta, d).
    std_ratio: (f64, f64, f64),
}

fn protocol(sigma: f64, trials: u64) -> Summary {
    let cfg = firmware_config();
    let runs: Vec<Trial> = (0..trials)
        .filter_map(|k| run_trial(sigma, 1, k, &cfg))
        .collect();
    let n = runs.len();
    assert!(
        n as u64 * 10 >= trials * 9,
        "only {n} of {trials} trials ran"
    );
    let mut s = [0.0f64; 9];
    let (mut dp, mut dr, mut dd) = (Vec::new(), Vec::new(), Vec::new());
    let mut max_scale: f64 = 0.0;
    let mut std = (0.0, 0.0, 0.0);
    let mut fw_s = [0.0f64; 3];
    let (mut sx, mut st, mut sd) = (Vec::new(), Vec::new(), Vec::new());
    for t in &runs {
        if let (Some(a), Some(b)) = (t.firmware.std, t.reference.std) {
            sx.push(a.x.to_num::<f64>() / b.x);
            st.push(a.theta_deg.to_num::<f64>() / b.theta_deg);
            sd.push(a.d.to_num::<f64>() / b.d);
        }
        let fw = from_fx(&t.firmware.params);
        let (fp, fr, fs) = errors(&fw, &t.truth);
        let (rp, rr, rs) = errors(&t.reference.params, &t.truth);
        let b = &t.bound;
        for (acc, v) in s.iter_mut().zip([
            fp,
            fr,
            fs,
            rp,
            rr,
            rs,
            b.mean_pos_err,
            b.mean_rot_err_deg,
            b.mean_rel_d_err,
        ]) {
            *acc += v;
        }
        let (dpos, drot, _) = errors(&fw, &t.reference.params);
        if std::env::var_os("QUADMARK_FW_VERBOSE").is_some() {
            eprintln!(
                "trial {}: d {:.2} |fw-ref| pos {:.2e} ({:.3} std) rot {:.2e}; l2 fw {:.6} ref {:.6}",
                t.index,
                t.truth.pose.diameter(),
                dpos,
                dpos / b.std.x,
                drot,
                t.firmware.l2.to_num::<f64>(),
                t.reference.l2
            );
        }
        dp.push(dpos);
        dr.push(drot);
        dd.push((fw.pose.diameter() - t.reference.params.pose.diameter()).abs());
        max_scale = max_scale.max(fs);
        std.0 += b.std.x / n as f64;
        std.1 += b.std.theta_deg / n as f64;
        std.2 += b.std.d / n as f64;
        for (a, b) in fw_s.iter_mut().zip(t.fw_seconds) {
            *a += b;
        }
    }
    Summary {
        n,
        fw_ratio: (s[0] / s[6], s[1] / s[7], s[2] / s[8]),
        ref_ratio: (s[3] / s[6], s[4] / s[7], s[5] / s[8]),
        p99_delta: (
            quantile(&mut dp, 0.99),
            quantile(&mut dr, 0.99),
            quantile(&mut dd, 0.99),
        ),
        crlb_std: std,
        max_scale_err: max_scale,
        fw_ms: fw_s.map(|v| 1e3 * v / n as f64),
        std_ratio: (
            quantile(&mut sx, 0.5),
            quantile(&mut st, 0.5),
            quantile(&mut sd, 0.5),
        ),
    }
}

fn trials_from_env(default: u64) -> u64 {
    std::env::var("QUADMARK_FW_TRIALS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// The accuracy requirement with the statistical slack of `n` trials: a mean
/// of `n` errors of relative spread `cv` lies within `1 + 2 cv / sqrt(n)` of
/// its expectation with 97.7 % probability (one-sided), so a firmware whose
/// expected ratio meets `limit` fails this check at most that rarely.
fn slack(limit: f64, cv: f64, n: usize) -> f64 {
    limit * (1.0 + 2.0 * cv / (n as f64).sqrt())
}

/// How far the firmware's final estimate may lie from the reference's on the
/// same image, in mean CRLB standard deviations (p99 over the trials, the
/// largest for fewer than 100): (position, rotation, diameter). Both
/// minimise the same cost over the same pixels; they differ by (a) the
/// model, at most 1.5e-5 of full scale per pixel, a pose difference below
/// 1 % of the CRLB, and (b) where each walk stops on the floor of the cost:
/// the cost has a kink wherever an edge pixel's coverage crosses a
/// saturation point of the contrast curve (about a thousand per pixel of
/// shift), so its floor is rough at the scale of a fraction of the
/// statistical error, and the two estimators (different damping schedules,
/// different evolutionary generators) can stop in different dents of it,
/// either one the lower. Measured over 200 trials (p99 / largest): position
/// 0.22 / 0.60 std, rotation 0.18, diameter 0.14 at sigma 0.2; position
/// 0.09 / 0.12 std, rotation 0.01, diameter 0.05 at sigma 0.02.
fn agreement_tolerance(sigma: f64) -> (f64, f64, f64) {
    if sigma >= 0.1 {
        (0.75, 0.75, 0.75)
    } else {
        (0.25, 0.25, 0.25)
    }
}

fn check(sigma: f64, s: &Summary, pos_limit: f64) {
    eprintln!(
        "sigma {sigma}: {} trials; firmware / CRLB: pos {:.3} rot {:.3} scale {:.3}; \
         reference / CRLB: pos {:.3} rot {:.3} scale {:.3}",
        s.n, s.fw_ratio.0, s.fw_ratio.1, s.fw_ratio.2, s.ref_ratio.0, s.ref_ratio.1, s.ref_ratio.2
    );
    eprintln!(
        "sigma {sigma}: p99 |fw - ref|: pos {:.2e} px, rot {:.2e} deg, d {:.2e} px \
         (mean CRLB std: x {:.2e} px, theta {:.2e} deg, d {:.2e} px); max scale error {:.3} %; \
         firmware ms per candidate: grid {:.1}, scale {:.1}, refine {:.1}",
        s.p99_delta.0,
        s.p99_delta.1,
        s.p99_delta.2,
        s.crlb_std.0,
        s.crlb_std.1,
        s.crlb_std.2,
        100.0 * s.max_scale_err,
        s.fw_ms[0],
        s.fw_ms[1],
        s.fw_ms[2]
    );
    eprintln!(
        "sigma {sigma}: median firmware std / reference std: x {:.3}, theta {:.3}, d {:.3}",
        s.std_ratio.0, s.std_ratio.1, s.std_ratio.2
    );
    assert!(s.fw_ratio.0 <= slack(pos_limit, CV_POS, s.n), "position");
    assert!(s.fw_ratio.1 <= slack(pos_limit, CV_ABS, s.n), "rotation");
    assert!(s.max_scale_err < 0.05, "scale");
    let tol = agreement_tolerance(sigma);
    assert!(
        s.p99_delta.0 <= tol.0 * s.crlb_std.0,
        "position vs reference"
    );
    assert!(
        s.p99_delta.1 <= tol.1 * s.crlb_std.1,
        "rotation vs reference"
    );
    assert!(
        s.p99_delta.2 <= tol.2 * s.crlb_std.2,
        "diameter vs reference"
    );
    // The reported std: the same information matrix and the same clipping-
    // aware noise estimate as the reference (edge pixels binned to 1/256).
    for r in [s.std_ratio.0, s.std_ratio.1, s.std_ratio.2] {
        assert!((r - 1.0).abs() < 0.03, "std ratio {r}");
    }
}

#[test]
fn firmware_refinement_reaches_the_bound_at_sigma_0_2() {
    let s = protocol(0.2, trials_from_env(40));
    check(0.2, &s, 1.3);
}

#[test]
fn firmware_refinement_reaches_the_bound_at_sigma_0_02() {
    let s = protocol(0.02, trials_from_env(24));
    check(0.02, &s, 1.5);
}

#[test]
fn work_is_the_configured_count_on_very_different_images() {
    let cfg = firmware_config();
    let want = refine_work(&cfg).unwrap();
    // A noisy marker (the chain's refinement and junction stage), and a
    // flat grey frame with the marker's start (the refinement alone).
    let t = run_trial(0.2, 3, 0, &cfg).expect("a trial");
    let jw = junction_work(&JunctionConfig::for_s_max(cfg.s_max));
    assert!(jw.model_evals == 7 && jw.pixel_visits > 0, "{jw:?}");
    assert_eq!(
        t.firmware.work.model_evals,
        want.model_evals + jw.model_evals
    );
    assert_eq!(
        t.firmware.work.pixel_visits,
        want.pixel_visits + jw.pixel_visits
    );
    let sw = scale_work(&scale_config()).unwrap();
    let (_, img, _, x0, y0) = protocol_image(0.02, 3, 1).expect("an image");
    let seed = ScaleSeed {
        x: Coord::from_num(x0),
        y: Coord::from_num(y0),
        theta: FineAngle(0),
    };
    assert_eq!(
        search_scale(&Frame(&img), &seed, &scale_config())
            .unwrap()
            .work,
        sw
    );
    let flat_small = Gray8::filled(75, 75, 7);
    match search_scale(&Frame(&flat_small), &seed, &scale_config()) {
        Err(quadmark_firmware::error::Error::NoFit) => {}
        other => panic!("flat frame scale search: {other:?}"),
    }
    let flat = Gray8::filled(75, 75, 128);
    let start = to_fx(&t.truth);
    match refine(&Frame(&flat), &start, &cfg) {
        Ok(f) => assert_eq!(f.work, want),
        Err(e) => panic!("flat frame: {e:?}"),
    }
    eprintln!("work per candidate: refine {want:?}, scale search {sw:?}");
}

/// The scale search from the reference's grid winner picks the reference's
/// rungs: both score the same model (the fixed one within 1.5e-5 of full
/// scale per pixel) on the same pixels, so the rung order of their mean
/// squared residuals agrees unless two rungs score within that error.
#[test]
fn scale_search_matches_the_reference() {
    let ecfg = EstimatorConfig::for_diameters(D_MIN, D_MAX);
    let (mut same, mut n, mut worst_rel) = (0, 0, 0.0f64);
    let mut worst_contrast: f64 = 0.0;
    for (k, sigma) in (0..30u64).map(|k| (k, if k % 2 == 0 { 0.2 } else { 0.02 })) {
        let Some((_, img, pix, x0, y0)) = protocol_image(sigma, 11, k) else {
            continue;
        };
        let view = ImageView {
            pix: &pix,
            width: img.width,
            height: img.height,
        };
        let Some(g) = ref_grid(&view, x0, y0, &ecfg.grid) else {
            continue;
        };
        let Some(want) = ref_scale(&view, &g, D_MIN, D_MAX, &ecfg.grid) else {
            continue;
        };
        let seed = ScaleSeed {
            x: Coord::from_num(g.x),
            y: Coord::from_num(g.y),
            theta: rad_to_fine(g.theta_sub),
        };
        let got = from_fx(
            &search_scale(&Frame(&img), &seed, &scale_config())
                .unwrap()
                .params,
        );
        n += 1;
        let rel = ((got.pose.sx - want.params.pose.sx) / want.params.pose.sx)
            .abs()
            .max(((got.pose.sy - want.params.pose.sy) / want.params.pose.sy).abs());
        worst_rel = worst_rel.max(rel);
        if rel < 1e-4 {
            same += 1;
            worst_contrast = worst_contrast
                .max((got.contrast.yb - want.params.contrast.yb).abs())
                .max((got.contrast.yw - want.params.contrast.yw).abs());
        }
    }
    eprintln!(
        "scale search: {same} of {n} on the reference's rungs, worst relative semi-axis \
         difference {worst_rel:.2e}, worst contrast difference there {worst_contrast:.2e}"
    );
    assert!(n >= 25);
    assert!(same * 10 >= n * 9, "{same} of {n}");
    // A differing pick is a neighbouring fine rung (2 %) at most.
    assert!(worst_rel < 0.021, "{worst_rel}");
    // The rung lengths agree to the Length LSB (2^-16 px), the contrast to the
    // rounding of the least-squares sums (far below an 8-bit level).
    assert!(worst_contrast < 1e-5, "{worst_contrast}");
}

/// Diagnostics (not a check): one protocol trial under several refinement
/// settings. `QUADMARK_FW_TRIAL=sigma,index`.
#[test]
#[ignore]
fn diagnose_one_trial() {
    let spec = std::env::var("QUADMARK_FW_TRIAL").unwrap_or_else(|_| "0.02,0".into());
    let mut it = spec.split(',');
    let sigma: f64 = it.next().unwrap().parse().unwrap();
    let index: u64 = it.next().unwrap().parse().unwrap();
    let (truth, img, pix, x0, y0) = protocol_image(sigma, 1, index).unwrap();
    let ecfg = EstimatorConfig::for_diameters(D_MIN, D_MAX);
    let side = img.width;
    let r = estimate_at(&pix, side, side, x0, y0, &ecfg, None).unwrap();
    eprintln!(
        "truth {:?}\nref   {:?} l2 {}",
        truth.pose, r.params.pose, r.l2
    );
    for (passes, gn, es) in [
        (2u8, 8u8, 40u16),
        (2, 20, 40),
        (4, 8, 40),
        (2, 8, 0),
        (1, 40, 0),
    ] {
        let mut cfg = firmware_config();
        cfg.passes = passes;
        cfg.gn_iters = gn;
        cfg.es_gens = es;
        let f = firmware_chain(&img, x0, y0, &cfg).unwrap();
        let p = from_fx(&f.params);
        let (dp, dr, _) = errors(&p, &r.params);
        eprintln!(
            "fw {passes}x({gn} GN + {es} ES): |fw-ref| pos {dp:.2e} rot {dr:.2e} l2 {:.6}",
            f.l2.to_num::<f64>()
        );
    }
}
