//! Stage 3b, junction: the sectors' crossing fitted on its own, in fixed
//! point; the counterpart of `quadmark_host::reference::junction`.
//!
//! MARKER.md §2 defines the position as the image of the junction of the
//! four sectors. The refinement's affine model draws the ring, the sector
//! disk and the sector lines around one centre; a real camera sees a tilted
//! marker in perspective, where the ring's ellipse is centred away from the
//! junction's image (0.2–0.5 px at 20–35 degrees of tilt) and the sector
//! lines no longer cross at right angles. The affine fit then follows the
//! ring, which holds most of the edge pixels: in the robustness scenes its
//! position error grows from 0.007 px to 0.09 px (tilt up to 35 degrees) and
//! 0.13 px (55 degrees), and its angle from 0.05 to 2–5 degrees.
//!
//! Straight lines stay straight in perspective, so the junction's image is
//! the crossing of the two sector lines. This stage fits that crossing on
//! the pixels of a disk around the refined centre that lies well inside the
//! sector disk (radius [`JunctionConfig::radius`] of the smaller semi-axis,
//! minus a pixel's half diagonal, so that no pixel square meets the sector
//! circle): four parameters, the crossing `(x, y)`, the bisector `theta` of
//! the two lines and their shear `psi` (the first line's normal at `theta -
//! psi / 2`, the second's a quarter turn from `theta + psi / 2`); the
//! contrast curve stays the refinement's. A pixel's white share is `w = 1 -
//! a - b + 2ab`, with `a`, `b` the exact half-plane coverages of the two lines
//! (the grid's model, [`crate::grid`]), and its model value `C(w)`.
//!
//! Damped Gauss–Newton from the refined pose (`psi = 0`), a fixed number of
//! trials, each accepted only where it lowers the cost. The lines carry less
//! information about the position than the whole marker (about a fifth:
//! their standard error is 2–3 times the refinement's), so the crossing
//! replaces the refined centre only where the two differ significantly: a
//! Hausman test, `H = dc^T (V_lines - V_affine)^-1 dc` above
//! [`JunctionConfig::chi2_pos`] (13.8, the 0.1 % point of chi-squared with
//! two degrees of freedom), each variance floored at a fifth of the lines'
//! own. The bisector replaces the angle on its own test
//! ([`JunctionConfig::chi2_theta`], one degree of freedom). Either move also
//! needs the lines' own pixels to reject the refined pose: a likelihood
//! ratio, the drop of their squared residuals from the refined pose to the
//! crossing over the noise, above [`JunctionConfig::chi2_lr`] (18.5, the
//! 0.1 % point for four degrees of freedom). Its noise is the larger of the
//! edge pixels' residual variance (below) and the whole disk's at the
//! crossing, as an F statistic's denominator is the fitted model's own
//! misfit: where the crossing leaves the disk unexplained (a specular
//! highlight on the sectors, which the lines lean toward) its partial
//! improvement does not count as evidence. On markers the lines fit, the
//! edge pixels' variance is the larger (the disk's flat pixels' noise is
//! clipped by the curve: 0.1–0.4 of it on the robustness scenes), so
//! nothing else moves; under a highlight of 0.3 the mean position error
//! falls from 0.066 to 0.064 px (0.017 px with the stage off: the rest is
//! open work), under a spot of 0.3 of full scale added to the 8-bit values
//! from 0.090 to 0.058 px. The Hausman statistics alone
//! run heavier-tailed than chi-squared on markers that fit the affine model
//! (the variance of the difference is an approximation: on the paper
//! protocol at sigma 0.2, 0.7 % of the centres and 3.3 % of the angles
//! moved, some to a worse estimate); the likelihood ratio follows
//! chi-squared closely there (p99 11.2 against 13.3) and none of those
//! moves passes it, while under perspective it lies far above. Where a value
//! moves, its reported `std` is the lines' own. The noise of the
//! lines' covariance is the mean squared residual of the fit pixels that
//! an edge crosses (where the curve is linear: the flat pixels' noise is
//! clipped by the contrast curve and would understate it).
//!
//! # How far perspective moves it
//! A circle of image radius `s` tilted by `tau` from the line of sight
//! images as an ellipse of axes `s` and `s cos(tau)` whose centre lies
//! about `(s^2 / f) sin(tau) cos(tau)` from the image of the circle's
//! centre (`f` the focal length in pixels): at most `(s / f) s sin(tau)`,
//! and `s sin(tau) = sqrt(s_max^2 - s_min^2)` from the refined semi-axes.
//! So the centre moves only within [`JunctionConfig::tilt_move`] times
//! that ([`TILT_MOVE`], 0.2, by default: a marker's semi-axis up to 0.2
//! `f`, 120 px at `f` = 600 px, 60 px for a wide-angle VGA lens of `f` =
//! 300). A round marker has no perspective offset to correct, and what
//! moves its crossing is something else: a specular highlight on the
//! sectors (the lines lean toward it), a shadow edge across the centre, or
//! heavy noise. Measured on the robustness scenes (fixed engine, 10
//! frames), the move over `sqrt(s_max^2 - s_min^2)` of the moves that pass
//! the tests: under a tilt up to 35 degrees median 0.015, p90 0.032,
//! largest 0.115 (more than the first-order `s / f` of about 0.04 there:
//! the affine fit's centre is not only the ellipse's); under a highlight of
//! 0.3 on untilted markers median 0.116, 0.044–0.48. With the bound (both
//! engines): the highlight scene's mean position error 0.0644 -> 0.0558 px
//! (f64 0.0638 -> 0.0544), noise sigma 0.3 0.0491 -> 0.0463 px and its
//! largest error 0.296 -> 0.140 px (a move of the lines in the noise), a
//! shadow edge through the centres (a scratch scene: the light halved
//! beyond it) 0.244 -> 0.146 px; every tilted scene keeps its moves (the f64
//! engine loses one under a tilt and a highlight: 0.0807 -> 0.0818 px).
//! With 0.15 the highlight falls to 0.048 px, but the f64 engine refuses
//! one needed move in each of the two 35-degree scenes (largest error
//! 0.045 -> 0.165 px); with 0.08 to 0.028 px, with 2 of 62 moves at 35
//! degrees refused in the fixed engine (0.0189 -> 0.0220 px). The angle's
//! move is not bounded (the lines' shear under perspective is not a centre
//! offset).
//!
//! # Under a lens blur
//! Where the blur stage's fit wins ([`crate::pipeline`]), its centre is
//! the blurred affine model's, as far off the junction's image under a
//! tilt as the exact fit's, and the exact lines misfit the blurred
//! crossing. [`junction_blurred`] then fits the crossing on the blur
//! stage's fit with the blur stage's own lines: each line's share is
//! `Phi(d / w)` for the fitted footprint `w` ([`crate::normal_table`]),
//! the white share `1 - a - b + 2ab` as before (exact for perpendicular
//! lines under an isotropic Gaussian, whose blur of the product of two
//! half-planes is the product of the blurred half-planes), the tests the
//! same against the blur stage's `std`.
//!
//! # Arithmetic
//! Offsets from the crossing are [`Coord`] bits; their projections on the
//! line normals ([`Trig`], Q2.30) are rounded half up to Q.30 px, the
//! coverages and chords ([`crate::grid`]'s `Rotation::cover_and_chord`)
//! Q.30, the curve's value and slope raw [`crate::format::Level`].
//! Jacobian units: `2^7` [`Coord`] LSB (`2^-9` px) for `x`, `y`, `2^17`
//! [`FineAngle`] LSB (`pi 2^-15` rad) for `theta` and `psi`. The normal
//! equations are sums of [`prod_acc`](crate::refine) products (raw
//! [`crate::format::NormAcc`]) and are solved by the refinement's scaled
//! LDL^T ([`crate::refine`]), saturating throughout; the rows whose
//! entries and residual lie below `2^31` are summed apart with wrapping
//! operations that cannot wrap (at most `2^15` pixels of at most `2^48`
//! each) and added to the saturating sums once per pass, the same bits.
//!
//! # Work bound
//! [`junction_work`]: `iters + 1` passes over a box of side `2 half + 1`
//! whatever the pixels, `half` fixed by the configuration.

use crate::capture::{RowReader, Window};
use crate::format::{sin_cos_fine, Coord, Degrees, FineAngle, Length, Trig};
use crate::grid::Rotation;
use crate::model::{isqrt_u128, mul_shr, sat64, shr_round, Curve, ONE_Q30};
use crate::normal_table::normal;
use crate::refine::{
    bits32, prod_acc, scale_system, stat8, symmetrize, system_covariance, system_step, Fit,
    WorkCount, WrapSums, WRAP_PIXELS,
};

/// Parameters of the junction fit.
const K: usize = 4;
/// Jacobian units, log2 of raw LSB: `x`, `y` ([`Coord`]), `theta`, `psi`
/// ([`FineAngle`]).
const UNIT: [u32; K] = [7, 7, 17, 17];
/// Largest step per trial, raw LSB: 1 px, 0.1 rad (2^32 LSB = pi rad).
const CAP: [i64; K] = [1 << 16, 1 << 16, 136_719_316, 136_719_316];
/// Largest shear, [`FineAngle`] LSB: 30 degrees.
const PSI_MAX: i64 = 715_827_883;
/// Fewest edge pixels for a result.
const MIN_EDGE: u32 = 16;
/// The default [`JunctionConfig::tilt_move`]: the farthest the centre may
/// move, per pixel of `sqrt(s_max^2 - s_min^2)` of the refined pose (module
/// docs, *How far perspective moves it*), 0.2.
pub const TILT_MOVE: Length = Length::lit("0.2");
/// Damping: start, after an accepted step (times 5/16), after a rejected
/// one (times 10), raw [`crate::format::NormMat`] (`2^40` is one).
const LAMBDA_START: i64 = 1 << 30;
const LAMBDA_MIN: i64 = 1 << 20;
const LAMBDA_MAX: i64 = 1 << 56;
/// `pi 2^-15` (the angle unit in radians) with 45 fraction bits:
/// `round(pi 2^30)`.
const ANGLE_UNIT_Q45: i64 = 3_373_259_426;

/// Settings of the junction stage.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct JunctionConfig {
    /// Gauss–Newton trials (0: the stage is off and changes nothing).
    pub iters: u8,
    /// Radius of the fit disk as a share of the smaller semi-axis (0.55: the
    /// sector circle at 0.70 stays more than a pixel's half diagonal away
    /// down to 16 px markers).
    pub radius: Length,
    /// Half side of the pixel box, px: `ceil(radius s_max) + 1`; the box
    /// bounds the work, the disk is clipped to it.
    pub half: u16,
    /// Hausman threshold of the position (two degrees of freedom).
    pub chi2_pos: Length,
    /// Hausman threshold of the angle (one degree of freedom).
    pub chi2_theta: Length,
    /// Likelihood-ratio threshold on the lines' own pixels: how much better
    /// the crossing explains them than the refined pose does (four degrees
    /// of freedom), required for either move.
    pub chi2_lr: Length,
    /// Largest move of the centre from the refined one, px (a perspective
    /// offset stays below a pixel for markers up to 100 px at a tilt of 60
    /// degrees and f = 600 px).
    pub max_move: Length,
    /// The farthest the centre may move per pixel of `sqrt(s_max^2 -
    /// s_min^2)` of the refined pose: at least the largest `s / f` of the
    /// camera (module docs, *How far perspective moves it*; [`TILT_MOVE`]
    /// by default, for semi-axes up to 0.2 of the focal length in pixels).
    pub tilt_move: Length,
}

impl JunctionConfig {
    /// Defaults for markers whose semi-axes reach `s_max` px (the
    /// refinement's box): 6 trials, disk 0.55, thresholds 13.8, 10.8 and
    /// 18.5 (0.1 % each), moves up to 1.5 px and to [`TILT_MOVE`] of
    /// `sqrt(s_max^2 - s_min^2)`.
    ///
    /// The trials: from the refined pose the crossing under a strong tilt
    /// lies a few tenths of a pixel away with a shear `psi` to find too, and
    /// 3 trials left some fits short of it (robustness scenes, 10 frames,
    /// fixed engine, mean / largest position error: tilt up to 35 degrees
    /// 0.0242 / 0.347 px with 3, 0.0192 / 0.060 with 4, 0.0189 / 0.045 with
    /// 5, 6 and 8; up to 55 degrees 0.0384 / 0.386, 0.0262 / 0.205, 0.0240 /
    /// 0.115, 0.0231 / 0.089 with 6 and 8); the untilted and blurred scenes
    /// are the same with any of them.
    ///
    /// # Work bound
    /// Constant.
    pub fn for_s_max(s_max: Length) -> Self {
        let radius = Length::lit("0.55");
        let half = s_max
            .saturating_mul(radius)
            .ceil()
            .to_num::<i32>()
            .saturating_add(1)
            .clamp(1, 200);
        JunctionConfig {
            iters: 6,
            radius,
            half: u16::try_from(half).unwrap_or(1),
            chi2_pos: Length::lit("13.8"),
            chi2_theta: Length::lit("10.8"),
            chi2_lr: Length::lit("18.5"),
            max_move: Length::lit("1.5"),
            tilt_move: TILT_MOVE,
        }
    }
}

/// The exact work of [`junction`] for one accepted fit: `iters + 1` passes
/// over `(2 half + 1)^2` pixels (0 when the stage is off).
///
/// # Work bound
/// Constant.
pub fn junction_work(cfg: &JunctionConfig) -> WorkCount {
    WorkCount::stage(cfg.iters, 1, cfg.half)
}

/// What the junction stage did to a fit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct JunctionOutcome {
    /// The centre is the lines' crossing.
    pub moved_centre: bool,
    /// The angle is the lines' bisector.
    pub moved_theta: bool,
    /// Hausman statistics of the position and the angle, 8 fraction bits
    /// (saturated at `u32::MAX`; 0 where the fit did not run or failed).
    pub h_pos: u32,
    /// See `h_pos`.
    pub h_theta: u32,
    /// The likelihood-ratio statistic, 8 fraction bits.
    pub lr: u32,
}

/// One pass's sums.
#[derive(Debug, Clone, Copy)]
struct Sums {
    a: [[i64; K]; K],
    g: [i64; K],
    /// Sum of squared residuals over the disk, raw [`crate::format::SumSq`],
    /// and the disk's pixels.
    ss: i64,
    n: u32,
    /// The same over the edge pixels, and their count.
    ss_edge: i64,
    n_edge: u32,
}

impl Sums {
    /// No pixel summed yet.
    const ZERO: Sums = Sums {
        a: [[0; K]; K],
        g: [0; K],
        ss: 0,
        n: 0,
        ss_edge: 0,
        n_edge: 0,
    };
}

/// `a b` of Q.30 values rounded half up to Q.30, saturating ([`mul_shr`]:
/// in `i64` where the product and the rounding bias fit, the same bits as
/// the `i128` form).
fn mul30(a: i64, b: i64) -> i64 {
    mul_shr(a, b, 30)
}

/// The two line normals at `v` (Q.30): the first at `theta - psi / 2`, the
/// second a quarter turn from `theta + psi / 2`.
fn normals(v: &[i64; K]) -> ((i64, i64), (i64, i64)) {
    let [_, _, theta, psi] = *v;
    let half = psi / 2;
    let t = |a: i64| -> (i64, i64) {
        let (s, c): (Trig, Trig) = sin_cos_fine(FineAngle((a & 0xffff_ffff) as u32));
        (i64::from(c.to_bits()), i64::from(s.to_bits()))
    };
    let unit = |x: i64| x.clamp(-ONE_Q30, ONE_Q30);
    let na = t(theta.wrapping_sub(half));
    // The turn by psi from the first normal, with the sign of psi (|psi| <
    // 90 degrees: its FineAngle lies in the first half turn).
    let (cp, sp) = t(psi.abs());
    let sp = if psi < 0 { sp.saturating_neg() } else { sp };
    let m = (
        unit(mul30(na.0, cp).saturating_sub(mul30(na.1, sp))),
        unit(mul30(na.1, cp).saturating_add(mul30(na.0, sp))),
    );
    (na, (m.1.saturating_neg(), m.0))
}

/// A line's share of the pixel at signed distance `d` (Q.30 px) and its
/// derivative along `d` (Q.30 per px): the pixel square's exact coverage
/// and chord ([`Rotation::cover_and_chord`]), or, with `inv_w`, the
/// blurred edge of a Gaussian footprint `w` (pixel included, the blur
/// stage's model: [`crate::blur`]), `Phi(d / w)` and `phi(d / w) / w`, the
/// derivative at least one LSB wherever the density is not 0 (so that a
/// pixel with no derivative has a share of exactly 0 or 1, as the pass's
/// clear branch takes it).
///
/// # Work bound
/// Constant: one table evaluation ([`crate::normal_table`]) or the exact
/// coverage.
fn share(r: &Rotation, d: i64, inv_w: Option<i64>) -> (i64, i64) {
    match inv_w {
        None => r.cover_and_chord(d),
        Some(k) => {
            let (p, f) = normal(mul30(d, k));
            (p, if f > 0 { mul30(f, k).max(1) } else { 0 })
        }
    }
}

/// The pass at `v` over the disk of `r2` (Q16.16 px squared, Q.32) around
/// `(cx, cy)` ([`Coord`] bits) within the box of `half` around `(bx, by)`.
/// With `inv_w` (`1 / w` in Q.30) the lines are those of the blur stage: a
/// line's share is `Phi(d / w)` and its derivative `phi(d / w) / w`
/// ([`share`]) instead of the pixel square's exact share and chord.
#[allow(clippy::too_many_arguments)]
fn pass<W: Window>(
    win: &W,
    v: &[i64; K],
    curve: &Curve,
    centre: (i64, i64),
    r2: i64,
    origin: (i32, i32),
    half: i32,
    inv_w: Option<i64>,
) -> Sums {
    let mut s = Sums::ZERO;
    let [vx, vy, _, _] = *v;
    let (na, nb) = normals(v);
    let (ra, rb) = (
        Rotation::from_normal(na.0, na.1),
        Rotation::from_normal(nb.0, nb.1),
    );
    // Q.30 px per Jacobian unit of x, y (2^-9 px): minus the normal, >> 9.
    let unit_xy = |n: i64| shr_round(i128::from(n).saturating_neg(), 9) as i64;
    let (ax, ay, bx, by) = (unit_xy(na.0), unit_xy(na.1), unit_xy(nb.0), unit_xy(nb.1));
    // The box's pixels bound the disk's: within `WRAP_PIXELS` the small rows
    // take the wrapping sums.
    let side = i64::from(half).saturating_mul(2).saturating_add(1);
    let mut wrap = (side.saturating_mul(side) <= WRAP_PIXELS).then_some(WrapSums::ZERO);
    for dj in half.saturating_neg()..=half {
        let j = origin.1.saturating_add(dj);
        let row = RowReader::new(win, j);
        let dy = (i64::from(j) << 16).saturating_sub(vy);
        let dyc = (i64::from(j) << 16).saturating_sub(centre.1);
        for di in half.saturating_neg()..=half {
            let i = origin.0.saturating_add(di);
            let dxc = (i64::from(i) << 16).saturating_sub(centre.0);
            if dxc
                .saturating_mul(dxc)
                .saturating_add(dyc.saturating_mul(dyc))
                >= r2
            {
                continue;
            }
            let Some(o) = row.get(i) else {
                continue;
            };
            s.n = s.n.saturating_add(1);
            let dx = (i64::from(i) << 16).saturating_sub(vx);
            // Distances (Q.30 px) to the two lines and along them.
            // `(c x + s y) 2^-16` rounded half up: |c|, |s| <= 2^30 and the
            // offsets lie within the box (at most 202 px, 2^23.7 LSB), so the
            // products and their sum stay below 2^55: no saturation, and the
            // same value as in `i128`.
            let q30 = |c: i64, s: i64, x: i64, y: i64| {
                c.saturating_mul(x)
                    .saturating_add(s.saturating_mul(y))
                    .saturating_add(1 << 15)
                    >> 16
            };
            let da = q30(na.0, na.1, dx, dy);
            let db = q30(nb.0, nb.1, dx, dy);
            let (ca, cha) = share(&ra, da, inv_w);
            let (cb, chb) = share(&rb, db, inv_w);
            if cha == 0 && chb == 0 {
                // Clear of both lines: coverages 0 or 1, white share 1 where
                // they agree (the formula below gives the same), no
                // derivative.
                let w = if ca == cb { ONE_Q30 } else { 0 };
                let r = curve.apply_raw(w).saturating_sub(i64::from(o) << 22);
                s.ss =
                    s.ss.saturating_add(r.saturating_mul(r).saturating_add(1 << 21) >> 22);
                continue;
            }
            let w = ONE_Q30
                .saturating_sub(ca)
                .saturating_sub(cb)
                .saturating_add(mul30(ca, cb).saturating_mul(2));
            let w = w.clamp(0, ONE_Q30);
            let r = curve.apply_raw(w).saturating_sub(i64::from(o) << 22);
            let sq = r.saturating_mul(r).saturating_add(1 << 21) >> 22;
            s.ss = s.ss.saturating_add(sq);
            let slope = curve.slope_at(w);
            if slope == 0 {
                continue;
            }
            let ta = q30(na.0, na.1, dy, dx.saturating_neg());
            let tb = q30(nb.0, nb.1, dy, dx.saturating_neg());
            s.ss_edge = s.ss_edge.saturating_add(sq);
            s.n_edge = s.n_edge.saturating_add(1);
            // dw/dd of each line (Q.30): (2b - 1) chord_a, (2a - 1) chord_b.
            let ga = mul30(cb.saturating_mul(2).saturating_sub(ONE_Q30), cha);
            let gb = mul30(ca.saturating_mul(2).saturating_sub(ONE_Q30), chb);
            // Distance derivatives per unit (Q.30 px): x, y from the normals;
            // theta turns both lines (t along each), psi turns them apart.
            // `mul_shr`: the i128 rounding's bits, in i64 where they fit.
            let ang = |t: i64| mul_shr(t, ANGLE_UNIT_Q45, 45);
            let (ua, ub) = (ang(ta), ang(tb));
            let e = [
                mul30(ga, ax).saturating_add(mul30(gb, bx)),
                mul30(ga, ay).saturating_add(mul30(gb, by)),
                mul30(ga, ua).saturating_add(mul30(gb, ub)),
                mul30(gb, ub).saturating_sub(mul30(ga, ua)) / 2,
            ];
            let jr = e.map(|x| mul30(slope, x));
            let small = |x: &i64| x.unsigned_abs() < 1 << 31;
            match wrap.as_mut() {
                Some(w) if small(&r) && jr.iter().all(small) => w.add(&jr, r),
                _ => {
                    for (p, (jp, (gp, ap))) in jr
                        .iter()
                        .zip(s.g.iter_mut().zip(s.a.iter_mut()))
                        .enumerate()
                    {
                        *gp = gp.saturating_add(prod_acc(*jp, r));
                        for (x, jq) in ap.iter_mut().zip(&jr).skip(p) {
                            *x = x.saturating_add(prod_acc(*jp, *jq));
                        }
                    }
                }
            }
        }
    }
    if let Some(w) = &wrap {
        w.fold(&mut s.a, &mut s.g);
    }
    symmetrize(&mut s.a);
    s
}

/// Fit the sector lines' crossing of `fit` on `win` and move its centre and
/// angle where the test of the module docs says so; the outcome says what
/// moved. `fit` comes back unchanged when the stage is off, the fit has no
/// `std`, fewer than 16 edge pixels lie in the disk, or the crossing lands
/// more than `max_move` from the centre or at the shear's limit.
///
/// # Work bound
/// [`junction_work`] (the passes run whatever the pixels), two scaled
/// LDL^T solves per trial and one covariance.
pub fn junction<W: Window>(win: &W, fit: &Fit, cfg: &JunctionConfig) -> (Fit, JunctionOutcome) {
    junction_with(win, fit, cfg, None)
}

/// [`junction`] with the lines blurred by a Gaussian footprint of `w` px
/// (the blur stage's [`BlurOutcome::w`](crate::blur::BlurOutcome::w), the
/// pixel included), on the blur stage's fit: a tilted marker's crossing
/// under a lens blur. The exact lines misfit a blurred crossing (on the
/// robustness markers under a 1.5 px blur and tilts up to 35 degrees the
/// crossing they find lies 0.095 px from the truth on average, the blurred
/// affine fit 0.108 px); the blurred lines' crossing, with the same tests,
/// 0.046 px, and on untilted blurred markers it moves nothing (f64
/// reference, 48 markers each). A footprint of `w <= 0` gives [`junction`].
///
/// # Work bound
/// As [`junction`], plus one table evaluation of the normal distribution
/// per line and pixel.
pub fn junction_blurred<W: Window>(
    win: &W,
    fit: &Fit,
    cfg: &JunctionConfig,
    w: Length,
) -> (Fit, JunctionOutcome) {
    // 1 / w in Q.30: 2^46 / (w in Q16.16 bits), rounded; w >= 2^-16 px.
    let bits = i64::from(w.to_bits());
    let inv_w = (bits > 0)
        .then(|| (1i64 << 46).saturating_add(bits >> 1).checked_div(bits))
        .flatten();
    junction_with(win, fit, cfg, inv_w)
}

/// [`junction`] with the lines of [`share`] (`inv_w`: see there).
///
/// # Work bound
/// As [`junction`].
fn junction_with<W: Window>(
    win: &W,
    fit: &Fit,
    cfg: &JunctionConfig,
    inv_w: Option<i64>,
) -> (Fit, JunctionOutcome) {
    let mut out = *fit;
    let none = JunctionOutcome::default();
    if cfg.iters == 0 {
        return (out, none);
    }
    // The work is counted whole, whatever follows (the passes below run
    // whenever the curve is valid, which an accepted fit's always is).
    let jw = junction_work(cfg);
    out.work.model_evals = out.work.model_evals.saturating_add(jw.model_evals);
    out.work.pixel_visits = out.work.pixel_visits.saturating_add(jw.pixel_visits);
    let Ok(curve) = Curve::new(&fit.params.contrast) else {
        return (out, none);
    };
    let p = &fit.params.pose;
    let centre = (i64::from(p.x.to_bits()), i64::from(p.y.to_bits()));
    // The disk: radius share times the smaller semi-axis, less a half
    // diagonal (0.7072 px), in Q.16; squared Q.32.
    let rad = i64::from(p.sx.min(p.sy).saturating_mul(cfg.radius).to_bits())
        .saturating_sub(46_347)
        .max(0);
    let r2 = rad.saturating_mul(rad);
    let round = |c: Coord| c.saturating_add(Coord::lit("0.5")).floor().to_num::<i32>();
    let origin = (round(p.x), round(p.y));
    let half = i32::from(cfg.half);
    let mut v = [centre.0, centre.1, i64::from(p.theta.0), 0];
    let mut cur = pass(win, &v, &curve, centre, r2, origin, half, inv_w);
    let ss_start = cur.ss;
    let mut lambda = LAMBDA_START;
    let lim = i64::from(cfg.max_move.to_bits());
    for _ in 0..cfg.iters {
        let sc = scale_system(&cur.a, &cur.g);
        let step = system_step(&sc, lambda, &UNIT, &CAP);
        let mut trial = v;
        if let Some(st) = step {
            for (t, d) in trial.iter_mut().zip(st) {
                *t = t.saturating_add(d);
            }
            let [x, y, th, ps] = trial;
            trial = [
                x.clamp(centre.0.saturating_sub(lim), centre.0.saturating_add(lim)),
                y.clamp(centre.1.saturating_sub(lim), centre.1.saturating_add(lim)),
                th & 0xffff_ffff,
                ps.clamp(-PSI_MAX, PSI_MAX),
            ];
        }
        let t = pass(win, &trial, &curve, centre, r2, origin, half, inv_w);
        if step.is_some() && t.ss < cur.ss {
            v = trial;
            cur = t;
            lambda = (lambda.saturating_mul(5) >> 4).max(LAMBDA_MIN);
        } else {
            lambda = lambda.saturating_mul(10).min(LAMBDA_MAX);
        }
    }
    let [x_l, y_l, theta_l, psi_l] = v;
    let dx = x_l.saturating_sub(centre.0);
    let dy = y_l.saturating_sub(centre.1);
    let at_limit = dx.abs() >= lim || dy.abs() >= lim || psi_l.abs() >= PSI_MAX;
    let Some(std_a) = fit.std else {
        return (out, none);
    };
    if cur.n_edge < MIN_EDGE || at_limit {
        return (out, none);
    }
    let s2 = cur
        .ss_edge
        .checked_div(i64::from(cur.n_edge.saturating_sub(K as u32)))
        .unwrap_or(0);
    let Some(cov) = system_covariance(&scale_system(&cur.a, &cur.g), s2, K) else {
        return (out, none);
    };
    // In Jacobian units squared with 32 fraction bits: the lines' variances,
    // the affine ones (std in 2^-9 px or pi 2^-15 rad units, 16 fraction
    // bits) and the differences.
    let sq = |x: i64| i128::from(x).saturating_mul(i128::from(x));
    let va = (
        sq(i64::from(std_a.x.to_bits()) << 9),
        sq(i64::from(std_a.y.to_bits()) << 9),
        // Degrees Q16.16 to units Q.16: times 2^15 / 180.
        sq(sat64(
            i128::from(std_a.theta_deg.to_bits()).saturating_mul(1 << 15) / 180,
        )),
    );
    let vl =
        |p: usize, q: usize| i128::from(cov.get(p).and_then(|r| r.get(q)).copied().unwrap_or(0));
    let floor = |l: i128, a: i128| l.saturating_sub(a).max(l / 5);
    let (d00, d11) = (floor(vl(0, 0), va.0), floor(vl(1, 1), va.1));
    let d01 = vl(0, 1);
    let (ux, uy) = (i128::from(dx) << 9, i128::from(dy) << 9);
    let det = d00
        .saturating_mul(d11)
        .saturating_sub(d01.saturating_mul(d01));
    let (num, den) = if det > 0 {
        (
            d11.saturating_mul(ux.saturating_mul(ux))
                .saturating_sub(d01.saturating_mul(2).saturating_mul(ux.saturating_mul(uy)))
                .saturating_add(d00.saturating_mul(uy.saturating_mul(uy))),
            det,
        )
    } else {
        // Diagonal only.
        (
            d11.saturating_mul(ux.saturating_mul(ux))
                .saturating_add(d00.saturating_mul(uy.saturating_mul(uy))),
            d00.saturating_mul(d11),
        )
    };
    // The 2^16 of the units' fraction bits: (ux^2 / 2^32) / (d / 2^32).
    let h_pos = stat8(num, den);
    let dth = i64::from((theta_l as u32).wrapping_sub(p.theta.0) as i32);
    let ut = i128::from(dth) >> 1;
    // The likelihood ratio's noise: the larger of the edge pixels' and the
    // whole disk's residual variance at the crossing (an F statistic's
    // denominator, the fitted model's own misfit): a crossing that leaves
    // the disk unexplained (a highlight, an occlusion) does not count its
    // partial improvement as evidence.
    let s2_disk = cur
        .ss
        .checked_div(i64::from(cur.n.saturating_sub(K as u32)))
        .unwrap_or(0);
    let lr = stat8(
        i128::from(ss_start.saturating_sub(cur.ss)),
        i128::from(s2.max(s2_disk)),
    );
    let h_theta = stat8(ut.saturating_mul(ut), floor(vl(2, 2), va.2));
    let thr = |c: Length| u32::try_from(i64::from(c.to_bits()) >> 8).unwrap_or(u32::MAX);
    // The tilt's bound (module docs): |d|^2 <= tilt_move^2 (s_max^2 -
    // s_min^2), all in Q.32 px^2 (semi-axes below 2^15 px, moves below
    // max_move; a huge tilt_move saturates the bound, which then holds
    // every move).
    let (sa, sb) = (i64::from(p.sx.to_bits()), i64::from(p.sy.to_bits()));
    let tilt2 = sa
        .saturating_mul(sa)
        .abs_diff(sb.saturating_mul(sb))
        .min(i64::MAX as u64) as i64;
    let k = i64::from(cfg.tilt_move.to_bits());
    let bound2 = mul_shr(tilt2, k.saturating_mul(k), 32);
    let within_tilt = dx.saturating_mul(dx).saturating_add(dy.saturating_mul(dy)) <= bound2;
    let outcome = JunctionOutcome {
        moved_centre: h_pos > thr(cfg.chi2_pos) && lr > thr(cfg.chi2_lr) && within_tilt,
        moved_theta: h_theta > thr(cfg.chi2_theta) && lr > thr(cfg.chi2_lr),
        h_pos,
        h_theta,
        lr,
    };
    let root = |var: i128| isqrt_u128(var.max(0) as u128) as i128;
    let mut std = std_a;
    if outcome.moved_centre {
        out.params.pose.x = Coord::from_bits(bits32(x_l));
        out.params.pose.y = Coord::from_bits(bits32(y_l));
        let px = |var: i128| Length::from_bits(bits32(sat64(shr_round(root(var), 9))));
        std.x = px(vl(0, 0));
        std.y = px(vl(1, 1));
    }
    if outcome.moved_theta {
        out.params.pose.theta = FineAngle((theta_l & 0xffff_ffff) as u32);
        std.theta_deg = Degrees::from_bits(bits32(sat64(shr_round(
            root(vl(2, 2)).saturating_mul(180),
            15,
        ))));
    }
    out.std = Some(std);
    (out, outcome)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The wrapping sums folded once give the bits of every product summed
    /// saturating, over a box's worth of rows with entries up to the
    /// `2^31` limit of either sign (and the mul30 of the pass: `mul_shr`'s
    /// bits are the `i128` rounding's).
    #[test]
    fn wrapping_sums_are_the_saturating_sums() {
        let mut x = 0x2545_f491_4f6c_dd1du64;
        let mut next = || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x
        };
        let mut want = Sums::ZERO;
        let mut got = Sums::ZERO;
        let mut w = WrapSums::<K>::ZERO;
        let lim = (1i64 << 31) - 1;
        for n in 0..161 * 161 {
            let mut e = [0i64; K];
            for v in &mut e {
                // Every 97th row at the limit, the others spread below it.
                *v = if n % 97 == 0 {
                    lim
                } else {
                    (next() >> 33) as i64
                } * if next() & 1 == 0 { 1 } else { -1 };
            }
            let r = ((next() >> 33) as i64).min(lim);
            w.add(&e, r);
            for p in 0..K {
                want.g[p] = want.g[p].saturating_add(prod_acc(e[p], r));
                for q in p..K {
                    want.a[p][q] = want.a[p][q].saturating_add(prod_acc(e[p], e[q]));
                }
            }
            let (a, b) = ((next() >> 1) as i64, (next() >> 1) as i64 - (1 << 62));
            assert_eq!(
                mul30(a, b),
                sat64(shr_round(i128::from(a) * i128::from(b), 30))
            );
            assert_eq!(
                mul30(a >> 20, b >> 20),
                sat64(shr_round(i128::from(a >> 20) * i128::from(b >> 20), 30))
            );
        }
        w.fold(&mut got.a, &mut got.g);
        assert_eq!((got.a, got.g), (want.a, want.g));
        assert!(want.a[0][0] > 1 << 60, "{}", want.a[0][0]);
    }

    /// The blurred lines' share: symmetric, increasing, 1/2 on the line
    /// with the density `phi(0) / w` there, its derivative the central
    /// difference of the share (so the `1 / w` scaling holds), and exactly
    /// 0 or 1 with no derivative from `6 w` on.
    #[test]
    fn the_blurred_share_is_the_normal_distribution_of_the_distance() {
        let r = Rotation::from_normal(ONE_Q30, 0);
        let q = f64::from(1u32 << 30);
        for w_px in [0.3f64, 0.8, 1.5, 3.0] {
            let bits = (w_px * 65536.0).round() as i64;
            let inv_w = ((1i64 << 46) + bits / 2) / bits;
            let w = bits as f64 / 65536.0;
            let (mid, slope) = share(&r, 0, Some(inv_w));
            assert!((mid - (1 << 29)).abs() <= 1, "{mid}");
            let want = (2.0 * core::f64::consts::PI).sqrt().recip() / w;
            assert!((slope as f64 / q - want).abs() < 1e-6, "{w_px}: {slope}");
            let mut last = mid;
            for k in 1..200 {
                let d = (f64::from(k) * 0.05 * w * q) as i64;
                let (p, f) = share(&r, d, Some(inv_w));
                let (n, g) = share(&r, -d, Some(inv_w));
                assert!((p + n - ONE_Q30).abs() <= 2, "{w_px} {k}: {p} {n}");
                assert_eq!(f, g);
                assert!(p >= last, "{w_px} {k}");
                last = p;
                let h = (0.01 * w * q) as i64;
                let (hi, _) = share(&r, d + h, Some(inv_w));
                let (lo, _) = share(&r, d - h, Some(inv_w));
                let diff = (hi - lo) as f64 / (2 * h) as f64;
                assert!((diff - f as f64 / q).abs() < 1e-4 / w, "{w_px} {k}");
                // `z = d / w` is rounded (`1 / w` in Q.30): no test within
                // 0.1 % of 6 itself.
                let z = d as f64 / q / w;
                if z >= 6.006 {
                    assert_eq!((p, f, n), (ONE_Q30, 0, 0));
                } else if z < 5.994 {
                    assert!(f > 0);
                }
            }
        }
    }
}
