//! The files a Monte Carlo run writes: `summary.md`, `trials.jsonl` and the
//! figures.

use crate::error::{write_lines, ToolError};
use crate::figures::write_figures;
use crate::montecarlo::{aggregate, McConfig, Report, Trial, TrialRecord};
use crate::summary::markdown;
use std::path::{Path, PathBuf};

/// What [`write_run`] produced.
#[derive(Debug, Clone)]
pub struct Written {
    /// The aggregated report.
    pub report: Report,
    /// The markdown of `summary.md`.
    pub summary: String,
    /// Every file written.
    pub files: Vec<PathBuf>,
}

/// Aggregate `trials` and write into `dir` (created if missing):
/// `summary.md` (quoting `command`), `trials.jsonl` (one [`TrialRecord`] per
/// trial, in index order) and the figures of [`write_figures`].
///
/// # Errors
/// [`ToolError`] naming the first file that could not be written.
pub fn write_run(
    dir: &Path,
    cfg: &McConfig,
    trials: &[Trial],
    command: &str,
) -> Result<Written, ToolError> {
    std::fs::create_dir_all(dir).map_err(ToolError::io(dir))?;
    let report = aggregate(trials);
    let summary = markdown(cfg, &report, command);
    let mut files = Vec::new();

    let p = dir.join("summary.md");
    std::fs::write(&p, &summary).map_err(ToolError::io(&p))?;
    files.push(p);

    let p = dir.join("trials.jsonl");
    let lines = trials
        .iter()
        .map(|t| {
            serde_json::to_string(&TrialRecord::from_trial(t)).map_err(|source| ToolError::Json {
                path: p.clone(),
                source,
            })
        })
        .collect::<Result<Vec<_>, _>>()?;
    write_lines(&p, &lines)?;
    files.push(p);

    let p = dir.join("report.json");
    let json = serde_json::to_string_pretty(&report).map_err(|source| ToolError::Json {
        path: p.clone(),
        source,
    })?;
    std::fs::write(&p, json).map_err(ToolError::io(&p))?;
    files.push(p);

    files.extend(write_figures(dir, trials)?);
    Ok(Written {
        report,
        summary,
        files,
    })
}
