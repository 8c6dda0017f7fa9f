//! The Cramér–Rao bound of a marker fit, and the `std` a fit reports.
//!
//! Fisher information of the 9 parameters under the MARKER.md §3 noise model,
//! linearised: `I = C(m + n)` varies by `C'(m) n`, so on the linear part of the
//! curve the observed noise is `slope * sigma` and the information is
//! `J^T J / (slope sigma)^2` over the mask pixels, `J = d C(m) / d params` of the
//! exact area-sampled model. The pose block is marginalised over the contrast
//! (Schur complement, see [`pose_covariance`]). Saturated pixels contribute
//! their linearised (zero) pose information; the bound is for an unbiased
//! estimator and ignores 8-bit quantisation (`1/255` against `sigma` ≥ 0.02).

use super::model::{idx, Params, R_MASK};
use super::refine::{fit_set, jacobian, normal_equations, pose_covariance, FitSet, ImageView};

/// One-sigma errors of the reported quantities (MARKER.md §5 `std`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseStd {
    /// Of `x`, pixels.
    pub x: f64,
    /// Of `y`, pixels.
    pub y: f64,
    /// Of `theta`, degrees.
    pub theta_deg: f64,
    /// Of `d = sx + sy`, pixels.
    pub d: f64,
}

/// The bound of one case and the mean errors an efficient estimator would show.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Crlb {
    /// One-sigma bounds.
    pub std: PoseStd,
    /// Expected Euclidean position error, pixels: `E|e|` for `e ~ N(0, Sigma_xy)`.
    pub mean_pos_err: f64,
    /// Expected absolute rotation error, degrees: `sqrt(2/pi) std_theta`.
    pub mean_rot_err_deg: f64,
    /// Expected relative diameter error: `sqrt(2/pi) std_d / d`.
    pub mean_rel_d_err: f64,
}

pub(crate) fn std_from_cov(
    cov: &nalgebra::SMatrix<f64, { idx::N_POSE }, { idx::N_POSE }>,
) -> Option<PoseStd> {
    let var_d = cov[(3, 3)] + cov[(4, 4)] + 2.0 * cov[(3, 4)];
    let s = PoseStd {
        x: cov[(0, 0)].sqrt(),
        y: cov[(1, 1)].sqrt(),
        theta_deg: cov[(2, 2)].sqrt().to_degrees(),
        d: var_d.max(0.0).sqrt(),
    };
    [s.x, s.y, s.theta_deg, s.d]
        .iter()
        .all(|v| v.is_finite())
        .then_some(s)
}

/// `E|e|` for a 2-D Gaussian error with covariance `[[a, b], [b, c]]`.
pub fn mean_norm_2d(a: f64, b: f64, c: f64) -> f64 {
    let tr = 0.5 * (a + c);
    let det = (0.25 * (a - c).powi(2) + b * b).sqrt();
    let (l1, l2) = ((tr + det).max(0.0), (tr - det).max(0.0));
    // e = r (sqrt(l1) cos phi, sqrt(l2) sin phi), r Rayleigh: E r = sqrt(pi/2).
    let n = 256;
    let mut acc = 0.0;
    for k in 0..n {
        let phi = (k as f64 + 0.5) * std::f64::consts::TAU / n as f64;
        acc += (l1 * phi.cos().powi(2) + l2 * phi.sin().powi(2)).sqrt();
    }
    (std::f64::consts::PI / 2.0).sqrt() * acc / n as f64
}

/// The bound for a marker with parameters `truth` seen with noise `sigma`
/// (MARKER.md §3), over every pixel wholly inside its mask. `None` if the
/// information matrix is singular (for example a flat contrast curve).
pub fn crlb(truth: &Params, sigma: f64) -> Option<Crlb> {
    // The pixels of an unbounded frame: the observed values do not enter J.
    let pose = &truth.pose;
    let (hx, hy) = pose.half_extent(R_MASK);
    let w = (pose.x + hx).ceil() as usize + 2;
    let h = (pose.y + hy).ceil() as usize + 2;
    if pose.x - hx < 0.0 || pose.y - hy < 0.0 {
        // Shift into positive coordinates; the bound is translation invariant
        // up to the pixel phase, which we keep.
        let mut t = *truth;
        let (ox, oy) = (
            (hx + 2.0 - pose.x).max(0.0).ceil(),
            (hy + 2.0 - pose.y).max(0.0).ceil(),
        );
        t.pose.x += ox;
        t.pose.y += oy;
        return crlb(&t, sigma);
    }
    let blank = vec![0.0; w * h];
    let img = ImageView {
        pix: &blank,
        width: w,
        height: h,
    };
    let set = fit_set(&img, pose);
    let info = information(truth, &set)? / (truth.contrast.slope() * sigma).powi(2);
    let cov = pose_covariance(&info)?;
    let std = std_from_cov(&cov)?;
    let dsq = (2.0 / std::f64::consts::PI).sqrt();
    Some(Crlb {
        std,
        mean_pos_err: mean_norm_2d(cov[(0, 0)], cov[(0, 1)], cov[(1, 1)]),
        mean_rot_err_deg: dsq * std.theta_deg,
        mean_rel_d_err: dsq * std.d / pose.diameter(),
    })
}

fn information(params: &Params, set: &FitSet) -> Option<super::refine::Mat9> {
    if set.pixels.len() <= idx::N {
        return None;
    }
    let (rows, res) = jacobian(params, set);
    Some(normal_equations(&rows, &res).0)
}

/// Complementary error function (Numerical Recipes `erfcc`, Chebyshev fit,
/// fractional error below 1.2e-7 everywhere).
pub fn erfc(x: f64) -> f64 {
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    // Horner from the highest coefficient down; the constant term is -z^2 + C0.
    let tail = ERFC_COEFFS[1..]
        .iter()
        .rev()
        .fold(0.0, |acc, &c| c + t * acc);
    let r = t * (-z * z + ERFC_COEFFS[0] + t * tail).exp();
    if x >= 0.0 {
        r
    } else {
        2.0 - r
    }
}

/// Coefficients of the Chebyshev fit in `erfc` (Numerical Recipes `erfcc`).
const ERFC_COEFFS: [f64; 10] = [
    -1.265_512_23,
    1.000_023_68,
    0.374_091_96,
    0.096_784_18,
    -0.186_288_06,
    0.278_868_07,
    -1.135_203_98,
    1.488_515_87,
    -0.822_152_23,
    0.170_872_77,
];

fn phi_cdf(z: f64) -> f64 {
    0.5 * erfc(-z / std::f64::consts::SQRT_2)
}

fn phi_pdf(z: f64) -> f64 {
    (-0.5 * z * z).exp() / (std::f64::consts::TAU).sqrt()
}

/// `E[(clamp(m + sigma Z, a, b) - clamp(m, a, b))^2]` for `Z ~ N(0, 1)`: the
/// mean squared residual, in input units, of a pixel whose noise the contrast
/// curve clips at `a` and `b`.
pub fn clipped_mse(m: f64, sigma: f64, a: f64, b: f64) -> f64 {
    let c = m.clamp(a, b);
    if sigma <= 0.0 {
        return 0.0;
    }
    let (al, be) = ((a - m) / sigma, (b - m) / sigma);
    let (fa, fb) = (phi_cdf(al), phi_cdf(be));
    let (pa, pb) = (phi_pdf(al), phi_pdf(be));
    let p = (fb - fa).max(0.0);
    let ez = pa - pb;
    let ez2 = (p + al * pa - be * pb).max(0.0);
    let dm = m - c;
    (a - c).powi(2) * fa
        + (b - c).powi(2) * (1.0 - fb)
        + dm * dm * p
        + 2.0 * dm * sigma * ez
        + sigma * sigma * ez2
}

/// The noise `sigma` (input units, before the contrast curve) that explains a
/// fit's residuals: the root of `sum_i slope^2 clipped_mse(m_i, sigma) = SS`.
/// Plain `SS / (N - 9)` would be biased low wherever the curve clips the noise
/// (every black pixel when `Xb > 0`), by a factor of three at `sigma = 0.02`.
pub fn noise_sigma(params: &Params, set: &FitSet, ss: f64) -> Option<f64> {
    let c = &params.contrast;
    let slope2 = c.slope().powi(2);
    let f = super::model::MarkerFrame::new(&params.pose);
    // Pixels of one colour share their expected residual: count them once.
    let (mut n0, mut n1, mut edge) = (0.0, 0.0, Vec::new());
    for &(i, j, _) in &set.pixels {
        let m = f.coverage(i as f64, j as f64).white;
        if m <= 0.0 {
            n0 += 1.0;
        } else if m >= 1.0 {
            n1 += 1.0;
        } else {
            edge.push(m);
        }
    }
    let n = set.pixels.len();
    let dof = (n.saturating_sub(idx::N)) as f64 / n.max(1) as f64;
    let want = ss / dof.max(1e-9);
    let total = |s: f64| {
        let e: f64 = edge.iter().map(|&m| clipped_mse(m, s, c.xb, c.xw)).sum();
        slope2 * (e + n0 * clipped_mse(0.0, s, c.xb, c.xw) + n1 * clipped_mse(1.0, s, c.xb, c.xw))
    };
    let (mut lo, mut hi) = (1e-5, 2.0);
    if slope2 <= 0.0 || total(hi).partial_cmp(&want) != Some(std::cmp::Ordering::Greater) {
        return None;
    }
    // Bisection in log sigma to a relative 1e-5.
    for _ in 0..32 {
        let mid = (lo * hi).sqrt();
        if total(mid) < want {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Some((lo * hi).sqrt())
}

/// The `std` of a finished fit: the linearised Fisher information at the
/// estimate (as in [`crlb`]) with the noise estimated from the residuals by
/// [`noise_sigma`].
pub fn fit_std(img: &ImageView, params: &Params) -> Option<PoseStd> {
    let set = fit_set(img, &params.pose);
    let n = set.pixels.len();
    if n <= 2 * idx::N {
        return None;
    }
    let (rows, res) = jacobian(params, &set);
    let ss: f64 = res.iter().map(|r| r * r).sum();
    let (a, _) = normal_equations(&rows, &res);
    let sigma = noise_sigma(params, &set, ss)?;
    let cov = pose_covariance(&a)? * (params.contrast.slope() * sigma).powi(2);
    std_from_cov(&cov)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reference::model::{Contrast, Pose};

    fn case(d: f64, deg: f64) -> Params {
        Params {
            pose: Pose {
                x: 50.3,
                y: 49.8,
                theta: deg.to_radians(),
                sx: 0.5 * d,
                sy: 0.5 * d,
            },
            contrast: Contrast {
                xb: 0.05,
                yb: 0.1,
                xw: 0.95,
                yw: 0.9,
            },
        }
    }

    #[test]
    fn erfc_and_clipped_mse_match_known_values() {
        assert!((erfc(0.0) - 1.0).abs() < 1e-7);
        assert!((erfc(1.0) - 0.157_299_207).abs() < 1e-7);
        assert!((erfc(-1.0) - 1.842_700_793).abs() < 1e-7);
        // No clipping in reach: the plain variance.
        assert!((clipped_mse(0.5, 0.01, 0.0, 1.0) - 1e-4).abs() < 1e-10);
        // Half the mass clipped at the black point: half the variance.
        assert!((clipped_mse(0.0, 0.1, 0.0, 1.0) - 0.005).abs() < 1e-9);
        // Monte Carlo check in between.
        use rand::SeedableRng;
        use rand_distr::{Distribution, StandardNormal};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let (m, s, a, b) = (0.1, 0.2, 0.05, 0.9);
        let n = 200_000;
        let mut acc = 0.0;
        for _ in 0..n {
            let z: f64 = StandardNormal.sample(&mut rng);
            acc += ((m + s * z).clamp(a, b) - m).powi(2);
        }
        let mc = acc / n as f64;
        assert!((clipped_mse(m, s, a, b) - mc).abs() < 0.01 * mc, "{mc}");
    }

    #[test]
    fn mean_norm_of_isotropic_gaussian_is_rayleigh_mean() {
        let s: f64 = 0.3;
        let m = mean_norm_2d(s * s, 0.0, s * s);
        assert!((m - s * (std::f64::consts::PI / 2.0).sqrt()).abs() < 1e-12);
    }

    #[test]
    fn bound_scales_with_sigma_and_shrinks_with_size() {
        let a = crlb(&case(36.0, 10.0), 0.2).unwrap();
        let b = crlb(&case(36.0, 10.0), 0.02).unwrap();
        assert!((a.std.x / b.std.x - 10.0).abs() < 1e-9);
        let big = crlb(&case(48.0, 10.0), 0.2).unwrap();
        assert!(big.mean_pos_err < a.mean_pos_err && big.mean_rot_err_deg < a.mean_rot_err_deg);
        // The order of magnitude the protocol calibration quotes (0.027 px,
        // 0.21 deg, 0.09 % on average over diameters 24..48 at sigma 0.2).
        assert!(a.mean_pos_err > 0.015 && a.mean_pos_err < 0.04, "{a:?}");
        assert!(
            a.mean_rot_err_deg > 0.1 && a.mean_rot_err_deg < 0.35,
            "{a:?}"
        );
    }

    #[test]
    fn bound_does_not_depend_on_the_frame_position() {
        let a = crlb(&case(30.0, 33.0), 0.2).unwrap();
        let mut far = case(30.0, 33.0);
        far.pose.x += 300.0;
        far.pose.y += 200.0;
        let b = crlb(&far, 0.2).unwrap();
        assert!((a.std.x - b.std.x).abs() < 1e-9 * a.std.x);
        let mut near = case(30.0, 33.0);
        near.pose.x -= 40.0;
        let c = crlb(&near, 0.2).unwrap();
        assert!((a.std.x - c.std.x).abs() < 1e-9 * a.std.x);
    }
}
