//! `quadmark-synth`: synthetic frame sets (`frame_NNNN.pgm` + `truth.jsonl`)
//! made the way MARKER.md §3 says a camera makes them.

use anyhow::{ensure, Result};
use clap::Parser;
use quadmark_host::synth::{ContrastRange, SceneConfig};
use quadmark_tools::frames::write_frames;
use std::path::PathBuf;

/// Write synthetic frames and their ground truth.
#[derive(Debug, Parser)]
#[command(version, about)]
struct Args {
    /// Output directory (created if missing).
    #[arg(long)]
    out: PathBuf,
    /// Number of frames.
    #[arg(long, default_value_t = 10)]
    frames: usize,
    /// Frame width, pixels.
    #[arg(long, default_value_t = 640)]
    width: usize,
    /// Frame height, pixels.
    #[arg(long, default_value_t = 480)]
    height: usize,
    /// Markers per frame (fewer where they do not fit).
    #[arg(long, default_value_t = 8)]
    markers: usize,
    /// Smallest marker diameter, pixels.
    #[arg(long, default_value_t = 24.0)]
    d_min: f64,
    /// Largest marker diameter, pixels.
    #[arg(long, default_value_t = 48.0)]
    d_max: f64,
    /// Noise standard deviation before the contrast curve.
    #[arg(long, default_value_t = 0.05)]
    sigma: f64,
    /// Clutter objects per frame.
    #[arg(long, default_value_t = 0)]
    clutter: usize,
    /// Look-alikes (X crossings, ringless sector disks) per frame.
    #[arg(long, default_value_t = 0)]
    lookalikes: usize,
    /// Gaussian optical blur, pixels (0: none).
    #[arg(long, default_value_t = 0.0)]
    blur: f64,
    /// Motion blur: length of the exposure's straight path, pixels (0: none).
    #[arg(long, default_value_t = 0.0)]
    motion_blur: f64,
    /// Direction of the motion blur, degrees from x towards y.
    #[arg(long, default_value_t = 0.0)]
    motion_angle: f64,
    /// Display gamma of the output encoding (1: linear; 2.2: sRGB-like).
    #[arg(long, default_value_t = 1.0)]
    gamma: f64,
    /// Illumination fall-off from one corner to the other, fraction.
    #[arg(long, default_value_t = 0.0)]
    light_gradient: f64,
    /// Largest foreshortening: sy/sx drawn from [1 - aniso, 1].
    #[arg(long, default_value_t = 0.0)]
    aniso: f64,
    /// Let markers be cut by the frame border.
    #[arg(long)]
    border_cut: bool,
    /// Largest tilt of a marker out of the image plane, degrees: drawn in
    /// perspective through a pinhole camera (0: the affine model).
    #[arg(long, default_value_t = 0.0)]
    tilt: f64,
    /// Focal length of that camera, pixels.
    #[arg(long, default_value_t = 600.0)]
    focal: f64,
    /// Peak of a specular highlight on every marker, on the coverage scale
    /// (0: none; 0.3: 30 % of the black-to-white step).
    #[arg(long, default_value_t = 0.0)]
    highlight: f64,
    /// Master seed; frame k uses a seed mixed from it and k.
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

fn main() -> Result<()> {
    let a = Args::parse();
    ensure!(
        a.width > 0 && a.height > 0,
        "--width and --height must be at least 1"
    );
    ensure!(
        a.d_min > 0.0 && a.d_max >= a.d_min,
        "need 0 < --d-min <= --d-max, got {} and {}",
        a.d_min,
        a.d_max
    );
    ensure!(
        a.sigma >= 0.0 && a.blur >= 0.0,
        "--sigma and --blur must be >= 0"
    );
    ensure!(
        a.motion_blur >= 0.0 && a.motion_blur <= 64.0 && a.motion_angle.is_finite(),
        "--motion-blur must be in [0, 64] px and --motion-angle finite"
    );
    ensure!(
        a.gamma.is_finite() && a.gamma > 0.0,
        "--gamma must be positive, got {}",
        a.gamma
    );
    ensure!(
        (0.0..80.0).contains(&a.tilt) && a.focal.is_finite() && a.focal >= 50.0,
        "--tilt must be in [0, 80) degrees and --focal at least 50 px"
    );
    ensure!(
        (0.0..=1.0).contains(&a.highlight),
        "--highlight must be in [0, 1], got {}",
        a.highlight
    );
    ensure!(
        (0.0..1.0).contains(&a.aniso),
        "--aniso must be in [0, 1), got {}",
        a.aniso
    );
    let cfg = SceneConfig {
        width: a.width,
        height: a.height,
        markers: a.markers,
        d_min: a.d_min,
        d_max: a.d_max,
        aniso: a.aniso,
        sigma: a.sigma,
        contrast: ContrastRange::PROTOCOL,
        clutter: a.clutter,
        lookalikes: a.lookalikes,
        blur: a.blur,
        motion_blur: a.motion_blur,
        motion_angle: a.motion_angle.to_radians(),
        light_gradient: a.light_gradient,
        gamma: a.gamma,
        border_cut: a.border_cut,
        tilt_deg: a.tilt,
        focal_px: a.focal,
        highlight: a.highlight,
        seed: a.seed,
    };
    let recs = write_frames(&a.out, &cfg, a.frames)?;
    let markers: usize = recs.iter().map(|r| r.markers.len()).sum();
    println!(
        "wrote {} frames ({markers} markers) and truth.jsonl into {}",
        recs.len(),
        a.out.display()
    );
    Ok(())
}
