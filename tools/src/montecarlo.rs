//! The seed paper's Monte Carlo test (§7, Figs 14–19; MARKER.md §3–4) as
//! library code: draw a marker per the protocol, render it alone in a small
//! window, detect, estimate with a step trace, and aggregate the errors of
//! every optimisation step over all trials.
//!
//! # Protocol of one trial
//! Trial `k` of seed `s` draws everything from one `ChaCha8Rng` seeded with `s`
//! on stream `k`, so a trial is reproducible on its own and independent of the
//! thread that runs it:
//! 1. the window side is `ceil(1.3 d_max + 12)` pixels (the mask diameter of
//!    the largest marker plus 6 px each side); the marker centre is the window
//!    centre plus an offset uniform in `[-0.5, 0.5)` px on each axis;
//! 2. diameter uniform in `[d_min, d_max)`, `sy / sx` uniform in `[1 - aniso, 1]`
//!    (the paper: `aniso = 0`, so `sx = sy`), `theta` uniform in `[0, 180)` deg,
//!    contrast points from [`ContrastRange::PROTOCOL`] (all by
//!    [`random_marker`]);
//! 3. the window is rendered by [`render_single`] (`I = C(m + n)`, 8-bit);
//! 4. the detector runs on the whole window; the candidate nearest the window
//!    centre seeds [`estimate_at`], with a trace. No candidate at all is a
//!    *detector miss*; an estimate refused by the estimator is a *rejection*.
//!    Both are counted and excluded from the error statistics;
//! 5. the Cramér–Rao bound of the true parameters at this `sigma` is computed.
//!
//! # Steps
//! The step names come from the traces (`"grid"`, `"gradient 1"`,
//! `"evolve 1"`, ...), in order, plus [`FINAL_STEP`], the estimate returned.
//! A trial whose trace lacks a later step (the refinement stopped early) keeps
//! its last state for the steps it skipped.

use crate::stats::{self, Summary};
use quadmark_host::output::{MarkerRecord, StdRecord, TruthMarker};
use quadmark_host::reference::crlb::crlb;
use quadmark_host::reference::detect::detect;
use quadmark_host::reference::estimator::{estimate_at, Estimate, EstimatorConfig, StepSnapshot};
use quadmark_host::reference::model::{rotation_error_deg, Params};
use quadmark_host::synth::{random_marker, render_single, ContrastRange, SceneConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::Serialize;
use std::time::Instant;

/// The name of the pseudo-step holding the estimate `estimate_at` returned.
pub const FINAL_STEP: &str = "final";

/// A scale error above this share of the diameter is counted as gross
/// (the paper's Fig 18 shows a third of the cases near 20 %).
pub const GROSS_SCALE_ERROR: f64 = 0.05;

/// What to run.
#[derive(Debug, Clone, PartialEq)]
pub struct McConfig {
    /// Number of trials (the paper: 600).
    pub trials: usize,
    /// Noise standard deviation before the contrast curve (the paper: 0.2).
    pub sigma: f64,
    /// Smallest diameter, pixels (the paper: 24).
    pub d_min: f64,
    /// Largest diameter, pixels (the paper: 48).
    pub d_max: f64,
    /// Largest foreshortening, `sy / sx` in `[1 - aniso, 1]` (the paper: 0).
    pub aniso: f64,
    /// Master seed; trial `k` uses stream `k` of it.
    pub seed: u64,
    /// The estimator under test, detector included.
    pub estimator: EstimatorConfig,
}

impl McConfig {
    /// The paper's protocol at the given size: `sigma = 0.2`, diameters
    /// `24..48` px, round markers, the estimator's defaults for those diameters.
    pub fn protocol(trials: usize, seed: u64) -> Self {
        McConfig {
            trials,
            sigma: 0.2,
            d_min: 24.0,
            d_max: 48.0,
            aniso: 0.0,
            seed,
            estimator: EstimatorConfig::for_diameters(24.0, 48.0),
        }
    }

    /// Side of the square window each marker is rendered in, pixels:
    /// `ceil(1.3 d_max + 12)`.
    pub fn window_side(&self) -> usize {
        (1.3 * self.d_max + 12.0).ceil() as usize
    }

    fn scene(&self) -> SceneConfig {
        let side = self.window_side();
        SceneConfig {
            width: side,
            height: side,
            markers: 1,
            d_min: self.d_min,
            d_max: self.d_max,
            aniso: self.aniso,
            sigma: self.sigma,
            contrast: ContrastRange::PROTOCOL,
            seed: self.seed,
            ..SceneConfig::default()
        }
    }
}

/// The errors of one parameter set against the truth (MARKER.md §4).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PoseErrors {
    /// Euclidean centre distance, pixels.
    pub pos_px: f64,
    /// `|theta_est - theta_true|` folded into `[0, 90]`, degrees.
    pub rot_deg: f64,
    /// `|d_est - d_true| / d_true`.
    pub scale_rel: f64,
}

impl PoseErrors {
    /// Errors of `est` against `truth`.
    pub fn between(est: &Params, truth: &Params) -> Self {
        let (e, t) = (&est.pose, &truth.pose);
        PoseErrors {
            pos_px: (e.x - t.x).hypot(e.y - t.y),
            rot_deg: rotation_error_deg(e.theta_deg(), t.theta_deg()),
            scale_rel: (e.diameter() - t.diameter()).abs() / t.diameter(),
        }
    }
}

/// The Cramér–Rao figures of one trial's true parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CrlbFigures {
    /// Bound on the std of `x`, pixels.
    pub std_x: f64,
    /// Bound on the std of `y`, pixels.
    pub std_y: f64,
    /// Bound on the std of `theta`, degrees.
    pub std_theta_deg: f64,
    /// Bound on the std of the diameter, pixels.
    pub std_d: f64,
    /// Mean position error an efficient estimator would make, pixels.
    pub mean_pos_err: f64,
    /// Mean rotation error an efficient estimator would make, degrees.
    pub mean_rot_err_deg: f64,
    /// Mean relative diameter error an efficient estimator would make.
    pub mean_rel_d_err: f64,
}

impl CrlbFigures {
    /// The bound of `truth` at noise `sigma`; `None` where the Fisher
    /// information is singular.
    pub fn of(truth: &Params, sigma: f64) -> Option<Self> {
        let c = crlb(truth, sigma)?;
        Some(CrlbFigures {
            std_x: c.std.x,
            std_y: c.std.y,
            std_theta_deg: c.std.theta_deg,
            std_d: c.std.d,
            mean_pos_err: c.mean_pos_err,
            mean_rot_err_deg: c.mean_rot_err_deg,
            mean_rel_d_err: c.mean_rel_d_err,
        })
    }
}

/// How a trial ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    /// An estimate came back.
    Estimated,
    /// The detector found no candidate in the window.
    DetectorMiss,
    /// `estimate_at` returned `None` from the chosen candidate.
    Rejected,
}

/// Everything one trial produced.
#[derive(Debug, Clone)]
pub struct Trial {
    /// Trial index (the RNG stream).
    pub index: usize,
    /// Window side, pixels.
    pub window: usize,
    /// The drawn marker.
    pub truth: Params,
    /// Detector candidates found in the window.
    pub n_candidates: usize,
    /// The candidate nearest the window centre, `(x, y)`.
    pub candidate: Option<(f64, f64)>,
    /// The estimate, if any.
    pub estimate: Option<Estimate>,
    /// The parameters after every step, as `estimate_at` traced them.
    pub trace: Vec<StepSnapshot>,
    /// The Cramér–Rao figures of the truth (`None`: singular information).
    pub crlb: Option<CrlbFigures>,
    /// Wall time of the detector on the window, seconds.
    pub detect_s: f64,
    /// Wall time of `estimate_at` (trace included), seconds; 0 on a miss.
    pub estimate_s: f64,
}

impl Trial {
    /// How the trial ended.
    pub fn outcome(&self) -> Outcome {
        match (self.candidate, self.estimate) {
            (None, _) => Outcome::DetectorMiss,
            (Some(_), None) => Outcome::Rejected,
            (Some(_), Some(_)) => Outcome::Estimated,
        }
    }
}

/// Run trial `index` of `cfg` (deterministic; see the module docs).
pub fn run_trial(cfg: &McConfig, index: usize) -> Trial {
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    rng.set_stream(index as u64);
    let side = cfg.window_side();
    let c = (side as f64 - 1.0) / 2.0;
    let (x, y) = (c + rng.gen_range(-0.5..0.5), c + rng.gen_range(-0.5..0.5));
    let truth = random_marker(&mut rng, &cfg.scene(), x, y);
    let img = render_single(&mut rng, &truth, side, side, cfg.sigma);
    let pix = img.to_f64();

    let t0 = Instant::now();
    let cands = detect(&pix, side, side, &cfg.estimator.detect);
    let detect_s = t0.elapsed().as_secs_f64();
    let candidate = cands.iter().map(|k| (k.x, k.y)).min_by(|a, b| {
        (a.0 - c)
            .hypot(a.1 - c)
            .total_cmp(&(b.0 - c).hypot(b.1 - c))
    });

    let mut trace = Vec::new();
    let (estimate, estimate_s) = match candidate {
        Some((cx, cy)) => {
            let t0 = Instant::now();
            let e = estimate_at(&pix, side, side, cx, cy, &cfg.estimator, Some(&mut trace));
            (e, t0.elapsed().as_secs_f64())
        }
        None => (None, 0.0),
    };
    Trial {
        index,
        window: side,
        truth,
        n_candidates: cands.len(),
        candidate,
        estimate,
        trace,
        crlb: CrlbFigures::of(&truth, cfg.sigma),
        detect_s,
        estimate_s,
    }
}

/// Run all trials of `cfg` in parallel (rayon), calling `progress` once per
/// finished trial (from worker threads). Trials come back in index order.
pub fn run(cfg: &McConfig, progress: &(dyn Fn() + Sync)) -> Vec<Trial> {
    (0..cfg.trials)
        .into_par_iter()
        .map(|k| {
            let t = run_trial(cfg, k);
            progress();
            t
        })
        .collect()
}

/// The step names of all traces, in trace order (a name first seen in a later
/// trial is placed after its predecessor there), then [`FINAL_STEP`].
pub fn step_names(trials: &[Trial]) -> Vec<String> {
    let mut names: Vec<String> = Vec::new();
    for t in trials {
        let mut after: Option<usize> = None;
        for s in &t.trace {
            match names.iter().position(|n| *n == s.step) {
                Some(p) => after = Some(p),
                None => {
                    let at = after.map_or(names.len(), |p| p + 1);
                    names.insert(at, s.step.clone());
                    after = Some(at);
                }
            }
        }
    }
    names.push(FINAL_STEP.to_string());
    names
}

/// One trial's state at one step.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StepRecord {
    /// Step name.
    pub step: String,
    /// Fit residual after the step.
    pub l2: f64,
    /// Errors after the step.
    #[serde(flatten)]
    pub err: PoseErrors,
}

/// The trial's state at each of `names` (carrying the last state forward over
/// steps its trace lacks; [`FINAL_STEP`] is the estimate). `None` when the
/// trial has no estimate.
pub fn aligned_steps(t: &Trial, names: &[String]) -> Option<Vec<StepRecord>> {
    let est = t.estimate?;
    let mut last: Option<(&Params, f64)> = None;
    let mut out = Vec::with_capacity(names.len());
    for name in names {
        let state = if name == FINAL_STEP {
            Some((&est.params, est.l2))
        } else {
            t.trace
                .iter()
                .find(|s| s.step == *name)
                .map(|s| (&s.params, s.l2))
                .or(last)
        };
        // A step before the trace's first (not expected): use the first snapshot.
        let (p, l2) = state
            .or_else(|| t.trace.first().map(|s| (&s.params, s.l2)))
            .unwrap_or((&est.params, est.l2));
        last = Some((p, l2));
        out.push(StepRecord {
            step: name.clone(),
            l2,
            err: PoseErrors::between(p, &t.truth),
        });
    }
    Some(out)
}

/// The per-step values over the estimated trials, the raw material of the
/// statistics and the figures.
#[derive(Debug, Clone, PartialEq)]
pub struct StepSeries {
    /// Step name.
    pub step: String,
    /// `l2` per trial.
    pub l2: Vec<f64>,
    /// Position error per trial, pixels.
    pub pos: Vec<f64>,
    /// Rotation error per trial, degrees.
    pub rot: Vec<f64>,
    /// Relative scale error per trial.
    pub scale: Vec<f64>,
}

/// Collect the [`StepSeries`] of every step over the estimated trials.
pub fn series(trials: &[Trial]) -> Vec<StepSeries> {
    let names = step_names(trials);
    let mut out: Vec<StepSeries> = names
        .iter()
        .map(|n| StepSeries {
            step: n.clone(),
            l2: Vec::new(),
            pos: Vec::new(),
            rot: Vec::new(),
            scale: Vec::new(),
        })
        .collect();
    for t in trials {
        if let Some(steps) = aligned_steps(t, &names) {
            for (s, r) in out.iter_mut().zip(steps) {
                s.l2.push(r.l2);
                s.pos.push(r.err.pos_px);
                s.rot.push(r.err.rot_deg);
                s.scale.push(r.err.scale_rel);
            }
        }
    }
    out
}

/// The statistics of one step over the estimated trials.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StepStats {
    /// Step name.
    pub step: String,
    /// Trials aggregated.
    pub n: usize,
    /// Median `l2`.
    pub l2_median: Option<f64>,
    /// Position error, pixels.
    pub pos: Option<Summary>,
    /// Rotation error, degrees.
    pub rot: Option<Summary>,
    /// Relative scale error.
    pub scale: Option<Summary>,
    /// Trials with a scale error above [`GROSS_SCALE_ERROR`].
    pub scale_gross: usize,
    /// Mean position error over the mean CRLB-predicted one.
    pub crlb_ratio_pos: Option<f64>,
    /// Mean rotation error over the mean CRLB-predicted one.
    pub crlb_ratio_rot: Option<f64>,
    /// Mean scale error over the mean CRLB-predicted one.
    pub crlb_ratio_scale: Option<f64>,
    /// Pearson R of `l2` with the position error.
    pub r_l2_pos: Option<f64>,
    /// Pearson R of `l2` with the rotation error.
    pub r_l2_rot: Option<f64>,
    /// Pearson R of `l2` with the scale error.
    pub r_l2_scale: Option<f64>,
}

/// How well the estimator's own `std` predicts its error, for one parameter.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Calibration {
    /// `x`, `y`, `theta_deg` or `d`.
    pub param: &'static str,
    /// Trials with a `std`.
    pub n: usize,
    /// Std-dev of `z = (est - true) / std` (ideal 1).
    pub z_std: Option<f64>,
    /// Share with `|z| < 1` (ideal 0.683).
    pub within_1: Option<f64>,
    /// Pearson R of `std` with `|est - true|`.
    pub r_std_err: Option<f64>,
    /// Median of `std / CRLB std` (1: the reported std is the bound).
    pub std_over_crlb: Option<f64>,
}

/// Mean Cramér–Rao figures over the estimated trials.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CrlbMeans {
    /// Mean bound on the std of `x`, px.
    pub std_x: f64,
    /// Mean bound on the std of `y`, px.
    pub std_y: f64,
    /// Mean bound on the std of `theta`, deg.
    pub std_theta_deg: f64,
    /// Mean bound on the std of `d`, px.
    pub std_d: f64,
    /// Mean predicted position error, px.
    pub mean_pos_err: f64,
    /// Mean predicted rotation error, deg.
    pub mean_rot_err_deg: f64,
    /// Mean predicted relative diameter error.
    pub mean_rel_d_err: f64,
}

/// The aggregated result of a run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Report {
    /// Trials run.
    pub trials: usize,
    /// Trials with an estimate.
    pub estimated: usize,
    /// Trials where the detector found nothing.
    pub detector_misses: usize,
    /// Trials where `estimate_at` returned `None`.
    pub rejected: usize,
    /// Estimated trials without a `std`.
    pub std_missing: usize,
    /// Estimated trials whose CRLB is undefined (excluded from the CRLB ratios).
    pub crlb_missing: usize,
    /// Distance of the chosen candidate from the true centre, px (trials with one).
    pub candidate_offset: Option<Summary>,
    /// Per-step statistics, in step order, [`FINAL_STEP`] last.
    pub steps: Vec<StepStats>,
    /// Final-step uncertainty calibration for `x`, `y`, `theta_deg`, `d`.
    pub calibration: Vec<Calibration>,
    /// `estimate_at` wall time per marker, milliseconds (estimated and rejected trials).
    pub estimate_ms: Option<Summary>,
    /// Detector wall time per window, milliseconds.
    pub detect_ms: Option<Summary>,
    /// Mean CRLB figures over the estimated trials.
    pub crlb: Option<CrlbMeans>,
}

fn ratio(num: Option<f64>, den: Option<f64>) -> Option<f64> {
    match (num, den) {
        (Some(a), Some(b)) if b > 0.0 => Some(a / b),
        _ => None,
    }
}

/// Signed rotation difference `a - b` folded into `[-90, 90)` degrees.
pub fn signed_rotation_deg(a_deg: f64, b_deg: f64) -> f64 {
    (a_deg - b_deg + 90.0).rem_euclid(180.0) - 90.0
}

/// Aggregate trials into a [`Report`].
pub fn aggregate(trials: &[Trial]) -> Report {
    let ok: Vec<&Trial> = trials.iter().filter(|t| t.estimate.is_some()).collect();
    let count = |o: Outcome| trials.iter().filter(|t| t.outcome() == o).count();
    let crlb_of = |f: fn(&CrlbFigures) -> f64| {
        stats::mean(
            &ok.iter()
                .filter_map(|t| t.crlb.as_ref().map(f))
                .collect::<Vec<_>>(),
        )
    };
    let crlb_pos = crlb_of(|c| c.mean_pos_err);
    let crlb_rot = crlb_of(|c| c.mean_rot_err_deg);
    let crlb_scale = crlb_of(|c| c.mean_rel_d_err);

    let steps = series(trials)
        .into_iter()
        .map(|s| StepStats {
            n: s.l2.len(),
            l2_median: stats::median(&s.l2),
            pos: Summary::of(&s.pos),
            rot: Summary::of(&s.rot),
            scale: Summary::of(&s.scale),
            scale_gross: s.scale.iter().filter(|&&e| e > GROSS_SCALE_ERROR).count(),
            crlb_ratio_pos: ratio(stats::mean(&s.pos), crlb_pos),
            crlb_ratio_rot: ratio(stats::mean(&s.rot), crlb_rot),
            crlb_ratio_scale: ratio(stats::mean(&s.scale), crlb_scale),
            r_l2_pos: stats::pearson(&s.l2, &s.pos),
            r_l2_rot: stats::pearson(&s.l2, &s.rot),
            r_l2_scale: stats::pearson(&s.l2, &s.scale),
            step: s.step,
        })
        .collect();

    // (signed error, reported std, CRLB std) per parameter, trials with a std.
    type Pick = fn(&Trial, &Estimate) -> Option<(f64, f64, f64)>;
    let picks: [(&'static str, Pick); 4] = [
        ("x", |t, e| {
            e.std.map(|s| {
                (
                    e.params.pose.x - t.truth.pose.x,
                    s.x,
                    t.crlb.map_or(0.0, |c| c.std_x),
                )
            })
        }),
        ("y", |t, e| {
            e.std.map(|s| {
                (
                    e.params.pose.y - t.truth.pose.y,
                    s.y,
                    t.crlb.map_or(0.0, |c| c.std_y),
                )
            })
        }),
        ("theta_deg", |t, e| {
            e.std.map(|s| {
                let d = signed_rotation_deg(e.params.pose.theta_deg(), t.truth.pose.theta_deg());
                (d, s.theta_deg, t.crlb.map_or(0.0, |c| c.std_theta_deg))
            })
        }),
        ("d", |t, e| {
            e.std.map(|s| {
                (
                    e.params.pose.diameter() - t.truth.pose.diameter(),
                    s.d,
                    t.crlb.map_or(0.0, |c| c.std_d),
                )
            })
        }),
    ];
    let calibration = picks
        .iter()
        .map(|(param, pick)| {
            let v: Vec<(f64, f64, f64)> = ok
                .iter()
                .filter_map(|t| t.estimate.as_ref().and_then(|e| pick(t, e)))
                .filter(|(_, s, _)| *s > 0.0 && s.is_finite())
                .collect();
            let z: Vec<f64> = v.iter().map(|(e, s, _)| e / s).collect();
            let sd: Vec<f64> = v.iter().map(|(_, s, _)| *s).collect();
            let abs: Vec<f64> = v.iter().map(|(e, _, _)| e.abs()).collect();
            let rel: Vec<f64> = v
                .iter()
                .filter(|(_, _, c)| *c > 0.0)
                .map(|(_, s, c)| s / c)
                .collect();
            Calibration {
                param,
                n: v.len(),
                z_std: stats::std_dev(&z),
                within_1: stats::fraction(&z, |z| z.abs() < 1.0),
                r_std_err: stats::pearson(&sd, &abs),
                std_over_crlb: stats::median(&rel),
            }
        })
        .collect();

    let est_ms: Vec<f64> = trials
        .iter()
        .filter(|t| t.candidate.is_some())
        .map(|t| 1e3 * t.estimate_s)
        .collect();
    let det_ms: Vec<f64> = trials.iter().map(|t| 1e3 * t.detect_s).collect();
    let offsets: Vec<f64> = trials
        .iter()
        .filter_map(|t| {
            t.candidate
                .map(|(x, y)| (x - t.truth.pose.x).hypot(y - t.truth.pose.y))
        })
        .collect();
    let crlb = (|| {
        Some(CrlbMeans {
            std_x: crlb_of(|c| c.std_x)?,
            std_y: crlb_of(|c| c.std_y)?,
            std_theta_deg: crlb_of(|c| c.std_theta_deg)?,
            std_d: crlb_of(|c| c.std_d)?,
            mean_pos_err: crlb_pos?,
            mean_rot_err_deg: crlb_rot?,
            mean_rel_d_err: crlb_scale?,
        })
    })();
    Report {
        trials: trials.len(),
        estimated: ok.len(),
        detector_misses: count(Outcome::DetectorMiss),
        rejected: count(Outcome::Rejected),
        std_missing: ok
            .iter()
            .filter(|t| t.estimate.is_some_and(|e| e.std.is_none()))
            .count(),
        crlb_missing: ok.iter().filter(|t| t.crlb.is_none()).count(),
        candidate_offset: Summary::of(&offsets),
        steps,
        calibration,
        estimate_ms: Summary::of(&est_ms),
        detect_ms: Summary::of(&det_ms),
        crlb,
    }
}

/// The estimate as the output contract writes it, plus fit diagnostics.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EstimateRecord {
    /// The contract fields (MARKER.md §5).
    #[serde(flatten)]
    pub marker: MarkerRecord,
    /// Diameter `sx + sy`, px.
    pub d: f64,
    /// Pixels the fit used.
    pub n_pixels: usize,
    /// Share of the fit pixels' variance the model explains.
    pub r2: f64,
}

impl EstimateRecord {
    /// From an estimate.
    pub fn from_estimate(e: &Estimate) -> Self {
        let (p, c) = (&e.params.pose, &e.params.contrast);
        EstimateRecord {
            marker: MarkerRecord {
                x: p.x,
                y: p.y,
                theta_deg: p.theta_deg(),
                sx: p.sx,
                sy: p.sy,
                contrast: [c.xb, c.yb, c.xw, c.yw],
                l2: e.l2,
                std: e.std.map(|s| StdRecord {
                    x: s.x,
                    y: s.y,
                    theta_deg: s.theta_deg,
                    d: s.d,
                }),
            },
            d: p.diameter(),
            n_pixels: e.n_pixels,
            r2: e.r2,
        }
    }
}

/// One line of `trials.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrialRecord {
    /// Trial index (the RNG stream).
    pub trial: usize,
    /// How it ended.
    pub outcome: Outcome,
    /// Window side, px.
    pub window: usize,
    /// The drawn marker.
    pub truth: TruthMarker,
    /// True diameter, px.
    pub truth_d: f64,
    /// Detector candidates in the window.
    pub n_candidates: usize,
    /// The candidate the estimate started from, `[x, y]`.
    pub candidate: Option<[f64; 2]>,
    /// The estimate.
    pub estimate: Option<EstimateRecord>,
    /// Cramér–Rao figures of the truth.
    pub crlb: Option<CrlbFigures>,
    /// Each traced step's `l2` and errors, in trace order, then `final`.
    pub steps: Vec<StepRecord>,
    /// Detector wall time, ms.
    pub detect_ms: f64,
    /// `estimate_at` wall time, ms.
    pub estimate_ms: f64,
}

impl TrialRecord {
    /// The record of a trial.
    pub fn from_trial(t: &Trial) -> Self {
        let mut steps: Vec<StepRecord> = t
            .trace
            .iter()
            .map(|s| StepRecord {
                step: s.step.clone(),
                l2: s.l2,
                err: PoseErrors::between(&s.params, &t.truth),
            })
            .collect();
        if let Some(e) = &t.estimate {
            steps.push(StepRecord {
                step: FINAL_STEP.into(),
                l2: e.l2,
                err: PoseErrors::between(&e.params, &t.truth),
            });
        }
        TrialRecord {
            trial: t.index,
            outcome: t.outcome(),
            window: t.window,
            truth: TruthMarker::from_params(&t.truth),
            truth_d: t.truth.pose.diameter(),
            n_candidates: t.n_candidates,
            candidate: t.candidate.map(|(x, y)| [x, y]),
            estimate: t.estimate.as_ref().map(EstimateRecord::from_estimate),
            crlb: t.crlb,
            steps,
            detect_ms: 1e3 * t.detect_s,
            estimate_ms: 1e3 * t.estimate_s,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use quadmark_host::reference::model::{Contrast, Pose};

    fn params(x: f64, theta_deg: f64, d: f64) -> Params {
        Params {
            pose: Pose {
                x,
                y: 0.0,
                theta: theta_deg.to_radians(),
                sx: d / 2.0,
                sy: d / 2.0,
            },
            contrast: Contrast::IDENTITY,
        }
    }

    fn snap(step: &str, p: Params, l2: f64) -> StepSnapshot {
        StepSnapshot {
            step: step.into(),
            params: p,
            l2,
        }
    }

    fn trial(trace: Vec<StepSnapshot>, est: Option<Params>) -> Trial {
        let truth = params(10.0, 30.0, 40.0);
        Trial {
            index: 0,
            window: 64,
            truth,
            n_candidates: 1,
            candidate: Some((10.0, 0.0)),
            estimate: est.map(|p| Estimate {
                params: p,
                l2: 1.0,
                std: None,
                n_pixels: 100,
                r2: 0.9,
            }),
            trace,
            crlb: Some(CrlbFigures {
                std_x: 0.1,
                std_y: 0.1,
                std_theta_deg: 0.2,
                std_d: 0.1,
                mean_pos_err: 0.125,
                mean_rot_err_deg: 0.16,
                mean_rel_d_err: 0.002,
            }),
            detect_s: 0.001,
            estimate_s: 0.01,
        }
    }

    #[test]
    fn errors_follow_marker_md() {
        let e = PoseErrors::between(&params(13.0, 179.0, 44.0), &params(10.0, 1.0, 40.0));
        assert!((e.pos_px - 3.0).abs() < 1e-12);
        assert!((e.rot_deg - 2.0).abs() < 1e-9);
        assert!((e.scale_rel - 0.1).abs() < 1e-12);
        assert!((signed_rotation_deg(179.0, 1.0) + 2.0).abs() < 1e-12);
        assert!((signed_rotation_deg(1.0, 179.0) - 2.0).abs() < 1e-12);
        assert!((signed_rotation_deg(100.0, 10.0) + 90.0).abs() < 1e-12);
    }

    #[test]
    fn step_names_merge_in_order_and_end_with_final() {
        let p = params(10.0, 30.0, 40.0);
        let a = trial(
            vec![snap("grid", p, 5.0), snap("gradient 1", p, 3.0)],
            Some(p),
        );
        let b = trial(
            vec![
                snap("grid", p, 5.0),
                snap("gradient 1", p, 3.0),
                snap("evolve 1", p, 2.0),
            ],
            Some(p),
        );
        let names = step_names(&[a, b]);
        assert_eq!(names, ["grid", "gradient 1", "evolve 1", "final"]);
    }

    #[test]
    fn missing_steps_carry_the_last_state_forward() {
        let truth = params(10.0, 30.0, 40.0);
        let g = params(11.0, 30.0, 40.0);
        let a = trial(vec![snap("grid", g, 5.0)], Some(truth));
        let names: Vec<String> = ["grid", "gradient 1", "final"].map(String::from).to_vec();
        let s = aligned_steps(&a, &names).unwrap();
        assert_eq!(s[1].l2, 5.0);
        assert!((s[1].err.pos_px - 1.0).abs() < 1e-12);
        assert_eq!(s[2].err.pos_px, 0.0);
        assert!(aligned_steps(&trial(vec![], None), &names).is_none());
    }

    #[test]
    fn aggregate_counts_and_excludes_failures() {
        let truth = params(10.0, 30.0, 40.0);
        let good = trial(
            vec![snap("grid", params(11.0, 32.0, 42.0), 5.0)],
            Some(params(10.5, 31.0, 40.4)),
        );
        let better = trial(
            vec![snap("grid", params(12.0, 33.0, 44.0), 6.0)],
            Some(truth),
        );
        let rejected = trial(vec![snap("grid", truth, 9.0)], None);
        let mut miss = trial(vec![], None);
        miss.candidate = None;
        let r = aggregate(&[good, better, rejected, miss]);
        assert_eq!(
            (r.trials, r.estimated, r.rejected, r.detector_misses),
            (4, 2, 1, 1)
        );
        assert_eq!(r.std_missing, 2);
        assert_eq!(r.steps.len(), 2);
        let grid = &r.steps[0];
        assert_eq!((grid.step.as_str(), grid.n), ("grid", 2));
        assert_eq!(grid.l2_median, Some(5.5));
        let pos = grid.pos.unwrap();
        assert!((pos.mean - 1.5).abs() < 1e-12 && (pos.max - 2.0).abs() < 1e-12);
        assert_eq!(grid.scale_gross, 1); // 10 % yes, 5 % exactly no
        assert!((grid.crlb_ratio_pos.unwrap() - 12.0).abs() < 1e-9);
        assert!((grid.r_l2_pos.unwrap() - 1.0).abs() < 1e-12);
        let fin = &r.steps[1];
        assert_eq!(fin.step, FINAL_STEP);
        assert!((fin.pos.unwrap().mean - 0.25).abs() < 1e-12);
        // No std anywhere: calibration is empty, not zero.
        assert!(r.calibration.iter().all(|c| c.n == 0 && c.z_std.is_none()));
        assert_eq!(r.estimate_ms.unwrap().n, 3);
        assert_eq!(r.detect_ms.unwrap().n, 4);
        assert!((r.crlb.unwrap().mean_pos_err - 0.125).abs() < 1e-12);
    }
}
