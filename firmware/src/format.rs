//! Every fixed-point format of the pipeline, named once.
//!
//! Each alias carries its Q format, range and step; signatures use these
//! names, never a bare `I16F16`. The operator table lists, for each operation
//! of the pipeline, the input formats, the accumulator, the rounding and the
//! saturation; stages add their rows as they land.
//!
//! | operation | inputs | accumulator | rounding | saturation |
//! |---|---|---|---|---|
//! | [`sin_cos`] | [`Angle`] | `i64` interpolation | round half up at 2^-30 | exact range, cannot overflow |
//! | [`Angle`] add/sub | [`Angle`] | `u16` | none | wraps: that is the meaning (180 deg period) |

use fixed::types::{I16F16, I2F30};

/// A sensor sample: 8-bit grey, `0..=255`, 255 = white (MARKER.md §3).
pub type Sample = u8;

/// An image coordinate in pixels, pixel centres at integers (MARKER.md §2).
/// Q16.16 signed: range `[-32768, 32768)` px, step `2^-16` px (1.5e-5 px), far
/// below the 1e-3 px the estimator resolves; frames up to 32767 px wide.
pub type Coord = I16F16;

/// A length in pixels (semi-axes `sx`, `sy`, radii). Q16.16 signed, range as
/// [`Coord`]; lengths are positive by construction.
pub type Length = I16F16;

/// A value of sine or cosine. Q2.30 signed: range `[-2, 2)`, step `2^-30`
/// (9.3e-10); the values used lie in `[-1, 1]`.
pub type Trig = I2F30;

/// An orientation as a binary angle: the full `u16` range is 180 degrees, the
/// marker's period (MARKER.md §2), so wrapping arithmetic is exact and means
/// "modulo 180 degrees". Step `180 / 65536` deg = 0.00275 deg, a tenth of the
/// rotation bound at `sigma = 0.02`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Angle(pub u16);

impl Angle {
    /// Zero.
    pub const ZERO: Angle = Angle(0);
    /// LSBs per 180 degrees.
    pub const HALF_TURN_LSB: u32 = 1 << 16;

    /// The angle `num / den` of a half turn (`den > 0`), rounded down. `None`
    /// when `den` is 0.
    pub const fn from_fraction(num: u32, den: u32) -> Option<Angle> {
        if den == 0 {
            return None;
        }
        // num < 2^32, so num << 16 < 2^48 fits; den > 0 was checked.
        match ((num as u64) << 16).checked_div(den as u64) {
            Some(lsb) => Some(Angle(lsb as u16)),
            None => None,
        }
    }
    /// `self + o`, modulo 180 degrees.
    pub const fn wrapping_add(self, o: Angle) -> Angle {
        Angle(self.0.wrapping_add(o.0))
    }
    /// `self - o`, modulo 180 degrees.
    pub const fn wrapping_sub(self, o: Angle) -> Angle {
        Angle(self.0.wrapping_sub(o.0))
    }
    /// `self + lsb` with a signed offset in LSBs, modulo 180 degrees.
    pub const fn wrapping_offset(self, lsb: i32) -> Angle {
        Angle(self.0.wrapping_add(lsb as u16))
    }
}

/// `(sin, cos)` of `a`, to within `3e-7` (table of 1025 quarter-wave points,
/// linear interpolation; the table's own rounding is `5e-10`).
///
/// `a` covers `[0, 180)` degrees: the first quadrant reads the table forward,
/// the second mirrors it (`sin(180 - t) = sin t`, `cos(180 - t) = -cos t`).
///
/// # Work bound
/// Two table reads and two multiply-adds per value; no loop.
pub fn sin_cos(a: Angle) -> (Trig, Trig) {
    // 2^16 LSB = 180 deg, so 2^15 = 90 deg; the table has 1024 steps per 90
    // deg: 32 LSB per step.
    let x = u32::from(a.0);
    let (q, r) = (x >> 15, x & 0x7fff);
    let sin_q = interp(r);
    let cos_q = interp(0x8000u32.saturating_sub(r));
    if q == 0 {
        (sin_q, cos_q)
    } else {
        (cos_q, cos_q_neg(sin_q))
    }
}

fn cos_q_neg(v: Trig) -> Trig {
    v.saturating_neg()
}

/// `sin(r * 90 deg / 2^15)` for `r` in `0..=2^15`.
fn interp(r: u32) -> Trig {
    use crate::trig_table::SIN_Q30;
    let k = (r >> 5) as usize;
    let f = i64::from(r & 31);
    let lo = SIN_Q30.get(k).copied().unwrap_or(1 << 30);
    let hi = SIN_Q30.get(k.saturating_add(1)).copied().unwrap_or(lo);
    // lo + (hi - lo) * f / 32, rounded half up; |hi - lo| < 2^21, no overflow.
    let v = i64::from(lo)
        .saturating_mul(32)
        .saturating_add((i64::from(hi).saturating_sub(i64::from(lo))).saturating_mul(f))
        .saturating_add(16)
        >> 5;
    Trig::from_bits(v.clamp(i64::from(i32::MIN), i64::from(i32::MAX)) as i32)
}

#[cfg(test)]
mod tests {
    use super::*;
    extern crate std;

    #[test]
    fn trig_table_matches_f64() {
        for (k, &v) in crate::trig_table::SIN_Q30.iter().enumerate() {
            let want = (k as f64 * core::f64::consts::PI / 2048.0).sin() * (1u64 << 30) as f64;
            assert!((f64::from(v) - want).abs() <= 0.5, "k={k}");
        }
    }

    #[test]
    fn sin_cos_is_accurate_over_the_half_turn() {
        let mut worst: f64 = 0.0;
        for lsb in (0..=u16::MAX)
            .step_by(7)
            .chain([0x7fff, 0x8000, 0x8001, u16::MAX])
        {
            let (s, c) = sin_cos(Angle(lsb));
            let t = f64::from(lsb) * core::f64::consts::PI / 65536.0;
            worst = worst.max((s.to_num::<f64>() - t.sin()).abs());
            worst = worst.max((c.to_num::<f64>() - t.cos()).abs());
        }
        assert!(worst < 3e-7, "{worst}");
    }

    #[test]
    fn angles_wrap_modulo_a_half_turn() {
        let a = Angle(65000);
        assert_eq!(a.wrapping_add(Angle(1000)), Angle(464));
        assert_eq!(Angle(10).wrapping_sub(Angle(20)), Angle(65526));
        assert_eq!(Angle::from_fraction(1, 9), Some(Angle(7281)));
        assert_eq!(Angle::from_fraction(1, 0), None);
        assert_eq!(Angle(5).wrapping_offset(-6), Angle(u16::MAX));
    }
}
