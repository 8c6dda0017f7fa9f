//! Per-frame timing of `quadmark stream`: capture-to-result latency and the
//! time of each stage, their percentiles, and the statistics file
//! (`--stats FILE`: CSV or JSON, and a histogram SVG beside it).
//!
//! Stages of one frame, as `stream` measures them:
//!
//! | stage | from | to |
//! |---|---|---|
//! | `read_ms` | asking the source for a frame | the frame in memory (file read and luma extraction; for a live source also the wait for the frame) |
//! | `estimate_ms` | the frame in memory | the estimator's markers (for the float engine this includes the conversion to intensities) |
//! | `output_ms` | the markers | the JSON line written and flushed |
//! | `latency_ms` | the frame's capture time ([`crate::source::Frame::captured`]) | the JSON line flushed |

use plotters::prelude::*;
use serde::Serialize;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Counters of the fixed-point engine for one frame
/// (`quadmark_firmware::pipeline::FrameStats`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct FixedCounters {
    /// Candidates estimated.
    pub estimated: u16,
    /// Estimates rejected.
    pub rejected: u16,
    /// Candidates the detector dropped because its list was full.
    pub dropped_candidates: u32,
    /// Grid evaluations.
    pub grid_evals: u32,
    /// Model evaluations of the scale ladder and the refinement.
    pub model_evals: u32,
}

impl From<&quadmark_firmware::pipeline::FrameStats> for FixedCounters {
    fn from(s: &quadmark_firmware::pipeline::FrameStats) -> Self {
        FixedCounters {
            estimated: s.estimated,
            rejected: s.rejected,
            dropped_candidates: s.dropped,
            grid_evals: s.grid_evals,
            model_evals: s.model_evals,
        }
    }
}

/// The timing of one frame (the table in the module docs).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FrameTiming {
    /// The source's sequence number.
    pub sequence: u64,
    /// Markers found.
    pub markers: usize,
    /// Reading the frame, milliseconds.
    pub read_ms: f64,
    /// Estimating its markers, milliseconds.
    pub estimate_ms: f64,
    /// Writing its JSON line, milliseconds.
    pub output_ms: f64,
    /// Capture to result, milliseconds.
    pub latency_ms: f64,
    /// The fixed-point engine's counters, when that engine ran.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fixed: Option<FixedCounters>,
}

/// Linear-interpolation percentile `p` (0 to 100) of values sorted
/// ascending; 0 for none.
pub fn percentile_sorted(sorted: &[f64], p: f64) -> f64 {
    let Some(last) = sorted.len().checked_sub(1) else {
        return 0.0;
    };
    let rank = last as f64 * p.clamp(0.0, 100.0) / 100.0;
    let lo = rank.floor() as usize;
    let hi = (lo + 1).min(last);
    sorted[lo] + (rank - lo as f64) * (sorted[hi] - sorted[lo])
}

/// Median, 99th percentile, maximum and mean of a set of values.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct Summary {
    /// How many values.
    pub n: usize,
    /// Median.
    pub p50: f64,
    /// 99th percentile.
    pub p99: f64,
    /// Largest.
    pub max: f64,
    /// Arithmetic mean.
    pub mean: f64,
}

impl Summary {
    /// The summary of `values` (all zero when empty; NaN values are ignored).
    pub fn of(values: impl IntoIterator<Item = f64>) -> Self {
        let mut v: Vec<f64> = values.into_iter().filter(|x| !x.is_nan()).collect();
        v.sort_by(f64::total_cmp);
        let n = v.len();
        Summary {
            n,
            p50: percentile_sorted(&v, 50.0),
            p99: percentile_sorted(&v, 99.0),
            max: v.last().copied().unwrap_or(0.0),
            mean: if n == 0 {
                0.0
            } else {
                v.iter().sum::<f64>() / n as f64
            },
        }
    }
}

/// What the statistics file says about the run as a whole.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunInfo {
    /// The source's description.
    pub source: String,
    /// `fixed` or `float`.
    pub engine: String,
    /// Frames processed.
    pub frames: usize,
    /// Frames the source lost.
    pub dropped: u64,
    /// Frames per second over the run.
    pub fps: f64,
    /// Why the stream stopped early, if it did.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}

/// Why the statistics could not be written.
#[derive(Debug, thiserror::Error)]
pub enum StatsError {
    /// Writing the file failed.
    #[error("{path}: cannot write: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// Drawing the histogram failed.
    #[error("{path}: cannot draw the histogram: {msg}")]
    Plot {
        /// The figure.
        path: PathBuf,
        /// What plotters reported.
        msg: String,
    },
}

/// The histogram's file for statistics file `path`: the same name with the
/// extension `.svg` (`PATH.hist.svg` when `path` itself ends in `.svg`).
pub fn histogram_path(path: &Path) -> PathBuf {
    let svg = path.with_extension("svg");
    if svg == path {
        let mut s = path.as_os_str().to_owned();
        s.push(".hist.svg");
        PathBuf::from(s)
    } else {
        svg
    }
}

/// The CSV form: a header line, then one line per frame (fixed-engine
/// counters empty for the float engine).
pub fn to_csv(frames: &[FrameTiming]) -> String {
    let mut s = String::from(
        "sequence,markers,read_ms,estimate_ms,output_ms,latency_ms,\
         estimated,rejected,dropped_candidates,grid_evals,model_evals\n",
    );
    for f in frames {
        let _ = write!(
            s,
            "{},{},{:.4},{:.4},{:.4},{:.4},",
            f.sequence, f.markers, f.read_ms, f.estimate_ms, f.output_ms, f.latency_ms
        );
        match &f.fixed {
            Some(c) => {
                let _ = writeln!(
                    s,
                    "{},{},{},{},{}",
                    c.estimated, c.rejected, c.dropped_candidates, c.grid_evals, c.model_evals
                );
            }
            None => s.push_str(",,,,\n"),
        }
    }
    s
}

#[derive(Serialize)]
struct JsonStats<'a> {
    #[serde(flatten)]
    run: &'a RunInfo,
    latency_ms: Summary,
    read_ms: Summary,
    estimate_ms: Summary,
    output_ms: Summary,
    per_frame: &'a [FrameTiming],
}

/// The JSON form: the run, the summaries of each stage, and every frame.
///
/// # Errors
/// None in practice (every value is serialisable); a serde error otherwise.
pub fn to_json(run: &RunInfo, frames: &[FrameTiming]) -> serde_json::Result<String> {
    let of = |f: fn(&FrameTiming) -> f64| Summary::of(frames.iter().map(f));
    serde_json::to_string_pretty(&JsonStats {
        run,
        latency_ms: of(|f| f.latency_ms),
        read_ms: of(|f| f.read_ms),
        estimate_ms: of(|f| f.estimate_ms),
        output_ms: of(|f| f.output_ms),
        per_frame: frames,
    })
}

/// Write the statistics to `path` (CSV when the name ends in `.csv`, JSON
/// otherwise) and the latency histogram to [`histogram_path`]; returns the
/// histogram's path.
///
/// # Errors
/// [`StatsError`] naming the file that could not be written.
pub fn write_stats(
    path: &Path,
    run: &RunInfo,
    frames: &[FrameTiming],
) -> Result<PathBuf, StatsError> {
    let is_csv = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("csv"));
    let text = if is_csv {
        to_csv(frames)
    } else {
        to_json(run, frames).map_err(|e| StatsError::Io {
            path: path.to_path_buf(),
            source: e.into(),
        })?
    };
    std::fs::write(path, text).map_err(|source| StatsError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let svg = histogram_path(path);
    histogram(&svg, run, frames)?;
    Ok(svg)
}

/// Bins of the histogram.
const BINS: usize = 40;

/// Draw the histograms of capture-to-result latency and estimate time.
///
/// # Errors
/// [`StatsError::Plot`] when plotters cannot draw or write `path`.
pub fn histogram(path: &Path, run: &RunInfo, frames: &[FrameTiming]) -> Result<(), StatsError> {
    let err = |e: &dyn std::fmt::Display| StatsError::Plot {
        path: path.to_path_buf(),
        msg: e.to_string(),
    };
    let root = SVGBackend::new(path, (900, 380)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let title = format!(
        "{} engine, {} frames, {:.1} fps, {} dropped",
        run.engine, run.frames, run.fps, run.dropped
    );
    let root = root
        .titled(&title, ("sans-serif", 18))
        .map_err(|e| err(&e))?;
    type Get = fn(&FrameTiming) -> f64;
    let panels: [(&str, Get); 2] = [
        ("capture to result latency, ms", |f| f.latency_ms),
        ("estimate time, ms", |f| f.estimate_ms),
    ];
    for (area, (label, get)) in root.split_evenly((1, 2)).iter().zip(panels) {
        let v: Vec<f64> = frames.iter().map(get).collect();
        let s = Summary::of(v.iter().copied());
        let hi = if s.max > 0.0 { s.max * 1.05 } else { 1.0 };
        let w = hi / BINS as f64;
        let mut counts = [0u32; BINS];
        for x in &v {
            let k = ((x / w).floor().max(0.0) as usize).min(BINS - 1);
            counts[k] += 1;
        }
        let top = f64::from(counts.iter().copied().max().unwrap_or(0).max(1)) * 1.1;
        let caption = format!("p50 {:.2}  p99 {:.2}  max {:.2}", s.p50, s.p99, s.max);
        let mut chart = ChartBuilder::on(area)
            .caption(caption, ("sans-serif", 14))
            .margin(10)
            .x_label_area_size(36)
            .y_label_area_size(44)
            .build_cartesian_2d(0.0..hi, 0.0..top)
            .map_err(|e| err(&e))?;
        chart
            .configure_mesh()
            .x_desc(label)
            .y_desc("frames")
            .draw()
            .map_err(|e| err(&e))?;
        let fill = RGBColor(70, 110, 200).mix(0.7).filled();
        chart
            .draw_series(
                counts
                    .iter()
                    .enumerate()
                    .filter(|(_, &c)| c > 0)
                    .map(|(k, &c)| {
                        let x0 = k as f64 * w;
                        Rectangle::new([(x0, 0.0), (x0 + w, f64::from(c))], fill)
                    }),
            )
            .map_err(|e| err(&e))?;
    }
    root.present().map_err(|e| err(&e))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn timing(k: u64, latency: f64) -> FrameTiming {
        FrameTiming {
            sequence: k,
            markers: 1,
            read_ms: 0.5,
            estimate_ms: latency - 1.0,
            output_ms: 0.1,
            latency_ms: latency,
            fixed: (k % 2 == 0).then_some(FixedCounters {
                estimated: 2,
                rejected: 1,
                dropped_candidates: 0,
                grid_evals: 100,
                model_evals: 2000,
            }),
        }
    }

    #[test]
    fn summaries_interpolate_and_survive_extremes() {
        let s = Summary::of((1..=100).map(f64::from));
        assert_eq!((s.n, s.max), (100, 100.0));
        assert!((s.p50 - 50.5).abs() < 1e-12 && (s.p99 - 99.01).abs() < 1e-9);
        assert!((s.mean - 50.5).abs() < 1e-12);
        assert_eq!(Summary::of([]), Summary::default());
        let one = Summary::of([f64::NAN, 3.0]);
        assert_eq!((one.n, one.p50, one.p99, one.max), (1, 3.0, 3.0, 3.0));
    }

    #[test]
    fn csv_json_and_histogram_files() {
        let dir = std::env::temp_dir().join(format!("quadmark-latency-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let frames: Vec<FrameTiming> = (0..10).map(|k| timing(k, 2.0 + k as f64)).collect();
        let run = RunInfo {
            source: "test".into(),
            engine: "fixed".into(),
            frames: 10,
            dropped: 0,
            fps: 30.0,
            error: None,
        };
        let csv = dir.join("s.csv");
        let svg = write_stats(&csv, &run, &frames).unwrap();
        assert_eq!(svg, dir.join("s.svg"));
        let text = std::fs::read_to_string(&csv).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 11);
        assert!(lines[1].starts_with("0,1,0.5000,1.0000,0.1000,2.0000,2,1,0,100,2000"));
        assert!(lines[2].ends_with("3.0000,,,,,"), "{}", lines[2]);
        let plot = std::fs::read_to_string(&svg).unwrap();
        assert!(
            plot.starts_with("<svg") && plot.contains("latency"),
            "{plot:.200}"
        );

        let json = dir.join("s.json");
        write_stats(&json, &run, &frames).unwrap();
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        assert_eq!(v["engine"], "fixed");
        assert_eq!(v["per_frame"].as_array().unwrap().len(), 10);
        assert_eq!(v["latency_ms"]["max"], 11.0);
        assert_eq!(v["per_frame"][0]["fixed"]["model_evals"], 2000);
        assert_eq!(
            histogram_path(Path::new("a.svg")),
            Path::new("a.svg.hist.svg")
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}
