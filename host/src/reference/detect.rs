//! Stage 1, detect: candidate marker centres in a whole frame.
//!
//! A four-sector marker's centre is a saddle: on a small circle around it the
//! intensity alternates white, black, white, black. The response is the ChESS
//! corner measure (Bennett & Lasenby 2014) on 16 samples of a circle of radius
//! `r` inside the sector disk of the smallest marker, after a 3x3 box filter:
//!
//! `R = SR - DR - 16 MR`, with the sum response `SR = sum_{n<4} |I_n + I_{n+8} -
//! I_{n+4} - I_{n+12}|` (the alternation), the diff response `DR = sum_{n<8} |I_n
//! \- I_{n+8}|` (high on plain edges, which are not saddles) and the mean
//! response `MR` (ring mean against centre mean, high on blobs and line ends).
//! It is rotation invariant, integer-friendly and needs `2r + 3` line buffers,
//! which is why the firmware and the FPGA use it too. Any X-shaped crossing of
//! edges responds; the model fit, not the detector, decides what is a marker.

/// Detector settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DetectConfig {
    /// Radius of the sampling circle, pixels.
    pub radius: usize,
    /// Radius of a second, wider circle (0: none): the response is the
    /// larger of the two circles' (see [`response`]).
    pub outer_radius: usize,
    /// Smallest response kept, in intensity units (`0..1` per sample).
    pub threshold: f64,
    /// A candidate must be the largest response within this many pixels.
    pub nms_radius: usize,
    /// Most candidates returned (the strongest are kept).
    pub max_candidates: usize,
    /// The threshold that follows the frame's noise ([`row_thresholds`]);
    /// `None`: `threshold` everywhere. `threshold` applies until it has its
    /// samples.
    pub adaptive: Option<AdaptiveThreshold>,
}

/// The noise-following threshold (the firmware's `detect::Adaptive`):
/// `clamp(gain * median |R|, floor, cap)`, intensity units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdaptiveThreshold {
    /// Lowest threshold.
    pub floor: f64,
    /// Highest threshold.
    pub cap: f64,
    /// Threshold per unit of the median `|R|` (used in thousandths).
    pub gain: f64,
}

impl AdaptiveThreshold {
    /// The defaults: floor 0.4 (the fixed threshold's), cap 2.0, gain 1.2
    /// (the firmware's `Adaptive::DEFAULT`, where the measurements are).
    pub const DEFAULT: AdaptiveThreshold = AdaptiveThreshold {
        floor: 0.4,
        cap: 2.0,
        gain: 1.2,
    };
}

/// A response in intensity units as the firmware's integer `R9 = 20655 R`
/// (`9 * 9 * 255`: box sums of raw samples instead of box means of
/// intensities); exact, as `R` is a sum of box means to within `1e-12`.
fn r9(v: f64) -> i64 {
    (v * 20655.0).round() as i64
}

/// An intensity-unit threshold as the firmware's: `ceil(20655 t)`.
fn t9(t: f64) -> i64 {
    (t * 20655.0 - 1e-6).ceil() as i64
}

/// The threshold of each row `j` of a `w x h` response image, in `R9`
/// units (the firmware's streaming bookkeeping on the same integers): a
/// histogram of `|R9| >> 10` in 64 bins (the last takes the rest) over
/// every 16th column of the rows where the ring fits, from the first such
/// column; after row `k`, row `k - nms_radius` takes `clamp(ceil(gain_1000
/// (1024 b + 512) / 1000), floor, cap)` with `b` the first bin whose
/// cumulative count reaches half the total, the rows after the last one
/// the final histogram's; below 512 samples `threshold`; at the end of a
/// row with 16384 samples or more every bin is halved, rounded up.
pub fn row_thresholds(resp: &[f64], w: usize, h: usize, cfg: &DetectConfig) -> Vec<i64> {
    let fixed = t9(cfg.threshold);
    let mut out = vec![fixed; h];
    let Some(a) = cfg.adaptive else {
        return out;
    };
    let m = cfg.radius + 1;
    if w < 2 * m + 1 || h < 2 * m + 1 || resp.len() != w * h {
        return out;
    }
    let (floor, cap, gain) = (t9(a.floor), t9(a.cap), (a.gain * 1000.0).round() as i64);
    let mut bins = [0u32; 64];
    let mut total = 0u32;
    let thr = |bins: &[u32; 64], total: u32| -> i64 {
        if total < 512 {
            return fixed;
        }
        let mut cum = 0;
        let b = bins
            .iter()
            .position(|&x| {
                cum += x;
                2 * cum >= total
            })
            .unwrap_or(63) as i64;
        ((gain * (1024 * b + 512) + 999) / 1000).clamp(floor, cap.max(floor))
    };
    let last = h - 1 - m;
    let n = cfg.nms_radius;
    for k in m..=last {
        for i in (m..w - m).step_by(16) {
            let b = (r9(resp[k * w + i]).unsigned_abs() >> 10).min(63) as usize;
            bins[b] += 1;
            total += 1;
        }
        if total >= 16384 {
            for x in &mut bins {
                *x = x.div_ceil(2);
            }
            total = bins.iter().sum();
        }
        if k >= m + n {
            out[k - n] = thr(&bins, total);
        }
    }
    for row in out
        .iter_mut()
        .take(last + 1)
        .skip((last + 1).saturating_sub(n).max(m))
    {
        *row = thr(&bins, total);
    }
    out
}

impl DetectConfig {
    /// Defaults for markers of diameter `d_min..=d_max`: the circle at half the
    /// smallest sector-disk radius (`0.7 d_min / 2`), at least 3 px.
    pub fn for_diameters(d_min: f64, _d_max: f64) -> Self {
        let radius = ((0.5 * 0.35 * d_min).round() as usize).max(3);
        let outer = (3.0 * d_min / 10.0).round() as usize;
        DetectConfig {
            radius,
            outer_radius: if outer > radius + 1 { outer } else { 0 },
            threshold: 0.4,
            nms_radius: radius.max(3),
            max_candidates: 1000,
            adaptive: Some(AdaptiveThreshold::DEFAULT),
        }
    }
}

impl DetectConfig {
    /// The larger circle's radius: where the frame holds `reach + 1` px
    /// around a pixel, both circles give its response.
    pub fn reach(&self) -> usize {
        self.radius.max(self.outer_radius)
    }
}

/// A candidate centre.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Candidate {
    /// Column, pixels (sub-pixel from a quadratic fit of the response peak).
    pub x: f64,
    /// Row, pixels.
    pub y: f64,
    /// Detector response at the peak.
    pub response: f64,
}

/// The 16 ring offsets, counter-clockwise from `+x`.
fn ring_offsets(r: usize) -> [(i64, i64); 16] {
    let mut out = [(0i64, 0i64); 16];
    for (k, o) in out.iter_mut().enumerate() {
        let a = k as f64 * std::f64::consts::TAU / 16.0;
        *o = (
            (r as f64 * a.cos()).round() as i64,
            (r as f64 * a.sin()).round() as i64,
        );
    }
    out
}

/// 3x3 box filter with edge replication.
fn box3(pix: &[f64], w: usize, h: usize) -> Vec<f64> {
    let mut out = vec![0.0; w * h];
    for j in 0..h {
        for i in 0..w {
            let mut acc = 0.0;
            for dj in -1i64..=1 {
                for di in -1i64..=1 {
                    let ii = (i as i64 + di).clamp(0, w as i64 - 1) as usize;
                    let jj = (j as i64 + dj).clamp(0, h as i64 - 1) as usize;
                    acc += pix[jj * w + ii];
                }
            }
            out[j * w + i] = acc / 9.0;
        }
    }
    out
}

/// The response image; zero where the circle does not fit in the frame.
/// With an outer circle, each pixel's response is the larger of the two
/// circles' ChESS responses (the same 3x3 neighbourhood for both) where the
/// outer one fits too, the inner one's elsewhere.
pub fn response(pix: &[f64], w: usize, h: usize, cfg: &DetectConfig) -> Vec<f64> {
    let mut out = vec![0.0; w * h];
    if pix.len() != w * h {
        return out;
    }
    let s = box3(pix, w, h);
    let inner = ring_offsets(cfg.radius);
    let outer = (cfg.outer_radius > 0).then(|| ring_offsets(cfg.outer_radius));
    let m = cfg.radius as i64 + 1;
    let mo = cfg.reach() as i64 + 1;
    for j in m..(h as i64 - m) {
        for i in m..(w as i64 - m) {
            let at = |di: i64, dj: i64| s[((j + dj) as usize) * w + (i + di) as usize];
            let mut local = 0.0;
            for dj in -1..=1 {
                for di in -1..=1 {
                    local += at(di, dj);
                }
            }
            let chess = |offs: &[(i64, i64); 16]| {
                let ring: [f64; 16] = std::array::from_fn(|k| at(offs[k].0, offs[k].1));
                let sr: f64 = (0..4)
                    .map(|n| (ring[n] + ring[n + 8] - ring[n + 4] - ring[n + 12]).abs())
                    .sum();
                let dr: f64 = (0..8).map(|n| (ring[n] - ring[n + 8]).abs()).sum();
                let ring_mean = ring.iter().sum::<f64>() / 16.0;
                let mr = (ring_mean - local / 9.0).abs();
                sr - dr - 16.0 * mr
            };
            let v = chess(&inner);
            let fits = i >= mo && i < w as i64 - mo && j >= mo && j < h as i64 - mo;
            out[j as usize * w + i as usize] = match &outer {
                Some(o) if fits => v.max(chess(o)),
                _ => v,
            };
        }
    }
    out
}

/// Candidates: local maxima of the response above the threshold, strongest
/// first, at most `max_candidates`.
pub fn detect(pix: &[f64], w: usize, h: usize, cfg: &DetectConfig) -> Vec<Candidate> {
    let resp = response(pix, w, h, cfg);
    let thr = cfg.adaptive.map(|_| row_thresholds(&resp, w, h, cfg));
    let n = cfg.nms_radius as i64;
    let mut out = Vec::new();
    for j in 0..h as i64 {
        for i in 0..w as i64 {
            let v = resp[j as usize * w + i as usize];
            let below = match &thr {
                Some(t) => r9(v) < t[j as usize],
                None => v < cfg.threshold,
            };
            if below {
                continue;
            }
            let mut is_max = true;
            'win: for dj in -n..=n {
                for di in -n..=n {
                    let (ii, jj) = (i + di, j + dj);
                    if (di, dj) == (0, 0) || ii < 0 || jj < 0 || ii >= w as i64 || jj >= h as i64 {
                        continue;
                    }
                    let o = resp[jj as usize * w + ii as usize];
                    // Ties go to the first in raster order.
                    if o > v || (o == v && (dj < 0 || (dj == 0 && di < 0))) {
                        is_max = false;
                        break 'win;
                    }
                }
            }
            if !is_max {
                continue;
            }
            let get = |di: i64, dj: i64| {
                let (ii, jj) = (i + di, j + dj);
                if ii < 0 || jj < 0 || ii >= w as i64 || jj >= h as i64 {
                    v
                } else {
                    resp[jj as usize * w + ii as usize]
                }
            };
            let peak = |a: f64, b: f64, c: f64| {
                let den = a - 2.0 * b + c;
                if den < 0.0 {
                    (0.5 * (a - c) / den).clamp(-0.5, 0.5)
                } else {
                    0.0
                }
            };
            out.push(Candidate {
                x: i as f64 + peak(get(-1, 0), v, get(1, 0)),
                y: j as f64 + peak(get(0, -1), v, get(0, 1)),
                response: v,
            });
        }
    }
    out.sort_by(|a, b| b.response.total_cmp(&a.response));
    out.truncate(cfg.max_candidates);
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::{render, SceneConfig};

    #[test]
    fn flat_frames_give_no_candidates() {
        let cfg = DetectConfig::for_diameters(24.0, 48.0);
        for v in [0.0, 1.0, 0.5] {
            let pix = vec![v; 64 * 48];
            assert!(detect(&pix, 64, 48, &cfg).is_empty());
        }
    }

    #[test]
    fn finds_every_marker_of_a_multi_marker_frame_to_a_pixel() {
        let scene = render(&SceneConfig {
            markers: 10,
            sigma: 0.1,
            seed: 7,
            ..SceneConfig::default()
        });
        let cfg = DetectConfig::for_diameters(24.0, 48.0);
        let c = detect(&scene.image.to_f64(), 640, 480, &cfg);
        assert!(scene.truth.len() >= 8);
        for t in &scene.truth {
            let best = c
                .iter()
                .map(|c| (c.x - t.pose.x).hypot(c.y - t.pose.y))
                .fold(f64::INFINITY, f64::min);
            assert!(
                best < 1.0,
                "marker at ({}, {}) missed: {best}",
                t.pose.x,
                t.pose.y
            );
        }
    }

    #[test]
    fn candidate_list_is_capped_strongest_first() {
        let scene = render(&SceneConfig {
            markers: 10,
            seed: 3,
            ..SceneConfig::default()
        });
        let mut cfg = DetectConfig::for_diameters(24.0, 48.0);
        let all = detect(&scene.image.to_f64(), 640, 480, &cfg);
        cfg.max_candidates = 3;
        let few = detect(&scene.image.to_f64(), 640, 480, &cfg);
        assert_eq!(few.len(), 3);
        assert_eq!(&all[..3], &few[..]);
        assert!(few[0].response >= few[1].response && few[1].response >= few[2].response);
    }
}
