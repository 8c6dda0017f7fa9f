//! From estimator results to the JSON-lines records of MARKER.md §5, and the
//! comparison of found markers with a ground truth (MARKER.md §4 errors).
//!
//! Shared by the `quadmark` command and the tools, so that every report and
//! every Monte Carlo statistic measures errors the same way.

use crate::output::{FrameRecord, MarkerRecord, StdRecord};
use crate::reference::crlb::PoseStd;
use crate::reference::estimator::Estimate;
use crate::reference::model::{rotation_error_deg, Pose};

/// The §5 record of one estimated marker: pose with `theta_deg` in `[0, 180)`,
/// contrast points `[Xb, Yb, Xw, Yw]`, `l2`, and `std` when the estimator
/// knows it (dropped when any of its values is not finite, since JSON has no
/// number for it).
pub fn marker_record(e: &Estimate) -> MarkerRecord {
    let p = &e.params.pose;
    let c = &e.params.contrast;
    MarkerRecord {
        x: p.x,
        y: p.y,
        theta_deg: p.theta_deg(),
        sx: p.sx,
        sy: p.sy,
        contrast: [c.xb, c.yb, c.xw, c.yw],
        l2: e.l2,
        std: e.std.as_ref().and_then(std_record),
        blur_px: e.blur_px.filter(|b| b.is_finite()),
    }
}

/// One-sigma errors as a §5 `std` object; `None` when a value is not finite.
pub fn std_record(s: &PoseStd) -> Option<StdRecord> {
    let all_finite = [s.x, s.y, s.theta_deg, s.d].iter().all(|v| v.is_finite());
    all_finite.then_some(StdRecord {
        x: s.x,
        y: s.y,
        theta_deg: s.theta_deg,
        d: s.d,
    })
}

/// The §5 record of one frame.
pub fn frame_record(
    image: impl Into<String>,
    width: usize,
    height: usize,
    markers: Vec<MarkerRecord>,
) -> FrameRecord {
    FrameRecord {
        image: image.into(),
        width,
        height,
        markers,
    }
}

/// The pose a §5 record describes (`theta` back in radians).
pub fn record_pose(m: &MarkerRecord) -> Pose {
    Pose {
        x: m.x,
        y: m.y,
        theta: m.theta_deg.to_radians(),
        sx: m.sx,
        sy: m.sy,
    }
}

/// An estimate matches a true marker when their centres are closer than this
/// fraction of the true diameter: 0.35 d is the sector-disk radius
/// (`R_SECTOR * r`, MARKER.md §1), so a match means the estimated centre lies
/// on the true marker's sectors.
pub const MATCH_GATE: f64 = 0.35;

/// One estimate paired with one true marker, and its errors (MARKER.md §4).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MatchedPair {
    /// Index into the estimates.
    pub est: usize,
    /// Index into the truth.
    pub truth: usize,
    /// Distance of the centres, pixels.
    pub position_px: f64,
    /// `|theta_est - theta_true|` folded into `[0, 90]` degrees.
    pub rotation_deg: f64,
    /// `|d_est - d_true| / d_true` (a fraction, not per cent).
    pub diameter_rel: f64,
}

/// Estimates against truth: pairs, missed true markers, false positives.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Matching {
    /// One-to-one pairs, closest first.
    pub pairs: Vec<MatchedPair>,
    /// Indices of true markers no estimate matched.
    pub missed: Vec<usize>,
    /// Indices of estimates that matched no true marker.
    pub false_positives: Vec<usize>,
}

/// Pair estimates with true markers one to one, greedily by centre distance,
/// within [`MATCH_GATE`] of the true diameter. Non-finite poses never match.
///
/// # Work bound
/// `est.len() * truth.len()` distances and one sort of at most that many pairs.
pub fn match_to_truth(est: &[Pose], truth: &[Pose]) -> Matching {
    let mut cand: Vec<(f64, usize, usize)> = Vec::new();
    for (i, e) in est.iter().enumerate() {
        for (j, t) in truth.iter().enumerate() {
            let dist = (e.x - t.x).hypot(e.y - t.y);
            if dist.is_finite() && dist < MATCH_GATE * t.diameter() {
                cand.push((dist, i, j));
            }
        }
    }
    cand.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut est_used = vec![false; est.len()];
    let mut truth_used = vec![false; truth.len()];
    let mut pairs = Vec::new();
    for (dist, i, j) in cand {
        if est_used[i] || truth_used[j] {
            continue;
        }
        est_used[i] = true;
        truth_used[j] = true;
        let (e, t) = (&est[i], &truth[j]);
        pairs.push(MatchedPair {
            est: i,
            truth: j,
            position_px: dist,
            rotation_deg: rotation_error_deg(e.theta_deg(), t.theta_deg()),
            diameter_rel: (e.diameter() - t.diameter()).abs() / t.diameter(),
        });
    }
    let unused = |used: &[bool]| {
        used.iter()
            .enumerate()
            .filter(|(_, &u)| !u)
            .map(|(k, _)| k)
            .collect()
    };
    Matching {
        pairs,
        missed: unused(&truth_used),
        false_positives: unused(&est_used),
    }
}

/// Summary statistics of a set of errors.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ErrorStats {
    /// How many values.
    pub n: usize,
    /// Arithmetic mean (0 when empty).
    pub mean: f64,
    /// Root mean square (0 when empty).
    pub rms: f64,
    /// Largest value (0 when empty).
    pub max: f64,
}

impl ErrorStats {
    /// The statistics of `values`.
    pub fn of(values: impl IntoIterator<Item = f64>) -> Self {
        let (mut n, mut sum, mut sum2, mut max) = (0usize, 0.0, 0.0, 0.0f64);
        for v in values {
            n += 1;
            sum += v;
            sum2 += v * v;
            max = max.max(v);
        }
        if n == 0 {
            return ErrorStats {
                n,
                mean: 0.0,
                rms: 0.0,
                max: 0.0,
            };
        }
        ErrorStats {
            n,
            mean: sum / n as f64,
            rms: (sum2 / n as f64).sqrt(),
            max,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reference::model::{Contrast, Params};

    fn pose(x: f64, y: f64, theta_deg: f64, d: f64) -> Pose {
        Pose {
            x,
            y,
            theta: theta_deg.to_radians(),
            sx: d / 2.0,
            sy: d / 2.0,
        }
    }

    #[test]
    fn record_carries_every_field_and_folds_theta() {
        let e = Estimate {
            params: Params {
                pose: Pose {
                    x: 10.25,
                    y: 20.5,
                    theta: (-30.0f64).to_radians(),
                    sx: 15.0,
                    sy: 14.0,
                },
                contrast: Contrast {
                    xb: 0.1,
                    yb: 0.2,
                    xw: 0.9,
                    yw: 0.8,
                },
            },
            l2: 1.5,
            std: Some(PoseStd {
                x: 0.01,
                y: 0.02,
                theta_deg: 0.1,
                d: 0.03,
            }),
            n_pixels: 100,
            r2: 0.9,
            blur_px: Some(1.25),
        };
        let r = marker_record(&e);
        assert_eq!((r.x, r.y, r.sx, r.sy, r.l2), (10.25, 20.5, 15.0, 14.0, 1.5));
        assert!((r.theta_deg - 150.0).abs() < 1e-9, "{}", r.theta_deg);
        assert_eq!(r.contrast, [0.1, 0.2, 0.9, 0.8]);
        let s = r.std.unwrap();
        assert_eq!((s.x, s.y, s.theta_deg, s.d), (0.01, 0.02, 0.1, 0.03));
        let back = record_pose(&r);
        assert!((back.theta.to_degrees() - 150.0).abs() < 1e-9);

        let json = serde_json::to_string(&frame_record("a.pgm", 4, 3, vec![r])).unwrap();
        assert!(
            json.starts_with(r#"{"image":"a.pgm","width":4,"height":3,"markers":[{"x":10.25"#),
            "{json}"
        );
        assert!(json.contains(r#""std":{"x":0.01"#), "{json}");
        assert!(json.contains(r#""blur_px":1.25"#), "{json}");
    }

    #[test]
    fn non_finite_std_is_dropped() {
        let s = PoseStd {
            x: f64::INFINITY,
            y: 0.1,
            theta_deg: 0.1,
            d: f64::NAN,
        };
        assert_eq!(std_record(&s), None);
    }

    #[test]
    fn matching_is_one_to_one_and_gated() {
        let truth = [
            pose(10.0, 10.0, 10.0, 30.0),
            pose(100.0, 10.0, 170.0, 30.0),
            pose(200.0, 200.0, 0.0, 30.0),
        ];
        let est = [
            pose(100.3, 10.4, 5.0, 31.5), // truth 1: 0.5 px, 15 deg (folded), 5 %
            pose(10.1, 10.0, 12.0, 30.0), // truth 0
            pose(10.0, 12.0, 12.0, 30.0), // also near truth 0, but farther: false positive
            pose(50.0, 50.0, 0.0, 30.0),  // nowhere: false positive
            pose(f64::NAN, 0.0, 0.0, 30.0),
        ];
        let m = match_to_truth(&est, &truth);
        assert_eq!(m.pairs.len(), 2);
        assert_eq!((m.pairs[0].est, m.pairs[0].truth), (1, 0));
        let p = m.pairs[1];
        assert_eq!((p.est, p.truth), (0, 1));
        assert!((p.position_px - 0.5).abs() < 1e-9);
        assert!((p.rotation_deg - 15.0).abs() < 1e-9);
        assert!((p.diameter_rel - 0.05).abs() < 1e-9);
        assert_eq!(m.missed, vec![2]);
        assert_eq!(m.false_positives, vec![2, 3, 4]);
        // Just outside the gate of 0.35 d = 10.5 px.
        assert!(match_to_truth(&[pose(20.6, 10.0, 0.0, 30.0)], &truth[..1])
            .pairs
            .is_empty());
    }

    #[test]
    fn stats() {
        let s = ErrorStats::of([3.0, 4.0]);
        assert_eq!((s.n, s.mean, s.max), (2, 3.5, 4.0));
        assert!((s.rms - 12.5f64.sqrt()).abs() < 1e-12);
        assert_eq!(ErrorStats::of([]).n, 0);
        assert_eq!(ErrorStats::of([]).rms, 0.0);
    }
}
