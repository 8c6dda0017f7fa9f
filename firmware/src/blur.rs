//! Stage 3c, blur: the accepted fit refitted with the optics' blur in the
//! model, in fixed point; the counterpart of `quadmark_host::reference::blur`.
//!
//! MARKER.md §3 draws a pixel as the marker's area average over its
//! square: an edge is at most a pixel wide, and the contrast curve can only
//! steepen it. A lens blurs. Fitted with the area-sampled model, a blurred
//! marker's edges are misplaced by a sub-pixel amount that depends on the
//! sampling phase, and the ring (0.3 radii wide) fills in: in the
//! robustness scenes a Gaussian blur of 1 / 2 / 3 px gave mean position
//! errors of 0.028 / 0.073 / 0.090 px and diameter errors up to 0.8 / 2.9 /
//! 6.6 % (against 0.007 px and 0.14 % unblurred).
//!
//! This stage models a pixel as the marker seen through an isotropic
//! Gaussian footprint of standard deviation `w` px: the pixel square and the
//! lens together (the square's second moment is `1/12` along every
//! direction, so `w^2 = 1/12 + sigma_lens^2`; the footprint's shape differs
//! from the square's convolution with the lens by its kurtosis, a few
//! thousandths of full scale at `sigma_lens >= 0.7`). `w` is fitted as a
//! tenth parameter (and the surround's reflectance as an eleventh, below).
//! The white share of a pixel centred at local `(u, v)`:
//!
//! - the half-planes `u > 0`, `v > 0` are straight lines at image
//!   distances `a`, `b` from the centre (the local axes map to
//!   perpendicular image directions), blurred shares `pu = Phi(a / w)`,
//!   `pv = Phi(b / w)`; the sectors' white share `s = 1 - pu - pv + 2 pu
//!   pv` is then exact for this footprint;
//! - a disk `rho < r` (an ellipse in the image) is linearised at the
//!   circle point on the pixel's radial line: share `Phi(z)`, `z = (r -
//!   rho - w^2 h / 2) / (w k)`, with `k^2 = 1/sy^2 + c (1/sx^2 - 1/sy^2)`
//!   the squared gradient of the local radius there (`c = u^2 / rho^2`)
//!   and `h = (1/sx^2 - c (1/sx^2 - 1/sy^2)) / r` its Hessian's trace (the
//!   curvature that moves a blurred edge inwards);
//! - `m = a_0.7 s + (a_1.3 - a_1.0) + beta (1 - a_1.3)`: the quiet zone
//!   white, the surface beyond it (local radius 1.3, where the mask ends)
//!   of reflectance `beta` on the coverage scale, fitted as an eleventh
//!   parameter from `beta = 1` (at which the model is `a_0.7 s + 1 -
//!   a_1.0` bit for bit). The product with `s` is first-order exact at the
//!   four places where an axis meets the sector circle (the edges are
//!   perpendicular there).
//!
//! The background term matters where the footprint reaches past the quiet
//! zone, 0.3 radii wide: a lens of 2 px spreads a darker surround over the
//! whole quiet zone of a 24 px marker, and a model that took it as white
//! shrank the ring to match (diameter errors up to 3.3 % in the robustness
//! scenes under a 3 px blur, 1.2 % with the term; 4.3 % and 2.2 % for 16–24
//! px markers under 2 px). Where no fit pixel sees past the quiet zone,
//! `beta`'s Jacobian column is zero and the solve holds it.
//!
//! Against the marker integrated over the pixel and convolved with a
//! continuous Gaussian, the f64 form of this model errs by at most 0.005
//! / 0.009 / 0.012 of full scale (rms 0.001 / 0.002 / 0.002) for a lens of
//! 0.7 / 1.5 px on a 26 px marker and 1.0 px on a 30 x 18 px one.
//!
//! The fit runs on the pixels whose centre lies at local radius below
//! `1.3 - 0.7072 / min(sx, sy)` of the accepted fit (their squares inside
//! the mask), fixed for the stage. First a **gate**: the blurred model at
//! `w` = [`BlurConfig::w_start`] (0.7 px, a lens of 0.64 px) against the
//! exact area-sampled one on a quarter of those pixels, the frame's pixels
//! with even `i` and `j` (with `beta = 1`); where it is no better, the
//! marker is sharp (a lens below about 0.4 px) and the stage stops, its fit
//! untouched bit for bit.
//! Otherwise damped Gauss–Newton on the eleven parameters (and the light
//! plane's two, below) from the accepted fit, a fixed
//! number of trials, each kept only where it lowers the cost, and the
//! blurred fit replaces the exact one where a likelihood-ratio test says
//! it explains the pixels better, `(SS_exact - SS_blur) / s^2 > chi2_lr`
//! (25), `s^2` the blurred fit's residual variance. A marker seen in
//! perspective misfits the affine model in a way a wider footprint partly
//! absorbs (that test passes on tilted markers that get past the gate, at
//! 100–480); where the junction stage would also move the marker, the
//! pipeline keeps the blurred fit only with a likelihood ratio above
//! [`crate::pipeline::BLUR_OVER_JUNCTION`] (3) times the junction's. The
//! reported `std` of a replaced fit is the stage's own (the contrast, `w`,
//! `beta` and, where freed, the gains below marginalised); `l2` and `r2`
//! stay the exact model's.
//!
//! # The light plane
//! The models hold each level constant over the marker. Under a light
//! gradient a blurred edge's half-level point moves toward the darker
//! side, which the gain-free model takes for a shift: in the robustness
//! scene `light fall-off 0.8 and blur 1.5 px` the mean position error was
//! 0.053 px, against 0.016 px for the light fall-off alone and 0.018 px for
//! the blur alone. So the white share is multiplied by a plane of gain, `m
//! G` with `G = 1 + gx u + gy v`, `(u, v)` the pixel's offset from the
//! start's centre over the start's larger semi-axis (fixed for the stage,
//! `Plane`): the light falls on the print and the black reflects little
//! of it; the contrast curve maps `m G`. At `gx = gy = 0` the model is the
//! gain-free one bit for bit (`m30(x, 2^30) = x`).
//!
//! Freed on every fit, the gains absorb the blurred model's own misfit:
//! in an f64 prototype the scenes with an even light lost (motion blur of 8
//! px 0.021 -> 0.028 px, 16–24 px markers under a 2 px blur 0.050 ->
//! 0.056 px). So the first `iters` trials hold them at 0 (their rows and
//! columns of the normal equations zeroed: the solve holds a parameter no
//! pixel sees), and then a **score test** at that gain-free fit decides:
//! the decrease of the sum of squares the full Gauss–Newton step predicts
//! beyond the gain-free one's, `(g^T A^-1 g - g_0^T A_0^-1 g_0) / s^2`
//! (`system_explained` of both systems; the efficient score of the two
//! gains), against [`BlurConfig::chi2_gain`] (13.8, the 0.1 % point of a
//! chi-squared of two degrees of freedom). Where it passes, `gain_iters`
//! (2) more trials run with the gains free. On the blurred frames of
//! `tests/blur.rs` the test freed the gains on all 24 fits under a light
//! fall-off of 0.8 and on none of 16 under an even light. Measured on the
//! robustness scenes (fixed engine): that scene 0.053 -> 0.037 px (max
//! 0.141 -> 0.105), blur 3 px 0.048 -> 0.045 px, 16–24 px markers under a 2
//! px blur 0.050 -> 0.048 px; the other blurred scenes within 0.0005 px,
//! the sharp ones bit for bit. The two trials come after the four
//! gain-free ones, not in place of the last two: freed after two, at sigma
//! 0.02 the fits stopped short of convergence and the engines ended up to
//! 0.04 px apart (against 0.01 px), for 0.013 px of error against 0.011.
//!
//! # Arithmetic
//! Offsets from the centre are [`Coord`] bits; their projections on the
//! axes ([`Trig`], Q2.30) are rounded to Q.30 px; every quantity of the
//! model, its local coordinates, its inverse lengths and its derivatives
//! are Q.30 in their units (px, local radii, px^-1, px^-2), products rounded
//! half up through `i128` and saturated; `Phi`, `phi` by
//! [`crate::normal_table`]; inverse square roots by three Newton steps
//! from a chord, divisions by `i64` ones. Jacobian units: `2^7` LSB of
//! [`Coord`] / [`Length`] (`2^-9` px) for `x`, `y`, `sx`, `sy` and `w`,
//! `2^17` [`FineAngle`] LSB for `theta`, the refinement's for the contrast,
//! `beta` and the gains (`2^-8`). The gains are Q.30 per larger semi-axis
//! (within 0.25, at most 0.05 a trial), the plane's coordinates Q.30
//! (`Plane::at`), the gain `G` Q.30. The normal equations are sums of `prod_acc`
//! products solved by the refinement's scaled LDL^T. A row whose entries
//! and residual all lie below `2^31` (every row inside the box
//! constraints) goes into separate wrapping sums, which cannot wrap for
//! the at most `2^15` pixels of a box up to `half = 90` and are added to
//! the saturating ones once per pass (`WrapSums`): the same bits as
//! summing every product with saturation, without its per-product checks.
//!
//! # Work bound
//! [`blur_work`]: `iters + gain_iters + 1` passes (the defaults'
//! `gain_at = iters`) over a box of side `2 half + 1` and one exact-model
//! evaluation of it, whatever the pixels (a fit whose score test fails
//! stops `gain_iters` passes early); `half` is
//! fixed by the configuration. The score test is two more scaled
//! factorisations of the 13 x 13 system. The fit pixels are found once, after the gate: one
//! membership test per box pixel, kept as one run of columns per row
//! (`Set::find_runs`), which the later passes visit alone.

use crate::capture::{RowReader, Window};
use crate::format::{sin_cos_fine, Coord, FineAngle, Length, Trig};
use crate::model::{
    isqrt_u64, mul_shr, Curve, MarkerFrame, ONE_Q30, R_MASK_Q30, R_RING_Q30, R_SECTOR_Q30,
};
use crate::normal_table::{normal, Z_MAX};
use crate::refine::{
    idx, params_of, pose_std, prod_acc, scale_system, stat8, symmetrize, system_covariance,
    system_explained, system_step, to_vec, wrap_upper, Fit, Scaled, WorkCount, WrapSums,
    WRAP_PIXELS,
};

/// Parameters of the blurred fit: the nine of the refinement, `w`, the
/// background's reflectance `beta` and the light plane's two gains.
const K: usize = 13;
/// Parameters of the gain-free fit (the gains held at 0), as a pixel count,
/// with the gains, and the fewest fit pixels for a result (`2 K_FLAT`).
const K_FLAT_U32: u32 = 11;
const K_U32: u32 = 13;
const MIN_PIXELS: u32 = 22;
/// Index of the light's gain along image `x` (Q.30 per larger semi-axis):
/// the white share is multiplied by `1 + gx u + gy v`, `(u, v)` the pixel's
/// offset from the stage's start centre over the start's larger semi-axis.
const GX_IDX: usize = 11;
/// Index of the gain along image `y`.
const GY_IDX: usize = 12;
/// Largest gain magnitude, Q.30: 0.25 per larger semi-axis.
const G_MAX: i64 = 1 << 28;
/// Index of the footprint width `w` ([`Length`] bits).
const W_IDX: usize = 9;
/// Index of the reflectance `beta` beyond the quiet zone (local radius
/// 1.3), on the coverage scale ([`crate::format::Cover`] bits: the quiet
/// zone is 1, the ring 0).
const B_IDX: usize = 10;
/// Jacobian units, log2 of raw LSB.
const UNIT: [u32; K] = [7, 7, 17, 7, 7, 22, 22, 22, 22, 7, 22, 22, 22];
/// Largest step per trial, raw LSB: 0.5 px, 0.05 rad (2^32 LSB = pi rad),
/// 0.5 px, 0.1 of coverage, 25 grey levels, 1 px, 0.1 of coverage, 0.05
/// of gain.
const CAP: [i64; K] = [
    1 << 15,
    1 << 15,
    68_356_536,
    1 << 15,
    1 << 15,
    107_374_182,
    25 << 22,
    107_374_182,
    25 << 22,
    1 << 16,
    107_374_182,
    53_687_091,
    53_687_091,
];
/// Largest `beta`: a background up to 1.25 times as light as the quiet
/// zone.
const B_MAX: i64 = 5 << 28;
/// `1 / 1.3` in Q.30, rounded.
const INV_R_MASK_Q30: i64 = 825_955_249;
/// The footprint of an unblurred pixel, `sqrt(1/12)` px, [`Length`] bits:
/// the smallest `w`.
pub const W_MIN_BITS: i32 = 18_919;
/// Damping: start, floor, ceiling (raw [`crate::format::NormMat`]).
const LAMBDA_START: i64 = 1 << 30;
const LAMBDA_MIN: i64 = 1 << 20;
const LAMBDA_MAX: i64 = 1 << 56;
/// `pi 2^-15` (the angle unit in radians) with 45 fraction bits.
const ANGLE_UNIT_Q45: i64 = 3_373_259_426;
/// `1 / 0.7` in Q.30, rounded.
const INV_R_SECTOR_Q30: i64 = 1_533_916_891;
/// A pixel's half diagonal, px, Q.30: `round(2^30 sqrt(1/2))`.
const HALF_DIAG_Q30: i64 = 759_250_125;
/// The smallest squared local radius the derivatives divide by, Q.30
/// (`2^-20`: a radius of `2^-10`).
const RHO2_MIN: i64 = 1 << 10;
/// The inverse square root's guess: `1 - 0.29289 (m - 1)` on `[1, 2)`,
/// `0.70711 - 0.10355 (m - 2)` on `[2, 4)` (Q.30), and its Newton step's 3.
const CHORD_LO: i64 = 314_491_699;
const SQRT_HALF_Q30: i64 = 759_250_125;
const CHORD_HI: i64 = 111_189_606;
const THREE_Q30: i64 = 3 << 30;
/// Box constraints on the contrast (the refinement's), raw.
const XB_MAX: i64 = 483_183_821;
const XW_MIN: i64 = 590_558_003;
const Y_MAX: i64 = 255 << 22;

/// Settings of the blur stage.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BlurConfig {
    /// Gauss–Newton trials (0: the stage is off and changes nothing).
    pub iters: u8,
    /// Start of the footprint width, px.
    pub w_start: Length,
    /// Largest footprint width, px.
    pub w_max: Length,
    /// Likelihood-ratio threshold (one degree of freedom; 25 is far beyond
    /// the 0.1 % point, 10.8: the blurred model is an approximation and
    /// must win clearly).
    pub chi2_lr: Length,
    /// The gains' score test runs after this many gain-free trials (at
    /// most `iters`)...
    pub gain_at: u8,
    /// ... and where it passes `chi2_gain`, this many trials follow with
    /// the light's gains free (0: the gains stay at 0), in place of the
    /// `iters - gain_at` gain-free ones left.
    pub gain_iters: u8,
    /// The gains' score-test threshold (two degrees of freedom; 13.8 is
    /// the 0.1 % point).
    pub chi2_gain: Length,
    /// Half side of the pixel box, px: `ceil(1.3 s_max) + 1`.
    pub half: u16,
}

impl BlurConfig {
    /// Defaults for markers whose semi-axes reach `s_max` px: 4 trials from
    /// `w` = 0.7 px, `w` up to 4 px, threshold 25; then the gains' score
    /// test, and past 13.8 two more trials with the gains free.
    ///
    /// # Work bound
    /// Constant.
    pub fn for_s_max(s_max: Length) -> Self {
        let half = s_max
            .saturating_mul(Length::lit("1.3"))
            .ceil()
            .to_num::<i32>()
            .saturating_add(1)
            .clamp(1, 200);
        BlurConfig {
            iters: 4,
            w_start: Length::lit("0.7"),
            w_max: Length::lit("4"),
            chi2_lr: Length::lit("25"),
            gain_at: 4,
            gain_iters: 2,
            chi2_gain: Length::lit("13.8"),
            half: u16::try_from(half).unwrap_or(1),
        }
    }
}

/// The worst-case work of [`deblur`] for one fit, counted whole on every
/// fit: the gate (the blurred model at its start and the exact model on a
/// quarter of the pixels: one evaluation), the start's Jacobian
/// with the exact model beside it (two) and the trials, each over `(2
/// half + 1)^2` pixels: `max(iters, min(gain_at, iters) + gain_iters) + 3`
/// evaluations (9 for the defaults; 0 when the stage is off). A fit the
/// gate finds sharp stops after it, and one whose gains' score test fails
/// `gain_iters` trials early, in less time than stated.
///
/// # Work bound
/// Constant.
pub fn blur_work(cfg: &BlurConfig) -> WorkCount {
    if cfg.iters == 0 {
        return WorkCount::default();
    }
    let with_gains = cfg.gain_at.min(cfg.iters).saturating_add(cfg.gain_iters);
    WorkCount::stage(cfg.iters.max(with_gains), 3, cfg.half)
}

/// What the blur stage did to a fit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct BlurOutcome {
    /// The blurred model's fit replaced the exact one.
    pub accepted: bool,
    /// The fitted footprint width `w`, px (0 where the stage did not run).
    pub w: Length,
    /// The likelihood-ratio statistic, 8 fraction bits (saturated at
    /// `u32::MAX`; 0 where the stage did not run or the exact model won).
    pub lr: u32,
    /// The gains' score statistic, 8 fraction bits (0 where the stage
    /// stopped before it).
    pub score: u32,
    /// The score test freed the gains.
    pub gains: bool,
}

impl BlurOutcome {
    /// The lens' blur `sqrt(w^2 - 1/12)`, px (0 where `w` is at its floor).
    ///
    /// # Work bound
    /// One square root.
    pub fn sigma_lens(&self) -> Length {
        let w = i64::from(self.w.to_bits());
        let m = i64::from(W_MIN_BITS);
        let d = w
            .saturating_mul(w)
            .saturating_sub(m.saturating_mul(m))
            .max(0);
        Length::from_bits(i32::try_from(isqrt_u64(d.unsigned_abs())).unwrap_or(i32::MAX))
    }
}

/// `a b` of Q.30 values rounded half up to Q.30, saturating ([`mul_shr`]:
/// `i64` where the product fits).
#[inline(always)]
fn m30(a: i64, b: i64) -> i64 {
    // The i64 branch of `mul_shr`, inlined: the same bits.
    match a.checked_mul(b).and_then(|p| p.checked_add(1 << 29)) {
        Some(p) => p >> 30,
        None => mul_shr(a, b, 30),
    }
}

/// `2^60 / d` rounded toward zero for `d > 0` (a Q.30 inverse of a Q.30
/// value), `i64::MAX` for `d <= 0`.
fn inv30(d: i64) -> i64 {
    if d <= 0 {
        return i64::MAX;
    }
    (1i64 << 60).checked_div(d).unwrap_or(i64::MAX)
}

/// `1 / sqrt(x)` for a Q.30 `x > 0`, Q.30 (`i64::MAX` at `x <= 0`): `x`
/// normalised by an even shift `2e` into `m` in `[1, 4)`, a chord of `1 /
/// sqrt(m)` as the guess (within 4.6 %), three Newton steps `y (3 - m y^2) /
/// 2` (relative error below `1e-8`, the rounding's), then `y 2^-e`.
///
/// # Work bound
/// Constant: a leading-zero count and 10 multiplications.
fn inv_sqrt30(x: i64) -> i64 {
    if x <= 0 {
        return i64::MAX;
    }
    // Raw m must have bit length 31 or 32 (value in [1, 4)).
    let len = 64i64.saturating_sub(i64::from(x.leading_zeros()));
    let mut sh = len.saturating_sub(31);
    if sh & 1 != 0 {
        sh = sh.saturating_sub(1);
    }
    let m = if sh >= 0 {
        x >> sh.clamp(0, 62)
    } else {
        x << sh.saturating_neg().clamp(0, 62)
    };
    // The chords of 1 / sqrt(m) over [1, 2) and [2, 4) (within 4.6 %).
    let mut y = if m < 2 << 30 {
        ONE_Q30.saturating_sub(m30(CHORD_LO, m.saturating_sub(ONE_Q30)))
    } else {
        SQRT_HALF_Q30.saturating_sub(m30(CHORD_HI, m.saturating_sub(2 << 30)))
    };
    for _ in 0..3 {
        let t = THREE_Q30.saturating_sub(m30(m, m30(y, y)));
        y = m30(y, t) / 2;
    }
    let half = sh / 2;
    if half >= 0 {
        y >> half.clamp(0, 62)
    } else {
        y.saturating_mul(1i64 << half.saturating_neg().clamp(0, 62))
    }
}

/// The geometry of a pass: the current pose's frame, derived once.
struct Geom {
    x: i64,
    y: i64,
    cos: i64,
    sin: i64,
    inv_sx: i64,
    inv_sy: i64,
    inv_sx2: i64,
    inv_sy2: i64,
    inv_sx3: i64,
    inv_sy3: i64,
    /// `1/sx^2 - 1/sy^2`.
    ww: i64,
    inv_w: i64,
    /// `w^2 / 2`.
    half_w2: i64,
    /// Squared local radii (Q.30) within which a disk's share is 1 and
    /// beyond which it is 0 (its `|z| >= 6`): sector disk, ring, mask.
    sat: [(i64, i64); 3],
    /// The background's reflectance `beta` (Q.30) and `1 - beta`.
    beta: i64,
    one_beta: i64,
    /// The light plane's gains (Q.30 per larger semi-axis).
    gx: i64,
    gy: i64,
}

/// Raw [`Length`] bits to Q.30 px.
fn len30(bits: i64) -> i64 {
    bits.saturating_mul(1 << 14)
}

impl Geom {
    fn new(v: &[i64; K]) -> Self {
        let g = |k: usize| v.get(k).copied().unwrap_or(0);
        let (s, c): (Trig, Trig) = sin_cos_fine(FineAngle((g(idx::THETA) & 0xffff_ffff) as u32));
        let (sx, sy, w) = (len30(g(idx::SX)), len30(g(idx::SY)), len30(g(W_IDX)));
        let (inv_sx, inv_sy, inv_w) = (inv30(sx), inv30(sy), inv30(w));
        let (inv_sx2, inv_sy2) = (m30(inv_sx, inv_sx), m30(inv_sy, inv_sy));
        let half_w2 = m30(w, w) / 2;
        // |z| >= 6 wherever |r - rho| >= 6 w / s_min + w^2 / (2 s_min^2 r)
        // (w k <= w / s_min, h <= 1 / (s_min^2 r)).
        let inv_smin = inv_sx.max(inv_sy);
        let reach = m30(Z_MAX, m30(w, inv_smin));
        let curv = m30(half_w2, m30(inv_smin, inv_smin));
        let sat = [R_SECTOR_Q30, R_RING_Q30, R_MASK_Q30].map(|r| {
            let d = reach.saturating_add(m30(curv, inv30(r)));
            let lo = r.saturating_sub(d).max(0);
            let hi = r.saturating_add(d);
            (m30(lo, lo), m30(hi, hi))
        });
        Geom {
            x: g(idx::X),
            y: g(idx::Y),
            cos: i64::from(c.to_bits()),
            sin: i64::from(s.to_bits()),
            inv_sx,
            inv_sy,
            inv_sx2,
            inv_sy2,
            inv_sx3: m30(inv_sx2, inv_sx),
            inv_sy3: m30(inv_sy2, inv_sy),
            ww: inv_sx2.saturating_sub(inv_sy2),
            inv_w,
            half_w2,
            sat,
            beta: g(B_IDX),
            one_beta: ONE_Q30.saturating_sub(g(B_IDX)),
            gx: g(GX_IDX),
            gy: g(GY_IDX),
        }
    }

    /// `(c x + s y) 2^-16` rounded half up: Q.30 px from [`Coord`] offsets.
    /// `|c|, |s| <= 2^30`, offsets within the box (at most 202 px, 2^23.7
    /// LSB): below `2^55`, no saturation.
    fn q30(c: i64, s: i64, x: i64, y: i64) -> i64 {
        c.saturating_mul(x)
            .saturating_add(s.saturating_mul(y))
            .saturating_add(1 << 15)
            >> 16
    }
}

/// The blurred white share at `(i, j)` and its derivatives per Jacobian
/// unit of `[x, y, theta, sx, sy]` and `w`, all Q.30; `None` for the
/// derivatives where the pixel is clear of every blurred edge (`|z| >= 6`
/// everywhere: share 0 or 1 exactly) or `grad` is off. The terms of a line
/// or a disk whose `|z| >= 6` are skipped (their share is exact, their
/// derivative zero). Derivatives are taken in the rotated offsets `(a, b)`
/// and the explicit `sx`, `sy`, `w`, then mapped to the pose: `d/dx = -cos
/// d/da + sin d/db`, `d/dy = -sin d/da - cos d/db`, `d/dtheta = b d/da - a
/// d/db`.
fn white(g: &Geom, i: i32, j: i32, grad: bool) -> (i64, Option<([i64; 5], i64, i64)>) {
    let dx = (i64::from(i) << 16).saturating_sub(g.x);
    let dy = (i64::from(j) << 16).saturating_sub(g.y);
    let a = Geom::q30(g.cos, g.sin, dx, dy);
    let b = Geom::q30(g.cos, g.sin, dy, dx.saturating_neg());
    let (za, zb) = (m30(a, g.inv_w), m30(b, g.inv_w));
    let (u, v) = (m30(a, g.inv_sx), m30(b, g.inv_sy));
    let rho2 = m30(u, u).saturating_add(m30(v, v));
    let lines_flat = za.abs() >= Z_MAX && zb.abs() >= Z_MAX;
    let flat = |k: usize| {
        let (lo, hi) = g.sat.get(k).copied().unwrap_or((0, 0));
        if rho2 <= lo {
            Some(ONE_Q30)
        } else if rho2 >= hi {
            Some(0)
        } else {
            None
        }
    };
    let (pu, fu) = normal(za);
    let (pv, fv) = normal(zb);
    let s = ONE_Q30
        .saturating_sub(pu)
        .saturating_sub(pv)
        .saturating_add(m30(pu, pv).saturating_mul(2));
    // With beta = 1 and no derivatives (the gate) the mask disk drops out
    // of the share whatever its value: it is not evaluated.
    let flat13 = if grad || g.beta != ONE_Q30 {
        flat(2)
    } else {
        Some(ONE_Q30)
    };
    let (flat7, flat10) = (flat(0), flat(1));
    // m = a7 s + (a13 - a10) + beta (1 - a13): white in the quiet zone,
    // beta beyond it. With beta = 1 exactly `a7 s + 1 - a10` (`m30(2^30,
    // x) = x`), the same bits as without the term.
    let share = |a7: i64, a10: i64, a13: i64| {
        m30(a7, s)
            .saturating_add(a13)
            .saturating_sub(a10)
            .saturating_add(m30(g.beta, ONE_Q30.saturating_sub(a13)))
    };
    if let (true, Some(a7), Some(a10), Some(ONE_Q30)) = (lines_flat, flat7, flat10, flat13) {
        return (share(a7, a10, ONE_Q30), None);
    }
    // The lines: ds/da, ds/db per px, ds/dw.
    let (mut s_a, mut s_b, mut s_w) = (0i64, 0i64, 0i64);
    if grad && !lines_flat {
        let su = pv.saturating_mul(2).saturating_sub(ONE_Q30);
        let sv = pu.saturating_mul(2).saturating_sub(ONE_Q30);
        s_a = m30(su, m30(fu, g.inv_w));
        s_b = m30(sv, m30(fv, g.inv_w));
        s_w = m30(s_a, za).saturating_add(m30(s_b, zb)).saturating_neg();
    }
    // The disks: shares, and [d/da, d/db, d/dsx, d/dsy, d/dw] of each.
    let (mut a7, mut a10, mut a13) = (flat7.unwrap_or(0), flat10.unwrap_or(0), flat13.unwrap_or(0));
    let (mut d7, mut d10, mut d13) = ([0i64; 5], [0i64; 5], [0i64; 5]);
    if flat7.is_none() || flat10.is_none() || flat13.is_none() {
        let inv_rho = inv_sqrt30(rho2.max(RHO2_MIN));
        let rho = m30(rho2, inv_rho);
        let (uh, vh) = (m30(u, inv_rho), m30(v, inv_rho));
        let c = m30(uh, uh);
        let cww = m30(c, g.ww);
        let k2 = g.inv_sy2.saturating_add(cww).max(1);
        let inv_k = inv_sqrt30(k2);
        let inv_wk = m30(inv_k, g.inv_w);
        let h0 = g.inv_sx2.saturating_sub(cww);
        let disk = |r: i64, inv_r: i64| {
            let hh = m30(h0, inv_r);
            let num = r.saturating_sub(rho).saturating_sub(m30(g.half_w2, hh));
            let z = m30(num, inv_wk);
            let (p, f) = normal(z);
            (inv_r, hh, z, p, f)
        };
        let n7 = flat7
            .is_none()
            .then(|| disk(R_SECTOR_Q30, INV_R_SECTOR_Q30));
        let n10 = flat10.is_none().then(|| disk(R_RING_Q30, ONE_Q30));
        let n13 = flat13.is_none().then(|| disk(R_MASK_Q30, INV_R_MASK_Q30));
        if let Some((.., p, _)) = n7 {
            a7 = p;
        }
        if let Some((.., p, _)) = n10 {
            a10 = p;
        }
        if let Some((.., p, _)) = n13 {
            a13 = p;
        }
        let near = |n: Option<(i64, i64, i64, i64, i64)>| n.is_some_and(|t| t.4 != 0);
        if grad && (near(n7) || near(n10) || near(n13)) {
            let cu = m30(m30(uh, m30(vh, vh)), inv_rho).saturating_mul(2);
            let cv = m30(m30(c, vh), inv_rho).saturating_mul(-2);
            let inv_k2 = m30(inv_k, inv_k);
            let one_c = ONE_Q30.saturating_sub(c);
            let k2_sx = m30(c, g.inv_sx3).saturating_mul(-2);
            let k2_sy = m30(one_c, g.inv_sy3).saturating_mul(-2);
            let h0_sx = m30(one_c, g.inv_sx3).saturating_mul(-2);
            let h0_sy = m30(c, g.inv_sy3).saturating_mul(-2);
            // z's variation through k, shared by the disks (times z / 2).
            let kk_u = m30(m30(g.ww, cu), inv_k2);
            let kk_v = m30(m30(g.ww, cv), inv_k2);
            let kk_sx = m30(k2_sx, inv_k2);
            let kk_sy = m30(k2_sy, inv_k2);
            let (u_sx, v_sy) = (m30(u, g.inv_sx), m30(v, g.inv_sy));
            let grad_of = |(inv_r, hh, z, _, f): (i64, i64, i64, i64, i64)| -> [i64; 5] {
                if f == 0 {
                    return [0; 5];
                }
                let wr = m30(g.ww, inv_r);
                let half_z = z / 2;
                let z_u = m30(
                    uh.saturating_neg()
                        .saturating_add(m30(g.half_w2, m30(wr, cu))),
                    inv_wk,
                )
                .saturating_sub(m30(half_z, kk_u));
                let z_v = m30(
                    vh.saturating_neg()
                        .saturating_add(m30(g.half_w2, m30(wr, cv))),
                    inv_wk,
                )
                .saturating_sub(m30(half_z, kk_v));
                let z_sx = m30(m30(g.half_w2, m30(h0_sx, inv_r)).saturating_neg(), inv_wk)
                    .saturating_sub(m30(half_z, kk_sx));
                let z_sy = m30(m30(g.half_w2, m30(h0_sy, inv_r)).saturating_neg(), inv_wk)
                    .saturating_sub(m30(half_z, kk_sy));
                let z_w = m30(hh, inv_k)
                    .saturating_add(m30(z, g.inv_w))
                    .saturating_neg();
                // u = a / sx, v = b / sy: to (a, b) and the total d/dsx, d/dsy.
                [
                    m30(z_u, g.inv_sx),
                    m30(z_v, g.inv_sy),
                    z_sx.saturating_sub(m30(z_u, u_sx)),
                    z_sy.saturating_sub(m30(z_v, v_sy)),
                    z_w,
                ]
                .map(|d| m30(f, d))
            };
            if let Some(n) = n7 {
                d7 = grad_of(n);
            }
            if let Some(n) = n10 {
                d10 = grad_of(n);
            }
            if let Some(n) = n13 {
                d13 = grad_of(n);
            }
        }
    }
    let m = share(a7, a10, a13);
    if !grad {
        return (m, None);
    }
    // dm in (a, b, sx, sy, w): s d7 + a7 ds - d10 + (1 - beta) d13.
    let ds = [s_a, s_b, 0, 0, s_w];
    let mut dm = [0i64; 5];
    for (d, (((x7, x10), x13), xs)) in dm.iter_mut().zip(d7.iter().zip(&d10).zip(&d13).zip(&ds)) {
        *d = m30(*x7, s)
            .saturating_add(m30(a7, *xs))
            .saturating_sub(*x10)
            .saturating_add(m30(*x13, g.one_beta));
    }
    let [m_a, m_b, m_sx, m_sy, m_w] = dm;
    let m_x = m30(g.cos, m_a)
        .saturating_neg()
        .saturating_add(m30(g.sin, m_b));
    let m_y = m30(g.sin, m_a)
        .saturating_neg()
        .saturating_sub(m30(g.cos, m_b));
    let m_t = m30(b, m_a).saturating_sub(m30(a, m_b));
    // Per Jacobian unit: 2^-9 px (>> 9), or pi 2^-15 rad for theta.
    let px = |x: i64| x >> 9;
    let ang = |x: i64| mul_shr(x, ANGLE_UNIT_Q45, 45);
    // dm / dbeta = 1 - a13, per unit of 2^-8.
    let m_b = ONE_Q30.saturating_sub(a13) >> 8;
    (
        m,
        Some((
            [px(m_x), px(m_y), ang(m_t), px(m_sx), px(m_sy)],
            px(m_w),
            m_b,
        )),
    )
}

/// Largest box half side whose set rows [`Set`] keeps as runs (the
/// default configurations' `half` is at most 200).
const RUN_HALF_MAX: usize = 200;

/// The light plane's origin and scale, fixed for the stage: the start's
/// centre ([`Coord`] bits) and the inverse of its larger semi-axis (Q.30
/// px^-1).
#[derive(Debug, Clone, Copy)]
struct Plane {
    x0: i64,
    y0: i64,
    inv_s: i64,
}

impl Plane {
    /// The plane of the start `v`.
    fn of(v: &[i64; K]) -> Self {
        let g = |k: usize| v.get(k).copied().unwrap_or(0);
        Plane {
            x0: g(idx::X),
            y0: g(idx::Y),
            inv_s: inv30(len30(g(idx::SX).max(g(idx::SY)))),
        }
    }

    /// Plane coordinate of frame column (or row) `i` about `c0`, Q.30:
    /// `((i 2^16 - c0) inv_s + 2^15) >> 16`. The offset is within the
    /// box (at most 2^23.7 [`Coord`] LSB) and `inv_s` at most `2^30 /
    /// s_min`: the product stays below `2^55` for semi-axes of a pixel or
    /// more; saturating beyond.
    fn at(&self, i: i32, c0: i64) -> i64 {
        (i64::from(i) << 16)
            .saturating_sub(c0)
            .saturating_mul(self.inv_s)
            .saturating_add(1 << 15)
            >> 16
    }
}

/// The gain `1 + gx u + gy v` at plane coordinates `(u, v)`, Q.30.
#[inline(always)]
fn gain_at(g: &Geom, u: i64, v: i64) -> i64 {
    ONE_Q30
        .saturating_add(m30(g.gx, u))
        .saturating_add(m30(g.gy, v))
}

/// The fixed pixel set: the accepted fit's frame.
struct Set {
    /// The accepted fit's geometry.
    frame: Geom,
    /// The light plane's origin and scale.
    plane: Plane,
    /// Squared local radius (Q.30) below which a pixel is a fit pixel.
    lim2: i64,
    origin: (i32, i32),
    half: i32,
    /// Per box row `half + dj`, the offsets `lo..=hi` of its pixels that
    /// [`Set::holds`] (empty: `lo > hi`), when every row's are one run
    /// (`runs_ok`); the passes then visit those pixels only.
    runs: [(i16, i16); 2 * RUN_HALF_MAX + 1],
    runs_ok: bool,
}

impl Set {
    /// The set, its runs not found yet (see [`Set::find_runs`]).
    fn new(frame: Geom, plane: Plane, lim2: i64, origin: (i32, i32), half: i32) -> Self {
        Set {
            frame,
            plane,
            lim2,
            origin,
            half,
            runs: [(1, 0); 2 * RUN_HALF_MAX + 1],
            runs_ok: false,
        }
    }

    fn holds(&self, i: i32, j: i32) -> bool {
        let f = &self.frame;
        let dx = (i64::from(i) << 16).saturating_sub(f.x);
        let dy = (i64::from(j) << 16).saturating_sub(f.y);
        let u = m30(Geom::q30(f.cos, f.sin, dx, dy), f.inv_sx);
        let v = m30(Geom::q30(f.cos, f.sin, dy, dx.saturating_neg()), f.inv_sy);
        m30(u, u).saturating_add(m30(v, v)) < self.lim2
    }

    /// Fill [`Set::runs`] from [`Set::holds`] on every box pixel and set
    /// `runs_ok`; it stays `false` (the passes then test every pixel) where
    /// the box is wider than the runs hold or a row's pixels are not one run
    /// (the set is an ellipse, so never but for a rounding at its edge). The
    /// gate tests its quarter of the box itself and runs before: a sharp
    /// marker, which stops there, never pays for this.
    ///
    /// # Work bound
    /// `(2 half + 1)^2` tests.
    fn find_runs(&mut self) {
        self.runs_ok = self.runs_found();
    }

    fn runs_found(&mut self) -> bool {
        let Ok(h) = usize::try_from(self.half) else {
            return false;
        };
        if h > RUN_HALF_MAX {
            return false;
        }
        let half = self.half;
        for (k, dj) in (half.saturating_neg()..=half).enumerate() {
            let j = self.origin.1.saturating_add(dj);
            let (mut lo, mut hi, mut n) = (1i32, 0i32, 0i32);
            for di in half.saturating_neg()..=half {
                if self.holds(self.origin.0.saturating_add(di), j) {
                    if n == 0 {
                        lo = di;
                    }
                    hi = di;
                    n = n.saturating_add(1);
                }
            }
            if n > 0 && n != hi.saturating_sub(lo).saturating_add(1) {
                return false;
            }
            // |lo|, |hi| <= half <= RUN_HALF_MAX: they fit i16.
            if let Some(run) = self.runs.get_mut(k) {
                *run = (lo as i16, hi as i16);
            }
        }
        true
    }

    /// The offsets `lo..=hi` of box row `dj` a pass visits.
    fn row(&self, dj: i32) -> (i32, i32) {
        if !self.runs_ok {
            return (self.half.saturating_neg(), self.half);
        }
        let k = usize::try_from(dj.saturating_add(self.half)).unwrap_or(usize::MAX);
        self.runs
            .get(k)
            .map_or((1, 0), |&(lo, hi)| (i32::from(lo), i32::from(hi)))
    }
}

/// One pass's sums.
struct Sums {
    a: [[i64; K]; K],
    g: [i64; K],
    /// Sum of squared residuals, raw [`crate::format::SumSq`].
    ss: i64,
    /// The exact model's, where asked for.
    ss_exact: i64,
    n: u32,
}

impl Sums {
    /// No pixel summed yet.
    const ZERO: Sums = Sums {
        a: [[0; K]; K],
        g: [0; K],
        ss: 0,
        ss_exact: 0,
        n: 0,
    };
}

/// The pass at `v` over `set`; with `exact` (the accepted fit's frame and
/// curve) also the exact model's sum of squares.
fn pass<W: Window>(
    win: &W,
    v: &[i64; K],
    curve: &Curve,
    set: &Set,
    exact: Option<(&MarkerFrame, &Curve)>,
    grad: bool,
    gate_set: bool,
) -> Sums {
    let mut s = Sums::ZERO;
    let geom = Geom::new(v);
    let sq = |r: i64| r.saturating_mul(r).saturating_add(1 << 21) >> 22;
    // The box's pixels bound the pass's: within `WRAP_PIXELS` the small rows
    // take the wrapping sums.
    let side = i64::from(set.half).saturating_mul(2).saturating_add(1);
    let mut wrap = (side.saturating_mul(side) <= WRAP_PIXELS).then_some(WrapSums::ZERO);
    // Both gains 0 (every gain-free pass): `G = 2^30` at every pixel, and
    // `m30(x, 2^30) = x`, so the products with it are skipped, the same
    // bits.
    let lit = geom.gx != 0 || geom.gy != 0;
    for dj in set.half.saturating_neg()..=set.half {
        let j = set.origin.1.saturating_add(dj);
        // The gate's quarter: frame pixels with even i and j.
        if gate_set && j & 1 != 0 {
            continue;
        }
        let row = RowReader::new(win, j);
        let (lo, hi) = set.row(dj);
        let pv = set.plane.at(j, set.plane.y0);
        for di in lo..=hi {
            let i = set.origin.0.saturating_add(di);
            if gate_set && i & 1 != 0 {
                continue;
            }
            if !set.runs_ok && !set.holds(i, j) {
                continue;
            }
            let Some(o) = row.get(i) else {
                continue;
            };
            let o = i64::from(o) << 22;
            s.n = s.n.saturating_add(1);
            if let Some((f, c)) = exact {
                let r = c.apply_raw(f.white_raw(i, j)).saturating_sub(o);
                s.ss_exact = s.ss_exact.saturating_add(sq(r));
            }
            let (m0, dmw) = white(&geom, i, j, grad);
            // The plane's coordinate: for the gain, and for the gains'
            // derivatives where there are any.
            let pu = if lit || grad {
                set.plane.at(i, set.plane.x0)
            } else {
                0
            };
            let gain = if lit { gain_at(&geom, pu, pv) } else { ONE_Q30 };
            let m = if lit { m30(m0, gain) } else { m0 }.clamp(0, ONE_Q30);
            let (value, cg) = curve.value_and_gradient(m);
            let r = value.saturating_sub(o);
            s.ss = s.ss.saturating_add(sq(r));
            if !grad {
                continue;
            }
            let mut e = [0i64; K];
            for (x, y) in e.iter_mut().skip(idx::XB).zip(&cg) {
                *x = *y;
            }
            let slope = curve.slope_at(m);
            if slope != 0 {
                // `m30`: `mul_shr`'s bits, inlined. The share's
                // derivatives carry the gain.
                let lv = |x: i64| m30(slope, if lit { m30(x, gain) } else { x });
                if let Some((dm, dm_w, dm_b)) = dmw {
                    for (x, d) in e.iter_mut().zip(&dm) {
                        *x = lv(*d);
                    }
                    if let Some(x) = e.get_mut(W_IDX) {
                        *x = lv(dm_w);
                    }
                    if let Some(x) = e.get_mut(B_IDX) {
                        *x = lv(dm_b);
                    }
                }
                // d m / d g = m0 (u, v), per unit of 2^-8.
                if let Some(x) = e.get_mut(GX_IDX) {
                    *x = m30(slope, m30(m0, pu) >> 8);
                }
                if let Some(x) = e.get_mut(GY_IDX) {
                    *x = m30(slope, m30(m0, pv) >> 8);
                }
            }
            accumulate(&mut s, wrap.as_mut(), &e, r);
        }
    }
    if let Some(w) = &wrap {
        w.fold(&mut s.a, &mut s.g);
    }
    symmetrize(&mut s.a);
    s
}

/// Add row `e` with residual `r` (all below `2^31` in magnitude) to the
/// wrapping sums, the upper triangle unrolled.
///
/// # Work bound
/// Constant: 104 products.
#[inline(always)]
fn add_row(w: &mut WrapSums<K>, e: &[i64; K], r: i64) {
    w.add_gradient(e, r);
    wrap_upper! { w.a, e;
        0: 0 1 2 3 4 5 6 7 8 9 10 11 12;
        1: 1 2 3 4 5 6 7 8 9 10 11 12;
        2: 2 3 4 5 6 7 8 9 10 11 12;
        3: 3 4 5 6 7 8 9 10 11 12;
        4: 4 5 6 7 8 9 10 11 12;
        5: 5 6 7 8 9 10 11 12;
        6: 6 7 8 9 10 11 12;
        7: 7 8 9 10 11 12;
        8: 8 9 10 11 12;
        9: 9 10 11 12;
        10: 10 11 12;
        11: 11 12;
        12: 12;
    }
}

/// Add a pixel's Jacobian row `e` and residual `r` to the upper triangle
/// of the normal equations and the gradient: into `wrap` where every entry
/// lies below `2^31` (the common case) and `wrap` is given (the pass's
/// pixels within [`WRAP_PIXELS`]), else with [`prod_acc`]'s saturating
/// products and sums, as before.
///
/// # Work bound
/// At most 104 products.
#[inline(always)]
fn accumulate(s: &mut Sums, wrap: Option<&mut WrapSums<K>>, e: &[i64; K], r: i64) {
    let small = |x: i64| x.unsigned_abs() < 1 << 31;
    match wrap {
        Some(w) if small(r) && e.iter().all(|x| small(*x)) => add_row(w, e, r),
        _ => {
            for (p, (jp, (gp, ap))) in e.iter().zip(s.g.iter_mut().zip(s.a.iter_mut())).enumerate()
            {
                if *jp == 0 {
                    continue;
                }
                *gp = gp.saturating_add(prod_acc(*jp, r));
                for (x, jq) in ap.iter_mut().zip(e).skip(p) {
                    *x = x.saturating_add(prod_acc(*jp, *jq));
                }
            }
        }
    }
}

/// Project a trial onto the box: centre within 1.5 px and semi-axes within
/// 30 % of the accepted fit's, the refinement's contrast box, `w` in
/// `[sqrt(1/12), w_max]`, the gains within 0.25.
fn project(t: &mut [i64; K], start: &[i64; K], w_max: i64) {
    let g = |k: usize| start.get(k).copied().unwrap_or(0);
    let lim = 3i64 << 15;
    let bounds: [(i64, i64); K] = [
        (g(idx::X).saturating_sub(lim), g(idx::X).saturating_add(lim)),
        (g(idx::Y).saturating_sub(lim), g(idx::Y).saturating_add(lim)),
        (i64::MIN, i64::MAX),
        (
            g(idx::SX).saturating_mul(7) / 10,
            g(idx::SX).saturating_mul(13) / 10,
        ),
        (
            g(idx::SY).saturating_mul(7) / 10,
            g(idx::SY).saturating_mul(13) / 10,
        ),
        (0, XB_MAX),
        (0, Y_MAX),
        (XW_MIN, ONE_Q30),
        (0, Y_MAX),
        (i64::from(W_MIN_BITS), w_max.max(i64::from(W_MIN_BITS))),
        (0, B_MAX),
        (G_MAX.saturating_neg(), G_MAX),
        (G_MAX.saturating_neg(), G_MAX),
    ];
    for (x, (lo, hi)) in t.iter_mut().zip(bounds) {
        *x = (*x).clamp(lo, hi);
    }
    if let Some(th) = t.get_mut(idx::THETA) {
        *th &= 0xffff_ffff;
    }
}

/// Refit `fit` (an accepted one) with the blurred model on `win` and
/// replace it where the test of the module docs says so; the outcome says
/// what happened. `fit` comes back unchanged (its work aside) when the stage
/// is off, its curve or pose is invalid, it has too few pixels, or the
/// exact model explains them as well.
///
/// # Work bound
/// [`blur_work`] (the passes run whatever the pixels), two scaled LDL^T
/// solves per trial and one covariance.
pub fn deblur<W: Window>(win: &W, fit: &Fit, cfg: &BlurConfig) -> (Fit, BlurOutcome) {
    let mut out = *fit;
    let none = BlurOutcome::default();
    if cfg.iters == 0 {
        return (out, none);
    }
    let bw = blur_work(cfg);
    out.work.model_evals = out.work.model_evals.saturating_add(bw.model_evals);
    out.work.pixel_visits = out.work.pixel_visits.saturating_add(bw.pixel_visits);
    let (Ok(curve0), Ok(frame0)) = (
        Curve::new(&fit.params.contrast),
        MarkerFrame::new(&fit.params.pose),
    ) else {
        return (out, none);
    };
    let p = &fit.params.pose;
    let start9 = to_vec(&fit.params);
    let mut start = [0i64; K];
    for (x, y) in start.iter_mut().zip(&start9) {
        *x = *y;
    }
    if let Some(w) = start.get_mut(W_IDX) {
        *w = i64::from(cfg.w_start.to_bits());
    }
    // The background as light as the quiet zone: the stage's model at its
    // start is that of the exact fit, blurred.
    if let Some(b) = start.get_mut(B_IDX) {
        *b = ONE_Q30;
    }
    let frame = Geom::new(&start);
    let lim = R_MASK_Q30.saturating_sub(m30(HALF_DIAG_Q30, frame.inv_sx.max(frame.inv_sy)));
    let round = |c: Coord| c.saturating_add(Coord::lit("0.5")).floor().to_num::<i32>();
    let mut set = Set::new(
        frame,
        Plane::of(&start),
        m30(lim.max(0), lim.max(0)),
        (round(p.x), round(p.y)),
        // The mask's square, within the configured box (the work bound).
        p.sx.max(p.sy)
            .saturating_mul(Length::lit("1.3"))
            .ceil()
            .to_num::<i32>()
            .saturating_add(1)
            .clamp(0, i32::from(cfg.half)),
    );
    let w_max = i64::from(cfg.w_max.to_bits());
    let start0 = start;
    project(&mut start, &start0, w_max);
    let mut v = start;
    // The gate: the blurred model at its start against the exact one, on
    // the quarter of the pixels with even i and j (the margins are wide: on
    // the robustness scenes -300 to -2,400 noise variances on sharp
    // markers, +460 to +4,700 on blurred ones, over all the pixels).
    let exact = Some((&frame0, &curve0));
    let gate = pass(win, &v, &curve0, &set, exact, false, true);
    if gate.ss >= gate.ss_exact {
        let w = Length::from_bits(i32::try_from(v.get(W_IDX).copied().unwrap_or(0)).unwrap_or(0));
        return (
            out,
            BlurOutcome {
                w,
                ..BlurOutcome::default()
            },
        );
    }
    set.find_runs();
    let mut cur = pass(win, &v, &curve0, &set, exact, true, false);
    let ss_exact = cur.ss_exact;
    let mut lambda = LAMBDA_START;
    let ctx = Trials {
        win,
        set: &set,
        curve0,
        start: &start,
        w_max,
    };
    // The gain-free trials, the gains' score test, then the last
    // `gain_iters` trials with the gains free where it passes.
    let at = cfg.gain_at.min(cfg.iters);
    for _ in 0..at {
        ctx.trial(&mut v, &mut cur, &mut lambda, false);
    }
    let score = gain_score(&cur);
    let thr_gain = u32::try_from(i64::from(cfg.chi2_gain.to_bits()) >> 8).unwrap_or(u32::MAX);
    let gains = cfg.gain_iters > 0 && score > thr_gain;
    let rest = if gains {
        cfg.gain_iters
    } else {
        cfg.iters.saturating_sub(at)
    };
    for _ in 0..rest {
        ctx.trial(&mut v, &mut cur, &mut lambda, gains);
    }
    let w = Length::from_bits(i32::try_from(v.get(W_IDX).copied().unwrap_or(0)).unwrap_or(0));
    if cur.n <= MIN_PIXELS {
        return (out, none);
    }
    let dof = if gains { K_U32 } else { K_FLAT_U32 };
    let s2 = cur
        .ss
        .checked_div(i64::from(cur.n.saturating_sub(dof)))
        .unwrap_or(0);
    let lr = stat8(i128::from(ss_exact.saturating_sub(cur.ss)), i128::from(s2));
    let thr = u32::try_from(i64::from(cfg.chi2_lr.to_bits()) >> 8).unwrap_or(u32::MAX);
    let outcome = BlurOutcome {
        accepted: lr > thr,
        w,
        lr,
        score,
        gains,
    };
    if !outcome.accepted {
        return (out, outcome);
    }
    let mut v9 = [0i64; idx::N];
    for (x, y) in v9.iter_mut().zip(&v) {
        *x = *y;
    }
    out.params = params_of(&v9);
    // Gains never freed carry no uncertainty into the pose's.
    if let Some(std) = system_covariance(&system_of(&cur, gains), s2, idx::N_POSE)
        .as_ref()
        .and_then(pose_std)
    {
        out.std = Some(std);
    }
    (out, outcome)
}

/// The gains' score statistic at the gain-free fit whose pass is `cur`, 8
/// fraction bits: the decrease of the sum of squares the full system
/// predicts beyond the gain-free one's (`system_explained` of each), over
/// the gain-free fit's residual variance; 0 with too few pixels. Apart
/// from [`deblur`] (never inlined) so that its two scaled systems do not
/// add to the stage's stack.
///
/// # Work bound
/// Two scalings, two factorisations and two solves.
#[inline(never)]
fn gain_score(cur: &Sums) -> u32 {
    if cur.n <= MIN_PIXELS {
        return 0;
    }
    let s2_flat = cur
        .ss
        .checked_div(i64::from(cur.n.saturating_sub(K_FLAT_U32)))
        .unwrap_or(0);
    // `system_explained` is `2^58` times the decrease in raw `SumSq`.
    let full = system_explained(&system_of(cur, true)).map_or(0, |x| x >> 58);
    let flat = system_explained(&system_of(cur, false)).map_or(0, |x| x >> 58);
    stat8(full.saturating_sub(flat), i128::from(s2_flat))
}

/// The damped step of [`Trials::trial`] from the pass `cur`, the gains held
/// where `gains` is false; never inlined, so that its scaled system is off
/// the stack before the trial's pass.
///
/// # Work bound
/// One scaling, one factorisation and one solve.
#[inline(never)]
fn damped_step(cur: &Sums, lambda: i64, gains: bool) -> Option<[i64; K]> {
    system_step(&system_of(cur, gains), lambda, &UNIT, &CAP)
}

/// The scaled system of the pass `cur`, the gains held (their rows and
/// columns zeroed) where `gains` is false.
///
/// # Work bound
/// One scaling.
fn system_of(cur: &Sums, gains: bool) -> Scaled<K> {
    if gains {
        return scale_system(&cur.a, &cur.g);
    }
    let (a, g) = hold_gains(&cur.a, &cur.g);
    scale_system(&a, &g)
}

/// `(a, g)` with the gains' rows and columns zeroed: a solve then holds
/// them (a parameter no pixel sees).
///
/// # Work bound
/// Constant: a copy and `2 (2 K + 1)` stores.
fn hold_gains(a: &[[i64; K]; K], g: &[i64; K]) -> ([[i64; K]; K], [i64; K]) {
    let (mut a, mut g) = (*a, *g);
    for k in [GX_IDX, GY_IDX] {
        for row in a.iter_mut() {
            if let Some(x) = row.get_mut(k) {
                *x = 0;
            }
        }
        if let Some(row) = a.get_mut(k) {
            *row = [0; K];
        }
        if let Some(x) = g.get_mut(k) {
            *x = 0;
        }
    }
    (a, g)
}

/// What the stage's trials share: the window, the fixed pixel set, the
/// accepted fit's curve and the box.
struct Trials<'a, W: Window> {
    win: &'a W,
    set: &'a Set,
    curve0: Curve,
    start: &'a [i64; K],
    w_max: i64,
}

impl<W: Window> Trials<'_, W> {
    /// One damped trial from `v`, whose pass is `cur`, kept where it lowers
    /// the cost (`v`, `cur` and the damping `lambda` updated); the gains
    /// held where `gains` is false.
    ///
    /// # Work bound
    /// One scaled LDL^T solve and one pass, whatever the pixels.
    fn trial(&self, v: &mut [i64; K], cur: &mut Sums, lambda: &mut i64, gains: bool) {
        let step = damped_step(cur, *lambda, gains);
        let mut trial = *v;
        if let Some(st) = step {
            for (t, d) in trial.iter_mut().zip(st) {
                *t = t.saturating_add(d);
            }
            project(&mut trial, self.start, self.w_max);
        }
        let mut t9 = [0i64; idx::N];
        for (x, y) in t9.iter_mut().zip(&trial) {
            *x = *y;
        }
        // A trial curve the box keeps valid (xw - xb >= 0.1); a failed one
        // costs the pass all the same.
        let curve = Curve::new(&params_of(&t9).contrast).unwrap_or(self.curve0);
        let t = pass(self.win, &trial, &curve, self.set, None, true, false);
        if step.is_some() && t.ss < cur.ss {
            *v = trial;
            *cur = t;
            *lambda = (lambda.saturating_mul(5) >> 4).max(LAMBDA_MIN);
        } else {
            *lambda = lambda.saturating_mul(10).min(LAMBDA_MAX);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A blurred-looking frame: a smooth pseudo-random texture plus a dark
    /// disk, 8-bit, so that the pass sees edges, flat parts and noise.
    struct Tex {
        w: i32,
        h: i32,
    }

    impl Window for Tex {
        fn sample(&self, x: i32, y: i32) -> Option<u8> {
            if x < 0 || y < 0 || x >= self.w || y >= self.h {
                return None;
            }
            let (dx, dy) = (x - 31, y - 29);
            let disk = if dx * dx + dy * dy < 150 { 0 } else { 180 };
            let hash = (x.wrapping_mul(73_856_093) ^ y.wrapping_mul(19_349_663)) & 31;
            Some((disk + hash + (x + y) % 7) as u8)
        }
    }

    /// The accepted fit of a sheared, rotated marker near the frame's
    /// centre (theta 0.7 rad, semi-axes 14 and 10.5 px), `w` 1.3 px, the
    /// background at 0.6.
    fn start() -> [i64; K] {
        [
            1_985_741,
            1_939_866,
            957_042_000,
            917_504,
            688_128,
            50 << 22,
            30 << 22,
            ONE_Q30 - (1 << 26),
            220 << 22,
            85_197,
            644_245_094,
            0,
            0,
        ]
    }

    fn set_for(v: &[i64; K], origin: (i32, i32), half: i32) -> Set {
        let frame = Geom::new(v);
        let lim = R_MASK_Q30.saturating_sub(m30(HALF_DIAG_Q30, frame.inv_sx.max(frame.inv_sy)));
        Set::new(frame, Plane::of(v), m30(lim, lim), origin, half)
    }

    /// Every box row's run holds exactly the pixels the membership test
    /// takes, for boxes that cut the set at the frame's border too, and a
    /// box wider than the runs hold keeps the per-pixel test.
    #[test]
    fn the_set_runs_are_the_membership_test() {
        let v = start();
        for (origin, half) in [((30, 30), 20), ((30, 30), 12), ((3, 30), 20), ((30, 2), 25)] {
            let mut set = set_for(&v, origin, half);
            set.find_runs();
            assert!(set.runs_ok);
            let mut inside = 0;
            for dj in -half..=half {
                let (lo, hi) = set.row(dj);
                for di in -half..=half {
                    let (i, j) = (origin.0 + di, origin.1 + dj);
                    assert_eq!(
                        set.holds(i, j),
                        lo <= di && di <= hi,
                        "{origin:?} {dj} {di}"
                    );
                    inside += i32::from(set.holds(i, j));
                }
            }
            assert!(inside > 150, "{inside}");
        }
        let mut wide = set_for(&v, (30, 30), RUN_HALF_MAX as i32 + 1);
        wide.find_runs();
        assert!(!wide.runs_ok);
        assert_eq!(
            wide.row(0),
            (-(RUN_HALF_MAX as i32) - 1, RUN_HALF_MAX as i32 + 1)
        );
    }

    /// A pass over the runs with the wrapping sums gives the bits of the
    /// per-pixel membership test with every product summed saturating (the
    /// form before both), with and without derivatives, for the gate's quarter
    /// set and with the exact model beside it.
    #[test]
    fn a_pass_over_runs_with_wrapping_sums_is_the_per_pixel_pass() {
        // Gains of 0.03 and -0.02 per semi-axis, and both at their bounds
        // (the gain then spans about 0.3 to 1.7 over the box).
        for gains in [(32_212_255, -21_474_836), (G_MAX, -G_MAX), (-G_MAX, G_MAX)] {
            pass_matches_per_pixel(gains);
        }
    }

    fn pass_matches_per_pixel((gx, gy): (i64, i64)) {
        let win = Tex { w: 64, h: 60 };
        let mut v = start();
        (v[GX_IDX], v[GY_IDX]) = (gx, gy);
        let mut t9 = [0i64; idx::N];
        t9.copy_from_slice(&v[..idx::N]);
        let curve = Curve::new(&params_of(&t9).contrast).unwrap();
        let frame = MarkerFrame::new(&params_of(&t9).pose).unwrap();
        let plain = set_for(&v, (30, 30), 20);
        let mut set = set_for(&v, (30, 30), 20);
        let per_pixel = |grad: bool, half: bool, exact: bool| {
            // The form before: every box pixel tested, no wrapping sums.
            let mut s = Sums::ZERO;
            let geom = Geom::new(&v);
            let sq = |r: i64| r.saturating_mul(r).saturating_add(1 << 21) >> 22;
            for dj in -20..=20 {
                let j = 30 + dj;
                for di in -20..=20 {
                    let i = 30 + di;
                    if (half && (i | j) & 1 != 0) || !plain.holds(i, j) {
                        continue;
                    }
                    let Some(o) = win.sample(i, j) else { continue };
                    let o = i64::from(o) << 22;
                    s.n += 1;
                    if exact {
                        let r = curve.apply_raw(frame.white_raw(i, j)) - o;
                        s.ss_exact = s.ss_exact.saturating_add(sq(r));
                    }
                    let (m0, dmw) = white(&geom, i, j, grad);
                    let (pu, pv) = (
                        plain.plane.at(i, plain.plane.x0),
                        plain.plane.at(j, plain.plane.y0),
                    );
                    let gain = ONE_Q30 + mul_shr(v[GX_IDX], pu, 30) + mul_shr(v[GY_IDX], pv, 30);
                    let m = mul_shr(m0, gain, 30).clamp(0, ONE_Q30);
                    let (value, cg) = curve.value_and_gradient(m);
                    let r = value - o;
                    s.ss = s.ss.saturating_add(sq(r));
                    if !grad {
                        continue;
                    }
                    let mut e = [0i64; K];
                    e[idx::XB..idx::N].copy_from_slice(&cg);
                    let slope = curve.slope_at(m);
                    let lv = |d: i64| mul_shr(slope, mul_shr(d, gain, 30), 30);
                    if let (Some((dm, dm_w, dm_b)), true) = (dmw, slope != 0) {
                        for (x, d) in e.iter_mut().zip(&dm) {
                            *x = lv(*d);
                        }
                        e[W_IDX] = lv(dm_w);
                        e[B_IDX] = lv(dm_b);
                    }
                    e[GX_IDX] = mul_shr(slope, mul_shr(m0, pu, 30) >> 8, 30);
                    e[GY_IDX] = mul_shr(slope, mul_shr(m0, pv, 30) >> 8, 30);
                    accumulate(&mut s, None, &e, r);
                }
            }
            symmetrize(&mut s.a);
            s
        };
        for runs in [false, true] {
            if runs {
                set.find_runs();
                assert!(set.runs_ok);
            }
            for (grad, half, exact) in [
                (true, false, true),
                (true, false, false),
                (false, true, true),
            ] {
                let want = per_pixel(grad, half, exact);
                let got = pass(
                    &win,
                    &v,
                    &curve,
                    &set,
                    exact.then_some((&frame, &curve)),
                    grad,
                    half,
                );
                assert!(want.n > if half { 150 } else { 600 }, "{}", want.n);
                assert_eq!(
                    (got.n, got.ss, got.ss_exact),
                    (want.n, want.ss, want.ss_exact)
                );
                assert_eq!((got.a, got.g), (want.a, want.g), "runs {runs} grad {grad}");
                if grad {
                    assert!(want.a[0][0] > 0 && want.a[W_IDX][W_IDX] > 0);
                    assert!(want.a[GX_IDX][GX_IDX] > 0 && want.a[GY_IDX][GY_IDX] > 0);
                }
            }
        }
    }

    /// The gradient `J^T r` of a pass against central differences of its
    /// sum of squares over one Jacobian unit each way (`d ss / d unit =
    /// g / 2^7` in raw units), with gains of 0.03 and -0.02: every
    /// parameter within 2 % of its magnitude, the gains included.
    #[test]
    fn a_pass_gradient_matches_differences_of_its_cost() {
        let win = Tex { w: 64, h: 60 };
        let mut v = start();
        (v[GX_IDX], v[GY_IDX]) = (32_212_255, -21_474_836);
        let mut set = set_for(&v, (30, 30), 20);
        set.find_runs();
        let curve_of = |v: &[i64; K]| {
            let mut t9 = [0i64; idx::N];
            t9.copy_from_slice(&v[..idx::N]);
            Curve::new(&params_of(&t9).contrast).unwrap()
        };
        let at = pass(&win, &v, &curve_of(&v), &set, None, true, false);
        for k in 0..K {
            let step = 1i64 << UNIT[k];
            let (mut up, mut dn) = (v, v);
            up[k] += step;
            dn[k] -= step;
            let ss = |t: &[i64; K]| pass(&win, t, &curve_of(t), &set, None, false, false).ss;
            let fd = (ss(&up) - ss(&dn)) as f64 / 2.0;
            let an = at.g[k] as f64 / 128.0;
            assert!(an.abs() > 100.0, "parameter {k}: gradient {an}");
            assert!(
                (fd - an).abs() < 0.02 * an.abs(),
                "parameter {k}: differences {fd}, gradient {an}"
            );
        }
    }

    #[test]
    fn inverse_square_root_is_accurate_over_its_range() {
        let mut x = 1i64 << 10;
        while x < 1i64 << 50 {
            for k in [0i64, 1, 3, 7] {
                let v = x.saturating_add(x / 8 * k);
                let got = inv_sqrt30(v) as f64 / 2f64.powi(30);
                let want = 1.0 / (v as f64 / 2f64.powi(30)).sqrt();
                assert!(
                    ((got - want) / want).abs() < 2e-8 + 2f64.powi(-30) / want,
                    "x {v}: {got} vs {want}"
                );
            }
            x = x.saturating_mul(3);
        }
        assert_eq!(inv_sqrt30(0), i64::MAX);
    }

    /// The analytic derivatives of [`white`] against central differences
    /// of its value over one Jacobian unit each way, on a sheared, rotated,
    /// blurred marker: within 2 % of the largest derivative of each
    /// parameter (the differences' own error: the model's curvature over
    /// two units).
    #[test]
    fn white_derivatives_match_differences() {
        // x, y = 30.3, 29.6 px; theta 0.7 rad; sx, sy = 14, 10.5; w = 1.3;
        // a background of 0.6 (the pixels near local radius 1.3 see it).
        let base: [i64; K] = [
            1_985_741,
            1_939_866,
            957_042_000,
            917_504,
            688_128,
            0,
            0,
            ONE_Q30,
            255 << 22,
            85_197,
            644_245_094,
            0,
            0,
        ];
        let units = [0usize, 1, 2, 3, 4, W_IDX, B_IDX];
        let mut worst = [0f64; 7];
        let mut scale = [0f64; 7];
        let g0 = Geom::new(&base);
        for j in (14..46).step_by(2) {
            for i in (14..46).step_by(2) {
                let (_, d) = white(&g0, i, j, true);
                let Some((dm, dm_w, dm_b)) = d else { continue };
                for (n, &k) in units.iter().enumerate() {
                    let step = 1i64 << UNIT[k];
                    let (mut up, mut dn) = (base, base);
                    up[k] += step;
                    dn[k] -= step;
                    let fd = (white(&Geom::new(&up), i, j, false).0
                        - white(&Geom::new(&dn), i, j, false).0)
                        as f64
                        / 2.0;
                    let an = match k {
                        W_IDX => dm_w,
                        B_IDX => dm_b,
                        _ => dm[k],
                    } as f64;
                    worst[n] = worst[n].max((fd - an).abs());
                    scale[n] = scale[n].max(an.abs());
                }
            }
        }
        for n in 0..7 {
            assert!(scale[n] > 0.0, "parameter {n} has no derivative");
            assert!(
                worst[n] < 0.02 * scale[n],
                "parameter {n}: worst {} of {}",
                worst[n],
                scale[n]
            );
            // And not trivially: the differences resolve the derivative.
            assert!(
                worst[n] < 0.02 * scale[n] && scale[n] > 1e3,
                "{n}: {}",
                scale[n]
            );
        }
    }
}
