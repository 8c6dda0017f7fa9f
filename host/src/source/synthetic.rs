//! Synthetic video: markers that drift and turn smoothly from frame to frame,
//! rendered with the image model of MARKER.md §3 ([`synth::render_markers`]),
//! deterministic by seed, with each frame's ground truth at hand
//! ([`SyntheticSource::truth_at`]) so that `check` and the tests can compare.
//!
//! Marker `k` moves on a Lissajous path around its start,
//! `x(t) = x0 + a cos(2 pi t / Tx + phx)`, `y(t) = y0 + a sin(2 pi t / Ty + phy)`
//! with periods of 40 to 120 frames, and turns at a constant rate of up to
//! 2 degrees per frame. The amplitude `a` ([`AMPLITUDE`]) is part of the
//! clearance the placement keeps, so markers never touch each other or the
//! border. Frame `t`'s noise comes from its own ChaCha stream: any frame can
//! be rendered alone, in any order, bit for bit the same.

use super::{Frame, FrameSource, SourceError};
use crate::gray::Gray8;
use crate::reference::model::{Params, R_MASK};
use crate::synth;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::time::{Duration, Instant};

/// How far a marker strays from its start position, pixels.
pub const AMPLITUDE: f64 = 6.0;

/// Largest turn per frame, degrees.
pub const MAX_TURN_DEG: f64 = 2.0;

/// What the synthetic source draws.
#[derive(Debug, Clone, PartialEq)]
pub struct SyntheticConfig {
    /// Frames in the sequence.
    pub frames: u64,
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// Markers to place (fewer if they do not fit).
    pub markers: usize,
    /// Smallest diameter `sx + sy`, pixels.
    pub d_min: f64,
    /// Largest diameter, pixels.
    pub d_max: f64,
    /// Noise standard deviation before the contrast curve (MARKER.md §3).
    pub sigma: f64,
    /// Seed of placement, motion and noise.
    pub seed: u64,
    /// Pace frames at this rate, like a camera (frames the reader is too late
    /// for are dropped and counted); `None`: as fast as they are read.
    pub fps: Option<f64>,
}

impl Default for SyntheticConfig {
    fn default() -> Self {
        SyntheticConfig {
            frames: 100,
            width: 320,
            height: 240,
            markers: 3,
            d_min: 24.0,
            d_max: 40.0,
            sigma: 0.05,
            seed: 1,
            fps: None,
        }
    }
}

impl SyntheticConfig {
    /// Parse a source spec `synthetic[:N][,key=value]...`: `N` frames
    /// (default 100), keys `w`, `h` (frame size, default 320x240), `markers`
    /// (3), `dmin`, `dmax` (diameters, 24 to 40 px), `sigma` (0.05), `seed`
    /// (1), `fps` (pace like a camera; default: unpaced). For example
    /// `synthetic:200,w=160,h=120,markers=1,sigma=0.2`.
    ///
    /// # Errors
    /// [`SourceError::BadSpec`] naming the bad part.
    pub fn parse(spec: &str) -> Result<Self, SourceError> {
        let bad = |detail: String| SourceError::BadSpec {
            spec: spec.to_string(),
            detail,
        };
        let rest = spec
            .strip_prefix("synthetic")
            .ok_or_else(|| bad("does not start with `synthetic`".into()))?;
        let mut cfg = SyntheticConfig::default();
        let mut parts = rest.split(',');
        let head = parts.next().unwrap_or("");
        if let Some(n) = head.strip_prefix(':') {
            cfg.frames = n
                .parse()
                .map_err(|_| bad(format!("frame count {n:?} is not a whole number")))?;
        } else if !head.is_empty() {
            return Err(bad("expected `synthetic:N` or `synthetic,key=value`".into()));
        }
        for kv in parts {
            let (k, v) = kv
                .split_once('=')
                .ok_or_else(|| bad(format!("{kv:?} is not key=value")))?;
            let num = |lo: f64, hi: f64| -> Result<f64, SourceError> {
                v.parse::<f64>()
                    .ok()
                    .filter(|x| x.is_finite() && (lo..=hi).contains(x))
                    .ok_or_else(|| bad(format!("{k}={v}: expected a number in {lo}..={hi}")))
            };
            let int = |lo: usize, hi: usize| -> Result<usize, SourceError> {
                v.parse::<usize>()
                    .ok()
                    .filter(|x| (lo..=hi).contains(x))
                    .ok_or_else(|| bad(format!("{k}={v}: expected a whole number in {lo}..={hi}")))
            };
            match k {
                "w" => cfg.width = int(16, 4096)?,
                "h" => cfg.height = int(16, 4096)?,
                "markers" => cfg.markers = int(0, 1000)?,
                "dmin" => cfg.d_min = num(4.0, 1000.0)?,
                "dmax" => cfg.d_max = num(4.0, 1000.0)?,
                "sigma" => cfg.sigma = num(0.0, 10.0)?,
                "seed" => {
                    cfg.seed = v
                        .parse()
                        .map_err(|_| bad(format!("seed={v}: expected a whole number")))?;
                }
                "fps" => cfg.fps = Some(num(0.001, 100_000.0)?),
                _ => {
                    return Err(bad(format!(
                        "unknown key {k:?} (keys: w, h, markers, dmin, dmax, sigma, seed, fps)"
                    )))
                }
            }
        }
        if cfg.d_max < cfg.d_min {
            return Err(bad(format!(
                "dmax {} is below dmin {}",
                cfg.d_max, cfg.d_min
            )));
        }
        Ok(cfg)
    }
}

/// One marker's start and motion.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Track {
    start: Params,
    period_x: f64,
    period_y: f64,
    phase_x: f64,
    phase_y: f64,
    /// Radians per frame.
    turn: f64,
}

/// The synthetic frame source.
#[derive(Debug, Clone)]
pub struct SyntheticSource {
    cfg: SyntheticConfig,
    tracks: Vec<Track>,
    background: f64,
    next: u64,
    dropped: u64,
    started: Option<Instant>,
}

impl SyntheticSource {
    /// Place the markers and draw their motion.
    pub fn new(cfg: SyntheticConfig) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
        let scene = synth::SceneConfig {
            width: cfg.width,
            height: cfg.height,
            markers: cfg.markers,
            d_min: cfg.d_min,
            d_max: cfg.d_max,
            sigma: cfg.sigma,
            seed: cfg.seed,
            ..synth::SceneConfig::default()
        };
        let (w, h) = (cfg.width as f64, cfg.height as f64);
        let mut tracks: Vec<Track> = Vec::new();
        // Rejection sampling: each marker's disk grown by the motion
        // amplitude stays clear of the border and of the other markers.
        for _ in 0..cfg.markers * 200 {
            if tracks.len() >= cfg.markers {
                break;
            }
            let (x, y) = (rng.gen_range(0.0..w), rng.gen_range(0.0..h));
            let p = synth::random_marker(&mut rng, &scene, x, y);
            let r = R_MASK * p.pose.sx.max(p.pose.sy) + AMPLITUDE;
            let inside = x - r > 1.0 && y - r > 1.0 && x + r < w - 2.0 && y + r < h - 2.0;
            // Each centre strays up to a sqrt(2) from its start.
            let clear = tracks.iter().all(|t| {
                let q = &t.start.pose;
                let rq = R_MASK * q.sx.max(q.sy);
                let reach = 2.0 * AMPLITUDE * std::f64::consts::SQRT_2;
                (q.x - x).hypot(q.y - y) > r - AMPLITUDE + rq + reach + 2.0
            });
            if inside && clear {
                let tau = std::f64::consts::TAU;
                tracks.push(Track {
                    start: p,
                    period_x: rng.gen_range(40.0..120.0),
                    period_y: rng.gen_range(40.0..120.0),
                    phase_x: rng.gen_range(0.0..tau),
                    phase_y: rng.gen_range(0.0..tau),
                    turn: rng.gen_range(-MAX_TURN_DEG..=MAX_TURN_DEG).to_radians(),
                });
            }
        }
        let background = rng.gen_range(0.35..0.75);
        SyntheticSource {
            cfg,
            tracks,
            background,
            next: 0,
            dropped: 0,
            started: None,
        }
    }

    /// The configuration.
    pub fn config(&self) -> &SyntheticConfig {
        &self.cfg
    }

    /// The true markers of frame `t`.
    pub fn truth_at(&self, t: u64) -> Vec<Params> {
        let tau = std::f64::consts::TAU;
        let t = t as f64;
        self.tracks
            .iter()
            .map(|k| {
                let mut p = k.start;
                p.pose.x += AMPLITUDE * (tau * t / k.period_x + k.phase_x).cos();
                p.pose.y += AMPLITUDE * (tau * t / k.period_y + k.phase_y).sin();
                p.pose.theta = (k.start.pose.theta + k.turn * t).rem_euclid(std::f64::consts::PI);
                p
            })
            .collect()
    }

    /// Render frame `t` (any `t`, also past the sequence's end) and its truth.
    pub fn frame_at(&self, t: u64) -> (Gray8, Vec<Params>) {
        let truth = self.truth_at(t);
        let mut rng = ChaCha8Rng::seed_from_u64(self.cfg.seed);
        rng.set_stream(t.wrapping_add(1));
        let img = synth::render_markers(
            &mut rng,
            &truth,
            self.cfg.width,
            self.cfg.height,
            self.background,
            self.cfg.sigma,
        );
        (img, truth)
    }
}

impl FrameSource for SyntheticSource {
    fn next_frame(&mut self) -> Result<Option<Frame>, SourceError> {
        let mut captured = Instant::now();
        if let Some(fps) = self.cfg.fps {
            // Frame t is "exposed" at start + t / fps; a reader later than
            // one period loses the frames it missed, as with a camera.
            let period = 1.0 / fps;
            let start = *self.started.get_or_insert(captured);
            let due = (captured - start).as_secs_f64() / period;
            if due > self.next as f64 + 1.0 {
                let skip_to = (due.floor() as u64).min(self.cfg.frames);
                self.dropped += skip_to - self.next;
                self.next = skip_to;
            }
            let at = start + Duration::from_secs_f64(self.next as f64 * period);
            if let Some(wait) = at.checked_duration_since(captured) {
                std::thread::sleep(wait);
            }
            captured = at;
        }
        if self.next >= self.cfg.frames {
            return Ok(None);
        }
        let t = self.next;
        self.next += 1;
        let (image, _) = self.frame_at(t);
        Ok(Some(Frame {
            image,
            sequence: t,
            captured,
            name: format!("synthetic#{t}"),
        }))
    }

    fn describe(&self) -> String {
        let c = &self.cfg;
        let fps = c
            .fps
            .map_or(String::new(), |f| format!(", paced at {f} fps"));
        format!(
            "synthetic: {} frames {}x{}, {} markers of {}..{} px, sigma {}, seed {}{fps}",
            c.frames,
            c.width,
            c.height,
            self.tracks.len(),
            c.d_min,
            c.d_max,
            c.sigma,
            c.seed
        )
    }

    fn dropped(&self) -> u64 {
        self.dropped
    }

    fn truth(&self, sequence: u64) -> Option<Vec<Params>> {
        Some(self.truth_at(sequence))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reference::model::{MarkerFrame, R_MASK};

    #[test]
    fn spec_parsing() {
        let c = SyntheticConfig::parse("synthetic").unwrap();
        assert_eq!(c, SyntheticConfig::default());
        let c = SyntheticConfig::parse("synthetic:7,w=160,h=120,markers=1,sigma=0.2,seed=9,fps=30")
            .unwrap();
        assert_eq!((c.frames, c.width, c.height, c.markers), (7, 160, 120, 1));
        assert_eq!((c.sigma, c.seed, c.fps), (0.2, 9, Some(30.0)));
        for bad in [
            "synthetic:x",
            "synthetic:-1",
            "synthetic:3,w=8",
            "synthetic:3,q=1",
            "synthetic:3,w",
            "synthetic:3,sigma=NaN",
            "synthetic:3,dmin=40,dmax=30",
            "synthetics",
        ] {
            let e = SyntheticConfig::parse(bad).unwrap_err();
            assert!(matches!(e, SourceError::BadSpec { .. }), "{bad}: {e}");
        }
    }

    #[test]
    fn frames_are_deterministic_and_markers_move_smoothly_without_touching() {
        let cfg = SyntheticConfig {
            frames: 30,
            markers: 4,
            ..SyntheticConfig::default()
        };
        let mut a = SyntheticSource::new(cfg.clone());
        let b = SyntheticSource::new(cfg);
        assert_eq!(a.tracks.len(), 4);
        let mut prev: Option<Vec<Params>> = None;
        let mut n = 0;
        while let Some(f) = a.next_frame().unwrap() {
            let (img, truth) = b.frame_at(f.sequence);
            assert_eq!(f.image, img, "frame {}", f.sequence);
            assert_eq!(a.truth(f.sequence).unwrap(), truth);
            for (k, p) in truth.iter().enumerate() {
                let r = R_MASK * p.pose.sx.max(p.pose.sy);
                assert!(p.pose.x - r > 0.0 && p.pose.x + r < 320.0);
                assert!(p.pose.y - r > 0.0 && p.pose.y + r < 240.0);
                for q in &truth[k + 1..] {
                    let rq = R_MASK * q.pose.sx.max(q.pose.sy);
                    assert!((p.pose.x - q.pose.x).hypot(p.pose.y - q.pose.y) > r + rq);
                }
                if let Some(prev) = &prev {
                    let o = &prev[k].pose;
                    let step = (p.pose.x - o.x).hypot(p.pose.y - o.y);
                    // At most 2 pi a / 40 per axis per frame.
                    assert!(step < 1.5, "frame {}: step {step}", f.sequence);
                }
            }
            // The marker pixels follow the model: the first marker's centre
            // pixel region is not the background.
            let p = truth[0].pose;
            let fr = MarkerFrame::new(&p);
            let c = fr.coverage(p.x.round(), p.y.round());
            assert!(c.inside);
            prev = Some(truth);
            n += 1;
        }
        assert_eq!(n, 30);
        let moved = {
            let t0 = b.truth_at(0);
            let t20 = b.truth_at(20);
            (t0[0].pose.x - t20[0].pose.x).hypot(t0[0].pose.y - t20[0].pose.y)
        };
        assert!(moved > 0.5, "markers do not move: {moved}");
        let other = SyntheticSource::new(SyntheticConfig {
            seed: 2,
            ..SyntheticConfig::default()
        });
        assert_ne!(other.frame_at(0).0, b.frame_at(0).0);
    }

    #[test]
    fn paced_source_drops_frames_it_is_late_for() {
        let mut s = SyntheticSource::new(SyntheticConfig {
            frames: 1000,
            width: 32,
            height: 32,
            markers: 0,
            fps: Some(1000.0),
            ..SyntheticConfig::default()
        });
        let f0 = s.next_frame().unwrap().unwrap();
        std::thread::sleep(Duration::from_millis(30));
        let f1 = s.next_frame().unwrap().unwrap();
        assert!(f1.sequence >= 20, "{}", f1.sequence);
        assert_eq!(s.dropped(), f1.sequence - 1);
        assert!(f1.captured > f0.captured);
    }
}
