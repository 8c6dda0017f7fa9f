//! Digests of the firmware's results on built-in inputs, the same on every
//! target: the host tests pin them, and the emulated Cortex-M program
//! (`firmware/mcu`) recomputes them and compares bit for bit.

use crate::format::{sin_cos, Angle};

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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn digests_are_pinned() {
        assert_eq!(trig_digest(), TRIG_DIGEST, "got {:#010x}", trig_digest());
    }
}
