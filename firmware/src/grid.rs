//! Stage 2, grid (the seed paper's phase 1): the bounded exhaustive search of
//! position and orientation around a candidate, in fixed point.
//!
//! The counterpart of `quadmark_host::reference::grid::search`. Around
//! `(x0, y0)`, every position `x0 + ox_k, y0 + oy_k` of a square grid
//! (default 21 x 21 over ±1 px: 0.1 px) and every orientation `ka * 180 /
//! angles` degrees (default 9: 20 degrees) is scored against the pixels of a
//! disk of radius `window` around `(x0, y0)` that lies inside the sector disk
//! of the smallest marker, where the marker is two crossing lines. The model
//! of a pixel is `lo + (hi - lo) w`, with `w = a b + (1 - a)(1 - b)` the white
//! share of the pixel square and `a`, `b` the exact half-plane coverages of
//! the two lines (the reference's `halfplane_coverage`, ported below); `lo`
//! and `hi` are the means of the window pixels below and at-or-above their
//! median. The lowest sum of squared residuals wins; ties go to the first in
//! the loop order `ka`, `ky`, `kx`, as in the reference.
//!
//! # Grid points
//! 0.1 px is not exact in binary, so the grid steps an integer index: the
//! offset of index `k` of `P` positions is `half_range * (2k - (P - 1)) / (P -
//! 1)`, rounded once (half away from zero) to a [`Coord`] LSB: within `2^-17`
//! px of the reference's `x0 - half_range + k step`, with no accumulated
//! drift. Orientation `ka` is `Angle::from_fraction(ka, angles)`, rounded
//! down to the binary angle: 20 deg becomes 19.99786 deg (at most one LSB,
//! 0.00275 deg, low).
//!
//! # Arithmetic
//! Pixel offsets from the trial centre are [`Coord`] (exact: integer pixel
//! minus Q16.16 centre minus Q16.16 grid offset). The rotated offsets
//! `du = c dx + s dy`, `dv = -s dx + c dy` take [`Trig`] (Q2.30) times Q16.16
//! into `i64` (Q.46, exact) and are rounded half up to Q.30. Coverages are
//! [`Cover`] (Q2.30), the per-angle reciprocals `1/a` and `1/(2ab)` are Q.30
//! (computed once per angle, so a pixel costs no division), every product is
//! rounded half up to Q.30. `lo`, `hi` are [`Level`] (Q10.22 grey levels,
//! rounded to nearest); the model value is rounded half up to Q.22; each
//! residual's exact square (Q.44) is rounded half up to Q.22 and summed into
//! a [`SumSq`] (grey levels squared; divide by `255^2` for the reference's
//! intensity units). The hot loop stays in `i64` (no `i128`), which is why it
//! has its own two rounding helpers. See the operator table in
//! [`crate::format`].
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

use heapless::Vec;

use crate::capture::Window;
use crate::error::Error;
use crate::format::{sin_cos, Angle, Coord, Cover, Length, Level, Ratio, Sample, SumSq, Trig};
use crate::model::{div_round, sat64};

/// `1.0` in Q.30.
const ONE_Q30: i64 = 1 << 30;

/// Fraction bits of [`Level`].
const LEVEL_FRAC: u32 = Level::FRAC_NBITS;

/// Grid search settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
// defmt::Format: by hand in `defmt_impls` (fixed-point fields print as raw bits).
pub struct GridConfig {
    /// Positions are searched over `±half_range` pixels around the candidate
    /// (0 when `positions` is 1).
    pub half_range: Coord,
    /// Positions per axis, at least 1 (the paper's 0.1 px over ±1 px: 21).
    pub positions: u16,
    /// Orientations over 180 degrees, at least 1 (the paper's 20 deg: 9).
    pub angles: u16,
    /// Radius of the scoring window, pixels, positive.
    pub window: Length,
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
        }
    }

    /// Evaluations of a search: `positions^2 * angles` ([`grid_work`]).
    pub const fn evaluations(&self) -> u32 {
        let p = self.positions as u32;
        p.saturating_mul(p).saturating_mul(self.angles as u32)
    }

    /// Offset of grid index `k` from the candidate, [`Coord`] bits.
    fn offset(&self, k: u16) -> i64 {
        let last = i64::from(self.positions).saturating_sub(1);
        if last <= 0 {
            return 0;
        }
        let num = i64::from(self.half_range.to_bits())
            .saturating_mul(i64::from(k).saturating_mul(2).saturating_sub(last));
        div64(num, last)
    }
}

/// `n / d` rounded to nearest, ties away from zero (0 when `d == 0`).
fn div64(n: i64, d: i64) -> i64 {
    sat64(div_round(i128::from(n), i128::from(d)))
}

/// Window evaluations of one search: `positions^2 * angles`, whatever the
/// pixels hold.
pub const fn grid_work(cfg: &GridConfig) -> u32 {
    cfg.evaluations()
}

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
    /// Column index, `0..positions`.
    pub kx: u16,
    /// Row index, `0..positions`.
    pub ky: u16,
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
    /// Orientation.
    pub theta: Angle,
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

/// Per-orientation constants, Q.30 in `i64`: the unit normal `(c, s)` of the
/// first line (the second is `(-s, c)`), `a = max(|c|, |s|)`, `b = min`, and
/// the reciprocals `1/a`, `1/(2ab)` (0 when `b = 0`).
#[derive(Debug, Clone, Copy)]
struct Rotation {
    c: i64,
    s: i64,
    a: i64,
    b: i64,
    inv_a: i64,
    inv_2ab: i64,
}

/// `v / 2^k` rounded half up.
fn shr_round(v: i64, k: u32) -> i64 {
    let half = 1i64.checked_shl(k.saturating_sub(1)).unwrap_or(0);
    v.saturating_add(half) >> k
}

/// `a * b` of Q.30 values, rounded half up to Q.30.
fn mul_q30(a: i64, b: i64) -> i64 {
    shr_round(a.saturating_mul(b), 30)
}

impl Rotation {
    fn new(theta: Angle) -> Rotation {
        let (s, c): (Trig, Trig) = sin_cos(theta);
        let (c, s) = (i64::from(c.to_bits()), i64::from(s.to_bits()));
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
        Rotation {
            c,
            s,
            a,
            b,
            inv_a,
            inv_2ab,
        }
    }

    /// Area of the unit pixel square on the positive side of a line with
    /// this rotation's `(a, b)`, the pixel centre at signed distance `d`
    /// (Q.30 px) from it: the reference's `halfplane_coverage` (the
    /// trapezoidal profile of a square swept across a line), Q.30 in `[0, 1]`.
    fn coverage(&self, d: i64) -> Cover {
        let (a, b) = (self.a, self.b);
        let ab = a.saturating_add(b);
        let t = d.saturating_add(ab >> 1);
        let v = if t <= 0 {
            0
        } else if t >= ab {
            ONE_Q30
        } else if b == 0 {
            mul_q30(t, self.inv_a)
        } else if t < b {
            mul_q30(mul_q30(t, t), self.inv_2ab)
        } else if t <= a {
            mul_q30(t.saturating_sub(b >> 1), self.inv_a)
        } else {
            let s = ab.saturating_sub(t);
            ONE_Q30.saturating_sub(mul_q30(mul_q30(s, s), self.inv_2ab))
        };
        // In [0, 2^30] after the clamp: fits the i32 bits of Q2.30.
        Cover::from_bits(v.clamp(0, ONE_Q30) as i32)
    }
}

/// `x` rounded to the nearest integer, half away from zero (as `f64::round`).
fn round_coord(x: Coord) -> Option<i32> {
    x.checked_round().map(|v| v.to_bits() >> 16)
}

/// The grid searcher: the configuration and a window of at most `N` pixels.
///
/// # Work bound
/// A search reads at most `(2 ceil(window) + 3)^2` samples, scans a 256-bin
/// histogram twice, and makes exactly [`grid_work`] `= positions^2 * angles`
/// window evaluations, each over the window's pixels (at most
/// [`window_capacity`]): per pixel 4 multiplies for the rotation, 2
/// coverages (2 comparisons and at most 2 multiplies each), 3 multiplies for
/// the model value and the squared residual. Orientation setup: 2 divisions
/// per angle. [`Grid::evaluations`] counts them.
#[derive(Debug, Clone)]
pub struct Grid<const N: usize> {
    cfg: GridConfig,
    window: Vec<WindowPixel, N>,
    /// Levels of the loaded window ([`Level`] bits); `None` before a
    /// search, or after one that found no window.
    levels: Option<(i64, i64)>,
    evaluations: u32,
}

impl<const N: usize> Grid<N> {
    /// A searcher for `cfg`.
    ///
    /// # Errors
    /// [`Error::BadConfig`] when `positions` or `angles` is 0, `half_range` is
    /// negative (or not 0 with one position), `window` is not positive, its
    /// [`window_capacity`] exceeds `N`, or the evaluations overflow `u32`.
    pub fn new(cfg: GridConfig) -> Result<Self, Error> {
        let evals = u32::from(cfg.positions)
            .checked_mul(u32::from(cfg.positions))
            .and_then(|p| p.checked_mul(u32::from(cfg.angles)));
        if cfg.positions == 0
            || cfg.angles == 0
            || cfg.half_range < Coord::ZERO
            || (cfg.positions == 1 && cfg.half_range != Coord::ZERO)
            || cfg.window <= Length::ZERO
            || window_capacity(cfg.window) > N
            || evals.is_none()
        {
            return Err(Error::BadConfig);
        }
        Ok(Grid {
            cfg,
            window: Vec::new(),
            levels: None,
            evaluations: 0,
        })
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
    /// the emptiness of the `lo` group.
    ///
    /// # Errors
    /// [`Error::BadConfig`] if the window outgrows `N`, which
    /// [`Grid::new`]'s capacity check rules out.
    ///
    /// # Work bound
    /// See [`Grid`]: exactly [`grid_work`] evaluations when a window is found.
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

        let mut best: Option<(SumSq, GridPoint)> = None;
        for ka in 0..self.cfg.angles {
            let rot = Rotation::new(self.angle(ka));
            for ky in 0..self.cfg.positions {
                let oy = self.cfg.offset(ky);
                for kx in 0..self.cfg.positions {
                    let score = self.score(&rot, self.cfg.offset(kx), oy, lo, hi);
                    self.evaluations = self.evaluations.saturating_add(1);
                    if best.is_none_or(|(b, _)| score < b) {
                        best = Some((score, GridPoint { kx, ky, ka }));
                    }
                }
            }
        }
        let Some((score, point)) = best else {
            return Ok(None);
        };
        // SST * n = n sum(v^2) - (sum v)^2, exact; positive as both groups
        // exist. r2 = 1 - score n / (2^22 SST n), in Q.30:
        // 2^30 - score_bits * n * 2^8 / (SST n).
        let sum = s_lo.saturating_add(s_hi);
        let sst_n = u128::from(u64::from(n).saturating_mul(s_sq))
            .saturating_sub(u128::from(sum).saturating_mul(u128::from(sum)));
        let den = sst_n;
        let q = u128::try_from(score.to_bits())
            .unwrap_or(0)
            .saturating_mul(u128::from(n))
            .saturating_mul(1 << 8)
            .saturating_add(den >> 1)
            .checked_div(den)
            .unwrap_or(0);
        let r2 = ONE_Q30.saturating_sub(i64::try_from(q).unwrap_or(i64::MAX));
        let at = |base: Coord, k: u16| {
            base.saturating_add(Coord::from_bits(
                i32::try_from(self.cfg.offset(k)).unwrap_or(0),
            ))
        };
        let level = |v: i64| Level::from_bits(i32::try_from(v).unwrap_or(0));
        Ok(Some(GridResult {
            x: at(x0, point.kx),
            y: at(y0, point.ky),
            theta: self.angle(point.ka),
            point,
            lo: level(lo),
            hi: level(hi),
            score,
            r2: Ratio::from_bits(
                i32::try_from(r2.clamp(i64::from(i32::MIN), i64::from(i32::MAX))).unwrap_or(0),
            ),
        }))
    }

    /// The score of grid point `p` on the window of the last search (for
    /// cross-checks: the search takes the minimum of these). `None` before a
    /// search, after one that returned no result, or outside the grid.
    ///
    /// # Work bound
    /// One window evaluation (not counted in [`Grid::evaluations`]).
    pub fn score_at(&self, p: GridPoint) -> Option<SumSq> {
        let (lo, hi) = self.levels?;
        if p.kx >= self.cfg.positions || p.ky >= self.cfg.positions || p.ka >= self.cfg.angles {
            return None;
        }
        let rot = Rotation::new(self.angle(p.ka));
        Some(self.score(&rot, self.cfg.offset(p.kx), self.cfg.offset(p.ky), lo, hi))
    }

    /// Orientation `ka` of the grid.
    fn angle(&self, ka: u16) -> Angle {
        Angle::from_fraction(u32::from(ka), u32::from(self.cfg.angles)).unwrap_or(Angle::ZERO)
    }

    /// Sum of squared residuals of the model centred at the candidate plus
    /// `(ox, oy)` ([`Coord`] bits) with rotation `rot`, levels `lo`, `hi`
    /// ([`Level`] bits).
    fn score(&self, rot: &Rotation, ox: i64, oy: i64, lo: i64, hi: i64) -> SumSq {
        let span = hi.saturating_sub(lo);
        let mut acc = 0i64;
        for p in &self.window {
            // Q16.16 offsets from the trial centre; |.| < 2^6 px.
            let dx = i64::from(p.dx.to_bits()).saturating_sub(ox);
            let dy = i64::from(p.dy.to_bits()).saturating_sub(oy);
            // Q2.30 x Q16.16 = Q.46 (< 2^52), to Q.30.
            let du = shr_round(
                rot.c
                    .saturating_mul(dx)
                    .saturating_add(rot.s.saturating_mul(dy)),
                16,
            );
            let dv = shr_round(
                rot.c
                    .saturating_mul(dy)
                    .saturating_sub(rot.s.saturating_mul(dx)),
                16,
            );
            let ca = i64::from(rot.coverage(du).to_bits());
            let cb = i64::from(rot.coverage(dv).to_bits());
            // w = ab + (1-a)(1-b) = 1 - a - b + 2ab, in [0, 1].
            let w = ONE_Q30
                .saturating_sub(ca)
                .saturating_sub(cb)
                .saturating_add(mul_q30(ca, cb).saturating_mul(2));
            // span < 2^30 and w <= 2^30: the product stays below 2^60.
            let model = lo.saturating_add(mul_q30(span, w));
            let e = model.saturating_sub(i64::from(p.value).saturating_mul(1 << LEVEL_FRAC));
            // |e| < 2^30: the exact square (Q.44) is below 2^60.
            let sq = i64::try_from(e.unsigned_abs().saturating_mul(e.unsigned_abs()))
                .unwrap_or(i64::MAX);
            acc = acc.saturating_add(shr_round(sq, LEVEL_FRAC));
        }
        SumSq::from_bits(acc)
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use std::vec::Vec as StdVec;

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
        assert_eq!((g.positions, g.angles, grid_work(&g)), (21, 9, 3969));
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
        // Candidate at (15.25, 16.5); truth at grid point (13, 8, 2):
        // x = 15.25 + 0.3, y = 16.5 - 0.2, 40 degrees (ka = 2).
        let frame = model_frame(15.55, 16.3, 40.0, 30.0, 220.0);
        let r = g.search(&frame, q(15.25), q(16.5)).unwrap().unwrap();
        assert_eq!(
            r.point,
            GridPoint {
                kx: 13,
                ky: 8,
                ka: 2
            }
        );
        assert_eq!(r.theta, Angle::from_fraction(2, 9).unwrap());
        assert!((r.x.to_num::<f64>() - 15.55).abs() < 1e-4);
        assert!((r.y.to_num::<f64>() - 16.3).abs() < 1e-4);
        assert!(r.r2.to_num::<f64>() > 0.99, "{}", r.r2);
        assert!(r.lo < r.hi);
        assert_eq!(g.evaluations(), grid_work(&cfg));
        assert_eq!(g.score_at(r.point), Some(r.score));
        for ka in 0..9 {
            for ky in 0..21 {
                for kx in 0..21 {
                    assert!(g.score_at(GridPoint { kx, ky, ka }).unwrap() >= r.score);
                }
            }
        }
        assert_eq!(
            g.score_at(GridPoint {
                kx: 21,
                ky: 0,
                ka: 0
            }),
            None
        );
        // The work does not depend on the pixels.
        let other = model_frame(14.0, 17.0, 100.0, 90.0, 100.0);
        assert!(g.search(&other, q(14.4), q(16.6)).unwrap().is_some());
        assert_eq!(g.evaluations(), 2 * grid_work(&cfg));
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
        let one = GridConfig {
            positions: 1,
            half_range: Coord::ZERO,
            ..cfg
        };
        assert!(Grid::<134>::new(one).is_ok());
    }
}
