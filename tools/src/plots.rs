//! SVG figures with plotters: box plots, histogram panels, scatter panels.
//!
//! Text needs no font files: with plotters' default features off, text sizes
//! are estimated by its built-in naive metric and the SVG backend writes real
//! `<text>` elements that the viewer renders with its own fonts. So the
//! figures carry titles and axis labels on any machine, CI included.
//!
//! Each panel clips its axes at a high percentile so a handful of gross
//! failures cannot squash the distribution; the caption says how many values
//! lie beyond (histograms count them into the last bin).

use crate::stats;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use std::path::{Path, PathBuf};

/// Why a figure could not be written.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// plotters failed to draw or to write the file.
    #[error("{path}: cannot draw the figure: {msg}")]
    Draw {
        /// The figure file.
        path: PathBuf,
        /// What plotters reported.
        msg: String,
    },
}

/// Percentile at which panel axes are clipped.
pub const CLIP_PERCENTILE: f64 = 99.0;

const FONT: &str = "sans-serif";

fn draw_err(path: &Path) -> impl Fn(&dyn std::fmt::Display) -> PlotError + '_ {
    move |e| PlotError::Draw {
        path: path.to_path_buf(),
        msg: e.to_string(),
    }
}

/// `(lo, hi)` widened to a non-empty range.
fn nonempty(lo: f64, hi: f64) -> (f64, f64) {
    if !(hi - lo).is_finite() || hi - lo < 1e-12 {
        let m = if lo.is_finite() { lo } else { 0.0 };
        (m - 0.5, m + 0.5)
    } else {
        (lo, hi)
    }
}

/// One box of a box plot (Tukey: whiskers at the farthest values within 1.5 IQR).
#[derive(Debug, Clone, PartialEq)]
pub struct BoxStats {
    /// First quartile.
    pub q1: f64,
    /// Median.
    pub median: f64,
    /// Third quartile.
    pub q3: f64,
    /// Lower whisker end.
    pub lo: f64,
    /// Upper whisker end.
    pub hi: f64,
    /// Values beyond the whiskers.
    pub outliers: Vec<f64>,
}

impl BoxStats {
    /// The box of `v`; `None` for an empty slice.
    pub fn of(v: &[f64]) -> Option<BoxStats> {
        let s = stats::sorted(v);
        let q1 = stats::percentile_sorted(&s, 25.0)?;
        let median = stats::percentile_sorted(&s, 50.0)?;
        let q3 = stats::percentile_sorted(&s, 75.0)?;
        let (fl, fh) = (q1 - 1.5 * (q3 - q1), q3 + 1.5 * (q3 - q1));
        let inside: Vec<f64> = s.iter().copied().filter(|&x| x >= fl && x <= fh).collect();
        Some(BoxStats {
            q1,
            median,
            q3,
            lo: stats::min(&inside).unwrap_or(q1),
            hi: stats::max(&inside).unwrap_or(q3),
            outliers: s.iter().copied().filter(|&x| x < fl || x > fh).collect(),
        })
    }
}

/// A box plot, one box per group, labelled below the axis (Fig 15).
///
/// # Errors
/// [`PlotError`] when plotters cannot draw or write `path`.
pub fn boxplot(
    path: &Path,
    title: &str,
    y_desc: &str,
    labels: &[String],
    groups: &[Vec<f64>],
) -> Result<(), PlotError> {
    let e = draw_err(path);
    let boxes: Vec<Option<BoxStats>> = groups.iter().map(|g| BoxStats::of(g)).collect();
    let all: Vec<f64> = groups.iter().flatten().copied().collect();
    let (lo, hi) = nonempty(
        stats::min(&all).unwrap_or(0.0).min(0.0),
        stats::max(&all).unwrap_or(1.0),
    );
    let (lo, hi) = (lo, hi + 0.05 * (hi - lo));
    let n = groups.len().max(1);
    let width = (120 + 60 * n).clamp(900, 1800) as u32;
    let root = SVGBackend::new(path, (width, 520)).into_drawing_area();
    root.fill(&WHITE).map_err(|x| e(&x))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, (FONT, 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(-0.5f64..(n as f64 - 0.5), lo..hi)
        .map_err(|x| e(&x))?;
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels(0)
        .x_label_formatter(&|_| String::new())
        .y_desc(y_desc)
        .draw()
        .map_err(|x| e(&x))?;
    let fill = RGBColor(70, 110, 200).mix(0.35).filled();
    let edge = RGBColor(30, 60, 140).stroke_width(1);
    let med = RGBColor(200, 30, 30).stroke_width(2);
    for (i, b) in boxes.iter().enumerate() {
        let Some(b) = b else { continue };
        let x = i as f64;
        let (l, r) = (x - 0.3, x + 0.3);
        chart
            .draw_series([
                Rectangle::new([(l, b.q1), (r, b.q3)], fill),
                Rectangle::new([(l, b.q1), (r, b.q3)], edge),
            ])
            .map_err(|x| e(&x))?;
        chart
            .draw_series([
                PathElement::new(vec![(x, b.q3), (x, b.hi)], edge),
                PathElement::new(vec![(x, b.q1), (x, b.lo)], edge),
                PathElement::new(vec![(x - 0.15, b.hi), (x + 0.15, b.hi)], edge),
                PathElement::new(vec![(x - 0.15, b.lo), (x + 0.15, b.lo)], edge),
                PathElement::new(vec![(l, b.median), (r, b.median)], med),
            ])
            .map_err(|x| e(&x))?;
        chart
            .draw_series(b.outliers.iter().map(|&y| Circle::new((x, y), 2, edge)))
            .map_err(|x| e(&x))?;
    }
    let style = TextStyle::from((FONT, 13).into_font()).pos(Pos::new(HPos::Center, VPos::Top));
    for (i, l) in labels.iter().enumerate() {
        let (px, py) = chart.backend_coord(&(i as f64, lo));
        root.draw(&Text::new(l.clone(), (px, py + 6), style.clone()))
            .map_err(|x| e(&x))?;
    }
    root.present().map_err(|x| e(&x))
}

/// One panel of a histogram figure.
#[derive(Debug, Clone, PartialEq)]
pub struct HistPanel {
    /// Panel caption.
    pub caption: String,
    /// The values.
    pub values: Vec<f64>,
    /// Upper end of this panel's x axis; `None`: the range shared by all
    /// panels without one (their pooled 99th percentile).
    pub hi: Option<f64>,
}

/// Bin counts of `v` over `[0, hi)` in `bins` equal bins, values `>= hi`
/// counted into the last bin (negative values into the first).
pub fn bin_counts(v: &[f64], hi: f64, bins: usize) -> Vec<usize> {
    let mut c = vec![0usize; bins.max(1)];
    let last = c.len() - 1;
    for &x in v {
        let k = if hi > 0.0 {
            (x / hi * c.len() as f64).floor()
        } else {
            0.0
        };
        c[(k.max(0.0) as usize).min(last)] += 1;
    }
    c
}

/// Histogram panels side by side, x from 0 to [`HistPanel::hi`] or else to
/// the pooled 99th percentile of the panels that have none (Figs 16–18).
/// Values beyond a panel's range are counted into its last bin.
///
/// # Errors
/// [`PlotError`] when plotters cannot draw or write `path`.
pub fn histograms(
    path: &Path,
    title: &str,
    x_desc: &str,
    panels: &[HistPanel],
    bins: usize,
) -> Result<(), PlotError> {
    let e = draw_err(path);
    let pooled: Vec<f64> = panels
        .iter()
        .filter(|p| p.hi.is_none())
        .flat_map(|p| p.values.iter().copied())
        .collect();
    let shared = stats::percentile(&pooled, CLIP_PERCENTILE).unwrap_or(1.0);
    let n = panels.len().max(1);
    let root = SVGBackend::new(path, (420 * n as u32, 400)).into_drawing_area();
    root.fill(&WHITE).map_err(|x| e(&x))?;
    let root = root.titled(title, (FONT, 22)).map_err(|x| e(&x))?;
    for (area, p) in root.split_evenly((1, n)).iter().zip(panels) {
        let (_, hi) = nonempty(0.0, p.hi.unwrap_or(shared));
        histogram_panel(area, p, x_desc, hi, bins).map_err(|x| e(&x))?;
    }
    root.present().map_err(|x| e(&x))
}

fn histogram_panel(
    area: &DrawingArea<SVGBackend, Shift>,
    p: &HistPanel,
    x_desc: &str,
    hi: f64,
    bins: usize,
) -> Result<(), DrawingAreaErrorKind<std::io::Error>> {
    let counts = bin_counts(&p.values, hi, bins);
    let top = counts.iter().copied().max().unwrap_or(0).max(1) as f64 * 1.1;
    let beyond = p.values.iter().filter(|&&x| x >= hi).count();
    let caption = match (stats::mean(&p.values), beyond) {
        (Some(m), 0) => format!("{} (mean {m:.3})", p.caption),
        (Some(m), b) => format!("{} (mean {m:.3}; {b} >= {hi:.3} in last bin)", p.caption),
        (None, _) => format!("{} (no data)", p.caption),
    };
    let mut chart = ChartBuilder::on(area)
        .caption(caption, (FONT, 14))
        .margin(10)
        .x_label_area_size(36)
        .y_label_area_size(44)
        .build_cartesian_2d(0.0..hi, 0.0..top)?;
    chart
        .configure_mesh()
        .x_desc(x_desc)
        .y_desc("trials")
        .draw()?;
    let w = hi / counts.len() as f64;
    let fill = RGBColor(70, 110, 200).mix(0.6).filled();
    chart.draw_series(
        counts
            .iter()
            .enumerate()
            .filter(|(_, &c)| c > 0)
            .map(|(k, &c)| {
                let x0 = k as f64 * w;
                Rectangle::new([(x0, 0.0), (x0 + w, c as f64)], fill)
            }),
    )?;
    Ok(())
}

/// One panel of a scatter figure.
#[derive(Debug, Clone, PartialEq)]
pub struct ScatterPanel {
    /// Panel caption.
    pub caption: String,
    /// x-axis label.
    pub x_desc: String,
    /// y-axis label.
    pub y_desc: String,
    /// The points.
    pub points: Vec<(f64, f64)>,
}

/// Scatter panels side by side, each clipped at the 99th percentile of either
/// coordinate (Fig 19).
///
/// # Errors
/// [`PlotError`] when plotters cannot draw or write `path`.
pub fn scatters(path: &Path, title: &str, panels: &[ScatterPanel]) -> Result<(), PlotError> {
    let e = draw_err(path);
    let n = panels.len().max(1);
    let root = SVGBackend::new(path, (440 * n as u32, 420)).into_drawing_area();
    root.fill(&WHITE).map_err(|x| e(&x))?;
    let root = root.titled(title, (FONT, 22)).map_err(|x| e(&x))?;
    for (area, p) in root.split_evenly((1, n)).iter().zip(panels) {
        scatter_panel(area, p).map_err(|x| e(&x))?;
    }
    root.present().map_err(|x| e(&x))
}

fn scatter_panel(
    area: &DrawingArea<SVGBackend, Shift>,
    p: &ScatterPanel,
) -> Result<(), DrawingAreaErrorKind<std::io::Error>> {
    let xs: Vec<f64> = p.points.iter().map(|q| q.0).collect();
    let ys: Vec<f64> = p.points.iter().map(|q| q.1).collect();
    let (x0, x1) = nonempty(
        stats::min(&xs).unwrap_or(0.0),
        stats::percentile(&xs, CLIP_PERCENTILE).unwrap_or(1.0),
    );
    let (y0, y1) = nonempty(
        0.0f64.min(stats::min(&ys).unwrap_or(0.0)),
        stats::percentile(&ys, CLIP_PERCENTILE).unwrap_or(1.0),
    );
    let (x0, x1) = (x0 - 0.03 * (x1 - x0), x1 + 0.03 * (x1 - x0));
    let y1 = y1 + 0.03 * (y1 - y0);
    let inside = |q: &&(f64, f64)| q.0 >= x0 && q.0 <= x1 && q.1 >= y0 && q.1 <= y1;
    let beyond = p.points.len() - p.points.iter().filter(inside).count();
    let caption = if beyond > 0 {
        format!("{} ({beyond} beyond the axes)", p.caption)
    } else {
        p.caption.clone()
    };
    let mut chart = ChartBuilder::on(area)
        .caption(caption, (FONT, 14))
        .margin(10)
        .x_label_area_size(36)
        .y_label_area_size(52)
        .build_cartesian_2d(x0..x1, y0..y1)?;
    chart
        .configure_mesh()
        .x_desc(p.x_desc.as_str())
        .y_desc(p.y_desc.as_str())
        .draw()?;
    let dot = RGBColor(30, 60, 140).mix(0.5).filled();
    chart.draw_series(
        p.points
            .iter()
            .filter(inside)
            .map(|&q| Circle::new(q, 2, dot)),
    )?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_stats_whiskers_and_outliers() {
        let mut v: Vec<f64> = (1..=9).map(f64::from).collect();
        v.push(100.0);
        let b = BoxStats::of(&v).unwrap();
        assert_eq!((b.q1, b.median, b.q3), (3.25, 5.5, 7.75));
        assert_eq!((b.lo, b.hi), (1.0, 9.0));
        assert_eq!(b.outliers, vec![100.0]);
        assert!(BoxStats::of(&[]).is_none());
        let one = BoxStats::of(&[2.0]).unwrap();
        assert_eq!((one.lo, one.hi, one.median), (2.0, 2.0, 2.0));
    }

    #[test]
    fn bins_clip_into_the_edges() {
        assert_eq!(
            bin_counts(&[0.0, 0.49, 0.5, 0.99, 1.0, 7.0, -1.0], 1.0, 2),
            vec![3, 4]
        );
        assert_eq!(bin_counts(&[], 1.0, 3), vec![0, 0, 0]);
        assert_eq!(bin_counts(&[0.3], 0.0, 0), vec![1]);
    }
}
