//! Phase 2, refine: box-constrained Levenberg–Marquardt on all 9 parameters
//! interleaved with a (1+1) evolutionary step, `passes` times (the seed
//! paper §6), in fixed point: the counterpart of `host::reference::refine`.
//!
//! # What one candidate costs
//! Everything runs over one square of pixels, the *box*, fixed by the
//! configuration: centred on the start, `2 * half + 1` pixels wide with
//! `half = ceil(1.3 * s_max + max_shift) + 1`, so it holds the fit mask of
//! every pose the box constraints allow. A *model evaluation* visits every
//! box pixel once and computes its white share (fast path or exact path, see
//! [`crate::model`]). Iteration counts are fixed: a step that does not lower
//! the cost is rejected and the damping raised, and the next iteration does
//! the same work. [`refine_work`] gives the count; [`Fit::work`] counts it.
//!
//! One evaluation serves two purposes where it can, without changing a bit:
//! a trial's evaluation also forms the trial's own Jacobian (used when the
//! step is accepted; a rejected step leaves the current point and its
//! Jacobian as they were), and the last trial's also forms its own pixel
//! set and cost, where the evolutionary step starts. A pass walks the box
//! row by row with the pixel centres stepped exactly, and the pixels clear
//! of every edge go into per-level sums instead of one row each (see
//! `Levels`, `SmallSums`).
//!
//! # The fit
//! The fit pixels are those whose square lies inside the mask (`rho < 1.3`)
//! at the current pose and inside the frame ([`Window::sample`] is `Some`);
//! the set is fixed during each Gauss–Newton iteration and each evolutionary
//! pass so that costs are compared on the same pixels (as the reference).
//! The model of a pixel is `C(m)`, `m` its white share with the quiet zone
//! continuing beyond the mask, residuals in grey levels ([`Level`]).
//!
//! # Parameters, units and the normal equations
//! The parameter vector holds raw integers: `x, y` ([`Coord`]), `theta`
//! ([`FineAngle`], unwrapped), `sx, sy` ([`Length`]), `xb, xw` ([`Cover`]),
//! `yb, yw` ([`Level`]). Column `k` of the Jacobian is `dC / dp_k` times a
//! unit of `2^UNIT_SHIFT[k]` raw LSB (`2^-9` px for positions and semi-axes,
//! `2^17` LSB = 9.6e-5 rad for `theta`, `2^-8` for `xb, xw`, one grey level
//! for `yb, yw`), in [`Level`]. Pose columns come from the analytic
//! derivatives `dm` of the white share ([`MarkerFrame::white_grad_raw`]: the
//! flux of the pixel square's boundary velocity through the edges of the
//! marker's regions; checked against central differences of the model) as
//! the contrast curve's secant `C(m + dm/2) - C(m - dm/2)` over one unit:
//! `C'(m) dm` on the linear part, smoothed across the kinks where the curve
//! saturates. Those kinks (one per edge pixel whose coverage crosses `xb` or
//! `xw`, about a thousand per pixel of shift) make the cost rough at the
//! scale of `1e-3` px; with the exact one-sided slope the iteration stalls
//! in a dent of that roughness now and then (0.2 std from the reference's
//! estimate in 1 trial of 24 at `sigma = 0.02`). Contrast columns are
//! analytic.
//! `J^T J` and `J^T r` accumulate in `i64` [`NormAcc`](crate::format::NormAcc). The solve scales
//! the matrix by its diagonal (`M = D^-1 J^T J D^-1`, `D = sqrt(diag)`, unit
//! diagonal; Jacobi scaling), adds the damping `lambda` to the diagonal
//! (Marquardt's `lambda diag(J^T J)`), and factors by LDL^T in [`NormMat`](crate::format::NormMat)
//! (Q24.40) with `i128` products; a pivot below `2^-30` fails the step.
//!
//! # Evolution
//! Each generation mutates each parameter with probability `mutation_prob`
//! (0.3, the paper) by a uniform amount within `+-mutation_scale` standard
//! errors (from the last Gauss–Newton normal matrix), forces one mutation
//! (parameter `gen mod 9`) when the draw chose none, and keeps the child if
//! its cost is no higher; every 10 generations the scale grows by 3/2 after
//! more than 2 successes and shrinks by 0.82 otherwise (the 1/5 rule). The
//! generator is [`Xorshift64`], seeded from the configuration and the start.
//!
//! # Reported `std`
//! From the final normal matrix (a ridge of `2^-20` on the scaled diagonal),
//! with the noise `sigma` solved from the residuals clipping-aware as
//! `host::reference::crlb::noise_sigma` (through two tabulated Gaussian
//! moments); edge pixels enter at the centres of 256 coverage bins, and the
//! far clip point of a saturated pixel is ignored (it lies `0.1 / sigma`
//! deviations or more away).

use crate::capture::{RowReader, Window};
use crate::error::Error;
use crate::format::{Coord, Cover, Degrees, EsScale, FineAngle, Length, Level, Ratio, L2};
use crate::model::{
    div_round, isqrt_u128, mul_shr, sat64, shr_round, Contrast, Curve, MarkerFrame, Params, Pose,
    ONE_Q30, R_MASK_Q30, S_MIN,
};
use crate::model::{Fast, RowCentres};
use crate::rng::Xorshift64;
use rand_core::RngCore;

/// Index of each of the 9 parameters in a parameter vector.
pub mod idx {
    /// Centre x.
    pub const X: usize = 0;
    /// Centre y.
    pub const Y: usize = 1;
    /// Orientation.
    pub const THETA: usize = 2;
    /// Semi-axis along `u`.
    pub const SX: usize = 3;
    /// Semi-axis along `v`.
    pub const SY: usize = 4;
    /// Contrast black point, input side.
    pub const XB: usize = 5;
    /// Contrast black point, output side.
    pub const YB: usize = 6;
    /// Contrast white point, input side.
    pub const XW: usize = 7;
    /// Contrast white point, output side.
    pub const YW: usize = 8;
    /// Number of parameters.
    pub const N: usize = 9;
    /// Number of pose parameters, which come first.
    pub const N_POSE: usize = 5;
}
use idx::{N, N_POSE};

/// A parameter vector in raw LSB units (see the module docs).
pub(crate) type Vec9 = [i64; N];
/// A 9 x 9 matrix.
type Mat9 = [[i64; N]; N];

/// log2 of each parameter's Jacobian unit, in raw LSB of its format (the
/// pose part is [`crate::model::POSE_UNIT_SHIFT`], a test checks it).
pub const UNIT_SHIFT: [u32; N] = [7, 7, 17, 7, 7, 22, 22, 22, 22];

/// Largest box side, pixels: the capacity of the fit-set bitmap.
pub const MAX_SIDE: usize = 160;
const SET_WORDS: usize = MAX_SIDE * MAX_SIDE / 32;

/// Fewest fit pixels for a step or a result: twice the parameter count.
pub const MIN_PIXELS: u32 = 2 * N as u32;

/// Model evaluations of one Jacobian: one, with the analytic pose
/// derivatives ([`MarkerFrame::white_grad_raw`]).
pub const JACOBIAN_EVALS: u32 = 1;

/// Starting damping, [`crate::format::NormMat`] raw: `2^-10` (about 1e-3).
const LAMBDA_START: i64 = 1 << 30;
/// Smallest damping, `2^-20`: keeps every pivot of the scaled matrix above
/// `2^-20` so that the LDL^T factors stay within Q24.40.
const LAMBDA_MIN: i64 = 1 << 20;
/// Largest damping, `2^16`.
const LAMBDA_MAX: i64 = 1 << 56;
/// Damping after an accepted step: times 5/16 (the reference: 0.3).
const LAMBDA_DOWN: (i64, u32) = (5, 4);
/// Damping after a rejected step: times 10.
const LAMBDA_UP: i64 = 10;
/// Ridge of the covariance solve, `2^-20` on the unit diagonal.
const RIDGE: i64 = 1 << 20;
/// Smallest pivot of an LDL^T factorisation, `2^-30`.
const PIVOT_MIN: i64 = 1 << 10;
/// One in [`crate::format::NormMat`] raw units.
const NORM_ONE: i64 = 1 << 40;

/// Largest Gauss–Newton step per parameter, raw LSB: 2 px, 0.3 rad (2^32 LSB
/// = pi rad), 4 px, 0.2 of coverage, 50 grey levels. A bound against wild
/// steps from a nearly singular matrix; a good step is far smaller.
const STEP_CAP: Vec9 = [
    2 << 16,
    2 << 16,
    410_157_949,
    4 << 16,
    4 << 16,
    214_748_365,
    50 << 22,
    214_748_365,
    50 << 22,
];

/// Standard errors the evolutionary step starts from, raw LSB (the
/// reference's 0.05 px, 0.01 rad, 0.01 of coverage and of intensity).
const STD_START: Vec9 = [
    3_277, 3_277, 13_671_337, 3_277, 3_277, 10_737_418, 10_695_475, 10_737_418, 10_695_475,
];
/// Largest standard error the evolutionary step uses, raw LSB: 0.25 px,
/// 1 degree, 1 px, 0.05 of coverage, 10 grey levels (a nearly unobservable
/// parameter would otherwise get mutations that always fail).
const STD_CAP: Vec9 = [
    1 << 14,
    1 << 14,
    23_860_929,
    1 << 16,
    1 << 16,
    53_687_091,
    10 << 22,
    53_687_091,
    10 << 22,
];

/// The 1/5 rule: scale factors in [`EsScale`] raw units (3/2 and 0.82).
const ES_GROW: i64 = 3 << 23;
const ES_SHRINK: i64 = 13_757_317;
/// Bounds of the mutation scale: `2^-10` to `2^6` standard errors.
const ES_SCALE_MIN: i64 = 1 << 14;
const ES_SCALE_MAX: i64 = 1 << 30;
/// Generations between two applications of the 1/5 rule.
const ES_WINDOW: u16 = 10;

/// Box constraints on the contrast, raw: `xb` in `[0, 0.45]`, `xw` in
/// `[0.55, 1]`, `yb`, `yw` in `[0, 255]` levels (the reference's).
const XB_MAX: i64 = 483_183_821;
const XW_MIN: i64 = 590_558_003;
const Y_MAX: i64 = 255 << 22;

/// `round(0.3 * 2^32)`: a draw below it mutates a parameter (the paper's 0.3).
pub const MUTATION_PROB_03: u32 = 1_288_490_189;

/// Refinement settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RefineConfig {
    /// Interleaved Gauss–Newton + evolution passes (the paper: 10).
    pub passes: u8,
    /// Gauss–Newton iterations per pass, each one step from the current
    /// Jacobian and one trial (whose evaluation brings its own Jacobian).
    pub gn_iters: u8,
    /// Generations of the (1+1) evolutionary step per pass (the paper: 1000).
    pub es_gens: u16,
    /// Probability that a parameter is mutated in a generation, times 2^32.
    pub mutation_prob: u32,
    /// Mutation half-width in standard errors, at the start of each pass.
    pub mutation_scale: EsScale,
    /// Seed of the evolutionary step's generator (mixed with the start).
    pub seed: u64,
    /// The centre stays within this distance (per axis) of the start, px.
    pub max_shift: Length,
    /// Smallest semi-axis, px (at least [`S_MIN`]).
    pub s_min: Length,
    /// Largest semi-axis, px.
    pub s_max: Length,
}

impl RefineConfig {
    /// Defaults for markers of diameter `d_min..=d_max` px: semi-axes within
    /// `[0.3 d_min, 0.6 d_max]` (a marker of `d_min` foreshortened to `sy /
    /// sx = 0.43` has `sy = 0.3 d_min`; the upper end sizes the box, and so
    /// the pipeline's row ring, and the pipeline rejects a fit that ends on
    /// either end), centre within 3 px of the start, one pass
    /// of [`gn_iters_for`] Gauss–Newton iterations (5 up to `d_max = 64`)
    /// and 4 generations: 11 model evaluations up to 64 px.
    ///
    /// The Monte Carlo (600 trials per setting, paper protocol, fixed
    /// engine, the grid's sub-step angle as start) chose them: 3, 4, 5 and 6
    /// iterations all give position 1.07x, rotation 1.06–1.08x and scale
    /// 1.02–1.03x the CRLB at sigma 0.2 and 1.02x / 1.02x / 0.95–0.96x at
    /// sigma 0.02, but with 3 the result is not converged (its p99 distance
    /// from the f64 reference grows from 0.11 to 0.28 std at sigma 0.02),
    /// and under a 2 px blur the iteration creeps (see [`gn_iters_for`]).
    /// From the grid's own angle (up to 10 degrees off) 4 iterations had let
    /// the rotation at sigma 0.02 slip to 1.23x. The evolutionary step
    /// changes no error measurably after Gauss–Newton (the paper used 1000
    /// generations with a weaker gradient step); it stays as the paper's
    /// safety net.
    ///
    /// # Work bound
    /// Constant: two multiplications.
    pub fn for_diameters(d_min: Length, d_max: Length) -> Self {
        RefineConfig {
            passes: 1,
            gn_iters: gn_iters_for(d_max),
            es_gens: 4,
            mutation_prob: MUTATION_PROB_03,
            mutation_scale: EsScale::lit("2"),
            seed: 0x5eed,
            max_shift: Length::lit("3"),
            s_min: d_min.saturating_mul(Length::lit("0.3")).max(S_MIN),
            s_max: d_max.saturating_mul(Length::lit("0.6")),
        }
    }

    /// Half the box side, pixels: `ceil(1.3 s_max + max_shift) + 1`.
    ///
    /// # Errors
    /// [`Error::BadConfig`] when `s_min < S_MIN`, `s_max < s_min`,
    /// `max_shift < 0` or the box is wider than [`MAX_SIDE`].
    ///
    /// # Work bound
    /// Constant: one multiplication.
    pub fn box_half(&self) -> Result<i32, Error> {
        if self.s_min < S_MIN || self.s_max < self.s_min || self.max_shift < Length::ZERO {
            return Err(Error::BadConfig);
        }
        let reach = mul_shr(i64::from(self.s_max.to_bits()), R_MASK_Q30, 30)
            .saturating_add(i64::from(self.max_shift.to_bits()));
        let half = (reach.saturating_add(0xffff) >> 16).saturating_add(1);
        if half.saturating_mul(2).saturating_add(1) > MAX_SIDE as i64 {
            return Err(Error::BadConfig);
        }
        i32::try_from(half).map_err(|_| Error::BadConfig)
    }

    /// Box side, pixels.
    ///
    /// # Errors
    /// As [`RefineConfig::box_half`].
    ///
    /// # Work bound
    /// Constant: as [`RefineConfig::box_half`].
    pub fn box_side(&self) -> Result<u32, Error> {
        let h = self.box_half()?;
        u32::try_from(h.saturating_mul(2).saturating_add(1)).map_err(|_| Error::BadConfig)
    }
}

/// Gauss–Newton iterations for markers up to `d_max` px: 5, one more per
/// 16 px (or part) beyond 64.
///
/// The grid's sub-step angle ([`crate::grid::GridResult::theta_sub`])
/// leaves the start within about 4 degrees (0.9 on average) where the
/// grid's own step left it up to 10. From there a large marker still turns
/// more slowly than a small one: its Jacobian sees the sector edges only
/// where the true edge lies within about a pixel of the model's, near the
/// centre, so the first steps are short. Started 4 degrees off (6 markers
/// per diameter, sigma 0.05), 4 / 5 iterations leave at most 0.06 / 0.05
/// degrees at 72 px and 0.04 / 0.03 at 96 px; started 6 degrees off, 5 / 6
/// leave 0.20 / 0.03 at 96 px and 0.04 / 0.04 at 72 px, against 0.03 to 0.04
/// once converged. Under a 2 px blur (the robustness scene, 80 markers) the
/// model's edges are sharper than the image's and the steps fall short
/// (the secant step scale lengthens them): 4 / 5 / 6 iterations end at a mean
/// position error of 0.076 / 0.065 / 0.059 px. The count depends on the
/// configuration only.
///
/// # Work bound
/// Constant.
pub fn gn_iters_for(d_max: Length) -> u8 {
    let over = i64::from(d_max.to_bits()).saturating_sub(64 << 16).max(0);
    // ceil(over / 16 px), at most 255 - 5.
    let extra = over.saturating_add((16 << 16) - 1) >> 20;
    5u8.saturating_add(u8::try_from(extra).unwrap_or(u8::MAX))
}

/// Work of one candidate, independent of the pixel values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct WorkCount {
    /// Model evaluations (each over the whole box).
    pub model_evals: u32,
    /// Pixel visits: white-share computations (fast or exact path).
    pub pixel_visits: u32,
}

impl WorkCount {
    pub(crate) fn add(&mut self, evals: u32, box_pixels: u32) {
        self.model_evals = self.model_evals.saturating_add(evals);
        self.pixel_visits = self
            .pixel_visits
            .saturating_add(evals.saturating_mul(box_pixels));
    }

    /// The work of a stage of `iters` trials and `extra` further passes
    /// over the box of half side `half`, `(2 half + 1)^2` pixels: `iters +
    /// extra` model evaluations, nothing when the stage is off (`iters ==
    /// 0`).
    pub(crate) fn stage(iters: u8, extra: u32, half: u16) -> Self {
        let mut w = WorkCount::default();
        if iters > 0 {
            let side = u32::from(half).saturating_mul(2).saturating_add(1);
            w.add(
                u32::from(iters).saturating_add(extra),
                side.saturating_mul(side),
            );
        }
        w
    }
}

/// Copy the upper triangle of `a` into the lower one.
///
/// # Work bound
/// `K (K - 1) / 2` copies.
pub(crate) fn symmetrize<const K: usize>(a: &mut [[i64; K]; K]) {
    for p in 0..K {
        for q in 0..p {
            let x = a.get(q).and_then(|r| r.get(p)).copied().unwrap_or(0);
            if let Some(y) = a.get_mut(p).and_then(|r| r.get_mut(q)) {
                *y = x;
            }
        }
    }
}

/// `num / den` with 8 fraction bits, saturated into `u32` (a test
/// statistic); `u32::MAX` for `den <= 0` with `num > 0`, else 0 there.
///
/// # Work bound
/// One division.
pub(crate) fn stat8(num: i128, den: i128) -> u32 {
    if den <= 0 {
        return if num > 0 { u32::MAX } else { 0 };
    }
    let q = num.saturating_mul(256).checked_div(den).unwrap_or(0);
    u32::try_from(q.max(0)).unwrap_or(u32::MAX)
}

/// The exact work of [`refine`] for one candidate: per pass, `G =
/// gn_iters * JACOBIAN_EVALS + 1` model evaluations when `gn_iters > 0`
/// (the Jacobian at the start; one for each trial but the last, whose cost
/// comes with it; the last trial's cost with its own pixel set and cost,
/// where the evolutionary step starts) else 0, and `E = es_gens` (plus one
/// for the step's start when `gn_iters = 0`) when `es_gens > 0` else 0;
/// then [`JACOBIAN_EVALS`] for the result: `passes * (G + E) +
/// JACOBIAN_EVALS`, each over `box_side()^2` pixels. The default
/// configuration on `d = 24..48`: `1 (6 + 4) + 1 = 11` evaluations of
/// `85^2` pixels.
///
/// # Errors
/// As [`RefineConfig::box_half`].
///
/// # Work bound
/// Constant: a few multiplications.
pub fn refine_work(cfg: &RefineConfig) -> Result<WorkCount, Error> {
    let side = cfg.box_side()?;
    let es = match (cfg.es_gens, cfg.gn_iters) {
        (0, _) => 0,
        (g, 0) => u32::from(g).saturating_add(1),
        (g, _) => u32::from(g),
    };
    let gn = if cfg.gn_iters > 0 {
        u32::from(cfg.gn_iters)
            .saturating_mul(JACOBIAN_EVALS)
            .saturating_add(1)
    } else {
        0
    };
    let evals = u32::from(cfg.passes)
        .saturating_mul(gn.saturating_add(es))
        .saturating_add(JACOBIAN_EVALS);
    let mut w = WorkCount::default();
    w.add(evals, side.saturating_mul(side));
    Ok(w)
}

/// One-sigma errors of the reported quantities (MARKER.md §5 `std`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PoseStd {
    /// Of `x`, pixels.
    pub x: Length,
    /// Of `y`, pixels.
    pub y: Length,
    /// Of `theta`, degrees.
    pub theta_deg: Degrees,
    /// Of `d = sx + sy`, pixels.
    pub d: Length,
}

/// The refined fit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Fit {
    /// Parameters.
    pub params: Params,
    /// `sqrt` of the sum of squared residuals over the fit pixels, intensity
    /// units `0..1` (MARKER.md §4).
    pub l2: L2,
    /// Fit pixels.
    pub n_pixels: u32,
    /// `1 - SS_res / SS_tot` over the fit pixels.
    pub r2: Ratio,
    /// Share of the mask pixels (at the fitted pose) that lie in the frame.
    pub visible: Ratio,
    /// The ring's contrast on the sectors' scale: `(mean(quiet zone) -
    /// mean(ring)) / (mean(white sectors) - mean(black sectors))` over the
    /// fit pixels clear of every edge; about 1 on a marker, 0.5 or less on
    /// a ring-less look-alike (a checkerboard or a sector disk); 0 when a
    /// region has no such pixel.
    pub ring: Ratio,
    /// One-sigma errors from the final normal matrix, when it is regular.
    pub std: Option<PoseStd>,
    /// Work done (equals [`refine_work`]).
    pub work: WorkCount,
}

// ---------------------------------------------------------------------------
// Parameter vectors, bounds, the box and the fit set.
// ---------------------------------------------------------------------------

pub(crate) fn to_vec(p: &Params) -> Vec9 {
    let (q, c) = (&p.pose, &p.contrast);
    [
        i64::from(q.x.to_bits()),
        i64::from(q.y.to_bits()),
        i64::from(q.theta.0),
        i64::from(q.sx.to_bits()),
        i64::from(q.sy.to_bits()),
        i64::from(c.xb.to_bits()),
        i64::from(c.yb.to_bits()),
        i64::from(c.xw.to_bits()),
        i64::from(c.yw.to_bits()),
    ]
}

pub(crate) fn bits32(v: i64) -> i32 {
    v.clamp(i64::from(i32::MIN), i64::from(i32::MAX)) as i32
}

fn pose_of(v: &Vec9) -> Pose {
    let g = |k: usize| v.get(k).copied().unwrap_or(0);
    Pose {
        x: Coord::from_bits(bits32(g(idx::X))),
        y: Coord::from_bits(bits32(g(idx::Y))),
        theta: FineAngle((g(idx::THETA) & 0xffff_ffff) as u32),
        sx: Length::from_bits(bits32(g(idx::SX))),
        sy: Length::from_bits(bits32(g(idx::SY))),
    }
}

pub(crate) fn params_of(v: &Vec9) -> Params {
    let g = |k: usize| v.get(k).copied().unwrap_or(0);
    Params {
        pose: pose_of(v),
        contrast: Contrast {
            xb: Cover::from_bits(bits32(g(idx::XB))),
            yb: Level::from_bits(bits32(g(idx::YB))),
            xw: Cover::from_bits(bits32(g(idx::XW))),
            yw: Level::from_bits(bits32(g(idx::YW))),
        },
    }
}

/// Box constraints, applied by projection.
#[derive(Debug, Clone, Copy)]
struct Bounds {
    lo: Vec9,
    hi: Vec9,
}

impl Bounds {
    fn around(start: &Vec9, cfg: &RefineConfig) -> Self {
        let g = |k: usize| start.get(k).copied().unwrap_or(0);
        let shift = i64::from(cfg.max_shift.to_bits());
        let (s0, s1) = (
            i64::from(cfg.s_min.to_bits()),
            i64::from(cfg.s_max.to_bits()),
        );
        Bounds {
            lo: [
                g(idx::X).saturating_sub(shift),
                g(idx::Y).saturating_sub(shift),
                i64::MIN,
                s0,
                s0,
                0,
                0,
                XW_MIN,
                0,
            ],
            hi: [
                g(idx::X).saturating_add(shift),
                g(idx::Y).saturating_add(shift),
                i64::MAX,
                s1,
                s1,
                XB_MAX,
                Y_MAX,
                ONE_Q30,
                Y_MAX,
            ],
        }
    }

    /// Clamp into the box; `theta` wraps into `[0, 2^32)`.
    fn project(&self, v: &mut Vec9) {
        for ((x, lo), hi) in v.iter_mut().zip(&self.lo).zip(&self.hi) {
            *x = (*x).clamp(*lo, *hi);
        }
        if let Some(t) = v.get_mut(idx::THETA) {
            *t &= 0xffff_ffff;
        }
    }
}

/// The square of pixels every model evaluation visits.
#[derive(Debug, Clone, Copy)]
struct PixelBox {
    x0: i32,
    y0: i32,
    side: usize,
}

impl PixelBox {
    fn around(p: &Pose, half: i32) -> Self {
        let r = |c: Coord| {
            c.saturating_add(Coord::lit("0.5"))
                .floor()
                .to_num::<i32>()
                .saturating_sub(half)
        };
        PixelBox {
            x0: r(p.x),
            y0: r(p.y),
            side: usize::try_from(half.saturating_mul(2).saturating_add(1))
                .unwrap_or(0)
                .min(MAX_SIDE),
        }
    }
    fn pixels(&self) -> u32 {
        u32::try_from(self.side.saturating_mul(self.side)).unwrap_or(u32::MAX)
    }

    /// The rows and columns of the box (box indices) that a pixel square
    /// inside the mask of pose `p` can occupy: centres within `ceil(1.3
    /// max(sx, sy)) + 1` px of the marker centre along each axis. Every
    /// other box pixel lies outside the mask, is no fit pixel and has zero
    /// white-share derivatives (a fast path decides it), so skipping it
    /// changes no sum.
    ///
    /// # Work bound
    /// Constant: one multiplication.
    fn mask_span(&self, p: &Pose) -> Span {
        let s = i64::from(p.sx.max(p.sy).to_bits());
        let (c0, c1) = mask_range(i64::from(p.x.to_bits()), self.x0, s, self.side);
        let (r0, r1) = mask_range(i64::from(p.y.to_bits()), self.y0, s, self.side);
        Span { r0, r1, c0, c1 }
    }
}

/// The box indices `lo..hi` (clamped to `0..=side`) of the pixel centres
/// within `ceil(1.3 s) + 1` px of the pixel nearest `c` (raw [`Coord`]):
/// every pixel whose square may lie inside the mask of a marker centred at
/// `c` with largest semi-axis `s` (raw [`crate::format::Length`]); `origin`
/// is the box's first pixel. Shared by the refinement and the scale ladder.
///
/// # Work bound
/// Constant.
pub(crate) fn mask_range(c: i64, origin: i32, s: i64, side: usize) -> (usize, usize) {
    // 1.3 s (16 fraction bits) rounded up to pixels, plus one.
    let half = (mul_shr(s, R_MASK_Q30, 30).saturating_add(0xffff) >> 16).saturating_add(1);
    let side = i64::try_from(side).unwrap_or(0);
    let centre = (c.saturating_add(1 << 15) >> 16).saturating_sub(i64::from(origin));
    let lo = centre.saturating_sub(half).clamp(0, side);
    let hi = centre
        .saturating_add(half)
        .saturating_add(1)
        .clamp(lo, side);
    (lo as usize, hi as usize)
}

/// Box rows `r0..r1` and columns `c0..c1` (box indices, `c1 <= side`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
struct Span {
    r0: usize,
    r1: usize,
    c0: usize,
    c1: usize,
}

impl Span {
    /// The smallest span holding this one and `old`'s (this one without).
    fn with(self, old: Option<&PixelSet>) -> Span {
        old.map_or(self, |o| Span {
            r0: self.r0.min(o.span.r0),
            r1: self.r1.max(o.span.r1),
            c0: self.c0.min(o.span.c0),
            c1: self.c1.max(o.span.c1),
        })
    }

    /// Whether box row `r`, column `c` lies in the span.
    fn holds(&self, r: usize, c: usize) -> bool {
        self.r0 <= r && r < self.r1 && self.c0 <= c && c < self.c1
    }
}

/// One box pixel of a [`scan`]: its bit index `k`, box row and column,
/// frame column `i` and row `j`, and its centre in `f`'s local coordinates
/// (stepped exactly, [`MarkerFrame::row_centres`]; `None` where the map's
/// clamp would act, never for a fit box).
#[derive(Debug, Clone, Copy)]
struct Px {
    k: usize,
    r: usize,
    c: usize,
    i: i32,
    j: i32,
    q: Option<(i64, i64)>,
}

/// Calls `visit` for every box pixel of `span`, row by row, with the row's
/// sample reader: the iteration the passes share.
///
/// # Work bound
/// `span`'s pixels, at most `MAX_SIDE^2` (both ranges clamped to it).
fn scan<'w, W: Window>(
    win: &'w W,
    f: &MarkerFrame,
    bx: &PixelBox,
    span: Span,
    mut visit: impl FnMut(&Px, &RowReader<'w, W>),
) {
    let (c1, r1) = (span.c1.min(MAX_SIDE), span.r1.min(MAX_SIDE));
    let n = c1.saturating_sub(span.c0);
    for r in span.r0..r1 {
        // r, c < MAX_SIDE = 160: the offsets and the index cannot wrap.
        let j = bx.y0.wrapping_add(r as i32);
        let i0 = bx.x0.wrapping_add(span.c0 as i32);
        let mut row = f.row_centres(i0, j, n);
        let samples = RowReader::new(win, j);
        for k in 0..n {
            let c = span.c0.wrapping_add(k);
            let px = Px {
                k: r.wrapping_mul(MAX_SIDE).wrapping_add(c),
                r,
                c,
                i: i0.wrapping_add(k as i32),
                j,
                q: row.as_mut().map(RowCentres::next_centre),
            };
            visit(&px, &samples);
        }
    }
}

/// The fit pixels of the box, one bit each.
#[derive(Debug, Clone)]
struct PixelSet {
    bits: [u32; SET_WORDS],
    /// The box pixels outside `span` are not in the set.
    span: Span,
}

impl PixelSet {
    const fn new() -> Self {
        PixelSet {
            bits: [0; SET_WORDS],
            span: Span {
                r0: 0,
                r1: 0,
                c0: 0,
                c1: 0,
            },
        }
    }
    fn put(&mut self, k: usize, on: bool) {
        if let Some(w) = self.bits.get_mut(k >> 5) {
            let m = 1u32 << (k & 31);
            if on {
                *w |= m;
            } else {
                *w &= !m;
            }
        }
    }
    fn has(&self, k: usize) -> bool {
        self.bits
            .get(k >> 5)
            .is_some_and(|w| w & (1u32 << (k & 31)) != 0)
    }
}

// ---------------------------------------------------------------------------
// Model evaluations.
// ---------------------------------------------------------------------------

/// `(r^2 + 2^21) >> 22`: a residual in raw [`Level`] squared to raw
/// [`crate::format::SumSq`].
fn sq_level(r: i64) -> i64 {
    r.saturating_mul(r).saturating_add(1 << 21) >> 22
}

/// `(a b + 2^13) >> 14`: two raw [`Level`] values to raw [`crate::format::NormAcc`].
pub(crate) fn prod_acc(a: i64, b: i64) -> i64 {
    a.saturating_mul(b).saturating_add(1 << 13) >> 14
}

/// [`prod_acc`] for `|a|, |b| < 2^31`: the product and the bias below `2^62`
/// cannot wrap, so this is the same value without the saturation checks.
pub(crate) fn prod_acc_small(a: i64, b: i64) -> i64 {
    // Both fit i32 (the precondition): the casts keep every bit and the
    // product is one 32 x 32 -> 64 multiplication (`smull` on a Cortex-M4,
    // where an i64 x i64 one takes three).
    let p = i64::from(a as i32).wrapping_mul(i64::from(b as i32));
    p.wrapping_add(1 << 13) >> 14
}

/// Bins of the histogram of edge-pixel coverages (for the noise estimate).
pub const EDGE_BINS: usize = 1 << EDGE_BIN_BITS;
const EDGE_BIN_BITS: u32 = 8;

/// Everything one Jacobian pass accumulates.
#[derive(Debug, Clone, Copy)]
struct Normal {
    /// `J^T J`, raw [`crate::format::NormAcc`] (upper triangle, then mirrored).
    a: Mat9,
    /// `J^T r`, raw [`crate::format::NormAcc`].
    g: Vec9,
    /// Sum of squared residuals, raw [`crate::format::SumSq`].
    ss: i64,
    /// Fit pixels, and mask pixels in or out of the frame.
    n: u32,
    total: u32,
    /// Fit pixels of pure black (`m = 0`) and pure white (`m = 1`).
    n_black: u32,
    n_white: u32,
    /// Sum and sum of squares of the observed samples.
    sum_o: i64,
    sum_oo: i64,
    /// Fit pixels with `0 < m < 1` by `floor(m * EDGE_BINS)`.
    hist: [u16; EDGE_BINS],
    /// The fit pixels clear of every edge, by region.
    regions: Regions,
}

/// Counts and sample sums of the fit pixels clear of every edge in each of
/// the marker's four flat regions: black and white sectors, black ring,
/// white quiet zone (index `2 ring + white`). At most `MAX_SIDE^2 < 2^15`
/// pixels of samples `<= 255`: the sums stay below `2^23`.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct Regions {
    n: [u32; 4],
    so: [i64; 4],
}

impl Regions {
    pub(crate) fn add(&mut self, ring: bool, white: bool, o: i64) {
        let k = usize::from(ring) << 1 | usize::from(white);
        if let (Some(n), Some(so)) = (self.n.get_mut(k), self.so.get_mut(k)) {
            *n = n.saturating_add(1);
            *so = so.saturating_add(o);
        }
    }

    /// `(mean(quiet zone) - mean(ring)) / (mean(white sectors) - mean(black
    /// sectors))`, raw [`Ratio`] (clamped to its range): how dark the ring
    /// and how light the quiet zone are on the sectors' scale, about 1 on a
    /// marker, about 0.5 or less on a ring-less look-alike. 0 when a region
    /// has no pixel or the sectors show no positive contrast.
    ///
    /// # Work bound
    /// Constant: one `i128` division.
    pub(crate) fn ring_contrast(&self) -> i64 {
        let [n_b, n_w, n_r, n_q] = self.n.map(i128::from);
        let [so_b, so_w, so_r, so_q] = self.so.map(i128::from);
        // Means as so / n: the ratio is (so_q n_r - so_r n_q) n_w n_b /
        // ((so_w n_b - so_b n_w) n_q n_r); each product below 2^23 2^15 = 2^38,
        // the numerator and denominator below 2^69, shifted by 30 below 2^99.
        let num = so_q
            .saturating_mul(n_r)
            .saturating_sub(so_r.saturating_mul(n_q))
            .saturating_mul(n_w.saturating_mul(n_b));
        let den = so_w
            .saturating_mul(n_b)
            .saturating_sub(so_b.saturating_mul(n_w))
            .saturating_mul(n_q.saturating_mul(n_r));
        if den <= 0 || n_b == 0 || n_w == 0 || n_r == 0 || n_q == 0 {
            return 0;
        }
        sat64(div_round(num.saturating_mul(1 << 30), den))
            .clamp(i64::from(i32::MIN), i64::from(i32::MAX))
    }
}

impl Normal {
    /// The per-pixel sums every fit pixel adds whatever its row: the
    /// squared residual `r` (raw [`crate::format::Level`]), the pixel count, the
    /// black / white / edge-coverage counts of `m0` and the sample sums of
    /// `o`.
    fn tally(&mut self, m0: i64, o: i64, r: i64) {
        self.ss = self.ss.saturating_add(sq_level(r));
        self.n = self.n.saturating_add(1);
        if m0 == 0 {
            self.n_black = self.n_black.saturating_add(1);
        } else if m0 == ONE_Q30 {
            self.n_white = self.n_white.saturating_add(1);
        } else if let Some(h) = self.hist.get_mut((m0 >> (30 - EDGE_BIN_BITS)) as usize) {
            *h = h.saturating_add(1);
        }
        self.sum_o = self.sum_o.saturating_add(o);
        self.sum_oo = self.sum_oo.saturating_add(o.saturating_mul(o));
    }

    const fn new() -> Self {
        Normal {
            a: [[0; N]; N],
            g: [0; N],
            ss: 0,
            n: 0,
            total: 0,
            n_black: 0,
            n_white: 0,
            sum_o: 0,
            sum_oo: 0,
            hist: [0; EDGE_BINS],
            regions: Regions {
                n: [0; 4],
                so: [0; 4],
            },
        }
    }
}

/// Sums over the fit pixels that lie clear of every edge, per model level:
/// such a pixel's value is exactly the curve at coverage 0 (black) or 1
/// (white), so its squared residual, its Jacobian row (one grey level at
/// `yb` or `yw` where the curve saturates) and its sample sums follow from
/// the count, `sum(o)` and `sum(o^2)` of its level, bit for bit:
/// `sq_level(c - o 2^22) = ((c^2 + 2^21) >> 22) - 2 c o + 2^22 o^2`
/// exactly (the terms after the first are multiples of `2^22`), and
/// `prod_acc(2^22, c - o 2^22) = 2^8 (c - o 2^22)`.
///
/// Ranges: at most `MAX_SIDE^2 < 2^15` pixels of `o <= 255`, so `n < 2^15`,
/// `so < 2^23`, `soo < 2^31`; with `|c| <= 2^30` (checked when built, else
/// the per-pixel sums are used) every product below stays under `2^55`,
/// and every partial sum of the per-pixel form stays far from saturation,
/// so the totals are the same whatever the order.
#[derive(Debug, Clone, Copy, Default)]
struct LevelSums {
    n: i64,
    so: i64,
    soo: i64,
}

#[derive(Debug, Clone, Copy)]
struct Levels {
    /// The curve at coverage 0 and 1, raw [`Level`].
    c: (i64, i64),
    black: LevelSums,
    white: LevelSums,
    /// Both levels within `2^30`: the sums may be used.
    ok: bool,
}

/// Largest model level (raw [`Level`]) the level sums take.
const LEVEL_SUM_MAX: i64 = 1 << 30;

impl Levels {
    fn new(c0: i64, c1: i64, ok: bool) -> Self {
        Levels {
            c: (c0, c1),
            black: LevelSums::default(),
            white: LevelSums::default(),
            ok: ok && c0.abs() <= LEVEL_SUM_MAX && c1.abs() <= LEVEL_SUM_MAX,
        }
    }

    /// Count sample `o` (at most 255) at the white or the black level.
    fn add(&mut self, white: bool, o: i64) {
        let l = if white {
            &mut self.white
        } else {
            &mut self.black
        };
        // Ranges in the type's docs: none of the sums can wrap.
        l.n = l.n.wrapping_add(1);
        l.so = l.so.wrapping_add(o);
        l.soo = l.soo.wrapping_add(o.wrapping_mul(o));
    }

    /// `sum(sq_level(c - o 2^22))` over the pixels of one level.
    fn ss_of(c: i64, l: &LevelSums) -> i64 {
        // |c| <= 2^30: c^2 <= 2^60; each product below 2^55 (type docs).
        l.n.wrapping_mul(c.wrapping_mul(c).wrapping_add(1 << 21) >> 22)
            .wrapping_sub(c.wrapping_mul(2).wrapping_mul(l.so))
            .wrapping_add(l.soo.wrapping_mul(1 << 22))
    }

    /// `sum(sq_level(r))` over every counted pixel.
    fn ss(&self) -> i64 {
        Self::ss_of(self.c.0, &self.black).wrapping_add(Self::ss_of(self.c.1, &self.white))
    }

    /// Add the counted pixels to `nrm` as the per-pixel saturated rows would.
    fn fold_into(&self, nrm: &mut Normal) {
        for (c, l, p, white) in [
            (self.c.0, &self.black, N_POSE + 1, false),
            (self.c.1, &self.white, N_POSE + 3, true),
        ] {
            if l.n == 0 {
                continue;
            }
            if let Some(x) = nrm.a.get_mut(p).and_then(|row| row.get_mut(p)) {
                *x = x.saturating_add(l.n.wrapping_mul(prod_acc(1 << 22, 1 << 22)));
            }
            if let Some(gp) = nrm.g.get_mut(p) {
                // 2^8 (n c - 2^22 so): below 2^54.
                let r = l.n.wrapping_mul(c).wrapping_sub(l.so.wrapping_mul(1 << 22));
                *gp = gp.saturating_add(r.wrapping_mul(1 << 8));
            }
            nrm.ss = nrm.ss.saturating_add(Self::ss_of(c, l));
            let n = u32::try_from(l.n).unwrap_or(u32::MAX);
            nrm.n = nrm.n.saturating_add(n);
            if white {
                nrm.n_white = nrm.n_white.saturating_add(n);
            } else {
                nrm.n_black = nrm.n_black.saturating_add(n);
            }
            nrm.sum_o = nrm.sum_o.saturating_add(l.so);
            nrm.sum_oo = nrm.sum_oo.saturating_add(l.soo);
        }
    }
}

/// `$a[p][q] += prod_acc_small($e[p], $e[q])`, wrapping, for each listed
/// upper-triangle cell `p: q q ...;` (constant indices: no bounds to check,
/// no loop to run). The unrolled row update of the wrapping sums.
macro_rules! wrap_upper {
    ($a:expr, $e:expr; $($p:literal: $($q:literal)*;)*) => {
        $($(
            $a[$p][$q] = $a[$p][$q].wrapping_add($crate::refine::prod_acc_small($e[$p], $e[$q]));
        )*)*
    };
}
pub(crate) use wrap_upper;

/// Pixels a pass may sum into [`WrapSums`]: each [`prod_acc_small`]
/// product of entries below `2^31` is below `2^48`, so `2^15` of them
/// cannot wrap an `i64` (below `2^63`). A box of side 181 or less (`half <=
/// 90`) stays within: the blur stage's up to `s_max = 68` px, the junction
/// stage's up to `s_max = 162` px.
pub(crate) const WRAP_PIXELS: i64 = 1 << 15;

/// A stage's rows whose entries and residual all lie below `2^31` in
/// magnitude, summed apart with wrapping operations (at most
/// [`WRAP_PIXELS`] of them, which cannot wrap): folded into the saturating
/// sums once at the end of the pass ([`fold_sums`]), they give the
/// per-pixel saturating sums whenever those never saturate, with none of
/// their per-product checks. The blur stage's and the junction stage's
/// (the refinement's own, [`SmallSums`], has its box's bound).
#[derive(Debug, Clone, Copy)]
pub(crate) struct WrapSums<const K: usize> {
    pub(crate) a: [[i64; K]; K],
    pub(crate) g: [i64; K],
}

impl<const K: usize> WrapSums<K> {
    /// No row summed yet.
    pub(crate) const ZERO: Self = WrapSums {
        a: [[0; K]; K],
        g: [0; K],
    };

    /// Add the gradient terms of row `e` with residual `r` (all below
    /// `2^31` in magnitude).
    ///
    /// # Work bound
    /// `K` products.
    #[inline(always)]
    pub(crate) fn add_gradient(&mut self, e: &[i64; K], r: i64) {
        for (gp, ep) in self.g.iter_mut().zip(e) {
            *gp = gp.wrapping_add(prod_acc_small(*ep, r));
        }
    }

    /// Add row `e` with residual `r` (all below `2^31` in magnitude), the
    /// upper triangle by loops (a stage with many parameters unrolls it
    /// with [`wrap_upper`] instead).
    ///
    /// # Work bound
    /// `K (K + 3) / 2` products.
    #[inline(always)]
    pub(crate) fn add(&mut self, e: &[i64; K], r: i64) {
        self.add_gradient(e, r);
        for (p, (ep, ap)) in e.iter().zip(self.a.iter_mut()).enumerate() {
            for (x, eq) in ap.iter_mut().zip(e).skip(p) {
                *x = x.wrapping_add(prod_acc_small(*ep, *eq));
            }
        }
    }

    /// Add these sums into the saturating `(to_a, to_g)` ([`fold_sums`]).
    ///
    /// # Work bound
    /// As [`fold_sums`].
    pub(crate) fn fold(&self, to_a: &mut [[i64; K]; K], to_g: &mut [i64; K]) {
        fold_sums(&self.a, &self.g, to_a, to_g);
    }
}

/// The Jacobian rows whose entries and residual all lie below `2^31` in
/// magnitude, summed apart with wrapping operations: each `prod_acc` term
/// is below `2^48` and at most `MAX_SIDE^2 < 2^14.65` pixels add one, so no
/// sum can wrap (below `2^62.7`); added to the saturating sums once at the
/// end, they give the per-pixel saturating sums whenever those never
/// saturate (always inside the box constraints).
#[derive(Debug, Clone, Copy)]
struct SmallSums {
    a: Mat9,
    g: Vec9,
}

impl SmallSums {
    const fn new() -> Self {
        SmallSums {
            a: [[0; N]; N],
            g: [0; N],
        }
    }

    /// Add row `row` with residual `r` (all below `2^31` in magnitude).
    fn add(&mut self, row: &[i64; N], r: i64) {
        for (gp, rp) in self.g.iter_mut().zip(row) {
            *gp = gp.wrapping_add(prod_acc_small(*rp, r));
        }
        // The upper triangle, written out cell by cell.
        wrap_upper! { self.a, row;
            0: 0 1 2 3 4 5 6 7 8;
            1: 1 2 3 4 5 6 7 8;
            2: 2 3 4 5 6 7 8;
            3: 3 4 5 6 7 8;
            4: 4 5 6 7 8;
            5: 5 6 7 8;
            6: 6 7 8;
            7: 7 8;
            8: 8;
        }
    }

    /// Add these sums into `nrm`'s (upper triangle and gradient).
    fn fold_into(&self, nrm: &mut Normal) {
        fold_sums(&self.a, &self.g, &mut nrm.a, &mut nrm.g);
    }
}

/// Add separately summed normal equations `(a, g)` (upper triangle and
/// gradient: a stage's wrapping sums of its small rows) into the
/// saturating `(to_a, to_g)`. Shared by the refinement, the blur stage and
/// the junction stage.
///
/// # Work bound
/// `K (K + 3) / 2` saturating additions.
pub(crate) fn fold_sums<const K: usize>(
    a: &[[i64; K]; K],
    g: &[i64; K],
    to_a: &mut [[i64; K]; K],
    to_g: &mut [i64; K],
) {
    for (p, (ap, gp)) in a.iter().zip(g).enumerate() {
        if let Some(t) = to_g.get_mut(p) {
            *t = t.saturating_add(*gp);
        }
        if let Some(row) = to_a.get_mut(p) {
            for (x, y) in row.iter_mut().zip(ap).skip(p) {
                *x = x.saturating_add(*y);
            }
        }
    }
}

/// One fit pixel's contribution to the Jacobian pass: white share `m0`
/// (raw [`Cover`]), its pose derivatives `dm`, sample `o`.
fn accumulate(
    nrm: &mut Normal,
    small: &mut SmallSums,
    curve: &Curve,
    m0: i64,
    dm: [i64; N_POSE],
    o: i64,
) {
    // All zero (an OR of the entries: no call to a byte comparison).
    let zero = |v: &[i64; N_POSE]| v.iter().fold(0, |acc, x| acc | x) == 0;
    if zero(&dm) {
        if let Some((c0, k)) = curve.saturated(m0) {
            // A pixel clear of every edge where the curve saturates: its
            // row is one grey level at yb or yw, so it adds
            // prod_acc(2^22, 2^22) = 2^30 to that diagonal cell and
            // prod_acc(2^22, r) = r 2^8 to the gradient, the same bits
            // as the general accumulation below.
            let r = c0.saturating_sub(o << 22);
            let p = N_POSE.saturating_add(k);
            if let Some(x) = nrm.a.get_mut(p).and_then(|row| row.get_mut(p)) {
                *x = x.saturating_add(prod_acc(1 << 22, 1 << 22));
            }
            if let Some(gp) = nrm.g.get_mut(p) {
                *gp = gp.saturating_add(prod_acc(1 << 22, r));
            }
            nrm.tally(m0, o, r);
            return;
        }
    }
    let (c0, gc) = curve.value_and_gradient(m0);
    let r = c0.saturating_sub(o << 22);
    // The contrast curve's secant over the coverage change of one unit
    // of the parameter: C(m + dm/2) - C(m - dm/2). It equals C'(m) dm on
    // the linear part and smooths the kinks where the curve saturates.
    let sec = curve.secants(m0, &dm);
    if zero(&sec) && r.unsigned_abs() < 1 << 31 {
        if let Some((_, k)) = curve.saturated(m0) {
            // Where the curve saturates and no secant reaches its linear
            // part, the row is one grey level at yb or yw (`gc`) and zero
            // elsewhere: of the products `small.add` forms, only that
            // cell's square (2^30) and its product with the residual are
            // not (0 + 2^13) >> 14 = 0, so these two sums are the same bits.
            let level = 1i64 << 22;
            let sq = prod_acc_small(level, level);
            let gr = prod_acc_small(level, r);
            if k == 1 {
                small.a[N_POSE + 1][N_POSE + 1] = small.a[N_POSE + 1][N_POSE + 1].wrapping_add(sq);
                small.g[N_POSE + 1] = small.g[N_POSE + 1].wrapping_add(gr);
            } else {
                small.a[N_POSE + 3][N_POSE + 3] = small.a[N_POSE + 3][N_POSE + 3].wrapping_add(sq);
                small.g[N_POSE + 3] = small.g[N_POSE + 3].wrapping_add(gr);
            }
            nrm.tally(m0, o, r);
            return;
        }
    }
    let mut row = [0i64; N];
    for (cell, g) in row.iter_mut().zip(sec.iter().chain(gc.iter())) {
        *cell = *g;
    }
    // With every entry and the residual below 2^31 in magnitude (always,
    // for a contrast within the box constraints: levels below 2^30, curve
    // derivatives below 2^27), each product is below 2^62 and `prod_acc`'s
    // saturating operations never act: the products go, wrapping, into the
    // separate sums of `small` (see [`SmallSums`]); a zero entry adds
    // (0 + 2^13) >> 14 = 0, so none is skipped.
    let within = |x: &i64| x.unsigned_abs() < 1 << 31;
    if row.iter().all(within) && within(&r) {
        small.add(&row, r);
    } else {
        for (p, rp) in row.iter().enumerate() {
            if *rp == 0 {
                continue;
            }
            if let Some(gp) = nrm.g.get_mut(p) {
                *gp = gp.saturating_add(prod_acc(*rp, r));
            }
            if let Some(ap) = nrm.a.get_mut(p) {
                for (q, rq) in row.iter().enumerate().skip(p) {
                    if let Some(x) = ap.get_mut(q) {
                        *x = x.saturating_add(prod_acc(*rp, *rq));
                    }
                }
            }
        }
    }
    nrm.tally(m0, o, r);
}

/// A Jacobian pass pixel's sample, counting it in `nrm.total` where it is a
/// fit pixel (`inside`); `None` where it is neither a fit pixel nor in the
/// old set, or has no sample.
///
/// # Work bound
/// Constant.
#[inline(always)]
fn fit_sample<W: Window>(
    nrm: &mut Normal,
    inside: bool,
    in_old: bool,
    samples: &RowReader<'_, W>,
    i: i32,
) -> Option<i64> {
    if !inside && !in_old {
        return None;
    }
    if inside {
        nrm.total = nrm.total.saturating_add(1);
    }
    samples.get(i).map(i64::from)
}

/// The Jacobian pass at `v`: the fit set (written to `set`), the normal
/// equations, the cost and the pixel statistics (with `REGIONS`, the ring
/// test's region sums too); with `old`, in the same pixel loop, the cost
/// at `v` over the pixels of `old` (what [`cost_pass`] gives, bit for bit;
/// else 0).
///
/// Row by row, the pixel centres step exactly ([`MarkerFrame::row_centres`])
/// and the fast paths classify them ([`MarkerFrame::fast_class`]); a fit
/// pixel clear of every edge goes into [`Levels`], every other pixel takes
/// [`MarkerFrame::white_grad_raw`]: the same sums, bit for bit, as that
/// function on every pixel.
///
/// # Work bound
/// [`JACOBIAN_EVALS`] model evaluations (the cost over `old` reuses them).
fn jacobian_pass<W: Window, const REGIONS: bool>(
    win: &W,
    v: &Vec9,
    bx: &PixelBox,
    set: &mut PixelSet,
    old: Option<&PixelSet>,
    work: &mut WorkCount,
) -> (Normal, i64) {
    work.add(JACOBIAN_EVALS, bx.pixels());
    let mut nrm = Normal::new();
    let base = MarkerFrame::new(&pose_of(v));
    let curve = Curve::new(&params_of(v).contrast);
    *set = PixelSet::new();
    let (Ok(base), Ok(curve)) = (base, curve) else {
        // Unreachable inside the bounds of a valid configuration: no fit set
        // (and the cost of an invalid model, as `cost_pass`).
        return (nrm, i64::MAX);
    };
    set.span = bx.mask_span(&pose_of(v));
    // The level sums stand for the saturated rows of `accumulate`: both
    // coverage 0 and 1 must saturate the curve (at yb and yw).
    let (s0, s1) = (curve.saturated(0), curve.saturated(ONE_Q30));
    let mut lv = match (s0, s1) {
        (Some((c0, 1)), Some((c1, 3))) => Levels::new(c0, c1, true),
        _ => Levels::new(0, 0, false),
    };
    // The cost over `old`, as `cost_pass` sums it.
    let mut lv_old = Levels::new(curve.apply_raw(0), curve.apply_raw(ONE_Q30), true);
    let mut ss_old: i64 = 0;
    let mut small = SmallSums::new();
    let span = set.span;
    // The scan covers both spans (no pixel outside `span` is a fit pixel at
    // `v`, none outside `old.span` is in `old`).
    scan(win, &base, bx, span.with(old), |px, samples| {
        let (i, j) = (px.i, px.j);
        let class = px.q.map_or(Fast::Edge, |q| base.fast_class(q, i, j));
        let in_old = old.is_some_and(|o| o.has(px.k));
        let in_span = span.holds(px.r, px.c);
        if let Fast::Clear { white, inside } = class {
            // A pixel clear of every edge (most of them): the general arm
            // below, step for step, without its zero derivatives.
            let inside = inside && in_span;
            let Some(o) = fit_sample(&mut nrm, inside, in_old, samples, i) else {
                return;
            };
            let m0 = if white { ONE_Q30 } else { 0 };
            if in_old {
                if lv_old.ok {
                    lv_old.add(white, o);
                } else {
                    let r = curve.apply_raw(m0).saturating_sub(o << 22);
                    ss_old = ss_old.saturating_add(sq_level(r));
                }
            }
            if !inside {
                return;
            }
            set.put(px.k, true);
            if REGIONS {
                let ring = px.q.is_some_and(|q| base.clear_outside_sectors(q));
                nrm.regions.add(ring, white, o);
            }
            if lv.ok {
                lv.add(white, o);
            } else {
                accumulate(&mut nrm, &mut small, &curve, m0, [0; N_POSE], o);
            }
            return;
        }
        // The other pixels: outside the mask, or on an edge.
        let (m0, inside, dm) = match class {
            Fast::Far | Fast::Clear { .. } if !in_old => return,
            Fast::Far | Fast::Clear { .. } => (ONE_Q30, false, [0; N_POSE]),
            Fast::Edge if in_span || in_old => px.q.map_or_else(
                || base.white_grad_raw(i, j),
                |q| base.white_grad_at(q, i, j),
            ),
            Fast::Edge => return,
        };
        let inside = inside && in_span;
        let Some(o) = fit_sample(&mut nrm, inside, in_old, samples, i) else {
            return;
        };
        if in_old {
            let r = curve.apply_raw(m0).saturating_sub(o << 22);
            ss_old = ss_old.saturating_add(sq_level(r));
        }
        if !inside {
            return;
        }
        set.put(px.k, true);
        accumulate(&mut nrm, &mut small, &curve, m0, dm, o);
    });
    lv.fold_into(&mut nrm);
    small.fold_into(&mut nrm);
    // Mirror the upper triangle.
    for p in 0..N {
        for q in 0..p {
            let v = nrm.a.get(q).and_then(|r| r.get(p)).copied().unwrap_or(0);
            if let Some(x) = nrm.a.get_mut(p).and_then(|r| r.get_mut(q)) {
                *x = v;
            }
        }
    }
    let cost = if old.is_some() {
        ss_old.saturating_add(lv_old.ss())
    } else {
        0
    };
    (nrm, cost)
}

/// Sum of squared residuals at `v` over the pixels of `set`, raw
/// [`crate::format::SumSq`]; `i64::MAX` if `v` is not a valid model.
///
/// Row by row as [`jacobian_pass`]: a fit pixel clear of every edge goes
/// into [`Levels`] (the curve at coverage 0 or 1), every other pixel takes
/// [`MarkerFrame::white_raw`]; the same sum, bit for bit.
///
/// # Work bound
/// One model evaluation.
fn cost_pass<W: Window>(
    win: &W,
    v: &Vec9,
    bx: &PixelBox,
    set: &PixelSet,
    work: &mut WorkCount,
) -> i64 {
    work.add(1, bx.pixels());
    let (Ok(f), Ok(curve)) = (
        MarkerFrame::new(&pose_of(v)),
        Curve::new(&params_of(v).contrast),
    ) else {
        return i64::MAX;
    };
    let mut lv = Levels::new(curve.apply_raw(0), curve.apply_raw(ONE_Q30), true);
    let mut ss: i64 = 0;
    scan(win, &f, bx, set.span, |px, samples| {
        if !set.has(px.k) {
            return;
        }
        let Some(o) = samples.get(px.i) else { return };
        let o = i64::from(o);
        let m = match px.q.map(|q| f.fast_share(q)) {
            Some(Fast::Far) => ONE_Q30,
            Some(Fast::Clear { white, .. }) if lv.ok => {
                lv.add(white, o);
                return;
            }
            Some(Fast::Clear { white, .. }) => {
                if white {
                    ONE_Q30
                } else {
                    0
                }
            }
            _ => px.q.map_or_else(
                || f.white_raw(px.i, px.j),
                |q| f.white_raw_at(q, px.i, px.j),
            ),
        };
        let r = curve.apply_raw(m).saturating_sub(o << 22);
        ss = ss.saturating_add(sq_level(r));
    });
    ss.saturating_add(lv.ss())
}

/// The fit set at `v` (written to `set`) and the cost on it; with `old`,
/// in the same pixel loop, the cost at `v` over the pixels of `old` (what
/// [`cost_pass`] gives, bit for bit; else 0). Both `i64::MAX` when `v` is
/// not a valid model.
///
/// # Work bound
/// One model evaluation.
fn set_pass<W: Window>(
    win: &W,
    v: &Vec9,
    bx: &PixelBox,
    set: &mut PixelSet,
    old: Option<&PixelSet>,
    work: &mut WorkCount,
) -> (i64, i64) {
    work.add(1, bx.pixels());
    *set = PixelSet::new();
    let (Ok(f), Ok(curve)) = (
        MarkerFrame::new(&pose_of(v)),
        Curve::new(&params_of(v).contrast),
    ) else {
        return (i64::MAX, i64::MAX);
    };
    set.span = bx.mask_span(&pose_of(v));
    let (c0, c1) = (curve.apply_raw(0), curve.apply_raw(ONE_Q30));
    let (mut lv, mut lv_old) = (Levels::new(c0, c1, true), Levels::new(c0, c1, true));
    let (mut ss, mut ss_old) = (0i64, 0i64);
    let span = set.span;
    scan(win, &f, bx, span.with(old), |px, samples| {
        let (i, j) = (px.i, px.j);
        let in_old = old.is_some_and(|o| o.has(px.k));
        let in_span = span.holds(px.r, px.c);
        if !in_old && !in_span {
            return;
        }
        let class = px.q.map_or(Fast::Edge, |q| f.fast_class(q, i, j));
        let (m, inside) = match class {
            Fast::Far => (ONE_Q30, false),
            Fast::Clear { white, inside } => (if white { ONE_Q30 } else { 0 }, inside),
            Fast::Edge => {
                px.q.map_or_else(|| f.white_inside_raw(i, j), |q| f.white_inside_at(q, i, j))
            }
        };
        let inside = inside && in_span;
        if !inside && !in_old {
            return;
        }
        let Some(o) = samples.get(i) else { return };
        let o = i64::from(o);
        if inside {
            set.put(px.k, true);
        }
        match class {
            Fast::Clear { white, .. } if lv.ok => {
                if inside {
                    lv.add(white, o);
                }
                if in_old {
                    lv_old.add(white, o);
                }
            }
            _ => {
                let q = sq_level(curve.apply_raw(m).saturating_sub(o << 22));
                if inside {
                    ss = ss.saturating_add(q);
                }
                if in_old {
                    ss_old = ss_old.saturating_add(q);
                }
            }
        }
    });
    let cost_old = if old.is_some() {
        ss_old.saturating_add(lv_old.ss())
    } else {
        0
    };
    (ss.saturating_add(lv.ss()), cost_old)
}

// ---------------------------------------------------------------------------
// The scaled normal equations and their LDL^T solve.
// ---------------------------------------------------------------------------

/// `M = D^-1 A D^-1` and `b = -D^-1 g` in raw [`crate::format::NormMat`], and
/// `D = sqrt(diag A)` with 30 fraction bits (0 for a parameter the pixels do
/// not see: its row and column are zero and its diagonal one), for `K`
/// parameters (the refinement's 9, the junction's 4).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Scaled<const K: usize = N> {
    m: [[i64; K]; K],
    b: [i64; K],
    d: [i64; K],
}

fn get2<const K: usize>(m: &[[i64; K]; K], p: usize, q: usize) -> i64 {
    m.get(p).and_then(|r| r.get(q)).copied().unwrap_or(0)
}

fn set2<const K: usize>(m: &mut [[i64; K]; K], p: usize, q: usize, v: i64) {
    if let Some(x) = m.get_mut(p).and_then(|r| r.get_mut(q)) {
        *x = v;
    }
}

fn scale_normal(nrm: &Normal) -> Scaled {
    scale_system(&nrm.a, &nrm.g)
}

/// [`Scaled`] of the normal equations `a` (`J^T J`, symmetric) and `g`
/// (`J^T r`), raw [`crate::format::NormAcc`].
///
/// # Work bound
/// `K` square roots and `K^2` divisions.
pub(crate) fn scale_system<const K: usize>(a: &[[i64; K]; K], g: &[i64; K]) -> Scaled<K> {
    let mut d = [0i64; K];
    for (k, dk) in d.iter_mut().enumerate() {
        let akk = get2(a, k, k);
        if akk > 0 {
            *dk = sat64(isqrt_u128((akk as u128) << 30) as i128);
        }
    }
    let mut m = [[0i64; K]; K];
    let mut b = [0i64; K];
    for p in 0..K {
        let dp = d.get(p).copied().unwrap_or(0);
        for q in 0..K {
            let dq = d.get(q).copied().unwrap_or(0);
            let v = if dp == 0 || dq == 0 {
                if p == q {
                    NORM_ONE
                } else {
                    0
                }
            } else if p == q {
                NORM_ONE
            } else {
                sat64(div_round(
                    i128::from(get2(a, p, q)).saturating_mul(1 << 70),
                    i128::from(dp).saturating_mul(i128::from(dq)),
                ))
            };
            set2(&mut m, p, q, v);
        }
        if let Some(bp) = b.get_mut(p) {
            *bp = if dp == 0 {
                0
            } else {
                sat64(div_round(
                    i128::from(g.get(p).copied().unwrap_or(0)).saturating_neg() << 40,
                    i128::from(dp),
                ))
            };
        }
    }
    Scaled { m, b, d }
}

/// LDL^T factors of `M + lambda I`: unit lower `l`, diagonal `dg`.
#[derive(Debug, Clone, Copy)]
struct Ldl<const K: usize> {
    l: [[i64; K]; K],
    dg: [i64; K],
}

/// `(a b) >> 40` in `i128`.
fn q40(a: i64, b: i64) -> i128 {
    i128::from(a).saturating_mul(i128::from(b)) >> 40
}

/// Factor `M + lambda I`; `None` when a pivot falls below [`PIVOT_MIN`]
/// (found after the whole factorisation).
///
/// # Work bound
/// `K^3 / 6` multiply-adds and `K^2 / 2` divisions, loops of constant bound
/// `K`, whatever the matrix.
fn ldl_factor<const K: usize>(m: &[[i64; K]; K], lambda: i64) -> Option<Ldl<K>> {
    let mut l = [[0i64; K]; K];
    let mut dg = [0i64; K];
    let mut failed = false;
    for j in 0..K {
        let mut s = i128::from(get2(m, j, j)).saturating_add(i128::from(lambda));
        for k in 0..K {
            if k < j {
                let ljk = get2(&l, j, k);
                s = s.saturating_sub(q40(sat64(q40(ljk, ljk)), dg.get(k).copied().unwrap_or(0)));
            }
        }
        let mut dj = sat64(s);
        if dj < PIVOT_MIN {
            // Not positive definite enough: finish with a stand-in pivot (the
            // work stays the same) and report the failure at the end.
            failed = true;
            dj = PIVOT_MIN;
        }
        if let Some(x) = dg.get_mut(j) {
            *x = dj;
        }
        set2(&mut l, j, j, NORM_ONE);
        for i in 0..K {
            if i <= j {
                continue;
            }
            let mut s = i128::from(get2(m, i, j));
            for k in 0..K {
                if k < j {
                    let t = sat64(q40(get2(&l, i, k), get2(&l, j, k)));
                    s = s.saturating_sub(q40(t, dg.get(k).copied().unwrap_or(0)));
                }
            }
            set2(
                &mut l,
                i,
                j,
                sat64(div_round(s.saturating_mul(1 << 40), i128::from(dj))),
            );
        }
    }
    (!failed).then_some(Ldl { l, dg })
}

/// Solve `L D L^T x = rhs`.
///
/// # Work bound
/// `K^2` multiply-adds and `K` divisions.
fn ldl_solve<const K: usize>(f: &Ldl<K>, rhs: &[i64; K]) -> [i64; K] {
    let mut z = *rhs;
    for i in 0..K {
        let mut s = i128::from(z.get(i).copied().unwrap_or(0));
        for k in 0..K {
            if k < i {
                s = s.saturating_sub(q40(get2(&f.l, i, k), z.get(k).copied().unwrap_or(0)));
            }
        }
        if let Some(x) = z.get_mut(i) {
            *x = sat64(s);
        }
    }
    for (zi, di) in z.iter_mut().zip(&f.dg) {
        *zi = sat64(div_round(i128::from(*zi) << 40, i128::from(*di)));
    }
    for i in (0..K).rev() {
        let mut s = i128::from(z.get(i).copied().unwrap_or(0));
        for k in 0..K {
            if k > i {
                s = s.saturating_sub(q40(get2(&f.l, k, i), z.get(k).copied().unwrap_or(0)));
            }
        }
        if let Some(x) = z.get_mut(i) {
            *x = sat64(s);
        }
    }
    z
}

/// The damped Gauss–Newton step in raw LSB, capped by [`STEP_CAP`].
fn gn_step(sc: &Scaled, lambda: i64) -> Option<Vec9> {
    system_step(sc, lambda, &UNIT_SHIFT, &STEP_CAP)
}

/// The damped Gauss–Newton step of a scaled system in raw LSB: parameter
/// `k`'s Jacobian unit is `2^unit[k]` LSB, its step capped at `cap[k]`.
///
/// # Work bound
/// One factorisation and one solve.
pub(crate) fn system_step<const K: usize>(
    sc: &Scaled<K>,
    lambda: i64,
    unit: &[u32; K],
    cap: &[i64; K],
) -> Option<[i64; K]> {
    let f = ldl_factor(&sc.m, lambda)?;
    let y = ldl_solve(&f, &sc.b);
    let mut step = [0i64; K];
    for (k, s) in step.iter_mut().enumerate() {
        let d = sc.d.get(k).copied().unwrap_or(0);
        if d == 0 {
            continue;
        }
        // delta = y / d units; a unit is 2^UNIT_SHIFT LSB: y 2^(U - 10) / d.
        let u = unit.get(k).copied().unwrap_or(0);
        let cap = cap.get(k).copied().unwrap_or(0);
        *s = sat64(div_round(
            i128::from(y.get(k).copied().unwrap_or(0)) << u,
            i128::from(d) << 10,
        ))
        .clamp(cap.saturating_neg(), cap);
    }
    Some(step)
}

/// `b^T M^-1 b` of a scaled system, factored with the covariance's ridge
/// (`2^-20`): `2^50 g^T A^-1 g` in the raw units of the unscaled sums,
/// the decrease of the sum of squares a full Gauss–Newton step predicts
/// (with `a`, `g` sums of [`prod_acc`] products of raw [`Level`]
/// residuals, `g^T A^-1 g` is that decrease in raw
/// [`crate::format::SumSq`] times `2^8`: shift the result right by 58).
/// A parameter no pixel sees adds nothing; `None` when the factor fails.
///
/// # Work bound
/// One factorisation and one solve.
pub(crate) fn system_explained<const K: usize>(sc: &Scaled<K>) -> Option<i128> {
    let f = ldl_factor(&sc.m, RIDGE)?;
    let y = ldl_solve(&f, &sc.b);
    Some(sc.b.iter().zip(&y).fold(0i128, |acc, (b, y)| {
        acc.saturating_add(i128::from(*b).saturating_mul(i128::from(*y)))
    }))
}

/// The covariance of the parameters in their Jacobian units, 32 fraction
/// bits: `V = s2 * D^-1 (M + ridge)^-1 D^-1`, `s2` the noise variance in raw
/// [`crate::format::SumSq`] (grey levels squared); the rows and columns of
/// a parameter no pixel sees stay zero. `None` when the factor fails or a
/// pose parameter is unseen.
///
/// # Work bound
/// One factorisation and `N` solves.
fn covariance(sc: &Scaled, s2: i64) -> Option<Mat9> {
    system_covariance(sc, s2, N_POSE)
}

/// [`covariance`] of a scaled system whose first `seen` parameters must be
/// seen.
///
/// # Work bound
/// One factorisation and `K` solves.
pub(crate) fn system_covariance<const K: usize>(
    sc: &Scaled<K>,
    s2: i64,
    seen: usize,
) -> Option<[[i64; K]; K]> {
    let f = ldl_factor(&sc.m, RIDGE)?;
    let mut v = [[0i64; K]; K];
    for q in 0..K {
        let dq = sc.d.get(q).copied().unwrap_or(0);
        let mut e = [0i64; K];
        if let Some(x) = e.get_mut(q) {
            *x = NORM_ONE;
        }
        let col = ldl_solve(&f, &e);
        for (p, minv) in col.iter().enumerate() {
            let dp = sc.d.get(p).copied().unwrap_or(0);
            if dp == 0 || dq == 0 {
                // An unseen parameter: no information, no covariance.
                continue;
            }
            // Minv (40 bits) s2 (22) / (dp dq) (60) = 2 bits; 32 wanted.
            let t = div_round(
                i128::from(*minv).saturating_mul(i128::from(s2)),
                i128::from(dp),
            );
            let t = div_round(t.saturating_mul(1i128 << 30), i128::from(dq));
            set2(&mut v, p, q, sat64(t));
        }
    }
    // The pose must be seen.
    sc.d.iter().take(seen).all(|d| *d != 0).then_some(v)
}

/// Standard errors in raw LSB from a covariance of [`covariance`], clamped to
/// `[1, STD_CAP]`.
fn std_raw(v: &Mat9) -> Vec9 {
    let mut s = [1i64; N];
    for (k, sk) in s.iter_mut().enumerate() {
        let var = get2(v, k, k).max(0) as u128;
        // sqrt (16 fraction bits, Jacobian units) times 2^U, >> 16.
        let u = UNIT_SHIFT.get(k).copied().unwrap_or(0);
        let r = sat64(shr_round((isqrt_u128(var) as i128) << u, 16));
        *sk = r.clamp(1, STD_CAP.get(k).copied().unwrap_or(1));
    }
    s
}

// ---------------------------------------------------------------------------
// Noise estimate for the reported std.
// ---------------------------------------------------------------------------

/// `g(a) = E[(Z - a)^2; Z > a] = (1 + a^2) Q(a) - a phi(a)` for `Z ~ N(0, 1)`,
/// `a = k / 32`, `k = 0..=256`, 30 fraction bits (mpmath, rounded): the mean
/// squared residual, in `sigma^2`, of a pixel whose expected value lies
/// `a sigma` beyond a clip point of the contrast curve (pure black: `a = xb /
/// sigma`; pure white: `a = (1 - xw) / sigma`). Linear interpolation errs
/// by at most `(1/32)^2 / 8 * max g'' = 1.2e-4` (`g'' = 2 Q <= 1`).
const CLIP_G: [i64; 257] = [
    536_870_912,
    510_618_279,
    485_388_084,
    461_154_213,
    437_890_604,
    415_571_270,
    394_170_328,
    373_662_018,
    354_020_732,
    335_221_037,
    317_237_696,
    300_045_694,
    283_620_259,
    267_936_884,
    252_971_346,
    238_699_729,
    225_098_441,
    212_144_234,
    199_814_218,
    188_085_882,
    176_937_106,
    166_346_177,
    156_291_802,
    146_753_120,
    137_709_712,
    129_141_616,
    121_029_328,
    113_353_816,
    106_096_526,
    99_239_387,
    92_764_812,
    86_655_709,
    80_895_476,
    75_468_010,
    70_357_698,
    65_549_427,
    61_028_574,
    56_781_010,
    52_793_091,
    49_051_659,
    45_544_035,
    42_258_014,
    39_181_858,
    36_304_289,
    33_614_482,
    31_102_059,
    28_757_077,
    26_570_020,
    24_531_791,
    22_633_699,
    20_867_454,
    19_225_151,
    17_699_262,
    16_282_625,
    14_968_432,
    13_750_219,
    12_621_853,
    11_577_524,
    10_611_728,
    9_719_260,
    8_895_204,
    8_134_915,
    7_434_015,
    6_788_379,
    6_194_123,
    5_647_596,
    5_145_368,
    4_684_219,
    4_261_131,
    3_873_276,
    3_518_008,
    3_192_854,
    2_895_505,
    2_623_804,
    2_375_743,
    2_149_451,
    1_943_187,
    1_755_335,
    1_584_392,
    1_428_965,
    1_287_763,
    1_159_591,
    1_043_344,
    938_000,
    842_617,
    756_326,
    678_326,
    607_879,
    544_307,
    486_990,
    435_354,
    388_876,
    347_077,
    309_517,
    275_797,
    245_548,
    218_437,
    194_159,
    172_437,
    153_019,
    135_674,
    120_196,
    106_395,
    94_100,
    83_157,
    73_425,
    64_777,
    57_100,
    50_290,
    44_256,
    38_912,
    34_185,
    30_007,
    26_317,
    23_061,
    20_191,
    17_663,
    15_438,
    13_482,
    11_764,
    10_256,
    8_934,
    7_775,
    6_761,
    5_874,
    5_099,
    4_422,
    3_832,
    3_318,
    2_870,
    2_481,
    2_142,
    1_849,
    1_594,
    1_373,
    1_181,
    1_016,
    872,
    749,
    642,
    550,
    471,
    403,
    344,
    294,
    251,
    214,
    182,
    155,
    132,
    112,
    95,
    80,
    68,
    58,
    49,
    41,
    35,
    29,
    25,
    21,
    17,
    15,
    12,
    10,
    9,
    7,
    6,
    5,
    4,
    4,
    3,
    2,
    2,
    2,
    1,
    1,
    1,
    1,
    1,
    1,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
];

/// `h(a) = E[Z^2 - a^2; Z > a] = (1 - a^2) Q(a) + a phi(a)`, tabulated as
/// [`CLIP_G`]: the variance, in `sigma^2`, that a clip point `a sigma` away
/// removes from a pixel on the linear part of the curve. Interpolation errs
/// by at most `1.2e-4` (`|h''| < 1`).
const CLIP_H: [i64; 257] = [
    536_870_912,
    536_355_338,
    534_843_453,
    532_387_419,
    529_039_196,
    524_850_438,
    519_872_397,
    514_155_823,
    507_750_871,
    500_707_006,
    493_072_914,
    484_896_415,
    476_224_381,
    467_102_659,
    457_575_992,
    447_687_953,
    437_480_878,
    426_995_807,
    416_272_431,
    405_349_036,
    394_262_468,
    383_048_089,
    371_739_746,
    360_369_743,
    348_968_821,
    337_566_143,
    326_189_282,
    314_864_217,
    303_615_335,
    292_465_436,
    281_435_742,
    270_545_918,
    259_814_087,
    249_256_857,
    238_889_351,
    228_725_238,
    218_776_771,
    209_054_825,
    199_568_940,
    190_327_371,
    181_337_126,
    172_604_026,
    164_132_752,
    155_926_897,
    147_989_024,
    140_320_717,
    132_922_642,
    125_794_600,
    118_935_581,
    112_343_827,
    106_016_881,
    99_951_645,
    94_144_434,
    88_591_029,
    83_286_730,
    78_226_402,
    73_404_531,
    68_815_265,
    64_452_462,
    60_309_733,
    56_380_486,
    52_657_961,
    49_135_271,
    45_805_435,
    42_661_413,
    39_696_135,
    36_902_531,
    34_273_557,
    31_802_220,
    29_481_601,
    27_304_871,
    25_265_317,
    23_356_350,
    21_571_527,
    19_904_556,
    18_349_315,
    16_899_854,
    15_550_410,
    14_295_406,
    13_129_461,
    12_047_392,
    11_044_216,
    10_115_152,
    9_255_621,
    8_461_245,
    7_727_846,
    7_051_445,
    6_428_256,
    5_854_685,
    5_327_325,
    4_842_949,
    4_398_511,
    3_991_135,
    3_618_113,
    3_276_895,
    2_965_088,
    2_680_447,
    2_420_870,
    2_184_388,
    1_969_167,
    1_773_493,
    1_595_770,
    1_434_515,
    1_288_350,
    1_155_995,
    1_036_267,
    928_071,
    830_393,
    742_300,
    662_931,
    591_493,
    527_259,
    469_560,
    417_784,
    371_367,
    329_798,
    292_607,
    259_367,
    229_686,
    203_211,
    179_619,
    158_616,
    139_938,
    123_343,
    108_613,
    95_553,
    83_984,
    73_746,
    64_695,
    56_702,
    49_649,
    43_433,
    37_959,
    33_143,
    28_912,
    25_196,
    21_938,
    19_083,
    16_583,
    14_398,
    12_489,
    10_822,
    9_369,
    8_104,
    7_003,
    6_045,
    5_214,
    4_493,
    3_867,
    3_326,
    2_858,
    2_453,
    2_104,
    1_802,
    1_543,
    1_319,
    1_127,
    962,
    820,
    699,
    595,
    506,
    430,
    365,
    309,
    262,
    222,
    187,
    158,
    134,
    113,
    95,
    80,
    67,
    56,
    47,
    40,
    33,
    28,
    23,
    19,
    16,
    13,
    11,
    9,
    8,
    6,
    5,
    4,
    4,
    3,
    3,
    2,
    2,
    1,
    1,
    1,
    1,
    1,
    1,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
    0,
];

/// A table of [`CLIP_G`]'s layout at `a` (30 fraction bits), interpolated;
/// 0 beyond `a = 8`. The entries lie in `[0, 2^29]` (both tables; checked
/// by the tests), so the result does too.
fn table(t: &[i64; 257], a: i64) -> i64 {
    if a <= 0 {
        return t.first().copied().unwrap_or(0);
    }
    let k = (a >> 25) as usize;
    let f = a & ((1 << 25) - 1);
    let (Some(lo), Some(hi)) = (t.get(k), t.get(k.saturating_add(1))) else {
        return 0;
    };
    // |hi - lo| <= 2^29 and 0 <= f < 2^25: the product and its bias stay
    // below 2^55 (`mul_shr`'s i64 branch, the same bits), and the rounded
    // step, at most |hi - lo|, keeps the sum between lo and hi: no wrap.
    let d = hi.wrapping_sub(*lo);
    lo.wrapping_add(d.wrapping_mul(f).wrapping_add(1 << 24) >> 25)
}

/// Steps of the bisection for the noise `sigma`, over `(0, 2]` in input
/// units: the result is within `2^-23` of the root (`5e-6` of the `sigma`
/// of a 0.02 noise on a contrast of 0.8; the reported `std` has 16
/// fraction bits of a pixel).
const SIGMA_STEPS: usize = 24;

/// The noise variance in grey levels squared (raw [`crate::format::SumSq`])
/// that explains a fit's residuals, as `host::reference::crlb::noise_sigma`:
/// `(slope sigma)^2` with `sigma` the root of `slope^2 sum_i
/// clipped_mse(m_i, sigma) = SS n / (n - 9)`, where a pixel of coverage `m`
/// has `clipped_mse = sigma^2 g((xb - m) / sigma)` below the black point,
/// `sigma^2 g((m - xw) / sigma)` above the white point and `sigma^2 (1 -
/// h((m - xb) / sigma) - h((xw - m) / sigma))` between. Edge pixels are
/// taken at the centres of their [`EDGE_BINS`] coverage bins (`1/512` from
/// their value at most, `0.03 sigma` at `sigma = 0.02`). `None` when the
/// curve is flat or no `sigma <= 2` explains the residuals.
///
/// # Work bound
/// [`SIGMA_STEPS`] steps of `2 (EDGE_BINS + 2)` table reads.
fn noise_var(nrm: &Normal, c: &Contrast) -> Option<i64> {
    let n = i128::from(nrm.n);
    let (xb, xw) = (i64::from(c.xb.to_bits()), i64::from(c.xw.to_bits()));
    let (yb, yw) = (i64::from(c.yb.to_bits()), i64::from(c.yw.to_bits()));
    let w = xw.saturating_sub(xb);
    // An invalid case still runs the whole bisection (on stand-in values).
    let valid = n > N as i128 && w > 0 && yw > yb;
    let dof = n.saturating_sub(N as i128).max(1);
    // Levels per unit of input, 22 fraction bits.
    let slope = sat64(div_round(
        i128::from(yw.saturating_sub(yb)) << 30,
        i128::from(w.max(1)),
    ));
    let want = div_round(i128::from(nrm.ss).saturating_mul(n), dof);
    let half_bin = 1i64 << (29 - EDGE_BIN_BITS);
    // The occupied bins' indices, once, in bin order (256 bytes of stack).
    let mut bins = [0u8; EDGE_BINS];
    let mut occupied = 0usize;
    for (k, cnt) in nrm.hist.iter().enumerate() {
        if *cnt == 0 {
            continue;
        }
        if let (Some(b), Ok(k)) = (bins.get_mut(occupied), u8::try_from(k)) {
            *b = k;
            occupied = occupied.saturating_add(1);
        }
    }
    let bins = bins.get(..occupied).unwrap_or(&[]);
    let total = |sigma: i64| -> i128 {
        // 1 / sigma with 30 fraction bits; a = distance * inv >> 30.
        let inv = sat64(div_round(1i128 << 60, i128::from(sigma)));
        let a = |dist: i64| mul_shr(dist, inv, 30);
        let g = |dist: i64| table(&CLIP_G, a(dist));
        let h = |dist: i64| table(&CLIP_H, a(dist));
        // Ranges (the sum is exact in i64, the same value as a saturating
        // i128 sum): both tables hold values in [0, 2^29], and `table`
        // interpolates between two of them, so each g, h lies in [0, 2^29]
        // and each bin's term e in [0, 2^30]; the counts are below 2^32
        // (n_black, n_white) and 2^16 (bins): the sum stays below 2 2^61 +
        // EDGE_BINS 2^46 < 2^63, and no wrapping operation below can wrap.
        let mut bracket = i64::from(nrm.n_black)
            .wrapping_mul(g(xb))
            .wrapping_add(i64::from(nrm.n_white).wrapping_mul(g(ONE_Q30.saturating_sub(xw))));
        for &k in bins {
            let cnt = i64::from(nrm.hist.get(usize::from(k)).copied().unwrap_or(0));
            let m = (i64::from(k) << (30 - EDGE_BIN_BITS)).saturating_add(half_bin);
            let e = if m <= xb {
                g(xb.saturating_sub(m))
            } else if m >= xw {
                g(m.saturating_sub(xw))
            } else {
                ONE_Q30
                    .wrapping_sub(h(m.saturating_sub(xb)))
                    .wrapping_sub(h(xw.saturating_sub(m)))
            };
            bracket = bracket.wrapping_add(cnt.wrapping_mul(e));
        }
        let so = i128::from(mul_shr(slope, sigma, 30));
        shr_round(
            shr_round(so.saturating_mul(so), 22).saturating_mul(i128::from(bracket)),
            30,
        )
    };
    let (mut lo, mut hi) = (0i64, ONE_Q30 << 1);
    let bracketed = total(hi) > want;
    for _ in 0..SIGMA_STEPS {
        let mid = lo.saturating_add(hi) >> 1;
        if mid == 0 || total(mid) < want {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    let so = mul_shr(slope, hi, 30);
    (valid && bracketed).then_some(mul_shr(so, so, 22))
}

/// `std` of the reported quantities from a covariance of [`covariance`]
/// (or of [`system_covariance`] with the pose first); `None` where a
/// variance is negative.
pub(crate) fn pose_std<const K: usize>(v: &[[i64; K]; K]) -> Option<PoseStd> {
    // sqrt of a 32-bit-fraction variance in units of 2^-9 px: 16 fraction
    // bits of 2^-9 px, i.e. raw Length >> 9.
    let root = |var: i64| -> Option<i64> {
        if var < 0 {
            return None;
        }
        Some(isqrt_u128(var as u128) as i64)
    };
    let px = |var: i64| -> Option<Length> {
        Some(Length::from_bits(bits32(
            shr_round(i128::from(root(var)?), 9) as i64,
        )))
    };
    let var_d = get2(v, idx::SX, idx::SX)
        .saturating_add(get2(v, idx::SY, idx::SY))
        .saturating_add(get2(v, idx::SX, idx::SY).saturating_mul(2));
    // theta unit: 2^17 LSB of FineAngle = 180 / 2^15 degrees.
    let deg = shr_round(
        i128::from(root(get2(v, idx::THETA, idx::THETA))?).saturating_mul(180),
        15,
    );
    Some(PoseStd {
        x: px(get2(v, idx::X, idx::X))?,
        y: px(get2(v, idx::Y, idx::Y))?,
        theta_deg: Degrees::from_bits(bits32(sat64(deg))),
        d: px(var_d)?,
    })
}

// ---------------------------------------------------------------------------
// The refinement.
// ---------------------------------------------------------------------------

/// Refine `start`: `passes` times `gn_iters` Gauss–Newton iterations then
/// `es_gens` generations of the (1+1) evolutionary step, then the final
/// statistics.
///
/// # Errors
/// [`Error::BadConfig`] for a configuration [`RefineConfig::box_half`]
/// refuses (checked before any work; the start is projected onto the box
/// constraints); [`Error::NoFit`] when, after
/// all the work, fewer than `2 * 9` fit pixels remain or none of the mask
/// lies in the frame.
///
/// # Work bound
/// Exactly [`refine_work`]: the iteration counts are fixed, rejected steps
/// cost what accepted ones do.
pub fn refine<W: Window>(win: &W, start: &Params, cfg: &RefineConfig) -> Result<Fit, Error> {
    let half = cfg.box_half()?;
    let s = &start.pose;
    let v0 = to_vec(start);
    let bounds = Bounds::around(&v0, cfg);
    let mut v = v0;
    bounds.project(&mut v);
    Curve::new(&params_of(&v).contrast)?;
    let bx = PixelBox::around(s, half);
    let mut work = WorkCount::default();
    let mut set = PixelSet::new();
    let mut lambda = LAMBDA_START;
    let mut omega = OMEGA_ONE;
    let mut std_est = STD_START;
    let mut seed = cfg.seed
        ^ (i64::from(s.x.to_bits()) as u64).rotate_left(17)
        ^ (i64::from(s.y.to_bits()) as u64);
    // The pixel set of the trial's Jacobian pass (kept apart until the
    // step is accepted).
    let mut set_t = PixelSet::new();
    for pass in 0..cfg.passes {
        // The Jacobian at v; each later one comes with the trial that
        // becomes v (a rejected trial leaves v, and so its Jacobian, as it
        // was): the same normal equations as a fresh pass at v, bit for bit.
        // The evolutionary step's start: v's pixel set (in `set`) and its
        // cost, known after the last Gauss–Newton trial.
        let mut es_start = None;
        let mut nrm = if cfg.gn_iters > 0 {
            jacobian_pass::<W, false>(win, &v, &bx, &mut set, None, &mut work).0
        } else {
            Normal::new()
        };
        for it in 0..cfg.gn_iters {
            let sc = scale_normal(&nrm);
            let last = it.wrapping_add(1) == cfg.gn_iters;
            // The mutation scale of the evolutionary step that follows: the
            // standard errors at the last iteration's point (the earlier
            // iterations' would be overwritten unused).
            if last && nrm.n > N as u32 {
                let s2 = nrm
                    .ss
                    .checked_div(i64::from(nrm.n.saturating_sub(N as u32)))
                    .unwrap_or(0);
                if let Some(cov) = covariance(&sc, s2) {
                    std_est = std_raw(&cov);
                }
            }
            let step = if nrm.n >= MIN_PIXELS {
                gn_step(&sc, lambda)
            } else {
                None
            };
            let mut trial = v;
            if let Some(step) = step {
                for (k, (t, d)) in trial.iter_mut().zip(step).enumerate() {
                    let d = if k < N_POSE {
                        let cap = STEP_CAP.get(k).copied().unwrap_or(0);
                        (d.saturating_mul(omega) >> OMEGA_FRAC).clamp(cap.saturating_neg(), cap)
                    } else {
                        d
                    };
                    *t = t.saturating_add(d);
                }
                bounds.project(&mut trial);
            }
            // The trial's cost on v's pixel set, with the trial's Jacobian;
            // for the last iteration (whose Jacobian nothing would use),
            // with the trial's own pixel set and cost instead, where the
            // evolutionary step starts.
            let (c1, nrm_t, cost_t) = if last {
                let (ct, c) = set_pass(win, &trial, &bx, &mut set_t, Some(&set), &mut work);
                (c, None, ct)
            } else {
                let (nt, c) =
                    jacobian_pass::<W, false>(win, &trial, &bx, &mut set_t, Some(&set), &mut work);
                (c, Some(nt), 0)
            };
            if step.is_some() && c1 < nrm.ss {
                lambda = (lambda.saturating_mul(LAMBDA_DOWN.0) >> LAMBDA_DOWN.1).max(LAMBDA_MIN);
                core::mem::swap(&mut set, &mut set_t);
                if let Some(nt) = nrm_t {
                    omega = secant_omega(&v, &trial, &nrm.g, &nt.g, omega);
                    nrm = nt;
                }
                v = trial;
                es_start = Some(cost_t);
            } else {
                lambda = lambda.saturating_mul(LAMBDA_UP).min(LAMBDA_MAX);
                omega = OMEGA_ONE;
                // v stays: its pixel set is `set` and its cost the one its
                // Jacobian pass summed (the same sum `set_pass` forms; an
                // invalid model costs i64::MAX there).
                es_start = Some(if valid_model(&v) { nrm.ss } else { i64::MAX });
            }
        }
        if cfg.es_gens > 0 {
            seed = seed
                .wrapping_mul(0x9e37_79b9_7f4a_7c15)
                .wrapping_add(u64::from(pass));
            v = evolve(
                win, v, es_start, &bounds, &std_est, cfg, seed, &bx, &mut set, &mut work,
            );
        }
    }
    // The final statistics, with the ring test's region sums.
    let (nrm, _) = jacobian_pass::<W, true>(win, &v, &bx, &mut set, None, &mut work);
    let params = params_of(&v);
    let sc = scale_normal(&nrm);
    let std = noise_var(&nrm, &params.contrast)
        .and_then(|s2| covariance(&sc, s2))
        .and_then(|cov| pose_std(&cov));
    // l2 in intensity units: sqrt(SS) (11 fraction bits of levels) / 255.
    let l2 = div_round(isqrt_u128((nrm.ss.max(0) as u128) << 10) as i128, 255);
    let n = i128::from(nrm.n);
    let sst_n = n
        .saturating_mul(i128::from(nrm.sum_oo))
        .saturating_sub(i128::from(nrm.sum_o).saturating_mul(i128::from(nrm.sum_o)));
    let r2 = if sst_n > 0 {
        // 1 - SS n / (n SST), SS with 22 fraction bits -> 30.
        i128::from(ONE_Q30)
            .saturating_sub(div_round(i128::from(nrm.ss).saturating_mul(n) << 8, sst_n))
    } else {
        0
    };
    let visible = div_round(n << 30, i128::from(nrm.total));
    if nrm.n < MIN_PIXELS || nrm.total == 0 {
        return Err(Error::NoFit);
    }
    Ok(Fit {
        params,
        l2: L2::from_bits(u32::try_from(l2.max(0)).unwrap_or(u32::MAX)),
        n_pixels: nrm.n,
        r2: Ratio::from_bits(bits32(sat64(r2))),
        visible: Ratio::from_bits(bits32(sat64(visible))),
        ring: Ratio::from_bits(bits32(nrm.regions.ring_contrast())),
        std,
        work,
    })
}

/// Fraction bits of the pose step's scale `omega`.
const OMEGA_FRAC: u32 = 16;
/// `omega = 1`: the Gauss–Newton step as solved.
const OMEGA_ONE: i64 = 1 << OMEGA_FRAC;
/// Largest `omega`.
const OMEGA_MAX: i64 = 4 << OMEGA_FRAC;

/// The pose step's scale for the next iteration, from the secant along the
/// step just taken from `v` to `t`: with the cost's slopes `c'(0) = g0 .
/// delta` and `c'(1) = g1 . delta` at both ends (`g0`, `g1` the gradients
/// `J^T r` the two Jacobian passes summed), the slope's zero lies at
/// `alpha = c'(0) / (c'(0) - c'(1))` steps (`delta` the whole step, pose
/// and contrast); the pose part of the next step is `omega alpha` times the
/// solved one (then capped by [`STEP_CAP`]), `omega alpha` within `[1,
/// OMEGA_MAX]`.
///
/// Why: on a sharp image `J^T J` is the cost's curvature and `alpha` is
/// about 1. Under blur the model's edges are sharper than the image's, `J^T
/// J` overstates the curvature of the pose directions and the solved step
/// falls short: the iteration creeps. The contrast part stays as solved
/// (the curve is linear in its levels). Measured (robustness scenes, 80
/// markers each, 5 iterations): mean position error 0.065 px with the
/// secant and 0.079 without under a 2 px blur, 0.084 and 0.116 under 3 px;
/// on the paper protocol (600 trials) the CRLB ratios are the same either
/// way. It is reset to 1 after a rejected step.
///
/// # Arithmetic
/// `delta` in Jacobian units times `2^22` (each step below `2^34`), the
/// gradients below `2^62`: the dot products stay below `2^100` in `i128`.
///
/// # Work bound
/// Constant: `2 N` multiplications and one division.
fn secant_omega(v: &Vec9, t: &Vec9, g0: &Vec9, g1: &Vec9, omega: i64) -> i64 {
    let (mut d0, mut d1) = (0i128, 0i128);
    for k in 0..N {
        let a = v.get(k).copied().unwrap_or(0);
        let b = t.get(k).copied().unwrap_or(0);
        let mut d = b.saturating_sub(a);
        if k == idx::THETA {
            // Modulo 2^32 (the angle wraps).
            d = i64::from(d as i32);
        }
        let u = UNIT_SHIFT.get(k).copied().unwrap_or(22);
        let d = i128::from(d) << 22u32.saturating_sub(u);
        d0 = d0.saturating_add(d.saturating_mul(i128::from(g0.get(k).copied().unwrap_or(0))));
        d1 = d1.saturating_add(d.saturating_mul(i128::from(g1.get(k).copied().unwrap_or(0))));
    }
    // A descent step (`c'(0) < 0`) whose slope grew (`c'(1) > c'(0)`).
    let den = d1.saturating_sub(d0);
    if d0 >= 0 || den <= 0 {
        return OMEGA_ONE;
    }
    let alpha = div_round(d0.saturating_neg().saturating_mul(i128::from(omega)), den);
    sat64(alpha).clamp(OMEGA_ONE, OMEGA_MAX)
}

/// Whether `v` is a model the passes can evaluate (a valid pose and curve).
fn valid_model(v: &Vec9) -> bool {
    MarkerFrame::new(&pose_of(v)).is_ok() && Curve::new(&params_of(v).contrast).is_ok()
}

/// The (1+1) evolutionary step over the fit set of its start: `set` and
/// `start` when given (the fit set at `v` and its cost), else from one
/// [`set_pass`].
///
/// # Work bound
/// `es_gens` model evaluations, plus one without `start`.
#[allow(clippy::too_many_arguments)]
fn evolve<W: Window>(
    win: &W,
    mut v: Vec9,
    start: Option<i64>,
    bounds: &Bounds,
    std_est: &Vec9,
    cfg: &RefineConfig,
    seed: u64,
    bx: &PixelBox,
    set: &mut PixelSet,
    work: &mut WorkCount,
) -> Vec9 {
    let mut rng = Xorshift64::new(seed);
    let mut best = match start {
        Some(c) => c,
        None => set_pass(win, &v, bx, set, None, work).0,
    };
    let mut scale = cfg.mutation_scale.to_bits();
    let mut wins: u16 = 0;
    for gen in 0..cfg.es_gens {
        let mut child = v;
        let mut any = false;
        let mutate = |k: usize, rng: &mut Xorshift64, child: &mut Vec9| {
            // Uniform in [-1, 1) (31 fraction bits) x scale (24) x std (raw).
            let u = i128::from(rng.next_u32() as i32);
            let sd = i128::from(std_est.get(k).copied().unwrap_or(0));
            let d = shr_round(u.saturating_mul(i128::from(scale)).saturating_mul(sd), 55);
            if let Some(x) = child.get_mut(k) {
                *x = x.saturating_add(sat64(d));
            }
        };
        for k in 0..N {
            if rng.next_u32() < cfg.mutation_prob {
                mutate(k, &mut rng, &mut child);
                any = true;
            }
        }
        if !any {
            mutate(usize::from(gen).wrapping_rem(N), &mut rng, &mut child);
        }
        bounds.project(&mut child);
        let c = cost_pass(win, &child, bx, set, work);
        if c <= best {
            v = child;
            best = c;
            wins = wins.saturating_add(1);
        }
        if gen.wrapping_rem(ES_WINDOW) == ES_WINDOW - 1 {
            let f = if wins > 2 { ES_GROW } else { ES_SHRINK };
            scale = mul_shr(scale, f, 24).clamp(ES_SCALE_MIN, ES_SCALE_MAX);
            wins = 0;
        }
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::format::Coord;
    extern crate std;
    use std::vec::Vec;

    /// A small xorshift for the sum tests.
    fn draws(seed: u64) -> impl FnMut() -> u64 {
        let mut x = seed | 1;
        move || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x
        }
    }

    /// The secant's step scale: the zero of the cost's slope along the
    /// step, in steps, times the scale used, within `[1, OMEGA_MAX]`.
    #[test]
    fn the_secant_scale_is_the_zero_of_the_slope() {
        let v = [0i64; N];
        let mut t = [0i64; N];
        t[idx::X] = 1 << 16;
        let g = |x: i64| {
            let mut g = [0i64; N];
            g[idx::X] = x;
            g
        };
        let one = OMEGA_ONE;
        // Slope -100 at the start, -50 after the step: the zero two steps on.
        assert_eq!(secant_omega(&v, &t, &g(-100), &g(-50), one), 2 * one);
        // ... of a step already 1.5 times the solved one: 3.
        assert_eq!(
            secant_omega(&v, &t, &g(-100), &g(-50), 3 * one / 2),
            3 * one
        );
        // Far beyond: capped.
        assert_eq!(secant_omega(&v, &t, &g(-100), &g(-99), one), OMEGA_MAX);
        // Overshot (slope turned positive): the solved step.
        assert_eq!(secant_omega(&v, &t, &g(-100), &g(60), one), one);
        // Not a descent step, or a slope that fell (no minimum ahead).
        assert_eq!(secant_omega(&v, &t, &g(100), &g(150), one), one);
        assert_eq!(secant_omega(&v, &t, &g(-100), &g(-150), one), one);
        // The angle wraps: a step from just below 2^32 to just above 0 is
        // short and positive.
        let (mut va, mut ta) = ([0i64; N], [0i64; N]);
        va[idx::THETA] = 0xffff_ff00;
        ta[idx::THETA] = 0x100;
        let mut g0 = [0i64; N];
        let mut g1 = [0i64; N];
        g0[idx::THETA] = -100;
        g1[idx::THETA] = -50;
        assert_eq!(secant_omega(&va, &ta, &g0, &g1, one), 2 * one);
        // Extreme gradients and steps: no overflow, a value in range.
        let mut big = [0i64; N];
        for (b, c) in big.iter_mut().zip(STEP_CAP) {
            *b = c;
        }
        let w = secant_omega(&v, &big, &[i64::MIN; N], &[i64::MAX; N], one);
        assert!((one..=OMEGA_MAX).contains(&w));
    }

    #[test]
    fn iterations_follow_the_largest_diameter() {
        let it = |d: &str| gn_iters_for(Length::from_str(d).unwrap());
        assert_eq!(it("24"), 5);
        assert_eq!(it("48"), 5);
        assert_eq!(it("64"), 5);
        assert_eq!(it("64.0001"), 6);
        assert_eq!(it("80"), 6);
        assert_eq!(it("80.5"), 7);
        assert_eq!(it("96"), 7);
        assert_eq!(it("32767"), u8::MAX);
        let c = RefineConfig::for_diameters(Length::lit("16"), Length::lit("96"));
        assert_eq!(c.gn_iters, 7);
        // 1 (8 + 4) + 1 evaluations.
        assert_eq!(refine_work(&c).unwrap().model_evals, 13);
    }

    #[test]
    fn ring_contrast_is_the_ratio_of_the_region_means() {
        let mut r = Regions::default();
        // An empty region (no quiet zone yet): 0.
        for (ring, white, o, n) in [
            (false, false, 20, 50),
            (false, true, 220, 60),
            (true, false, 30, 40),
        ] {
            for _ in 0..n {
                r.add(ring, white, o);
            }
        }
        assert_eq!(r.ring_contrast(), 0);
        // Quiet zone at 200: (200 - 30) / (220 - 20) = 0.85.
        for _ in 0..70 {
            r.add(true, true, 200);
        }
        let want = (0.85f64 * f64::from(1u32 << 30)).round() as i64;
        assert!(
            (r.ring_contrast() - want).abs() <= 1,
            "{}",
            r.ring_contrast()
        );
        // Means, not sums: unequal counts of unequal samples.
        r.add(true, true, 255);
        let mq = (70.0 * 200.0 + 255.0) / 71.0;
        let want = ((mq - 30.0) / 200.0 * f64::from(1u32 << 30)).round() as i64;
        assert!((r.ring_contrast() - want).abs() <= 1);
        // Sectors with no positive contrast: 0.
        let mut flat = r;
        flat.so[1] = flat.so[0] * i64::from(flat.n[1]) / i64::from(flat.n[0]);
        assert_eq!(flat.ring_contrast(), 0);
        // The extremes: a whole box of 255 against 0, and the clamp to the
        // Q2.30 range (a ring far darker than the sectors' black).
        let most = (MAX_SIDE * MAX_SIDE / 4) as u32;
        let mut x = Regions {
            n: [most; 4],
            so: [0, 255 * i64::from(most), 0, 255 * i64::from(most)],
        };
        assert_eq!(x.ring_contrast(), 1 << 30);
        x.so = [
            250 * i64::from(most),
            255 * i64::from(most),
            0,
            255 * i64::from(most),
        ];
        assert_eq!(x.ring_contrast(), i64::from(i32::MAX));
        x.so = [0, 255 * i64::from(most), 255 * i64::from(most), 0];
        assert_eq!(x.ring_contrast(), -(1 << 30));
    }

    #[test]
    fn level_sums_equal_the_per_pixel_sums() {
        let mut next = draws(0x1e7e1);
        for round in 0..200 {
            // Levels anywhere in [-2^30, 2^30], the extremes included.
            let lvl = |x: u64| (x % (1 << 31)) as i64 - (1 << 30);
            let (c0, c1) = match round {
                0 => (-(1 << 30), 1 << 30),
                1 => (0, 255 << 22),
                _ => (lvl(next()), lvl(next())),
            };
            let curve_sat = [(c0, 1usize), (c1, 3usize)];
            let mut lv = Levels::new(c0, c1, true);
            assert!(lv.ok);
            let (mut a, mut b) = (Normal::new(), Normal::new());
            let mut small = SmallSums::new();
            let mut ss = 0i64;
            for _ in 0..(next() % 3000) {
                let white = next() % 2 == 1;
                let o = if round == 0 {
                    255
                } else {
                    (next() % 256) as i64
                };
                lv.add(white, o);
                let (c, k) = curve_sat[usize::from(white)];
                let r = c.saturating_sub(o << 22);
                ss = ss.saturating_add(sq_level(r));
                // The per-pixel saturated row of `accumulate`.
                let p = N_POSE + k;
                a.a[p][p] = a.a[p][p].saturating_add(prod_acc(1 << 22, 1 << 22));
                a.g[p] = a.g[p].saturating_add(prod_acc(1 << 22, r));
                a.tally(if white { ONE_Q30 } else { 0 }, o, r);
                // A dense row through both accumulations.
                let mut row = [0i64; N];
                for x in row.iter_mut() {
                    *x = (lvl(next()) * 2).clamp(1 - (1 << 31), (1 << 31) - 1);
                }
                let rr = lvl(next());
                small.add(&row, rr);
                for (p, rp) in row.iter().enumerate() {
                    a.g[p] = a.g[p].saturating_add(prod_acc(*rp, rr));
                    for (q, rq) in row.iter().enumerate().skip(p) {
                        a.a[p][q] = a.a[p][q].saturating_add(prod_acc(*rp, *rq));
                    }
                }
            }
            assert_eq!(lv.ss(), ss);
            lv.fold_into(&mut b);
            small.fold_into(&mut b);
            assert_eq!(a.g, b.g);
            for p in 0..N {
                assert_eq!(a.a[p][p..], b.a[p][p..], "row {p}");
            }
            assert_eq!(
                (a.ss, a.n, a.n_black, a.n_white, a.sum_o, a.sum_oo),
                (b.ss, b.n, b.n_black, b.n_white, b.sum_o, b.sum_oo)
            );
        }
        // Out of range: the sums refuse, the per-pixel path is taken.
        assert!(!Levels::new((1 << 30) + 1, 0, true).ok);
        assert!(!Levels::new(0, 0, false).ok);
    }

    /// A frame rendered by the firmware's own model: `C(m)` rounded to 8 bits.
    struct Img {
        w: i32,
        h: i32,
        px: Vec<u8>,
    }

    impl Window for Img {
        fn sample(&self, x: i32, y: i32) -> Option<u8> {
            if x < 0 || y < 0 || x >= self.w || y >= self.h {
                return None;
            }
            self.px.get((y * self.w + x) as usize).copied()
        }
    }

    fn render(p: &Params, w: i32, h: i32) -> Img {
        let f = MarkerFrame::new(&p.pose).unwrap();
        let c = Curve::new(&p.contrast).unwrap();
        let mut px = Vec::new();
        for j in 0..h {
            for i in 0..w {
                let v = c.apply_raw(f.white_raw(i, j));
                px.push(((v + (1 << 21)) >> 22).clamp(0, 255) as u8);
            }
        }
        Img { w, h, px }
    }

    fn truth() -> Params {
        Params {
            pose: Pose {
                x: Coord::from_num(37.3),
                y: Coord::from_num(36.8),
                theta: FineAngle(0x2345_6789),
                sx: Length::from_num(15.2),
                sy: Length::from_num(14.1),
            },
            contrast: Contrast {
                xb: Cover::from_num(0.05),
                yb: Level::from_num(20),
                xw: Cover::from_num(0.93),
                yw: Level::from_num(230),
            },
        }
    }

    fn cfg() -> RefineConfig {
        RefineConfig::for_diameters(Length::lit("24"), Length::lit("48"))
    }

    #[test]
    fn ldl_solves_a_scaled_system() {
        // M = unit-diagonal SPD matrix with couplings; x known.
        let mut m = [[0i64; N]; N];
        let want: [f64; N] = [0.5, -1.0, 0.25, 2.0, -0.75, 0.1, 0.0, -0.3, 1.5];
        // A unit-diagonal Gram matrix of 12-dimensional vectors: SPD.
        let v = |p: usize, k: usize| {
            (((p * 7 + k * 3) % 11) as f64 - 5.0) + if p == k { 6.0 } else { 0.0 }
        };
        let gram = |p: usize, q: usize| (0..12).map(|k| v(p, k) * v(q, k)).sum::<f64>();
        let mf = |p: usize, q: usize| gram(p, q) / (gram(p, p) * gram(q, q)).sqrt();
        let mut b = [0i64; N];
        for p in 0..N {
            let mut acc = 0.0;
            for q in 0..N {
                m[p][q] = (mf(p, q) * 2f64.powi(40)).round() as i64;
                acc += mf(p, q) * want[q];
            }
            b[p] = (acc * 2f64.powi(40)).round() as i64;
        }
        let f = ldl_factor(&m, 0).unwrap();
        let x = ldl_solve(&f, &b);
        for k in 0..N {
            let got = x[k] as f64 / 2f64.powi(40);
            assert!((got - want[k]).abs() < 1e-9, "{k}: {got} vs {}", want[k]);
        }
        // A singular matrix fails without damping and solves with it.
        let mut s = m;
        s[1] = s[0];
        for (p, row) in s.iter_mut().enumerate() {
            row[1] = m[p][0];
        }
        s[1][1] = s[0][0];
        assert!(ldl_factor(&s, 0).is_none());
        assert!(ldl_factor(&s, LAMBDA_MIN).is_some());
    }

    #[test]
    fn pose_units_are_the_model_gradient_units() {
        assert_eq!(UNIT_SHIFT[..N_POSE], crate::model::POSE_UNIT_SHIFT[..]);
        assert_eq!(N_POSE, crate::model::N_POSE);
    }

    #[test]
    fn clip_tables_start_at_one_half() {
        for t in [&CLIP_G, &CLIP_H] {
            assert!(t.iter().all(|v| (0..=1 << 29).contains(v)));
        }
        assert_eq!(table(&CLIP_G, 0), 1 << 29);
        assert_eq!(table(&CLIP_H, 0), 1 << 29);
        assert_eq!(table(&CLIP_G, 9 << 30), 0);
        // g(1) = 2 Q(1) - phi(1) = 0.0753398.
        let g1 = table(&CLIP_G, 1 << 30) as f64 / 2f64.powi(30);
        assert!((g1 - 0.075_339_8).abs() < 1e-6, "{g1}");
    }

    #[test]
    fn noise_estimate_inverts_its_model() {
        // 300 pure black, 400 pure white, 200 edge pixels at m = 0.5: the SS
        // that sigma = 0.02 predicts gives back sigma = 0.02.
        let c = truth().contrast;
        let (xb, xw) = (0.05f64, 0.93f64);
        let sigma = 0.02f64;
        let q = |a: f64| 0.5 * libm_erfc(a / 2f64.sqrt());
        let phi = |a: f64| (-0.5 * a * a).exp() / (2.0 * core::f64::consts::PI).sqrt();
        let g = |a: f64| (1.0 + a * a) * q(a) - a * phi(a);
        let h = |a: f64| (1.0 - a * a) * q(a) + a * phi(a);
        let slope = (230.0 - 20.0) / (xw - xb);
        let e_edge = 1.0 - h((0.5 - xb) / sigma) - h((xw - 0.5) / sigma);
        let n = 900.0;
        let total = slope
            * slope
            * sigma
            * sigma
            * (300.0 * g(xb / sigma) + 400.0 * g((1.0 - xw) / sigma) + 200.0 * e_edge);
        let ss = total * (n - 9.0) / n;
        let mut nrm = Normal::new();
        nrm.n = 900;
        nrm.n_black = 300;
        nrm.n_white = 400;
        nrm.hist[127] = 200; // bin centre 0.5 - 1/512
        nrm.ss = (ss * 2f64.powi(22)).round() as i64;
        let var = noise_var(&nrm, &c).unwrap() as f64 / 2f64.powi(22);
        let got = var.sqrt() / slope;
        assert!((got / sigma - 1.0).abs() < 2e-3, "{got}");
    }

    /// `erfc` for the test (Numerical Recipes' Chebyshev fit, 1.2e-7).
    fn libm_erfc(x: f64) -> f64 {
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

    #[test]
    fn work_is_the_stated_count_for_every_schedule() {
        let t = truth();
        let img = render(&t, 75, 75);
        let mut start = t;
        start.pose.x = Coord::from_num(37.3);
        start.pose.sx = Length::from_num(15.2);
        for (passes, gn_iters, es_gens) in [
            (1, 6, 4),
            (2, 3, 5),
            (1, 1, 0),
            (2, 0, 3),
            (1, 0, 0),
            (3, 2, 1),
        ] {
            let c = RefineConfig {
                passes,
                gn_iters,
                es_gens,
                ..cfg()
            };
            let want = refine_work(&c).unwrap();
            let g = if gn_iters > 0 {
                u32::from(gn_iters) + 1
            } else {
                0
            };
            let e = match (es_gens, gn_iters) {
                (0, _) => 0,
                (n, 0) => u32::from(n) + 1,
                (n, _) => u32::from(n),
            };
            assert_eq!(want.model_evals, u32::from(passes) * (g + e) + 1);
            // On the marker and on a flat frame: the same count.
            assert_eq!(refine(&img, &start, &c).unwrap().work, want);
            let flat = Img {
                w: 75,
                h: 75,
                px: std::vec![128; 75 * 75],
            };
            let w = match refine(&flat, &start, &c) {
                Ok(f) => f.work,
                Err(e) => panic!("{e:?}"),
            };
            assert_eq!(w, want, "{passes} {gn_iters} {es_gens}");
        }
    }

    #[test]
    fn recovers_a_noise_free_marker_from_a_rough_start() {
        let t = truth();
        let img = render(&t, 75, 75);
        let mut start = t;
        start.pose.x = Coord::from_num(37.45);
        start.pose.y = Coord::from_num(36.65);
        start.pose.theta = t.pose.theta.wrapping_offset(-20_000_000); // -0.84 deg
        start.pose.sx = Length::from_num(15.5);
        start.pose.sy = Length::from_num(14.5);
        start.contrast = Contrast {
            xb: Cover::ZERO,
            yb: Level::from_num(30),
            xw: Cover::ONE,
            yw: Level::from_num(220),
        };
        let c = cfg();
        let fit = refine(&img, &start, &c).unwrap();
        let p = fit.params.pose;
        let dx = (p.x - t.pose.x).to_num::<f64>();
        let dy = (p.y - t.pose.y).to_num::<f64>();
        let dth = (p.theta.0.wrapping_sub(t.pose.theta.0) as i32) as f64 * 180.0 / 4_294_967_296.0;
        let ds = (p.sx - t.pose.sx)
            .to_num::<f64>()
            .abs()
            .max((p.sy - t.pose.sy).to_num::<f64>().abs());
        // 8-bit quantisation leaves about 1e-3 px.
        assert!(dx.hypot(dy) < 5e-3, "{dx} {dy}");
        assert!(dth.abs() < 0.02, "{dth}");
        assert!(ds < 5e-3, "{ds}");
        assert!(fit.r2 > Ratio::from_num(0.999));
        assert_eq!(fit.visible, Ratio::ONE);
        assert_eq!(fit.work, refine_work(&c).unwrap());
        let std = fit.std.unwrap();
        // Residuals are 8-bit rounding only (1/sqrt(12) level): tiny std.
        assert!(std.x < Length::from_num(0.01), "{std:?}");
        // Deterministic: the same bits again.
        assert_eq!(refine(&img, &start, &c).unwrap(), fit);
    }

    #[test]
    fn a_marker_outside_the_frame_is_no_fit_after_the_full_work() {
        let t = truth();
        let img = Img {
            w: 4,
            h: 4,
            px: std::vec![100; 16],
        };
        assert_eq!(refine(&img, &t, &cfg()), Err(Error::NoFit));
        let mut bad = cfg();
        bad.s_max = Length::lit("200");
        assert_eq!(refine(&img, &t, &bad), Err(Error::BadConfig));
        assert_eq!(refine_work(&bad), Err(Error::BadConfig));
    }
}
