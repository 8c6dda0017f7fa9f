//! `quadmark`: find four-sector markers in 8-bit PGM images and report their
//! sub-pixel poses, as JSON lines (MARKER.md §5) or as a text table.
//!
//! Machine output goes to stdout, human messages (errors, progress, the demo
//! summary) to stderr.

use anyhow::{Context, Result};
use clap::{Args, CommandFactory, Parser, Subcommand, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};
use quadmark_firmware::detect::{
    threshold_from_thousandths, Adaptive, DetectConfig as FixedDetectConfig,
};
use quadmark_host::fixed_engine;
use quadmark_host::gray::Gray8;
use quadmark_host::latency::FixedCounters;
use quadmark_host::output::{FrameRecord, MarkerRecord, TruthMarker, TruthRecord};
use quadmark_host::reference::detect::{AdaptiveThreshold, DetectConfig};
use quadmark_host::reference::estimator::{estimate_frame, EstimatorConfig};
use quadmark_host::reference::model::Pose;
use quadmark_host::{overlay, pgm, report, synth};
use std::collections::HashSet;
use std::io::{self, IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};

mod cli;

/// Exit status when at least one input could not be processed (the others were).
const EXIT_SOME_INPUTS_FAILED: u8 = 2;

/// Show a progress bar (on a terminal) from this many input files on.
const PROGRESS_MIN_FILES: usize = 4;

#[derive(Debug, Parser)]
#[command(
    name = "quadmark",
    version,
    about = "Sub-pixel pose estimation of four-sector circular markers",
    after_help = "Exit status: 0 all inputs processed, 1 fatal error, \
                  2 bad command line or some inputs could not be processed."
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Find markers in binary PGM (P5, 8-bit) images.
    ///
    /// Prints one line per image on stdout: a JSON object (MARKER.md §5) with
    /// --json, a short text table otherwise. A file that cannot be read is
    /// reported on stderr and skipped; the exit status is then 2.
    Detect(DetectArgs),
    /// Render a synthetic frame, find its markers and compare them with the truth.
    ///
    /// Writes demo.pgm, demo.truth.json, demo.json and demo.overlay.png into
    /// the output folder, prints the JSON line on stdout and a summary
    /// (found, missed, false positives, errors, time) on stderr.
    Demo(DemoArgs),
    /// Find markers in the frames of any source, live: one JSON line per frame
    ///
    /// Sources: FILE.pgm; a folder (its *.pgm files in name order); FILE.y4m
    /// (YUV4MPEG2, the luma plane); `synthetic[:N][,key=value...]` (moving
    /// markers: keys w, h, markers, dmin, dmax, sigma, seed, fps); and, in
    /// builds with the v4l2 feature, `/dev/videoN[,key=value...]`.
    ///
    /// Prints one JSON line per frame on stdout (MARKER.md §5, image = the
    /// frame's name) as soon as it is done, and about once a second a status
    /// line on stderr: frames, fps, capture-to-result latency p50/p99/max,
    /// dropped frames. --stats FILE writes per-frame timing (read, estimate,
    /// output, latency; the fixed engine's counters) and a histogram SVG.
    ///
    /// Bad input: every frame must have the size of the first; a frame of
    /// another size (a folder of mixed PGM sizes), a truncated or malformed
    /// file, or a device error stops the stream at that frame with an error
    /// naming it. The JSON lines of the frames before it are already on
    /// stdout (each line is flushed as it is written) and the stats file is
    /// still written; the exit status is then 1.
    #[command(verbatim_doc_comment)]
    Stream(cli::stream::StreamArgs),
    /// Run the fixed-point and the f64 engines on the same frames and compare
    ///
    /// Markers are paired by centre (within 0.35 of the f64 diameter). Prints
    /// one JSON line per frame on stdout: {"image", "fixed", "float",
    /// "pairs": [{"x", "y", "dx", "dy", "dtheta_deg", "dd"}], "only_fixed",
    /// "only_float", "truth" (synthetic sources: both engines against the
    /// ground truth)}, and a summary on stderr: p50/p99/max of |dx|, |dy|,
    /// |dpos| = hypot(dx, dy), |dtheta| (modulo 180 degrees), |dd|, and the
    /// markers only one engine found.
    ///
    /// Fails (exit status 3) when the p99 of |dpos|, |dtheta| or |dd| exceeds
    /// its tolerance (--tol-pos 0.02 px, --tol-theta 0.2 deg, --tol-d 0.03 px
    /// by default: about twice the p99 the 600-trial Monte Carlo measures at
    /// sigma 0.2, 0.0088 px, 0.106 deg, 0.013 px), when more than
    /// --tol-missing (1 %) of the markers are found by one engine only, or
    /// when no marker is found by both. Exit status 1 for a source or engine
    /// error (the frames before it are reported), 0 when the check passes.
    #[command(verbatim_doc_comment)]
    Check(cli::check::CheckArgs),
    /// Write a printable marker as SVG (exact millimetre size) and PNG (exact
    /// area-coverage rendering at the given dpi), quiet zone included.
    ///
    /// --diameter-mm is the outer diameter d of the black ring; both files are
    /// the square of side 1.3 d around the white quiet zone (MARKER.md §1).
    Marker(cli::marker::MarkerArgs),
}

/// The detector's threshold and sample radius, for both engines (`detect`,
/// `stream`, `check`).
#[derive(Debug, Clone, Copy, PartialEq, Args)]
pub(crate) struct ThresholdArgs {
    /// The detector's threshold on the ChESS response (intensity units, in
    /// steps of 0.001): the lowest the noise-following threshold goes, and
    /// its value until it has its samples (the first rows of a frame, and
    /// every row of a frame under about 100 px wide). Lower finds weaker
    /// (smaller, more blurred) markers for more clutter candidates: on 12
    /// markers of 16-24 px under a 2 px blur, 0.6 finds 9 and 0.4 12.
    #[arg(long, default_value_t = 0.4, value_name = "R")]
    pub threshold: f64,
    /// Keep the threshold at --threshold everywhere instead of raising it
    /// to 1.2 times the median response magnitude of the frame's rows so
    /// far (at most 2.0, or --threshold if higher).
    #[arg(long)]
    pub fixed_threshold: bool,
    /// Radius of the detector's circle of samples, pixels, 3 to 11 (default:
    /// half the smallest marker's sector-disk radius, round(0.175 * d-min),
    /// at least 3). Keep it at most a quarter of the smallest diameter: a
    /// circle larger than a marker's sector disk loses the marker. The
    /// default outer circle is dropped where it is not 2 px wider.
    #[arg(long, value_name = "PX")]
    pub detector_radius: Option<u16>,
    /// Radius of the detector's second, wider circle, pixels: 0 (none) or 3
    /// to 11 (default: round(0.3 * d-min) where that exceeds the radius by
    /// 2 or more, else none). A pixel's response is the larger of the two
    /// circles': the wide one still sees the sectors of a marker smeared by
    /// motion blur (up to about twice its radius) where the small one sees
    /// a blend, and the small one keeps the small markers. Under 8 px of
    /// motion blur, the default (circles of 4 and 6 px at d-min 20) finds
    /// 78 of 80 markers of 24-48 px where one circle finds 41.
    #[arg(long, value_name = "PX")]
    pub detector_outer_radius: Option<u16>,
}

/// Largest `--detector-radius`: the fixed engine's host build holds
/// `2 * 11 + 1` detector line buffers.
const MAX_DETECTOR_RADIUS: u16 = (fixed_engine::LINES as u16 - 1) / 2;

impl Default for ThresholdArgs {
    fn default() -> Self {
        ThresholdArgs {
            threshold: 0.4,
            fixed_threshold: false,
            detector_radius: None,
            detector_outer_radius: None,
        }
    }
}

impl ThresholdArgs {
    /// The threshold in thousandths, or an error naming the option.
    fn thousandths(&self) -> Result<u32, String> {
        let t = self.threshold;
        if !(t.is_finite() && (0.001..=1000.0).contains(&t)) {
            return Err(format!("--threshold {t}: must lie in 0.001..=1000"));
        }
        Ok((t * 1000.0).round() as u32)
    }

    /// The detector radius, if set, or an error naming the option.
    fn radius(&self) -> Result<Option<u16>, String> {
        match self.detector_radius {
            Some(r) if !(3..=MAX_DETECTOR_RADIUS).contains(&r) => Err(format!(
                "--detector-radius {r}: must lie in 3..={MAX_DETECTOR_RADIUS}"
            )),
            r => Ok(r),
        }
    }

    /// The outer radius, if set, or an error naming the option.
    fn outer_radius(&self) -> Result<Option<u16>, String> {
        match self.detector_outer_radius {
            Some(r) if r != 0 && !(3..=MAX_DETECTOR_RADIUS).contains(&r) => Err(format!(
                "--detector-outer-radius {r}: must be 0 or lie in 3..={MAX_DETECTOR_RADIUS}"
            )),
            r => Ok(r),
        }
    }

    /// Apply to the f64 reference's detector settings.
    fn apply_float(&self, cfg: &mut DetectConfig) -> Result<(), String> {
        let t = f64::from(self.thousandths()?) / 1000.0;
        if let Some(r) = self.radius()? {
            cfg.radius = usize::from(r);
            cfg.nms_radius = usize::from(r);
            // The default outer circle only where it is wider by 2 or more.
            if cfg.outer_radius <= cfg.radius + 1 {
                cfg.outer_radius = 0;
            }
        }
        if let Some(r) = self.outer_radius()? {
            cfg.outer_radius = usize::from(r);
        }
        cfg.threshold = t;
        cfg.adaptive = cfg
            .adaptive
            .filter(|_| !self.fixed_threshold)
            .map(|a| AdaptiveThreshold {
                floor: t,
                cap: a.cap.max(t),
                ..a
            });
        Ok(())
    }

    /// Apply to the firmware pipeline's detector settings.
    fn apply_fixed(&self, cfg: &mut FixedDetectConfig) -> Result<(), String> {
        let t = threshold_from_thousandths(self.thousandths()?);
        if let Some(r) = self.radius()? {
            cfg.radius = r;
            cfg.nms_radius = r;
            // The default outer circle only where it is wider by 2 or more.
            if cfg.outer_radius <= r.saturating_add(1) {
                cfg.outer_radius = 0;
            }
        }
        if let Some(r) = self.outer_radius()? {
            cfg.outer_radius = r;
        }
        cfg.threshold = t;
        cfg.adaptive = cfg
            .adaptive
            .filter(|_| !self.fixed_threshold)
            .map(|a| Adaptive {
                floor: t,
                cap: a.cap.max(t),
                ..a
            });
        Ok(())
    }
}

/// Which pose estimator to run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Engine {
    /// The f64 reference estimator (grid search, gradient and evolutionary refinement).
    Float,
    /// The fixed-point firmware pipeline (`quadmark-firmware`), fed row by row.
    Fixed,
}

impl Engine {
    /// Estimate every marker of `img` with diameters in `d_min..=d_max` pixels.
    ///
    /// # Errors
    /// The fixed-point engine refuses frames or diameter ranges its buffers
    /// do not cover; the message says which.
    fn run(
        self,
        img: &Gray8,
        d_min: f64,
        d_max: f64,
        th: &ThresholdArgs,
    ) -> Result<Vec<MarkerRecord>, String> {
        self.run_counted(img, d_min, d_max, th).map(|(m, _)| m)
    }

    /// As [`Engine::run`], with the fixed-point engine's counters.
    ///
    /// # Errors
    /// As [`Engine::run`].
    fn run_counted(
        self,
        img: &Gray8,
        d_min: f64,
        d_max: f64,
        th: &ThresholdArgs,
    ) -> Result<(Vec<MarkerRecord>, Option<FixedCounters>), String> {
        match self {
            Engine::Float => {
                let mut cfg = EstimatorConfig::for_diameters(d_min, d_max);
                th.apply_float(&mut cfg.detect)?;
                let m = estimate_frame(img, &cfg)
                    .iter()
                    .map(report::marker_record)
                    .collect();
                Ok((m, None))
            }
            Engine::Fixed => {
                th.thousandths()?;
                th.radius()?;
                th.outer_radius()?;
                let (est, stats) = fixed_engine::estimate_frame_fixed_with(
                    img,
                    d_min,
                    d_max,
                    fixed_engine::CANDIDATES as u16,
                    |cfg| {
                        // Checked above: cannot fail.
                        let _ = th.apply_fixed(&mut cfg.detect);
                    },
                )
                .map_err(|e| format!("fixed-point engine, diameters {d_min}..{d_max} px: {e}"))?;
                let m = est.iter().map(report::marker_record).collect();
                Ok((m, Some(FixedCounters::from(&stats))))
            }
        }
    }

    /// The engine's name on the command line.
    fn name(self) -> &'static str {
        match self {
            Engine::Float => "float",
            Engine::Fixed => "fixed",
        }
    }
}

#[derive(Debug, Args)]
struct DetectArgs {
    /// Print one JSON line per image (MARKER.md §5) instead of a text table.
    #[arg(long)]
    json: bool,
    /// The estimator.
    #[arg(long, value_enum, default_value_t = Engine::Fixed)]
    engine: Engine,
    /// Smallest marker diameter to look for, pixels.
    #[arg(long, default_value_t = 16.0, value_name = "PX")]
    d_min: f64,
    /// Largest marker diameter to look for, pixels.
    #[arg(long, default_value_t = 96.0, value_name = "PX")]
    d_max: f64,
    #[command(flatten)]
    threshold: ThresholdArgs,
    /// Also write an overlay PNG per image into DIR (created if missing), named STEM.overlay.png after the input.
    #[arg(long, value_name = "DIR")]
    overlay: Option<PathBuf>,
    /// Input images, binary PGM (P5, maxval 255).
    #[arg(required = true, value_name = "FILE")]
    files: Vec<PathBuf>,
}

#[derive(Debug, Args)]
struct DemoArgs {
    /// The estimator.
    #[arg(long, value_enum, default_value_t = Engine::Fixed)]
    engine: Engine,
    /// Seed of the synthetic frame (the same seed draws the same frame).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Folder for the frame, its truth, the result and the overlay (created if missing).
    #[arg(long, value_name = "DIR", default_value = "quadmark-demo")]
    out: PathBuf,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Detect(args) => detect(&args),
        Command::Demo(args) => demo(&args),
        Command::Stream(args) => cli::stream::run(&args),
        Command::Check(args) => cli::check::run(&args),
        Command::Marker(args) => cli::marker::run(&args),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("quadmark: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// Reject diameters the estimator cannot search, the way clap rejects bad values.
fn check_diameters(d_min: f64, d_max: f64) {
    if !(d_min.is_finite() && d_max.is_finite() && d_min > 0.0 && d_max >= d_min) {
        usage_error(format!("diameters must satisfy 0 < --d-min <= --d-max (finite), got --d-min {d_min} --d-max {d_max}"));
    }
}

/// Refuse a bad command-line value the way clap does (message, exit status 2).
fn usage_error(msg: String) -> ! {
    Cli::command()
        .error(clap::error::ErrorKind::ValueValidation, msg)
        .exit()
}

/// `Ok(false)` when stdout was closed by the reader (for example `| head`):
/// stop quietly. Other write errors are fatal.
fn emit(out: &mut impl Write, line: &str) -> Result<bool> {
    match writeln!(out, "{line}").and_then(|()| out.flush()) {
        Ok(()) => Ok(true),
        Err(e) if e.kind() == io::ErrorKind::BrokenPipe => Ok(false),
        Err(e) => Err(e).context("cannot write to stdout"),
    }
}

/// Stderr messages that do not tear a progress bar.
struct Messages(Option<ProgressBar>);

impl Messages {
    fn new(n_files: usize) -> Self {
        if n_files < PROGRESS_MIN_FILES || !io::stderr().is_terminal() {
            return Messages(None);
        }
        let bar = ProgressBar::new(n_files as u64);
        if let Ok(style) =
            ProgressStyle::with_template("{bar:30} {pos}/{len} images, {elapsed} {wide_msg}")
        {
            bar.set_style(style);
        }
        Messages(Some(bar))
    }
    fn error(&self, msg: &str) {
        match &self.0 {
            Some(bar) => bar.suspend(|| eprintln!("quadmark: error: {msg}")),
            None => eprintln!("quadmark: error: {msg}"),
        }
    }
    fn start(&self, path: &Path) {
        if let Some(bar) = &self.0 {
            bar.set_message(path.display().to_string());
        }
    }
    fn done_one(&self) {
        if let Some(bar) = &self.0 {
            bar.inc(1);
        }
    }
    fn finish(&self) {
        if let Some(bar) = &self.0 {
            bar.finish_and_clear();
        }
    }
}

/// A file name in `dir` for the overlay of `input`, `<stem>.overlay.png`, with
/// `-2`, `-3`, ... added when two inputs share a stem.
fn overlay_path(dir: &Path, input: &Path, used: &mut HashSet<PathBuf>) -> PathBuf {
    let stem = input
        .file_stem()
        .map_or_else(|| "image".to_string(), |s| s.to_string_lossy().into_owned());
    let mut path = dir.join(format!("{stem}.overlay.png"));
    let mut k = 2;
    while !used.insert(path.clone()) {
        path = dir.join(format!("{stem}-{k}.overlay.png"));
        k += 1;
    }
    path
}

fn detect(args: &DetectArgs) -> Result<ExitCode> {
    check_diameters(args.d_min, args.d_max);
    if let Some(dir) = &args.overlay {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("cannot create overlay folder {}", dir.display()))?;
    }
    let msg = Messages::new(args.files.len());
    let mut out = io::stdout().lock();
    let mut used_names = HashSet::new();
    let mut failed = 0usize;
    for path in &args.files {
        msg.start(path);
        let img = match pgm::read(path) {
            Ok(img) => img,
            Err(e) => {
                msg.error(&e.to_string());
                failed += 1;
                msg.done_one();
                continue;
            }
        };
        let markers = match args
            .engine
            .run(&img, args.d_min, args.d_max, &args.threshold)
        {
            Ok(m) => m,
            Err(e) => {
                msg.error(&format!("{}: {e}", path.display()));
                failed += 1;
                msg.done_one();
                continue;
            }
        };
        if let Some(dir) = &args.overlay {
            let file = overlay_path(dir, path, &mut used_names);
            let poses: Vec<(Pose, f64)> = markers
                .iter()
                .map(|m| (report::record_pose(m), m.l2))
                .collect();
            if let Err(e) = overlay::render_with_l2(&img, &poses, &[])
                .and_then(|o| overlay::save_png(&o, &file))
            {
                msg.error(&format!("{}: {e}", path.display()));
                failed += 1;
            }
        }
        let rec = report::frame_record(path.display().to_string(), img.width, img.height, markers);
        let text = if args.json {
            serde_json::to_string(&rec).context("cannot encode a JSON line")?
        } else {
            text_table(&rec)
        };
        msg.done_one();
        if !emit(&mut out, &text)? {
            break;
        }
    }
    msg.finish();
    if failed > 0 {
        eprintln!(
            "quadmark: {failed} of {} inputs could not be processed",
            args.files.len()
        );
        return Ok(ExitCode::from(EXIT_SOME_INPUTS_FAILED));
    }
    Ok(ExitCode::SUCCESS)
}

/// The text form of a frame record: a header line, then one line per marker.
fn text_table(rec: &FrameRecord) -> String {
    let mut s = format!(
        "{}: {}x{}, {} marker{}",
        rec.image,
        rec.width,
        rec.height,
        rec.markers.len(),
        if rec.markers.len() == 1 { "" } else { "s" }
    );
    if !rec.markers.is_empty() {
        s.push_str(
            "\n         x          y  theta_deg       sx       sy     l2   std_x   std_y  std_deg",
        );
    }
    for m in &rec.markers {
        s.push_str(&format!(
            "\n{:10.3} {:10.3} {:10.2} {:8.2} {:8.2} {:6.3}",
            m.x, m.y, m.theta_deg, m.sx, m.sy, m.l2
        ));
        if let Some(sd) = &m.std {
            s.push_str(&format!(" {:7.4} {:7.4} {:8.3}", sd.x, sd.y, sd.theta_deg));
        }
    }
    s
}

/// The demo scene: the default 640x480 frame with 8 markers of 24..48 px,
/// clutter and look-alikes, noise sigma 0.05.
fn demo_scene(seed: u64) -> synth::SceneConfig {
    synth::SceneConfig {
        markers: 8,
        clutter: 10,
        lookalikes: 4,
        sigma: 0.05,
        seed,
        ..synth::SceneConfig::default()
    }
}

/// The diameters the demo searches: a margin around the scene's 24..48 px.
const DEMO_D_RANGE: (f64, f64) = (20.0, 56.0);

fn write_text(path: &Path, text: &str) -> Result<()> {
    std::fs::write(path, format!("{text}\n"))
        .with_context(|| format!("{}: cannot write", path.display()))
}

fn demo(args: &DemoArgs) -> Result<ExitCode> {
    let dir = &args.out;
    std::fs::create_dir_all(dir)
        .with_context(|| format!("cannot create output folder {}", dir.display()))?;
    let cfg = demo_scene(args.seed);
    let scene = synth::render(&cfg);
    let img = &scene.image;
    let pgm_path = dir.join("demo.pgm");
    let name = pgm_path.display().to_string();
    pgm::write(&pgm_path, img)?;
    let truth = TruthRecord {
        image: name.clone(),
        width: img.width,
        height: img.height,
        sigma: cfg.sigma,
        markers: scene.truth.iter().map(TruthMarker::from_params).collect(),
    };
    write_text(
        &dir.join("demo.truth.json"),
        &serde_json::to_string(&truth)?,
    )?;

    let t0 = Instant::now();
    let markers = args
        .engine
        .run(
            img,
            DEMO_D_RANGE.0,
            DEMO_D_RANGE.1,
            &ThresholdArgs::default(),
        )
        .map_err(anyhow::Error::msg)?;
    let elapsed = t0.elapsed();

    let poses: Vec<Pose> = markers.iter().map(report::record_pose).collect();
    let markers_l2: Vec<f64> = markers.iter().map(|m| m.l2).collect();
    let truth_poses: Vec<Pose> = scene.truth.iter().map(|p| p.pose).collect();
    let rec = report::frame_record(name, img.width, img.height, markers);
    let line = serde_json::to_string(&rec)?;
    write_text(&dir.join("demo.json"), &line)?;
    let overlay_path = dir.join("demo.overlay.png");
    let labelled: Vec<(Pose, f64)> = poses
        .iter()
        .zip(&markers_l2)
        .map(|(p, l2)| (*p, *l2))
        .collect();
    overlay::save_png(
        &overlay::render_with_l2(img, &labelled, &truth_poses)?,
        &overlay_path,
    )?;
    emit(&mut io::stdout().lock(), &line)?;

    let m = report::match_to_truth(&poses, &truth_poses);
    eprintln!(
        "engine: {} (--engine {} for the other)",
        args.engine.name(),
        match args.engine {
            Engine::Fixed => "float",
            Engine::Float => "fixed",
        }
    );
    eprint!("{}", demo_summary(&cfg, &rec, &m, &truth_poses, elapsed));
    eprintln!(
        "wrote {}, demo.truth.json, demo.json, demo.overlay.png (truth magenta, estimates green/red/blue)",
        pgm_path.display()
    );
    Ok(ExitCode::SUCCESS)
}

/// The human summary of a demo run.
fn demo_summary(
    cfg: &synth::SceneConfig,
    rec: &FrameRecord,
    m: &report::Matching,
    truth: &[Pose],
    elapsed: Duration,
) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "demo: seed {}, {}x{}, {} markers of {}..{} px, {} clutter, {} look-alikes, sigma {}",
        cfg.seed,
        cfg.width,
        cfg.height,
        truth.len(),
        cfg.d_min,
        cfg.d_max,
        cfg.clutter,
        cfg.lookalikes,
        cfg.sigma
    );
    let _ = writeln!(
        s,
        "found {} of {} markers: {} matched, {} missed, {} false positive{}",
        rec.markers.len(),
        truth.len(),
        m.pairs.len(),
        m.missed.len(),
        m.false_positives.len(),
        if m.false_positives.len() == 1 {
            ""
        } else {
            "s"
        }
    );
    if !m.pairs.is_empty() {
        let _ = writeln!(
            s,
            "  truth       x        y   d_true   err_px  err_deg  err_d%   std_x   std_y"
        );
        for p in &m.pairs {
            let (t, e) = (&truth[p.truth], &rec.markers[p.est]);
            let _ = write!(
                s,
                "  #{:<3} {:8.2} {:8.2} {:8.2} {:8.4} {:8.3} {:7.3}",
                p.truth,
                t.x,
                t.y,
                t.diameter(),
                p.position_px,
                p.rotation_deg,
                100.0 * p.diameter_rel
            );
            if let Some(sd) = &e.std {
                let _ = write!(s, " {:7.4} {:7.4}", sd.x, sd.y);
            }
            s.push('\n');
        }
        let stat = |name: &str, unit: &str, scale: f64, v: &dyn Fn(&report::MatchedPair) -> f64| {
            let st = report::ErrorStats::of(m.pairs.iter().map(v));
            format!(
                "{name:<9} error {unit:>4}: mean {:.4}  rms {:.4}  max {:.4}\n",
                scale * st.mean,
                scale * st.rms,
                scale * st.max
            )
        };
        s.push_str(&stat("position", "px", 1.0, &|p| p.position_px));
        s.push_str(&stat("rotation", "deg", 1.0, &|p| p.rotation_deg));
        s.push_str(&stat("diameter", "%", 100.0, &|p| p.diameter_rel));
    }
    for &k in &m.missed {
        let t = &truth[k];
        let _ = writeln!(
            s,
            "missed: #{k} at ({:.1}, {:.1}), d {:.1}",
            t.x,
            t.y,
            t.diameter()
        );
    }
    for &k in &m.false_positives {
        let e = &rec.markers[k];
        let _ = writeln!(
            s,
            "false positive: ({:.1}, {:.1}), d {:.1}, l2 {:.3}",
            e.x,
            e.y,
            e.sx + e.sy,
            e.l2
        );
    }
    let per = elapsed.as_secs_f64() / rec.markers.len().max(1) as f64;
    let _ = writeln!(
        s,
        "time: {:.3} s for the frame, {:.1} ms per marker found{}",
        elapsed.as_secs_f64(),
        1e3 * per,
        if cfg!(debug_assertions) {
            " (debug build: use --release for real timings)"
        } else {
            ""
        }
    );
    s
}
