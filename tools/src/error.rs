//! The tools' error type: every message names the file it is about.

use crate::plots::PlotError;
use quadmark_host::pgm::PgmError;
use std::path::PathBuf;

/// Why a tool could not write its output.
#[derive(Debug, thiserror::Error)]
pub enum ToolError {
    /// A file or directory could not be created or written.
    #[error("{path}: cannot write: {source}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// A record could not be serialised.
    #[error("{path}: cannot serialise a record: {source}")]
    Json {
        /// The file being written.
        path: PathBuf,
        /// The underlying error.
        source: serde_json::Error,
    },
    /// A figure could not be drawn.
    #[error(transparent)]
    Plot(#[from] PlotError),
    /// A frame could not be written.
    #[error(transparent)]
    Pgm(#[from] PgmError),
    /// The fixed-point pipeline refused a frame.
    #[error(transparent)]
    Engine(#[from] quadmark_host::fixed_engine::FixedEngineError),
}

impl ToolError {
    /// An [`ToolError::Io`] for `path`, for `map_err`.
    pub fn io(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> ToolError {
        let path = path.into();
        move |source| ToolError::Io { path, source }
    }
}

/// Write `lines` (already serialised) to `path`, one per line.
///
/// # Errors
/// [`ToolError::Io`] when the file cannot be written.
pub fn write_lines(path: &std::path::Path, lines: &[String]) -> Result<(), ToolError> {
    let mut text = lines.join("\n");
    if !text.is_empty() {
        text.push('\n');
    }
    std::fs::write(path, text).map_err(ToolError::io(path))
}
