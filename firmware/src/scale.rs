//! The scale search: a bounded exhaustive ladder of marker diameters at the
//! grid's position and orientation, in fixed point; the counterpart of
//! `host::reference::grid::search_scale`.
//!
//! The full model (ring and quiet zone included) is scored on a geometric
//! ladder of diameters from `0.9 d_min` to `1.1 d_max`, with the contrast
//! fitted by linear least squares per rung. The ladder is searched twice: on
//! the pixels of a wedge of half-angle 25 degrees around the marker `u` axis
//! (where the ring edge lies at `sx`) and around the `v` axis (`sy`), so
//! that a foreshortened marker starts near its shape. Each search is coarse
//! to fine: rungs `ratio^3` apart over the whole range, then the rungs
//! `ratio^-2, ratio^-1, ratio, ratio^2` around the best coarse rung; the rung
//! whose model explains the largest share of its pixels' variance wins (the
//! highest `r2 = 1 - SS / SST`, the first of equals). The share, not the
//! mean squared residual: the grid's angle is up to 10 degrees off, and on
//! a foreshortened marker the residual of the sector edges at the right
//! rung can exceed that of a rung so large that its wedge holds mostly flat
//! background (small residual, nothing explained), which the mean squared
//! residual preferred (4 of 80 markers lost at `sy / sx` down to 0.5 in the
//! robustness scenes, 0 with `r2`). Every
//! rung is scored on the checkerboard half of the wedge's pixels (`i + j`
//! even): the Monte Carlo and the robustness scenes give the same errors as
//! with every pixel, for half the work. The coarse rungs from twice the
//! smallest diameter on take the quarter lattice (`i` and `j` even): a rung
//! discriminates by its edge pixels, whose number grows with its diameter,
//! and those rungs keep at least as many as the smallest one has on its
//! half. A last evaluation on the whole mask, every pixel, gives the
//! start's contrast, `l2` and `r2`.
//!
//! # Arithmetic
//! Rung diameters are [`Length`]s, each the previous times the ratio
//! ([`LengthRatio`], Q2.30), rounded to nearest. Per rung, over the fit
//! pixels of its wedge (square inside the mask, sample present), `i128`
//! sums of `w` ([`Cover`]), `w^2`, `o` (the sample), `w o`, `o^2`; the gain
//! `S_wo / S_ww` is a [`Level`] per unit coverage, `n SS = (S_oo - gain
//! S_wo) / n` and `r2 = 1 - n SS / S_oo` a [`Ratio`] (`S_ab = n sum(ab) -
//! sum(a) sum(b)`); no rounding before those divisions.
//!
//! # Work bound
//! Every rung visits the same box of pixels, fixed by the configuration
//! (centred on the seed, half side `ceil(1.3 s_top) + 1`, `s_top` half the
//! largest diameter the ladder can reach), the rungs its checkerboard half
//! or quarter lattice, fixed per rung by the configuration: exactly
//! [`scale_work`] model evaluations, whatever the pixels hold;
//! a visit computes the white share (fast or exact path, [`crate::model`])
//! unless the rung's wedge leaves the pixel out.

use crate::capture::{RowReader, Window};
use crate::error::Error;
use crate::format::{sin_cos_fine, Coord, Cover, FineAngle, Length, LengthRatio, Level, Ratio, L2};
use crate::model::{
    div_round, isqrt_u128, mul_shr, sat64, Contrast, Fast, MarkerFrame, Params, Pose, ONE_Q30,
    R_MASK_Q30, S_MIN,
};
use crate::refine::{mask_range, Regions, WorkCount};

/// Most coarse rungs a ladder may have.
pub const MAX_RUNGS: usize = 64;
/// Largest box side, pixels.
pub const MAX_SIDE: usize = 160;
/// Fewest fit pixels a rung needs (the reference's 20).
pub const MIN_RUNG_PIXELS: i128 = 20;
/// `tan(25 deg)` with 30 fraction bits: the half-angle of the wedges.
const TAN_WEDGE_Q30_I64: i64 = 500_694_035;
/// `0.9` and `1.1` with 30 fraction bits (the ladder's ends).
const LADDER_LO_Q30: i64 = 966_367_642;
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
    /// `ratio^-2, ratio^-1, ratio, ratio^2`.
    coarse: i64,
    fine: [i64; 4],
    /// The first coarse rung scored on the quarter lattice: the first at
    /// least twice the smallest (`coarse^k >= 2`).
    quarter_from: usize,
    /// Half the box side, px.
    half: i32,
}

/// Which of a wedge's pixels a rung is scored on (by frame parity).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Density {
    /// Every pixel.
    Full,
    /// The checkerboard half, `i + j` even.
    Half,
    /// The quarter lattice, `i` and `j` even.
    Quarter,
}

impl Density {
    /// Whether pixel `(i, j)` is one of this density's.
    fn holds(self, i: i32, j: i32) -> bool {
        match self {
            Density::Full => true,
            Density::Half => (i ^ j) & 1 == 0,
            Density::Quarter => (i | j) & 1 == 0,
        }
    }

    /// The most pixels of a `side x side` box it can hold.
    fn visits(self, side: u32) -> u32 {
        let full = side.saturating_mul(side);
        match self {
            Density::Full => full,
            Density::Half => full.div_ceil(2),
            Density::Quarter => side.div_ceil(2).saturating_mul(side.div_ceil(2)),
        }
    }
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
    /// At most [`MAX_RUNGS`] multiplications.
    pub fn new(cfg: &ScaleConfig) -> Result<Self, Error> {
        let r = i64::from(cfg.ratio.to_bits());
        if r <= ONE_Q30 || r > ONE_Q30 + (ONE_Q30 >> 1) || cfg.d_max < cfg.d_min {
            return Err(Error::BadConfig);
        }
        let d0 = times(i64::from(cfg.d_min.to_bits()), LADDER_LO_Q30);
        let d1 = times(i64::from(cfg.d_max.to_bits()), LADDER_HI_Q30);
        if d0 < i64::from(S_MIN.to_bits()) << 1 {
            return Err(Error::BadConfig);
        }
        let r2 = times(r, r);
        let coarse = times(r2, r);
        let inv = sat64(div_round(1i128 << 60, i128::from(r)));
        let fine = [times(inv, inv), inv, r, r2];
        // Rungs d0 coarse^k, k = 0..rungs, the last the first at or above d1;
        // from the first at least 2 d0 on, the quarter lattice.
        let (mut d, mut rungs, mut quarter_from) = (d0, 1usize, MAX_RUNGS);
        for k in 0..MAX_RUNGS {
            if d >= d0.saturating_mul(2) {
                quarter_from = quarter_from.min(k);
            }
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
            quarter_from,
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

    /// Model evaluations of one search: `2 (rungs + 4) + 1` (per wedge the
    /// coarse rungs and 4 fine ones; then the whole mask).
    ///
    /// # Work bound
    /// Constant.
    pub fn evaluations(&self) -> u32 {
        u32::try_from(
            self.rungs
                .saturating_add(4)
                .saturating_mul(2)
                .saturating_add(1),
        )
        .unwrap_or(u32::MAX)
    }

    /// The density coarse rung `k` is scored on.
    fn coarse_density(&self, k: usize) -> Density {
        if k >= self.quarter_from {
            Density::Quarter
        } else {
            Density::Half
        }
    }

    /// Pixel visits of one search, per wedge: for each coarse rung below
    /// twice the smallest and each fine rung, the box's checkerboard half
    /// (`ceil(side^2 / 2)`, the most a box can hold of either parity); for
    /// each coarse rung from there on, its quarter lattice
    /// (`ceil(side / 2)^2`); then the box (`side^2`) for the last
    /// evaluation.
    ///
    /// # Work bound
    /// Constant: at most [`MAX_RUNGS`] additions.
    pub fn pixel_visits(&self) -> u32 {
        let side = self.box_side();
        let mut wedge = Density::Half.visits(side).saturating_mul(4);
        for k in (0..MAX_RUNGS).take(self.rungs) {
            wedge = wedge.saturating_add(self.coarse_density(k).visits(side));
        }
        wedge
            .saturating_mul(2)
            .saturating_add(Density::Full.visits(side))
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

    /// Fit rung `(sx, sy)` (raw [`Length`]) over the wedge of `rows`, on
    /// its pixels of `density`; `None` when fewer than [`MIN_RUNG_PIXELS`]
    /// pixels, no variance of the model or no positive gain.
    ///
    /// # Work bound
    /// One model evaluation over the box's pixels of `density`.
    fn score(
        &mut self,
        sx: i64,
        sy: i64,
        rows: &WedgeRows,
        density: Density,
        regions: bool,
    ) -> Option<RungFit> {
        let side = u32::try_from(self.side).unwrap_or(0);
        self.work.model_evals = self.work.model_evals.saturating_add(1);
        self.work.pixel_visits = self.work.pixel_visits.saturating_add(density.visits(side));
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
            if density == Density::Quarter && j & 1 != 0 {
                // No pixel of an odd row is on the quarter lattice.
                return;
            }
            // Along the run the pixel centres step exactly and the fast
            // paths classify them, as `white_inside_raw` does first; the
            // other pixels take it.
            let mut row = f.row_centres(i0, j, len);
            let samples = RowReader::new(win, j);
            for k in 0..len.min(MAX_SIDE) {
                // k < MAX_SIDE: cannot wrap.
                let i = i0.wrapping_add(k as i32);
                // Every centre is stepped; the other pixels are skipped.
                let q = row.as_mut().map(|rc| rc.next_centre());
                if !density.holds(i, j) {
                    continue;
                }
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
                        if regions {
                            let ring = q.is_some_and(|q| f.clear_outside_sectors(q));
                            reg.add(ring, white, i64::from(o));
                        }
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
        let (n, sw, so, swo, soo) = (
            i128::from(n),
            i128::from(sw),
            i128::from(so),
            i128::from(swo),
            i128::from(soo),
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
            ring: if regions { reg.ring_contrast() } else { 0 },
            r2: sat64(r2),
            off: sat64(off),
            gain: sat64(gain),
        })
    }

    /// The best semi-axis on one wedge, on its checkerboard half of the
    /// pixels: coarse ladder, then fine around the best coarse rung (the
    /// smallest rung when none fits, so that the work is the same). Raw
    /// [`Length`] of the half diameter, `None` when no rung fitted.
    fn axis(&mut self, l: &Ladder, wedge: Wedge) -> Option<i64> {
        let mut best: Option<(i64, i64)> = None;
        let rows = self.wedge_rows(wedge);
        let better = |s: &mut Self, best: &mut Option<(i64, i64)>, d: i64, density: Density| {
            if let Some(fit) = s.score(d >> 1, d >> 1, &rows, density, false) {
                if best.is_none_or(|(b, _)| fit.r2 > b) {
                    *best = Some((fit.r2, d));
                }
            }
        };
        let mut d = l.d0;
        for k in (0..MAX_RUNGS).take(l.rungs) {
            better(self, &mut best, d, l.coarse_density(k));
            d = times(d, l.coarse);
        }
        let dc = best.map_or(l.d0, |(_, d)| d);
        for r in l.fine {
            better(self, &mut best, times(dc, r), Density::Half);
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
    let sx = s.axis(&l, Wedge::U);
    let sy = s.axis(&l, Wedge::V);
    let all = s.wedge_rows(Wedge::All);
    let fit = s.score(
        sx.unwrap_or(l.d0 >> 1),
        sy.unwrap_or(l.d0 >> 1),
        &all,
        Density::Full,
        true,
    );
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

    #[test]
    fn ladder_of_the_protocol() {
        let cfg = ScaleConfig::for_diameters(Length::lit("24"), Length::lit("48"));
        let l = Ladder::new(&cfg).unwrap();
        // The reference: ceil(ln(52.8 / 21.6) / (3 ln 1.02)) + 1 = 17.
        assert_eq!(l.rungs(), 17);
        assert_eq!(l.evaluations(), 43);
        let w = scale_work(&cfg).unwrap();
        assert_eq!(w.model_evals, 43);
        // Per wedge 12 coarse and 4 fine rungs on half the box, the 5
        // coarse rungs from 44.1 px (twice 21.6 px) on its quarter lattice;
        // the start's fit on all of it.
        assert_eq!(l.quarter_from, 12);
        let side = l.box_side();
        let quarter = side.div_ceil(2) * side.div_ceil(2);
        assert_eq!(
            w.pixel_visits,
            2 * (16 * (side * side).div_ceil(2) + 5 * quarter) + side * side
        );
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
