//! The blur stage in f64: the refined fit redone with the optics' blur in the
//! model, the counterpart of `quadmark_firmware::blur` (whose module docs
//! carry the reasoning and the error budget).
//!
//! MARKER.md's image model is area sampling: an edge is at most one pixel
//! wide, and the contrast curve can only steepen it. A real lens blurs; a
//! blurred edge fitted with the area-sampled model biases position, angle
//! and above all scale (the ring fills in). This stage models a pixel as the
//! marker seen through an isotropic Gaussian footprint of standard deviation
//! `w` (px), the pixel square and the lens' point-spread function together
//! (`w^2 = 1/12 + sigma_lens^2`; the square's own second moment is `1/12`
//! in every direction), and fits `w` as a tenth parameter and the
//! reflectance `beta` of the surface beyond the quiet zone as an eleventh:
//!
//! - the half-planes `u > 0`, `v > 0` are straight lines at image distances
//!   `a`, `b` (the local axes map to perpendicular image directions), so
//!   their blurred shares are `Phi(a / w)`, `Phi(b / w)`, and the sectors'
//!   white share `s = 1 - pu - pv + 2 pu pv` is exact for this footprint;
//! - a disk `rho < r` (an ellipse in the image) is linearised at the circle
//!   point on the pixel's radial line: its share is `Phi(z)`, `z = (r - rho -
//!   w^2 h / 2) / (w k)`, `k` the local radius' gradient there (local units
//!   per px) and `h` its Hessian's trace (the curvature that moves a blurred
//!   edge inwards);
//! - the white share is `m = a_0.7 s + (a_1.3 - a_1.0) + beta (1 - a_1.3)`
//!   (from `beta = 1`, the quiet zone continued); the product with `s` is
//!   first-order exact at the four places where an axis meets the circle,
//!   as the two edges are perpendicular there. A footprint that reaches
//!   past the quiet zone sees the surround, and `beta` keeps a darker one
//!   from shrinking the ring (the firmware's module docs).
//!
//! The stage runs on the pixels whose centre lies at local radius below
//! `1.3 - sqrt(1/2) / min(sx, sy)` of the refined fit (`blur_set`). A gate
//! first compares the blurred model at `w` = 0.7 px with the exact one on
//! a quarter of them (even `i` and `j`): no better, and the marker is sharp and
//! keeps its fit. Otherwise a damped Gauss–Newton on the eleven parameters
//! from the refined fit, and the blurred fit replaces the exact one only
//! when a likelihood-ratio test says it explains the pixels better:
//! `(SS_exact - SS_blur) / s^2 > chi2_lr`. The estimator then weighs it
//! against the junction stage's move (`estimator::estimate_at`).
//!
//! The white share is multiplied by a plane of light, `1 + gx u + gy v`
//! about the start's centre (`(u, v)` over its larger semi-axis), whose
//! two gains the first trials hold at 0; a score test at that gain-free
//! fit frees them for two more trials where a light gradient shows
//! ([`deblur`]; the firmware's module docs, *The light plane*, carry the
//! reasoning and the measurements).

use super::crlb::PoseStd;
use super::model::{idx, MarkerFrame, Params, Pose, R_MASK, R_RING, R_SECTOR};
use super::refine::{FitSet, ImageView};
use nalgebra::{SMatrix, SVector};

/// Number of parameters: the nine of MARKER.md §4, the footprint width,
/// the background's reflectance and the two gains of the light's plane.
pub const N: usize = idx::N + 4;
/// Parameters of the gain-free fit (the gains held at 0).
pub const N_FLAT: usize = idx::N + 2;
/// Index of the footprint width `w`, px.
pub const W: usize = idx::N;
/// Index of the reflectance `beta` beyond the quiet zone (local radius
/// 1.3), on the coverage scale (the quiet zone 1, the ring 0).
pub const B: usize = idx::N + 1;
/// Largest `beta`.
const B_MAX: f64 = 1.25;
/// Index of the light's gain along image `x`: the white share is
/// multiplied by `1 + gx u + gy v`, `(u, v)` the pixel's offset from the
/// stage's start centre over the start's larger semi-axis.
pub const GX: usize = idx::N + 2;
/// Index of the gain along image `y`.
pub const GY: usize = idx::N + 3;
/// Largest gain magnitude (per larger semi-axis).
const G_MAX: f64 = 0.25;
/// The footprint of an unblurred pixel, `sqrt(1/12)` px: the smallest `w`.
pub const W_MIN: f64 = 0.288_675_134_594_812_9;

type Mat = SMatrix<f64, N, N>;
type Vector = SVector<f64, N>;

/// Settings (the firmware's `BlurConfig` defaults).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BlurConfig {
    /// Gauss–Newton trials (0: off).
    pub iters: usize,
    /// Start of the footprint width, px.
    pub w_start: f64,
    /// Largest footprint width, px.
    pub w_max: f64,
    /// Likelihood-ratio threshold (one degree of freedom).
    pub chi2_lr: f64,
    /// The gains' score test runs after this many gain-free trials (at
    /// most `iters`)...
    pub gain_at: usize,
    /// ... and where it passes `chi2_gain`, this many trials follow with
    /// the light's gains free (0: the gains stay at 0), in place of the
    /// `iters - gain_at` gain-free ones left.
    pub gain_iters: usize,
    /// The gains' score-test threshold (two degrees of freedom).
    pub chi2_gain: f64,
}

impl Default for BlurConfig {
    fn default() -> Self {
        BlurConfig {
            iters: 4,
            w_start: 0.7,
            w_max: 4.0,
            chi2_lr: 25.0,
            gain_at: 4,
            gain_iters: 2,
            chi2_gain: 13.8,
        }
    }
}

/// What the stage did.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BlurOutcome {
    /// The blurred model's fit replaced the exact one.
    pub accepted: bool,
    /// The fitted footprint width `w`, px (`0` when the stage did not run).
    pub w: f64,
    /// The lens' blur `sqrt(w^2 - 1/12)`, px.
    pub sigma_lens: f64,
    /// The likelihood-ratio statistic.
    pub lr: f64,
    /// The gains' score statistic (0 where the stage stopped before it).
    pub score: f64,
    /// The gains were freed (the score test passed).
    pub gains: bool,
}

/// Standard normal density.
pub fn phi(z: f64) -> f64 {
    (-0.5 * z * z).exp() / (2.0 * std::f64::consts::PI).sqrt()
}

/// Standard normal distribution function.
pub fn cdf(z: f64) -> f64 {
    0.5 * libm::erfc(-z / std::f64::consts::SQRT_2)
}

/// Per-step caps: x, y (px), theta (rad), sx, sy (px), contrast, w (px),
/// beta,
/// the gains.
const CAP: [f64; N] = [
    0.5, 0.5, 0.05, 0.5, 0.5, 0.1, 0.1, 0.1, 0.1, 1.0, 0.1, 0.05, 0.05,
];

/// Blurred white share and its derivatives with respect to
/// `[x, y, theta, sx, sy]`, `w` and `beta`, at pixel centre `(px, py)`: the
/// quiet zone white, the area beyond local radius 1.3 of reflectance
/// `beta`.
pub fn white_blurred(
    pose: &Pose,
    w: f64,
    beta: f64,
    px: f64,
    py: f64,
) -> (f64, [f64; 5], f64, f64) {
    let (sn, cs) = pose.theta.sin_cos();
    let (dx, dy) = (px - pose.x, py - pose.y);
    // Image distances along the local axes' image directions.
    let a = cs * dx + sn * dy;
    let b = -sn * dx + cs * dy;
    let (sx, sy) = (pose.sx, pose.sy);
    let (u, v) = (a / sx, b / sy);
    // d(a, b) / d(x, y, theta).
    let da = [-cs, -sn, b];
    let db = [sn, -cs, -a];
    let (pu, pv) = (cdf(a / w), cdf(b / w));
    let (fu, fv) = (phi(a / w) / w, phi(b / w) / w);
    let s = 1.0 - pu - pv + 2.0 * pu * pv;
    let (su, sv) = (2.0 * pv - 1.0, 2.0 * pu - 1.0);
    // d s / d pose, d w.
    let mut ds = [0.0; 5];
    for k in 0..3 {
        ds[k] = su * fu * da[k] + sv * fv * db[k];
    }
    let ds_w = -(su * fu * a + sv * fv * b) / w;
    // The disks.
    let rho2 = u * u + v * v;
    let rho = rho2.sqrt();
    let (c, cu, cv) = if rho2 > 0.0 {
        let r4 = rho2 * rho2;
        (u * u / rho2, 2.0 * u * v * v / r4, -2.0 * u * u * v / r4)
    } else {
        (1.0, 0.0, 0.0)
    };
    let (rho_u, rho_v) = if rho > 0.0 {
        (u / rho, v / rho)
    } else {
        (0.0, 0.0)
    };
    let ww = 1.0 / (sx * sx) - 1.0 / (sy * sy);
    let k2 = 1.0 / (sy * sy) + c * ww;
    let k = k2.sqrt();
    let (k2_sx, k2_sy) = (-2.0 * c / (sx * sx * sx), -2.0 * (1.0 - c) / (sy * sy * sy));
    // d(u, v) / d(x, y, theta, sx, sy).
    let du = [da[0] / sx, da[1] / sx, da[2] / sx, -u / sx, 0.0];
    let dv = [db[0] / sy, db[1] / sy, db[2] / sy, 0.0, -v / sy];
    let disk = |r: f64| {
        let hh = (1.0 / (sx * sx) - c * ww) / r;
        let (h_c, h_sx, h_sy) = (
            -ww / r,
            -2.0 * (1.0 - c) / (r * sx * sx * sx),
            -2.0 * c / (r * sy * sy * sy),
        );
        let num = r - rho - 0.5 * w * w * hh;
        let z = num / (w * k);
        let f = phi(z);
        // dz/dxi = N_xi / (w k) - z k_xi / k, k_xi = (k2)_xi / (2k).
        let z_u = (-rho_u - 0.5 * w * w * h_c * cu) / (w * k) - z * (ww * cu) / (2.0 * k2);
        let z_v = (-rho_v - 0.5 * w * w * h_c * cv) / (w * k) - z * (ww * cv) / (2.0 * k2);
        let z_sx = (-0.5 * w * w * h_sx) / (w * k) - z * k2_sx / (2.0 * k2);
        let z_sy = (-0.5 * w * w * h_sy) / (w * k) - z * k2_sy / (2.0 * k2);
        let z_w = -hh / k - z / w;
        let mut dz = [0.0; 5];
        for m in 0..5 {
            dz[m] = z_u * du[m] + z_v * dv[m];
        }
        dz[3] += z_sx;
        dz[4] += z_sy;
        (cdf(z), dz.map(|d| f * d), f * z_w)
    };
    let (a7, d7, d7w) = disk(R_SECTOR);
    let (a10, d10, d10w) = disk(R_RING);
    let (a13, d13, d13w) = disk(R_MASK);
    let m = a7 * s + a13 - a10 + beta * (1.0 - a13);
    let mut dm = [0.0; 5];
    for k in 0..5 {
        dm[k] = d7[k] * s + a7 * ds[k] - d10[k] + (1.0 - beta) * d13[k];
    }
    let dm_w = d7w * s + a7 * ds_w - d10w + (1.0 - beta) * d13w;
    (m, dm, dm_w, 1.0 - a13)
}

/// The stage's pixels: centres at local radius below `1.3 - sqrt(1/2) /
/// min(sx, sy)` (their squares inside the mask), in the frame.
pub fn blur_set(img: &ImageView, pose: &Pose) -> FitSet {
    let f = MarkerFrame::new(pose);
    let lim = R_MASK - std::f64::consts::FRAC_1_SQRT_2 / pose.sx.min(pose.sy);
    let (hx, hy) = pose.half_extent(R_MASK);
    let (i0, i1) = ((pose.x - hx).floor() as i64, (pose.x + hx).ceil() as i64);
    let (j0, j1) = ((pose.y - hy).floor() as i64, (pose.y + hy).ceil() as i64);
    let mut set = FitSet::default();
    for j in j0..=j1 {
        for i in i0..=i1 {
            if f.to_local(i as f64, j as f64).norm2() >= lim * lim {
                continue;
            }
            set.total += 1;
            if let Some(o) = img.get(i, j) {
                set.pixels.push((i, j, o));
            }
        }
    }
    set
}

fn params_of(v: &[f64; N]) -> (Params, f64, f64) {
    let mut a = [0.0; idx::N];
    a.copy_from_slice(&v[..idx::N]);
    (Params::from_array(&a), v[W], v[B])
}

/// The light plane's origin and scale: the stage's start centre and larger
/// semi-axis, fixed for the stage.
#[derive(Debug, Clone, Copy)]
struct Plane {
    x0: f64,
    y0: f64,
    inv_s: f64,
}

impl Plane {
    fn of(p: &Pose) -> Self {
        Plane {
            x0: p.x,
            y0: p.y,
            inv_s: 1.0 / p.sx.max(p.sy),
        }
    }

    /// The pixel's plane coordinates `(u, v)`.
    fn at(&self, i: f64, j: f64) -> (f64, f64) {
        ((i - self.x0) * self.inv_s, (j - self.y0) * self.inv_s)
    }
}

/// Normal equations, gradient and cost of `v` over `set`.
fn pass(v: &[f64; N], set: &FitSet, plane: &Plane) -> (Mat, Vector, f64) {
    let (params, w, beta) = params_of(v);
    let c = &params.contrast;
    let mut a = Mat::zeros();
    let mut g = Vector::zeros();
    let mut ss = 0.0;
    for &(i, j, o) in &set.pixels {
        let (fi, fj) = (i as f64, j as f64);
        let (m0, dm, dm_w, dm_b) = white_blurred(&params.pose, w, beta, fi, fj);
        let (pu, pv) = plane.at(fi, fj);
        let gain = 1.0 + v[GX] * pu + v[GY] * pv;
        let m = m0 * gain;
        let r = c.apply(m) - o;
        ss += r * r;
        let slope = c.dapply_dt(m);
        let sg = slope * gain;
        let mut e = Vector::zeros();
        for k in 0..5 {
            e[k] = sg * dm[k];
        }
        let cg = c.gradient(m);
        for k in 0..4 {
            e[idx::XB + k] = cg[k];
        }
        e[W] = sg * dm_w;
        e[B] = sg * dm_b;
        e[GX] = slope * m0 * pu;
        e[GY] = slope * m0 * pv;
        a += e * e.transpose();
        g += e * r;
    }
    (a, g, ss)
}

fn cost(v: &[f64; N], set: &FitSet, plane: &Plane) -> f64 {
    let (params, w, beta) = params_of(v);
    set.pixels
        .iter()
        .map(|&(i, j, o)| {
            let (fi, fj) = (i as f64, j as f64);
            let (m, ..) = white_blurred(&params.pose, w, beta, fi, fj);
            let (pu, pv) = plane.at(fi, fj);
            let r = params.contrast.apply(m * (1.0 + v[GX] * pu + v[GY] * pv)) - o;
            r * r
        })
        .sum()
}

/// `(a, g)` with the gains' rows and columns zeroed: the solve then holds
/// them (a parameter no pixel sees).
fn hold_gains(a: &Mat, g: &Vector) -> (Mat, Vector) {
    let (mut a, mut g) = (*a, *g);
    for k in [GX, GY] {
        a.row_mut(k).fill(0.0);
        a.column_mut(k).fill(0.0);
        g[k] = 0.0;
    }
    (a, g)
}

/// The scaled system `D^-1 (A + ...) D^-1`, `-D^-1 g` and `D = sqrt(diag
/// A)`, with `ridge` on the diagonal; a parameter no pixel sees (a zero
/// diagonal) gets a unit row and a zero right-hand side, so a solve holds
/// it, as in the firmware's `scale_system`.
fn scaled(a: &Mat, g: &Vector, ridge: f64) -> (Mat, Vector, Vector) {
    let d = Vector::from_fn(|k, _| a[(k, k)].max(0.0).sqrt());
    let seen = |k: usize| d[k] > 0.0;
    let m = Mat::from_fn(|p, q| {
        if seen(p) && seen(q) {
            a[(p, q)] / (d[p] * d[q])
        } else if p == q {
            1.0
        } else {
            0.0
        }
    }) + Mat::identity() * ridge;
    let b = Vector::from_fn(|k, _| if seen(k) { -g[k] / d[k] } else { 0.0 });
    (m, b, d)
}

/// `g^T A^-1 g`: the decrease of the sum of squares that a full
/// Gauss–Newton step predicts, on the scaled system with the firmware's
/// ridge (`2^-20`), parameters no pixel sees held; 0 where the factor
/// fails.
fn explained(a: &Mat, g: &Vector) -> f64 {
    let (m, b, _) = scaled(a, g, 2f64.powi(-20));
    m.cholesky().map_or(0.0, |c| b.dot(&c.solve(&b)))
}

/// The damped step on the scaled system; a parameter no pixel sees (a zero
/// diagonal: the background where the footprint does not reach it) is held,
/// as in the firmware's `scale_system`.
fn step(a: &Mat, g: &Vector, lambda: f64) -> Option<Vector> {
    let (m, b, d) = scaled(a, g, lambda);
    let seen = |k: usize| d[k] > 0.0;
    let y = m.cholesky()?.solve(&b);
    Some(Vector::from_fn(|k, _| {
        if seen(k) {
            (y[k] / d[k]).clamp(-CAP[k], CAP[k])
        } else {
            0.0
        }
    }))
}

fn project(v: &mut [f64; N], start: &Params, w_max: f64) {
    let p = &start.pose;
    v[0] = v[0].clamp(p.x - 1.5, p.x + 1.5);
    v[1] = v[1].clamp(p.y - 1.5, p.y + 1.5);
    v[3] = v[3].clamp(0.7 * p.sx, 1.3 * p.sx);
    v[4] = v[4].clamp(0.7 * p.sy, 1.3 * p.sy);
    v[idx::XB] = v[idx::XB].clamp(0.0, 0.45);
    v[idx::YB] = v[idx::YB].clamp(0.0, 1.0);
    v[idx::XW] = v[idx::XW].clamp(0.55, 1.0);
    v[idx::YW] = v[idx::YW].clamp(0.0, 1.0);
    v[W] = v[W].clamp(W_MIN, w_max);
    v[B] = v[B].clamp(0.0, B_MAX);
    v[GX] = v[GX].clamp(-G_MAX, G_MAX);
    v[GY] = v[GY].clamp(-G_MAX, G_MAX);
}

/// One damped trial from `v` with the sums `(a, g, ss)` of its pass,
/// kept where it lowers the cost; the gains held where `gains` is false.
fn trial(
    v: &mut [f64; N],
    sums: &mut (Mat, Vector, f64),
    lambda: &mut f64,
    gains: bool,
    (set, plane, start, w_max): (&FitSet, &Plane, &Params, f64),
) {
    let st = if gains {
        step(&sums.0, &sums.1, *lambda)
    } else {
        let (a, g) = hold_gains(&sums.0, &sums.1);
        step(&a, &g, *lambda)
    };
    let mut t = *v;
    if let Some(st) = st {
        for (x, d) in t.iter_mut().zip(st.iter()) {
            *x += d;
        }
        project(&mut t, start, w_max);
    }
    let c1 = cost(&t, set, plane);
    if st.is_some() && c1 < sums.2 {
        *v = t;
        *sums = pass(v, set, plane);
        *lambda = (*lambda * 5.0 / 16.0).max(2f64.powi(-20));
    } else {
        *lambda = (*lambda * 10.0).min(2f64.powi(16));
    }
}

/// Refit `params` (the accepted, refined fit) with the blurred model and
/// replace it where the likelihood-ratio test says so; returns the
/// parameters, their `std` and what the stage did. Unchanged where the stage
/// is off or the fit has too few pixels.
///
/// The gains of the light's plane are held at 0 for the first
/// `cfg.gain_at` trials; then a score test of the two (`(g^T A^-1 g -
/// g_0^T A_0^-1 g_0) / s^2`, the full and the gain-free system at the
/// gain-free fit) above `cfg.chi2_gain` frees them for `cfg.gain_iters`
/// more trials, in place of the gain-free ones left (the firmware's
/// `blur` module docs, *The light plane*).
pub fn deblur(
    img: &ImageView,
    params: &Params,
    std: Option<PoseStd>,
    cfg: &BlurConfig,
) -> (Params, Option<PoseStd>, BlurOutcome) {
    let none = (*params, std, BlurOutcome::default());
    if cfg.iters == 0 {
        return none;
    }
    let set = blur_set(img, &params.pose);
    let n = set.pixels.len();
    if n <= 2 * N_FLAT {
        return none;
    }
    let plane = Plane::of(&params.pose);
    let ss_exact = super::refine::cost(params, &set);
    let mut v = [0.0; N];
    v[..idx::N].copy_from_slice(&params.to_array());
    v[W] = cfg.w_start;
    // The background as light as the quiet zone: at its start the stage's
    // model is the exact fit's, blurred.
    v[B] = 1.0;
    // The gate: a blurred model at its start no better than the exact one
    // on the quarter of the pixels with even i and j (the firmware's) means
    // a sharp marker (the lens' blur below about 0.4 px).
    let half = FitSet {
        pixels: set
            .pixels
            .iter()
            .copied()
            .filter(|&(i, j, _)| (i | j) & 1 == 0)
            .collect(),
        total: 0,
    };
    let exact_half = super::refine::cost(params, &half);
    if cost(&v, &half, &plane) >= exact_half {
        let outcome = BlurOutcome {
            w: cfg.w_start,
            ..BlurOutcome::default()
        };
        return (*params, std, outcome);
    }
    let mut sums = pass(&v, &set, &plane);
    let mut lambda = 2f64.powi(-10);
    let ctx = (&set, &plane, params, cfg.w_max);
    let at = cfg.gain_at.min(cfg.iters);
    for _ in 0..at {
        trial(&mut v, &mut sums, &mut lambda, false, ctx);
    }
    let s2_flat = sums.2 / (n - N_FLAT) as f64;
    let (a0, g0) = hold_gains(&sums.0, &sums.1);
    let score = if s2_flat > 0.0 {
        ((explained(&sums.0, &sums.1) - explained(&a0, &g0)) / s2_flat).max(0.0)
    } else {
        0.0
    };
    let gains = cfg.gain_iters > 0 && score > cfg.chi2_gain;
    let rest = if gains {
        cfg.gain_iters
    } else {
        cfg.iters - at
    };
    for _ in 0..rest {
        trial(&mut v, &mut sums, &mut lambda, gains, ctx);
    }
    let (a, _, ss) = sums;
    let s2 = ss / (n - if gains { N } else { N_FLAT }) as f64;
    let lr = if s2 > 0.0 { (ss_exact - ss) / s2 } else { 0.0 };
    let w = v[W];
    let outcome = BlurOutcome {
        accepted: lr > cfg.chi2_lr,
        w,
        sigma_lens: (w * w - W_MIN * W_MIN).max(0.0).sqrt(),
        lr,
        score,
        gains,
    };
    if !outcome.accepted {
        return (*params, std, outcome);
    }
    let (mut out, ..) = params_of(&v);
    out.pose.theta = out.pose.theta.rem_euclid(std::f64::consts::PI);
    // Gains never freed carry no uncertainty into the pose's.
    let info = if gains { a } else { hold_gains(&a, &sums.1).0 };
    let std = pose_std(&info, s2).or(std);
    (out, std, outcome)
}

/// The pose `std` from the stage's information: the Schur complement of
/// the nuisance block (contrast, `w`, `beta` and the gains; a held gain's
/// zero rows drop out), pseudo-inverted as in
/// `refine::pose_covariance`.
fn pose_std(info: &Mat, s2: f64) -> Option<PoseStd> {
    const P: usize = idx::N_POSE;
    const Q: usize = N - idx::N_POSE;
    let a = info.fixed_view::<P, P>(0, 0).into_owned();
    let b = info.fixed_view::<P, Q>(0, P).into_owned();
    let d = info.fixed_view::<Q, Q>(P, P).into_owned();
    let dmax = d.diagonal().max();
    let dp = d.pseudo_inverse(1e-9 * dmax.max(1e-300)).ok()?;
    let cov = (a - b * dp * b.transpose()).try_inverse()? * s2;
    super::crlb::std_from_cov(&cov)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose() -> Pose {
        Pose {
            x: 30.3,
            y: 29.6,
            theta: 0.7,
            sx: 14.0,
            sy: 10.5,
        }
    }

    #[test]
    fn derivatives_match_finite_differences() {
        let p0 = pose();
        let (w, beta) = (1.3, 0.6);
        let h = [1e-6, 1e-6, 1e-7, 1e-6, 1e-6];
        let mut beta_seen = 0.0f64;
        for j in (12..48).step_by(3) {
            for i in (12..48).step_by(2) {
                let (fi, fj) = (i as f64, j as f64);
                let (_, dm, dm_w, dm_b) = white_blurred(&p0, w, beta, fi, fj);
                let arr = p0.to_array_pose();
                for k in 0..5 {
                    let (mut up, mut dn) = (arr, arr);
                    up[k] += h[k];
                    dn[k] -= h[k];
                    let fd = (white_blurred(&Pose::from_array_pose(&up), w, beta, fi, fj).0
                        - white_blurred(&Pose::from_array_pose(&dn), w, beta, fi, fj).0)
                        / (2.0 * h[k]);
                    assert!(
                        (fd - dm[k]).abs() < 1e-6,
                        "k {k} at ({i},{j}): {fd} vs {}",
                        dm[k]
                    );
                }
                let fd = (white_blurred(&p0, w + 1e-6, beta, fi, fj).0
                    - white_blurred(&p0, w - 1e-6, beta, fi, fj).0)
                    / 2e-6;
                assert!((fd - dm_w).abs() < 1e-6, "w at ({i},{j}): {fd} vs {dm_w}");
                let fd = (white_blurred(&p0, w, beta + 1e-6, fi, fj).0
                    - white_blurred(&p0, w, beta - 1e-6, fi, fj).0)
                    / 2e-6;
                assert!(
                    (fd - dm_b).abs() < 1e-6,
                    "beta at ({i},{j}): {fd} vs {dm_b}"
                );
                beta_seen = beta_seen.max(dm_b);
            }
        }
        // Some pixels reach past the quiet zone.
        assert!(beta_seen > 0.3, "{beta_seen}");
    }

    /// White reflectance at a point (MARKER.md §1; white beyond the ring).
    fn white_at(f: &MarkerFrame, x: f64, y: f64) -> f64 {
        let q = f.to_local(x, y);
        let rho2 = q.norm2();
        let inner = R_SECTOR * R_SECTOR;
        if rho2 < inner {
            f64::from(q.x * q.y > 0.0)
        } else if rho2 < R_RING * R_RING {
            0.0
        } else {
            1.0
        }
    }

    #[test]
    fn blurred_share_matches_a_continuous_blur() {
        // Reference: the marker integrated over the pixel square convolved
        // with a continuous Gaussian of the lens' sigma (the separable
        // footprint Phi((t + 1/2) / s) - Phi((t - 1/2) / s) per axis, on a
        // 0.05 px grid). Pixels within 1.1 outer radii of the centre.
        for (p0, sigma, tol) in [
            (
                Pose {
                    x: 32.25,
                    y: 31.6,
                    theta: 0.4,
                    sx: 13.0,
                    sy: 13.0,
                },
                0.7,
                0.012,
            ),
            (
                Pose {
                    x: 32.25,
                    y: 31.6,
                    theta: 0.4,
                    sx: 13.0,
                    sy: 13.0,
                },
                1.5,
                0.012,
            ),
            (
                Pose {
                    x: 31.7,
                    y: 32.1,
                    theta: 1.1,
                    sx: 15.0,
                    sy: 9.0,
                },
                1.0,
                0.015,
            ),
        ] {
            let f = MarkerFrame::new(&p0);
            let step: f64 = 0.05;
            let reach = 0.5 + 4.0 * sigma;
            let n = (2.0 * reach / step).ceil() as i64;
            let taps: Vec<(f64, f64)> = (0..=n)
                .map(|k| {
                    let t = -reach + k as f64 * step;
                    (t, (cdf((t + 0.5) / sigma) - cdf((t - 0.5) / sigma)) * step)
                })
                .collect();
            let norm: f64 = taps.iter().map(|t| t.1).sum();
            let w = (sigma * sigma + W_MIN * W_MIN).sqrt();
            let (mut worst, mut s2, mut count): (f64, f64, f64) = (0.0, 0.0, 0.0);
            for j in (16..48).step_by(2) {
                for i in (16..48).step_by(2) {
                    let (fi, fj) = (i as f64, j as f64);
                    if (fi - p0.x).hypot(fj - p0.y) > 1.1 * p0.sx.max(p0.sy) {
                        continue;
                    }
                    let mut acc = 0.0;
                    for &(ty, wy) in &taps {
                        for &(tx, wx) in &taps {
                            acc += wx * wy * white_at(&f, fi + tx, fj + ty);
                        }
                    }
                    let truth = acc / (norm * norm);
                    let (m, ..) = white_blurred(&p0, w, 1.0, fi, fj);
                    let e = m - truth;
                    worst = worst.max(e.abs());
                    s2 += e * e;
                    count += 1.0;
                }
            }
            let rms = (s2 / count).sqrt();
            eprintln!("sigma {sigma} sx {}: worst {worst:.4} rms {rms:.5}", p0.sx);
            assert!(worst < tol, "sigma {sigma}: worst {worst}");
            assert!(rms < 0.3 * tol, "sigma {sigma}: rms {rms}");
        }
    }

    /// The stage on an 80x80 image of `truth`, area-sampled over a surround
    /// of reflectance `surround` beyond the quiet zone and blurred by a
    /// sampled Gaussian of `sigma` px, no noise, started from the truth.
    fn deblur_blurred(truth: &Params, sigma: f64, surround: f64) -> (Params, BlurOutcome) {
        deblur_lit(truth, sigma, surround, (0.0, 0.0), &BlurConfig::default())
    }

    /// [`deblur_blurred`] with the blurred reflectance lit by the plane `1
    /// + gx u + gy v` about the true centre (`(u, v)` the offset over the
    /// larger semi-axis), the stage set by `cfg`.
    fn deblur_lit(
        truth: &Params,
        sigma: f64,
        surround: f64,
        (gx, gy): (f64, f64),
        cfg: &BlurConfig,
    ) -> (Params, BlurOutcome) {
        let f = MarkerFrame::new(&truth.pose);
        let (wd, ht) = (80usize, 80usize);
        let sharp: Vec<f64> = (0..wd * ht)
            .map(|k| {
                let c = f.coverage((k % wd) as f64, (k / wd) as f64);
                c.white + surround * (1.0 - c.mask)
            })
            .collect();
        let plane = Plane::of(&truth.pose);
        let pix: Vec<f64> = crate::synth::gaussian_blur(&sharp, wd, ht, sigma)
            .iter()
            .enumerate()
            .map(|(k, &m)| {
                let (u, v) = plane.at((k % wd) as f64, (k / wd) as f64);
                truth.contrast.apply(m * (1.0 + gx * u + gy * v))
            })
            .collect();
        let img = ImageView {
            pix: &pix,
            width: wd,
            height: ht,
        };
        let (p, _, out) = deblur(&img, truth, None, cfg);
        eprintln!("{out:?}\n{:?}", p.pose);
        (p, out)
    }

    /// The blur-recovery tests' marker: centre (40.37, 39.71), angle 0.9
    /// rad, semi-axes `sx` and 12 px, contrast curve through `(xb, 0.1)`
    /// and `(xw, 0.9)`.
    fn recovery_marker(sx: f64, (xb, xw): (f64, f64)) -> Params {
        Params {
            pose: Pose {
                x: 40.37,
                y: 39.71,
                theta: 0.9,
                sx,
                sy: 12.0,
            },
            contrast: crate::reference::model::Contrast {
                xb,
                yb: 0.1,
                xw,
                yw: 0.9,
            },
        }
    }

    /// `truth` blurred by a lens of `sigma` over a surround of `bg`
    /// ([`deblur_blurred`]): the stage accepts its fit and finds the lens'
    /// sigma, the centre and both semi-axes within `tol` (sigma, centre
    /// distance, semi-axis, px).
    fn assert_recovers(truth: &Params, (sigma, bg): (f64, f64), tol: (f64, f64, f64)) {
        let (p, out) = deblur_blurred(truth, sigma, bg);
        assert!(out.accepted);
        assert!((out.sigma_lens - sigma).abs() < tol.0, "{}", out.sigma_lens);
        let q = p.pose;
        assert!((q.x - truth.pose.x).hypot(q.y - truth.pose.y) < tol.1);
        assert!(
            (q.sx - truth.pose.sx).abs() < tol.2 && (q.sy - truth.pose.sy).abs() < tol.2,
            "{} {}",
            q.sx,
            q.sy
        );
    }

    #[test]
    fn recovers_the_lens_blur_and_the_pose() {
        // An area-sampled marker blurred by a sampled Gaussian of 1.2 px,
        // no noise; the stage starts from the true pose with the exact
        // model's fit and finds the lens' sigma and keeps the pose.
        let truth = recovery_marker(15.0, (0.05, 0.95));
        assert_recovers(&truth, (1.2, 0.0), (0.06, 0.005, 0.02));
    }

    /// The same marker under a 2 px blur on a background of 0.4 beyond the
    /// quiet zone (the lens spreads it over the whole quiet zone): the
    /// stage finds the lens' sigma, the background and the pose.
    #[test]
    fn recovers_the_background_beyond_the_quiet_zone() {
        let truth = recovery_marker(14.0, (0.0, 1.0));
        assert_recovers(&truth, (2.0, 0.4), (0.1, 0.01, 0.03));
    }

    /// A marker lit by a plane of light (gains 0.06 and -0.04 per larger
    /// semi-axis: 16 % across the marker's mask) under a 1.5 px lens blur,
    /// no noise: the score test frees the gains and the fit finds the
    /// centre within 0.005 px (measured: 0.0022); with the gains held it is
    /// off by more than 0.05 px (0.094).
    #[test]
    fn recovers_the_pose_under_a_plane_of_light() {
        let truth = recovery_marker(15.0, (0.0, 1.0));
        let lit = (0.06, -0.04);
        let off = |p: &Params| (p.pose.x - truth.pose.x).hypot(p.pose.y - truth.pose.y);
        let (p, out) = deblur_lit(&truth, 1.5, 1.0, lit, &BlurConfig::default());
        assert!(out.accepted && out.gains, "{out:?}");
        assert!(out.score > 100.0, "{}", out.score);
        assert!((out.sigma_lens - 1.5).abs() < 0.05, "{}", out.sigma_lens);
        let held = BlurConfig {
            gain_iters: 0,
            ..BlurConfig::default()
        };
        let (q, qo) = deblur_lit(&truth, 1.5, 1.0, lit, &held);
        assert!(qo.accepted && !qo.gains);
        eprintln!(
            "centre off {:.4} px with the gains, {:.4} px without",
            off(&p),
            off(&q)
        );
        assert!(off(&p) < 0.005, "{}", off(&p));
        assert!(off(&q) > 0.05, "{}", off(&q));
    }

    /// Under an even light the score test leaves the gains at 0.
    #[test]
    fn an_even_light_keeps_the_gains_at_zero() {
        let truth = recovery_marker(15.0, (0.05, 0.95));
        let (_, out) = deblur_lit(&truth, 1.2, 0.0, (0.0, 0.0), &BlurConfig::default());
        assert!(out.accepted && !out.gains, "{out:?}");
    }
}
