//! `quadmark check SOURCE`: the fixed-point engine against the f64
//! reference on the same frames (see `quadmark_host::compare`).

use crate::{emit, Engine, ThresholdArgs};
use anyhow::{Context, Result};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use quadmark_host::compare::{self, CheckSummary, FrameComparison, Tolerances};
use quadmark_host::gray::Gray8;
use quadmark_host::latency::Summary;
use quadmark_host::reference::model::Params;
use quadmark_host::source::{self, FrameSource};
use rayon::prelude::*;
use std::fmt::Write as _;
use std::io::{self, IsTerminal};
use std::process::ExitCode;
use std::time::{Duration, Instant};

/// Exit status when the engines differ beyond the tolerances.
pub const EXIT_OUT_OF_TOLERANCE: u8 = 3;

/// Frames read ahead per worker thread, then estimated in parallel.
const FRAMES_PER_JOB: usize = 4;

/// Arguments of `quadmark check`.
#[derive(Debug, Args)]
pub struct CheckArgs {
    /// Smallest marker diameter to look for, pixels [default: 16; for a
    /// synthetic source 0.8 times its dmin].
    #[arg(long, value_name = "PX")]
    pub d_min: Option<f64>,
    /// Largest marker diameter to look for, pixels (the fixed engine's buffers
    /// cover up to 96) [default: 96; for a synthetic source 1.2 times its dmax].
    #[arg(long, value_name = "PX")]
    pub d_max: Option<f64>,
    #[command(flatten)]
    pub threshold: ThresholdArgs,
    /// Stop after N frames.
    #[arg(long, value_name = "N")]
    pub frames: Option<u64>,
    /// Tolerance on the p99 of the centre difference hypot(dx, dy), pixels
    /// (the Monte Carlo measures p99 0.0088 px at sigma 0.2).
    #[arg(long, default_value_t = compare::TOL_POSITION_PX, value_name = "PX")]
    pub tol_pos: f64,
    /// Tolerance on the p99 of |dtheta| (modulo 180), degrees (measured 0.106).
    #[arg(long, default_value_t = compare::TOL_THETA_DEG, value_name = "DEG")]
    pub tol_theta: f64,
    /// Tolerance on the p99 of |dd|, the diameter difference, pixels (measured 0.013).
    #[arg(long, default_value_t = compare::TOL_DIAMETER_PX, value_name = "PX")]
    pub tol_d: f64,
    /// Largest share of markers that only one engine finds (0.01 = 1 %).
    #[arg(long, default_value_t = compare::TOL_MISSING_FRACTION, value_name = "FRACTION")]
    pub tol_missing: f64,
    /// Frames estimated at the same time (default: the number of CPUs).
    #[arg(long, value_name = "N")]
    pub jobs: Option<usize>,
    /// The frame source, as for `stream`: FILE.pgm, a folder, FILE.y4m,
    /// `synthetic[:N][,key=value...]` (its ground truth is compared too), /dev/videoN.
    #[arg(value_name = "SOURCE")]
    pub source: String,
}

/// One frame read, waiting to be estimated.
struct Pending {
    name: String,
    image: Gray8,
    truth: Option<Vec<Params>>,
}

/// One frame estimated by both engines.
struct Done {
    cmp: FrameComparison,
    fixed_time: Duration,
    float_time: Duration,
}

fn estimate(p: &Pending, d_min: f64, d_max: f64, th: &ThresholdArgs) -> Result<Done, String> {
    let t0 = Instant::now();
    let fixed = Engine::Fixed.run(&p.image, d_min, d_max, th)?;
    let t1 = Instant::now();
    let float = Engine::Float.run(&p.image, d_min, d_max, th)?;
    let t2 = Instant::now();
    let mut cmp = compare::compare(&p.name, &fixed, &float);
    cmp.truth = p
        .truth
        .as_ref()
        .map(|t| compare::against_truth(&fixed, &float, t));
    Ok(Done {
        cmp,
        fixed_time: t1 - t0,
        float_time: t2 - t1,
    })
}

fn tolerances(args: &CheckArgs) -> Tolerances {
    for (name, v) in [
        ("--tol-pos", args.tol_pos),
        ("--tol-theta", args.tol_theta),
        ("--tol-d", args.tol_d),
        ("--tol-missing", args.tol_missing),
    ] {
        if !(v.is_finite() && v >= 0.0) {
            crate::usage_error(format!("{name} must be a finite number >= 0, got {v}"));
        }
    }
    Tolerances {
        position_px: args.tol_pos,
        theta_deg: args.tol_theta,
        diameter_px: args.tol_d,
        missing_fraction: args.tol_missing,
    }
}

fn progress(limit: Option<u64>) -> ProgressBar {
    if !io::stderr().is_terminal() {
        return ProgressBar::hidden();
    }
    let (bar, template) = match limit {
        Some(n) => (
            ProgressBar::new(n),
            "{bar:30} {pos}/{len} frames, {elapsed} {wide_msg}",
        ),
        None => (
            ProgressBar::no_length(),
            "{pos} frames, {elapsed} {wide_msg}",
        ),
    };
    if let Ok(style) = ProgressStyle::with_template(template) {
        bar.set_style(style);
    }
    bar
}

/// Run `quadmark check`.
pub fn run(args: &CheckArgs) -> Result<ExitCode> {
    let (d_min, d_max) = super::diameters(&args.source, args.d_min, args.d_max, (16.0, 96.0));
    let tol = tolerances(args);
    let jobs = args
        .jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .max(1);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(jobs)
        .build()
        .context("cannot start the worker threads")?;
    let mut src = source::open(&args.source)?;
    eprintln!(
        "check: {}; diameters {d_min}..{d_max} px, {jobs} jobs",
        src.describe()
    );
    let started = Instant::now();
    let bar = progress(args.frames);
    let mut out = io::stdout().lock();
    let mut frames: Vec<FrameComparison> = Vec::new();
    let (mut fixed_time, mut float_time) = (Duration::ZERO, Duration::ZERO);
    let mut failure: Option<String> = None;
    let limit = args.frames.unwrap_or(u64::MAX);
    let mut read = 0u64;
    let mut open = true;
    while open && failure.is_none() && read < limit {
        let mut batch = Vec::new();
        while batch.len() < jobs * FRAMES_PER_JOB && read < limit {
            match src.next_frame() {
                Ok(Some(f)) => {
                    read += 1;
                    let truth = src.truth(f.sequence);
                    batch.push(Pending {
                        name: f.name,
                        image: f.image,
                        truth,
                    });
                }
                Ok(None) => {
                    open = false;
                    break;
                }
                Err(e) => {
                    failure = Some(format!("the source failed after {read} frames: {e}"));
                    break;
                }
            }
        }
        let results: Vec<Result<Done, String>> = pool.install(|| {
            batch
                .par_iter()
                .map(|p| estimate(p, d_min, d_max, &args.threshold))
                .collect()
        });
        for (p, r) in batch.iter().zip(results) {
            match r {
                Ok(d) => {
                    fixed_time += d.fixed_time;
                    float_time += d.float_time;
                    let line =
                        serde_json::to_string(&d.cmp).context("cannot encode a JSON line")?;
                    if !bar.suspend(|| emit(&mut out, &line))? {
                        open = false;
                    }
                    frames.push(d.cmp);
                    bar.inc(1);
                }
                Err(e) => {
                    failure.get_or_insert(format!("{}: {e}", p.name));
                    break;
                }
            }
        }
    }
    bar.finish_and_clear();
    let summary = CheckSummary::of(&frames);
    let violations = summary.violations(&tol);
    eprint!(
        "{}",
        report_text(
            &summary,
            &tol,
            &frames,
            started.elapsed(),
            fixed_time,
            float_time,
            jobs
        )
    );
    if let Some(why) = failure {
        eprintln!("quadmark: error: {why}");
        eprintln!(
            "quadmark: the comparisons of the {} frames before are on stdout",
            frames.len()
        );
        return Ok(ExitCode::FAILURE);
    }
    if violations.is_empty() {
        eprintln!("check: PASS (within the tolerances)");
        Ok(ExitCode::SUCCESS)
    } else {
        for v in &violations {
            eprintln!("check: FAIL: {v}");
        }
        Ok(ExitCode::from(EXIT_OUT_OF_TOLERANCE))
    }
}

/// The human summary of a check run.
fn report_text(
    s: &CheckSummary,
    tol: &Tolerances,
    frames: &[FrameComparison],
    wall: Duration,
    fixed_time: Duration,
    float_time: Duration,
    jobs: usize,
) -> String {
    let mut t = String::new();
    let _ = writeln!(
        t,
        "check: {} frames, {} markers found by both engines, {} by the fixed engine only, {} by the float engine only ({:.2} %, tolerance {} %)",
        s.frames,
        s.pairs,
        s.only_fixed,
        s.only_float,
        100.0 * s.missing_fraction,
        100.0 * tol.missing_fraction
    );
    let _ = writeln!(
        t,
        "  fixed - float        p50        p99        max   tolerance on p99"
    );
    let row = |t: &mut String, name: &str, v: &Summary, limit: Option<f64>| {
        let _ = write!(
            t,
            "  {name:<14} {:10.5} {:10.5} {:10.5}",
            v.p50, v.p99, v.max
        );
        if let Some(l) = limit {
            let _ = write!(t, "   {l}");
        }
        t.push('\n');
    };
    row(&mut t, "|dx| px", &s.dx, None);
    row(&mut t, "|dy| px", &s.dy, None);
    row(&mut t, "|dpos| px", &s.dpos, Some(tol.position_px));
    row(&mut t, "|dtheta| deg", &s.dtheta_deg, Some(tol.theta_deg));
    row(&mut t, "|dd| px", &s.dd, Some(tol.diameter_px));
    let truths: Vec<_> = frames.iter().filter_map(|f| f.truth.as_ref()).collect();
    if !truths.is_empty() {
        let n: usize = truths.iter().map(|c| c.markers).sum();
        for (name, errs, missed) in [
            (
                "fixed",
                Summary::of(
                    truths
                        .iter()
                        .flat_map(|c| c.fixed_errors_px.iter().copied()),
                ),
                truths.iter().map(|c| c.fixed_missed).sum::<usize>(),
            ),
            (
                "float",
                Summary::of(
                    truths
                        .iter()
                        .flat_map(|c| c.float_errors_px.iter().copied()),
                ),
                truths.iter().map(|c| c.float_missed).sum::<usize>(),
            ),
        ] {
            let _ = writeln!(
                t,
                "  {name} vs truth: {missed} of {n} true markers missed; centre error p50 {:.4} p99 {:.4} max {:.4} px",
                errs.p50, errs.p99, errs.max
            );
        }
    }
    let per = |d: Duration| d.as_secs_f64() / s.frames.max(1) as f64;
    let _ = writeln!(
        t,
        "  time: {:.1} s wall with {jobs} jobs; per frame, one core: fixed {:.3} s, float {:.3} s{}",
        wall.as_secs_f64(),
        per(fixed_time),
        per(float_time),
        if cfg!(debug_assertions) {
            " (debug build: use --release for real timings)"
        } else {
            ""
        }
    );
    t
}
