//! Stage 2, grid (the seed paper's phase 1): the bounded exhaustive search of
//! position and orientation around a candidate, in fixed point.
//!
//! The counterpart of `quadmark_host::reference::grid::search`. Around
//! `(x0, y0)`, every orientation `ka * 180 / angles` degrees (default 9: 20
//! degrees) and every position of a square grid aligned with that
//! orientation's marker axes, `(x0, y0) + ou_k (c, s) + ov_l (-s, c)` with
//! `(c, s) = (cos, sin)` of the angle (default 21 x 21 over ±1 px: 0.1 px),
//! is scored against the pixels of a disk of radius `window` around `(x0,
//! y0)` that lies inside the sector disk of the smallest marker, where the
//! marker is two crossing lines: the first through the trial centre with
//! normal `(c, s)`, the second with normal `(-s, c)`. The model of a pixel
//! is `lo + (hi - lo) w`, with `w = a b + (1 - a)(1 - b)` the white share of
//! the pixel square and `a`, `b` the exact half-plane coverages of the two
//! lines (the reference's `halfplane_coverage`, ported below); `lo` and `hi`
//! are the means of the window pixels below and at-or-above their median.
//! The lowest sum of squared residuals wins; ties go to the first in the
//! loop order `ka`, `kv`, `ku`, as in the reference. The orientation the
//! later stages start from lies between the grid's steps: the vertex of the
//! V through the lowest scores of the winning orientation and of its two
//! neighbours ([`GridResult::theta_sub`]), within 0.8 degrees of the truth
//! on average at sigma 0.2 where the winning step is 5.3 off.
//!
//! Aligning the grid with the lines makes each line's position one grid
//! index: the first line sits at `ou_k` along its normal, the second at
//! `ov_l` along its own, whatever the other index. That is what lets the
//! search reuse each line's cut pixels across a whole row of the grid (see
//! *Summation*). The grid still covers every position within `half_range`
//! of the candidate (a square turned with the marker).
//!
//! # Grid points
//! 0.1 px is not exact in binary, so the grid steps an integer index: the
//! offset of index `k` of `P` positions is `half_range * (2k - (P - 1)) / (P -
//! 1)`, rounded once (half away from zero) to a [`Coord`] LSB: within `2^-17`
//! px of the reference's `-half_range + k step`, with no accumulated
//! drift. Orientation `ka` is `Angle::from_fraction(ka, angles)`, rounded
//! down to the binary angle: 20 deg becomes 19.99786 deg (at most one LSB,
//! 0.00275 deg, low). The reported centre is `(x0, y0) + ou (c, s) + ov (-s,
//! c)` rounded to a [`Coord`] LSB; the score places the lines at exactly
//! `ou`, `ov` along their normals.
//!
//! # Arithmetic
//! The score of a grid point is defined pixel by pixel, and it is the
//! formula below bit for bit whichever way it is summed. Pixel offsets
//! from the candidate are [`Coord`] (exact: integer pixel minus Q16.16
//! candidate). Their projections on the two line normals, `P = c dx + s dy`,
//! `Q = c dy - s dx`, take [`Trig`] (Q2.30) times Q16.16 into `i64` (Q.46,
//! exact); a line's signed distance is `du = P - ou 2^30` (`dv = Q - ov
//! 2^30`) rounded half up to Q.30. Coverages are
//! [`Cover`](crate::format::Cover) (Q2.30), the per-angle reciprocals `1/a`
//! and `1/(2ab)` are Q.30 (computed once per angle, so a pixel costs no
//! division), every product is rounded half up to Q.30. `lo`, `hi` are
//! [`Level`] (Q10.22 grey levels, rounded to nearest); the model value is
//! rounded half up to Q.22; each residual's exact square (Q.44) is rounded
//! half up to Q.22 and summed into a [`SumSq`] (grey levels squared; divide
//! by `255^2` for the reference's intensity units). Everything stays in
//! `i64` (no `i128`); the hot loops use wrapping operations, each with its
//! range proof beside it, that never wrap (so they equal the saturating
//! ones). See the operator table in [`crate::format`].
//!
//! # Coarse screen
//! Most candidates of a noisy frame are the noise's own saddles, and the
//! grid screens them out ([`crate::pipeline`]'s `min_screen_r2`) only after
//! its 3969 evaluations, 20 % of a marker's whole estimate. So before the
//! grid (with [`GridConfig::coarse_r2`], the default) the loaded window is
//! scored at 81 coarse points: every orientation of the grid times the 3 x
//! 3 of `{-half_range, 0, half_range}` along the two line normals (the
//! grid's corners, the middles of its sides, its centre), each pixel
//! wholly on the side of each line its centre lies on, no partial
//! coverage (`lo`, `hi` as the grid's). A window whose best coarse point
//! has `r2 < coarse_r2` (0.1) is turned away after those evaluations, a
//! pass over the window per orientation (about 1 % of the grid's work); the
//! others take the whole grid, whose result the screen does not touch.
//!
//! Measured with this statistic (the robustness scenes, 10 frames each,
//! and 600 Monte Carlo windows at sigma 0.2 and 0.02): every marker the
//! pipeline reports reaches 0.33 or more (0.331 under noise sigma 0.3,
//! 0.338 under an 8 px motion blur, 0.360 for 16–24 px markers under a 2
//! px blur, 0.53 in the Monte Carlo windows), while below 0.1 lie 196 of
//! the 320 other candidates' windows under noise sigma 0.2, 354 of 470
//! under sigma 0.3, 119 of 303 in the 48–96 px scene and 19 of 25 on the
//! benchmark's noisy frame. Every scene's markers, counts and errors, and
//! the Monte Carlo's, are the same bit for bit with and without it (both
//! engines); the f64 reference screens the same way
//! (`quadmark_host::reference::grid`).
//!
//! # Summation
//! A line cuts a pixel (`0 < a < 1`) only inside a band `0 < du +
//! floor((|c| + |s|) / 2) < |c| + |s|` (Q.30) about 1.4 px wide; elsewhere
//! the coverage is exactly 0 or 1, the model value exactly `lo` or `hi`,
//! and the pixel's rounded square is one of two per-pixel constants `q0`,
//! `q1`. Per orientation the window is sorted twice, by `P` and by `Q`
//! (`core`'s unstable sort, `O(N log N)`). A pixel's side of a line is taken
//! at the band's lower edge (`P >= cut_k`, the first `P` the line at `ou_k`
//! cuts). Then, exactly, each pixel's term is
//!
//! - `H`: `q1` where it lies on the same side of both lines, `q0` elsewhere
//!   (the *quadrant sum*, every pixel scored as uncut), plus
//! - `D`, where the first line cuts it: its exact square where only that line
//!   cuts it, minus `H`. It depends on `ku` and on the pixel's side of the
//!   second line only: two values per pixel and `ku`, plus
//! - `E`, where the second line cuts it: the same with the lines' roles
//!   swapped (two values per pixel and `kv`), plus
//! - `X`, where both lines cut it (a few pixels near the centre): its exact
//!   square minus `H + D + E`.
//!
//! The search sums each part on its own:
//!
//! 1. per `ku`, the pixels the first line cuts (a contiguous run of the
//!    `P`-sorted list) are sorted by `Q` with their two `D` values; a sweep
//!    over `kv` (the second line moving up) keeps `sum D` as pixels pass to
//!    its positive side, and the pixels both lines cut are a contiguous part
//!    of the run from where the sweep stands: `sum D + sum X` goes into a
//!    table of `P^2` partial sums;
//! 2. per `kv`, in the loop order, the same for the second line gives `sum
//!    E` over a sweep of `ku`; the quadrant sum is kept from one grid point
//!    to the next (the pixels that change sides lie between the old and the
//!    new partition points of the sorted lists, each adds `+-(q1 - q0)`);
//!    the score is the quadrant sum plus `sum E` plus the table's entry.
//!
//! So a pixel's exact square is computed once per line position that cuts
//! it, not once per grid point: per orientation about `2 P` band runs of
//! `2 (|c| + |s|) window` pixels plus the few pixels both lines cut at each
//! of the `P^2` points, where a grid point used to cost both bands. Every
//! term is an integer below `2^41` and at most `2^18` pixels exist
//! ([`Grid::new`] refuses a window radius or `half_range` above 256 px), so
//! the `i64` sums are exact and equal [`Grid::score_at`]'s direct per-pixel
//! sum at every grid point (a unit test checks all of them against the
//! formula without decomposition). The winner is then the same as the
//! direct scan's, ties to the first in loop order included.
//!
//! In the hot loops the complement `1 - a` a side calls for is folded into
//! the coverage's own (the upper corner is `1 - v`) and into the residual
//! (`value - hi` and a ceiling in place of `lo - value` and a floor, exact:
//! see `model_sq_flip`), so an uncut side costs no extra product.
//!
//! # Window storage
//! The window is a `heapless::Vec` of `N` pixels. A disk of radius `R`
//! around any point holds at most `pi (R + sqrt(2)/2)^2` pixel centres (the
//! pixel squares are disjoint and lie inside the disk of radius `R +
//! sqrt(2)/2`); [`window_capacity`] rounds that up and [`Grid::new`] refuses a
//! window whose bound exceeds `N`, so the search never meets a full buffer.
//! `N = 134` holds the default window of `d_min = 24` (5.81 px, 106 pixels
//! typical), `N = 623` that of `d_min = 48` (13.37 px); the largest window
//! radius `N` allows is `sqrt(N / pi) - 0.7071` px.
//!
//! # RAM
//! Per pixel of `N`: the window (12 bytes: offsets and sample) and the two
//! sorted band lists of the current orientation (40 bytes each: the two
//! Q.46 projections, `q0`, `q1`, `lo - value` and `value - hi`), 92 bytes in all:
//! 12.0 KiB for `N = 134`, 56 KiB for `N = 623`. A search also takes, on its
//! stack, the table of [`MAX_POSITIONS`]`^2` partial sums (8 KiB) and one list
//! of at most `N` cut pixels (40 bytes each).

use heapless::Vec;

use crate::capture::Window;
use crate::error::Error;
#[cfg(test)]
use crate::format::Cover;
use crate::format::{sin_cos, Angle, Coord, Length, Level, Ratio, Sample, SumSq, Trig};
use crate::model::{div_round, sat64};

/// `1.0` in Q.30.
const ONE_Q30: i64 = 1 << 30;

/// The largest window radius and `half_range`, pixels: every projection
/// then stays below `2^54.01` in Q.46 and `2^28.01` in its Q.20 floor.
const MAX_EXTENT_PX: i32 = 256;

/// Most positions per axis: the scan keeps a table of `MAX_POSITIONS^2`
/// partial sums on its stack (the default grid has 21).
pub const MAX_POSITIONS: usize = 32;

/// Most orientations: the search keeps each one's lowest score on its
/// stack (the default grid has 9; 64 is a 2.8 degree step).
pub const MAX_ANGLES: usize = 64;

/// Fraction bits of [`Level`].
const LEVEL_FRAC: u32 = Level::FRAC_NBITS;

/// Grid search settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
// defmt::Format: by hand in `defmt_impls` (fixed-point fields print as raw bits).
pub struct GridConfig {
    /// Positions are searched over `±half_range` pixels around the candidate
    /// (0 when `positions` is 1).
    pub half_range: Coord,
    /// Positions per axis, 1 to [`MAX_POSITIONS`] (the paper's 0.1 px over
    /// ±1 px: 21).
    pub positions: u16,
    /// Orientations over 180 degrees, at least 1 (the paper's 20 deg: 9).
    pub angles: u16,
    /// Radius of the scoring window, pixels, positive.
    pub window: Length,
    /// The coarse screen before the grid ([`Grid::search`], *Coarse
    /// screen* in the module docs): a window whose best coarse point
    /// explains less than this share of its variance is turned away after
    /// [`GridConfig::coarse_evaluations`]; `None` runs every search whole.
    pub coarse_r2: Option<Ratio>,
}

impl GridConfig {
    /// Defaults for markers of diameter at least `d_min` (the reference's
    /// `GridConfig::for_diameters`): ±1 px in 21 positions, 9 angles, window
    /// `max(2, 0.9 * 0.7 * d_min / 2 - half_range - 0.75) = max(2, 0.315 d_min
    /// \- 1.75)` px, rounded to a Q16.16 LSB (the reference computes it in f64:
    /// they differ by less than `2^-16` px).
    pub fn for_diameters(d_min: Length) -> GridConfig {
        let bits = i64::from(d_min.to_bits()).max(0);
        // d_min < 2^15 px: 315 * bits < 2^40.
        let w = div64(bits.saturating_mul(315), 1000)
            .saturating_sub(7 << 14)
            .max(2 << 16);
        GridConfig {
            half_range: Coord::from_bits(1 << 16),
            positions: 21,
            angles: 9,
            window: Length::from_bits(i32::try_from(w).unwrap_or(i32::MAX)),
            coarse_r2: Some(COARSE_R2),
        }
    }

    /// Evaluations of the grid proper: `positions^2 * angles`.
    pub const fn evaluations(&self) -> u32 {
        let p = self.positions as u32;
        p.saturating_mul(p).saturating_mul(self.angles as u32)
    }

    /// Evaluations of the coarse screen: `9 * angles` ([`COARSE_POINTS`]
    /// per orientation), 0 without it.
    pub const fn coarse_evaluations(&self) -> u32 {
        match self.coarse_r2 {
            Some(_) => COARSE_POINTS.saturating_mul(self.angles as u32),
            None => 0,
        }
    }

    /// Offset of grid index `k` from the candidate, [`Coord`] bits.
    fn offset(&self, k: u16) -> i64 {
        let last = i64::from(self.positions).saturating_sub(1);
        if last <= 0 {
            return 0;
        }
        let num = i64::from(self.half_range.to_bits())
            .saturating_mul(i64::from(k).saturating_mul(2).saturating_sub(last));
        // Nearest, ties away from zero (as `div64`), in i64: |num| < 2^48.
        let half = last >> 1;
        if num >= 0 {
            num.saturating_add(half).checked_div(last).unwrap_or(0)
        } else {
            num.saturating_neg()
                .saturating_add(half)
                .checked_div(last)
                .unwrap_or(0)
                .saturating_neg()
        }
    }
}

/// The orientation between the grid's steps: with `S0` the lowest score of
/// orientation `ka` (the winner's, so the lowest of all) and `S-`, `S+`
/// those of its neighbours (cyclically: 180 degrees is 0), the vertex of
/// the symmetric V through the three, `theta + step (S- - S+) / (2 (max(S-,
/// S+) - S0))`, within half a step of `theta`. Each crossing line of the
/// grid's model, turned by `delta` about the centre, leaves a double wedge
/// of area `R^2 delta` of the window mis-modelled: the score grows linearly
/// with `|delta|` (a V, rounded only within about a pixel's blur of the
/// right angle), so the V's vertex is its minimum. On the paper protocol
/// (d 24..48, sigma 0.2, 300 markers) it takes the start's angle error from
/// a mean of 5.3 degrees (12 at most) to 0.9 (3.8 at most); a parabola
/// through the same three gives 1.2 (4.2). `theta` itself when `angles < 3`
/// or the three scores are equal.
///
/// # Arithmetic
/// The scores are [`SumSq`] bits below `2^58`; the offset, `round((S- -
/// S+) 2^16 / (2 angles (max - S0)))` binary-angle steps (`i128`), lies
/// within `2^16 / (2 angles) <= 10923`: it fits an `i16`, and the angle
/// wraps modulo 180 degrees exactly.
///
/// # Work bound
/// Constant: one division.
fn sub_step(theta: Angle, ka: u16, angles: u16, mins: &[i64; MAX_ANGLES]) -> Angle {
    let a = usize::from(angles);
    let k = usize::from(ka);
    if a < 3 {
        return theta;
    }
    // a >= 3, k < a: the neighbours' indices, cyclically.
    let at = |i: usize| mins.get(i.checked_rem(a)?).copied().map(i128::from);
    let (Some(s0), Some(sm), Some(sp)) = (
        at(k),
        at(k.wrapping_add(a).wrapping_sub(1)),
        at(k.wrapping_add(1)),
    ) else {
        return theta;
    };
    let den = sm
        .max(sp)
        .saturating_sub(s0)
        .saturating_mul(i128::from(angles).saturating_mul(2));
    if den <= 0 {
        return theta;
    }
    let off = div_round(sm.saturating_sub(sp).saturating_mul(1 << 16), den);
    let off = i16::try_from(off).unwrap_or(0);
    Angle(theta.0.wrapping_add_signed(off))
}

/// `r2 = 1 - score / SST` in Q.30 for a window of `n` samples summing to
/// `sum`, their squares to `s_sq`, and a sum of squared residuals `score`
/// ([`SumSq`] bits): `SST n = n s_sq - sum^2` exactly, `2^30 - score n 2^8
/// / (SST n)` rounded (the window holds contrast, so `SST > 0`; 0 is
/// taken as no fit).
fn r2_of(score: i64, n: u32, sum: u64, s_sq: u64) -> i64 {
    let den = u128::from(u64::from(n).saturating_mul(s_sq))
        .saturating_sub(u128::from(sum).saturating_mul(u128::from(sum)));
    let q = u128::try_from(score)
        .unwrap_or(0)
        .saturating_mul(u128::from(n))
        .saturating_mul(1 << 8)
        .saturating_add(den >> 1)
        .checked_div(den)
        .unwrap_or(0);
    ONE_Q30.saturating_sub(i64::try_from(q).unwrap_or(i64::MAX))
}

/// `n / d` rounded to nearest, ties away from zero (0 when `d == 0`).
fn div64(n: i64, d: i64) -> i64 {
    sat64(div_round(i128::from(n), i128::from(d)))
}

/// Window evaluations of one search at most, whatever the pixels hold: the
/// coarse screen's ([`GridConfig::coarse_evaluations`]) and the grid's
/// (`positions^2 * angles`); a window the coarse screen turns away takes
/// the first term only.
pub const fn grid_work(cfg: &GridConfig) -> u32 {
    cfg.coarse_evaluations().saturating_add(cfg.evaluations())
}

/// Positions per orientation of the coarse screen: the 3 x 3 of
/// `{-half_range, 0, half_range}` along the two line normals.
pub const COARSE_POINTS: u32 = 9;

/// The default [`GridConfig::coarse_r2`]: 0.1. Measured (module docs):
/// every marker reported in the robustness scenes and the Monte Carlo
/// windows reaches 0.33 or more.
pub const COARSE_R2: Ratio = Ratio::lit("0.1");

/// Most pixels a window of radius `window` can hold around any point:
/// `ceil(pi (window + sqrt(2)/2)^2)`, computed with `pi < 355/113` and
/// `sqrt(2)/2 < 46341 / 2^16` (an upper bound).
pub const fn window_capacity(window: Length) -> usize {
    let r = window.to_bits();
    if r <= 0 {
        return 0;
    }
    let rb = (r as u128).saturating_add(46341);
    let num = rb.saturating_mul(rb).saturating_mul(355);
    let den = 113u128 << 32;
    let q = match num.saturating_add(den - 1).checked_div(den) {
        Some(q) => q,
        None => 0,
    };
    if q > usize::MAX as u128 {
        usize::MAX
    } else {
        q as usize
    }
}

/// A point of the search grid.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct GridPoint {
    /// Index along the marker's `u` axis (the first line's normal),
    /// `0..positions`.
    pub ku: u16,
    /// Index along the marker's `v` axis (the second line's normal),
    /// `0..positions`.
    pub kv: u16,
    /// Orientation index, `0..angles`.
    pub ka: u16,
}

/// The winner of the position/orientation grid.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
// defmt::Format: by hand in `defmt_impls` (fixed-point fields print as raw bits).
pub struct GridResult {
    /// Centre column, pixels.
    pub x: Coord,
    /// Centre row, pixels.
    pub y: Coord,
    /// Orientation of the grid point.
    pub theta: Angle,
    /// Orientation between the grid's steps, the start the later stages
    /// take: `theta` moved by the vertex of the V through the lowest scores
    /// of the best orientation and of its two neighbours (the module docs).
    pub theta_sub: Angle,
    /// The grid point of `(x, y, theta)`.
    pub point: GridPoint,
    /// Black level from the window, sample units.
    pub lo: Level,
    /// White level from the window, sample units.
    pub hi: Level,
    /// Sum of squared residuals over the window, grey levels squared.
    pub score: SumSq,
    /// Share of the window's variance the best grid point explains,
    /// `1 - score / SST`, saturated to `[-2, 2)`.
    pub r2: Ratio,
}

/// A window pixel: its centre relative to the candidate and its sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct WindowPixel {
    dx: Coord,
    dy: Coord,
    value: Sample,
}

/// A window pixel as an orientation's band list holds it: its projections on
/// the list's own line normal and on the other line's normal (Q.46, exact:
/// [`Trig`] x [`Coord`]), its squared residuals where the model is black
/// (`q[0]`, `w = 0`) and white (`q[1]`, `w = 1`), [`SumSq`] bits below
/// `2^40`, and `ls = [lo - value, value - hi]` ([`Level`] bits, both below
/// `2^30` in magnitude: `lo`, `hi` and the sample lie in `[0, 255 * 2^22]`),
/// the residual's offsets for [`model_sq_flip`].
#[derive(Debug, Clone, Copy, Default)]
struct BandPixel {
    own: i64,
    other: i64,
    q: [i64; 2],
    ls: [i32; 2],
}

impl BandPixel {
    /// Its squared residual where no line cuts it: `q1` on the white
    /// quadrants, `q0` on the black.
    #[inline(always)]
    fn side_sq(&self, white: bool) -> i64 {
        self.q.get(usize::from(white)).copied().unwrap_or(0)
    }

    /// The change of the quadrant sum when it turns `white` (or black):
    /// `q(new) - q(old)`, below `2^40` in magnitude.
    #[inline(always)]
    fn flip(&self, white: bool) -> i64 {
        let [q0, q1] = self.q;
        if white {
            q1.wrapping_sub(q0)
        } else {
            q0.wrapping_sub(q1)
        }
    }
}

/// Per-orientation constants, Q.30 in `i64`: the unit normal `(c, s)` of the
/// first line (the second is `(-s, c)`), `a = max(|c|, |s|)`, `b = min`,
/// `ab = a + b`, `hb = floor(ab / 2)`, and the reciprocals `1/a`, `1/(2ab)`
/// (0 when `b = 0`).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Rotation {
    c: i64,
    s: i64,
    a: i64,
    b: i64,
    ab: i64,
    hb: i64,
    inv_a: i64,
    inv_2ab: i64,
}

/// `a * b` of Q.30 values, rounded half up to Q.30, for `|a b| < 2^62`
/// (every caller states its range): then neither the product nor the
/// rounding add can wrap, and the result equals the saturating
/// `shr_round(a.saturating_mul(b), 30)`.
#[inline(always)]
fn mul_q30(a: i64, b: i64) -> i64 {
    a.wrapping_mul(b).wrapping_add(1 << 29) >> 30
}

/// [`mul_q30`] for `a`, `b` in the i32 range (every caller states it): the
/// casts keep every bit and the product is one 32 x 32 -> 64 multiplication
/// (`smull` on a Cortex-M4, where an i64 x i64 one takes three); below
/// `2^62`, so the same value.
#[inline(always)]
fn mul_q30_32(a: i64, b: i64) -> i64 {
    let p = i64::from(a as i32).wrapping_mul(i64::from(b as i32));
    p.wrapping_add(1 << 29) >> 30
}

/// A Q.46 offset rounded half up to a [`Coord`] LSB (Q.16).
fn q46_to_q16(v: i64) -> i64 {
    v.saturating_add(1 << 29) >> 30
}

/// A Q.46 projection difference rounded half up to Q.30, for `|v| < 2^62`
/// (the add cannot wrap).
#[inline(always)]
fn q46_to_q30(v: i64) -> i64 {
    v.wrapping_add(1 << 15) >> 16
}

/// The square of a residual `e` ([`Level`] bits, `|e| < 2^31`: the square is
/// below `2^62`, exact) rounded half up to Q.22: [`SumSq`] bits.
#[inline(always)]
fn sq_round(e: i64) -> i64 {
    e.wrapping_mul(e).wrapping_add(1 << 21) >> 22
}

/// `1 - v` where `flip`, else `v`, for a coverage or white share `v` in
/// `[0, 2^30]` (Q.30): no wrap.
#[inline(always)]
fn flip_if(flip: bool, v: i64) -> i64 {
    if flip {
        ONE_Q30.wrapping_sub(v)
    } else {
        v
    }
}

impl Rotation {
    fn new(theta: Angle) -> Rotation {
        let (s, c): (Trig, Trig) = sin_cos(theta);
        Rotation::from_normal(i64::from(c.to_bits()), i64::from(s.to_bits()))
    }

    /// The constants of the unit normal `(c, s)` (Q.30, `c^2 + s^2 = 1` up
    /// to rounding: `|c|, |s| <= 2^30`).
    ///
    /// # Work bound
    /// Constant: two divisions.
    pub(crate) fn from_normal(c: i64, s: i64) -> Rotation {
        let a = c.abs().max(s.abs());
        let b = c.abs().min(s.abs());
        // a >= 2^-1/2 (|c|, |s| cannot both be small): 2^60 / a < 2^31.
        let inv_a = div64(1i64 << 60, a);
        // 2^90 / (2ab) <= 2^59.5 for b >= 1 LSB: fits i64.
        let inv_2ab = if b == 0 {
            0
        } else {
            let den = (a as u128).saturating_mul(b as u128).saturating_mul(2);
            let q = (1u128 << 90)
                .saturating_add(den >> 1)
                .checked_div(den)
                .unwrap_or(0);
            i64::try_from(q).unwrap_or(i64::MAX)
        };
        let ab = a.saturating_add(b);
        Rotation {
            c,
            s,
            a,
            b,
            ab,
            hb: ab >> 1,
            inv_a,
            inv_2ab,
        }
    }

    /// The projections of the offset `(dx, dy)` ([`Coord`] bits) on the two
    /// line normals, `(c dx + s dy, c dy - s dx)`, Q.46, exact for
    /// `|dx|, |dy| < 2^31` LSB (`|c|, |s| <= 2^30`: each product below
    /// `2^61`, the sums below `2^62`).
    #[inline(always)]
    fn project(&self, dx: i64, dy: i64) -> (i64, i64) {
        (
            self.c
                .saturating_mul(dx)
                .saturating_add(self.s.saturating_mul(dy)),
            self.c
                .saturating_mul(dy)
                .saturating_sub(self.s.saturating_mul(dx)),
        )
    }

    /// Area of the unit pixel square on the positive side of a line with
    /// this rotation's `(a, b)`, the pixel centre at signed distance `d`
    /// (Q.30 px) from it: the reference's `halfplane_coverage` (the
    /// trapezoidal profile of a square swept across a line), Q.30 in `[0, 1]`.
    #[cfg(test)]
    fn coverage(&self, d: i64) -> Cover {
        // In [0, 2^30]: fits the i32 bits of Q2.30.
        Cover::from_bits(i32::try_from(self.cover_bits(d)).unwrap_or(0))
    }

    /// [`Rotation::coverage`] as `i64` bits, for `|d| < 2^40` (the window and
    /// the grid offsets lie within 512 px: `t` cannot wrap).
    #[inline(always)]
    pub(crate) fn cover_bits(&self, d: i64) -> i64 {
        let t = d.wrapping_add(self.hb);
        if t <= 0 {
            0
        } else if t >= self.ab {
            ONE_Q30
        } else {
            self.cover_cut(t)
        }
    }

    /// The coverage of the first line at distance `d` (Q.30 px, `|d| <
    /// 2^40`) and its derivative along `d`, the length of the line's chord
    /// through the pixel square (Q.30, per px of `d`: `2 t / (2ab)` in the
    /// corners, `1 / a` on the ramp, 0 where the line misses the square).
    ///
    /// # Work bound
    /// Constant.
    pub(crate) fn cover_and_chord(&self, d: i64) -> (i64, i64) {
        let t = d.wrapping_add(self.hb);
        if t <= 0 {
            (0, 0)
        } else if t >= self.ab {
            (ONE_Q30, 0)
        } else {
            let (a, b) = (self.a, self.b);
            // In the corners t < b and t inv_2ab < 2^90 / (2a) < 2^60 (the
            // same for ab - t): no wrap; the chord is at most 1 / a <= 2^30.5.
            let chord = if t < b {
                mul_q30(t, self.inv_2ab).wrapping_mul(2)
            } else if t <= a {
                self.inv_a
            } else {
                mul_q30(self.ab.wrapping_sub(t), self.inv_2ab).wrapping_mul(2)
            };
            (self.cover_cut(t), chord)
        }
    }

    /// The coverage at `t = d + hb` strictly inside `(0, ab)`, where the
    /// line cuts the pixel: [`Rotation::cover_piece`]'s value, complemented
    /// in the upper corner.
    #[inline(always)]
    fn cover_cut(&self, t: i64) -> i64 {
        let (v, upper) = self.cover_piece(t);
        flip_if(upper, v)
    }

    /// The coverage at `t` strictly inside `(0, ab)` as `(v, upper)`: the
    /// coverage is `1 - v` where `upper` (the upper corner, `t > a`) and `v`
    /// elsewhere, so that a caller wanting the complement flips once
    /// (`1 - (1 - v) = v`).
    ///
    /// From here 0 < t < ab < 2^31, 2^29.5 < a <= 2^30, b <= 2^29.5:
    /// t * inv_a < 2^31 * 2^30.5; t * t < b^2 <= 2^59 in the corners, and
    /// round(t^2 / 2^30) * inv_2ab <= (b^2 / 2^30 + 1) * 2^90 / (2ab) < 2^59
    /// \+ 2^59.5 (b >= 1 LSB there): all products below 2^62. Each branch
    /// lands in `[0, 2^30]` (the corners' `v` in `[0, 2^29]`, the ramp from
    /// `(b - b/2) / a >= 0` to `(a - floor(b/2)) / a`, whose rounding cannot
    /// pass `2^30`), so the reference's clamp to `[0, 1]` is the identity
    /// here. With b = 0 (0 and 90 deg) the ramp `t <= a = ab` holds
    /// throughout and reads t / a, the reference's `b < 1e-12` branch.
    #[inline(always)]
    fn cover_piece(&self, t: i64) -> (i64, bool) {
        let (a, b) = (self.a, self.b);
        // In i32: t, s < b <= 2^29.5 in the corners; 0 <= t - b/2 < 2^31
        // and inv_a < 2^30.5 on the ramp.
        if t < b {
            (mul_q30(mul_q30_32(t, t), self.inv_2ab), false)
        } else if t <= a {
            (mul_q30_32(t.wrapping_sub(b >> 1), self.inv_a), false)
        } else {
            let s = self.ab.wrapping_sub(t);
            (mul_q30(mul_q30_32(s, s), self.inv_2ab), true)
        }
    }

    /// The white share `w = 1 - a - b + 2 round(a b)` of a pixel with
    /// coverages `ca`, `cb` (Q.30 in `[0, 1]`): in `[-2^30, 3 * 2^30]`
    /// whatever the rounding (in fact `[0, 2^30]` up to an LSB).
    #[inline(always)]
    pub(crate) fn white_share(&self, ca: i64, cb: i64) -> i64 {
        ONE_Q30
            .wrapping_sub(ca)
            .wrapping_sub(cb)
            // ca, cb in [0, 2^30]: in i32.
            .wrapping_add(mul_q30_32(ca, cb).wrapping_mul(2))
    }

    /// [`model_sq`] of the pixel at Q.30 distances `du`, `dv` from the two
    /// lines.
    fn pixel_sq(&self, du: i64, dv: i64, l: i64, span: i64) -> i64 {
        model_sq(
            self.white_share(self.cover_bits(du), self.cover_bits(dv)),
            l,
            span,
        )
    }
}

/// The squared residual of one pixel ([`SumSq`] bits): the model `lo + (hi -
/// lo) w` for the white share `w` ([`Rotation::white_share`], `|w| <= 3 *
/// 2^30`), `l = lo - value` and `span = hi - lo` ([`Level`] bits, `|l|, span
/// < 2^30`): `span * w < 2^62`, and the model minus the sample, `e`, is
/// below `2^31` in magnitude.
#[inline(always)]
fn model_sq(w: i64, l: i64, span: i64) -> i64 {
    sq_round(l.wrapping_add(mul_q30(span, w)))
}

/// [`model_sq`] of the white share `w = 1 - v` where `flip`, else `w = v`
/// (`v` in `[0, 2^30]`), without forming `w`. With `P = span v` (below
/// `2^60`): unflipped, the residual is `e = l + ((P + 2^29) >> 30)`;
/// flipped, `span w = span 2^30 - P`, so `e = l + span + floor((2^29 - P) /
/// 2^30) = l + span - ((P + 2^29 - 1) >> 30)` (a ceiling as a floor), and
/// `-e = ((P + 2^29 - 1) >> 30) + (value - hi)`. A square does not see the
/// sign: `e = ((P + 2^29 - flip) >> 30) + ls[flip]` in either case, the
/// same bits as `model_sq(w, l, span)`. `|e| < 2^31`: no wrap.
#[inline(always)]
fn model_sq_flip(v: i64, flip: bool, p: &BandPixel, span: i64) -> i64 {
    let f = usize::from(flip);
    let l = i64::from(p.ls.get(f).copied().unwrap_or(0));
    let r = span
        .wrapping_mul(v)
        .wrapping_add((1i64 << 29).wrapping_sub(i64::from(flip)))
        >> 30;
    sq_round(r.wrapping_add(l))
}

/// The run `lo..hi` of `band` (sorted by `own`) that the line at `cut` cuts,
/// `cut <= own < cut + width`, walked from the run of the line's last
/// position (`cut` does not decrease between calls: a few steps each).
///
/// # Work bound
/// Two partition walks, at most `band.len()` steps each.
fn cut_run(band: &[BandPixel], (lo, hi): (usize, usize), cut: i64, width: i64) -> (usize, usize) {
    let lo = walk(band, lo, |p| p.own < cut);
    // |cut| < 2^55, width < 2^47: no wrap.
    let hi = walk(band, hi.max(lo), |p| p.own < cut.wrapping_add(width));
    (lo, hi)
}

/// `xs[a..b]`, empty where that is out of range.
#[inline(always)]
fn run(xs: &[BandPixel], a: usize, b: usize) -> &[BandPixel] {
    xs.get(a..b).unwrap_or(&[])
}

/// A window pixel that one line cuts at one of its positions, as the sweep
/// over the other line's positions sees it.
#[derive(Debug, Clone, Copy, Default)]
struct Cut {
    /// Its projection on the other line's normal, Q.46 (the sort key).
    key: i64,
    /// Its exact squared residual where only this line cuts it, minus its
    /// quadrant term, on the other line's negative (`d[0]`) and positive
    /// (`d[1]`) side: [`SumSq`] bits, below `2^41` in magnitude.
    d: [i64; 2],
    /// The cutting line's coverage piece ([`Rotation::cover_piece`]).
    v: i64,
    upper: bool,
    /// Its index in the band list it came from.
    at: u32,
}

/// The pixels of `band[lo..hi]` (sorted by `own`), which the line at `cut`
/// cuts (`cut <= own < cut + width`), as [`Cut`]s sorted by the other
/// projection.
///
/// # Errors
/// [`Error::BadConfig`] if they outgrow `N` (they are window pixels: ruled
/// out by [`Grid::new`]).
///
/// # Work bound
/// Per pixel one coverage and two squared residuals, then a sort of at most
/// `N` cuts (`O(n log n)` comparisons).
fn load_cuts<const N: usize>(
    cuts: &mut Vec<Cut, N>,
    rot: &Rotation,
    band: &[BandPixel],
    (lo, hi): (usize, usize),
    cut: i64,
    span: i64,
) -> Result<(), Error> {
    cuts.clear();
    // `(own - t) >> 16` is the coverage argument `du + hb`, strictly inside
    // `(0, ab)` for a pixel the line cuts (see `scan`); `own - t` stays
    // below 2^55 (window and offsets within 256 px): no wrap.
    let t = cut.wrapping_sub(1 << 16);
    for (k, p) in (lo..).zip(run(band, lo, hi)) {
        let (v, upper) = rot.cover_piece(p.own.wrapping_sub(t) >> 16);
        // The other line does not cut the pixel: its coverage is 0 on its
        // negative side (w = 1 - a) and 1 on its positive (w = a), exactly
        // (`white_share` with cb = 0, 1); with a = v or 1 - v (`upper`), w
        // is 1 - v where `side == upper`, else v. The pixel lies on this
        // line's positive side (`own >= cut`), so its quadrant term is white
        // exactly on the other's positive side.
        let d = [
            model_sq_flip(v, !upper, p, span).wrapping_sub(p.side_sq(false)),
            model_sq_flip(v, upper, p, span).wrapping_sub(p.side_sq(true)),
        ];
        let at = u32::try_from(k).map_err(|_| Error::BadConfig)?;
        cuts.push(Cut {
            key: p.other,
            d,
            v,
            upper,
            at,
        })
        .map_err(|_| Error::BadConfig)?;
    }
    cuts.sort_unstable_by_key(|e| e.key);
    Ok(())
}

/// A sweep of the other line up through sorted [`Cut`]s: the sum of each
/// cut's term on the side of the other line where it lies.
struct Sweep<'a> {
    cuts: &'a [Cut],
    /// `cuts[..below]` lie on the other line's negative side (`key <` its
    /// position).
    below: usize,
    /// `cuts[below..end]`: those the other line cuts too, as of the last
    /// [`Sweep::band`].
    end: usize,
    /// `sum(d[0])` over `cuts[..below]` plus `sum(d[1])` over the rest: at
    /// most `2^18` terms below `2^41`, so below `2^59`.
    sum: i64,
}

impl<'a> Sweep<'a> {
    /// The other line below every cut.
    ///
    /// # Work bound
    /// One pass over `cuts`.
    fn new(cuts: &'a [Cut]) -> Self {
        let mut sum = 0i64;
        for e in cuts {
            sum = sum.wrapping_add(e.d[1]);
        }
        Sweep {
            cuts,
            below: 0,
            end: 0,
            sum,
        }
    }

    /// The other line moves up to `at` (not below its last position): the
    /// cuts it passes change sides.
    ///
    /// # Work bound
    /// One step per cut passed: over a sweep, at most `cuts.len()` in all.
    fn advance(&mut self, at: i64) {
        while let Some(e) = self.cuts.get(self.below) {
            if e.key >= at {
                break;
            }
            self.sum = self.sum.wrapping_add(e.d[0]).wrapping_sub(e.d[1]);
            self.below = self.below.saturating_add(1);
        }
    }

    /// The cuts on the other line's positive side below `top` (its band's
    /// upper end; not below the last `top`).
    ///
    /// # Work bound
    /// One step per cut passed: over a sweep, at most `cuts.len()` in all.
    fn band(&mut self, top: i64) -> &'a [Cut] {
        let cuts = self.cuts;
        self.end = walk(cuts, self.end.max(self.below), |e| e.key < top);
        cuts.get(self.below..self.end).unwrap_or(&[])
    }

    /// The current sum.
    fn sum(&self) -> i64 {
        self.sum
    }
}

/// For a pixel both lines cut (`e` from the first line's cuts, the second
/// line's `t2 = cut - 2^16`): its exact squared residual minus what the
/// sweeps give it (its first-line term `d[1]`, its second-line term with
/// the first line's positive side, and the quadrant term, which the latter
/// cancels). Terms below `2^41`: no wrap.
#[inline(always)]
fn both_lines(rot: &Rotation, p: &BandPixel, e: &Cut, t2: i64, span: i64) -> i64 {
    let (vb, upper_b) = rot.cover_piece(e.key.wrapping_sub(t2) >> 16);
    let w = rot.white_share(flip_if(e.upper, e.v), flip_if(upper_b, vb));
    let [l, _] = p.ls;
    // The second line's term: w = b on the first line's positive side, b =
    // v or 1 - v: flipped where `upper_b`; minus q1, which the quadrant
    // term q1 cancels.
    model_sq(w, i64::from(l), span)
        .wrapping_sub(e.d[1])
        .wrapping_sub(model_sq_flip(vb, upper_b, p, span))
}

/// Moves a line: `neg` is the partition point of `own < at` in `xs` (sorted
/// by `own`) for the line's previous position, and becomes the one for `at`.
/// The pixels in between change sides of the line, with the other line at
/// `other_at`: returns the change of the quadrant sum, `q(new) - q(old)`
/// summed over them (each term below 2^40, at most 2^18 of them). At most
/// `xs.len()` steps, one per pixel that changes sides.
#[inline(always)]
fn move_line(xs: &[BandPixel], neg: &mut usize, at: i64, other_at: i64) -> i64 {
    let mut d = 0i64;
    let mut k = (*neg).min(xs.len());
    // Now on the positive side: white where also on the other's positive.
    while let Some(p) = k.checked_sub(1).and_then(|j| xs.get(j)) {
        if p.own < at {
            break;
        }
        d = d.wrapping_add(p.flip(p.other >= other_at));
        k = k.saturating_sub(1);
    }
    // Now on the negative side.
    while let Some(p) = xs.get(k) {
        if p.own >= at {
            break;
        }
        d = d.wrapping_add(p.flip(p.other < other_at));
        k = k.saturating_add(1);
    }
    *neg = k;
    d
}

/// The partition point of `pred` (true on a prefix of `xs`, false on the
/// rest), walked from `start`: at most `xs.len()` steps, a few when `start`
/// is near it.
#[inline(always)]
fn walk<T>(xs: &[T], start: usize, pred: impl Fn(&T) -> bool) -> usize {
    let i = start.min(xs.len());
    let (head, tail) = xs.split_at_checked(i).unwrap_or((xs, &[]));
    // Back over the elements before `i` that fail, else on over those that
    // hold (both counts at most `xs.len()`, so the sums cannot wrap).
    let back = head.iter().rev().take_while(|x| !pred(x)).count();
    if back > 0 {
        return i.saturating_sub(back);
    }
    i.saturating_add(tail.iter().take_while(|x| pred(x)).count())
}

/// `x` rounded to the nearest integer, half away from zero (as `f64::round`).
fn round_coord(x: Coord) -> Option<i32> {
    x.checked_round().map(|v| v.to_bits() >> 16)
}

/// The grid searcher: the configuration and a window of at most `N` pixels.
///
/// # Work bound
/// A search reads at most `(2 ceil(window) + 3)^2` samples, scans a 256-bin
/// histogram twice, makes [`GridConfig::coarse_evaluations`] for the coarse
/// screen and then (unless it turns the window away) `positions^2 * angles`
/// window evaluations, [`grid_work`] in all ([`Grid::evaluations`] counts
/// them), summed as the module docs describe. Per orientation: 2 divisions, 4 multiplies per
/// window pixel for its projections, two sorts of the `n` window pixels
/// (`O(n log n)` comparisons) and one pass over them. Per line position
/// (`2 positions` of them): a partition walk, and for each pixel the line
/// cuts (at most `n`, in practice about `2 (|c| + |s|) window`: 14 of the
/// 106 pixels of `d_min = 24`) one coverage (2 comparisons, 2 multiplies)
/// and two squared residuals (2 multiplies each), then a sort of those
/// pixels and a sweep over the other line's positions (at most `n` steps
/// in all). Per grid point: 2 partition walks over the sorted lists and 1
/// add per pixel that changes sides (a few where consecutive grid points are
/// 0.1 px apart; at most `n`), and for each pixel both lines cut (at most
/// `n`, in practice one to four) one coverage and two squared residuals.
/// These counts depend on where the lines fall among the pixel centres (the
/// candidate's sub-pixel position and the orientation), never on the sample
/// values.
#[derive(Debug, Clone)]
pub struct Grid<const N: usize> {
    cfg: GridConfig,
    window: Vec<WindowPixel, N>,
    /// The window pixels of the orientation, sorted by their projection on
    /// the first line's normal (`band_u`) and on the second's (`band_v`).
    band_u: Vec<BandPixel, N>,
    band_v: Vec<BandPixel, N>,
    /// Levels of the loaded window ([`Level`] bits); `None` before a
    /// search, or after one that found no window.
    levels: Option<(i64, i64)>,
    evaluations: u32,
}

impl<const N: usize> Grid<N> {
    /// A searcher for `cfg`.
    ///
    /// # Errors
    /// [`Error::BadConfig`] when `positions` or `angles` is 0, `positions`
    /// exceeds [`MAX_POSITIONS`], `angles` exceeds [`MAX_ANGLES`],
    /// `half_range` is negative (or not 0 with one
    /// position), `window` is not positive, `window` or `half_range` exceeds
    /// 256 px (the summation's ranges), its [`window_capacity`] exceeds `N`,
    /// or the evaluations overflow `u32`.
    pub fn new(cfg: GridConfig) -> Result<Self, Error> {
        let evals = u32::from(cfg.positions)
            .checked_mul(u32::from(cfg.positions))
            .and_then(|p| p.checked_mul(u32::from(cfg.angles)));
        if cfg.positions == 0
            || cfg.angles == 0
            || cfg.half_range < Coord::ZERO
            || (cfg.positions == 1 && cfg.half_range != Coord::ZERO)
            || cfg.window <= Length::ZERO
            || cfg.window > Length::from_bits(MAX_EXTENT_PX << 16)
            || cfg.half_range > Coord::from_bits(MAX_EXTENT_PX << 16)
            || usize::from(cfg.positions) > MAX_POSITIONS
            || usize::from(cfg.angles) > MAX_ANGLES
            || window_capacity(cfg.window) > N
            || evals.is_none()
        {
            return Err(Error::BadConfig);
        }
        Ok(Self::checked(cfg))
    }

    /// A searcher for `cfg`, which [`Grid::new`] has accepted for this `N`
    /// (the pipeline checks it once and builds a searcher per candidate,
    /// in place: no `Result` to move).
    ///
    /// # Work bound
    /// Constant: no buffer is written.
    pub(crate) const fn checked(cfg: GridConfig) -> Self {
        Grid {
            cfg,
            window: Vec::new(),
            band_u: Vec::new(),
            band_v: Vec::new(),
            levels: None,
            evaluations: 0,
        }
    }

    /// The configuration.
    pub const fn config(&self) -> &GridConfig {
        &self.cfg
    }

    /// Window evaluations since this searcher was made.
    pub const fn evaluations(&self) -> u32 {
        self.evaluations
    }

    /// Pixels of the window of the last search.
    pub fn window_len(&self) -> usize {
        self.window.len()
    }

    /// The grid around `(x0, y0)`. `Ok(None)` when a window pixel lies
    /// outside the frame or the buffered rows (`img` returns `None`), or the
    /// window holds no contrast (all its pixels equal), as the reference
    /// returns `None`. The reference also refuses `hi - lo < 1e-3`; with 8-bit
    /// samples `hi - lo >= 1/255` whenever both groups exist, so that test is
    /// the emptiness of the `lo` group. Also `Ok(None)` when the coarse
    /// screen turns the window away (module docs, *Coarse screen*).
    ///
    /// # Errors
    /// [`Error::BadConfig`] if the window outgrows `N`, which
    /// [`Grid::new`]'s capacity check rules out.
    ///
    /// # Work bound
    /// See [`Grid`]: [`GridConfig::coarse_evaluations`] when the coarse
    /// screen turns the window away (`Ok(None)`), exactly [`grid_work`] when
    /// a window is found.
    pub fn search<I: Window>(
        &mut self,
        img: &I,
        x0: Coord,
        y0: Coord,
    ) -> Result<Option<GridResult>, Error> {
        self.levels = None;
        self.window.clear();
        let (Some(ci), Some(cj)) = (round_coord(x0), round_coord(y0)) else {
            return Ok(None);
        };
        let r = i64::from(self.cfg.window.to_bits());
        let r2 = r.saturating_mul(r);
        // ceil(window) + 1, window < 2^15 px.
        let ri = i32::try_from(r.saturating_add(0xffff) >> 16)
            .unwrap_or(0)
            .saturating_add(1);
        let mut hist = [0u32; 256];
        for dj in ri.saturating_neg()..=ri {
            for di in ri.saturating_neg()..=ri {
                let (i, j) = (ci.saturating_add(di), cj.saturating_add(dj));
                let dx = i64::from(i)
                    .saturating_mul(1 << 16)
                    .saturating_sub(i64::from(x0.to_bits()));
                let dy = i64::from(j)
                    .saturating_mul(1 << 16)
                    .saturating_sub(i64::from(y0.to_bits()));
                if dx.saturating_mul(dx).saturating_add(dy.saturating_mul(dy)) > r2 {
                    continue;
                }
                let Some(value) = img.sample(i, j) else {
                    return Ok(None);
                };
                let to_coord = |v: i64| Coord::from_bits(i32::try_from(v).unwrap_or(0));
                let px = WindowPixel {
                    dx: to_coord(dx),
                    dy: to_coord(dy),
                    value,
                };
                if self.window.push(px).is_err() {
                    return Err(Error::BadConfig);
                }
                if let Some(h) = hist.get_mut(usize::from(value)) {
                    *h = h.saturating_add(1);
                }
            }
        }
        let n = u32::try_from(self.window.len()).unwrap_or(u32::MAX);
        // Median: the sample of rank n / 2 in ascending order.
        let rank = n / 2;
        let (mut cum, mut med) = (0u32, None);
        for (v, &h) in (0u32..).zip(hist.iter()) {
            cum = cum.saturating_add(h);
            if med.is_none() && cum > rank {
                med = Some(v);
            }
        }
        let Some(med) = med else {
            return Ok(None);
        };
        let (mut n_lo, mut s_lo, mut n_hi, mut s_hi, mut s_sq) = (0u64, 0u64, 0u64, 0u64, 0u64);
        for (v, &h) in (0u64..).zip(hist.iter()) {
            let (h, sum) = (u64::from(h), u64::from(h).saturating_mul(v));
            if v < u64::from(med) {
                n_lo = n_lo.saturating_add(h);
                s_lo = s_lo.saturating_add(sum);
            } else {
                n_hi = n_hi.saturating_add(h);
                s_hi = s_hi.saturating_add(sum);
            }
            s_sq = s_sq.saturating_add(sum.saturating_mul(v));
        }
        if n_lo == 0 || n_hi == 0 {
            return Ok(None);
        }
        // Means as Level bits (Q.22): sums < 2^26, times 2^22 < 2^48.
        let mean = |s: u64, k: u64| {
            let s = i64::try_from(s)
                .unwrap_or(i64::MAX)
                .saturating_mul(1 << LEVEL_FRAC);
            div64(s, i64::try_from(k).unwrap_or(i64::MAX))
        };
        let (lo, hi) = (mean(s_lo, n_lo), mean(s_hi, n_hi));
        self.levels = Some((lo, hi));
        let sum = s_lo.saturating_add(s_hi);
        if let Some(min_r2) = self.cfg.coarse_r2 {
            let coarse = self.coarse_min(lo, hi);
            self.evaluations = self
                .evaluations
                .saturating_add(self.cfg.coarse_evaluations());
            if r2_of(coarse, n, sum, s_sq) < i64::from(min_r2.to_bits()) {
                return Ok(None);
            }
        }

        // The lowest score of each orientation, for the sub-step angle.
        let mut mins = [i64::MAX; MAX_ANGLES];
        let best = self.scan(lo, hi, |p, s| {
            if let Some(m) = mins.get_mut(usize::from(p.ka)) {
                *m = (*m).min(s.to_bits());
            }
        })?;
        let Some((score, point)) = best else {
            return Ok(None);
        };
        let r2 = r2_of(score.to_bits(), n, sum, s_sq);
        // The grid point's offset from the candidate in the frame: `ou (c,
        // s) + ov (-s, c)`, Q.46 (each product below 2^54), rounded half up
        // to a Coord LSB.
        let rot = Rotation::new(self.angle(point.ka));
        let (ou, ov) = (self.cfg.offset(point.ku), self.cfg.offset(point.kv));
        let (ox, oy) = (
            q46_to_q16(
                rot.c
                    .saturating_mul(ou)
                    .saturating_sub(rot.s.saturating_mul(ov)),
            ),
            q46_to_q16(
                rot.s
                    .saturating_mul(ou)
                    .saturating_add(rot.c.saturating_mul(ov)),
            ),
        );
        let at = |base: Coord, o: i64| {
            base.saturating_add(Coord::from_bits(i32::try_from(o).unwrap_or(0)))
        };
        let level = |v: i64| Level::from_bits(i32::try_from(v).unwrap_or(0));
        Ok(Some(GridResult {
            x: at(x0, ox),
            y: at(y0, oy),
            theta: self.angle(point.ka),
            theta_sub: sub_step(self.angle(point.ka), point.ka, self.cfg.angles, &mins),
            point,
            lo: level(lo),
            hi: level(hi),
            score,
            r2: Ratio::from_bits(
                i32::try_from(r2.clamp(i64::from(i32::MIN), i64::from(i32::MAX))).unwrap_or(0),
            ),
        }))
    }

    /// The coarse screen's lowest sum of squared residuals ([`SumSq`]
    /// bits) on the loaded window, levels `lo`, `hi` ([`Level`] bits): per
    /// orientation of the grid and per point of the 3 x 3 of `{-half_range,
    /// 0, half_range}` along the two line normals (the grid's corners, the
    /// middles of its sides and its centre), every pixel wholly on the side
    /// of each line its centre lies on (`P > ou`, `Q > ov`, exact in Q.46):
    /// `hi` where both sides agree, `lo` elsewhere, each square rounded as
    /// the grid's ([`sq_round`]).
    ///
    /// # Work bound
    /// [`GridConfig::coarse_evaluations`] window evaluations: per
    /// orientation one pass over the window (two projections, two squares,
    /// nine compare-adds per pixel).
    fn coarse_min(&self, lo: i64, hi: i64) -> i64 {
        // -half_range, 0 and half_range (the grid's first and last offsets
        // are exactly -+half_range); |offset| <= 2^24 (256 px): below 2^54
        // in Q.46.
        let last = self.cfg.positions.saturating_sub(1);
        let [o0, o1, o2] =
            [self.cfg.offset(0), 0, self.cfg.offset(last)].map(|o| o.wrapping_shl(30));
        // Every pixel's q0 (below 2^41) summed in `base`, and its q1 - q0,
        // which a point adds where both sides agree: at most 2^18 pixels
        // (`Grid::new`), so every sum stays below 2^59 and the wrapping adds
        // never wrap. |v - lo|, |v - hi| < 2^31 (levels and samples in
        // 0..=255).
        let mut base = 0i64;
        let mut d = [0i64; N];
        for (p, dk) in self.window.iter().zip(d.iter_mut()) {
            let v = i64::from(p.value) << LEVEL_FRAC;
            let q0 = sq_round(v.wrapping_sub(lo));
            *dk = sq_round(v.wrapping_sub(hi)).wrapping_sub(q0);
            base = base.wrapping_add(q0);
        }
        let mut best = i64::MAX;
        for ka in 0..self.cfg.angles {
            let rot = Rotation::new(self.angle(ka));
            // The lines' positions are ordered (o0 <= o1 <= o2), so a pixel's
            // sides of the three positions of a line are fixed by how many
            // it lies beyond (`pu > o`): 0 to 3. Its q1 - q0 goes into the
            // cell of its two counts, once; a point (i, j) then sums the
            // cells where both lines' sides agree, `(cu > i) == (cv > j)`.
            let mut cells = [0i64; 16];
            for (p, &dk) in self.window.iter().zip(d.iter()) {
                // |c|, |s| <= 2^30 and |dx|, |dy| < 2^24 (Q16.16 within 256
                // px): each product below 2^54, the sums below 2^55.
                let (dx, dy) = (i64::from(p.dx.to_bits()), i64::from(p.dy.to_bits()));
                let pu = rot.c.wrapping_mul(dx).wrapping_add(rot.s.wrapping_mul(dy));
                let pv = rot.c.wrapping_mul(dy).wrapping_sub(rot.s.wrapping_mul(dx));
                // Counts of at most 3, a cell index below 16: no wrap.
                let count = |t: i64| {
                    usize::from(t > o0)
                        .wrapping_add(usize::from(t > o1))
                        .wrapping_add(usize::from(t > o2))
                };
                let cell = count(pu).wrapping_mul(4).wrapping_add(count(pv));
                if let Some(c) = cells.get_mut(cell) {
                    *c = c.wrapping_add(dk);
                }
            }
            let mut acc = [0i64; COARSE_POINTS as usize];
            for (k, a) in acc.iter_mut().enumerate() {
                let (i, j) = (k / 3, k % 3);
                for (cell, &c) in cells.iter().enumerate() {
                    if (cell / 4 > i) == (cell % 4 > j) {
                        *a = a.wrapping_add(c);
                    }
                }
            }
            for a in acc {
                best = best.min(base.wrapping_add(a));
            }
        }
        best
    }

    /// The score of grid point `p` on the window of the last search (for
    /// cross-checks: the search takes the minimum of these). `None` before a
    /// search, after one that returned no result, or outside the grid.
    ///
    /// # Work bound
    /// One window evaluation (not counted in [`Grid::evaluations`]).
    pub fn score_at(&self, p: GridPoint) -> Option<SumSq> {
        let (lo, hi) = self.levels?;
        if p.ku >= self.cfg.positions || p.kv >= self.cfg.positions || p.ka >= self.cfg.angles {
            return None;
        }
        let rot = Rotation::new(self.angle(p.ka));
        Some(self.score(&rot, self.cfg.offset(p.ku), self.cfg.offset(p.kv), lo, hi))
    }

    /// Orientation `ka` of the grid.
    fn angle(&self, ka: u16) -> Angle {
        Angle::from_fraction(u32::from(ka), u32::from(self.cfg.angles)).unwrap_or(Angle::ZERO)
    }

    /// Sum of squared residuals of the model with rotation `rot` whose
    /// lines lie `ou`, `ov` ([`Coord`] bits) from the candidate along their
    /// normals, levels `lo`, `hi` ([`Level`] bits): the definition the
    /// search's decomposition reproduces exactly.
    fn score(&self, rot: &Rotation, ou: i64, ov: i64, lo: i64, hi: i64) -> SumSq {
        let span = hi.saturating_sub(lo);
        // Q.46 line positions (|ou|, |ov| <= 2^24).
        let (u, v) = (ou.saturating_mul(1 << 30), ov.saturating_mul(1 << 30));
        let mut acc = 0i64;
        for p in &self.window {
            let (pu, pv) = rot.project(i64::from(p.dx.to_bits()), i64::from(p.dy.to_bits()));
            let l = lo.saturating_sub(i64::from(p.value) << LEVEL_FRAC);
            let sq = rot.pixel_sq(
                q46_to_q30(pu.saturating_sub(u)),
                q46_to_q30(pv.saturating_sub(v)),
                l,
                span,
            );
            acc = acc.saturating_add(sq);
        }
        SumSq::from_bits(acc)
    }

    /// Every grid point scored on the loaded window (levels `lo`, `hi`,
    /// [`Level`] bits); the lowest score and its point, the first in the
    /// loop order `ka`, `kv`, `ku` on ties. `None` when the grid is empty.
    /// `visit` sees every grid point's score, in loop order.
    ///
    /// # Errors
    /// [`Error::BadConfig`] if the window outgrows `N` (ruled out by
    /// [`Grid::new`]).
    fn scan(
        &mut self,
        lo: i64,
        hi: i64,
        mut visit: impl FnMut(GridPoint, SumSq),
    ) -> Result<Option<(SumSq, GridPoint)>, Error> {
        let span = hi.saturating_sub(lo);
        let mut best: Option<(SumSq, GridPoint)> = None;
        // Positions per axis, at most MAX_POSITIONS (Grid::new).
        let np = usize::from(self.cfg.positions).min(MAX_POSITIONS);
        // The grid offsets as Q.46 line positions, once per search: |offset|
        // <= 2^24 (256 px), so below 2^54.
        let mut lines = [0i64; MAX_POSITIONS];
        for (k, o) in (0..self.cfg.positions).zip(lines.iter_mut()) {
            *o = self.cfg.offset(k).wrapping_shl(30);
        }
        // The first line's terms per grid point (`sum D + sum X` of the
        // module docs), row kv, column ku.
        let mut table = [0i64; MAX_POSITIONS * MAX_POSITIONS];
        // The pixels one line cuts at one position, sorted by the other
        // projection.
        let mut cuts: Vec<Cut, N> = Vec::new();
        for ka in 0..self.cfg.angles {
            let rot = Rotation::new(self.angle(ka));
            self.load_orientation(&rot, lo, span)?;
            // `t = round((own - u) / 2^16) + hb = (own - ut) >> 16` with `ut
            // = u - 2^15 - hb 2^16` (adding a multiple of 2^16 commutes with
            // the floor), `t > 0` from `own >= cut = ut + 2^16` on, `t >=
            // ab` from `own >= ut + ab 2^16 = cut + width` on: `cut = u +
            // shift` (hb < 2^30, ab < 2^31: below 2^47). Both lines take
            // the same positions: one list of cuts.
            let shift = (1i64 << 15).wrapping_sub(rot.hb << 16);
            let width = rot.ab.saturating_sub(1) << 16;
            let mut at = [0i64; MAX_POSITIONS];
            for (a, l) in at.iter_mut().zip(lines) {
                // Below 2^54 + 2^47: no wrap.
                *a = l.wrapping_add(shift);
            }
            let at = at.get(..np).unwrap_or(&[]);

            // Phase 1, per first-line position ku: the pixels it cuts, their
            // terms on either side of the second line, swept over kv.
            let mut cut = (0usize, 0usize);
            for (ku, &c1) in at.iter().enumerate() {
                cut = cut_run(&self.band_u, cut, c1, width);
                load_cuts(&mut cuts, &rot, &self.band_u, cut, c1, span)?;
                let mut sweep = Sweep::new(&cuts);
                for (kv, &c2) in at.iter().enumerate() {
                    sweep.advance(c2);
                    // The pixels both lines cut: those of the run whose other
                    // projection lies in the second line's band, a
                    // contiguous part of the sorted cuts from where the
                    // sweep stands.
                    let both = sweep.band(c2.wrapping_add(width));
                    let mut acc = sweep.sum();
                    let t2 = c2.wrapping_sub(1 << 16);
                    for e in both {
                        let Some(p) = self.band_u.get(e.at as usize) else {
                            continue;
                        };
                        acc = acc.wrapping_add(both_lines(&rot, p, e, t2, span));
                    }
                    if let Some(x) = table.get_mut(kv.wrapping_mul(np).wrapping_add(ku)) {
                        *x = acc;
                    }
                }
            }

            // Phase 2, per second-line position kv (the loop order): the
            // pixels the second line cuts, swept over ku, plus the quadrant
            // sum and phase 1's table.
            let c0 = at.first().copied().unwrap_or(shift);
            let mut v_ref = c0;
            let mut quad = 0i64;
            for p in &self.band_u {
                // At most 2^18 pixels of q < 2^40: below 2^58.
                quad = quad.wrapping_add(p.side_sq((p.own >= c0) == (p.other >= c0)));
            }
            let mut u_lo = walk(&self.band_u, 0, |p| p.own < c0);
            let mut v_lo = walk(&self.band_v, 0, |p| p.own < c0);
            let mut cut = (0usize, 0usize);
            for (kv, &c2) in at.iter().enumerate() {
                cut = cut_run(&self.band_v, cut, c2, width);
                load_cuts(&mut cuts, &rot, &self.band_v, cut, c2, span)?;
                let mut sweep = Sweep::new(&cuts);
                for (ku, &c1) in at.iter().enumerate() {
                    sweep.advance(c1);
                    // Move the first line from the last point's position to
                    // c1 (the second at v_ref), then the second from v_ref
                    // to c2: the pixels that change sides flip between
                    // black and white (each change below 2^40).
                    let moved = move_line(&self.band_u, &mut u_lo, c1, v_ref)
                        .wrapping_add(move_line(&self.band_v, &mut v_lo, c2, c1));
                    // Below 2^58 (every pixel's q), as the sums below.
                    quad = quad.wrapping_add(moved);
                    v_ref = c2;
                    let part = table
                        .get(kv.wrapping_mul(np).wrapping_add(ku))
                        .copied()
                        .unwrap_or(0);
                    let score = SumSq::from_bits(quad.wrapping_add(part).wrapping_add(sweep.sum()));
                    // ku, kv < np <= MAX_POSITIONS: fit u16.
                    let point = GridPoint {
                        ku: ku as u16,
                        kv: kv as u16,
                        ka,
                    };
                    visit(point, score);
                    self.evaluations = self.evaluations.saturating_add(1);
                    if best.is_none_or(|(b, _)| score < b) {
                        best = Some((score, point));
                    }
                }
            }
        }
        Ok(best)
    }

    /// The per-orientation band lists: every window pixel's projections,
    /// sorted by the first line's (`band_u`) and by the second's (`band_v`).
    fn load_orientation(&mut self, rot: &Rotation, lo: i64, span: i64) -> Result<(), Error> {
        self.band_u.clear();
        self.band_v.clear();
        for p in &self.window {
            let (pu, pv) = rot.project(i64::from(p.dx.to_bits()), i64::from(p.dy.to_bits()));
            // |l| < 2^30: lo and the sample both lie in [0, 255 * 2^22].
            let l = i32::try_from(lo.saturating_sub(i64::from(p.value) << LEVEL_FRAC)).unwrap_or(0);
            // value - hi = -(l + span), in (-2^30, 2^30) likewise.
            let l_hi = i64::from(l).saturating_add(span);
            let px = BandPixel {
                own: pu,
                other: pv,
                q: [sq_round(i64::from(l)), sq_round(l_hi)],
                ls: [l, i32::try_from(l_hi.saturating_neg()).unwrap_or(0)],
            };
            let ok = self.band_u.push(px).is_ok()
                && self
                    .band_v
                    .push(BandPixel {
                        own: pv,
                        other: pu,
                        ..px
                    })
                    .is_ok();
            if !ok {
                return Err(Error::BadConfig);
            }
        }
        self.band_u.sort_unstable_by_key(|p| p.own);
        self.band_v.sort_unstable_by_key(|p| p.own);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use std::vec::Vec as StdVec;

    /// The sub-step angle is the vertex of the V through the three lowest
    /// scores, cyclically at both ends of the grid, and the grid's own
    /// angle where the V is undefined.
    #[test]
    fn sub_step_is_the_vertex_of_the_v() {
        let step = 65536.0 / 9.0;
        for (ka, x0) in [(3u16, 0.3f64), (3, -0.45), (0, -0.2), (8, 0.4), (4, 0.0)] {
            // S(k) = 1000 |k - ka - x0| + 50 around ka (the rest higher).
            let mut mins = [i64::MAX; MAX_ANGLES];
            for k in 0..9i64 {
                let d = (k - i64::from(ka) + 13).rem_euclid(9) - 4;
                mins[k as usize] = (1e6 * ((d as f64) - x0).abs()) as i64 + 50;
            }
            let theta = Angle::from_fraction(u32::from(ka), 9).unwrap();
            let got = sub_step(theta, ka, 9, &mins);
            let off = i32::from(got.0.wrapping_sub(theta.0) as i16);
            let want = x0 * step;
            assert!(
                (f64::from(off) - want).abs() <= 1.0,
                "{ka} {x0}: {off} {want}"
            );
        }
        // Equal scores, or fewer than three orientations: the grid's angle.
        let flat = [7i64; MAX_ANGLES];
        let theta = Angle::from_fraction(2, 9).unwrap();
        assert_eq!(sub_step(theta, 2, 9, &flat), theta);
        let mut two = [i64::MAX; MAX_ANGLES];
        two[0] = 5;
        two[1] = 9;
        assert_eq!(sub_step(Angle::ZERO, 0, 2, &two), Angle::ZERO);
        // At most half a step either way, whatever the scores.
        let mut lop = [0i64; MAX_ANGLES];
        lop[1] = i64::MAX >> 6;
        let got = sub_step(Angle::ZERO, 0, 9, &lop);
        assert_eq!(i32::from(got.0 as i16), -3641);
    }

    /// The reference's `halfplane_coverage` (f64).
    fn coverage_f64(d: f64, nx: f64, ny: f64) -> f64 {
        let a = nx.abs().max(ny.abs());
        let b = nx.abs().min(ny.abs());
        let t = d + 0.5 * (a + b);
        if t <= 0.0 {
            0.0
        } else if t >= a + b {
            1.0
        } else if b < 1e-12 {
            t / a
        } else if t < b {
            t * t / (2.0 * a * b)
        } else if t <= a {
            (t - 0.5 * b) / a
        } else {
            let s = a + b - t;
            1.0 - s * s / (2.0 * a * b)
        }
    }

    struct Frame {
        w: i32,
        h: i32,
        pix: StdVec<u8>,
    }

    impl Window for Frame {
        fn sample(&self, x: i32, y: i32) -> Option<Sample> {
            if x < 0 || y < 0 || x >= self.w || y >= self.h {
                return None;
            }
            self.pix.get((y * self.w + x) as usize).copied()
        }
    }

    fn q(v: f64) -> Coord {
        Coord::from_num(v)
    }

    /// A frame drawn from the grid model itself at `(x, y, theta_deg)`.
    fn model_frame(x: f64, y: f64, deg: f64, lo: f64, hi: f64) -> Frame {
        let (w, h) = (32, 32);
        let (s, c) = deg.to_radians().sin_cos();
        let mut pix = StdVec::new();
        for j in 0..h {
            for i in 0..w {
                let (dx, dy) = (f64::from(i) - x, f64::from(j) - y);
                let a = coverage_f64(c * dx + s * dy, c, s);
                let b = coverage_f64(-s * dx + c * dy, -s, c);
                let wv = a * b + (1.0 - a) * (1.0 - b);
                pix.push((lo + (hi - lo) * wv).round() as u8);
            }
        }
        Frame { w, h, pix }
    }

    /// The per-pixel formula without any decomposition (saturating `i64`
    /// throughout), the bit-exact reference of `score`.
    fn old_score<const N: usize>(g: &Grid<N>, p: GridPoint) -> i64 {
        fn shr_round(v: i64, k: u32) -> i64 {
            let half = 1i64.checked_shl(k.saturating_sub(1)).unwrap_or(0);
            v.saturating_add(half) >> k
        }
        fn mul_q30(a: i64, b: i64) -> i64 {
            shr_round(a.saturating_mul(b), 30)
        }
        fn coverage(r: &Rotation, d: i64) -> i64 {
            let (a, b) = (r.a, r.b);
            let ab = a.saturating_add(b);
            let t = d.saturating_add(ab >> 1);
            let v = if t <= 0 {
                0
            } else if t >= ab {
                ONE_Q30
            } else if b == 0 {
                mul_q30(t, r.inv_a)
            } else if t < b {
                mul_q30(mul_q30(t, t), r.inv_2ab)
            } else if t <= a {
                mul_q30(t.saturating_sub(b >> 1), r.inv_a)
            } else {
                let s = ab.saturating_sub(t);
                ONE_Q30.saturating_sub(mul_q30(mul_q30(s, s), r.inv_2ab))
            };
            v.clamp(0, ONE_Q30)
        }
        let (lo, hi) = g.levels.unwrap();
        let rot = Rotation::new(g.angle(p.ka));
        // The lines' offsets along their normals, Q.46.
        let (ou, ov) = (g.cfg.offset(p.ku) << 30, g.cfg.offset(p.kv) << 30);
        let span = hi.saturating_sub(lo);
        let mut acc = 0i64;
        for p in &g.window {
            let dx = i64::from(p.dx.to_bits());
            let dy = i64::from(p.dy.to_bits());
            let du = shr_round(
                rot.c
                    .saturating_mul(dx)
                    .saturating_add(rot.s.saturating_mul(dy))
                    .saturating_sub(ou),
                16,
            );
            let dv = shr_round(
                rot.c
                    .saturating_mul(dy)
                    .saturating_sub(rot.s.saturating_mul(dx))
                    .saturating_sub(ov),
                16,
            );
            let ca = coverage(&rot, du);
            let cb = coverage(&rot, dv);
            let w = ONE_Q30
                .saturating_sub(ca)
                .saturating_sub(cb)
                .saturating_add(mul_q30(ca, cb).saturating_mul(2));
            let model = lo.saturating_add(mul_q30(span, w));
            let e = model.saturating_sub(i64::from(p.value).saturating_mul(1 << LEVEL_FRAC));
            let sq = i64::try_from(e.unsigned_abs().saturating_mul(e.unsigned_abs()))
                .unwrap_or(i64::MAX);
            acc = acc.saturating_add(shr_round(sq, LEVEL_FRAC));
        }
        acc
    }

    /// The search's decomposition (quadrant sums plus the pixels the lines
    /// cut) gives, at every grid point, exactly the direct per-pixel sum,
    /// which is bit for bit the formula before the decomposition.
    #[test]
    fn decomposed_scores_equal_the_direct_definition() {
        let mut checked = 0usize;
        for (d_min, deg, lo, hi, fx, fy) in [
            (24.0, 40.0, 30.0, 220.0, 0.55, 0.3),
            (24.0, 0.0, 10.0, 250.0, 0.0, 0.0),
            (24.0, 90.0, 100.0, 140.0, 0.25, 0.75),
            (30.0, 13.7, 0.0, 255.0, 0.91, 0.07),
            (36.0, 121.0, 60.0, 61.0, 0.5, 0.5),
            (24.0, 170.0, 255.0, 0.0, 0.33, 0.66),
        ] {
            let cfg = GridConfig::for_diameters(Length::from_num(d_min));
            let mut g = Grid::<400>::new(cfg).unwrap();
            let frame = model_frame(15.0 + fx, 16.0 + fy, deg, lo, hi);
            let (x0, y0) = (q(15.3 + 0.1 * fx), q(15.8 + 0.2 * fy));
            let r = g.search(&frame, x0, y0).unwrap().unwrap();
            let (l, h) = g.levels.unwrap();
            let mut all = StdVec::new();
            let best = g.scan(l, h, |p, s| all.push((p, s))).unwrap().unwrap();
            assert_eq!(best, (r.score, r.point));
            assert_eq!(all.len(), cfg.evaluations() as usize);
            for (p, s) in all {
                assert_eq!(g.score_at(p), Some(s), "{p:?}");
                assert_eq!(old_score(&g, p), s.to_bits(), "{p:?}");
                checked += 1;
            }
        }
        assert_eq!(checked, 6 * 3969);
        // Other grids: one position, two, the most the table holds, a wider
        // range, a finer angle step.
        for (positions, half_range, angles) in [
            (1, 0.0, 3),
            (2, 0.5, 9),
            (32, 1.0, 2),
            (7, 2.5, 5),
            (21, 1.0, 18),
        ] {
            // The decomposition alone: no coarse screen (with 2 angles it
            // turns this 61 degree frame away).
            let cfg = GridConfig {
                positions,
                half_range: q(half_range),
                angles,
                coarse_r2: None,
                ..GridConfig::for_diameters(Length::from_num(30))
            };
            let mut g = Grid::<400>::new(cfg).unwrap();
            let frame = model_frame(15.4, 16.2, 61.0, 20.0, 230.0);
            let r = g.search(&frame, q(15.7), q(16.1)).unwrap().unwrap();
            let (l, h) = g.levels.unwrap();
            let mut all = StdVec::new();
            let best = g.scan(l, h, |p, s| all.push((p, s))).unwrap().unwrap();
            assert_eq!(best, (r.score, r.point));
            assert_eq!(all.len(), cfg.evaluations() as usize);
            for (p, s) in all {
                assert_eq!(old_score(&g, p), s.to_bits(), "{cfg:?} {p:?}");
            }
        }
    }

    /// The RAM the module docs state: 92 bytes per pixel of `N`.
    #[test]
    fn ram_per_pixel_is_as_documented() {
        use core::mem::size_of;
        assert_eq!(size_of::<WindowPixel>(), 12);
        assert_eq!(size_of::<BandPixel>(), 40);
        let per_pixel = size_of::<WindowPixel>() + 2 * size_of::<BandPixel>();
        assert_eq!(per_pixel, 92);
        let grid = size_of::<Grid<134>>();
        assert!(
            grid >= 134 * per_pixel && grid < 134 * per_pixel + 128,
            "{grid}"
        );
    }

    #[test]
    fn coverage_matches_the_reference_formula() {
        let lsb = 2f64.powi(-30);
        let mut worst_grid: f64 = 0.0;
        for ka in 0..180u32 {
            let theta = Angle::from_fraction(ka, 180).unwrap();
            let rot = Rotation::new(theta);
            let (c, s) = (rot.c as f64 * lsb, rot.s as f64 * lsb);
            let (a, b) = (c.abs().max(s.abs()), c.abs().min(s.abs()));
            // Half an LSB each: the test's rounding of d, (a + b) / 2 and b / 2
            // (each times the slope 1/a <= sqrt 2); the reciprocal 1/a (times
            // t - b/2 <= a) and the last product; t^2 (times 1/(2ab)).
            let inv = if b > 0.0 { 1.0 / (2.0 * a * b) } else { 0.0 };
            let bound = lsb * (1.5 * core::f64::consts::SQRT_2 + 1.0 + 0.5 * inv + 0.05);
            let mut worst: f64 = 0.0;
            for step in -900..=900 {
                let d = f64::from(step) / 1000.0;
                let got = rot.coverage((d / lsb).round() as i64).to_num::<f64>();
                worst = worst.max((got - coverage_f64(d, c, s)).abs());
            }
            assert!(worst <= bound, "ka {ka}: {worst} > {bound}");
            if ka % 20 == 0 {
                worst_grid = worst_grid.max(worst);
            }
        }
        // On the 20 degree grid (b >= sin 20 deg): within 4 LSB.
        assert!(worst_grid <= 4.0 * lsb, "{worst_grid}");
    }

    #[test]
    fn defaults_mirror_the_reference() {
        let g = GridConfig::for_diameters(Length::from_num(24));
        assert_eq!((g.positions, g.angles, g.evaluations()), (21, 9, 3969));
        assert_eq!((g.coarse_r2, g.coarse_evaluations()), (Some(COARSE_R2), 81));
        assert_eq!(grid_work(&g), 3969 + 81);
        let off = GridConfig {
            coarse_r2: None,
            ..g
        };
        assert_eq!(grid_work(&off), 3969);
        assert!((g.window.to_num::<f64>() - (0.9 * 0.7 * 0.5 * 24.0 - 1.75)).abs() < 1e-5);
        assert_eq!(window_capacity(g.window), 134);
        let g48 = GridConfig::for_diameters(Length::from_num(48));
        assert_eq!(window_capacity(g48.window), 623);
        assert_eq!(
            GridConfig::for_diameters(Length::from_num(4)).window,
            Length::from_num(2)
        );
        // Grid offsets: exact tenths to half an LSB, no drift.
        for k in 0..21u16 {
            let want = -1.0 + f64::from(k) * 0.1;
            assert!((g.offset(k) as f64 / 65536.0 - want).abs() <= 0.5 / 65536.0);
        }
        assert_eq!(
            (g.offset(0), g.offset(10), g.offset(20)),
            (-65536, 0, 65536)
        );
    }

    #[test]
    fn capacity_bounds_every_window() {
        for tenths in 20..80 {
            let window = Length::from_num(f64::from(tenths) / 10.0);
            let cap = window_capacity(window);
            let r2 = window.to_num::<f64>().powi(2);
            for f in 0..25 {
                let (fx, fy) = (f64::from(f % 5) / 5.0, f64::from(f / 5) / 5.0);
                let mut count = 0;
                for j in -10..=10 {
                    for i in -10..=10 {
                        if (f64::from(i) - fx).powi(2) + (f64::from(j) - fy).powi(2) <= r2 {
                            count += 1;
                        }
                    }
                }
                assert!(count <= cap, "window {window}: {count} > {cap}");
            }
        }
    }

    #[test]
    fn finds_the_grid_point_of_a_model_frame() {
        let cfg = GridConfig::for_diameters(Length::from_num(24));
        let mut g = Grid::<134>::new(cfg).unwrap();
        // Candidate at (15.25, 16.5); truth at grid point (13, 8, 2): 0.3 px
        // along the marker's u axis (cos, sin of 40 degrees, ka = 2) and
        // -0.2 px along its v axis (-sin, cos).
        let (sn, cs) = 40f64.to_radians().sin_cos();
        let (tx, ty) = (15.25 + 0.3 * cs + 0.2 * sn, 16.5 + 0.3 * sn - 0.2 * cs);
        let frame = model_frame(tx, ty, 40.0, 30.0, 220.0);
        let r = g.search(&frame, q(15.25), q(16.5)).unwrap().unwrap();
        assert_eq!(
            r.point,
            GridPoint {
                ku: 13,
                kv: 8,
                ka: 2
            }
        );
        assert_eq!(r.theta, Angle::from_fraction(2, 9).unwrap());
        // The reported centre: the grid point's offset rotated into the
        // frame (the binary angle is at most 0.003 degrees off).
        assert!((r.x.to_num::<f64>() - tx).abs() < 1e-4, "{}", r.x);
        assert!((r.y.to_num::<f64>() - ty).abs() < 1e-4, "{}", r.y);
        // The frame holds the model rounded to whole grey levels.
        assert!(r.r2.to_num::<f64>() > 0.98, "{}", r.r2);
        assert!(r.lo < r.hi);
        assert_eq!(g.evaluations(), grid_work(&cfg));
        assert_eq!(g.score_at(r.point), Some(r.score));
        for ka in 0..9 {
            for kv in 0..21 {
                for ku in 0..21 {
                    assert!(g.score_at(GridPoint { ku, kv, ka }).unwrap() >= r.score);
                }
            }
        }
        assert_eq!(
            g.score_at(GridPoint {
                ku: 21,
                kv: 0,
                ka: 0
            }),
            None
        );
        // The work does not depend on the pixels.
        let other = model_frame(14.0, 17.0, 100.0, 90.0, 100.0);
        assert!(g.search(&other, q(14.4), q(16.6)).unwrap().is_some());
        assert_eq!(g.evaluations(), 2 * grid_work(&cfg));
    }

    /// The coarse screen's score is its definition, pixel by pixel in f64:
    /// per orientation and coarse point, each pixel at `hi` where its
    /// centre lies on the same side of both lines, `lo` elsewhere.
    #[test]
    fn the_coarse_score_is_the_hard_quadrant_model() {
        let cfg = GridConfig::for_diameters(Length::from_num(24));
        let mut g = Grid::<134>::new(cfg).unwrap();
        let mut rng = crate::rng::Xorshift64::new(0xc0a5);
        for case in 0..40u32 {
            let deg = f64::from(case) * 9.7;
            let frame = model_frame(15.0 + f64::from(case % 7) * 0.1, 16.2, deg, 40.0, 210.0);
            // Noise on the frame, so that no window is the model.
            let mut noisy = frame.pix.clone();
            for p in &mut noisy {
                *p = p.saturating_add((rng.step() % 9) as u8).saturating_sub(4);
            }
            let noisy = Frame {
                pix: noisy,
                ..frame
            };
            let (x0, y0) = (q(15.3), q(15.9));
            let _ = g.search(&noisy, x0, y0).unwrap();
            let (lo, hi) = g.levels.unwrap();
            let got = g.coarse_min(lo, hi);
            let (flo, fhi) = (lo as f64 / 4194304.0, hi as f64 / 4194304.0);
            let mut want = f64::INFINITY;
            for ka in 0..9u16 {
                let (sn, cs) = sin_cos(g.angle(ka));
                let (sn, cs) = (sn.to_num::<f64>(), cs.to_num::<f64>());
                for ou in [-1.0, 0.0, 1.0] {
                    for ov in [-1.0, 0.0, 1.0] {
                        let mut ss = 0.0;
                        for p in &g.window {
                            let (dx, dy) = (p.dx.to_num::<f64>(), p.dy.to_num::<f64>());
                            let (pu, pv) = (cs * dx + sn * dy, cs * dy - sn * dx);
                            let m = if (pu > ou) == (pv > ov) { fhi } else { flo };
                            ss += (m - f64::from(p.value)).powi(2);
                        }
                        want = want.min(ss);
                    }
                }
            }
            let got = got as f64 / 4194304.0;
            // Each pixel's square is rounded to 2^-22 once.
            assert!(
                (got - want).abs() <= g.window.len() as f64 / 4194304.0,
                "{got} {want}"
            );
        }
    }

    /// A window of noise is turned away by the coarse screen after its 81
    /// evaluations; a marker's passes it and takes the whole grid, with
    /// the same result as without the screen.
    #[test]
    fn the_coarse_screen_turns_noise_away_and_keeps_markers() {
        let cfg = GridConfig::for_diameters(Length::from_num(24));
        let off = GridConfig {
            coarse_r2: None,
            ..cfg
        };
        let mut g = Grid::<134>::new(cfg).unwrap();
        let mut g_off = Grid::<134>::new(off).unwrap();
        let mut rng = crate::rng::Xorshift64::new(0x5eed);
        let noise = Frame {
            w: 32,
            h: 32,
            pix: (0..32 * 32)
                .map(|_| 100 + (rng.step() % 56) as u8)
                .collect(),
        };
        assert_eq!(g.search(&noise, q(16.0), q(16.0)), Ok(None));
        assert_eq!(g.evaluations(), cfg.coarse_evaluations());
        assert!(g_off.search(&noise, q(16.0), q(16.0)).unwrap().is_some());
        let frame = model_frame(15.5, 16.3, 40.0, 30.0, 220.0);
        let (x0, y0) = (q(15.2), q(16.6));
        let with = g.search(&frame, x0, y0).unwrap();
        let without = g_off.search(&frame, x0, y0).unwrap();
        assert!(with.is_some());
        assert_eq!(with, without);
        assert_eq!(g.evaluations(), cfg.coarse_evaluations() + grid_work(&cfg));
    }

    #[test]
    fn missing_pixels_and_flat_windows_give_none() {
        let cfg = GridConfig::for_diameters(Length::from_num(24));
        let mut g = Grid::<134>::new(cfg).unwrap();
        let flat = Frame {
            w: 32,
            h: 32,
            pix: std::vec![77; 32 * 32],
        };
        assert_eq!(g.search(&flat, q(16.0), q(16.0)), Ok(None));
        assert_eq!(g.score_at(GridPoint::default()), None);
        let frame = model_frame(15.5, 16.3, 40.0, 30.0, 220.0);
        assert_eq!(
            g.search(&frame, q(3.0), q(16.0)),
            Ok(None),
            "cut by the left edge"
        );
        assert_eq!(
            g.search(&frame, q(16.0), q(28.0)),
            Ok(None),
            "cut by the bottom edge"
        );
        assert_eq!(g.evaluations(), 0);
    }

    #[test]
    fn configurations_outside_the_build_are_refused() {
        let cfg = GridConfig::for_diameters(Length::from_num(24));
        assert_eq!(Grid::<133>::new(cfg).unwrap_err(), Error::BadConfig);
        assert!(Grid::<134>::new(GridConfig {
            positions: 0,
            ..cfg
        })
        .is_err());
        assert!(Grid::<134>::new(GridConfig { angles: 0, ..cfg }).is_err());
        assert!(Grid::<134>::new(GridConfig {
            positions: 1,
            ..cfg
        })
        .is_err());
        assert!(Grid::<134>::new(GridConfig {
            window: Length::ZERO,
            ..cfg
        })
        .is_err());
        assert!(Grid::<134>::new(GridConfig {
            half_range: q(-1.0),
            ..cfg
        })
        .is_err());
        assert!(Grid::<134>::new(GridConfig {
            positions: u16::MAX,
            ..cfg
        })
        .is_err());
        // The scan's table holds MAX_POSITIONS^2 partial sums.
        assert!(Grid::<134>::new(GridConfig {
            positions: MAX_POSITIONS as u16 + 1,
            ..cfg
        })
        .is_err());
        assert!(Grid::<134>::new(GridConfig {
            positions: MAX_POSITIONS as u16,
            ..cfg
        })
        .is_ok());
        let one = GridConfig {
            positions: 1,
            half_range: Coord::ZERO,
            ..cfg
        };
        assert!(Grid::<134>::new(one).is_ok());
    }
}
