//! The seed paper's Monte Carlo figures (Figs 14–19) from a run's trials.

use crate::montecarlo::{series, Engine, StepSeries, Trial, FINAL_STEP};
use crate::plots::{self, HistPanel, PlotError, ScatterPanel, CLIP_PERCENTILE};
use crate::stats;
use std::path::{Path, PathBuf};

/// Histogram bins per panel.
pub const BINS: usize = 30;

/// A short axis label for a step: `"gradient 3"` becomes `"g3"`, `"evolve 3"`
/// becomes `"e3"`; other names are kept.
pub fn short_label(step: &str) -> String {
    if let Some(k) = step.strip_prefix("gradient ") {
        format!("g{k}")
    } else if let Some(k) = step.strip_prefix("evolve ") {
        format!("e{k}")
    } else {
        step.to_string()
    }
}

/// The steps the paper's histograms show, by index into `names`: the grid
/// start (if traced), its "step 1" (`gradient 1`, else the first step after the
/// grid), "step 2" (the step after that) and [`FINAL_STEP`]; no step twice.
pub fn paper_steps(names: &[String]) -> Vec<usize> {
    let mut out: Vec<usize> = Vec::new();
    let grid = names.iter().position(|n| n == "grid");
    let one = names
        .iter()
        .position(|n| n == "gradient 1")
        .or_else(|| grid.map(|g| g + 1))
        .or(Some(0));
    let two = one.map(|k| k + 1);
    let fin = names.iter().position(|n| n == FINAL_STEP);
    for k in [grid, one, two, fin].into_iter().flatten() {
        if k < names.len() && !out.contains(&k) {
            out.push(k);
        }
    }
    out
}

fn caption(s: &StepSeries) -> String {
    if s.step == FINAL_STEP {
        "final estimate".to_string()
    } else {
        format!("after {}", s.step)
    }
}

/// Write the figures into `dir`; returns the files written.
///
/// - `fig14_l2.svg`: histograms of `l2` at the grid start and at the end;
/// - `fig15_l2_boxplot.svg`: `l2` per step;
/// - `fig16_position_error.svg`, `fig17_rotation_error.svg`,
///   `fig18_scale_error.svg`: error histograms at the [`paper_steps`] (the
///   grid panel on its own x axis, the later steps on a shared one);
/// - `fig19_l2_vs_error.svg`: final `l2` against each final error, with R.
///
/// With a single step (the fixed engine has no trace: only [`FINAL_STEP`])
/// every figure shows that one step.
///
/// # Errors
/// [`PlotError`] for the first figure that cannot be drawn or written.
pub fn write_figures(dir: &Path, trials: &[Trial]) -> Result<Vec<PathBuf>, PlotError> {
    let all = series(trials);
    let names: Vec<String> = all.iter().map(|s| s.step.clone()).collect();
    let picked: Vec<&StepSeries> = paper_steps(&names).into_iter().map(|k| &all[k]).collect();
    let n_est = all.last().map_or(0, |s| s.l2.len());
    let engine = trials.first().map_or(Engine::Float, |t| t.engine);
    // "fixed engine, 598 trials"
    let n_est = format!("{engine} engine, {n_est}");
    let mut written = Vec::new();

    let p = dir.join("fig14_l2.svg");
    // The first step and the last; one panel when there is one step (the
    // fixed engine has no trace).
    let firsts = all.first().filter(|_| all.len() > 1);
    let ends: Vec<HistPanel> = [firsts, all.last()]
        .into_iter()
        .flatten()
        .map(|s| HistPanel {
            caption: caption(s),
            values: s.l2.clone(),
            hi: None,
        })
        .collect();
    plots::histograms(
        &p,
        &format!("Fig 14: l2 of the fit ({n_est} trials)"),
        "l2",
        &ends,
        BINS,
    )?;
    written.push(p);

    let p = dir.join("fig15_l2_boxplot.svg");
    let labels: Vec<String> = names.iter().map(|n| short_label(n)).collect();
    let groups: Vec<Vec<f64>> = all.iter().map(|s| s.l2.clone()).collect();
    plots::boxplot(
        &p,
        &if names.len() > 1 {
            format!("Fig 15: l2 per step (g = gradient, e = evolution; {n_est} trials)")
        } else {
            format!("Fig 15: l2 of the final estimate ({n_est} trials)")
        },
        "l2",
        &labels,
        &groups,
    )?;
    written.push(p);

    type Get = fn(&StepSeries) -> &Vec<f64>;
    let hists: [(&str, &str, &str, Get, f64); 3] = [
        (
            "fig16_position_error.svg",
            "Fig 16: position error",
            "px",
            |s| &s.pos,
            1.0,
        ),
        (
            "fig17_rotation_error.svg",
            "Fig 17: rotation error",
            "deg",
            |s| &s.rot,
            1.0,
        ),
        (
            "fig18_scale_error.svg",
            "Fig 18: scale error",
            "% of diameter",
            |s| &s.scale,
            100.0,
        ),
    ];
    for (file, title, unit, get, k) in hists {
        let p = dir.join(file);
        let panels: Vec<HistPanel> = picked
            .iter()
            .map(|s| {
                let values: Vec<f64> = get(s).iter().map(|v| k * v).collect();
                // The grid start is far coarser: its own axis, the rest share one.
                let hi = (s.step == "grid")
                    .then(|| stats::percentile(&values, CLIP_PERCENTILE))
                    .flatten();
                HistPanel {
                    caption: caption(s),
                    values,
                    hi,
                }
            })
            .collect();
        plots::histograms(
            &p,
            &format!("{title} ({n_est} trials)"),
            unit,
            &panels,
            BINS,
        )?;
        written.push(p);
    }

    let p = dir.join("fig19_l2_vs_error.svg");
    let panels: Vec<ScatterPanel> = all
        .last()
        .map(|s| {
            let pts = |v: &[f64], k: f64| {
                s.l2.iter()
                    .zip(v)
                    .map(|(&a, &b)| (a, k * b))
                    .collect::<Vec<_>>()
            };
            let r = |v: &[f64]| {
                stats::pearson(&s.l2, v)
                    .map_or("R undefined".to_string(), |r| format!("R = {r:.3}"))
            };
            vec![
                ScatterPanel {
                    caption: format!("position ({})", r(&s.pos)),
                    x_desc: "l2".into(),
                    y_desc: "position error, px".into(),
                    points: pts(&s.pos, 1.0),
                },
                ScatterPanel {
                    caption: format!("rotation ({})", r(&s.rot)),
                    x_desc: "l2".into(),
                    y_desc: "rotation error, deg".into(),
                    points: pts(&s.rot, 1.0),
                },
                ScatterPanel {
                    caption: format!("scale ({})", r(&s.scale)),
                    x_desc: "l2".into(),
                    y_desc: "scale error, %".into(),
                    points: pts(&s.scale, 100.0),
                },
            ]
        })
        .unwrap_or_default();
    plots::scatters(
        &p,
        &format!("Fig 19: final l2 against the errors ({n_est} trials)"),
        &panels,
    )?;
    written.push(p);
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names(v: &[&str]) -> Vec<String> {
        v.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn labels_are_short() {
        assert_eq!(short_label("gradient 10"), "g10");
        assert_eq!(short_label("evolve 2"), "e2");
        assert_eq!(short_label("grid"), "grid");
    }

    #[test]
    fn paper_steps_pick_grid_step1_step2_final() {
        let n = names(&["grid", "gradient 1", "evolve 1", "gradient 2", "final"]);
        assert_eq!(paper_steps(&n), vec![0, 1, 2, 4]);
        let n = names(&["grid", "scale", "gradient 1", "evolve 1", "final"]);
        assert_eq!(paper_steps(&n), vec![0, 2, 3, 4]);
        let n = names(&["grid", "final"]);
        assert_eq!(paper_steps(&n), vec![0, 1]);
        assert_eq!(paper_steps(&names(&["final"])), vec![0]);
    }
}
