//! Digests of the firmware's results on built-in inputs, the same on every
//! target: the host tests pin them, and the emulated Cortex-M program
//! (`firmware/mcu`) recomputes them and compares bit for bit.

use crate::error::Error;
use crate::format::{sin_cos, Angle, Length};
use crate::pipeline::{Marker, Pipeline, PipelineConfig};

/// FNV-1a offset basis.
pub const FNV_START: u32 = 0x811c_9dc5;

/// One FNV-1a step over the four little-endian bytes of `w`.
pub const fn fnv(h: u32, w: u32) -> u32 {
    let b = w.to_le_bytes();
    let mut h = h;
    h = (h ^ b[0] as u32).wrapping_mul(0x0100_0193);
    h = (h ^ b[1] as u32).wrapping_mul(0x0100_0193);
    h = (h ^ b[2] as u32).wrapping_mul(0x0100_0193);
    (h ^ b[3] as u32).wrapping_mul(0x0100_0193)
}

/// Digest of [`sin_cos`] over every 97th angle of the half turn.
///
/// # Work bound
/// 676 `sin_cos` calls.
pub fn trig_digest() -> u32 {
    let mut h = FNV_START;
    for k in 0..=(u16::MAX / 97) {
        let (s, c) = sin_cos(Angle(k.wrapping_mul(97)));
        h = fnv(h, s.to_bits() as u32);
        h = fnv(h, c.to_bits() as u32);
    }
    h
}

/// [`trig_digest`] as computed on x86-64 (pinned by a test).
pub const TRIG_DIGEST: u32 = 0x155e_900f;

/// Width of [`VECTOR`].
pub const VECTOR_WIDTH: u16 = 96;
/// Height of [`VECTOR`].
pub const VECTOR_HEIGHT: u16 = 96;
/// A 96x96 synthetic frame with one marker (diameter 28–40 px, sigma 0.05),
/// made by `quadmark_host::synth` (the test `vectors.rs` regenerates it with
/// `REGENERATE=1`).
pub const VECTOR: &[u8] = include_bytes!("../vectors/marker96.raw");

/// The same generator's frame with a Gaussian lens blur of 1.5 px (seed
/// 97): its marker runs the blur stage's gain-free passes and is refitted
/// (its light is even: the gains' score test keeps them at 0).
pub const VECTOR_BLUR: &[u8] = include_bytes!("../vectors/marker96_blur.raw");

/// Side of [`VECTOR_LARGE`].
pub const LARGE_SIDE: u16 = 192;
/// A 192x192 synthetic frame with one marker of 88–92 px under a Gaussian
/// lens blur of 1.5 px, the light falling off by 0.3 from corner to corner
/// (sigma 0.05, seed 98), by the same generator: the largest marker the
/// 16–96 px configuration measures, through every pass of the blur stage
/// (its light-plane trials included), the measured worst case of one
/// candidate there ([`large_digest`]).
pub const VECTOR_LARGE: &[u8] = include_bytes!("../vectors/marker192_blur.raw");

/// The pipeline type of the self-test: 96 wide, a 136-row ring, 15 detector
/// lines, 8 candidates, a 200-pixel grid window (about 20 KiB of state).
pub type SelftestPipeline = Pipeline<96, 136, 15, 8, 200>;

/// Run the pipeline on [`VECTOR`] (diameters 24–48 px) and digest every
/// reported marker's raw bits (pose, contrast, `l2`, `r2`, ring contrast,
/// the junction stage's three statistics, the blur stage's footprint and
/// statistic, emission row).
/// Returns the digest and the number of markers.
///
/// # Errors
/// As [`Pipeline::new`] and [`Pipeline::push_row`] (none for the built-in
/// vector).
///
/// # Work bound
/// One frame of 96 rows: the detector's fixed work plus at most 8 estimates.
pub fn pipeline_digest() -> Result<(u32, u32), Error> {
    vector_digest(VECTOR).map(|(h, n, _)| (h, n))
}

/// [`pipeline_digest`] of [`VECTOR_BLUR`], and the number of its markers
/// the blur stage refitted.
///
/// # Errors
/// As [`pipeline_digest`].
///
/// # Work bound
/// As [`pipeline_digest`].
pub fn pipeline_blur_digest() -> Result<(u32, u32, u32), Error> {
    vector_digest(VECTOR_BLUR)
}

/// The digest, the marker count and the blur stage's refits of a 96x96
/// vector.
fn vector_digest(vector: &[u8]) -> Result<(u32, u32, u32), Error> {
    let cfg = PipelineConfig::new(
        VECTOR_WIDTH,
        VECTOR_HEIGHT,
        Length::lit("24"),
        Length::lit("48"),
        8,
    );
    let mut p = SelftestPipeline::new(cfg)?;
    let mut d = Digest::new();
    for row in vector.chunks_exact(usize::from(VECTOR_WIDTH)) {
        p.push_row(row, |m| d.add(m))?;
    }
    Ok((d.h, d.markers, d.blurred))
}

/// An FNV-1a digest of reported markers' raw bits, with their count and
/// the blur stage's refits among them.
struct Digest {
    h: u32,
    markers: u32,
    blurred: u32,
}

impl Digest {
    const fn new() -> Self {
        Digest {
            h: FNV_START,
            markers: 0,
            blurred: 0,
        }
    }

    /// Digest `m`: pose, contrast, `l2`, `r2`, ring contrast, the junction
    /// stage's three statistics, the blur stage's footprint and statistic,
    /// emission row.
    ///
    /// # Work bound
    /// Constant: 18 FNV steps.
    fn add(&mut self, m: &Marker) {
        let f = &m.fit;
        let q = &f.params;
        for w in [
            q.pose.x.to_bits() as u32,
            q.pose.y.to_bits() as u32,
            q.pose.theta.0,
            q.pose.sx.to_bits() as u32,
            q.pose.sy.to_bits() as u32,
            q.contrast.xb.to_bits() as u32,
            q.contrast.yb.to_bits() as u32,
            q.contrast.xw.to_bits() as u32,
            q.contrast.yw.to_bits() as u32,
            f.l2.to_bits(),
            f.r2.to_bits() as u32,
            f.ring.to_bits() as u32,
            m.junction.h_pos,
            m.junction.h_theta,
            m.junction.lr,
            m.blur.w.to_bits() as u32,
            m.blur.lr,
            u32::from(m.emitted_at_row),
        ] {
            self.h = fnv(self.h, w);
        }
        self.markers = self.markers.saturating_add(1);
        self.blurred = self.blurred.saturating_add(u32::from(m.blur.accepted));
    }
}

/// Width of the VGA self-test frame ([`vga_row`]).
pub const VGA_WIDTH: u16 = 640;
/// Height of the VGA self-test frame.
pub const VGA_HEIGHT: u16 = 480;

/// The pipeline of the 640x480 configuration for diameters 16–96 px
/// ([`vga_config`]): its default detector (both circles, 11 lines), a
/// 162-row ring, 64 candidates, the 51-pixel grid window of `d_min` 16.
pub type VgaPipeline = Pipeline<640, 162, 11, 64, 51>;

/// [`VgaPipeline`] with the detector's inner circle alone
/// ([`crate::detect::DetectConfig::without_outer`]: 7 lines), the build
/// whose state fits 128 KiB (its stack comes on top: `crate::pipeline`,
/// *RAM*).
pub type VgaPipeline7 = Pipeline<640, 162, 7, 64, 51>;

/// The pipeline of the 640x480 configuration for diameters 16–64 px
/// ([`vga_config_64`]): the default detector (11 lines), the 112-row ring
/// of `d_max` 64, 64 candidates, the 51-pixel grid window of `d_min` 16;
/// state and stack together within 128 KiB (`crate::pipeline`, *RAM*).
pub type VgaPipeline64 = Pipeline<640, 112, 11, 64, 51>;

/// The default configuration of 640x480 frames with markers of 16–96 px
/// and at most 64 estimates (with `outer = false`, the inner detector
/// circle alone, for [`VgaPipeline7`]).
pub fn vga_config(outer: bool) -> PipelineConfig {
    let mut cfg = PipelineConfig::new(
        VGA_WIDTH,
        VGA_HEIGHT,
        Length::lit("16"),
        Length::lit("96"),
        64,
    );
    if !outer {
        cfg.detect = cfg.detect.without_outer();
    }
    cfg
}

/// The default configuration of 640x480 frames with markers of 16–64 px
/// and at most 64 estimates, for [`VgaPipeline64`].
pub fn vga_config_64() -> PipelineConfig {
    PipelineConfig::new(
        VGA_WIDTH,
        VGA_HEIGHT,
        Length::lit("16"),
        Length::lit("64"),
        64,
    )
}

/// The VGA frame's background level outside the tiles.
pub const VGA_BACKGROUND: u8 = 160;

/// The tiles of the VGA frame: the vector (`true`: [`VECTOR_BLUR`]) and
/// its top-left corner. Six whole tiles (three sharp, three blurred), two
/// whose marker the left and the right border cut 8 px from its centre,
/// one the bottom border.
pub const VGA_TILES: [(bool, i32, i32); 9] = [
    (false, 40, 48),
    (true, 272, 48),
    (false, 504, 48),
    (true, 40, 336),
    (false, 272, 336),
    (true, 504, 336),
    (false, -64, 192),
    (true, 580, 192),
    (false, 150, 424),
];

/// Row `y` of the VGA self-test frame into `row`: [`VGA_BACKGROUND`] with
/// the rows of the [`VGA_TILES`] that cross it (their columns inside the
/// frame). Rows past the frame are background.
///
/// # Work bound
/// One fill and at most 9 tile rows of 96 samples.
pub fn vga_row(y: u16, row: &mut [u8; VGA_WIDTH as usize]) {
    row.fill(VGA_BACKGROUND);
    let w = usize::from(VECTOR_WIDTH);
    for (blur, x0, y0) in VGA_TILES {
        let tile = if blur { VECTOR_BLUR } else { VECTOR };
        let Ok(ty) = usize::try_from(i32::from(y).saturating_sub(y0)) else {
            continue;
        };
        if ty >= usize::from(VECTOR_HEIGHT) {
            continue;
        }
        // Tile columns 0..96 land on frame columns x0..x0 + 96; ty, tx < 96:
        // the index cannot wrap.
        for tx in 0..w {
            let Ok(x) = usize::try_from(x0.saturating_add(tx as i32)) else {
                continue;
            };
            if let (Some(p), Some(v)) = (
                row.get_mut(x),
                tile.get(ty.wrapping_mul(w).wrapping_add(tx)),
            ) {
                *p = *v;
            }
        }
    }
}

/// Run `p` (reset first) on the VGA self-test frame, row by row as
/// [`vga_row`] makes them, with `cfg` ([`vga_config`]); returns the digest
/// of the reported markers (as [`pipeline_digest`]'s), their count and the
/// blur stage's refits.
///
/// # Errors
/// As [`Pipeline::push_row`] (none for the built-in frame), and
/// [`Error::BadConfig`] when `p` was built for another configuration.
///
/// # Work bound
/// One 640x480 frame: the detector's fixed work plus at most 64 estimates.
pub fn vga_digest<const H: usize, const L: usize>(
    p: &mut Pipeline<640, H, L, 64, 51>,
    cfg: &PipelineConfig,
) -> Result<(u32, u32, u32), Error> {
    frame_digest(p, cfg, vga_row)
}

/// Where [`VECTOR_LARGE`] lies in [`large_row`]'s frame: its top-left
/// corner.
pub const LARGE_AT: (i32, i32) = (224, 144);

/// Row `y` of a 640x480 frame of [`VGA_BACKGROUND`] with [`VECTOR_LARGE`]
/// at [`LARGE_AT`].
///
/// # Work bound
/// One fill and one tile row of 192 samples.
pub fn large_row(y: u16, row: &mut [u8; VGA_WIDTH as usize]) {
    row.fill(VGA_BACKGROUND);
    let side = usize::from(LARGE_SIDE);
    let (x0, y0) = LARGE_AT;
    let Ok(ty) = usize::try_from(i32::from(y).saturating_sub(y0)) else {
        return;
    };
    if ty >= side {
        return;
    }
    let at = usize::try_from(x0).unwrap_or(0);
    // ty < 192: the offsets cannot wrap.
    let from = ty.wrapping_mul(side);
    if let (Some(dst), Some(src)) = (
        row.get_mut(at..at.saturating_add(side)),
        VECTOR_LARGE.get(from..from.wrapping_add(side)),
    ) {
        dst.copy_from_slice(src);
    }
}

/// [`vga_digest`] of [`large_row`]'s frame: the 16–96 px configuration's
/// measured worst case of one candidate (its largest marker, blurred).
///
/// # Errors
/// As [`vga_digest`].
///
/// # Work bound
/// One 640x480 frame: the detector's fixed work plus at most 64 estimates.
pub fn large_digest<const H: usize, const L: usize>(
    p: &mut Pipeline<640, H, L, 64, 51>,
    cfg: &PipelineConfig,
) -> Result<(u32, u32, u32), Error> {
    frame_digest(p, cfg, large_row)
}

/// Run `p` (reset first) on the 640x480 frame `row` makes, with `cfg`; the
/// digest of the reported markers, their count and the blur stage's refits.
fn frame_digest<const H: usize, const L: usize>(
    p: &mut Pipeline<640, H, L, 64, 51>,
    cfg: &PipelineConfig,
    row_of: fn(u16, &mut [u8; VGA_WIDTH as usize]),
) -> Result<(u32, u32, u32), Error> {
    if p.config() != cfg {
        return Err(Error::BadConfig);
    }
    p.reset();
    let mut d = Digest::new();
    let mut row = [0u8; VGA_WIDTH as usize];
    for y in 0..VGA_HEIGHT {
        row_of(y, &mut row);
        p.push_row(&row, |m| d.add(m))?;
    }
    Ok((d.h, d.markers, d.blurred))
}

/// [`large_digest`] of [`VgaPipeline`] as computed on x86-64 (pinned by a
/// test).
pub const LARGE_DIGEST: u32 = 0x92eb_ae73;

/// [`vga_digest`] of [`VgaPipeline`] as computed on x86-64 (pinned by a
/// test).
pub const VGA_DIGEST: u32 = 0x9b3f_89b1;

/// [`vga_digest`] of [`VgaPipeline7`] as computed on x86-64 (pinned by a
/// test).
pub const VGA7_DIGEST: u32 = 0x34d4_7236;

/// [`vga_digest`] of [`VgaPipeline64`] with [`vga_config_64`] as computed
/// on x86-64 (pinned by a test).
pub const VGA64_DIGEST: u32 = 0x3f35_a8c1;

/// [`pipeline_digest`] as computed on x86-64 (pinned by a test).
pub const PIPELINE_DIGEST: u32 = 0x6f8e_4488;

/// [`pipeline_blur_digest`] as computed on x86-64 (pinned by a test).
pub const PIPELINE_BLUR_DIGEST: u32 = 0x5712_6c2c;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn digests_are_pinned() {
        assert_eq!(trig_digest(), TRIG_DIGEST, "got {:#010x}", trig_digest());
    }
}
