//! quadmark tools: the seed paper's Monte Carlo test (its §7, Figs 14–19) as a
//! library and a command, synthetic frame sets, and the statistics and SVG
//! figures they report with.
//!
//! - [`montecarlo`]: one trial per the protocol of MARKER.md §3, run in
//!   parallel on the f64 reference or the fixed-point firmware pipeline (or
//!   both, for their agreement), and the per-step aggregation of MARKER.md
//!   §4 errors;
//! - [`summary`], [`output`], [`figures`], [`plots`]: the markdown tables,
//!   `trials.jsonl` and the SVG figures;
//! - [`frames`]: `frame_NNNN.pgm` + `truth.jsonl` sets for the host tool;
//! - [`robustness`]: whole frames with camera effects, clutter and
//!   look-alikes, scored against the truth (found, missed, false positives);
//! - [`stats`]: mean, median, percentiles, Pearson R.
//!
//! The binaries are `quadmark-montecarlo`, `quadmark-robustness` and
//! `quadmark-synth`.

pub mod error;
pub mod figures;
pub mod frames;
pub mod montecarlo;
pub mod output;
pub mod plots;
pub mod robustness;
pub mod stats;
pub mod summary;

pub use error::ToolError;
