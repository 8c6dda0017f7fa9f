//! Phase 2, refine: box-constrained Levenberg–Marquardt on all 9 parameters,
//! interleaved with a (1+1) evolutionary step, for a fixed number of passes
//! (the seed paper §6: gradient, then evolution, ten times).
//!
//! The fit uses the pixels whose square lies wholly inside the mask
//! (`rho < 1.30`) at the current estimate and inside the frame; the set is
//! fixed during each LM iteration and each evolutionary pass so that costs are
//! compared on the same pixels. The model of a pixel is `C(m)`, `m` its exact
//! white coverage.

use super::model::{idx, MarkerFrame, Params, Pose, R_MASK};
use nalgebra::{SMatrix, SVector};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A 9x9 matrix over the parameters.
pub type Mat9 = SMatrix<f64, { idx::N }, { idx::N }>;
/// A vector over the parameters.
pub type Vec9 = SVector<f64, { idx::N }>;

/// A borrowed intensity image (`0..1`, row-major).
#[derive(Debug, Clone, Copy)]
pub struct ImageView<'a> {
    /// Intensities.
    pub pix: &'a [f64],
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
}

impl ImageView<'_> {
    /// Intensity at `(i, j)`, `None` outside.
    pub fn get(&self, i: i64, j: i64) -> Option<f64> {
        if i < 0 || j < 0 || i as usize >= self.width || j as usize >= self.height {
            None
        } else {
            self.pix.get(j as usize * self.width + i as usize).copied()
        }
    }
}

/// Refinement settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RefineConfig {
    /// Interleaved gradient + evolution passes (the paper: 10).
    pub passes: usize,
    /// Most LM iterations per pass.
    pub gradient_iters: usize,
    /// Generations of the (1+1) evolutionary step per pass (the paper: 1000).
    pub evolve_iters: usize,
    /// Probability that a parameter is mutated in a generation (the paper: 0.3).
    pub mutation_prob: f64,
    /// Mutation half-width in units of each parameter's current standard error.
    pub mutation_scale: f64,
    /// Seed of the evolutionary step's generator (mixed with the start pose).
    pub seed: u64,
}

impl Default for RefineConfig {
    fn default() -> Self {
        RefineConfig {
            passes: 2,
            gradient_iters: 15,
            evolve_iters: 40,
            mutation_prob: 0.3,
            mutation_scale: 2.0,
            seed: 0x5eed,
        }
    }
}

/// The refined fit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fit {
    /// Parameters, `theta` folded into `[0, pi)`.
    pub params: Params,
    /// `sqrt` of the sum of squared residuals over the fit pixels.
    pub l2: f64,
    /// Fit pixels.
    pub n_pixels: usize,
    /// `1 - SS_res / SS_tot` over the fit pixels.
    pub r2: f64,
    /// Share of the mask pixels that lie in the frame.
    pub visible: f64,
}

/// The pixels a fit uses: `(i, j, observed)`.
#[derive(Debug, Clone, Default)]
pub struct FitSet {
    /// Pixels wholly inside the mask and the frame.
    pub pixels: Vec<(i64, i64, f64)>,
    /// Pixels wholly inside the mask, in the frame or not.
    pub total: usize,
}

/// The fit pixels of a pose.
pub fn fit_set(img: &ImageView, pose: &Pose) -> FitSet {
    let f = MarkerFrame::new(pose);
    let (hx, hy) = pose.half_extent(R_MASK);
    let (i0, i1) = ((pose.x - hx).floor() as i64, (pose.x + hx).ceil() as i64);
    let (j0, j1) = ((pose.y - hy).floor() as i64, (pose.y + hy).ceil() as i64);
    let mut set = FitSet::default();
    for j in j0..=j1 {
        for i in i0..=i1 {
            if !f.coverage(i as f64, j as f64).inside {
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

/// Sum of squared residuals of `params` over `set`.
pub fn cost(params: &Params, set: &FitSet) -> f64 {
    let f = MarkerFrame::new(&params.pose);
    set.pixels
        .iter()
        .map(|&(i, j, o)| {
            let r = params.contrast.apply(f.coverage(i as f64, j as f64).white) - o;
            r * r
        })
        .sum()
}

/// LM stops when the largest pose update is below this, pixels: a hundredth of
/// the smallest bound we care about (about 0.003 px at `sigma = 0.02`).
const CONVERGED: f64 = 2e-5;

/// Central-difference steps for the pose parameters (px, px, rad, px, px).
const POSE_STEP: [f64; idx::N_POSE] = [1e-4, 1e-4, 1e-5, 1e-4, 1e-4];

/// Jacobian rows `d C(m) / d params` and residuals `C(m) - observed` over `set`.
/// Pose derivatives of the coverage by central differences on the exact
/// renderer; contrast derivatives analytic.
pub fn jacobian(params: &Params, set: &FitSet) -> (Vec<[f64; idx::N]>, Vec<f64>) {
    let base = params.pose.to_array_pose();
    let f0 = MarkerFrame::new(&params.pose);
    let frames: Vec<(MarkerFrame, MarkerFrame)> = (0..idx::N_POSE)
        .map(|k| {
            let mut p = base;
            let mut m = base;
            p[k] += POSE_STEP[k];
            m[k] -= POSE_STEP[k];
            (
                MarkerFrame::new(&Pose::from_array_pose(&p)),
                MarkerFrame::new(&Pose::from_array_pose(&m)),
            )
        })
        .collect();
    let c = &params.contrast;
    let mut rows = Vec::with_capacity(set.pixels.len());
    let mut res = Vec::with_capacity(set.pixels.len());
    // A pixel clear of every edge by more than the largest step has zero pose
    // derivatives: the fast path of `coverage` tells, and we skip the differences.
    for &(i, j, o) in &set.pixels {
        let (fi, fj) = (i as f64, j as f64);
        let m = f0.coverage(fi, fj).white;
        let mut row = [0.0; idx::N];
        let slope = c.dapply_dt(m);
        let pure = m == 0.0 || m == 1.0;
        if slope != 0.0 || !pure {
            for (k, (fp, fm)) in frames.iter().enumerate() {
                let d =
                    (fp.coverage(fi, fj).white - fm.coverage(fi, fj).white) / (2.0 * POSE_STEP[k]);
                row[k] = slope * d;
            }
        }
        let g = c.gradient(m);
        row[idx::XB..].copy_from_slice(&g);
        rows.push(row);
        res.push(c.apply(m) - o);
    }
    (rows, res)
}

/// Normal matrix `J^T J` and gradient `J^T r`.
pub fn normal_equations(rows: &[[f64; idx::N]], res: &[f64]) -> (Mat9, Vec9) {
    let mut a = Mat9::zeros();
    let mut g = Vec9::zeros();
    for (row, &r) in rows.iter().zip(res) {
        for p in 0..idx::N {
            if row[p] == 0.0 {
                continue;
            }
            g[p] += row[p] * r;
            for q in p..idx::N {
                a[(p, q)] += row[p] * row[q];
            }
        }
    }
    for p in 0..idx::N {
        for q in 0..p {
            a[(p, q)] = a[(q, p)];
        }
    }
    (a, g)
}

/// Box constraints around a start, applied by projection.
#[derive(Debug, Clone, Copy)]
struct Bounds {
    lo: [f64; idx::N],
    hi: [f64; idx::N],
}

impl Bounds {
    fn around(start: &Params) -> Self {
        let p = &start.pose;
        let d = p.diameter();
        let shift = 3.0;
        Bounds {
            lo: [
                p.x - shift,
                p.y - shift,
                f64::NEG_INFINITY,
                0.25 * d,
                0.25 * d,
                0.0,
                0.0,
                0.55,
                0.0,
            ],
            hi: [
                p.x + shift,
                p.y + shift,
                f64::INFINITY,
                1.5 * d,
                1.5 * d,
                0.45,
                1.0,
                1.0,
                1.0,
            ],
        }
    }
    fn project(&self, a: &mut [f64; idx::N]) {
        for ((v, lo), hi) in a.iter_mut().zip(&self.lo).zip(&self.hi) {
            *v = v.clamp(*lo, *hi);
        }
    }
}

/// Marginal covariance of the pose parameters from a 9x9 information matrix:
/// the Schur complement of the contrast block, whose near-singular directions
/// (a contrast curve that never saturates is only an affine map, two of its
/// four points free) are dropped by a pseudo-inverse.
pub fn pose_covariance(info: &Mat9) -> Option<SMatrix<f64, { idx::N_POSE }, { idx::N_POSE }>> {
    let a = info
        .fixed_view::<{ idx::N_POSE }, { idx::N_POSE }>(0, 0)
        .into_owned();
    let b = info
        .fixed_view::<{ idx::N_POSE }, 4>(0, idx::N_POSE)
        .into_owned();
    let d = info
        .fixed_view::<4, 4>(idx::N_POSE, idx::N_POSE)
        .into_owned();
    let dmax = d.diagonal().max();
    let dp = d.pseudo_inverse(1e-9 * dmax.max(1e-300)).ok()?;
    let schur = a - b * dp * b.transpose();
    schur.try_inverse()
}

/// Refine `start`. `trace` receives the parameters after every gradient block
/// and every evolutionary block. `None` when the marker has too few pixels in
/// the frame to fit.
///
/// # Work bound
/// At most `passes * (gradient_iters * (1 Jacobian + 1 trial) + evolve_iters)`
/// model evaluations over at most the mask's pixels.
pub fn refine(
    img: &ImageView,
    start: Params,
    cfg: &RefineConfig,
    mut trace: Option<&mut Vec<super::estimator::StepSnapshot>>,
) -> Option<Fit> {
    let bounds = Bounds::around(&start);
    let mut p = start.to_array();
    let mut lambda = 1e-3;
    let mut seed = cfg.seed ^ start.pose.x.to_bits().rotate_left(17) ^ start.pose.y.to_bits();
    let mut std_est = [0.05, 0.05, 0.01, 0.05, 0.05, 0.01, 0.01, 0.01, 0.01];
    for pass in 1..=cfg.passes {
        for _ in 0..cfg.gradient_iters {
            let params = Params::from_array(&p);
            let set = fit_set(img, &params.pose);
            if set.pixels.len() < 2 * idx::N {
                return None;
            }
            let (rows, res) = jacobian(&params, &set);
            let c0: f64 = res.iter().map(|r| r * r).sum();
            let (a, g) = normal_equations(&rows, &res);
            if let Some(cov) = a.try_inverse() {
                let s2 = c0 / (set.pixels.len() - idx::N) as f64;
                for k in 0..idx::N {
                    let v = cov[(k, k)] * s2;
                    if v.is_finite() && v > 0.0 {
                        std_est[k] = v.sqrt();
                    }
                }
            }
            let mut improved = false;
            for _ in 0..8 {
                let mut damped = a;
                for k in 0..idx::N {
                    damped[(k, k)] += lambda * a[(k, k)].max(1e-9) + 1e-12;
                }
                let Some(chol) = damped.cholesky() else {
                    lambda *= 10.0;
                    continue;
                };
                let delta = chol.solve(&(-g));
                let mut trial = p;
                for k in 0..idx::N {
                    trial[k] += delta[k];
                }
                bounds.project(&mut trial);
                let c1 = cost(&Params::from_array(&trial), &set);
                if c1 < c0 {
                    // Converged when no pose parameter moves by more than
                    // CONVERGED (px, or rad times the radius for theta).
                    let r = 0.5 * Params::from_array(&p).pose.diameter();
                    let step = (0..idx::N_POSE)
                        .map(|k| (trial[k] - p[k]).abs() * if k == idx::THETA { r } else { 1.0 })
                        .fold(0.0, f64::max);
                    p = trial;
                    lambda = (lambda * 0.3).max(1e-7);
                    improved = step > CONVERGED;
                    break;
                }
                lambda *= 10.0;
            }
            if !improved {
                break;
            }
        }
        if let Some(t) = trace.as_deref_mut() {
            let params = Params::from_array(&p);
            let set = fit_set(img, &params.pose);
            t.push(super::estimator::StepSnapshot {
                step: format!("gradient {pass}"),
                params: folded(params),
                l2: cost(&params, &set).sqrt(),
            });
        }
        if cfg.evolve_iters > 0 {
            seed = seed
                .wrapping_mul(0x9e37_79b9_7f4a_7c15)
                .wrapping_add(pass as u64);
            p = evolve(img, p, &bounds, &std_est, cfg, seed);
            if let Some(t) = trace.as_deref_mut() {
                let params = Params::from_array(&p);
                let set = fit_set(img, &params.pose);
                t.push(super::estimator::StepSnapshot {
                    step: format!("evolve {pass}"),
                    params: folded(params),
                    l2: cost(&params, &set).sqrt(),
                });
            }
        }
    }
    let params = folded(Params::from_array(&p));
    let set = fit_set(img, &params.pose);
    if set.pixels.len() < 2 * idx::N || set.total == 0 {
        return None;
    }
    let ss = cost(&params, &set);
    let n = set.pixels.len() as f64;
    let mean = set.pixels.iter().map(|p| p.2).sum::<f64>() / n;
    let sst: f64 = set.pixels.iter().map(|p| (p.2 - mean).powi(2)).sum();
    Some(Fit {
        params,
        l2: ss.sqrt(),
        n_pixels: set.pixels.len(),
        r2: if sst > 0.0 { 1.0 - ss / sst } else { 0.0 },
        visible: set.pixels.len() as f64 / set.total as f64,
    })
}

fn folded(mut p: Params) -> Params {
    p.pose.theta = p.pose.theta.rem_euclid(std::f64::consts::PI);
    p
}

/// The (1+1) evolutionary step: each generation mutates each parameter with
/// probability `mutation_prob` by a uniform amount within `±mutation_scale`
/// standard errors (scaled by the 1/5 success rule), and keeps the child if it
/// is no worse. The pixel set is fixed for the pass.
fn evolve(
    img: &ImageView,
    mut p: [f64; idx::N],
    bounds: &Bounds,
    std_est: &[f64; idx::N],
    cfg: &RefineConfig,
    seed: u64,
) -> [f64; idx::N] {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let set = fit_set(img, &Params::from_array(&p).pose);
    let mut best = cost(&Params::from_array(&p), &set);
    let mut scale = cfg.mutation_scale;
    let mut wins = 0;
    for gen in 0..cfg.evolve_iters {
        let mut child = p;
        let mut any = false;
        for k in 0..idx::N {
            if rng.gen_bool(cfg.mutation_prob) {
                child[k] += rng.gen_range(-1.0..1.0) * scale * std_est[k];
                any = true;
            }
        }
        if !any {
            continue;
        }
        bounds.project(&mut child);
        let c = cost(&Params::from_array(&child), &set);
        if c <= best {
            p = child;
            best = c;
            wins += 1;
        }
        if gen % 10 == 9 {
            scale *= if wins > 2 { 1.5 } else { 0.82 };
            wins = 0;
        }
    }
    p
}

impl Pose {
    /// `[x, y, theta, sx, sy]`.
    pub fn to_array_pose(&self) -> [f64; idx::N_POSE] {
        [self.x, self.y, self.theta, self.sx, self.sy]
    }
    /// From `[x, y, theta, sx, sy]`.
    pub fn from_array_pose(a: &[f64; idx::N_POSE]) -> Self {
        Pose {
            x: a[0],
            y: a[1],
            theta: a[2],
            sx: a[3],
            sy: a[4],
        }
    }
}
