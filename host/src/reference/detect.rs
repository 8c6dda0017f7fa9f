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
    /// Smallest response kept, in intensity units (`0..1` per sample).
    pub threshold: f64,
    /// A candidate must be the largest response within this many pixels.
    pub nms_radius: usize,
    /// Most candidates returned (the strongest are kept).
    pub max_candidates: usize,
}

impl DetectConfig {
    /// Defaults for markers of diameter `d_min..=d_max`: the circle at half the
    /// smallest sector-disk radius (`0.7 d_min / 2`), at least 3 px.
    pub fn for_diameters(d_min: f64, _d_max: f64) -> Self {
        let radius = ((0.5 * 0.35 * d_min).round() as usize).max(3);
        DetectConfig {
            radius,
            threshold: 0.6,
            nms_radius: radius.max(3),
            max_candidates: 1000,
        }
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
pub fn response(pix: &[f64], w: usize, h: usize, cfg: &DetectConfig) -> Vec<f64> {
    let mut out = vec![0.0; w * h];
    if pix.len() != w * h {
        return out;
    }
    let s = box3(pix, w, h);
    let r = cfg.radius as i64;
    let offs = ring_offsets(cfg.radius);
    let m = r + 1;
    for j in m..(h as i64 - m) {
        for i in m..(w as i64 - m) {
            let at = |di: i64, dj: i64| s[((j + dj) as usize) * w + (i + di) as usize];
            let ring: [f64; 16] = std::array::from_fn(|k| at(offs[k].0, offs[k].1));
            let sr: f64 = (0..4)
                .map(|n| (ring[n] + ring[n + 8] - ring[n + 4] - ring[n + 12]).abs())
                .sum();
            let dr: f64 = (0..8).map(|n| (ring[n] - ring[n + 8]).abs()).sum();
            let ring_mean = ring.iter().sum::<f64>() / 16.0;
            let mut local = 0.0;
            for dj in -1..=1 {
                for di in -1..=1 {
                    local += at(di, dj);
                }
            }
            let mr = (ring_mean - local / 9.0).abs();
            out[j as usize * w + i as usize] = sr - dr - 16.0 * mr;
        }
    }
    out
}

/// Candidates: local maxima of the response above the threshold, strongest
/// first, at most `max_candidates`.
pub fn detect(pix: &[f64], w: usize, h: usize, cfg: &DetectConfig) -> Vec<Candidate> {
    let resp = response(pix, w, h, cfg);
    let n = cfg.nms_radius as i64;
    let mut out = Vec::new();
    for j in 0..h as i64 {
        for i in 0..w as i64 {
            let v = resp[j as usize * w + i as usize];
            if v < cfg.threshold {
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
