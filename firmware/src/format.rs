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
//!
//! Model, scale search and refinement (`model`, `scale`, `refine`):
//!
//! | operation | inputs | accumulator | rounding | saturation |
//! |---|---|---|---|---|
//! | [`sin_cos_fine`] | [`FineAngle`] | `i64` interpolation | round half up at 2^-30 | exact range; equals [`sin_cos`] on the [`Angle`] grid |
//! | pixel to marker-local map | [`Coord`] offsets (clamped to `+-2^14` px) x [`InvScale`] | `i64` (48 fraction bits, below `2^62`) | nearest, to [`Local`] | cannot overflow; saturates far outside the marker (fast path "outside") |
//! | cross / dot products, areas | [`Local`] x [`Local`] | `i64` = [`LocalArea`] | exact | cannot overflow: `\|q\| < 2` on the exact path |
//! | circle crossing `t` | [`LocalArea`] | `i128`, bitwise `isqrt` (32 steps) | floor sqrt, nearest division | `t` clamped to `[0, 1]` |
//! | sector angle | [`LocalArea`] pair | CORDIC, `i64` [`ArcAngle`], 16 steps, then `y / x` in `i128` | truncating shifts, nearest division | `\|error\| < 1e-15` rad |
//! | coverage ratio | [`LocalArea`] / [`LocalArea`] | `i128` | nearest | clamped to `[0, 1]` [`Cover`] |
//! | single-edge share (fit path) | [`Local`] centre, edge vectors, `(r^2 - R^2) / R^2` Taylor series (8 and 7 terms) | `i64` Q30, `1 / a` by one `i64` division and widening products, curvature moment in `i128` | truncating quotients, nearest products | clamped to `[0, 1]` [`Cover`]; ranges proven in `model::edge_share` |
//! | contrast curve `C(m)` | [`Cover`], [`Contrast`](crate::model::Contrast) | `i128` products | nearest | saturating [`Level`] |
//! | residual square, sums | [`Level`]^2 | `i64` [`SumSq`] | nearest at 2^-22 | saturating |
//! | normal matrix `J^T J`, `J^T r` | [`Level`] x [`Level`] | `i64` [`NormAcc`] | nearest at 2^-30 | saturating |
//! | Jacobi scaling, LDL^T solve | [`NormAcc`] | `i128`, stored [`NormMat`] | nearest | saturating; a pivot below `2^-30` fails the solve |
//! | mutation step | `u32` draw x [`EsScale`] x std | `i128` | nearest | parameters projected on their box |
//! | scale rung contrast fit | [`Cover`], [`Sample`] | `i128` sums of `w, w^2, o, w o, o^2` (exact) | nearest, at the gain and the mean square only | saturating |
//! | noise `sigma` (std) | [`SumSq`], [`Contrast`](crate::model::Contrast) | `i128`, 32-step bisection, two 257-point Gaussian-moment tables | linear interpolation (`1.2e-4`) | `sigma <= 2` |
//! | reported std | [`NormMat`] inverse columns x noise | `i128`, 32 fraction bits of the unit's variance | floor sqrt | to [`Length`], [`Degrees`] |
//!
//! Detect and grid (`detect`, `grid`):
//!
//! | operation | inputs | accumulator | rounding | saturation |
//! |---|---|---|---|---|
//! | 3x3 box sum | 9 [`Sample`] | `u16` = [`BoxSum`] | exact | cannot overflow: `9 * 255 = 2295` |
//! | ChESS response `R9` | 25 [`BoxSum`] | `i32` = [`Response`] | exact (`R9 = 20655 R`, [`RESPONSE_PER_UNIT`]) | cannot overflow: `R9` in `[-495720, 165240]` |
//! | quadratic peak | 3 [`Response`] | `i128` division | nearest (ties away) at 2^-16 px, to [`Coord`] | clamped to `±0.5` px |
//! | grid offset `k` | `half_range` x index | `i128` division | nearest (ties away) at 2^-16 px | `\|offset\| <= half_range` |
//! | rotated offset `du`, `dv` | [`Trig`] x [`Coord`] | `i64` (Q.46, exact) | half up to Q.30 | cannot overflow: `\|d\| < 2^6` px |
//! | half-plane coverage | Q.30 distance, per-angle `1/a`, `1/(2ab)` (Q.30) | `i64` products | half up at 2^-30 | clamped to `[0, 1]` [`Cover`] |
//! | grid model `lo + (hi - lo) w` | [`Level`], [`Cover`] | `i64` | half up at 2^-22 | within `[lo, hi]` |
//! | grid score | [`Level`] residual squared | `u64` (Q.44, exact), summed as [`SumSq`] | half up at 2^-22 per pixel | cannot overflow: `window * 255^2 < 2^41` |
//! | grid `r2` | [`SumSq`], exact integer `SST` | `u128` division | nearest | saturating [`Ratio`] |

use fixed::types::{I10F22, I16F16, I24F40, I2F30, I32F32, I34F30, I40F24, I42F22, I4F60, U16F16};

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

// ---------------------------------------------------------------------------
// Model, scale search and refinement (`model`, `scale`, `refine`).
// ---------------------------------------------------------------------------

/// An orientation as a 32-bit binary angle: `2^32` LSB = 180 degrees, so
/// wrapping arithmetic means "modulo 180 degrees" as for [`Angle`]. Step
/// `180 / 2^32` deg = 4.2e-8 deg (7.3e-10 rad): the refinement moves the
/// orientation in steps far below its bound (0.02 deg at `sigma = 0.02`).
/// `Angle(a)` is `FineAngle(a << 16)` exactly.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct FineAngle(pub u32);

impl FineAngle {
    /// The [`Angle`] `a`, exactly.
    pub const fn from_angle(a: Angle) -> FineAngle {
        FineAngle((a.0 as u32) << 16)
    }
    /// Rounded to the nearest [`Angle`] (modulo 180 degrees).
    pub const fn to_angle(self) -> Angle {
        Angle((self.0.wrapping_add(1 << 15) >> 16) as u16)
    }
    /// `self + lsb` with a signed offset in LSBs, modulo 180 degrees.
    pub const fn wrapping_offset(self, lsb: i32) -> FineAngle {
        FineAngle(self.0.wrapping_add(lsb as u32))
    }
}

/// `(sin, cos)` of `a`, to within `3e-7` (the quarter-wave table of
/// [`sin_cos`], interpolated at 2^21 sub-steps per table step). On the
/// [`Angle`] grid it returns exactly what [`sin_cos`] returns.
///
/// # Work bound
/// Two table reads and two multiply-adds per value; no loop.
pub fn sin_cos_fine(a: FineAngle) -> (Trig, Trig) {
    let (q, r) = (a.0 >> 31, a.0 & 0x7fff_ffff);
    let sin_q = interp_fine(r);
    let cos_q = interp_fine(0x8000_0000u32.saturating_sub(r));
    if q == 0 {
        (sin_q, cos_q)
    } else {
        (cos_q, cos_q_neg(sin_q))
    }
}

/// `sin(r * 90 deg / 2^31)` for `r` in `0..=2^31`.
fn interp_fine(r: u32) -> Trig {
    use crate::trig_table::SIN_Q30;
    let k = (r >> 21) as usize;
    let f = i64::from(r & 0x1f_ffff);
    let lo = SIN_Q30.get(k).copied().unwrap_or(1 << 30);
    let hi = SIN_Q30.get(k.saturating_add(1)).copied().unwrap_or(lo);
    // |hi - lo| < 2^21 and f < 2^21: the product stays below 2^42.
    let v = i64::from(lo)
        .saturating_mul(1 << 21)
        .saturating_add((i64::from(hi).saturating_sub(i64::from(lo))).saturating_mul(f))
        .saturating_add(1 << 20)
        >> 21;
    Trig::from_bits(v.clamp(i64::from(i32::MIN), i64::from(i32::MAX)) as i32)
}

/// A marker-local coordinate (MARKER.md §1), unit = the outer ring radius.
/// Q2.30 signed: range `[-2, 2)`, step `2^-30` (9.3e-10 radii, 2.2e-8 px on
/// a 48 px marker). The exact path of the model maps only corners within
/// `1.3 + 2 * 0.36 < 2` radii of the centre (`model::S_MIN`).
pub type Local = I2F30;

/// Twice an area (or a cross / dot product) in marker-local units.
/// Q4.60 signed (`i64`): range `[-8, 8)`, step `2^-60`; products of two
/// [`Local`] values below 2 in magnitude stay below 4.
pub type LocalArea = I4F60;

/// An angle in radians from the CORDIC of `model::atan2`. Q4.60 signed
/// (`i64`): range `[-8, 8)`, step `2^-60`; accurate to `1e-15` rad.
pub type ArcAngle = I4F60;

/// An entry of the inverse pose map `diag(1/sx, 1/sy) R(-theta)`, marker
/// radii per pixel. Q32.32 signed (`i64`): range `[-2^31, 2^31)`, step
/// `2^-32` (2.3e-10, a relative `2^-28` of an entry of a 48 px marker, far
/// below the `3e-7` of [`sin_cos_fine`]); entries lie within `1 / S_MIN =
/// 0.5` in magnitude, so an entry times a [`Coord`] offset stays below `2^62`.
pub type InvScale = I32F32;

/// A coverage (white share of a pixel square), also the input side `Xb`,
/// `Xw` of the contrast curve. Q2.30 signed: range `[-2, 2)`, step `2^-30`;
/// values lie in `[0, 1]`.
pub type Cover = I2F30;

/// A grey level: the output side `Yb`, `Yw` of the contrast curve, a model
/// pixel value and a residual, in 8-bit sample units (`0..=255`, so that a
/// sample is exact). Q10.22 signed: range `[-512, 512)`, step `2^-22`
/// (2.4e-7 levels, 9.4e-10 of full scale).
pub type Level = I10F22;

/// A sum of squared residuals, grey levels squared. Q42.22 signed (`i64`):
/// range `[-2^41, 2^41)` (33 million pixels at full-scale residual), step
/// `2^-22`.
pub type SumSq = I42F22;

/// An accumulator of the normal equations (`J^T J`, `J^T r`), grey levels
/// squared (Jacobian columns in levels per parameter unit). Q34.30 signed
/// (`i64`): range `[-2^33, 2^33)`, step `2^-30`; a column's square stays
/// below `2^4` per pixel, so `2^29` pixels fit.
pub type NormAcc = I34F30;

/// An entry of the Jacobi-scaled normal matrix (unit diagonal), its LDL^T
/// factors, the scaled right-hand side and solution, and the damping.
/// Q24.40 signed (`i64`): range `[-2^23, 2^23)`, step `2^-40` (9.1e-13).
pub type NormMat = I24F40;

/// The mutation scale of the evolutionary step (multiples of a standard
/// error). Q40.24 signed (`i64`): range `[-2^39, 2^39)`, step `2^-24`.
pub type EsScale = I40F24;

/// `l2 = sqrt(sum of squared residuals)` in intensity units `0..1` (MARKER.md
/// §4). Q16.16 unsigned: range `[0, 65536)`, step `2^-16`.
pub type L2 = U16F16;

/// A share in `[0, 1]` (`r2`, the visible fraction, a probability); `r2` may
/// be negative. Q2.30 signed: range `[-2, 2)`, step `2^-30`.
pub type Ratio = I2F30;

/// A one-sigma orientation error in degrees. Q16.16 signed: step `2^-16`
/// deg (1.5e-5 deg, a thousandth of the bound at `sigma = 0.02`).
pub type Degrees = I16F16;

/// A ratio of lengths near one (the scale ladder's rung ratio). Q2.30
/// signed: range `[-2, 2)`, step `2^-30`.
pub type LengthRatio = I2F30;

// ---------------------------------------------------------------------------
// Detect and grid (`detect`, `grid`).
// ---------------------------------------------------------------------------

/// A 3x3 box SUM of samples (the reference's box MEAN times 9, in sample
/// units). `u16`: range `0..=2295`, step 1 sample.
pub type BoxSum = u16;

/// A ChESS detector response on box sums, scaled to be exact in integers:
/// `R9 = 9 SR - 9 DR - |9 sum(ring) - 16 sum(3x3)|` (see `detect`), which is
/// [`RESPONSE_PER_UNIT`] times the reference's response in intensity units.
/// `i32`: range `[-495720, 165240]`, step `1 / 20655` intensity unit.
pub type Response = i32;

/// [`Response`] LSBs per unit of the reference's (intensity) response:
/// `9 * 9 * 255` (box sums are 9 means, 255 levels per intensity, and the
/// response is multiplied by 9 to clear the mean response's `16 / 9`).
pub const RESPONSE_PER_UNIT: i32 = 9 * 9 * 255;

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
    fn fine_sin_cos_extends_the_coarse_one() {
        for lsb in (0..=u16::MAX).step_by(13).chain([0x7fff, 0x8000, u16::MAX]) {
            assert_eq!(
                sin_cos_fine(FineAngle::from_angle(Angle(lsb))),
                sin_cos(Angle(lsb))
            );
        }
        let mut worst: f64 = 0.0;
        for k in 0..20_000u32 {
            let a = k.wrapping_mul(2_654_435_761);
            let (s, c) = sin_cos_fine(FineAngle(a));
            let t = f64::from(a) * core::f64::consts::PI / 4_294_967_296.0;
            worst = worst.max((s.to_num::<f64>() - t.sin()).abs());
            worst = worst.max((c.to_num::<f64>() - t.cos()).abs());
        }
        assert!(worst < 3e-7, "{worst}");
        assert_eq!(FineAngle(0xffff_9000).to_angle(), Angle(0));
        assert_eq!(FineAngle(0x0001_7fff).to_angle(), Angle(1));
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
