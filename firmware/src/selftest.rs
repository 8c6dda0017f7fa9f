//! Digests of the firmware's results on built-in inputs, the same on every
//! target: the host tests pin them, and the emulated Cortex-M program
//! (`firmware/mcu`) recomputes them and compares bit for bit.

use crate::error::Error;
use crate::format::{sin_cos, Angle, Length};
use crate::pipeline::{Pipeline, PipelineConfig};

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
/// 97): its marker runs the blur stage's every pass and is refitted.
pub const VECTOR_BLUR: &[u8] = include_bytes!("../vectors/marker96_blur.raw");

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
    let mut h = FNV_START;
    let (mut n, mut blurred) = (0u32, 0u32);
    for row in vector.chunks_exact(usize::from(VECTOR_WIDTH)) {
        p.push_row(row, |m| {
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
                h = fnv(h, w);
            }
            n = n.saturating_add(1);
            blurred = blurred.saturating_add(u32::from(m.blur.accepted));
        })?;
    }
    Ok((h, n, blurred))
}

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
