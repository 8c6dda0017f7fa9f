//! `quadmark check`: the fixed-point engine against the f64 reference on the
//! same frames — markers paired one to one, their differences, and the
//! tolerances the fixed-point engine is held to.
//!
//! Pairing: [`crate::report::match_to_truth`] with the f64 estimates in the
//! place of the truth (greedy by centre distance, within 0.35 of the f64
//! diameter). A marker of one engine left without partner is "missing in the
//! other engine".

use crate::latency::Summary;
use crate::output::MarkerRecord;
use crate::reference::model::rotation_error_deg;
use crate::report;
use serde::Serialize;

/// Default tolerance on the 99th percentile of the centre difference
/// `hypot(dx, dy)`, pixels. The fixed-vs-float Monte Carlo (600 trials,
/// sigma 0.2, `docs/results/montecarlo-fixed-sigma0.2.md`) measures a p99
/// centre distance of 0.0088 px; 0.02 px leaves a factor of about 2.3.
pub const TOL_POSITION_PX: f64 = 0.02;
/// Default tolerance on the p99 of `|dtheta|` (folded modulo 180 degrees),
/// degrees: measured 0.106 degrees at sigma 0.2 (the same Monte Carlo), so
/// 0.2 is 1.9 times that.
pub const TOL_THETA_DEG: f64 = 0.2;
/// Default tolerance on the p99 of `|dd|` (diameter `sx + sy`), pixels:
/// measured 0.013 px at sigma 0.2, so 0.03 is 2.3 times that.
pub const TOL_DIAMETER_PX: f64 = 0.03;
/// Default largest share of markers found by one engine only: 1 %.
pub const TOL_MISSING_FRACTION: f64 = 0.01;

/// The tolerances `check` applies.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Tolerances {
    /// p99 of `hypot(dx, dy)`, pixels.
    pub position_px: f64,
    /// p99 of `|dtheta|`, degrees.
    pub theta_deg: f64,
    /// p99 of `|dd|`, pixels.
    pub diameter_px: f64,
    /// Largest share of one-engine-only markers among all markers.
    pub missing_fraction: f64,
}

impl Default for Tolerances {
    fn default() -> Self {
        Tolerances {
            position_px: TOL_POSITION_PX,
            theta_deg: TOL_THETA_DEG,
            diameter_px: TOL_DIAMETER_PX,
            missing_fraction: TOL_MISSING_FRACTION,
        }
    }
}

/// One marker both engines found, and how far apart their estimates are.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct MarkerDiff {
    /// The f64 estimate's centre column.
    pub x: f64,
    /// The f64 estimate's centre row.
    pub y: f64,
    /// `x_fixed - x_float`, pixels.
    pub dx: f64,
    /// `y_fixed - y_float`, pixels.
    pub dy: f64,
    /// `|theta_fixed - theta_float|` folded into `[0, 90]` degrees.
    pub dtheta_deg: f64,
    /// `d_fixed - d_float` (`d = sx + sy`), pixels.
    pub dd: f64,
}

/// A marker only one engine found.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Unpaired {
    /// Its centre column.
    pub x: f64,
    /// Its centre row.
    pub y: f64,
    /// Its diameter, pixels.
    pub d: f64,
}

/// One frame compared: `check`'s JSON line.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FrameComparison {
    /// The frame's name.
    pub image: String,
    /// Markers the fixed-point engine found.
    pub fixed: usize,
    /// Markers the f64 engine found.
    pub float: usize,
    /// Markers both found.
    pub pairs: Vec<MarkerDiff>,
    /// Found by the fixed-point engine only.
    pub only_fixed: Vec<Unpaired>,
    /// Found by the f64 engine only.
    pub only_float: Vec<Unpaired>,
    /// Per engine, markers of the ground truth it missed (sources with a
    /// truth only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub truth: Option<TruthCheck>,
}

/// Both engines against the ground truth of a frame.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TruthCheck {
    /// True markers in the frame.
    pub markers: usize,
    /// Centre errors of the fixed-point engine's matches, pixels.
    pub fixed_errors_px: Vec<f64>,
    /// Centre errors of the f64 engine's matches, pixels.
    pub float_errors_px: Vec<f64>,
    /// True markers the fixed-point engine missed.
    pub fixed_missed: usize,
    /// True markers the f64 engine missed.
    pub float_missed: usize,
}

fn unpaired(m: &MarkerRecord) -> Unpaired {
    Unpaired {
        x: m.x,
        y: m.y,
        d: m.sx + m.sy,
    }
}

/// Pair the two engines' markers of one frame and take their differences.
pub fn compare(image: &str, fixed: &[MarkerRecord], float: &[MarkerRecord]) -> FrameComparison {
    let fp: Vec<_> = fixed.iter().map(report::record_pose).collect();
    let rp: Vec<_> = float.iter().map(report::record_pose).collect();
    let m = report::match_to_truth(&fp, &rp);
    let pairs = m
        .pairs
        .iter()
        .map(|p| {
            let (a, b) = (&fixed[p.est], &float[p.truth]);
            MarkerDiff {
                x: b.x,
                y: b.y,
                dx: a.x - b.x,
                dy: a.y - b.y,
                dtheta_deg: rotation_error_deg(a.theta_deg, b.theta_deg),
                dd: (a.sx + a.sy) - (b.sx + b.sy),
            }
        })
        .collect();
    FrameComparison {
        image: image.to_string(),
        fixed: fixed.len(),
        float: float.len(),
        pairs,
        only_fixed: m
            .false_positives
            .iter()
            .map(|&k| unpaired(&fixed[k]))
            .collect(),
        only_float: m.missed.iter().map(|&k| unpaired(&float[k])).collect(),
        truth: None,
    }
}

/// Both engines' markers against a frame's true poses.
pub fn against_truth(
    fixed: &[MarkerRecord],
    float: &[MarkerRecord],
    truth: &[crate::reference::model::Params],
) -> TruthCheck {
    let tp: Vec<_> = truth.iter().map(|p| p.pose).collect();
    let one = |recs: &[MarkerRecord]| {
        let poses: Vec<_> = recs.iter().map(report::record_pose).collect();
        report::match_to_truth(&poses, &tp)
    };
    let (a, b) = (one(fixed), one(float));
    TruthCheck {
        markers: truth.len(),
        fixed_errors_px: a.pairs.iter().map(|p| p.position_px).collect(),
        float_errors_px: b.pairs.iter().map(|p| p.position_px).collect(),
        fixed_missed: a.missed.len(),
        float_missed: b.missed.len(),
    }
}

/// The differences over a whole run, and the verdict.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CheckSummary {
    /// Frames compared.
    pub frames: usize,
    /// Markers both engines found.
    pub pairs: usize,
    /// Markers the fixed-point engine alone found.
    pub only_fixed: usize,
    /// Markers the f64 engine alone found.
    pub only_float: usize,
    /// `|dx|`, pixels.
    pub dx: Summary,
    /// `|dy|`, pixels.
    pub dy: Summary,
    /// `hypot(dx, dy)`, pixels.
    pub dpos: Summary,
    /// `|dtheta|`, degrees.
    pub dtheta_deg: Summary,
    /// `|dd|`, pixels.
    pub dd: Summary,
    /// `(only_fixed + only_float) / (pairs + only_fixed + only_float)`.
    pub missing_fraction: f64,
}

impl CheckSummary {
    /// Summarise the frames compared.
    pub fn of(frames: &[FrameComparison]) -> Self {
        let pairs = || frames.iter().flat_map(|f| f.pairs.iter());
        let only_fixed = frames.iter().map(|f| f.only_fixed.len()).sum::<usize>();
        let only_float = frames.iter().map(|f| f.only_float.len()).sum::<usize>();
        let n = pairs().count();
        let all = n + only_fixed + only_float;
        CheckSummary {
            frames: frames.len(),
            pairs: n,
            only_fixed,
            only_float,
            dx: Summary::of(pairs().map(|p| p.dx.abs())),
            dy: Summary::of(pairs().map(|p| p.dy.abs())),
            dpos: Summary::of(pairs().map(|p| p.dx.hypot(p.dy))),
            dtheta_deg: Summary::of(pairs().map(|p| p.dtheta_deg)),
            dd: Summary::of(pairs().map(|p| p.dd.abs())),
            missing_fraction: if all == 0 {
                0.0
            } else {
                (only_fixed + only_float) as f64 / all as f64
            },
        }
    }

    /// What exceeds the tolerances, one sentence each; empty when the check
    /// passes. A run without a single pair fails (nothing was compared).
    pub fn violations(&self, tol: &Tolerances) -> Vec<String> {
        let mut v = Vec::new();
        if self.pairs == 0 {
            v.push("no marker was found by both engines: nothing to compare".to_string());
        }
        let mut over = |what: &str, got: f64, limit: f64, unit: &str| {
            // NaN fails too.
            if got.partial_cmp(&limit).is_none_or(|o| o.is_gt()) {
                v.push(format!("p99 {what} {got:.4} {unit} exceeds {limit} {unit}"));
            }
        };
        over("|dpos|", self.dpos.p99, tol.position_px, "px");
        over("|dtheta|", self.dtheta_deg.p99, tol.theta_deg, "deg");
        over("|dd|", self.dd.p99, tol.diameter_px, "px");
        if self.missing_fraction > tol.missing_fraction {
            v.push(format!(
                "{} of {} markers ({:.2} %) were found by one engine only (fixed only {}, float only {}), more than {} %",
                self.only_fixed + self.only_float,
                self.pairs + self.only_fixed + self.only_float,
                100.0 * self.missing_fraction,
                self.only_fixed,
                self.only_float,
                100.0 * tol.missing_fraction
            ));
        }
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rec(x: f64, y: f64, theta_deg: f64, d: f64) -> MarkerRecord {
        MarkerRecord {
            x,
            y,
            theta_deg,
            sx: d / 2.0,
            sy: d / 2.0,
            contrast: [0.0, 0.0, 1.0, 1.0],
            l2: 1.0,
            std: None,
            blur_px: None,
        }
    }

    #[test]
    fn pairs_differences_and_unpaired_markers() {
        let fixed = [rec(10.01, 20.0, 179.9, 30.02), rec(200.0, 10.0, 0.0, 30.0)];
        let float = [rec(10.0, 20.0, 0.05, 30.0), rec(100.0, 100.0, 0.0, 30.0)];
        let c = compare("f", &fixed, &float);
        assert_eq!((c.fixed, c.float, c.pairs.len()), (2, 2, 1));
        let p = c.pairs[0];
        assert!((p.dx - 0.01).abs() < 1e-9 && p.dy.abs() < 1e-12);
        // 179.9 and 0.05 are 0.15 degrees apart modulo 180.
        assert!((p.dtheta_deg - 0.15).abs() < 1e-9, "{}", p.dtheta_deg);
        assert!((p.dd - 0.02).abs() < 1e-9);
        assert_eq!(
            c.only_fixed,
            vec![Unpaired {
                x: 200.0,
                y: 10.0,
                d: 30.0
            }]
        );
        assert_eq!(c.only_float.len(), 1);
        let json = serde_json::to_string(&c).unwrap();
        assert!(
            json.starts_with(r#"{"image":"f","fixed":2,"float":2,"pairs":[{"#),
            "{json}"
        );
    }

    #[test]
    fn verdict_against_tolerances() {
        let good: Vec<FrameComparison> = (0..200)
            .map(|k| {
                compare(
                    "f",
                    &[rec(10.001 + k as f64 * 1e-5, 20.0, 1.0, 30.0)],
                    &[rec(10.0, 20.0, 1.0, 30.0)],
                )
            })
            .collect();
        let s = CheckSummary::of(&good);
        assert_eq!((s.frames, s.pairs, s.only_fixed), (200, 200, 0));
        assert!(
            s.violations(&Tolerances::default()).is_empty(),
            "{:?}",
            s.violations(&Tolerances::default())
        );
        // Two one-engine markers in 200: exactly 1 % passes, three fail.
        let mut bad = good.clone();
        bad[0] = compare("f", &[], &[rec(10.0, 20.0, 1.0, 30.0)]);
        bad[1] = compare("f", &[], &[rec(10.0, 20.0, 1.0, 30.0)]);
        assert!(CheckSummary::of(&bad)
            .violations(&Tolerances::default())
            .is_empty());
        bad[2] = compare("f", &[rec(10.0, 20.0, 1.0, 30.0)], &[]);
        let v = CheckSummary::of(&bad).violations(&Tolerances::default());
        assert_eq!(v.len(), 1, "{v:?}");
        assert!(v[0].contains("one engine only"), "{v:?}");
        // Beyond each tolerance.
        let far = vec![
            compare(
                "f",
                &[rec(10.1, 20.0, 1.5, 30.1)],
                &[rec(10.0, 20.0, 1.0, 30.0)]
            );
            10
        ];
        let v = CheckSummary::of(&far).violations(&Tolerances::default());
        assert_eq!(v.len(), 3, "{v:?}");
        // Nothing compared is a failure, not a pass.
        assert!(!CheckSummary::of(&[])
            .violations(&Tolerances::default())
            .is_empty());
    }
}
