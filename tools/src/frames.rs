//! Synthetic frame sets on disk: `frame_0000.pgm`, ... plus `truth.jsonl`, one
//! [`TruthRecord`] per frame (the image field is the frame's file name).

use crate::error::{write_lines, ToolError};
use quadmark_host::output::{TruthMarker, TruthRecord};
use quadmark_host::pgm;
use quadmark_host::synth::{render, SceneConfig};
use std::path::Path;

/// SplitMix64: a full-period mixer, so nearby seeds give unrelated streams.
pub fn splitmix64(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The scene seed of frame `k` of a set with master seed `seed`:
/// `splitmix64(splitmix64(seed) + k)`, so frames of sets with adjacent seeds
/// do not repeat each other.
pub fn frame_seed(seed: u64, k: usize) -> u64 {
    splitmix64(splitmix64(seed).wrapping_add(k as u64))
}

/// The file name of frame `k`.
pub fn frame_name(k: usize) -> String {
    format!("frame_{k:04}.pgm")
}

/// Render `frames` scenes of `cfg` (its `seed` is the master seed, see
/// [`frame_seed`]) into `dir` (created if missing) and write `truth.jsonl`.
/// Returns the truth records.
///
/// # Errors
/// [`ToolError`] naming the file that could not be written.
pub fn write_frames(
    dir: &Path,
    cfg: &SceneConfig,
    frames: usize,
) -> Result<Vec<TruthRecord>, ToolError> {
    std::fs::create_dir_all(dir).map_err(ToolError::io(dir))?;
    let mut records = Vec::with_capacity(frames);
    for k in 0..frames {
        let scene = render(&SceneConfig {
            seed: frame_seed(cfg.seed, k),
            ..cfg.clone()
        });
        let name = frame_name(k);
        pgm::write(&dir.join(&name), &scene.image)?;
        records.push(TruthRecord {
            image: name,
            width: scene.image.width,
            height: scene.image.height,
            sigma: cfg.sigma,
            markers: scene.truth.iter().map(TruthMarker::from_params).collect(),
        });
    }
    let path = dir.join("truth.jsonl");
    let lines = records
        .iter()
        .map(|r| {
            serde_json::to_string(r).map_err(|source| ToolError::Json {
                path: path.clone(),
                source,
            })
        })
        .collect::<Result<Vec<_>, _>>()?;
    write_lines(&path, &lines)?;
    Ok(records)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_seeds_differ_across_frames_and_sets() {
        assert_ne!(frame_seed(1, 0), frame_seed(1, 1));
        assert_ne!(frame_seed(1, 1), frame_seed(2, 0));
        assert_eq!(frame_seed(7, 3), frame_seed(7, 3));
        assert_eq!(frame_name(12), "frame_0012.pgm");
    }

    #[test]
    fn writes_frames_and_truth() {
        let dir = std::env::temp_dir().join(format!("quadmark-frames-{}", std::process::id()));
        let cfg = SceneConfig {
            width: 96,
            height: 80,
            markers: 2,
            ..SceneConfig::default()
        };
        let recs = write_frames(&dir, &cfg, 2).unwrap();
        assert_eq!(recs.len(), 2);
        let img = pgm::read(&dir.join("frame_0001.pgm")).unwrap();
        assert_eq!((img.width, img.height), (96, 80));
        let text = std::fs::read_to_string(dir.join("truth.jsonl")).unwrap();
        let back: Vec<TruthRecord> = text
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        // serde_json's default float parser may be 1 ulp off (no `float_roundtrip`).
        assert_eq!(back.len(), recs.len());
        for (b, r) in back.iter().zip(&recs) {
            assert_eq!(
                (&b.image, b.width, b.height, b.markers.len()),
                (&r.image, r.width, r.height, r.markers.len())
            );
            for (p, q) in b.markers.iter().zip(&r.markers) {
                assert!((p.x - q.x).abs() < 1e-12 && (p.theta_deg - q.theta_deg).abs() < 1e-12);
                assert!((p.contrast[3] - q.contrast[3]).abs() < 1e-12);
            }
        }
        assert_eq!(back[0].image, "frame_0000.pgm");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
