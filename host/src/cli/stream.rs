//! `quadmark stream SOURCE`: frames from any source, one JSON line per frame
//! on stdout as soon as it is done, a status line on stderr.

use crate::{emit, Engine, ThresholdArgs};
use anyhow::{Context, Result};
use clap::Args;
use quadmark_host::latency::{self, FrameTiming, RunInfo, Summary};
use quadmark_host::overlay;
use quadmark_host::reference::model::Pose;
use quadmark_host::report;
use quadmark_host::source::{self, FrameSource};
use std::io::{self, IsTerminal, Write};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

/// How often the status line is refreshed.
const STATUS_EVERY: Duration = Duration::from_secs(1);

/// Arguments of `quadmark stream`.
#[derive(Debug, Args)]
pub struct StreamArgs {
    /// The estimator.
    #[arg(long, value_enum, default_value_t = Engine::Fixed)]
    pub engine: Engine,
    /// Smallest marker diameter to look for, pixels [default: 16; for a
    /// synthetic source 0.8 times its dmin].
    #[arg(long, value_name = "PX")]
    pub d_min: Option<f64>,
    /// Largest marker diameter to look for, pixels (the fixed engine covers up to
    /// 96) [default: 96; for a synthetic source 1.2 times its dmax].
    #[arg(long, value_name = "PX")]
    pub d_max: Option<f64>,
    #[command(flatten)]
    pub threshold: ThresholdArgs,
    /// Stop after N frames.
    #[arg(long, value_name = "N")]
    pub frames: Option<u64>,
    /// Write per-frame timing to FILE (CSV if it ends in .csv, JSON otherwise) and a
    /// latency histogram beside it (FILE with the extension .svg).
    #[arg(long, value_name = "FILE")]
    pub stats: Option<PathBuf>,
    /// Also write an overlay PNG per frame into DIR (created if missing),
    /// `frame-SEQUENCE.overlay.png`: each pose drawn with its l2. Written
    /// after the frame's JSON line, outside the measured latency; a write
    /// error stops the stream like a source error.
    #[arg(long, value_name = "DIR")]
    pub overlay: Option<PathBuf>,
    /// The frame source: FILE.pgm, a folder of *.pgm (name order), FILE.y4m,
    /// `synthetic[:N][,w=..,h=..,markers=..,dmin=..,dmax=..,sigma=..,seed=..,fps=..]`,
    /// or `/dev/videoN[,key=value...]` (builds with the v4l2 feature).
    #[arg(value_name = "SOURCE")]
    pub source: String,
}

/// The status line: frames, rate, latency percentiles, dropped frames.
struct Status {
    terminal: bool,
    started: Instant,
    last: Instant,
    last_frames: usize,
    width: usize,
}

impl Status {
    fn new() -> Self {
        let now = Instant::now();
        Status {
            terminal: io::stderr().is_terminal(),
            started: now,
            last: now,
            last_frames: 0,
            width: 0,
        }
    }

    fn line(frames: usize, fps: f64, lat: &Summary, dropped: u64) -> String {
        format!(
            "stream: {frames} frames, {fps:.1} fps, latency p50 {:.1} ms p99 {:.1} ms max {:.1} ms, dropped {dropped}",
            lat.p50, lat.p99, lat.max
        )
    }

    fn show(&mut self, text: &str, last: bool) {
        let mut err = io::stderr().lock();
        if self.terminal {
            let pad = self.width.saturating_sub(text.len());
            let _ = write!(err, "\r{text}{}", " ".repeat(pad));
            if last {
                let _ = writeln!(err);
            }
            self.width = text.len();
        } else {
            let _ = writeln!(err, "{text}");
        }
        let _ = err.flush();
    }

    /// Refresh when a second has passed since the last refresh.
    fn tick(&mut self, timings: &[FrameTiming], dropped: u64) {
        let now = Instant::now();
        let dt = now - self.last;
        if dt < STATUS_EVERY {
            return;
        }
        let fps = (timings.len() - self.last_frames) as f64 / dt.as_secs_f64();
        let lat = Summary::of(timings.iter().map(|t| t.latency_ms));
        let text = Self::line(timings.len(), fps, &lat, dropped);
        self.show(&text, false);
        self.last = now;
        self.last_frames = timings.len();
    }

    /// The final line, over the whole run; the run's rate.
    fn finish(&mut self, timings: &[FrameTiming], dropped: u64) -> f64 {
        let secs = self.started.elapsed().as_secs_f64();
        let fps = if secs > 0.0 {
            timings.len() as f64 / secs
        } else {
            0.0
        };
        let lat = Summary::of(timings.iter().map(|t| t.latency_ms));
        let text = Self::line(timings.len(), fps, &lat, dropped) + " (whole run)";
        self.show(&text, true);
        fps
    }
}

fn ms(d: Duration) -> f64 {
    1e3 * d.as_secs_f64()
}

/// Run `quadmark stream`.
pub fn run(args: &StreamArgs) -> Result<ExitCode> {
    let (d_min, d_max) = super::diameters(&args.source, args.d_min, args.d_max, (16.0, 96.0));
    let mut src = source::open(&args.source)?;
    eprintln!(
        "stream: {}; {} engine, diameters {d_min}..{d_max} px",
        src.describe(),
        args.engine.name()
    );
    if let Some(dir) = &args.overlay {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("cannot create overlay folder {}", dir.display()))?;
    }
    let mut out = io::stdout().lock();
    let mut timings: Vec<FrameTiming> = Vec::new();
    let mut status = Status::new();
    let mut failure: Option<String> = None;
    let limit = args.frames.unwrap_or(u64::MAX);
    while (timings.len() as u64) < limit {
        let t_read = Instant::now();
        let frame = match src.next_frame() {
            Ok(Some(f)) => f,
            Ok(None) => break,
            Err(e) => {
                failure = Some(format!(
                    "the source failed after {} frames: {e}",
                    timings.len()
                ));
                break;
            }
        };
        let t_est = Instant::now();
        let (markers, fixed) =
            match args
                .engine
                .run_counted(&frame.image, d_min, d_max, &args.threshold)
            {
                Ok(r) => r,
                Err(e) => {
                    failure = Some(format!("{}: {e}", frame.name));
                    break;
                }
            };
        let t_out = Instant::now();
        let n_markers = markers.len();
        let labelled: Vec<(Pose, f64)> = if args.overlay.is_some() {
            markers
                .iter()
                .map(|m| (report::record_pose(m), m.l2))
                .collect()
        } else {
            Vec::new()
        };
        let rec = report::frame_record(frame.name, frame.image.width, frame.image.height, markers);
        let line = serde_json::to_string(&rec).context("cannot encode a JSON line")?;
        if !emit(&mut out, &line)? {
            break;
        }
        let done = Instant::now();
        timings.push(FrameTiming {
            sequence: frame.sequence,
            markers: n_markers,
            read_ms: ms(t_est - t_read),
            estimate_ms: ms(t_out - t_est),
            output_ms: ms(done - t_out),
            latency_ms: ms(done.saturating_duration_since(frame.captured)),
            fixed,
        });
        status.tick(&timings, src.dropped());
        if let Some(dir) = &args.overlay {
            let file = dir.join(format!("frame-{:06}.overlay.png", frame.sequence));
            if let Err(e) = overlay::render_with_l2(&frame.image, &labelled, &[])
                .and_then(|o| overlay::save_png(&o, &file))
            {
                failure = Some(e.to_string());
                break;
            }
        }
    }
    let fps = status.finish(&timings, src.dropped());
    if let Some(path) = &args.stats {
        let run = RunInfo {
            source: src.describe(),
            engine: args.engine.name().to_string(),
            frames: timings.len(),
            dropped: src.dropped(),
            fps,
            error: failure.clone(),
        };
        let svg = latency::write_stats(path, &run, &timings)?;
        eprintln!("stream: wrote {} and {}", path.display(), svg.display());
    }
    if let Some(why) = failure {
        eprintln!("quadmark: error: {why}");
        eprintln!(
            "quadmark: the results of the {} frames before are on stdout",
            timings.len()
        );
        return Ok(ExitCode::FAILURE);
    }
    Ok(ExitCode::SUCCESS)
}
