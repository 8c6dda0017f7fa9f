//! Phase 1, grid: the seed paper's bounded exhaustive search, then a bounded
//! exhaustive scale search.
//!
//! Around a candidate, every orientation on a 20 degree grid over `[0, 180)`
//! (9 angles) and every position on a sub-pixel grid aligned with that
//! orientation's marker axes (default 0.1 px over ±1 px along `u = (cos,
//! sin)` and along `v = (-sin, cos)`: 21 x 21) is scored against the pixels of a small disk that lies inside the
//! sector disk of the smallest marker. There the marker is two crossing lines
//! and looks the same at every scale, so scale need not be searched (paper §6).
//! Contrast is fixed from the window: black and white levels are the means of
//! the window pixels below and above its median. The work is
//! `positions x angles x window pixels` whatever the pixels hold.
//!
//! The scale search then scores the full model (ring and quiet zone included)
//! on a geometric ladder of diameters with the grid's position and angle, with
//! the contrast fitted by linear least squares per rung (on half the
//! pixels). The seed paper left
//! scale to the gradient step and lost a third of its trials to 20 % scale
//! errors; an exhaustive ladder at 2 % spacing puts the start inside the
//! gradient method's basin.

use super::model::{Contrast, MarkerFrame, Params, Pose, R_MASK, R_SECTOR};
use super::refine::ImageView;

/// Grid search settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GridConfig {
    /// Positions are searched over `±half_range` pixels around the candidate.
    pub half_range: f64,
    /// Position step, pixels (the paper: 0.1).
    pub step: f64,
    /// Orientation step, degrees (the paper: 20).
    pub angle_step_deg: f64,
    /// Radius of the scoring window, pixels.
    pub window: f64,
    /// Ratio between rungs of the scale ladder.
    pub scale_ratio: f64,
    /// A fit that ends farther than this from its candidate is rejected, pixels.
    pub max_shift: f64,
    /// The coarse screen before the grid (the firmware's `grid` module
    /// docs, *Coarse screen*): a window whose best coarse point explains
    /// less than this share of its variance is turned away; `None` runs
    /// every search whole.
    pub coarse_r2: Option<f64>,
}

impl GridConfig {
    /// Defaults for markers of diameter `d_min..=d_max`: the window stays inside
    /// the smallest sector disk for every searched position.
    pub fn for_diameters(d_min: f64, _d_max: f64) -> Self {
        let half_range = 1.0;
        GridConfig {
            half_range,
            step: 0.1,
            angle_step_deg: 20.0,
            window: (0.9 * R_SECTOR * 0.5 * d_min - half_range - 0.75).max(2.0),
            scale_ratio: 1.02,
            max_shift: 3.0,
            coarse_r2: Some(COARSE_R2),
        }
    }

    /// Positions per axis.
    pub fn positions_per_axis(&self) -> usize {
        (2.0 * self.half_range / self.step).round() as usize + 1
    }

    /// Orientations searched.
    pub fn angles(&self) -> usize {
        (180.0 / self.angle_step_deg).round().max(1.0) as usize
    }
}

/// The winner of the position/orientation grid.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GridResult {
    /// Centre column.
    pub x: f64,
    /// Centre row.
    pub y: f64,
    /// Orientation of the grid point, radians.
    pub theta: f64,
    /// Orientation between the grid's steps, radians, the start the scale
    /// search takes: `theta` moved by the vertex of the V through the
    /// lowest scores of the best orientation and its two neighbours
    /// (the firmware's `grid::sub_step`).
    pub theta_sub: f64,
    /// Black level from the window.
    pub lo: f64,
    /// White level from the window.
    pub hi: f64,
    /// Sum of squared residuals over the window.
    pub score: f64,
    /// Share of the window's variance the best grid point explains.
    pub r2: f64,
}

/// A start for the refinement: all 9 parameters and their `l2`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Start {
    /// Parameters.
    pub params: Params,
    /// `l2` of the full model at these parameters.
    pub l2: f64,
    /// Share of the mask pixels' variance the start explains.
    pub r2: f64,
}

/// Area of the unit pixel square on the positive side of a line whose unit
/// normal is `(nx, ny)`, the pixel centre lying at signed distance `d` from it.
/// Exact (the trapezoidal profile of a square swept across a line).
pub fn halfplane_coverage(d: f64, nx: f64, ny: f64) -> f64 {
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

/// The default [`GridConfig::coarse_r2`] (the firmware's `COARSE_R2`).
pub const COARSE_R2: f64 = 0.1;

/// The coarse screen's lowest sum of squared residuals on window `win`
/// around `(x0, y0)` with levels `lo`, `hi`: per orientation of the grid
/// and per point of the 3 x 3 of `{-half_range, 0, half_range}` along the
/// two line normals, every pixel wholly on the side of each line its centre
/// lies on (`hi` where both sides agree, `lo` elsewhere).
///
/// # Work bound
/// `9 * angles()` window evaluations.
fn coarse_min(
    win: &[(f64, f64, f64)],
    x0: f64,
    y0: f64,
    lo: f64,
    hi: f64,
    cfg: &GridConfig,
) -> f64 {
    let offs = [-cfg.half_range, 0.0, cfg.half_range];
    let mut best = f64::INFINITY;
    for ka in 0..cfg.angles() {
        let (s, c) = (ka as f64 * cfg.angle_step_deg).to_radians().sin_cos();
        let mut acc = [[0.0f64; 3]; 3];
        for &(px, py, o) in win {
            let (dx, dy) = (px - x0, py - y0);
            let (pu, pv) = (c * dx + s * dy, -s * dx + c * dy);
            for (row, &ou) in acc.iter_mut().zip(&offs) {
                for (a, &ov) in row.iter_mut().zip(&offs) {
                    let m = if (pu > ou) == (pv > ov) { hi } else { lo };
                    *a += (m - o) * (m - o);
                }
            }
        }
        best = acc.iter().flatten().fold(best, |b, &a| b.min(a));
    }
    best
}

/// White share of a pixel of the scale-free sector pattern (two perpendicular
/// lines through `(x, y)` at angle `theta`), with the quadrant coverage taken as
/// the product of the two half-plane coverages.
fn sector_white(px: f64, py: f64, x: f64, y: f64, c: f64, s: f64) -> f64 {
    let (dx, dy) = (px - x, py - y);
    let du = c * dx + s * dy;
    let dv = -s * dx + c * dy;
    let a = halfplane_coverage(du, c, s);
    let b = halfplane_coverage(dv, -s, c);
    a * b + (1.0 - a) * (1.0 - b)
}

/// The position/orientation grid around `(x0, y0)`. `None` when the window
/// does not lie in the frame or holds no contrast, or (with
/// [`GridConfig::coarse_r2`]) when its best coarse point explains less
/// than that share of its variance.
///
/// # Work bound
/// `9 * angles()` window evaluations for the coarse screen, then (unless
/// it turns the window away) `positions_per_axis()^2 * angles()`.
pub fn search(img: &ImageView, x0: f64, y0: f64, cfg: &GridConfig) -> Option<GridResult> {
    let r = cfg.window;
    let (ci, cj) = (x0.round() as i64, y0.round() as i64);
    let ri = r.ceil() as i64 + 1;
    let mut win: Vec<(f64, f64, f64)> = Vec::new();
    for dj in -ri..=ri {
        for di in -ri..=ri {
            let (i, j) = (ci + di, cj + dj);
            if ((i as f64 - x0).powi(2) + (j as f64 - y0).powi(2)).sqrt() <= r {
                win.push((i as f64, j as f64, img.get(i, j)?));
            }
        }
    }
    let mut vals: Vec<f64> = win.iter().map(|w| w.2).collect();
    vals.sort_by(f64::total_cmp);
    let med = vals[vals.len() / 2];
    let mean = |it: &mut dyn Iterator<Item = f64>| {
        let (s, n) = it.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
        if n == 0 {
            None
        } else {
            Some(s / n as f64)
        }
    };
    let lo = mean(&mut vals.iter().copied().filter(|&v| v < med))?;
    let hi = mean(&mut vals.iter().copied().filter(|&v| v >= med))?;
    if hi - lo < 1e-3 {
        return None;
    }
    let n_win = vals.len() as f64;
    let mean_v = vals.iter().sum::<f64>() / n_win;
    let sst: f64 = vals.iter().map(|v| (v - mean_v) * (v - mean_v)).sum();
    if let Some(min_r2) = cfg.coarse_r2 {
        if sst > 0.0 && 1.0 - coarse_min(&win, x0, y0, lo, hi, cfg) / sst < min_r2 {
            return None;
        }
    }
    let n = cfg.positions_per_axis();
    let na = cfg.angles();
    let mut mins = vec![f64::INFINITY; na];
    let mut best_ka = 0;
    let mut best = GridResult {
        x: x0,
        y: y0,
        theta: 0.0,
        theta_sub: 0.0,
        lo,
        hi,
        score: f64::INFINITY,
        r2: 0.0,
    };
    for (ka, min) in mins.iter_mut().enumerate() {
        let theta = (ka as f64 * cfg.angle_step_deg).to_radians();
        let (s, c) = theta.sin_cos();
        for kv in 0..n {
            let ov = -cfg.half_range + kv as f64 * cfg.step;
            for ku in 0..n {
                // The grid is aligned with the marker axes at this angle.
                let ou = -cfg.half_range + ku as f64 * cfg.step;
                let (x, y) = (x0 + c * ou - s * ov, y0 + s * ou + c * ov);
                let mut score = 0.0;
                for &(px, py, o) in &win {
                    let m = lo + (hi - lo) * sector_white(px, py, x, y, c, s);
                    score += (m - o) * (m - o);
                }
                *min = min.min(score);
                if score < best.score {
                    best_ka = ka;
                    best = GridResult {
                        x,
                        y,
                        theta,
                        theta_sub: theta,
                        lo,
                        hi,
                        score,
                        r2: 0.0,
                    };
                }
            }
        }
    }
    if na >= 3 {
        let (s0, sm, sp) = (
            mins[best_ka],
            mins[(best_ka + na - 1) % na],
            mins[(best_ka + 1) % na],
        );
        let den = 2.0 * (sm.max(sp) - s0);
        if den > 0.0 {
            best.theta_sub = best.theta + (sm - sp) / den * (180.0 / na as f64).to_radians();
        }
    }
    best.r2 = if sst > 0.0 {
        1.0 - best.score / sst
    } else {
        0.0
    };
    Some(best)
}

/// Which pixels a scale profile holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Wedge {
    /// Within `WEDGE_DEG` of the marker `u` axis: the ring edge there is at `sx`.
    U,
    /// Within `WEDGE_DEG` of the marker `v` axis: the ring edge there is at `sy`.
    V,
}

/// Radial profile bins per pixel.
const BINS_PER_PX: f64 = 4.0;

/// Half-angle of the scoring wedges, degrees. At 25 degrees the ring edge in a
/// wedge of a marker foreshortened to `sy = 0.6 sx` stays within 12 % of `sx`.
const WEDGE_DEG: f64 = 25.0;

/// The scale ladder from `0.9 d_min` (extended by 7 coarse rungs below, as the
/// firmware's `scale::LADDER_BELOW`) to `1.1 d_max` with the grid's position and
/// angle, searched twice: on the pixels of a wedge around the marker `u` axis
/// (which fixes `sx`) and around the `v` axis (which fixes `sy`), so that a
/// foreshortened marker (`sx != sy`) starts near its true shape. Each search is
/// coarse to fine: rungs `scale_ratio^3` apart over the whole range, then the
/// five rungs `scale_ratio^-2 .. scale_ratio^2` times the best coarse rung; at
/// each level the rung whose model, contrast fitted by least squares,
/// explains the largest share of its pixels' variance (the highest `r2`; the
/// first of equals) wins (why not the least mean squared residual:
/// `quadmark_firmware::scale`). The rungs are scored on the wedge's radial
/// profile (the firmware's `scale` module docs), the start's last fit
/// on the exact model over every pixel of the mask.
///
/// # Work bound
/// Three passes over at most the largest rung's mask (the two profiles and
/// the last fit), and per wedge `ceil(ln(1.1 d_max / 0.9 d_min) / (3
/// ln(scale_ratio))) + 1 + 7 + 5` rungs, each a pass over the profile's bins.
pub fn search_scale(
    img: &ImageView,
    g: &GridResult,
    d_min: f64,
    d_max: f64,
    cfg: &GridConfig,
) -> Option<Start> {
    let (mut d0, d1) = (0.9 * d_min, 1.1 * d_max);
    let coarse = cfg.scale_ratio.powi(3);
    // The firmware's extension below 0.9 d_min (`scale::LADDER_BELOW`
    // coarse rungs, while at least twice its `S_MIN` of 2 px). Here the
    // rungs above move by the rounding of f64 against the firmware's
    // LSBs: on the robustness scenes this engine found 79 of 80 markers
    // tilted up to 55 degrees (78 before) and 108 of 120 small blurred
    // ones (109).
    for _ in 0..quadmark_firmware::scale::LADDER_BELOW {
        if d0 / coarse < 4.0 {
            break;
        }
        d0 /= coarse;
    }
    let rungs = ((d1 / d0).ln() / coarse.ln()).ceil() as i32 + 1;
    // The largest rung: the top coarse one times scale_ratio^2.
    let top = 0.5 * d0 * coarse.powi(rungs - 1) * cfg.scale_ratio.powi(2);
    let axis = |wedge: Wedge| -> Option<f64> {
        let prof = Profile::new(img, g, top, wedge);
        // (r2, diameter) of the best rung so far.
        let better = |best: Option<(f64, f64)>, d: f64| match prof.fit(0.5 * d) {
            Some(r2) if best.is_none_or(|(b, _)| r2 > b) => Some((r2, d)),
            _ => best,
        };
        let mut coarse_best = None;
        for k in 0..rungs {
            coarse_best = better(coarse_best, d0 * coarse.powi(k));
        }
        let dc = coarse_best.map_or(d0, |(_, d)| d);
        let mut best = None;
        for k in -2..=2 {
            best = better(best, dc * cfg.scale_ratio.powi(k));
        }
        best.map(|(_, d)| 0.5 * d)
    };
    let sx = axis(Wedge::U)?;
    let sy = axis(Wedge::V)?;
    let mut s = score_start(img, g, sx, sy)?;
    if s.params.contrast.yw - s.params.contrast.yb < 1e-3 {
        return None;
    }
    s.params.pose.theta = s.params.pose.theta.rem_euclid(std::f64::consts::PI);
    Some(s)
}

/// Whether the pixel at offset `(dx, dy)` from the seed lies in `wedge`.
fn in_wedge(wedge: Wedge, dx: f64, dy: f64, cs: f64, sn: f64) -> bool {
    let (du, dv) = ((cs * dx + sn * dy).abs(), (-sn * dx + cs * dy).abs());
    let tan_w = WEDGE_DEG.to_radians().tan();
    match wedge {
        Wedge::U => dv <= tan_w * du,
        Wedge::V => du <= tan_w * dv,
    }
}

/// Number of whole profile bins whose pixel squares the mask of semi-axis
/// `s` holds: the bins `b` with `(b + 1) / 4 + sqrt(2) / 2 <= 1.3 s`.
fn bins_inside(s: f64) -> usize {
    ((R_MASK * s - std::f64::consts::FRAC_1_SQRT_2) * BINS_PER_PX).max(0.0) as usize
}

/// Sums of one radial bin: count, sector share `w_s`, `w_s^2`, sample `o`,
/// `w_s o`, `o^2`.
#[derive(Debug, Clone, Copy, Default)]
struct Bin {
    n: f64,
    sa: f64,
    saa: f64,
    so: f64,
    sao: f64,
    soo: f64,
}

/// A wedge's radial profile (the firmware's `scale` module docs): the
/// wedge's pixels with a sample within the mask of semi-axis `top`, binned
/// by their centre's distance from the seed, a quarter pixel per bin, with
/// their white share in the scale-free sector pattern.
#[derive(Debug, Clone)]
struct Profile {
    bins: Vec<Bin>,
}

impl Profile {
    /// The profile of `wedge` around the grid's winner `g`, out to the mask
    /// of semi-axis `top`.
    ///
    /// # Work bound
    /// One pass over the mask's bounding box.
    fn new(img: &ImageView, g: &GridResult, top: f64, wedge: Wedge) -> Self {
        let nb = bins_inside(top);
        let mut bins = vec![Bin::default(); nb];
        let pose = Pose {
            x: g.x,
            y: g.y,
            theta: g.theta_sub,
            sx: top,
            sy: top,
        };
        let (sn, cs) = g.theta_sub.sin_cos();
        let (i0, i1, j0, j1) = super::model::pixel_bounds(&pose, R_MASK, img.width, img.height);
        for j in j0..=j1 {
            for i in i0..=i1 {
                let (dx, dy) = (i as f64 - g.x, j as f64 - g.y);
                if !in_wedge(wedge, dx, dy, cs, sn) {
                    continue;
                }
                let b = (dx.hypot(dy) * BINS_PER_PX) as usize;
                let Some(bin) = bins.get_mut(b) else {
                    continue;
                };
                let Some(o) = img.get(i, j) else { continue };
                let ws = sector_white(i as f64, j as f64, g.x, g.y, cs, sn);
                bin.n += 1.0;
                bin.sa += ws;
                bin.saa += ws * ws;
                bin.so += o;
                bin.sao += ws * o;
                bin.soo += o * o;
            }
        }
        Profile { bins }
    }

    /// `r2` of the round rung of semi-axis `s` on the profile: each bin whose
    /// squares lie inside the rung's mask at its centre `rho_b`, the model
    /// `w = h1 w_s + h2` with `h1 = clamp(0.7 s - rho_b + 1/2, 0, 1)` and
    /// `h2 = clamp(rho_b - s + 1/2, 0, 1)`, the contrast by least squares;
    /// `None` as [`score_start`].
    fn fit(&self, s: f64) -> Option<f64> {
        let e1 = R_SECTOR * s;
        let mut t = Bin::default();
        let (mut sw, mut sww, mut swo) = (0.0, 0.0, 0.0);
        for (b, bin) in self.bins.iter().enumerate().take(bins_inside(s)) {
            let rc = (b as f64 + 0.5) / BINS_PER_PX;
            let h1 = (e1 - rc + 0.5).clamp(0.0, 1.0);
            let h2 = (rc - s + 0.5).clamp(0.0, 1.0);
            t.n += bin.n;
            t.so += bin.so;
            t.soo += bin.soo;
            sw += h1 * bin.sa + h2 * bin.n;
            sww += h1 * h1 * bin.saa + 2.0 * h1 * h2 * bin.sa + h2 * h2 * bin.n;
            swo += h1 * bin.sao + h2 * bin.so;
        }
        least_squares(t.n, sw, t.so, sww, swo, t.soo).map(|f| f.r2)
    }
}

/// A linear contrast fitted to the sums of `w` and `o` over `n` pixels.
struct LinearFit {
    gain: f64,
    off: f64,
    ss: f64,
    r2: f64,
}

/// The least-squares line `o = off + gain w`; `None` if fewer than 20
/// pixels, no variance of `w` or no positive gain.
fn least_squares(n: f64, sw: f64, so: f64, sww: f64, swo: f64, soo: f64) -> Option<LinearFit> {
    if n < 20.0 {
        return None;
    }
    let var_w = sww - sw * sw / n;
    if var_w <= 1e-9 {
        return None;
    }
    let gain = (swo - sw * so / n) / var_w;
    if gain <= 0.0 {
        return None;
    }
    let off = (so - gain * sw) / n;
    // Residual of the regression: SS_tot(o) - gain^2 var(w).
    let sst = soo - so * so / n;
    let ss = (sst - gain * gain * var_w).max(0.0);
    let r2 = if sst > 0.0 { 1.0 - ss / sst } else { 0.0 };
    Some(LinearFit { gain, off, ss, r2 })
}

/// The start a marker with semi-axes `(sx, sy)` at the grid's position and
/// angle gives over the pixels of its mask, with the best linear contrast
/// (its `l2` and `r2` over those pixels); `None` if too few pixels or no
/// positive contrast.
fn score_start(img: &ImageView, g: &GridResult, sx: f64, sy: f64) -> Option<Start> {
    let pose = Pose {
        x: g.x,
        y: g.y,
        theta: g.theta_sub,
        sx,
        sy,
    };
    let f = MarkerFrame::new(&pose);
    let (i0, i1, j0, j1) = super::model::pixel_bounds(&pose, R_MASK, img.width, img.height);
    let (mut n, mut sw, mut so, mut sww, mut swo, mut soo) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    for j in j0..=j1 {
        for i in i0..=i1 {
            let c = f.coverage(i as f64, j as f64);
            if !c.inside {
                continue;
            }
            let Some(o) = img.get(i, j) else { continue };
            n += 1.0;
            sw += c.white;
            so += o;
            sww += c.white * c.white;
            swo += c.white * o;
            soo += o * o;
        }
    }
    let fit = least_squares(n, sw, so, sww, swo, soo)?;
    let contrast = Contrast {
        xb: 0.0,
        yb: fit.off.clamp(0.0, 1.0),
        xw: 1.0,
        yw: (fit.off + fit.gain).clamp(0.0, 1.0),
    };
    Some(Start {
        params: Params { pose, contrast },
        l2: fit.ss.sqrt(),
        r2: fit.r2,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn halfplane_coverage_is_exact_for_axis_and_diagonal_lines() {
        assert!((halfplane_coverage(0.0, 1.0, 0.0) - 0.5).abs() < 1e-15);
        assert!((halfplane_coverage(0.25, 1.0, 0.0) - 0.75).abs() < 1e-15);
        assert_eq!(halfplane_coverage(0.6, 1.0, 0.0), 1.0);
        let h = std::f64::consts::FRAC_1_SQRT_2;
        // Diagonal line through the centre: half; through a corner: none.
        assert!((halfplane_coverage(0.0, h, h) - 0.5).abs() < 1e-12);
        assert!(halfplane_coverage(-h, h, h).abs() < 1e-12);
        // Against dense point sampling at an odd angle.
        let (nx, ny) = (0.3f64.cos(), 0.3f64.sin());
        for d in [-0.6, -0.3, -0.1, 0.0, 0.2, 0.45] {
            let n = 400;
            let mut inside = 0;
            for a in 0..n {
                for b in 0..n {
                    let sx = -0.5 + (a as f64 + 0.5) / n as f64;
                    let sy = -0.5 + (b as f64 + 0.5) / n as f64;
                    if nx * sx + ny * sy > -d {
                        inside += 1;
                    }
                }
            }
            let want = inside as f64 / (n * n) as f64;
            assert!((halfplane_coverage(d, nx, ny) - want).abs() < 3e-3, "d={d}");
        }
    }

    #[test]
    fn work_counts_follow_the_configuration() {
        let g = GridConfig::for_diameters(24.0, 48.0);
        assert_eq!(g.positions_per_axis(), 21);
        assert_eq!(g.angles(), 9);
        assert!(g.window + g.half_range < 0.35 * 24.0);
    }
}
