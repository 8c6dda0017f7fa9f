//! The seed paper's Monte Carlo test (§7, Figs 14–19; MARKER.md §3–4) as
//! library code: draw a marker per the protocol, render it alone in a small
//! window, estimate it with the engine under test ([`Engine`]), and aggregate
//! the errors of every optimisation step over all trials.
//!
//! # Protocol of one trial
//! Trial `k` of seed `s` draws everything from one `ChaCha8Rng` seeded with `s`
//! on stream `k`, so a trial is reproducible on its own and independent of the
//! thread that runs it (and of the engine: both engines see the same image):
//! 1. the window side is `ceil(1.3 d_max + 12)` pixels (the mask diameter of
//!    the largest marker plus 6 px each side); the marker centre is the window
//!    centre plus an offset uniform in `[-0.5, 0.5)` px on each axis;
//! 2. diameter uniform in `[d_min, d_max)`, `sy / sx` uniform in `[1 - aniso, 1]`
//!    (the paper: `aniso = 0`, so `sx = sy`), `theta` uniform in `[0, 180)` deg,
//!    contrast points from [`ContrastRange::PROTOCOL`] (all by
//!    [`random_marker`]);
//! 3. the window is rendered by [`render_single`] (`I = C(m + n)`, 8-bit);
//! 4. the engine runs on the whole window:
//!    - [`Engine::Float`]: the reference detector; the candidate nearest the
//!      window centre seeds [`estimate_at`] (with a trace when it is the engine
//!      under test). No candidate at all is a *detector miss*; an estimate
//!      refused by the estimator is a *rejection*;
//!    - [`Engine::Fixed`]: the firmware pipeline ([`estimate_frame_fixed`],
//!      `d_min..d_max`, at most [`McConfig::max_estimates`] estimates); the
//!      reported marker nearest the window centre is the estimate. The
//!      pipeline has its own detector inside, so a miss and a rejection look
//!      the same from outside: both are *no estimate* ([`Outcome::NoEstimate`];
//!      the pipeline's counters, kept in [`FixedRun::counts`], tell them apart).
//!
//!    Failures are counted and excluded from the error statistics. With
//!    [`McConfig::compare`] the other engine runs on the same image too, for
//!    the fixed-vs-float agreement ([`Comparison`]);
//! 5. the Cramér–Rao bound of the true parameters at this `sigma` is computed.
//!
//! # Steps
//! The step names come from the float engine's traces (`"grid"`,
//! `"gradient 1"`, `"evolve 1"`, ...), in order, plus [`FINAL_STEP`], the
//! estimate returned. A trial whose trace lacks a later step (the refinement
//! stopped early) keeps its last state for the steps it skipped. The fixed
//! engine has no trace: its only step is [`FINAL_STEP`].

use crate::stats::{self, Summary};
use quadmark_firmware::pipeline::FrameStats;
use quadmark_host::fixed_engine::{estimate_frame_fixed, FixedEngineError};
use quadmark_host::gray::Gray8;
use quadmark_host::output::{MarkerRecord, TruthMarker};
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

/// The name of the pseudo-step holding the estimate the engine returned.
pub const FINAL_STEP: &str = "final";

/// A scale error above this share of the diameter is counted as gross
/// (the paper's Fig 18 shows a third of the cases near 20 %).
pub const GROSS_SCALE_ERROR: f64 = 0.05;

/// The estimator under test.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Engine {
    /// The f64 reference: its detector, then `estimate_at` with a step trace.
    #[default]
    Float,
    /// The fixed-point firmware pipeline (`estimate_frame_fixed`), its own
    /// detector included; no step trace.
    Fixed,
}

impl Engine {
    /// `"float"` or `"fixed"`.
    pub const fn name(self) -> &'static str {
        match self {
            Engine::Float => "float",
            Engine::Fixed => "fixed",
        }
    }

    /// The other engine.
    pub const fn other(self) -> Engine {
        match self {
            Engine::Float => Engine::Fixed,
            Engine::Fixed => Engine::Float,
        }
    }
}

impl std::fmt::Display for Engine {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Why [`McConfig::check`] failed.
#[derive(Debug, thiserror::Error)]
pub enum CheckError {
    /// The fixed engine refuses the configuration.
    #[error(transparent)]
    Fixed(#[from] FixedEngineError),
    /// The thread to run it on could not be started.
    #[error("cannot start a thread for the fixed engine: {0}")]
    Thread(#[from] std::io::Error),
}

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
    /// The float estimator, detector included (used by [`Engine::Float`],
    /// and by [`Engine::Fixed`] with [`McConfig::compare`]).
    pub estimator: EstimatorConfig,
    /// The engine whose errors the report is about.
    pub engine: Engine,
    /// Also run the other engine on every trial's image and report the
    /// fixed-vs-float agreement.
    pub compare: bool,
    /// Most estimates the fixed pipeline makes per window.
    pub max_estimates: u16,
}

impl McConfig {
    /// The paper's protocol at the given size: `sigma = 0.2`, diameters
    /// `24..48` px, round markers, the estimator's defaults for those
    /// diameters, the float engine, no comparison, 8 fixed-point estimates
    /// per window.
    pub fn protocol(trials: usize, seed: u64) -> Self {
        McConfig {
            trials,
            sigma: 0.2,
            d_min: 24.0,
            d_max: 48.0,
            aniso: 0.0,
            seed,
            estimator: EstimatorConfig::for_diameters(24.0, 48.0),
            engine: Engine::Float,
            compare: false,
            max_estimates: 8,
        }
    }

    /// Side of the square window each marker is rendered in, pixels:
    /// `ceil(1.3 d_max + 12)`.
    pub fn window_side(&self) -> usize {
        (1.3 * self.d_max + 12.0).ceil() as usize
    }

    /// Whether `engine` runs on every trial (the engine under test, or the
    /// other one with [`McConfig::compare`]).
    pub fn runs(&self, engine: Engine) -> bool {
        self.engine == engine || self.compare
    }

    /// Check, on a blank window, that the fixed engine takes this
    /// configuration (its buffers cover a limited diameter range); `Ok` at
    /// once when the fixed engine does not run.
    ///
    /// # Errors
    /// [`CheckError::Fixed`] with the pipeline's error, [`CheckError::Thread`]
    /// when the thread it runs on cannot be started.
    pub fn check(&self) -> Result<(), CheckError> {
        if self.runs(Engine::Fixed) {
            let side = self.window_side();
            let blank = Gray8::filled(side, side, 128);
            on_fixed_engine_stack(|| {
                estimate_frame_fixed(&blank, self.d_min, self.d_max, self.max_estimates)
            })??;
        }
        Ok(())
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
    /// Float engine: the detector found no candidate in the window.
    DetectorMiss,
    /// Float engine: `estimate_at` returned `None` from the chosen candidate.
    Rejected,
    /// Fixed engine: the pipeline reported no marker (a miss of its detector
    /// and a rejection are not told apart here; see [`FixedRun::counts`]).
    NoEstimate,
}

/// The float engine on one trial's window.
#[derive(Debug, Clone)]
pub struct FloatRun {
    /// Detector candidates found in the window.
    pub n_candidates: usize,
    /// The candidate nearest the window centre, `(x, y)`.
    pub candidate: Option<(f64, f64)>,
    /// The estimate, if any.
    pub estimate: Option<Estimate>,
    /// Whether `estimate_at` ran with a trace (only as the engine under test).
    pub traced: bool,
    /// The parameters after every step, as `estimate_at` traced them (empty
    /// unless `traced`).
    pub trace: Vec<StepSnapshot>,
    /// Wall time of the detector on the window, seconds.
    pub detect_s: f64,
    /// Wall time of `estimate_at` (trace included when traced), seconds; 0 on a miss.
    pub estimate_s: f64,
}

impl FloatRun {
    /// How the float engine ended.
    pub fn outcome(&self) -> Outcome {
        match (self.candidate, self.estimate) {
            (None, _) => Outcome::DetectorMiss,
            (Some(_), None) => Outcome::Rejected,
            (Some(_), Some(_)) => Outcome::Estimated,
        }
    }
}

/// The fixed pipeline's counters of one window (its `FrameStats`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct FixedCounts {
    /// Candidates the grid screen turned away.
    pub screened: u16,
    /// Candidates estimated.
    pub estimated: u16,
    /// Candidates not estimated because the budget was spent.
    pub over_budget: u16,
    /// Candidates the detector dropped (its list was full).
    pub dropped: u32,
    /// Estimates rejected (no fit, or the acceptance test failed).
    pub rejected: u16,
    /// Accepted estimates that repeated a reported marker.
    pub duplicates: u16,
    /// Markers reported.
    pub reported: u16,
}

impl FixedCounts {
    /// Candidates the pipeline's detector found: screened out, estimated,
    /// over budget or dropped.
    pub fn candidates(&self) -> u32 {
        u32::from(self.screened)
            + u32::from(self.estimated)
            + u32::from(self.over_budget)
            + self.dropped
    }
}

impl From<FrameStats> for FixedCounts {
    fn from(s: FrameStats) -> Self {
        FixedCounts {
            screened: s.screened,
            estimated: s.estimated,
            over_budget: s.over_budget,
            dropped: s.dropped,
            rejected: s.rejected,
            duplicates: s.duplicates,
            reported: s.reported,
        }
    }
}

/// The fixed engine on one trial's window.
#[derive(Debug, Clone)]
pub struct FixedRun {
    /// The reported marker nearest the window centre, if any.
    pub estimate: Option<Estimate>,
    /// The pipeline's counters.
    pub counts: FixedCounts,
    /// Why the pipeline refused the window (never, once [`McConfig::check`] passed).
    pub error: Option<String>,
    /// Wall time of `estimate_frame_fixed` on the window (detector, pipeline
    /// set-up and every estimate), seconds.
    pub s: f64,
}

impl FixedRun {
    /// How the fixed engine ended.
    pub fn outcome(&self) -> Outcome {
        if self.estimate.is_some() {
            Outcome::Estimated
        } else {
            Outcome::NoEstimate
        }
    }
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
    /// The engine under test.
    pub engine: Engine,
    /// The Cramér–Rao figures of the truth (`None`: singular information).
    pub crlb: Option<CrlbFigures>,
    /// The float engine's run (the engine under test, or compared).
    pub float: Option<FloatRun>,
    /// The fixed engine's run (the engine under test, or compared).
    pub fixed: Option<FixedRun>,
}

impl Trial {
    /// The estimate of `engine`, if it ran and estimated.
    pub fn estimate_of(&self, engine: Engine) -> Option<&Estimate> {
        match engine {
            Engine::Float => self.float.as_ref()?.estimate.as_ref(),
            Engine::Fixed => self.fixed.as_ref()?.estimate.as_ref(),
        }
    }

    /// The estimate of the engine under test.
    pub fn estimate(&self) -> Option<&Estimate> {
        self.estimate_of(self.engine)
    }

    /// The step trace of the engine under test (empty for the fixed engine).
    pub fn trace(&self) -> &[StepSnapshot] {
        match (self.engine, &self.float) {
            (Engine::Float, Some(f)) => &f.trace,
            _ => &[],
        }
    }

    /// How `engine` ended ([`Outcome::NoEstimate`] if it did not run).
    pub fn outcome_of(&self, engine: Engine) -> Outcome {
        let o = match engine {
            Engine::Float => self.float.as_ref().map(FloatRun::outcome),
            Engine::Fixed => self.fixed.as_ref().map(FixedRun::outcome),
        };
        o.unwrap_or(Outcome::NoEstimate)
    }

    /// How the engine under test ended.
    pub fn outcome(&self) -> Outcome {
        self.outcome_of(self.engine)
    }

    /// Wall time of `engine` on the whole window, seconds: the float
    /// engine's detector plus `estimate_at`, or the fixed engine's pipeline.
    pub fn engine_s(&self, engine: Engine) -> Option<f64> {
        match engine {
            Engine::Float => self.float.as_ref().map(|f| f.detect_s + f.estimate_s),
            Engine::Fixed => self.fixed.as_ref().map(|f| f.s),
        }
    }
}

fn dist_to(c: f64) -> impl Fn(f64, f64) -> f64 {
    move |x, y| (x - c).hypot(y - c)
}

fn run_float(cfg: &McConfig, img: &Gray8, c: f64, traced: bool) -> FloatRun {
    let (w, h) = (img.width, img.height);
    let pix = img.to_f64();
    let t0 = Instant::now();
    let cands = detect(&pix, w, h, &cfg.estimator.detect);
    let detect_s = t0.elapsed().as_secs_f64();
    let d = dist_to(c);
    let candidate = cands
        .iter()
        .map(|k| (k.x, k.y))
        .min_by(|a, b| d(a.0, a.1).total_cmp(&d(b.0, b.1)));
    let mut trace = Vec::new();
    let (estimate, estimate_s) = match candidate {
        Some((cx, cy)) => {
            let t0 = Instant::now();
            let tr = traced.then_some(&mut trace);
            let e = estimate_at(&pix, w, h, cx, cy, &cfg.estimator, tr);
            (e, t0.elapsed().as_secs_f64())
        }
        None => (None, 0.0),
    };
    FloatRun {
        n_candidates: cands.len(),
        candidate,
        estimate,
        traced,
        trace,
        detect_s,
        estimate_s,
    }
}

fn run_fixed(cfg: &McConfig, img: &Gray8, c: f64) -> FixedRun {
    let t0 = Instant::now();
    let r = estimate_frame_fixed(img, cfg.d_min, cfg.d_max, cfg.max_estimates);
    let s = t0.elapsed().as_secs_f64();
    let d = dist_to(c);
    match r {
        Ok((est, stats)) => FixedRun {
            estimate: est.into_iter().min_by(|a, b| {
                let (pa, pb) = (&a.params.pose, &b.params.pose);
                d(pa.x, pa.y).total_cmp(&d(pb.x, pb.y))
            }),
            counts: stats.into(),
            error: None,
            s,
        },
        Err(e) => FixedRun {
            estimate: None,
            counts: FixedCounts::default(),
            error: Some(e.to_string()),
            s,
        },
    }
}

/// Run trial `index` of `cfg` (deterministic; see the module docs).
///
/// With the fixed engine, call it on a thread of at least
/// [`FIXED_ENGINE_STACK`] ([`run`] does; see [`on_fixed_engine_stack`]): a
/// default 2 MiB thread overflows its stack.
pub fn run_trial(cfg: &McConfig, index: usize) -> Trial {
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    rng.set_stream(index as u64);
    let side = cfg.window_side();
    let c = (side as f64 - 1.0) / 2.0;
    let (x, y) = (c + rng.gen_range(-0.5..0.5), c + rng.gen_range(-0.5..0.5));
    let truth = random_marker(&mut rng, &cfg.scene(), x, y);
    let img = render_single(&mut rng, &truth, side, side, cfg.sigma);
    let float = cfg
        .runs(Engine::Float)
        .then(|| run_float(cfg, &img, c, cfg.engine == Engine::Float));
    let fixed = cfg.runs(Engine::Fixed).then(|| run_fixed(cfg, &img, c));
    Trial {
        index,
        window: side,
        truth,
        engine: cfg.engine,
        crlb: CrlbFigures::of(&truth, cfg.sigma),
        float,
        fixed,
    }
}

/// Stack of the threads that run the fixed engine, bytes.
///
/// `estimate_frame_fixed` builds its ~600 KB pipeline (once per thread and
/// configuration) on a thread of its own and runs it on the caller's: this
/// leaves ample room for unoptimised builds of the run.
pub const FIXED_ENGINE_STACK: usize = 32 << 20;

/// Run all trials of `cfg` in parallel (rayon), calling `progress` once per
/// finished trial (from worker threads). Trials come back in index order.
///
/// When the fixed engine runs, the trials run on a pool of their own with
/// [`FIXED_ENGINE_STACK`] per thread, as many threads as the current pool.
///
/// # Errors
/// When that pool cannot be started.
pub fn run(
    cfg: &McConfig,
    progress: &(dyn Fn() + Sync),
) -> Result<Vec<Trial>, rayon::ThreadPoolBuildError> {
    let go = || {
        (0..cfg.trials)
            .into_par_iter()
            .map(|k| {
                let t = run_trial(cfg, k);
                progress();
                t
            })
            .collect()
    };
    if !cfg.runs(Engine::Fixed) {
        return Ok(go());
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(rayon::current_num_threads())
        .stack_size(FIXED_ENGINE_STACK)
        .build()?;
    // Each worker builds its pipeline once, before the clock runs (as a
    // camera does before its first frame): the timings are the pipeline's
    // work on a window, not the set-up of its state.
    let side = cfg.window_side();
    let blank = Gray8::filled(side, side, 128);
    pool.broadcast(|_| {
        let _ = estimate_frame_fixed(&blank, cfg.d_min, cfg.d_max, cfg.max_estimates);
    });
    Ok(pool.install(go))
}

/// Run `f` on a thread of [`FIXED_ENGINE_STACK`] and wait for it.
///
/// # Errors
/// When the thread cannot be started.
///
/// # Panics
/// Re-raises a panic of `f`.
pub fn on_fixed_engine_stack<R: Send>(f: impl FnOnce() -> R + Send) -> std::io::Result<R> {
    std::thread::scope(|s| {
        let h = std::thread::Builder::new()
            .name("quadmark-fixed".into())
            .stack_size(FIXED_ENGINE_STACK)
            .spawn_scoped(s, f)?;
        Ok(h.join().unwrap_or_else(|e| std::panic::resume_unwind(e)))
    })
}

/// The step names of all traces, in trace order (a name first seen in a later
/// trial is placed after its predecessor there), then [`FINAL_STEP`]. Only
/// [`FINAL_STEP`] for the fixed engine.
pub fn step_names(trials: &[Trial]) -> Vec<String> {
    let mut names: Vec<String> = Vec::new();
    for t in trials {
        let mut after: Option<usize> = None;
        for s in t.trace() {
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
    let est = t.estimate()?;
    let trace = t.trace();
    let mut last: Option<(&Params, f64)> = None;
    let mut out = Vec::with_capacity(names.len());
    for name in names {
        let state = if name == FINAL_STEP {
            Some((&est.params, est.l2))
        } else {
            trace
                .iter()
                .find(|s| s.step == *name)
                .map(|s| (&s.params, s.l2))
                .or(last)
        };
        // A step before the trace's first (not expected): use the first snapshot.
        let (p, l2) = state
            .or_else(|| trace.first().map(|s| (&s.params, s.l2)))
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
    /// The engine under test.
    pub engine: Engine,
    /// Trials run.
    pub trials: usize,
    /// Trials with an estimate.
    pub estimated: usize,
    /// Float engine: trials where the detector found nothing.
    pub detector_misses: usize,
    /// Float engine: trials where `estimate_at` returned `None`.
    pub rejected: usize,
    /// Fixed engine: trials where the pipeline reported no marker (its
    /// detector's misses and its rejections together).
    pub no_estimate: usize,
    /// Fixed engine: of [`Report::no_estimate`], the trials whose pipeline
    /// found no candidate at all (by its own counters).
    pub no_estimate_no_candidate: usize,
    /// Fixed engine: trials where the pipeline refused the window.
    pub engine_errors: usize,
    /// Estimated trials without a `std`.
    pub std_missing: usize,
    /// Estimated trials whose CRLB is undefined (excluded from the CRLB ratios).
    pub crlb_missing: usize,
    /// Distance of the float detector's chosen candidate from the true
    /// centre, px (trials where the float engine ran and found one).
    pub candidate_offset: Option<Summary>,
    /// Per-step statistics, in step order, [`FINAL_STEP`] last.
    pub steps: Vec<StepStats>,
    /// Final-step uncertainty calibration for `x`, `y`, `theta_deg`, `d`.
    pub calibration: Vec<Calibration>,
    /// Whether the float engine's `estimate_at` ran with a trace.
    pub float_traced: bool,
    /// Float `estimate_at` wall time per marker, milliseconds (trials with a
    /// candidate).
    pub estimate_ms: Option<Summary>,
    /// Float detector wall time per window, milliseconds.
    pub detect_ms: Option<Summary>,
    /// Float engine per window (detector + `estimate_at`), milliseconds.
    pub float_ms: Option<Summary>,
    /// Fixed engine per window (`estimate_frame_fixed`), milliseconds.
    pub fixed_ms: Option<Summary>,
    /// Fixed engine per candidate it estimated (window time over the
    /// candidates estimated in it, windows with at least one), milliseconds.
    pub fixed_per_candidate_ms: Option<Summary>,
    /// Mean CRLB figures over the estimated trials.
    pub crlb: Option<CrlbMeans>,
    /// The fixed-vs-float agreement, when both engines ran.
    pub comparison: Option<Comparison>,
}

/// One engine's final errors over a set of trials.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EngineFinal {
    /// The engine.
    pub engine: Engine,
    /// Trials aggregated.
    pub n: usize,
    /// Position error, px.
    pub pos: Option<Summary>,
    /// Rotation error, deg.
    pub rot: Option<Summary>,
    /// Relative scale error.
    pub scale: Option<Summary>,
    /// Trials with a scale error above [`GROSS_SCALE_ERROR`].
    pub scale_gross: usize,
    /// Mean position error over the mean CRLB-predicted one (same trials).
    pub crlb_ratio_pos: Option<f64>,
    /// Mean rotation error over the mean CRLB-predicted one (same trials).
    pub crlb_ratio_rot: Option<f64>,
    /// Mean scale error over the mean CRLB-predicted one (same trials).
    pub crlb_ratio_scale: Option<f64>,
}

/// One row of the fixed-vs-float agreement: a difference between the two
/// engines' final estimates over the trials both estimated.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AgreementRow {
    /// What is compared.
    pub quantity: &'static str,
    /// Its unit.
    pub unit: &'static str,
    /// Its distribution (`None`: no trial had it).
    pub summary: Option<Summary>,
}

/// The fixed engine against the float reference on the same images.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Comparison {
    /// Trials where both engines ran.
    pub trials: usize,
    /// Both estimated.
    pub both: usize,
    /// Only the fixed engine estimated.
    pub fixed_only: usize,
    /// Only the float engine estimated.
    pub float_only: usize,
    /// Neither estimated.
    pub neither: usize,
    /// `|fixed - float|` per quantity: centre distance (px), rotation (deg,
    /// folded into `[0, 90]`), diameter (px), then the same over the float
    /// estimate's reported std (`hypot(std x, std y)` for the centre).
    pub rows: Vec<AgreementRow>,
    /// Mean signed `fixed - float` of `x`, `y` (px), `theta` (deg, folded
    /// into `[-90, 90)`) and `d` (px).
    pub bias: Option<[f64; 4]>,
    /// Each engine's final errors over the trials both estimated (fixed first).
    pub engines: Vec<EngineFinal>,
}

fn crlb_mean(trials: &[&Trial], f: fn(&CrlbFigures) -> f64) -> Option<f64> {
    stats::mean(
        &trials
            .iter()
            .filter_map(|t| t.crlb.as_ref().map(f))
            .collect::<Vec<_>>(),
    )
}

/// `engine`'s final errors over `trials` (those without its estimate skipped).
pub fn engine_final(trials: &[&Trial], engine: Engine) -> EngineFinal {
    let with: Vec<(&Trial, &Estimate)> = trials
        .iter()
        .filter_map(|t| t.estimate_of(engine).map(|e| (*t, e)))
        .collect();
    let errs: Vec<PoseErrors> = with
        .iter()
        .map(|(t, e)| PoseErrors::between(&e.params, &t.truth))
        .collect();
    let ts: Vec<&Trial> = with.iter().map(|(t, _)| *t).collect();
    let pos: Vec<f64> = errs.iter().map(|e| e.pos_px).collect();
    let rot: Vec<f64> = errs.iter().map(|e| e.rot_deg).collect();
    let scale: Vec<f64> = errs.iter().map(|e| e.scale_rel).collect();
    EngineFinal {
        engine,
        n: with.len(),
        pos: Summary::of(&pos),
        rot: Summary::of(&rot),
        scale: Summary::of(&scale),
        scale_gross: scale.iter().filter(|&&e| e > GROSS_SCALE_ERROR).count(),
        crlb_ratio_pos: ratio(stats::mean(&pos), crlb_mean(&ts, |c| c.mean_pos_err)),
        crlb_ratio_rot: ratio(stats::mean(&rot), crlb_mean(&ts, |c| c.mean_rot_err_deg)),
        crlb_ratio_scale: ratio(stats::mean(&scale), crlb_mean(&ts, |c| c.mean_rel_d_err)),
    }
}

/// The fixed-vs-float agreement over the trials where both engines ran;
/// `None` when there is none.
pub fn compare(trials: &[Trial]) -> Option<Comparison> {
    let ran: Vec<&Trial> = trials
        .iter()
        .filter(|t| t.float.is_some() && t.fixed.is_some())
        .collect();
    if ran.is_empty() {
        return None;
    }
    let est = |t: &Trial| {
        (
            t.estimate_of(Engine::Fixed).is_some(),
            t.estimate_of(Engine::Float).is_some(),
        )
    };
    let count = |want: (bool, bool)| ran.iter().filter(|t| est(t) == want).count();
    let pairs: Vec<(&Trial, &Estimate, &Estimate)> = ran
        .iter()
        .filter_map(|t| {
            Some((
                *t,
                t.estimate_of(Engine::Fixed)?,
                t.estimate_of(Engine::Float)?,
            ))
        })
        .collect();
    let (mut dc, mut dt, mut dd) = (Vec::new(), Vec::new(), Vec::new());
    let (mut zc, mut zt, mut zd) = (Vec::new(), Vec::new(), Vec::new());
    let mut signed: [Vec<f64>; 4] = Default::default();
    for (_, a, b) in &pairs {
        let (p, q) = (&a.params.pose, &b.params.pose);
        let c = (p.x - q.x).hypot(p.y - q.y);
        let th = rotation_error_deg(p.theta_deg(), q.theta_deg());
        let d = (p.diameter() - q.diameter()).abs();
        dc.push(c);
        dt.push(th);
        dd.push(d);
        signed[0].push(p.x - q.x);
        signed[1].push(p.y - q.y);
        signed[2].push(signed_rotation_deg(p.theta_deg(), q.theta_deg()));
        signed[3].push(p.diameter() - q.diameter());
        if let Some(s) = b.std {
            let sc = s.x.hypot(s.y);
            for (v, x, sd) in [
                (&mut zc, c, sc),
                (&mut zt, th, s.theta_deg),
                (&mut zd, d, s.d),
            ] {
                if sd > 0.0 && sd.is_finite() {
                    v.push(x / sd);
                }
            }
        }
    }
    let row = |quantity, unit, v: &[f64]| AgreementRow {
        quantity,
        unit,
        summary: Summary::of(v),
    };
    let bias = (|| {
        Some([
            stats::mean(&signed[0])?,
            stats::mean(&signed[1])?,
            stats::mean(&signed[2])?,
            stats::mean(&signed[3])?,
        ])
    })();
    let both: Vec<&Trial> = pairs.iter().map(|(t, _, _)| *t).collect();
    Some(Comparison {
        trials: ran.len(),
        both: pairs.len(),
        fixed_only: count((true, false)),
        float_only: count((false, true)),
        neither: count((false, false)),
        rows: vec![
            row("centre distance", "px", &dc),
            row("rotation", "deg", &dt),
            row("diameter", "px", &dd),
            row("centre distance / hypot(std x, std y)", "float std", &zc),
            row("rotation / std theta", "float std", &zt),
            row("diameter / std d", "float std", &zd),
        ],
        bias,
        engines: vec![
            engine_final(&both, Engine::Fixed),
            engine_final(&both, Engine::Float),
        ],
    })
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

/// Aggregate trials into a [`Report`] (about the engine of the first trial;
/// a run has one).
pub fn aggregate(trials: &[Trial]) -> Report {
    let engine = trials.first().map_or(Engine::Float, |t| t.engine);
    let ok: Vec<&Trial> = trials.iter().filter(|t| t.estimate().is_some()).collect();
    let count = |o: Outcome| trials.iter().filter(|t| t.outcome() == o).count();
    let crlb_pos = crlb_mean(&ok, |c| c.mean_pos_err);
    let crlb_rot = crlb_mean(&ok, |c| c.mean_rot_err_deg);
    let crlb_scale = crlb_mean(&ok, |c| c.mean_rel_d_err);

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
                .filter_map(|t| t.estimate().and_then(|e| pick(t, e)))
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

    let floats: Vec<&FloatRun> = trials.iter().filter_map(|t| t.float.as_ref()).collect();
    let fixeds: Vec<&FixedRun> = trials.iter().filter_map(|t| t.fixed.as_ref()).collect();
    let est_ms: Vec<f64> = floats
        .iter()
        .filter(|f| f.candidate.is_some())
        .map(|f| 1e3 * f.estimate_s)
        .collect();
    let det_ms: Vec<f64> = floats.iter().map(|f| 1e3 * f.detect_s).collect();
    let float_ms: Vec<f64> = trials
        .iter()
        .filter_map(|t| t.engine_s(Engine::Float))
        .map(|s| 1e3 * s)
        .collect();
    let fixed_ms: Vec<f64> = fixeds.iter().map(|f| 1e3 * f.s).collect();
    let fixed_per_candidate_ms: Vec<f64> = fixeds
        .iter()
        .filter(|f| f.counts.estimated > 0)
        .map(|f| 1e3 * f.s / f64::from(f.counts.estimated))
        .collect();
    let offsets: Vec<f64> = trials
        .iter()
        .filter_map(|t| {
            let (x, y) = t.float.as_ref()?.candidate?;
            Some((x - t.truth.pose.x).hypot(y - t.truth.pose.y))
        })
        .collect();
    let crlb = (|| {
        Some(CrlbMeans {
            std_x: crlb_mean(&ok, |c| c.std_x)?,
            std_y: crlb_mean(&ok, |c| c.std_y)?,
            std_theta_deg: crlb_mean(&ok, |c| c.std_theta_deg)?,
            std_d: crlb_mean(&ok, |c| c.std_d)?,
            mean_pos_err: crlb_pos?,
            mean_rot_err_deg: crlb_rot?,
            mean_rel_d_err: crlb_scale?,
        })
    })();
    let no_estimate_no_candidate = trials
        .iter()
        .filter(|t| t.outcome() == Outcome::NoEstimate)
        .filter_map(|t| t.fixed.as_ref())
        .filter(|f| f.error.is_none() && f.counts.candidates() == 0)
        .count();
    Report {
        engine,
        trials: trials.len(),
        estimated: ok.len(),
        detector_misses: count(Outcome::DetectorMiss),
        rejected: count(Outcome::Rejected),
        no_estimate: count(Outcome::NoEstimate),
        no_estimate_no_candidate,
        engine_errors: fixeds.iter().filter(|f| f.error.is_some()).count(),
        std_missing: ok
            .iter()
            .filter(|t| t.estimate().is_some_and(|e| e.std.is_none()))
            .count(),
        crlb_missing: ok.iter().filter(|t| t.crlb.is_none()).count(),
        candidate_offset: Summary::of(&offsets),
        steps,
        calibration,
        float_traced: floats.iter().any(|f| f.traced),
        estimate_ms: Summary::of(&est_ms),
        detect_ms: Summary::of(&det_ms),
        float_ms: Summary::of(&float_ms),
        fixed_ms: Summary::of(&fixed_ms),
        fixed_per_candidate_ms: Summary::of(&fixed_per_candidate_ms),
        crlb,
        comparison: compare(trials),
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
        EstimateRecord {
            // The MARKER.md §5 record, as `quadmark detect` writes it.
            marker: quadmark_host::report::marker_record(e),
            d: e.params.pose.diameter(),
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
    /// The engine under test.
    pub engine: Engine,
    /// How the engine under test ended.
    pub outcome: Outcome,
    /// Window side, px.
    pub window: usize,
    /// The drawn marker.
    pub truth: TruthMarker,
    /// True diameter, px.
    pub truth_d: f64,
    /// Float detector candidates in the window (`None`: the float engine did
    /// not run).
    pub n_candidates: Option<usize>,
    /// The float candidate the float estimate started from, `[x, y]`.
    pub candidate: Option<[f64; 2]>,
    /// The estimate of the engine under test.
    pub estimate: Option<EstimateRecord>,
    /// The other engine's estimate, when both ran.
    pub other_estimate: Option<EstimateRecord>,
    /// Cramér–Rao figures of the truth.
    pub crlb: Option<CrlbFigures>,
    /// Each traced step's `l2` and errors, in trace order, then `final`
    /// (only `final` for the fixed engine).
    pub steps: Vec<StepRecord>,
    /// Float detector wall time, ms.
    pub detect_ms: Option<f64>,
    /// Float `estimate_at` wall time, ms.
    pub estimate_ms: Option<f64>,
    /// Fixed pipeline wall time on the window, ms.
    pub fixed_ms: Option<f64>,
    /// The fixed pipeline's counters.
    pub fixed_counts: Option<FixedCounts>,
    /// Why the fixed pipeline refused the window.
    pub fixed_error: Option<String>,
}

impl TrialRecord {
    /// The record of a trial.
    pub fn from_trial(t: &Trial) -> Self {
        let mut steps: Vec<StepRecord> = t
            .trace()
            .iter()
            .map(|s| StepRecord {
                step: s.step.clone(),
                l2: s.l2,
                err: PoseErrors::between(&s.params, &t.truth),
            })
            .collect();
        if let Some(e) = t.estimate() {
            steps.push(StepRecord {
                step: FINAL_STEP.into(),
                l2: e.l2,
                err: PoseErrors::between(&e.params, &t.truth),
            });
        }
        let both = t.float.is_some() && t.fixed.is_some();
        TrialRecord {
            trial: t.index,
            engine: t.engine,
            outcome: t.outcome(),
            window: t.window,
            truth: TruthMarker::from_params(&t.truth),
            truth_d: t.truth.pose.diameter(),
            n_candidates: t.float.as_ref().map(|f| f.n_candidates),
            candidate: t
                .float
                .as_ref()
                .and_then(|f| f.candidate)
                .map(|(x, y)| [x, y]),
            estimate: t.estimate().map(EstimateRecord::from_estimate),
            other_estimate: both
                .then(|| t.estimate_of(t.engine.other()))
                .flatten()
                .map(EstimateRecord::from_estimate),
            crlb: t.crlb,
            steps,
            detect_ms: t.float.as_ref().map(|f| 1e3 * f.detect_s),
            estimate_ms: t.float.as_ref().map(|f| 1e3 * f.estimate_s),
            fixed_ms: t.fixed.as_ref().map(|f| 1e3 * f.s),
            fixed_counts: t.fixed.as_ref().map(|f| f.counts),
            fixed_error: t.fixed.as_ref().and_then(|f| f.error.clone()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use quadmark_host::reference::crlb::PoseStd;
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

    fn est(p: Params) -> Estimate {
        Estimate {
            params: p,
            l2: 1.0,
            std: None,
            n_pixels: 100,
            r2: 0.9,
            blur_px: None,
        }
    }

    fn trial(trace: Vec<StepSnapshot>, est_p: Option<Params>) -> Trial {
        let truth = params(10.0, 30.0, 40.0);
        Trial {
            index: 0,
            window: 64,
            truth,
            engine: Engine::Float,
            crlb: Some(CrlbFigures {
                std_x: 0.1,
                std_y: 0.1,
                std_theta_deg: 0.2,
                std_d: 0.1,
                mean_pos_err: 0.125,
                mean_rot_err_deg: 0.16,
                mean_rel_d_err: 0.002,
            }),
            float: Some(FloatRun {
                n_candidates: 1,
                candidate: Some((10.0, 0.0)),
                estimate: est_p.map(est),
                traced: true,
                trace,
                detect_s: 0.001,
                estimate_s: 0.01,
            }),
            fixed: None,
        }
    }

    /// A fixed-engine trial: `fixed` its estimate (`candidates` pipeline
    /// candidates), `float` the compared reference's.
    fn fixed_trial(fixed: Option<Params>, candidates: u16, float: Option<Params>) -> Trial {
        let mut t = trial(vec![], float);
        t.engine = Engine::Fixed;
        if let Some(f) = t.float.as_mut() {
            f.traced = false;
            if let Some(e) = f.estimate.as_mut() {
                e.std = Some(PoseStd {
                    x: 0.03,
                    y: 0.04,
                    theta_deg: 0.5,
                    d: 0.2,
                });
            }
        }
        t.fixed = Some(FixedRun {
            estimate: fixed.map(est),
            counts: FixedCounts {
                estimated: candidates,
                rejected: candidates - u16::from(fixed.is_some()),
                reported: u16::from(fixed.is_some()),
                ..FixedCounts::default()
            },
            error: None,
            s: 0.002,
        });
        t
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
        if let Some(f) = miss.float.as_mut() {
            f.candidate = None;
        }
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

    #[test]
    fn fixed_engine_has_one_step_and_counts_no_estimates() {
        let truth = params(10.0, 30.0, 40.0);
        let a = fixed_trial(
            Some(params(10.3, 31.0, 40.4)),
            1,
            Some(params(10.0, 30.0, 40.0)),
        );
        let b = fixed_trial(Some(params(10.1, 29.0, 39.6)), 2, None);
        let rejected = fixed_trial(None, 1, Some(truth));
        let missed = fixed_trial(None, 0, None);
        let names = step_names(&[a.clone(), b.clone()]);
        assert_eq!(names, [FINAL_STEP]);
        assert_eq!(rejected.outcome(), Outcome::NoEstimate);
        assert_eq!(a.outcome(), Outcome::Estimated);
        let r = aggregate(&[a, b, rejected, missed]);
        assert_eq!(r.engine, Engine::Fixed);
        assert_eq!(
            (r.estimated, r.no_estimate, r.detector_misses, r.rejected),
            (2, 2, 0, 0)
        );
        assert_eq!(r.no_estimate_no_candidate, 1);
        assert_eq!(r.steps.len(), 1);
        assert_eq!(r.steps[0].step, FINAL_STEP);
        assert!((r.steps[0].pos.unwrap().mean - 0.2).abs() < 1e-12);
        assert!(!r.float_traced);
        assert_eq!(r.fixed_ms.unwrap().n, 4);
        assert_eq!(r.float_ms.unwrap().n, 4);

        let c = r.comparison.unwrap();
        assert_eq!(
            (c.trials, c.both, c.fixed_only, c.float_only, c.neither),
            (4, 1, 1, 1, 1)
        );
        let row = |q: &str| {
            c.rows
                .iter()
                .find(|r| r.quantity == q)
                .unwrap()
                .summary
                .unwrap()
        };
        assert!((row("centre distance").max - 0.3).abs() < 1e-12);
        assert!((row("rotation").median - 1.0).abs() < 1e-9);
        assert!((row("diameter").p99 - 0.4).abs() < 1e-9);
        // hypot(0.03, 0.04) = 0.05: 0.3 px is 6 std.
        assert!((row("centre distance / hypot(std x, std y)").max - 6.0).abs() < 1e-9);
        assert!((row("rotation / std theta").max - 2.0).abs() < 1e-9);
        assert!((row("diameter / std d").max - 2.0).abs() < 1e-9);
        let bias = c.bias.unwrap();
        assert!((bias[0] - 0.3).abs() < 1e-12 && bias[1].abs() < 1e-12);
        assert!((bias[2] - 1.0).abs() < 1e-9 && (bias[3] - 0.4).abs() < 1e-9);
        assert_eq!(c.engines[0].engine, Engine::Fixed);
        assert_eq!((c.engines[0].n, c.engines[1].n), (1, 1));
        assert!((c.engines[0].crlb_ratio_pos.unwrap() - 2.4).abs() < 1e-9);
        assert_eq!(c.engines[1].pos.unwrap().max, 0.0);
    }

    #[test]
    fn no_comparison_without_both_engines() {
        let t = trial(vec![], Some(params(10.0, 30.0, 40.0)));
        assert!(aggregate(&[t]).comparison.is_none());
    }
}
