//! The scale search: a bounded exhaustive ladder of marker diameters at the
//! grid's position and orientation, in fixed point; the counterpart of
//! `host::reference::grid::search_scale`.
//!
//! The full model (ring and quiet zone included) is scored on a geometric
//! ladder of diameters from `0.9 d_min` to `1.1 d_max`, extended by
//! [`LADDER_BELOW`] coarse rungs below `0.9 d_min` (to about `0.59 d_min`
//! at the default ratio, see there), with the contrast
//! fitted by linear least squares per rung. The ladder is searched twice: on
//! the pixels of a wedge of half-angle 25 degrees around the marker `u` axis
//! (where the ring edge lies at `sx`) and around the `v` axis (`sy`), so
//! that a foreshortened marker starts near its shape. Each search is coarse
//! to fine: rungs `ratio^3` apart over the whole range, then the five rungs
//! `ratio^-2 .. ratio^2` times the best coarse rung; at each level the rung
//! whose model explains the largest share of its pixels' variance wins (the
//! highest `r2 = 1 - SS / SST`, the first of equals). The share, not the
//! mean squared residual: the grid's angle is up to 10 degrees off, and on
//! a foreshortened marker the residual of the sector edges at the right
//! rung can exceed that of a rung so large that its wedge holds mostly flat
//! background (small residual, nothing explained), which the mean squared
//! residual preferred (4 of 80 markers lost at `sy / sx` down to 0.5 in the
//! robustness scenes, 0 with `r2`). The rungs are scored on the wedge's
//! *radial profile* (below); a last evaluation of the exact model on the
//! whole mask, every pixel, gives the start's contrast, `l2` and `r2`.
//!
//! # Radial profile
//! Within a wedge the model of a round rung of semi-axis `s` depends on a
//! pixel through two numbers only: its centre's distance `rho` from the
//! seed, and its white share `w_s` in the scale-free sector pattern (the
//! two sector lines through the seed, `w_s = a b + (1 - a)(1 - b)` from the
//! exact half-plane coverages `a`, `b`, as the grid scores them). One pass
//! over the wedge's pixels (every pixel, out to the largest rung's
//! mask) sorts them into bins of a quarter pixel of `rho` and sums per bin
//! the count, `w_s`, `w_s^2`, the sample `o`, `w_s o` and `o^2`, kept as
//! prefix sums. A rung then takes each bin at its centre `rho_b`: the model
//! is `w = h_1 w_s + h_2`, with `h_1 = clamp(0.7 s - rho_b + 1/2, 0, 1)`
//! the share inside the sector disk and `h_2 = clamp(rho_b - s + 1/2, 0,
//! 1)` the share outside the ring (a linear edge one pixel wide); its fit
//! pixels are the bins whose every pixel square lies inside the mask, the
//! `b` with `(b + 1) / 4 + sqrt(2) / 2 <= 1.3 s`. Where the ramps are flat
//! the prefix sums give the terms, so a rung costs the 8 to 10 bins on its
//! two edges, not a model evaluation per pixel; the sums are those of a
//! per-pixel scan of the binned model, bit for bit (a unit test checks
//! them). The binned model places an edge within a quarter pixel of the
//! exact one's (the ramp for the exact area, `rho_b` for the pixel's
//! `rho`), against rungs 2 % apart (0.2 px at the smallest diameter): the
//! start it gives lies within a fine rung of the exact ladder's (both
//! engines use it: `scale_search_matches_the_reference`), and the
//! refinement, on the exact model, starts from there.
//!
//! # Arithmetic
//! Rung diameters are [`Length`]s, each the previous times the ratio
//! ([`LengthRatio`], Q2.30), rounded to nearest. Distances: the rotated
//! offsets (Q.46) rounded to Q16, `rho^2` in Q32, the bin `floor(4 rho) =
//! isqrt(rho^2) >> 14` found by stepping from the previous pixel's bin
//! (exact: `bin_of`). The sector share is the grid's Q.30 white share
//! rounded to Q15, the ramps Q15, so that every profile sum is an integer
//! and a rung's sums of `w` (Q.30), `w^2` (Q.60, `i128`), `w o`, `o`, `o^2`
//! are exact. Per rung and for the last evaluation, the gain `S_wo / S_ww`
//! is a [`Level`] per unit coverage, `n SS = (S_oo - gain S_wo) / n` and
//! `r2 = 1 - n SS / S_oo` a [`Ratio`] (`S_ab = n sum(ab) - sum(a)
//! sum(b)`); no rounding before those divisions.
//!
//! # Work bound
//! Every pass visits the same box of pixels, fixed by the configuration
//! (centred on the seed, half side `ceil(1.3 s_top) + 1`, `s_top` half the
//! largest diameter the ladder can reach): per wedge the profile pass (per
//! kept pixel a few bin steps and two coverages), then the start's fit
//! (every pixel, the white share by the fast or the exact path,
//! [`crate::model`]): exactly [`scale_work`] model evaluations, whatever
//! the pixels hold. A rung costs at most 12 prefix differences and its
//! edge bins (at most [`MAX_BINS`]), no pixel.

use crate::capture::{RowReader, Window};
use crate::error::Error;
use crate::format::{sin_cos_fine, Coord, Cover, FineAngle, Length, LengthRatio, Level, Ratio, L2};
use crate::grid::Rotation;
use crate::model::{
    div_round, isqrt_u128, isqrt_u64, mul_shr, sat64, Contrast, Fast, MarkerFrame, Params, Pose,
    ONE_Q30, R_MASK_Q30, R_SECTOR_Q30, S_MIN,
};
use crate::refine::{mask_range, Regions, WorkCount};

/// Most coarse rungs a ladder may have.
pub const MAX_RUNGS: usize = 64;
/// Most radial profile bins (a quarter pixel each): the box's half side is
/// below `MAX_SIDE / 2` px, and so is every fit pixel's distance from the
/// seed.
pub const MAX_BINS: usize = 2 * MAX_SIDE;
/// Bin index of a distance: raw [`Length`] (Q16.16) shifted right by 14,
/// four bins per pixel.
const BIN_SHIFT: u32 = 14;
/// `sqrt(2) / 2` px, raw [`Length`] rounded up: the farthest a pixel
/// square's corner lies from its centre.
const HALF_DIAG_Q16: i64 = 46_341;
/// Largest box side, pixels.
pub const MAX_SIDE: usize = 160;
/// Fewest fit pixels a rung needs (the reference's 20).
pub const MIN_RUNG_PIXELS: i128 = 20;
/// `tan(25 deg)` with 30 fraction bits: the half-angle of the wedges.
const TAN_WEDGE_Q30_I64: i64 = 500_694_035;
/// `0.9` and `1.1` with 30 fraction bits (the ladder's ends before its
/// extension below).
const LADDER_LO_Q30: i64 = 966_367_642;
/// Coarse rungs the ladder reaches below `0.9 d_min` (while at least twice
/// [`S_MIN`]): 7, `0.9 / 1.02^21 = 0.594 d_min` at the default ratio, so
/// that a wedge along the minor axis of a foreshortened marker near
/// `d_min` finds its rung down to the refinement's `s_min` (`0.3 d_min`,
/// a diameter of `0.6 d_min`). A marker of `d = sx + sy = 22.3` px at `sy /
/// sx = 0.46` (`sy` 7.0 px, tilted by up to 55 degrees in perspective,
/// engines of 20–56 px) started round at 13.9 / 14.2 px from a ladder
/// that began at 18 px, and its fit failed (`r2` 0.08); the same scene
/// lost 2 of 80 markers, 1 with the extension. The rungs above are those
/// of the ladder from `0.9 d_min`, to a few LSB (the extension divides
/// down, the ladder multiplies up); every other robustness scene found
/// the same markers.
pub const LADDER_BELOW: usize = 7;
const LADDER_HI_Q30: i64 = 1_181_116_006;
/// Smallest contrast `Yw - Yb` of a start: `1e-3` of full scale, grey levels
/// with 22 fraction bits (the reference's threshold).
const MIN_CONTRAST_LEVEL: i64 = 1_069_548;

/// Scale search settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ScaleConfig {
    /// Smallest marker diameter looked for, px.
    pub d_min: Length,
    /// Largest marker diameter looked for, px.
    pub d_max: Length,
    /// Ratio between fine rungs (the reference: 1.02); coarse rungs are
    /// `ratio^3` apart.
    pub ratio: LengthRatio,
}

impl ScaleConfig {
    /// Defaults for markers of diameter `d_min..=d_max` px (ratio 1.02).
    ///
    /// # Work bound
    /// Constant.
    pub fn for_diameters(d_min: Length, d_max: Length) -> Self {
        ScaleConfig {
            d_min,
            d_max,
            ratio: LengthRatio::lit("1.02"),
        }
    }
}

/// The ladder a configuration implies.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Ladder {
    /// Smallest diameter, raw [`Length`].
    d0: i64,
    /// Coarse rungs.
    rungs: usize,
    /// Raw [`LengthRatio`] of `ratio^3`, and of the fine steps
    /// `ratio^-2, ratio^-1, 1, ratio, ratio^2`.
    coarse: i64,
    fine: [i64; 5],
    /// The largest rung, raw [`Length`] (the top coarse rung times
    /// `ratio^2`): the radial profile reaches its mask.
    top: i64,
    /// Half the box side, px.
    half: i32,
}

/// `a * r` for a raw [`Length`] and a raw [`LengthRatio`], rounded.
fn times(a: i64, r: i64) -> i64 {
    mul_shr(a, r, 30)
}

impl Ladder {
    /// The ladder of `cfg`.
    ///
    /// # Errors
    /// [`Error::BadConfig`] when `ratio` is not in `(1, 1.5]`, `0.9 d_min`
    /// is below twice [`S_MIN`], `d_max < d_min`, more than [`MAX_RUNGS`]
    /// rungs are needed or the box is wider than [`MAX_SIDE`].
    ///
    /// # Work bound
    /// At most [`LADDER_BELOW`] divisions and [`MAX_RUNGS`] multiplications.
    pub fn new(cfg: &ScaleConfig) -> Result<Self, Error> {
        let r = i64::from(cfg.ratio.to_bits());
        if r <= ONE_Q30 || r > ONE_Q30 + (ONE_Q30 >> 1) || cfg.d_max < cfg.d_min {
            return Err(Error::BadConfig);
        }
        let mut d0 = times(i64::from(cfg.d_min.to_bits()), LADDER_LO_Q30);
        let d1 = times(i64::from(cfg.d_max.to_bits()), LADDER_HI_Q30);
        let floor = i64::from(S_MIN.to_bits()) << 1;
        if d0 < floor {
            return Err(Error::BadConfig);
        }
        let r2 = times(r, r);
        let coarse = times(r2, r);
        // d0 < 2^31 (a Length), coarse > 2^30: the quotient stays below d0.
        for _ in 0..LADDER_BELOW {
            let down = sat64(div_round(i128::from(d0) << 30, i128::from(coarse)));
            if down < floor {
                break;
            }
            d0 = down;
        }
        let inv = sat64(div_round(1i128 << 60, i128::from(r)));
        let fine = [times(inv, inv), inv, ONE_Q30, r, r2];
        // Rungs d0 coarse^k, k = 0..rungs, the last the first at or above d1.
        let (mut d, mut rungs) = (d0, 1usize);
        for _ in 0..MAX_RUNGS {
            if d < d1 {
                d = times(d, coarse);
                rungs = rungs.saturating_add(1);
            }
        }
        if d < d1 {
            return Err(Error::BadConfig);
        }
        // The largest diameter: the top coarse rung times ratio^2.
        let top = times(d, r2);
        let reach = times(top >> 1, R_MASK_Q30);
        let half = (reach.saturating_add(0xffff) >> 16).saturating_add(1);
        if half.saturating_mul(2).saturating_add(1) > MAX_SIDE as i64 {
            return Err(Error::BadConfig);
        }
        Ok(Ladder {
            d0,
            rungs,
            coarse,
            fine,
            top,
            half: i32::try_from(half).map_err(|_| Error::BadConfig)?,
        })
    }

    /// Coarse rungs.
    ///
    /// # Work bound
    /// Constant.
    pub const fn rungs(&self) -> usize {
        self.rungs
    }

    /// Box side, px.
    ///
    /// # Work bound
    /// Constant.
    pub fn box_side(&self) -> u32 {
        u32::try_from(self.half.saturating_mul(2).saturating_add(1)).unwrap_or(0)
    }

    /// Model evaluations of one search: 3, the two wedges' profile passes
    /// and the start's fit on the whole mask. The rungs are scored on the
    /// profiles: per wedge [`Ladder::rungs`] coarse and 5 fine rungs, each
    /// one pass over at most [`MAX_BINS`] bins, no pixel visit.
    ///
    /// # Work bound
    /// Constant.
    pub const fn evaluations(&self) -> u32 {
        3
    }

    /// Pixel visits of one search: the box (`side^2`) for each profile and
    /// for the last evaluation.
    ///
    /// # Work bound
    /// Constant.
    pub fn pixel_visits(&self) -> u32 {
        let side = self.box_side();
        side.saturating_mul(side).saturating_mul(3)
    }

    /// Bins of the radial profile whose every pixel square lies inside the
    /// mask of semi-axis `s` (raw [`Length`]): the `b` with `(b + 1) / 4 +
    /// sqrt(2) / 2 <= 1.3 s`, at most [`MAX_BINS`].
    ///
    /// # Work bound
    /// Constant.
    fn bins_inside(s: i64) -> usize {
        let reach = mul_shr(s, R_MASK_Q30, 30).saturating_sub(HALF_DIAG_Q16);
        usize::try_from((reach.max(0) >> BIN_SHIFT).min(MAX_BINS as i64)).unwrap_or(0)
    }
}

/// The exact work of [`search_scale`]: [`Ladder::evaluations`] model
/// evaluations, [`Ladder::pixel_visits`] pixel visits.
///
/// # Errors
/// As [`Ladder::new`].
///
/// # Work bound
/// As [`Ladder::new`].
pub fn scale_work(cfg: &ScaleConfig) -> Result<WorkCount, Error> {
    let l = Ladder::new(cfg)?;
    Ok(WorkCount {
        model_evals: l.evaluations(),
        pixel_visits: l.pixel_visits(),
    })
}

/// Where the scale search looks: the grid's winner.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ScaleSeed {
    /// Centre column, px.
    pub x: Coord,
    /// Centre row, px.
    pub y: Coord,
    /// Orientation.
    pub theta: FineAngle,
}

impl From<&crate::grid::GridResult> for ScaleSeed {
    fn from(g: &crate::grid::GridResult) -> Self {
        ScaleSeed {
            x: g.x,
            y: g.y,
            theta: FineAngle::from_angle(g.theta_sub),
        }
    }
}

/// A start for the refinement: all 9 parameters and their fit quality.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Start {
    /// Parameters (`xb = 0`, `xw = 1`: a linear contrast).
    pub params: Params,
    /// `l2` of the full model at these parameters, intensity units.
    pub l2: L2,
    /// Share of the mask pixels' variance the start explains.
    pub r2: Ratio,
    /// Ring contrast of the start on the sectors' scale, as
    /// [`Fit::ring`](crate::refine::Fit::ring) over the start's fit pixels
    /// clear of every edge: about 1 on a marker, 0.5 or less on a ring-less
    /// look-alike.
    pub ring: Ratio,
    /// Work done (equals [`scale_work`]).
    pub work: WorkCount,
}

/// Which pixels a rung is scored on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Wedge {
    U,
    V,
    All,
}

/// One rung's least-squares fit.
#[derive(Debug, Clone, Copy)]
struct RungFit {
    /// Sum of squared residuals, raw [`crate::format::SumSq`].
    ss: i64,
    /// Ring contrast, raw [`Ratio`] (0 unless the rung was scored with
    /// its regions).
    ring: i64,
    /// `1 - SS / SST`, raw [`Ratio`].
    r2: i64,
    /// Offset and gain of the contrast, raw [`Level`] (gain per unit coverage).
    off: i64,
    gain: i64,
}

/// The box columns a [`Wedge`] keeps, per box row: three disjoint spans
/// `lo..hi` of columns counted from the box's first (`lo >= hi`: empty).
struct WedgeRows {
    rows: [[(u8, u8); 3]; MAX_SIDE],
}

/// Scores a rung: the box, the seed's rotation, and the pixel source.
struct Scorer<'a, W: Window> {
    win: &'a W,
    seed: &'a ScaleSeed,
    /// `(sin, cos)` of the seed's angle, raw Trig.
    sc: (i64, i64),
    x0: i32,
    y0: i32,
    side: usize,
    work: WorkCount,
}

/// One half plane `c_k >= 0` of a wedge along a box row, `c_k = c_0 + k
/// slope` exactly (`k` the column counted from the row's first one), and
/// where its boundary was on the last row.
///
/// The walk uses `g_k = c_k` for a slope not negative, `g_k = !c_k = -c_k -
/// 1` for a negative one: `g_k = g_0 + k |slope|` does not decrease with `k`,
/// and `c_k >= 0` exactly when `g_k >= 0` (not negative slope) or `g_k < 0`
/// (negative slope).
#[derive(Debug, Clone, Copy)]
struct Edge {
    /// `|slope|`, the change of `g` per column (the same on every row).
    rise: i128,
    /// Whether the slope is negative.
    down: bool,
    /// The last row's boundary, `0..=MAX_SIDE`.
    z: usize,
}

impl Edge {
    /// The half plane of `slope`, its boundary not yet walked.
    ///
    /// # Work bound
    /// Constant.
    fn new(slope: i128) -> Self {
        Edge {
            rise: slope.wrapping_abs(),
            down: slope < 0,
            z: 0,
        }
    }

    /// The columns `k` of `0..n` (`n <= MAX_SIDE`) with `c0 + k slope >= 0`,
    /// as `lo..hi`.
    ///
    /// # Exactness
    /// `g_k >= 0` is false up to one boundary `m` and true from it on (`g`
    /// does not decrease): `{c_k >= 0}` is `m..n`, or `0..m` for a negative
    /// slope. The walk from the last row's boundary `z` (keeping `g = g_z`)
    /// steps left while `g_{z-1} >= 0`, or else right while `g_z < 0`; it
    /// stops at `m` (`n` when no `g_k >= 0`), where neither holds, from any
    /// start in `0..=n`, after at most `n <= MAX_SIDE` steps. Ranges: `|c0| < 2^87`,
    /// `|slope| < 2^78` and `k <= MAX_SIDE < 2^8` (see [`Cone`]), so no
    /// `i128` wraps.
    ///
    /// # Work bound
    /// At most `MAX_SIDE` steps; the boundary of a straight line moves
    /// monotonically from row to row, so over the rows of a box it walks at
    /// most `n` steps in all.
    fn span(&mut self, c0: i128, n: usize) -> (usize, usize) {
        let rise = self.rise;
        let mut z = self.z.min(n);
        let g0 = if self.down { !c0 } else { c0 };
        let mut g = g0.wrapping_add((z as i128).wrapping_mul(rise));
        // Each pass steps left (the column to the left is past the
        // boundary), right (this column is not) or stops. Once it stepped
        // right it cannot step left (`g_{z-1} < 0` now), and after a left
        // step `g_z >= 0`: at most `n` steps, then the stop.
        for _ in 0..MAX_SIDE + 1 {
            let left = g.wrapping_sub(rise);
            if z > 0 && left >= 0 {
                z = z.wrapping_sub(1);
                g = left;
            } else if z < n && g < 0 {
                z = z.wrapping_add(1);
                g = g.wrapping_add(rise);
            } else {
                break;
            }
        }
        self.z = z;
        if self.down {
            (0, z)
        } else {
            (z, n)
        }
    }
}

/// The columns of the box rows that a [`Wedge`] keeps.
///
/// # Exactness
/// With `(a, b) = (du, dv)` for [`Wedge::U`], `(dv, du)` for [`Wedge::V`]
/// and `T = tan 25 deg` (Q30, positive), the per-pixel test `|b| 2^30 <= T
/// |a|` holds exactly when
/// - `P = T a - 2^30 b >= 0` and `Q = T a + 2^30 b >= 0` (then `a >= 0`, as
///   `P + Q = 2 T a`: the half cone `a >= 0`), or
/// - `-P >= 0` and `-Q >= 0` (then `a <= 0`: the half cone `a <= 0`);
///
/// for `a >= 0` the test reads `-T a <= 2^30 b <= T a`, for `a <= 0` `T a
/// <= 2^30 b <= -T a`. Along a row `a_k = a_0 + k step_a` and `b_k = b_0 + k
/// step_b` exactly (the `i64` column steps of the per-pixel form never wrap:
/// `|du|, |dv| < 2^55`), so `P`, `Q` are exact linear functions of `k` in
/// `i128` (`|T a|, |2^30 b| < 2^85`, slopes below `2^29 2^47 + 2^30 2^47 <
/// 2^78`): each of the four half planes is one [`Edge`], each half cone the
/// intersection `lo..hi` of two. The half cones meet only where `P = Q = 0`
/// (the apex `a = b = 0`); the second is visited less the first, as the
/// parts of it left and right of the first, so no pixel is visited twice.
#[derive(Debug, Clone, Copy)]
struct Cone {
    wedge: Wedge,
    /// `P >= 0`, `Q >= 0`, `-P >= 0`, `-Q >= 0`.
    edges: [Edge; 4],
}

impl Cone {
    /// The cone of `wedge` for column steps `(step_u, step_v)` of `(du, dv)`.
    ///
    /// # Work bound
    /// Constant.
    fn new(wedge: Wedge, step_u: i64, step_v: i64) -> Self {
        let (sa, sb) = match wedge {
            Wedge::V => (step_v, step_u),
            Wedge::U | Wedge::All => (step_u, step_v),
        };
        let ta = i128::from(TAN_WEDGE_Q30_I64).wrapping_mul(i128::from(sa));
        let b30 = i128::from(sb).wrapping_shl(30);
        let (p, q) = (ta.wrapping_sub(b30), ta.wrapping_add(b30));
        Cone {
            wedge,
            edges: [
                Edge::new(p),
                Edge::new(q),
                Edge::new(p.wrapping_neg()),
                Edge::new(q.wrapping_neg()),
            ],
        }
    }

    /// The kept columns `k` of `0..n` of the row whose first column has the
    /// offsets `(du0, dv0)`: three disjoint spans `lo..hi` (an empty one
    /// may have `lo >= hi`).
    ///
    /// # Work bound
    /// Four [`Edge::span`]s.
    fn spans(&mut self, du0: i64, dv0: i64, n: usize) -> [(usize, usize); 3] {
        let (a, b) = match self.wedge {
            Wedge::U => (du0, dv0),
            Wedge::V => (dv0, du0),
            Wedge::All => return [(0, n), (0, 0), (0, 0)],
        };
        let ta = i128::from(TAN_WEDGE_Q30_I64).wrapping_mul(i128::from(a));
        let b30 = i128::from(b).wrapping_shl(30);
        let (p, q) = (ta.wrapping_sub(b30), ta.wrapping_add(b30));
        let [ep, eq, em, en] = &mut self.edges;
        let ((p0, p1), (q0, q1)) = (ep.span(p, n), eq.span(q, n));
        let ((m0, m1), (n0, n1)) = (em.span(p.wrapping_neg(), n), en.span(q.wrapping_neg(), n));
        // The half cone a >= 0, lo <= hi; the other one before and after it.
        let (a0, b0) = (p0.max(q0), m0.max(n0));
        let (a1, b1) = (p1.min(q1).max(a0), m1.min(n1));
        [(a0, a1), (b0, b1.min(a0)), (b0.max(a1), b1)]
    }
}

/// The least-squares sums of a rung over its fit pixels: `w` raw
/// [`Cover`] (Q.30), `o` the 8-bit sample. Ranges (no sum can wrap): at
/// most `MAX_SIDE^2 < 2^15` pixels of `w <= 2^30`, `o <= 255`: `sw < 2^45`,
/// `sww < 2^75`, `swo < 2^53`, `so < 2^23`, `soo < 2^31`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
struct Sums {
    n: i64,
    sw: i64,
    so: i64,
    sww: i128,
    swo: i64,
    soo: i64,
}

/// The rung's contrast by linear least squares over `t`, with `ring` (raw
/// [`Ratio`]) as its ring contrast; `None` when fewer than
/// [`MIN_RUNG_PIXELS`] pixels, no variance of the model or no positive gain.
///
/// # Work bound
/// Constant: a few `i128` products and four divisions.
fn fit_sums(t: &Sums, ring: i64) -> Option<RungFit> {
    let (n, sw, so, sww, swo, soo) = (
        i128::from(t.n),
        i128::from(t.sw),
        i128::from(t.so),
        t.sww,
        i128::from(t.swo),
        i128::from(t.soo),
    );
    if n < MIN_RUNG_PIXELS {
        return None;
    }
    // n-scaled (co)variances: w with 30 fraction bits, o in levels.
    let s_ww = n.saturating_mul(sww).saturating_sub(sw.saturating_mul(sw)); // 60
    let s_wo = n.saturating_mul(swo).saturating_sub(sw.saturating_mul(so)); // 30
    let s_oo = n.saturating_mul(soo).saturating_sub(so.saturating_mul(so)); // 0
                                                                            // var(w) <= 1e-9: s_ww <= n^2 1e-9 2^60.
    if s_ww <= n.saturating_mul(n).saturating_mul(1_152_921_505) {
        return None;
    }
    // gain in levels per unit coverage, 22 fraction bits: s_wo 2^52 / s_ww.
    let gain = div_round(s_wo.saturating_mul(1i128 << 52), s_ww);
    if gain <= 0 {
        return None;
    }
    // n SS = s_oo - gain s_wo / 2^52 (levels^2), kept with 22 bits.
    let nss = s_oo
        .saturating_mul(1i128 << 52)
        .saturating_sub(gain.saturating_mul(s_wo))
        .max(0);
    let ss = div_round(nss, n.saturating_mul(1i128 << 30));
    let r2 = if s_oo > 0 {
        i128::from(ONE_Q30).saturating_sub(div_round(nss, s_oo.saturating_mul(1i128 << 22)))
    } else {
        0
    };
    // off = (so - gain sw) / n, levels with 22 bits: so 2^22, gain sw / 2^30.
    let off = div_round(
        so.saturating_mul(1i128 << 22)
            .saturating_sub(div_round(gain.saturating_mul(sw), 1i128 << 30)),
        n,
    );
    Some(RungFit {
        ss: sat64(ss),
        ring,
        r2: sat64(r2),
        off: sat64(off),
        gain: sat64(gain),
    })
}

/// One bin of a radial profile: sums over its pixels of the count, the
/// sector share `w_s` (Q15, in `[0, 2^15]`), `w_s^2` (Q30), the sample `o`,
/// `w_s o` (Q15) and `o^2`. Ranges: a bin holds at most the box's
/// `MAX_SIDE^2 = 25,600 < 2^15` pixels, so `sa <= 2^30`, `so < 2^23`,
/// `soo <= 25,600 * 255^2 < 2^31`, `saa <= 2^45`, `sao < 2^38`: the
/// wrapping sums below never wrap.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
struct Bin {
    saa: i64,
    sao: i64,
    n: i32,
    sa: i32,
    so: i32,
    soo: i32,
}

impl Bin {
    /// Count a pixel of sector share `ws` (Q15) and sample `o` (at most 255).
    fn add(&mut self, ws: i64, o: i64) {
        // Both fit i32 (ranges above).
        let (ws32, o32) = (ws as i32, o as i32);
        self.n = self.n.wrapping_add(1);
        self.sa = self.sa.wrapping_add(ws32);
        self.so = self.so.wrapping_add(o32);
        self.soo = self.soo.wrapping_add(o32.wrapping_mul(o32));
        self.saa = self.saa.wrapping_add(ws.wrapping_mul(ws));
        self.sao = self.sao.wrapping_add(ws.wrapping_mul(o));
    }
}

impl Bin {
    /// `self - o`, field by field: for prefix sums `o <= self`, the sums of
    /// the bins between (no wrap, the ranges above).
    fn minus(&self, o: &Bin) -> Bin {
        Bin {
            saa: self.saa.wrapping_sub(o.saa),
            sao: self.sao.wrapping_sub(o.sao),
            n: self.n.wrapping_sub(o.n),
            sa: self.sa.wrapping_sub(o.sa),
            so: self.so.wrapping_sub(o.so),
            soo: self.soo.wrapping_sub(o.soo),
        }
    }

    /// `self + o`, field by field (for the prefix sums: no wrap, as every
    /// partial sum is one of the whole box's bounded ones).
    fn plus(&self, o: &Bin) -> Bin {
        Bin {
            saa: self.saa.wrapping_add(o.saa),
            sao: self.sao.wrapping_add(o.sao),
            n: self.n.wrapping_add(o.n),
            sa: self.sa.wrapping_add(o.sa),
            so: self.so.wrapping_add(o.so),
            soo: self.soo.wrapping_add(o.soo),
        }
    }
}

/// A wedge's radial profile (module docs) as prefix sums: `cum[k]` holds
/// the sums of the bins `0..k` of a quarter pixel from the seed out,
/// `k <= MAX_BINS` (10 KiB, on the stack while one wedge is searched).
struct Profile {
    cum: [Bin; MAX_BINS + 1],
}

/// Steps a bin guess may take before [`bin_of`] falls back to the square
/// root: neighbouring pixels of a row lie within 1 px of each other's
/// distance, at most 5 bins apart.
const BIN_STEPS: usize = 6;

/// The bin `floor(4 rho)` of the distance `rho = sqrt(r2)` (`r2` Q32, below
/// `2^51`), that is `isqrt_u64(r2) >> 14` exactly: from `guess` (the
/// previous pixel's bin) by steps while `(b 2^14)^2 > r2` or `((b + 1)
/// 2^14)^2 <= r2` (for integer `k`, `floor(sqrt(r2)) >= k` exactly when
/// `r2 >= k^2`), else, or without a guess, by the square root.
///
/// # Work bound
/// At most [`BIN_STEPS`] steps of two products and two compares, then
/// perhaps one 32-step square root.
fn bin_of(r2: u64, guess: Option<u64>) -> u64 {
    if let Some(mut b) = guess {
        // b <= 2^12 (r2 < 2^51: sqrt(r2) < 2^25.5 Q16): the squares below
        // stay under 2^53.
        for _ in 0..BIN_STEPS {
            let lo = b << BIN_SHIFT;
            let hi = b.wrapping_add(1) << BIN_SHIFT;
            if b > 0 && lo.wrapping_mul(lo) > r2 {
                b = b.wrapping_sub(1);
            } else if hi.wrapping_mul(hi) <= r2 {
                b = b.wrapping_add(1);
            } else {
                return b;
            }
        }
    }
    isqrt_u64(r2) >> BIN_SHIFT
}

/// The ramp shares of a bin centred at `rc` for a rung with sector radius
/// `e1` and ring radius `e2` (all raw [`Length`]): `(h_1, h_2)` in Q15,
/// `h_1 = clamp(e1 - rc + 1/2, 0, 1)`, `h_2 = clamp(rc - e2 + 1/2, 0, 1)`,
/// each clamped in Q16 and halved (rounded down).
///
/// # Work bound
/// Constant.
fn ramps(rc: i64, e1: i64, e2: i64) -> (i64, i64) {
    let h1 = e1
        .saturating_sub(rc)
        .saturating_add(1 << 15)
        .clamp(0, 1 << 16)
        >> 1;
    let h2 = rc
        .saturating_sub(e2)
        .saturating_add(1 << 15)
        .clamp(0, 1 << 16)
        >> 1;
    (h1, h2)
}

impl Profile {
    /// The sums of the bins `a..b` (empty unless `a < b <= MAX_BINS`).
    fn range(&self, a: usize, b: usize) -> Bin {
        match (self.cum.get(a), self.cum.get(b)) {
            (Some(lo), Some(hi)) if a < b => hi.minus(lo),
            _ => Bin::default(),
        }
    }

    /// The number of bins `0..nb` whose centre `(b + 1/2) / 4` px is at
    /// most `x` (raw [`Length`]).
    ///
    /// # Work bound
    /// Constant.
    fn centres_upto(x: i64, nb: usize) -> usize {
        let k = x
            .saturating_sub(1 << (BIN_SHIFT - 1))
            .checked_shr(BIN_SHIFT)
            .unwrap_or(0)
            .saturating_add(1)
            .clamp(0, MAX_BINS as i64);
        usize::try_from(k).unwrap_or(0).min(nb)
    }

    /// The least-squares sums of the round rung of semi-axis `s` (raw
    /// [`Length`]) on the profile: per fit bin (its pixel squares inside the
    /// mask), `w = h_1 w_s + h_2` at the bin's centre ([`ramps`]), Q.30.
    /// Where the ramps are flat (`h = 0` or `1`: the sector disk, the ring,
    /// the quiet zone) the terms come from the prefix sums; the bins on the
    /// two ramps (a pixel wide each, 4 or 5 bins) are summed one by one. The
    /// same integers as the sum over every bin. Ranges: `h <= 2^15` and the
    /// bounds of [`Bin`] keep `sw < 2^46`, `swo < 2^53` and `sww < 2^76`
    /// (in `i128`).
    ///
    /// # Work bound
    /// At most 12 prefix differences and the ramps' bins (at most
    /// [`MAX_BINS`]; 10 for a pose of semi-axis above 3.4 px).
    fn sums(&self, s: i64) -> Sums {
        let e1 = mul_shr(s, R_SECTOR_Q30, 30);
        let nb = Ladder::bins_inside(s);
        let half = 1i64 << 15;
        // Bins 0..k1: h1 = 1 (centre <= e1 - 1/2), so h2 = 0; from k2 on h1 =
        // 0 (centre >= e1 + 1/2); 0..k3: h2 = 0; from k4 on h2 = 1 (and h1 =
        // 0). k1 <= k2 <= k4, k1 <= k3 <= k4.
        let k1 = Self::centres_upto(e1.saturating_sub(half), nb);
        let k2 = Self::centres_upto(e1.saturating_add(half).saturating_sub(1), nb);
        let k3 = Self::centres_upto(s.saturating_sub(half), nb);
        let k4 = Self::centres_upto(s.saturating_add(half).saturating_sub(1), nb);
        let all = self.range(0, nb);
        let mut t = Sums {
            n: i64::from(all.n),
            so: i64::from(all.so),
            soo: i64::from(all.soo),
            ..Sums::default()
        };
        // The sector disk: w = ws.
        let sec = self.range(0, k1);
        t.sw = i64::from(sec.sa) << 15;
        t.sww = i128::from(sec.saa) << 30;
        t.swo = sec.sao << 15;
        // The quiet zone: w = 1.
        let quiet = self.range(k4, nb);
        t.sw = t.sw.wrapping_add(i64::from(quiet.n) << 30);
        t.sww = t.sww.wrapping_add(i128::from(quiet.n) << 60);
        t.swo = t.swo.wrapping_add(i64::from(quiet.so) << 30);
        // The ramps (with the ring between them where they do not meet:
        // w = 0 there, nothing to add).
        let (r1, r2) = if k2 <= k3 {
            ((k1, k2), (k3, k4))
        } else {
            ((k1, k4), (k4, k4))
        };
        for b in (r1.0..r1.1).chain(r2.0..r2.1) {
            let bin = self.range(b, b.wrapping_add(1));
            // b < MAX_BINS = 320: the centre (b + 1/2) / 4 px cannot wrap.
            let rc = ((b as i64) << BIN_SHIFT).wrapping_add(1 << (BIN_SHIFT - 1));
            let (h1, h2) = ramps(rc, e1, s);
            let (n, sa, so) = (i64::from(bin.n), i64::from(bin.sa), i64::from(bin.so));
            // sum(w) = h1 sum(ws) + h2 n 2^15: Q15 x Q15.
            t.sw =
                t.sw.wrapping_add(h1.wrapping_mul(sa))
                    .wrapping_add(h2.wrapping_mul(n << 15));
            // sum(w^2) = h1^2 sum(ws^2) + 2 h1 h2 sum(ws) 2^15 + h2^2 n 2^30.
            let (h11, h12, h22) = (
                h1.wrapping_mul(h1),
                h1.wrapping_mul(h2).wrapping_mul(2),
                h2.wrapping_mul(h2),
            );
            t.sww = t
                .sww
                .wrapping_add(i128::from(h11).wrapping_mul(i128::from(bin.saa)))
                .wrapping_add(i128::from(h12.wrapping_mul(sa)) << 15)
                .wrapping_add(i128::from(h22.wrapping_mul(n)) << 30);
            // sum(w o) = h1 sum(ws o) + h2 sum(o) 2^15.
            t.swo = t
                .swo
                .wrapping_add(h1.wrapping_mul(bin.sao))
                .wrapping_add(h2.wrapping_mul(so << 15));
        }
        t
    }
}

impl<W: Window> Scorer<'_, W> {
    /// [`Scorer::each_kept_run`] pixel by pixel (for the tests).
    #[cfg(test)]
    fn each_kept(&self, s: i64, wedge: Wedge, mut visit: impl FnMut(i32, i32)) {
        let rows = self.wedge_rows(wedge);
        self.each_kept_run(s, &rows, |i, j, len| {
            for k in 0..len.min(MAX_SIDE) {
                // k < MAX_SIDE: cannot wrap.
                visit(i.wrapping_add(k as i32), j);
            }
        });
    }

    /// The box columns `wedge` keeps, row by row ([`Cone::spans`] over
    /// whole box rows): the same for every rung, as the wedge depends on the
    /// seed's position and angle only.
    ///
    /// # Work bound
    /// [`Cone::spans`] per box row (at most `MAX_SIDE`).
    fn wedge_rows(&self, wedge: Wedge) -> WedgeRows {
        let (sn, cs) = self.sc;
        let (cx, cy) = (
            i64::from(self.seed.x.to_bits()),
            i64::from(self.seed.y.to_bits()),
        );
        // Ranges: |dx|, |dy| < 2^8 px (the box is at most MAX_SIDE = 160
        // wide) = 2^24 raw, |sin|, |cos| <= 2^30 raw, so |du|, |dv| < 2^55.
        // The rotated offsets step by (cs, -sn) 2^16 per column (|step| <=
        // 2^46): exact, the same values as the products at each pixel.
        let (step_u, step_v) = (
            cs.wrapping_mul(1 << 16),
            sn.wrapping_neg().wrapping_mul(1 << 16),
        );
        let mut cone = Cone::new(wedge, step_u, step_v);
        let n = self.side.min(MAX_SIDE);
        let dx0 = (i64::from(self.x0) << 16).saturating_sub(cx);
        let mut out = WedgeRows {
            rows: [[(0, 0); 3]; MAX_SIDE],
        };
        // Box rows 0..n, n <= MAX_SIDE (a constant bound).
        for (r, row) in out.rows.iter_mut().enumerate().take(n) {
            // r < MAX_SIDE: cannot wrap.
            let j = self.y0.saturating_add(r as i32);
            let dy = (i64::from(j) << 16).saturating_sub(cy);
            // Rotated offsets of the row's first column, 46 fraction bits.
            let du = cs.wrapping_mul(dx0).wrapping_add(sn.wrapping_mul(dy));
            let dv = cs.wrapping_mul(dy).wrapping_sub(sn.wrapping_mul(dx0));
            for (cell, (lo, hi)) in row.iter_mut().zip(cone.spans(du, dv, n)) {
                // Both at most n <= MAX_SIDE = 160: fit u8.
                let hi = hi.min(n);
                *cell = (lo.min(hi) as u8, hi as u8);
            }
        }
        out
    }

    /// Calls `visit(i, j, len)` for runs `i..i + len` of row `j` (`len <=
    /// MAX_SIDE`) that together hold, once each, the box pixels of the rung
    /// of largest semi-axis `s` (raw [`Length`]) that the wedge of `rows`
    /// keeps and a square inside the rung's mask can occupy, row by row (in
    /// no fixed order within a row).
    ///
    /// # Work bound
    /// At most `MAX_SIDE^2` pixels, three clips per row.
    fn each_kept_run(&self, s: i64, rows: &WedgeRows, mut visit: impl FnMut(i32, i32, usize)) {
        let (cx, cy) = (
            i64::from(self.seed.x.to_bits()),
            i64::from(self.seed.y.to_bits()),
        );
        // Only the box pixels a square inside the rung's mask can occupy:
        // centres within ceil(1.3 s) + 1 px of the seed (every other pixel
        // is no fit pixel, so skipping it changes no sum): the wedge's
        // columns of each row clipped to c0..c1.
        let ((c0, c1), (r0, r1)) = (
            mask_range(cx, self.x0, s, self.side),
            mask_range(cy, self.y0, s, self.side),
        );
        // Rows r0..r1, at most MAX_SIDE (a constant bound).
        for (r, row) in rows.rows.iter().enumerate().take(r1).skip(r0) {
            // r < MAX_SIDE: cannot wrap.
            let j = self.y0.saturating_add(r as i32);
            for &(lo, hi) in row {
                let (lo, hi) = (usize::from(lo).max(c0), usize::from(hi).min(c1));
                if lo < hi {
                    // lo < hi <= MAX_SIDE: x0 + lo cannot wrap.
                    visit(self.x0.wrapping_add(lo as i32), j, hi.wrapping_sub(lo));
                }
            }
        }
    }

    /// [`Scorer::each_kept`] by the per-pixel wedge test, column by column
    /// (the reference of the span form).
    #[cfg(test)]
    fn each_kept_ref(&self, s: i64, wedge: Wedge, mut visit: impl FnMut(i32, i32)) {
        let (sn, cs) = self.sc;
        let (cx, cy) = (
            i64::from(self.seed.x.to_bits()),
            i64::from(self.seed.y.to_bits()),
        );
        let ((c0, c1), (r0, r1)) = (
            mask_range(cx, self.x0, s, self.side),
            mask_range(cy, self.y0, s, self.side),
        );
        let (step_u, step_v) = (
            cs.wrapping_mul(1 << 16),
            sn.wrapping_neg().wrapping_mul(1 << 16),
        );
        let tan = i128::from(TAN_WEDGE_Q30_I64);
        for r in r0..r1.min(MAX_SIDE) {
            let j = self.y0.saturating_add(r as i32);
            let dy = (i64::from(j) << 16).saturating_sub(cy);
            let i0 = self.x0.saturating_add(c0 as i32);
            let dx0 = (i64::from(i0) << 16).saturating_sub(cx);
            let mut du = cs.wrapping_mul(dx0).wrapping_add(sn.wrapping_mul(dy));
            let mut dv = cs.wrapping_mul(dy).wrapping_sub(sn.wrapping_mul(dx0));
            let mut i = i0;
            for _ in c0..c1.min(MAX_SIDE) {
                let (au, av) = (i128::from(du.wrapping_abs()), i128::from(dv.wrapping_abs()));
                let here = i;
                du = du.wrapping_add(step_u);
                dv = dv.wrapping_add(step_v);
                i = i.wrapping_add(1);
                let keep = match wedge {
                    Wedge::U => av << 30 <= tan.wrapping_mul(au),
                    Wedge::V => au << 30 <= tan.wrapping_mul(av),
                    Wedge::All => true,
                };
                if keep {
                    visit(here, j);
                }
            }
        }
    }

    /// Count one model evaluation over the whole box.
    ///
    /// # Work bound
    /// Constant.
    fn count_box_pass(&mut self) {
        let side = u32::try_from(self.side).unwrap_or(0);
        self.work.model_evals = self.work.model_evals.saturating_add(1);
        self.work.pixel_visits = self
            .work
            .pixel_visits
            .saturating_add(side.saturating_mul(side));
    }

    /// Fit the exact model of semi-axes `(sx, sy)` (raw [`Length`]) over
    /// the pixels of `rows`, with the ring test's region sums; `None` when
    /// fewer than [`MIN_RUNG_PIXELS`] pixels, no variance of the model or
    /// no positive gain.
    ///
    /// # Work bound
    /// One model evaluation over the box's pixels.
    fn score(&mut self, sx: i64, sy: i64, rows: &WedgeRows) -> Option<RungFit> {
        self.count_box_pass();
        let pose = Pose {
            x: self.seed.x,
            y: self.seed.y,
            theta: self.seed.theta,
            sx: Length::from_bits(sx.clamp(0, i64::from(i32::MAX)) as i32),
            sy: Length::from_bits(sy.clamp(0, i64::from(i32::MAX)) as i32),
        };
        let f = MarkerFrame::new(&pose).ok()?;
        // Ranges (the sums below cannot wrap): per pixel w <= 2^30, o <= 255,
        // and at most 2^15 pixels: sw < 2^45, sww < 2^75, swo < 2^53,
        // so < 2^23, soo < 2^31. Wrapping integer sums: the order in which
        // `each_kept` visits the pixels changes none of them. The fit pixels
        // clear of every edge (w = 0 or 1) go into counts and sample sums
        // (`n_c`, `so_c` of all of them, `n_w`, `so_w` of the white ones);
        // their terms follow exactly below (w = 2^30: w^2 = 2^60, w o = 2^30
        // o).
        let (mut n, mut sw, mut so, mut sww, mut swo, mut soo) =
            (0i64, 0i64, 0i64, 0i128, 0i64, 0i64);
        let (mut n_c, mut so_c, mut n_w, mut so_w) = (0i64, 0i64, 0i64, 0i64);
        let mut reg = Regions::default();
        let win = self.win;
        self.each_kept_run(sx.max(sy), rows, |i0, j, len| {
            // Along the run the pixel centres step exactly and the fast
            // paths classify them, as `white_inside_raw` does first; the
            // other pixels take it.
            let mut row = f.row_centres(i0, j, len);
            let samples = RowReader::new(win, j);
            for k in 0..len.min(MAX_SIDE) {
                // k < MAX_SIDE: cannot wrap.
                let i = i0.wrapping_add(k as i32);
                let q = row.as_mut().map(|rc| rc.next_centre());
                let class = q.map_or(Fast::Edge, |q| f.fast_class(q, i, j));
                match class {
                    Fast::Far => {}
                    Fast::Clear { white, inside } => {
                        if !inside {
                            continue;
                        }
                        let Some(o) = samples.get(i) else {
                            continue;
                        };
                        let ring = q.is_some_and(|q| f.clear_outside_sectors(q));
                        reg.add(ring, white, i64::from(o));
                        let (o, white) = (i64::from(o), i64::from(white));
                        n_c = n_c.wrapping_add(1);
                        so_c = so_c.wrapping_add(o);
                        n_w = n_w.wrapping_add(white);
                        so_w = so_w.wrapping_add(o.wrapping_mul(white));
                        soo = soo.wrapping_add(o.wrapping_mul(o));
                    }
                    Fast::Edge => {
                        let (w, inside) = q.map_or_else(
                            || f.white_inside_raw(i, j),
                            |q| f.white_inside_at(q, i, j),
                        );
                        if !inside {
                            continue;
                        }
                        let Some(o) = samples.get(i) else {
                            continue;
                        };
                        let o = i64::from(o);
                        n = n.wrapping_add(1);
                        sw = sw.wrapping_add(w);
                        so = so.wrapping_add(o);
                        // w <= 2^30: w^2 <= 2^60 in i64, summed in i128.
                        sww = sww.wrapping_add(i128::from(w.wrapping_mul(w)));
                        swo = swo.wrapping_add(w.wrapping_mul(o));
                        soo = soo.wrapping_add(o.wrapping_mul(o));
                    }
                }
            }
        });
        // The clear pixels' terms (n_w < 2^15: below 2^45, 2^75, 2^53).
        let n = n.wrapping_add(n_c);
        let sw = sw.wrapping_add(n_w.wrapping_shl(30));
        let so = so.wrapping_add(so_c);
        let sww = sww.wrapping_add(i128::from(n_w).wrapping_shl(60));
        let swo = swo.wrapping_add(so_w.wrapping_shl(30));
        fit_sums(
            &Sums {
                n,
                sw,
                so,
                sww,
                swo,
                soo,
            },
            reg.ring_contrast(),
        )
    }

    /// The radial profile of the wedge of `rows` (module docs): every pixel
    /// with a sample the wedge keeps within the mask of the largest rung,
    /// in the bins whose squares that mask holds.
    ///
    /// # Work bound
    /// One model evaluation over the box (a square root and two coverages
    /// per kept pixel).
    fn profile(&mut self, l: &Ladder, rows: &WedgeRows, rot: &Rotation) -> Profile {
        self.count_box_pass();
        let mut prof = Profile {
            cum: [Bin::default(); MAX_BINS + 1],
        };
        let top = l.top >> 1;
        let nb = Ladder::bins_inside(top);
        let (sn, cs) = self.sc;
        let (cx, cy) = (
            i64::from(self.seed.x.to_bits()),
            i64::from(self.seed.y.to_bits()),
        );
        let win = self.win;
        self.each_kept_run(top, rows, |i0, j, len| {
            let samples = RowReader::new(win, j);
            let dy = (i64::from(j) << 16).saturating_sub(cy);
            // The previous pixel's bin, the guess for the next one's.
            let mut guess = None;
            for k in 0..len.min(MAX_SIDE) {
                // k < MAX_SIDE: cannot wrap.
                let i = i0.wrapping_add(k as i32);
                let Some(o) = samples.get(i) else {
                    continue;
                };
                // Ranges: the box lies within MAX_SIDE = 160 px of the
                // seed, so |dx|, |dy| < 2^24 raw; |sin|, |cos| <= 2^30:
                // the rotated offsets (Q.46) stay below 2^55, their Q16
                // roundings below 2^25 and the squared distance below 2^51.
                let dx = (i64::from(i) << 16).saturating_sub(cx);
                let du = cs.wrapping_mul(dx).wrapping_add(sn.wrapping_mul(dy));
                let dv = cs.wrapping_mul(dy).wrapping_sub(sn.wrapping_mul(dx));
                let (u16, v16) = (
                    du.wrapping_add(1 << 29) >> 30,
                    dv.wrapping_add(1 << 29) >> 30,
                );
                let r2 = u16.wrapping_mul(u16).wrapping_add(v16.wrapping_mul(v16));
                let bin = bin_of(r2.unsigned_abs(), guess);
                guess = Some(bin);
                let b = usize::try_from(bin).unwrap_or(usize::MAX);
                if b >= nb {
                    continue;
                }
                // The sector pattern's white share (Q.30 distances, the
                // grid's exact half-plane coverages), rounded to Q15.
                let a = rot.cover_bits(du.wrapping_add(1 << 15) >> 16);
                let c = rot.cover_bits(dv.wrapping_add(1 << 15) >> 16);
                let ws = rot.white_share(a, c).clamp(0, ONE_Q30);
                let ws = ws.wrapping_add(1 << 14) >> 15;
                // Bin b's own sums sit at b + 1 until the prefix pass.
                if let Some(bin) = prof.cum.get_mut(b.wrapping_add(1)) {
                    bin.add(ws, i64::from(o));
                }
            }
        });
        for k in 1..=MAX_BINS {
            let (Some(&prev), Some(cur)) = (prof.cum.get(k.wrapping_sub(1)), prof.cum.get(k))
            else {
                continue;
            };
            let sum = cur.plus(&prev);
            if let Some(c) = prof.cum.get_mut(k) {
                *c = sum;
            }
        }
        prof
    }

    /// The best semi-axis on one wedge, on its radial profile: the coarse
    /// ladder, then the five fine rungs around the best coarse rung (the
    /// smallest rung when none fits, so that the work is the same). Raw
    /// [`Length`] of the half diameter, `None` when no fine rung fitted.
    fn axis(&mut self, l: &Ladder, wedge: Wedge, rot: &Rotation) -> Option<i64> {
        let rows = self.wedge_rows(wedge);
        let prof = self.profile(l, &rows, rot);
        let mut coarse: Option<(i64, i64)> = None;
        let mut d = l.d0;
        for _ in (0..MAX_RUNGS).take(l.rungs) {
            if let Some(fit) = fit_sums(&prof.sums(d >> 1), 0) {
                if coarse.is_none_or(|(b, _)| fit.r2 > b) {
                    coarse = Some((fit.r2, d));
                }
            }
            d = times(d, l.coarse);
        }
        let dc = coarse.map_or(l.d0, |(_, d)| d);
        let mut best: Option<(i64, i64)> = None;
        for r in l.fine {
            let d = times(dc, r);
            if let Some(fit) = fit_sums(&prof.sums(d >> 1), 0) {
                if best.is_none_or(|(b, _)| fit.r2 > b) {
                    best = Some((fit.r2, d));
                }
            }
        }
        best.map(|(_, d)| d >> 1)
    }
}

/// The scale ladder at the grid's position and angle.
///
/// # Errors
/// [`Error::BadConfig`] as [`Ladder::new`] (before any work);
/// [`Error::NoFit`] when, after all the work, a wedge or the whole mask
/// found no rung that fits or the fitted contrast is below `1e-3` of full
/// scale.
///
/// # Work bound
/// Exactly [`scale_work`] evaluations.
pub fn search_scale<W: Window>(
    win: &W,
    seed: &ScaleSeed,
    cfg: &ScaleConfig,
) -> Result<Start, Error> {
    let l = Ladder::new(cfg)?;
    let (sn, cs) = sin_cos_fine(seed.theta);
    let round = |c: Coord| {
        c.saturating_add(Coord::lit("0.5"))
            .floor()
            .to_num::<i32>()
            .saturating_sub(l.half)
    };
    let mut s = Scorer {
        win,
        seed,
        sc: (i64::from(sn.to_bits()), i64::from(cs.to_bits())),
        x0: round(seed.x),
        y0: round(seed.y),
        side: usize::try_from(l.box_side()).unwrap_or(0).min(MAX_SIDE),
        work: WorkCount::default(),
    };
    let rot = Rotation::from_normal(s.sc.1, s.sc.0);
    let sx = s.axis(&l, Wedge::U, &rot);
    let sy = s.axis(&l, Wedge::V, &rot);
    let all = s.wedge_rows(Wedge::All);
    let fit = s.score(sx.unwrap_or(l.d0 >> 1), sy.unwrap_or(l.d0 >> 1), &all);
    let (Some(sx), Some(sy), Some(fit)) = (sx, sy, fit) else {
        return Err(Error::NoFit);
    };
    let y_max = 255i64 << 22;
    let yb = fit.off.clamp(0, y_max);
    let yw = fit.off.saturating_add(fit.gain).clamp(0, y_max);
    if yw.saturating_sub(yb) < MIN_CONTRAST_LEVEL {
        return Err(Error::NoFit);
    }
    let l2 = div_round(
        i128::try_from(isqrt_u128((fit.ss.max(0) as u128) << 10)).unwrap_or(i128::MAX),
        255,
    );
    let bits = |v: i64| v.clamp(i64::from(i32::MIN), i64::from(i32::MAX)) as i32;
    Ok(Start {
        params: Params {
            pose: Pose {
                x: seed.x,
                y: seed.y,
                theta: seed.theta,
                sx: Length::from_bits(bits(sx)),
                sy: Length::from_bits(bits(sy)),
            },
            contrast: Contrast {
                xb: Cover::ZERO,
                yb: Level::from_bits(bits(yb)),
                xw: Cover::ONE,
                yw: Level::from_bits(bits(yw)),
            },
        },
        l2: L2::from_bits(u32::try_from(l2.max(0)).unwrap_or(u32::MAX)),
        r2: Ratio::from_bits(bits(fit.r2)),
        ring: Ratio::from_bits(bits(fit.ring)),
        work: s.work,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    extern crate std;

    #[test]
    fn ladder_of_the_protocol() {
        let cfg = ScaleConfig::for_diameters(Length::lit("24"), Length::lit("48"));
        let l = Ladder::new(&cfg).unwrap();
        // The reference: ceil(ln(52.8 / 21.6) / (3 ln 1.02)) + 1 = 17 from
        // 0.9 d_min, and 7 below it.
        assert_eq!(l.rungs(), 24);
        // The lowest rung: 0.9 d_min / 1.02^21, to a few LSB.
        let lo = Length::from_bits(i32::try_from(l.d0).unwrap()).to_num::<f64>();
        assert!((lo - 21.6 / 1.02f64.powi(21)).abs() < 1e-4, "{lo}");
        assert_eq!(l.evaluations(), 3);
        let w = scale_work(&cfg).unwrap();
        assert_eq!(w.model_evals, 3);
        // Per wedge the profile over the box; the start's fit on all of it.
        let side = l.box_side();
        assert_eq!(w.pixel_visits, 3 * side * side);
        // The top coarse rung reaches 1.1 d_max = 52.8 px, the largest fine
        // rung 1.02^2 beyond; its mask's bins (1.3 s - sqrt(2)/2 px, four
        // per px) fit the profile, and the box holds them.
        assert!(l.top >= 54 << 16 && l.top < 60 << 16, "{}", l.top);
        let nb = Ladder::bins_inside(l.top >> 1);
        assert_eq!(
            nb,
            ((1.3 * (l.top >> 1) as f64 / 65536.0 - 0.5f64.sqrt()) * 4.0) as usize
        );
        assert!(nb <= MAX_BINS && nb / 4 < l.half as usize);
        assert_eq!(Ladder::bins_inside(0), 0);
        assert_eq!(Ladder::bins_inside(i64::from(i32::MAX)), MAX_BINS);
        assert!(Ladder::new(&ScaleConfig {
            ratio: LengthRatio::ONE,
            ..cfg
        })
        .is_err());
        assert!(Ladder::new(&ScaleConfig::for_diameters(
            Length::lit("4"),
            Length::lit("8")
        ))
        .is_err());
    }
    /// A window of the firmware's own model (8-bit `C(m)`), noise added by a
    /// fixed generator.
    struct Img {
        px: [[u8; 96]; 96],
    }

    impl Window for Img {
        fn sample(&self, x: i32, y: i32) -> Option<crate::format::Sample> {
            let row = self.px.get(usize::try_from(y).ok()?)?;
            row.get(usize::try_from(x).ok()?).copied()
        }
    }

    fn render(pose: &Pose, noise: u64) -> Img {
        let f = MarkerFrame::new(pose).unwrap();
        let mut rng = crate::rng::Xorshift64::new(0x0b5e_55ed ^ noise);
        let mut px = [[0u8; 96]; 96];
        for (j, row) in px.iter_mut().enumerate() {
            for (i, v) in row.iter_mut().enumerate() {
                let m = f.white_raw(i as i32, j as i32) as f64 / (1u64 << 30) as f64;
                let e = if noise > 0 {
                    (rng.step() % 41) as f64 - 20.0
                } else {
                    0.0
                };
                *v = (30.0 + 190.0 * m + e).round().clamp(0.0, 255.0) as u8;
            }
        }
        Img { px }
    }

    fn scorer<'a>(img: &'a Img, seed: &'a ScaleSeed, l: &Ladder) -> Scorer<'a, Img> {
        let (sn, cs) = sin_cos_fine(seed.theta);
        let round = |c: Coord| c.saturating_add(Coord::lit("0.5")).floor().to_num::<i32>() - l.half;
        Scorer {
            win: img,
            seed,
            sc: (i64::from(sn.to_bits()), i64::from(cs.to_bits())),
            x0: round(seed.x),
            y0: round(seed.y),
            side: usize::try_from(l.box_side()).unwrap().min(MAX_SIDE),
            work: WorkCount::default(),
        }
    }

    /// The scale seed at a pose's centre and angle.
    fn seed_of(p: &Pose) -> ScaleSeed {
        ScaleSeed {
            x: p.x,
            y: p.y,
            theta: p.theta,
        }
    }

    /// The radial profile of one wedge, as `axis` builds it.
    fn profile_of(sc: &mut Scorer<'_, Img>, l: &Ladder, wedge: Wedge) -> Profile {
        let rot = Rotation::from_normal(sc.sc.1, sc.sc.0);
        let rows = sc.wedge_rows(wedge);
        sc.profile(l, &rows, &rot)
    }

    /// The stepped bin is the square root's, from any guess.
    #[test]
    fn stepped_bins_are_the_square_roots() {
        let mut rng = crate::rng::Xorshift64::new(0xb1b5);
        for case in 0..200_000u32 {
            let r2 = match case % 4 {
                0 => rng.step() % (1 << 51),
                1 => rng.step() % (1 << 40),
                // On a bin boundary or next to it.
                _ => {
                    let k = (rng.step() % 4096) << BIN_SHIFT;
                    (k * k).wrapping_add(rng.step() % 3).wrapping_sub(1) % (1 << 51)
                }
            };
            let want = isqrt_u64(r2) >> BIN_SHIFT;
            assert_eq!(bin_of(r2, None), want);
            let off = (rng.step() % 15) as i64 - 7;
            let guess = (want as i64 + off).max(0) as u64;
            assert_eq!(bin_of(r2, Some(guess)), want, "{r2} from {guess}");
        }
    }

    /// A coarse rung's sums from the profile are those of a per-pixel scan
    /// of its binned model (`w = h1 ws + h2` at the pixel's bin centre over
    /// the bins inside the rung's mask), bit for bit: the bins only regroup
    /// exact integer sums.
    #[test]
    fn profile_sums_equal_the_per_pixel_binned_model() {
        let cfg = ScaleConfig::for_diameters(Length::lit("24"), Length::lit("48"));
        let l = Ladder::new(&cfg).unwrap();
        let mut rng = crate::rng::Xorshift64::new(0x9a0f);
        for case in 0..12u64 {
            let pose = Pose {
                x: Coord::from_bits((44 << 16) + (rng.step() % (8 << 16)) as i32),
                y: Coord::from_bits((44 << 16) + (rng.step() % (8 << 16)) as i32),
                theta: FineAngle(rng.step() as u32),
                sx: Length::from_bits((11 << 16) + (rng.step() % (14 << 16)) as i32),
                sy: Length::from_bits((11 << 16) + (rng.step() % (14 << 16)) as i32),
            };
            let img = render(&pose, case);
            let seed = seed_of(&pose);
            let mut sc = scorer(&img, &seed, &l);
            let rot = Rotation::from_normal(sc.sc.1, sc.sc.0);
            for wedge in [Wedge::U, Wedge::V] {
                let prof = profile_of(&mut sc, &l, wedge);
                let mut d = l.d0;
                for _ in 0..l.rungs {
                    let s = d >> 1;
                    let e1 = mul_shr(s, R_SECTOR_Q30, 30);
                    let nb = Ladder::bins_inside(s);
                    let mut want = Sums::default();
                    sc.each_kept(l.top >> 1, wedge, |i, j| {
                        let Some(o) = img.sample(i, j) else { return };
                        let (sn, cs) = sc.sc;
                        let dx = (i64::from(i) << 16) - i64::from(seed.x.to_bits());
                        let dy = (i64::from(j) << 16) - i64::from(seed.y.to_bits());
                        let du = cs * dx + sn * dy;
                        let dv = cs * dy - sn * dx;
                        let (u, v) = ((du + (1 << 29)) >> 30, (dv + (1 << 29)) >> 30);
                        let rho = isqrt_u64((u * u + v * v) as u64) as i64;
                        let b = (rho >> BIN_SHIFT) as usize;
                        if b >= nb {
                            return;
                        }
                        let a = rot.cover_bits((du + (1 << 15)) >> 16);
                        let c = rot.cover_bits((dv + (1 << 15)) >> 16);
                        let ws = (rot.white_share(a, c).clamp(0, ONE_Q30) + (1 << 14)) >> 15;
                        let rc = ((b as i64) << BIN_SHIFT) + (1 << (BIN_SHIFT - 1));
                        let (h1, h2) = ramps(rc, e1, s);
                        let w = h1 * ws + (h2 << 15);
                        let o = i64::from(o);
                        want.n += 1;
                        want.sw += w;
                        want.so += o;
                        want.sww += i128::from(w) * i128::from(w);
                        want.swo += w * o;
                        want.soo += o * o;
                    });
                    // The smallest rungs (0.59 d_min) hold some 60 wedge
                    // pixels, the others more than 100.
                    assert!(want.n > 50, "case {case}: {want:?}");
                    assert_eq!(prof.sums(s), want, "case {case} {wedge:?} rung {d}");
                    d = times(d, l.coarse);
                }
            }
        }
    }

    /// On a marker of the model the profile's best coarse rung lies within
    /// one coarse step (6 %) of the true semi-axis of its wedge, and the
    /// search's start within a fine step (2 %) of both, with and without
    /// noise.
    #[test]
    fn profile_ladder_finds_the_semi_axes() {
        let cfg = ScaleConfig::for_diameters(Length::lit("24"), Length::lit("48"));
        let l = Ladder::new(&cfg).unwrap();
        let mut rng = crate::rng::Xorshift64::new(0x51de);
        let mut worst: f64 = 0.0;
        for case in 0..24u64 {
            // Semi-axes 12..24 px and aspects 0.9..1.1: inside the ladder's
            // 10.8..26.4 px.
            let s0 = 12.0 + (rng.step() % 1200) as f64 / 100.0;
            let aspect = 0.9 + (rng.step() % 21) as f64 / 100.0;
            let pose = Pose {
                x: Coord::from_num(47.0 + (rng.step() % 100) as f64 / 100.0),
                y: Coord::from_num(47.0 + (rng.step() % 100) as f64 / 100.0),
                theta: FineAngle(rng.step() as u32),
                sx: Length::from_num(s0),
                sy: Length::from_num(s0 * aspect),
            };
            let img = render(&pose, case % 2);
            let seed = seed_of(&pose);
            let mut sc = scorer(&img, &seed, &l);
            for (wedge, truth) in [(Wedge::U, pose.sx), (Wedge::V, pose.sy)] {
                let prof = profile_of(&mut sc, &l, wedge);
                let (mut best, mut d) = (None::<(i64, i64)>, l.d0);
                for _ in 0..l.rungs {
                    if let Some(f) = fit_sums(&prof.sums(d >> 1), 0) {
                        if best.is_none_or(|(b, _)| f.r2 > b) {
                            best = Some((f.r2, d));
                        }
                    }
                    d = times(d, l.coarse);
                }
                let got = (best.unwrap().1 >> 1) as f64 / 65536.0;
                let rel = got / truth.to_num::<f64>() - 1.0;
                assert!(
                    rel.abs() < 0.062,
                    "case {case} {wedge:?}: {got} for {truth}"
                );
            }
            let st = search_scale(&img, &seed, &cfg).unwrap();
            for (got, truth) in [(st.params.pose.sx, pose.sx), (st.params.pose.sy, pose.sy)] {
                let rel = got.to_num::<f64>() / truth.to_num::<f64>() - 1.0;
                worst = worst.max(rel.abs());
                assert!(rel.abs() < 0.021, "case {case}: {got} for {truth}");
            }
        }
        std::eprintln!("worst start semi-axis error {worst:.4}");
    }

    /// No samples: the span test needs the geometry only.
    struct Blank;

    impl Window for Blank {
        fn sample(&self, _: i32, _: i32) -> Option<crate::format::Sample> {
            None
        }
    }

    #[test]
    fn spans_visit_the_pixels_of_the_per_pixel_test() {
        let cfg = ScaleConfig::for_diameters(Length::lit("24"), Length::lit("48"));
        let l = Ladder::new(&cfg).unwrap();
        let side = usize::try_from(l.box_side()).unwrap();
        let mut rng = crate::rng::Xorshift64::new(0x5ca1e);
        let mut below = |m: u64| rng.step() % m;
        let (mut apexes, mut kept) = (0u32, 0u64);
        for case in 0..4000u64 {
            // Angles: random, or multiples of 45 degrees and their
            // neighbours (steps of zero and edges along the rows).
            let theta = if case % 4 == 0 {
                FineAngle(
                    ((below(8) as u32) << 29)
                        .wrapping_add(below(3) as u32)
                        .wrapping_sub(1),
                )
            } else {
                FineAngle(below(1 << 32) as u32)
            };
            // Seeds: random, on a pixel centre (the apex is a pixel) or on
            // a pixel corner.
            let mut coord = || {
                let c = (40i32 << 16).wrapping_add(below(120 << 16) as i32);
                match below(3) {
                    0 => c & !0xffff,
                    1 => (c & !0xffff) | 0x8000,
                    _ => c,
                }
            };
            let seed = ScaleSeed {
                x: Coord::from_bits(coord()),
                y: Coord::from_bits(coord()),
                theta,
            };
            let (sn, cs) = sin_cos_fine(theta);
            // The box as search_scale places it, sometimes shifted (the
            // ranges clipped by the box).
            let shift = |c: Coord, k: u64| {
                let s = if k % 2 == 0 {
                    k as i32 / 2 % 40 - 20
                } else {
                    0
                };
                c.saturating_add(Coord::lit("0.5")).floor().to_num::<i32>() - l.half + s
            };
            let (kx, ky) = (below(80), below(80));
            let scorer = Scorer {
                win: &Blank,
                seed: &seed,
                sc: (i64::from(sn.to_bits()), i64::from(cs.to_bits())),
                x0: shift(seed.x, kx),
                y0: shift(seed.y, ky),
                side,
                work: WorkCount::default(),
            };
            // Semi-axes from below the ladder to beyond it.
            let s = (l.d0 >> 2) + below((l.d0 as u64) * 3) as i64;
            for wedge in [Wedge::U, Wedge::V, Wedge::All] {
                let mut new = [[0u8; MAX_SIDE]; MAX_SIDE];
                let mut old = [[0u8; MAX_SIDE]; MAX_SIDE];
                let at = |i: i32, j: i32| {
                    (
                        usize::try_from(j - scorer.y0).unwrap(),
                        usize::try_from(i - scorer.x0).unwrap(),
                    )
                };
                scorer.each_kept(s, wedge, |i, j| {
                    let (r, c) = at(i, j);
                    new[r][c] += 1;
                });
                scorer.each_kept_ref(s, wedge, |i, j| {
                    let (r, c) = at(i, j);
                    old[r][c] += 1;
                    kept += 1;
                    if wedge != Wedge::All
                        && i64::from(i) << 16 == i64::from(seed.x.to_bits())
                        && i64::from(j) << 16 == i64::from(seed.y.to_bits())
                    {
                        apexes += 1;
                    }
                });
                assert!(new == old, "case {case} {wedge:?}");
            }
        }
        // The apex pixel (in both half cones) was met, and many others.
        assert!(apexes > 100, "{apexes}");
        assert!(kept > 4_000_000, "{kept}");
    }
}
