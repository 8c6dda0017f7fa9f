//! `quadmark-montecarlo`: the seed paper's Monte Carlo test (§7, Figs 14–19)
//! on the f64 reference estimator (`--engine float`) or the fixed-point
//! firmware pipeline (`--engine fixed`, always compared with the reference on
//! the same images). Prints the summary tables and writes `summary.md`,
//! `trials.jsonl`, `report.json` and SVG figures into `--out`.

use anyhow::{ensure, Context, Result};
use clap::Parser;
use indicatif::{ProgressBar, ProgressStyle};
use quadmark_host::reference::estimator::EstimatorConfig;
use quadmark_tools::montecarlo::{run, Engine, McConfig};
use quadmark_tools::output::write_run;
use std::path::PathBuf;
use std::time::Instant;

/// Monte Carlo accuracy test of the estimators (seed paper §7).
#[derive(Debug, Parser)]
#[command(version, about)]
struct Args {
    /// Number of trials (the paper: 600).
    #[arg(long, default_value_t = 600)]
    trials: usize,
    /// Noise standard deviation before the contrast curve (the paper: 0.2).
    #[arg(long, default_value_t = 0.2)]
    sigma: f64,
    /// Smallest marker diameter, pixels.
    #[arg(long, default_value_t = 24.0)]
    d_min: f64,
    /// Largest marker diameter, pixels.
    #[arg(long, default_value_t = 48.0)]
    d_max: f64,
    /// Master seed (trial k uses ChaCha8 stream k of it).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Output directory.
    #[arg(long, default_value = "mc-out")]
    out: PathBuf,
    /// Interleaved gradient + evolution passes (default: the estimator's; the paper: 10).
    #[arg(long)]
    passes: Option<usize>,
    /// Largest foreshortening: sy/sx drawn from [1 - aniso, 1] (the paper: 0).
    #[arg(long, default_value_t = 0.0)]
    aniso: f64,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// The engine under test: the f64 reference or the fixed-point firmware
    /// pipeline (which has no step trace: only the final step is reported).
    #[arg(long, value_enum, default_value_t = Engine::Float)]
    engine: Engine,
    /// Also run the other engine on every image and report the fixed-vs-float
    /// agreement (always on with --engine fixed).
    #[arg(long)]
    compare: bool,
    /// Most estimates the fixed pipeline makes per window.
    #[arg(long, default_value_t = 8)]
    max_estimates: u16,
}

fn main() -> Result<()> {
    let args = Args::parse();
    ensure!(args.trials > 0, "--trials must be at least 1");
    ensure!(
        args.sigma >= 0.0 && args.sigma.is_finite(),
        "--sigma must be >= 0, got {}",
        args.sigma
    );
    ensure!(
        args.d_min > 0.0 && args.d_max >= args.d_min,
        "need 0 < --d-min <= --d-max, got {} and {}",
        args.d_min,
        args.d_max
    );
    ensure!(
        (0.0..1.0).contains(&args.aniso),
        "--aniso must be in [0, 1), got {}",
        args.aniso
    );
    if let Some(n) = args.threads {
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build_global()
            .context("cannot start the worker threads")?;
    }
    ensure!(args.max_estimates > 0, "--max-estimates must be at least 1");
    let mut estimator = EstimatorConfig::for_diameters(args.d_min, args.d_max);
    if let Some(k) = args.passes {
        estimator.refine.passes = k;
    }
    let cfg = McConfig {
        trials: args.trials,
        sigma: args.sigma,
        d_min: args.d_min,
        d_max: args.d_max,
        aniso: args.aniso,
        seed: args.seed,
        estimator,
        engine: args.engine,
        compare: args.compare || args.engine == Engine::Fixed,
        max_estimates: args.max_estimates,
    };
    cfg.check().with_context(|| {
        format!(
            "fixed-point engine, diameters {}..{} px",
            cfg.d_min, cfg.d_max
        )
    })?;
    let command = std::env::args().collect::<Vec<_>>().join(" ");

    let bar = ProgressBar::new(cfg.trials as u64);
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:40}] {pos}/{len} trials, eta {eta}")
            .context("progress bar template")?
            .progress_chars("=> "),
    );
    let t0 = Instant::now();
    let trials = run(&cfg, &|| bar.inc(1)).context("cannot start the worker threads")?;
    bar.finish_and_clear();
    let wall = t0.elapsed().as_secs_f64();

    let w = write_run(&args.out, &cfg, &trials, &command)?;
    println!("{}", w.summary);
    println!(
        "Wall time {wall:.1} s for {} trials on {} threads; wrote {} files into {}",
        cfg.trials,
        rayon::current_num_threads(),
        w.files.len(),
        args.out.display()
    );
    Ok(())
}
