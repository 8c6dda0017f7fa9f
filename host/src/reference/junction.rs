//! The junction stage in f64: the sectors' crossing fitted on its own, the
//! counterpart of `quadmark_firmware::junction` (its module docs give the
//! reasoning: under perspective the affine fit follows the ring's ellipse,
//! whose centre is not the junction's image; the two sector lines stay
//! straight and cross at it).
//!
//! The same pixels (centres within `radius * min(sx, sy) - sqrt(2) / 2` of
//! the refined centre, inside the box of `half` around it), the same model
//! (`C(1 - a - b + 2ab)` with exact half-plane coverages), the same four
//! parameters (`x`, `y`, the lines' bisector `theta` and shear `psi`), the
//! same damped Gauss–Newton on the Jacobi-scaled normal equations, and the
//! same Hausman and likelihood-ratio tests; only the arithmetic differs.

use super::blur::{cdf, phi};
use super::crlb::PoseStd;
use super::grid::halfplane_coverage;
use super::model::{Contrast, Params};
use super::refine::ImageView;
use nalgebra::{Matrix2, Matrix4, Vector4};

/// Settings (the firmware's `JunctionConfig` defaults).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JunctionConfig {
    /// Gauss–Newton trials (0: off).
    pub iters: usize,
    /// Fit disk radius as a share of the smaller semi-axis.
    pub radius: f64,
    /// Half side of the pixel box, px.
    pub half: i64,
    /// Hausman thresholds: position (2 degrees of freedom), angle (1).
    pub chi2_pos: f64,
    /// See `chi2_pos`.
    pub chi2_theta: f64,
    /// Likelihood-ratio threshold on the lines' pixels (four degrees of
    /// freedom), required for either move.
    pub chi2_lr: f64,
    /// Largest move of the centre, px.
    pub max_move: f64,
    /// Largest move of the centre per pixel of `sqrt(s_max^2 - s_min^2)`
    /// (the firmware's `JunctionConfig::tilt_move`).
    pub tilt_move: f64,
}

impl JunctionConfig {
    /// Defaults for semi-axes up to `s_max` px (the firmware's: 6 trials,
    /// `firmware::junction::JunctionConfig::for_s_max`).
    pub fn for_s_max(s_max: f64) -> Self {
        JunctionConfig {
            iters: 6,
            radius: 0.55,
            half: ((s_max * 0.55).ceil() as i64 + 1).clamp(1, 200),
            chi2_pos: 13.8,
            chi2_theta: 10.8,
            chi2_lr: 18.5,
            max_move: 1.5,
            tilt_move: quadmark_firmware::junction::TILT_MOVE.to_num::<f64>(),
        }
    }
}

/// What the stage did.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct JunctionOutcome {
    /// The centre is the lines' crossing.
    pub moved_centre: bool,
    /// The angle is the lines' bisector.
    pub moved_theta: bool,
    /// Hausman statistics of the position and the angle.
    pub h_pos: f64,
    /// See `h_pos`.
    pub h_theta: f64,
    /// The likelihood-ratio statistic.
    pub lr: f64,
}

const PSI_MAX: f64 = std::f64::consts::PI / 6.0;
const CAP: [f64; 4] = [1.0, 1.0, 0.1, 0.1];

struct Sums {
    a: Matrix4<f64>,
    g: Vector4<f64>,
    ss: f64,
    ss_edge: f64,
    n_edge: usize,
}

/// Derivative of [`halfplane_coverage`] along `d`: the chord of the line
/// through the pixel square.
fn chord(d: f64, nx: f64, ny: f64) -> f64 {
    let a = nx.abs().max(ny.abs());
    let b = nx.abs().min(ny.abs());
    let t = d + 0.5 * (a + b);
    if t <= 0.0 || t >= a + b {
        0.0
    } else if b < 1e-12 || (t >= b && t <= a) {
        1.0 / a
    } else if t < b {
        t / (a * b)
    } else {
        (a + b - t) / (a * b)
    }
}

/// The coverage of a line at signed distance `d` (normal `(nx, ny)`) and
/// its derivative along `d`: the pixel square's exact share and chord, or,
/// for a footprint `fw > 0` (the blur stage's Gaussian, pixel included),
/// `Phi(d / fw)` and `phi(d / fw) / fw`, exactly 0 or 1 with no derivative
/// from `|d / fw| = 6` on (the firmware's `normal_table` reach).
fn line_share(d: f64, nx: f64, ny: f64, fw: f64) -> (f64, f64) {
    if fw > 0.0 {
        let z = d / fw;
        if z.abs() >= 6.0 {
            (if z > 0.0 { 1.0 } else { 0.0 }, 0.0)
        } else {
            (cdf(z), phi(z) / fw)
        }
    } else {
        (halfplane_coverage(d, nx, ny), chord(d, nx, ny))
    }
}

/// The Jacobian and cost of one pass; parameters `[x, y, theta, psi]`.
fn pass(pixels: &[(f64, f64, f64)], v: &[f64; 4], c: &Contrast, fw: f64) -> Sums {
    let [x, y, theta, psi] = *v;
    let (ta, tb) = (theta - 0.5 * psi, theta + 0.5 * psi);
    let na = (ta.cos(), ta.sin());
    let nb = (-tb.sin(), tb.cos());
    let slope = if c.xw > c.xb {
        (c.yw - c.yb) / (c.xw - c.xb)
    } else {
        0.0
    };
    let mut s = Sums {
        a: Matrix4::zeros(),
        g: Vector4::zeros(),
        ss: 0.0,
        ss_edge: 0.0,
        n_edge: 0,
    };
    for &(i, j, o) in pixels {
        let (dx, dy) = (i - x, j - y);
        let (da, la) = (na.0 * dx + na.1 * dy, -na.1 * dx + na.0 * dy);
        let (db, lb) = (nb.0 * dx + nb.1 * dy, -nb.1 * dx + nb.0 * dy);
        let (ca, cha) = line_share(da, na.0, na.1, fw);
        let (cb, chb) = line_share(db, nb.0, nb.1, fw);
        let w = (1.0 - ca - cb + 2.0 * ca * cb).clamp(0.0, 1.0);
        let r = c.apply(w) - o;
        s.ss += r * r;
        let k = if w > c.xb && w < c.xw { slope } else { 0.0 };
        if (cha == 0.0 && chb == 0.0) || k == 0.0 {
            continue;
        }
        s.ss_edge += r * r;
        s.n_edge += 1;
        let (ga, gb) = ((2.0 * cb - 1.0) * cha, (2.0 * ca - 1.0) * chb);
        let e = Vector4::new(
            -(ga * na.0 + gb * nb.0),
            -(ga * na.1 + gb * nb.1),
            ga * la + gb * lb,
            0.5 * (gb * lb - ga * la),
        ) * k;
        s.a += e * e.transpose();
        s.g += e * r;
    }
    s
}

/// The damped, Jacobi-scaled Gauss–Newton step, capped per parameter.
fn step(s: &Sums, lambda: f64) -> Option<Vector4<f64>> {
    let d = Vector4::from_fn(|k, _| s.a[(k, k)].max(0.0).sqrt());
    if d.iter().any(|x| *x == 0.0) {
        return None;
    }
    let m = Matrix4::from_fn(|p, q| s.a[(p, q)] / (d[p] * d[q])) + Matrix4::identity() * lambda;
    let y = m.cholesky()?.solve(&(-s.g.component_div(&d)));
    Some(Vector4::from_fn(|k, _| {
        (y[k] / d[k]).clamp(-CAP[k], CAP[k])
    }))
}

/// Fit the crossing of the refined `params` (whose `std` is `std`) and move
/// the centre and the angle where the tests say so; returns the parameters,
/// the `std` and what moved. Unchanged where the stage is off, `std` is
/// missing, fewer than 16 edge pixels lie in the disk, or the crossing
/// lands at `max_move` or at the shear's limit of 30 degrees.
pub fn junction(
    img: &ImageView,
    params: &Params,
    std: Option<PoseStd>,
    cfg: &JunctionConfig,
) -> (Params, Option<PoseStd>, JunctionOutcome) {
    junction_blurred(img, params, std, cfg, 0.0)
}

/// [`junction`] with the lines blurred by a Gaussian footprint of `fw` px
/// (0: the exact pixel squares).
pub fn junction_blurred(
    img: &ImageView,
    params: &Params,
    std: Option<PoseStd>,
    cfg: &JunctionConfig,
    fw: f64,
) -> (Params, Option<PoseStd>, JunctionOutcome) {
    let none = (*params, std, JunctionOutcome::default());
    let Some(std_a) = std else {
        return none;
    };
    if cfg.iters == 0 {
        return none;
    }
    let p = &params.pose;
    let rad = (p.sx.min(p.sy) * cfg.radius - std::f64::consts::FRAC_1_SQRT_2).max(0.0);
    let (oi, oj) = ((p.x + 0.5).floor() as i64, (p.y + 0.5).floor() as i64);
    let mut pixels = Vec::new();
    for j in oj - cfg.half..=oj + cfg.half {
        for i in oi - cfg.half..=oi + cfg.half {
            let (dx, dy) = (i as f64 - p.x, j as f64 - p.y);
            if dx * dx + dy * dy >= rad * rad {
                continue;
            }
            if let Some(o) = img.get(i, j) {
                pixels.push((i as f64, j as f64, o));
            }
        }
    }
    let c = &params.contrast;
    let mut v = [p.x, p.y, p.theta, 0.0];
    let mut cur = pass(&pixels, &v, c, fw);
    let ss_start = cur.ss;
    let mut lambda = 2f64.powi(-10);
    for _ in 0..cfg.iters {
        let st = step(&cur, lambda);
        let mut trial = v;
        if let Some(st) = st {
            for (t, d) in trial.iter_mut().zip(st.iter()) {
                *t += d;
            }
            trial[0] = trial[0].clamp(p.x - cfg.max_move, p.x + cfg.max_move);
            trial[1] = trial[1].clamp(p.y - cfg.max_move, p.y + cfg.max_move);
            trial[3] = trial[3].clamp(-PSI_MAX, PSI_MAX);
        }
        let t = pass(&pixels, &trial, c, fw);
        if st.is_some() && t.ss < cur.ss {
            v = trial;
            cur = t;
            lambda = (lambda * 5.0 / 16.0).max(2f64.powi(-20));
        } else {
            lambda = (lambda * 10.0).min(2f64.powi(16));
        }
    }
    let (dx, dy) = (v[0] - p.x, v[1] - p.y);
    if cur.n_edge < 16
        || dx.abs() >= cfg.max_move
        || dy.abs() >= cfg.max_move
        || v[3].abs() >= PSI_MAX
    {
        return none;
    }
    let s2 = cur.ss_edge / (cur.n_edge - 4) as f64;
    let Some(inv) = cur.a.try_inverse() else {
        return none;
    };
    let cov = inv * s2;
    let floor = |l: f64, a: f64| (l - a).max(l / 5.0);
    let dm = Matrix2::new(
        floor(cov[(0, 0)], std_a.x * std_a.x),
        cov[(0, 1)],
        cov[(1, 0)],
        floor(cov[(1, 1)], std_a.y * std_a.y),
    );
    let h_pos = match dm.try_inverse() {
        Some(di) if dm.determinant() > 0.0 => {
            let u = nalgebra::Vector2::new(dx, dy);
            (u.transpose() * di * u)[(0, 0)]
        }
        _ => dx * dx / dm[(0, 0)] + dy * dy / dm[(1, 1)],
    };
    let pi = std::f64::consts::PI;
    let dth = (v[2] - p.theta + 0.5 * pi).rem_euclid(pi) - 0.5 * pi;
    let sa = std_a.theta_deg.to_radians();
    let h_theta = dth * dth / floor(cov[(2, 2)], sa * sa);
    // The larger of the edge pixels' and the disk's residual variance at
    // the crossing (the firmware's): an F statistic's denominator.
    let lr = (ss_start - cur.ss) / s2.max(cur.ss / (pixels.len() as f64 - 4.0));
    // The firmware's bound on the move by the tilt (`tilt_move` times
    // sqrt(s_max^2 - s_min^2): perspective moves a round marker's crossing
    // nowhere).
    let within_tilt = dx.hypot(dy) <= cfg.tilt_move * (p.sx * p.sx - p.sy * p.sy).abs().sqrt();
    let outcome = JunctionOutcome {
        moved_centre: h_pos > cfg.chi2_pos && lr > cfg.chi2_lr && within_tilt,
        moved_theta: h_theta > cfg.chi2_theta && lr > cfg.chi2_lr,
        h_pos,
        h_theta,
        lr,
    };
    let mut out = *params;
    let mut std = std_a;
    if outcome.moved_centre {
        out.pose.x = v[0];
        out.pose.y = v[1];
        std.x = cov[(0, 0)].sqrt();
        std.y = cov[(1, 1)].sqrt();
    }
    if outcome.moved_theta {
        out.pose.theta = v[2].rem_euclid(pi);
        std.theta_deg = cov[(2, 2)].sqrt().to_degrees();
    }
    (out, Some(std), outcome)
}
