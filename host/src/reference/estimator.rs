//! The whole reference estimator for a frame: detect, then per candidate the
//! grid search (phase 1), the scale search, and the interleaved gradient and
//! evolutionary refinement (phase 2), then acceptance and de-duplication.

use super::blur::{self, BlurConfig};
use super::crlb::{self, PoseStd};
use super::detect::{self, DetectConfig};
use super::grid::{self, GridConfig};
use super::junction::{self, JunctionConfig};
use super::model::{MarkerFrame, Params, R_MASK, R_RING, R_SECTOR};
use super::refine::{self, RefineConfig};
use crate::gray::Gray8;

/// Everything the reference estimator can be told.
#[derive(Debug, Clone, PartialEq)]
pub struct EstimatorConfig {
    /// Smallest marker diameter to look for, pixels.
    pub d_min: f64,
    /// Largest marker diameter to look for, pixels.
    pub d_max: f64,
    /// Stage 1: candidate detection.
    pub detect: DetectConfig,
    /// Phase 1: grid search.
    pub grid: GridConfig,
    /// Phase 2: refinement.
    pub refine: RefineConfig,
    /// The blurred model's refit of an accepted fit ([`blur`]).
    pub blur: BlurConfig,
    /// The sector lines' crossing of an accepted fit ([`junction`]).
    pub junction: JunctionConfig,
    /// Acceptance: what makes a fit a marker.
    pub accept: AcceptConfig,
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        Self::for_diameters(16.0, 96.0)
    }
}

impl EstimatorConfig {
    /// The defaults for markers of diameter `d_min..=d_max` pixels.
    pub fn for_diameters(d_min: f64, d_max: f64) -> Self {
        EstimatorConfig {
            d_min,
            d_max,
            detect: DetectConfig::for_diameters(d_min, d_max),
            grid: GridConfig::for_diameters(d_min, d_max),
            refine: RefineConfig::default(),
            // The firmware's refinement box: semi-axes up to 0.6 d_max.
            blur: BlurConfig::default(),
            junction: JunctionConfig::for_s_max(0.6 * d_max),
            accept: AcceptConfig::default(),
        }
    }
}

/// What a fit must show to be reported as a marker.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AcceptConfig {
    /// Smallest fitted contrast `Yw - Yb`: 0.08, the firmware's
    /// `AcceptConfig::min_contrast` (which says why not 0.15).
    pub min_contrast: f64,
    /// Smallest share of the mask pixels' variance the model explains (R^2).
    pub min_r2: f64,
    /// Smallest R^2 of the scale search's start (the second early exit),
    /// 0.2, a little below the grid's 0.25: the firmware's
    /// `AcceptConfig::min_start_r2` (under a 55 degree tilt a start near
    /// the truth fits with 0.05–0.24).
    pub min_start_r2: f64,
    /// Smallest share of the mask pixels (at the fitted pose) that lie in the frame.
    pub min_visible: f64,
    /// Smallest ring contrast on the sectors' scale ([`ring_contrast`]): a
    /// marker shows about 1, a ring-less look-alike about 0.5 or less.
    pub min_ring: f64,
}

impl Default for AcceptConfig {
    fn default() -> Self {
        AcceptConfig {
            min_contrast: 0.08,
            min_r2: 0.5,
            min_start_r2: 0.2,
            min_visible: 0.6,
            min_ring: 0.6,
        }
    }
}

/// One estimated marker.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    /// The 9 fitted parameters.
    pub params: Params,
    /// `sqrt(sum (model - observed)^2)` over the fit pixels, intensities `0..1`.
    pub l2: f64,
    /// One-sigma errors from the Fisher information of the final fit.
    pub std: Option<PoseStd>,
    /// Pixels the fit used.
    pub n_pixels: usize,
    /// Share of the variance of the fit pixels the model explains.
    pub r2: f64,
    /// The lens' blur (Gaussian sigma, px) where the blur stage replaced
    /// the fit ([`blur`]); `None` for a sharp marker.
    pub blur_px: Option<f64>,
}

/// The parameters after one optimisation step, for step-by-step statistics.
#[derive(Debug, Clone, PartialEq)]
pub struct StepSnapshot {
    /// `"grid"`, `"scale"`, `"gradient k"` or `"evolve k"` (k from 1).
    pub step: String,
    /// Parameters after the step.
    pub params: Params,
    /// `l2` after the step.
    pub l2: f64,
}

/// Run the estimator on a whole frame: every accepted marker, strongest first
/// is not promised; the order is by detector response.
pub fn estimate_frame(img: &Gray8, cfg: &EstimatorConfig) -> Vec<Estimate> {
    let pix = img.to_f64();
    let cands = detect::detect(&pix, img.width, img.height, &cfg.detect);
    let mut out: Vec<Estimate> = Vec::new();
    for c in &cands {
        // A candidate inside an accepted marker's mask disk is the same marker
        // (or a response of its ring or quiet-zone edge): printed markers do
        // not overlap, so no other marker's centre lies there.
        if out.iter().any(|e| {
            let p = &e.params.pose;
            (p.x - c.x).hypot(p.y - c.y) < 1.3 * p.sx.min(p.sy)
        }) {
            continue;
        }
        if let Some(e) = estimate_at(&pix, img.width, img.height, c.x, c.y, cfg, None) {
            if out.iter().all(|o| {
                let p = &o.params.pose;
                (p.x - e.params.pose.x).hypot(p.y - e.params.pose.y) > 0.7 * p.sx.min(p.sy)
            }) {
                out.push(e);
            }
        }
    }
    out
}

/// Estimate one marker near `(x0, y0)` in an intensity image (`0..1`,
/// row-major). `trace`, when given, receives the parameters after each step.
/// `None` when no marker fit is accepted there.
pub fn estimate_at(
    pix: &[f64],
    width: usize,
    height: usize,
    x0: f64,
    y0: f64,
    cfg: &EstimatorConfig,
    mut trace: Option<&mut Vec<StepSnapshot>>,
) -> Option<Estimate> {
    let img = refine::ImageView { pix, width, height };
    let g = grid::search(&img, x0, y0, &cfg.grid)?;
    // Early exits, each at half the final threshold so that they only drop
    // what refinement could not rescue: no saddle in the window, then no
    // marker model that explains the window's ring and quiet zone (a little
    // lower, `min_start_r2`: a strongly tilted marker's start fits poorly),
    // then no ring darker than the quiet zone (a ring-less look-alike).
    if g.r2 < 0.5 * cfg.accept.min_r2 {
        return None;
    }
    let start = grid::search_scale(&img, &g, cfg.d_min, cfg.d_max, &cfg.grid)?;
    if start.r2 < cfg.accept.min_start_r2
        || ring_contrast(&img, &start.params) < 0.5 * cfg.accept.min_ring
    {
        return None;
    }
    if let Some(t) = trace.as_deref_mut() {
        t.push(StepSnapshot {
            step: "grid".into(),
            params: start.params,
            l2: start.l2,
        });
    }
    let fit = refine::refine(&img, start.params, &cfg.refine, trace)?;
    let std = crlb::fit_std(&img, &fit.params);
    let accept = &cfg.accept;
    let contrast = fit.params.contrast.yw - fit.params.contrast.yb;
    if contrast < accept.min_contrast
        || fit.r2 < accept.min_r2
        || fit.visible < accept.min_visible
        || ring_contrast(&img, &fit.params) < accept.min_ring
    {
        return None;
    }
    if (fit.params.pose.x - x0).hypot(fit.params.pose.y - y0) > cfg.grid.max_shift {
        return None;
    }
    // The firmware's semi-axis range (`RefineConfig::for_diameters`): a
    // fit outside it is a marker the configuration does not cover.
    let (s_lo, s_hi) = ((0.3 * cfg.d_min).max(2.0), 0.6 * cfg.d_max);
    let p = &fit.params.pose;
    if !(p.sx > s_lo && p.sx < s_hi && p.sy > s_lo && p.sy < s_hi) {
        return None;
    }
    // Both stages on the accepted fit; where both would change it, the
    // blurred fit wins only with a likelihood ratio above 3 times the
    // junction's (the firmware's `pipeline::BLUR_OVER_JUNCTION`, whose docs
    // carry the measurements). Under blur the junction's lines can explain
    // their pixels a little better than the sharp model (ratio 20–80)
    // while the blurred model explains the marker far better (30 to 365
    // times that untilted, 5 to 7 at 35 degrees of tilt); in perspective
    // the lines win (their ratio 130 to 4,000) and a wider footprint
    // absorbs part of the misfit (at most 1.79 times the lines' ratio, in
    // the robustness scenes). The blur stage's gate turns most sharp
    // markers away before its fit.
    let (jparams, jstd, jo) = junction::junction(&img, &fit.params, std, &cfg.junction);
    let (bparams, bstd, b) = blur::deblur(&img, &fit.params, std, &cfg.blur);
    let moved = jo.moved_centre || jo.moved_theta;
    let over = f64::from(quadmark_firmware::pipeline::BLUR_OVER_JUNCTION);
    let (params, std, blur_px) = if b.accepted && !(moved && b.lr <= over * jo.lr) {
        // The blurred fit's crossing, with the blur stage's lines: a tilted
        // marker under a lens blur keeps the junction's position.
        let (bj, bjs, _) = junction::junction_blurred(&img, &bparams, bstd, &cfg.junction, b.w);
        (bj, bjs, Some(b.sigma_lens))
    } else {
        (jparams, jstd, None)
    };
    Some(Estimate {
        params,
        l2: fit.l2,
        std,
        n_pixels: fit.n_pixels,
        r2: fit.r2,
        blur_px,
    })
}

/// The ring's contrast on the sectors' scale, as the firmware's
/// `refine::Fit::ring`: `(mean(quiet zone) - mean(ring)) / (mean(white
/// sectors) - mean(black sectors))` over the fit pixels whose square lies
/// clear of every edge (its centre at least the pixel's reach from the
/// circles and, in the sector disk, from both axes). About 1 on a marker
/// (0.7 under a blur of 2 px on a 24 px marker), 0.5 or less on a ring-less
/// look-alike (a checkerboard, a sector disk); 0 when a region has no such
/// pixel or the sectors show no positive contrast.
pub fn ring_contrast(img: &refine::ImageView, params: &Params) -> f64 {
    let f = MarkerFrame::new(&params.pose);
    let h = f.reach();
    // (sum, count) of: black sectors, white sectors, ring, quiet zone.
    let mut acc = [(0.0f64, 0usize); 4];
    for &(i, j, o) in &refine::fit_set(img, &params.pose).pixels {
        let q = f.to_local(i as f64, j as f64);
        let rho = q.norm2().sqrt();
        let k = if rho >= R_RING + h && rho <= R_MASK - h {
            3
        } else if rho >= R_SECTOR + h && rho <= R_RING - h {
            2
        } else if rho <= R_SECTOR - h && q.x.abs() >= h && q.y.abs() >= h {
            usize::from(q.x * q.y > 0.0)
        } else {
            continue;
        };
        acc[k].0 += o;
        acc[k].1 += 1;
    }
    if acc.iter().any(|&(_, n)| n == 0) {
        return 0.0;
    }
    let m = acc.map(|(s, n)| s / n as f64);
    let sectors = m[1] - m[0];
    if sectors <= 0.0 {
        return 0.0;
    }
    (m[3] - m[2]) / sectors
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reference::model::{rotation_error_deg, Contrast, Pose};
    use crate::synth::render_single;
    use rand::SeedableRng;

    fn one(x: f64, y: f64, deg: f64, d: f64, sigma: f64, seed: u64) -> (Params, Option<Estimate>) {
        let truth = Params {
            pose: Pose {
                x,
                y,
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
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let img = render_single(&mut rng, &truth, 80, 80, sigma);
        let cfg = EstimatorConfig::for_diameters(24.0, 48.0);
        let found = estimate_frame(&img, &cfg);
        (truth, found.first().copied())
    }

    #[test]
    fn recovers_a_noise_free_marker() {
        let (t, e) = one(40.23, 39.61, 37.0, 33.0, 0.0, 1);
        let e = e.expect("found");
        let p = e.params.pose;
        eprintln!("{:?}\n{:?}", t, e);
        assert!((p.x - t.pose.x).hypot(p.y - t.pose.y) < 0.01);
        assert!(rotation_error_deg(p.theta_deg(), t.pose.theta_deg()) < 0.05);
    }
}
