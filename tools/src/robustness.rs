//! Robustness scenes: whole 640x480 frames made the way real cameras make
//! them (noise, optical and motion blur, foreshortening, tilt in
//! perspective, uneven light, a gamma-encoded output, markers cut by the
//! border) with clutter and ring-less look-alikes, each estimated by the
//! fixed-point pipeline or the f64 reference, and scored against the ground
//! truth: markers found, missed, false positives, worst errors.
//!
//! The paper's Monte Carlo ([`crate::montecarlo`]) measures accuracy on one
//! clean marker per window; these scenes measure what a deployment sees.

use quadmark_host::fixed_engine::estimate_frame_fixed_with;
use quadmark_host::reference::estimator::{estimate_frame, Estimate, EstimatorConfig};
use quadmark_host::reference::model::{rotation_error_deg, Params};
use quadmark_host::synth::{render, SceneConfig};
use rayon::prelude::*;
use std::time::Instant;

use crate::ToolError;

/// Largest centre distance at which an estimate is the true marker's, px.
pub const MATCH_PX: f64 = 2.0;
/// The diameters the engines look for in most scenes: the scenes' 24–48 px
/// with room for foreshortening and blur.
pub const D_RANGE: (f64, f64) = (20.0, 56.0);
/// The engines' range in the large-marker scene: the host tool's default.
pub const D_RANGE_WIDE: (f64, f64) = (16.0, 96.0);
/// The engines' range in the small-marker scenes.
pub const D_RANGE_SMALL: (f64, f64) = (16.0, 56.0);
/// The fixed pipeline's estimate budget per frame.
pub const MAX_ESTIMATES: u16 = 64;

/// Which estimator runs a scene.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Engine {
    /// The firmware pipeline (`estimate_frame_fixed`).
    Fixed,
    /// The f64 reference (`estimate_frame`).
    Float,
}

impl Engine {
    /// Its name in tables.
    pub fn name(self) -> &'static str {
        match self {
            Engine::Fixed => "fixed",
            Engine::Float => "float",
        }
    }
}

/// One named scene family: a scene configuration whose seed each frame
/// replaces.
#[derive(Debug, Clone)]
pub struct Scenario {
    /// Short name.
    pub name: &'static str,
    /// The frames' configuration.
    pub scene: SceneConfig,
    /// The diameters the engines look for, px.
    pub range: (f64, f64),
    /// The detector's outer circle of samples, px (0: none), where not the
    /// engines' default for `range` (the host's `--detector-outer-radius`).
    pub outer_radius: Option<u16>,
}

/// The standard set: a baseline (sigma 0.05, 20 clutter objects and 8
/// look-alikes per frame) and one camera effect at a time, then all of them
/// at once.
pub fn standard() -> Vec<Scenario> {
    let base = SceneConfig {
        markers: 8,
        clutter: 20,
        lookalikes: 8,
        sigma: 0.05,
        ..SceneConfig::default()
    };
    let with = |name, f: fn(&mut SceneConfig)| {
        let mut scene = base.clone();
        f(&mut scene);
        Scenario {
            name,
            scene,
            range: D_RANGE,
            outer_radius: None,
        }
    };
    // Twelve markers of 16–24 px under a blur of `blur` px.
    let small = |name, blur| Scenario {
        name,
        scene: SceneConfig {
            markers: 12,
            d_min: 16.0,
            d_max: 24.0,
            blur,
            ..base.clone()
        },
        range: D_RANGE_SMALL,
        outer_radius: None,
    };
    vec![
        with("baseline", |_| {}),
        with("noise sigma 0.2", |s| s.sigma = 0.2),
        with("noise sigma 0.3", |s| s.sigma = 0.3),
        with("blur 1 px", |s| s.blur = 1.0),
        with("blur 2 px", |s| s.blur = 2.0),
        with("blur 3 px", |s| s.blur = 3.0),
        with("motion blur 4 px at 30 deg", |s| {
            s.motion_blur = 4.0;
            s.motion_angle = 30f64.to_radians();
        }),
        with("motion blur 8 px at 30 deg", |s| {
            s.motion_blur = 8.0;
            s.motion_angle = 30f64.to_radians();
        }),
        Scenario {
            outer_radius: Some(0),
            ..with("motion blur 8 px at 30 deg, one detector circle", |s| {
                s.motion_blur = 8.0;
                s.motion_angle = 30f64.to_radians();
            })
        },
        with("foreshortening sy/sx >= 0.6", |s| s.aniso = 0.4),
        with("foreshortening sy/sx >= 0.4", |s| s.aniso = 0.6),
        with("perspective, tilt up to 35 deg (f 600 px)", |s| {
            s.tilt_deg = 35.0
        }),
        with("perspective, tilt up to 55 deg (f 600 px)", |s| {
            s.tilt_deg = 55.0
        }),
        with("perspective 35 deg and blur 1.5 px", |s| {
            s.tilt_deg = 35.0;
            s.blur = 1.5;
        }),
        with("light fall-off 0.5", |s| s.light_gradient = 0.5),
        with("light fall-off 0.8", |s| s.light_gradient = 0.8),
        with("light fall-off 0.9", |s| s.light_gradient = 0.9),
        with("light fall-off 0.8 and blur 1.5 px", |s| {
            s.light_gradient = 0.8;
            s.blur = 1.5;
        }),
        with("gamma 2.2 output encoding", |s| s.gamma = 2.2),
        with("specular highlight 0.3 on every marker", |s| {
            s.highlight = 0.3
        }),
        with("perspective 35 deg and highlight 0.3", |s| {
            s.tilt_deg = 35.0;
            s.highlight = 0.3;
        }),
        with("cut by the border", |s| s.border_cut = true),
        with("40 clutter, 16 look-alikes", |s| {
            s.clutter = 40;
            s.lookalikes = 16;
        }),
        small("12 markers of 16–24 px, engines 16–56 px", 0.0),
        small("12 markers of 16–24 px, blur 2 px", 2.0),
        Scenario {
            range: D_RANGE_WIDE,
            ..with("markers of 48–96 px, engines 16–96 px", |s| {
                s.d_min = 48.0;
                s.d_max = 96.0;
                s.sigma = 0.1;
            })
        },
        with(
            "all: sigma 0.1, blur 1, sy/sx >= 0.6, light 0.5, border",
            |s| {
                s.sigma = 0.1;
                s.blur = 1.0;
                s.aniso = 0.4;
                s.light_gradient = 0.5;
                s.border_cut = true;
            },
        ),
    ]
}

/// What one engine did on one scenario's frames.
#[derive(Debug, Clone, PartialEq)]
pub struct Outcome {
    /// Scenario name.
    pub scenario: &'static str,
    /// Engine.
    pub engine: Engine,
    /// Frames run.
    pub frames: usize,
    /// Markers drawn in them.
    pub markers: usize,
    /// Markers with an estimate within [`MATCH_PX`].
    pub found: usize,
    /// Markers drawn but not found, of which `missed_cut` have under 60 %
    /// of their mask disk inside the frame (the documented border behaviour:
    /// not reported).
    pub missed: usize,
    /// See `missed`.
    pub missed_cut: usize,
    /// Estimates with no marker within [`MATCH_PX`].
    pub false_positives: usize,
    /// Worst and mean position error of the found markers, px.
    pub pos_max: f64,
    /// See `pos_max`.
    pub pos_mean: f64,
    /// Worst rotation error, degrees (MARKER.md §4 folding).
    pub rot_max: f64,
    /// Worst relative diameter error, percent.
    pub scale_max_pct: f64,
    /// Median wall time per frame, ms (frames run in parallel: contended).
    pub ms_median: f64,
}

/// Share of the mask disk (`rho < 1.3`) of `p` inside a `w x h` frame, by
/// sampling its bounding box on a 0.25 px lattice.
fn visible_share(p: &Params, w: usize, h: usize) -> f64 {
    let q = &p.pose;
    let (s, c) = q.theta.sin_cos();
    let r = 1.3 * q.sx.max(q.sy);
    let (mut inside, mut total) = (0u32, 0u32);
    let n = (2.0 * r / 0.25).ceil() as i32;
    for a in 0..=n {
        for b in 0..=n {
            let (dx, dy) = (-r + f64::from(a) * 0.25, -r + f64::from(b) * 0.25);
            let u = (c * dx + s * dy) / q.sx;
            let v = (-s * dx + c * dy) / q.sy;
            if u.hypot(v) >= 1.3 {
                continue;
            }
            total += 1;
            let (x, y) = (q.x + dx, q.y + dy);
            if x >= -0.5 && y >= -0.5 && x < w as f64 - 0.5 && y < h as f64 - 0.5 {
                inside += 1;
            }
        }
    }
    f64::from(inside) / f64::from(total.max(1))
}

/// Per-frame tallies.
#[derive(Debug, Default, Clone)]
struct Tally {
    markers: usize,
    found: usize,
    missed_cut: usize,
    fp: usize,
    pos: Vec<f64>,
    rot: Vec<f64>,
    scale: Vec<f64>,
    ms: f64,
}

fn score(truth: &[Params], est: &[Estimate], w: usize, h: usize, ms: f64) -> Tally {
    let mut t = Tally {
        markers: truth.len(),
        ms,
        ..Tally::default()
    };
    for m in truth {
        let near = est
            .iter()
            .map(|e| {
                let (p, q) = (&e.params.pose, &m.pose);
                ((p.x - q.x).hypot(p.y - q.y), e)
            })
            .filter(|(d, _)| *d < MATCH_PX)
            .min_by(|a, b| a.0.total_cmp(&b.0));
        match near {
            Some((d, e)) => {
                t.found += 1;
                t.pos.push(d);
                t.rot.push(rotation_error_deg(
                    e.params.pose.theta_deg(),
                    m.pose.theta_deg(),
                ));
                t.scale.push(
                    100.0 * (e.params.pose.diameter() - m.pose.diameter()).abs()
                        / m.pose.diameter(),
                );
            }
            None if visible_share(m, w, h) < 0.6 => t.missed_cut += 1,
            None => {}
        }
    }
    t.fp = est
        .iter()
        .filter(|e| {
            let p = &e.params.pose;
            truth
                .iter()
                .all(|m| (p.x - m.pose.x).hypot(p.y - m.pose.y) >= MATCH_PX)
        })
        .count();
    t
}

/// Run `engine` on frames `0..frames` of `sc` (frame `k` has seed `k`).
///
/// # Errors
/// [`ToolError::Engine`] when the fixed pipeline refuses a frame.
pub fn run(sc: &Scenario, engine: Engine, frames: usize) -> Result<Outcome, ToolError> {
    let (d_min, d_max) = sc.range;
    let tallies: Vec<Tally> = (0..frames)
        .into_par_iter()
        .map(|k| {
            let scene = render(&SceneConfig {
                seed: k as u64,
                ..sc.scene.clone()
            });
            let (w, h) = (scene.image.width, scene.image.height);
            let t0 = Instant::now();
            let r = sc.outer_radius;
            let est = match engine {
                Engine::Fixed => {
                    estimate_frame_fixed_with(&scene.image, d_min, d_max, MAX_ESTIMATES, |c| {
                        if let Some(r) = r {
                            c.detect.outer_radius = r;
                        }
                    })?
                    .0
                }
                Engine::Float => {
                    let mut cfg = EstimatorConfig::for_diameters(d_min, d_max);
                    if let Some(r) = r {
                        cfg.detect.outer_radius = usize::from(r);
                    }
                    estimate_frame(&scene.image, &cfg)
                }
            };
            let ms = t0.elapsed().as_secs_f64() * 1e3;
            Ok(score(&scene.truth, &est, w, h, ms))
        })
        .collect::<Result<_, ToolError>>()?;
    let all = |f: fn(&Tally) -> &Vec<f64>| -> Vec<f64> {
        tallies.iter().flat_map(|t| f(t).iter().copied()).collect()
    };
    let (pos, rot, scale) = (all(|t| &t.pos), all(|t| &t.rot), all(|t| &t.scale));
    let max = |v: &[f64]| v.iter().copied().fold(0.0, f64::max);
    let sum = |f: fn(&Tally) -> usize| tallies.iter().map(f).sum::<usize>();
    let ms: Vec<f64> = tallies.iter().map(|t| t.ms).collect();
    let markers = sum(|t| t.markers);
    let found = sum(|t| t.found);
    Ok(Outcome {
        scenario: sc.name,
        engine,
        frames,
        markers,
        found,
        missed: markers - found,
        missed_cut: sum(|t| t.missed_cut),
        false_positives: sum(|t| t.fp),
        pos_max: max(&pos),
        pos_mean: if pos.is_empty() {
            0.0
        } else {
            pos.iter().sum::<f64>() / pos.len() as f64
        },
        rot_max: max(&rot),
        scale_max_pct: max(&scale),
        ms_median: crate::stats::median(&ms).unwrap_or(0.0),
    })
}

/// The markdown table of `outcomes`.
pub fn table(outcomes: &[Outcome]) -> String {
    let mut s = String::from(
        "| scene | engine | found | missed (of them cut, < 60 % visible) | false positives | pos mean px | pos max px | rot max deg | scale max % | median ms / frame |\n|---|---|---:|---:|---:|---:|---:|---:|---:|---:|\n",
    );
    for o in outcomes {
        s.push_str(&format!(
            "| {} | {} | {}/{} | {} ({}) | {} | {:.4} | {:.3} | {:.2} | {:.2} | {:.0} |\n",
            o.scenario,
            o.engine.name(),
            o.found,
            o.markers,
            o.missed,
            o.missed_cut,
            o.false_positives,
            o.pos_mean,
            o.pos_max,
            o.rot_max,
            o.scale_max_pct,
            o.ms_median
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_baseline_frame_is_found_whole_by_both_engines() {
        let sc = &standard()[0];
        for engine in [Engine::Fixed, Engine::Float] {
            let o = run(sc, engine, 1).unwrap();
            assert_eq!(o.markers, 8);
            assert_eq!((o.found, o.false_positives), (8, 0), "{o:?}");
            assert!(o.pos_max < 0.05 && o.rot_max < 0.5, "{o:?}");
        }
    }

    #[test]
    fn the_visible_share_follows_the_border() {
        let mut p = Params {
            pose: quadmark_host::reference::model::Pose {
                x: 100.0,
                y: 100.0,
                theta: 0.3,
                sx: 10.0,
                sy: 10.0,
            },
            contrast: quadmark_host::reference::model::Contrast::IDENTITY,
        };
        assert!((visible_share(&p, 640, 480) - 1.0).abs() < 1e-12);
        // Centre on the left border: half the disk is out.
        p.pose.x = -0.5;
        assert!((visible_share(&p, 640, 480) - 0.5).abs() < 0.02);
    }
}
