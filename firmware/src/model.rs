//! Model: the marker's image in fixed point (MARKER.md §1–§3), the
//! counterpart of the f64 `host::reference::model`.
//!
//! A pixel's value is `C(m)`, `m` the white share of its square (area
//! sampling, exact up to fixed-point rounding) and `C` the contrast curve.
//! The pixel's four corners are mapped to marker-local coordinates by the
//! inverse affine map `q = diag(1/sx, 1/sy) R(-theta) (p - c)`; the square
//! becomes a parallelogram there and the marker's edges are the circles
//! `rho = 0.7, 1.0, 1.3` and the axes `u = 0`, `v = 0`. A pixel clear of
//! every edge (a bound on how far its corners reach from its centre says so)
//! takes a closed-form fast path; the others are clipped exactly:
//!
//! - the quadrants `u >= 0, v >= 0` and `u <= 0, v <= 0` by Sutherland–Hodgman
//!   on a fixed-capacity vertex array;
//! - each polygon intersected with a disk by the triangle fan from the origin
//!   (each edge splits where it crosses the circle: inner pieces give their
//!   triangle; the outer pieces between the boundary's exit from the disk
//!   and its next entry give one circular sector between those two points,
//!   the sum of the sectors they subtend);
//! - a square clear of both axes (all corners strictly in one quadrant)
//!   skips the quadrant clips, which would return it whole or empty;
//! - sector angles by a 16-step CORDIC and one division for the residual
//!   ([`atan2`]), square roots by a bitwise integer square root with a fixed
//!   number of steps.
//!
//! The fit's values ([`MarkerFrame::white_raw`], [`MarkerFrame::white_inside_raw`],
//! [`MarkerFrame::white_grad_raw`]) add a third path between the two, the
//! *single-edge path*, for a pixel that one edge alone can cross (most edge
//! pixels: the ones along a circle away from the axes, and along an axis
//! inside the sector disk). The pixel is a parallelogram in local
//! coordinates, so its share on one side of a line is that of the unit
//! square, in closed form (three divisions, no clipping, no angle). A
//! straight axis is then exact. A circle is its tangent at the pixel
//! centre's radial line, shifted by the circle's mean offset over the
//! square, minus the curvature times the chord's excess second moment
//! (first order in pixel size over radius of curvature). Poses that curve
//! tighter than a 16 px round marker (`min(sx, sy)^2 / max(sx, sy) < 8` px)
//! keep the exact path. [`MarkerFrame::coverage`] is always exact.
//!
//! [`MarkerFrame::white_grad_raw`] also gives the derivatives of `m` with
//! respect to the pose, analytically: the polygons carry their vertices'
//! velocities and the derivative of each area is the flux of the moving
//! pixel boundary through the part of it inside the region.
//!
//! # Accuracy
//! Local coordinates carry 30 fraction bits ([`Local`], 9.3e-10 of an outer
//! radius), areas 60 ([`LocalArea`](crate::format::LocalArea)); a sector
//! angle errs by less than `1e-15` rad ([`atan2`]). The largest error left
//! is that of [`sin_cos_fine`] (3e-7), which shears the marker by at most
//! `6e-7` of its radius: on the paper's markers (`d <= 48`) an edge moves by
//! less than `2e-5` px, so a coverage errs by less than `3e-5` of full scale
//! (measured against the f64 reference: at most `1.5e-5`, rms `3.5e-6` over
//! edge pixels).
//!
//! The single-edge path errs by second-order terms of the curvature. Its
//! bounds, stated by the round-marker diameter `2 rho` whose ring has the
//! pose's tightest image radius of curvature `rho = min(sx, sy)^2 / max(sx,
//! sy)`, checked by `single_edge_path_is_close_to_the_exact_path` over
//! 160 poses with aspect up to 2.5 and four of 100–1020 px semi-axes and
//! aspect up to 4 (measured worst / rms in brackets):
//! `2 rho` in 16–24 px at most `2e-3` (`1.3e-3` / `4.4e-5`), 24–48 px
//! `1.5e-3` (`7.1e-4` / `1.4e-5`), beyond 48 px `5e-4` (`3.1e-4` /
//! `4.4e-6`). Against noise of `sigma = 0.02` this moves no estimate
//! measurably: the Monte Carlo's CRLB ratios are unchanged.
//!
//! # Work bound
//! Fast path: one affine map and a few compares. Exact path: 4 corner maps,
//! at most 3 polygons of at most [`MAX_VERTS`] edges, each edge at most one
//! square root (32 steps) and 2 divisions per disk, and one [`atan2`] (16
//! steps and a division) per exit–entry pair of crossings (one for a pixel
//! crossed by one circle). Single-edge path: one 32-step square root (a
//! circle) and three `i64` divisions.

use crate::error::Error;
use crate::format::{sin_cos_fine, Coord, Cover, FineAngle, Length, Level, Local};

/// `1.0` in [`Local`] and [`Cover`] raw units (30 fraction bits).
pub const ONE_Q30: i64 = 1 << 30;
/// Radius of the four-sector disk (0.70) in [`Local`] raw units, rounded.
pub const R_SECTOR_Q30: i64 = 751_619_277;
/// Outer radius of the black ring (1.00) in [`Local`] raw units.
pub const R_RING_Q30: i64 = ONE_Q30;
/// Outer radius of the quiet zone (1.30, the fit mask) in [`Local`] raw units.
pub const R_MASK_Q30: i64 = 1_395_864_371;
/// `0.70^2` with 30 fraction bits, rounded: the sector disk in the area formulas.
pub const R2_SECTOR_Q30: i64 = 526_133_494;
/// `1.00^2` with 30 fraction bits.
pub const R2_RING_Q30: i64 = ONE_Q30;
/// `1.30^2` with 30 fraction bits, rounded.
pub const R2_MASK_Q30: i64 = 1_814_623_683;

/// Smallest semi-axis the model accepts, pixels. It keeps the reach of a pixel
/// square below 0.36 outer radii, so that every corner the exact path maps
/// lies within `|q| < 1.3 + 2 * 0.36 < 2`, inside the [`Local`] range, and a
/// pixel-sized arc subtends less than 90 degrees.
pub const S_MIN: Length = Length::lit("2");
/// Largest semi-axis the model accepts, pixels: keeps the entries of the
/// inverse map ([`InvScale`](crate::format::InvScale)) above `2^-10`, so their
/// relative rounding (below `2^-23`) stays under the error of [`sin_cos_fine`].
pub const S_MAX: Length = Length::lit("1024");

/// Half the diagonal of a unit pixel square, `sqrt(2) / 2`, Q2.30 rounded up.
const HALF_DIAG_Q30: i64 = 759_250_125;
/// LSBs of [`Local`] added to the reach bound: covers the rounding of the
/// corner maps (one half LSB each) and of the bound itself.
const REACH_MARGIN: i64 = 8;
/// A centre farther than this along either axis (1.9 outer radii) is clear
/// of the ring (`1.0 + reach < 1.9`) without squaring.
const FAR_Q30: i64 = 2_040_109_466;

/// Largest vertex count of a clipped quadrilateral (4, plus one per half-plane,
/// plus slack).
pub const MAX_VERTS: usize = 8;
/// CORDIC steps in [`atan2`] before the residual division: the residual
/// angle after 16 steps is at most `atan(2^-15)`.
pub const CORDIC_STEPS: usize = 16;

/// `atan(2^-i)` in [`ArcAngle`](crate::format::ArcAngle) raw units (Q4.60), rounded (mpmath, 200 bits).
const ATAN_Q60: [i64; CORDIC_STEPS] = [
    905_502_432_259_640_355,
    534_549_298_976_576_474,
    282_441_168_888_798_124,
    143_371_547_418_228_444,
    71_963_988_336_308_046,
    36_017_075_762_092_179,
    18_012_932_708_689_205,
    9_007_016_009_513_623,
    4_503_576_721_087_964,
    2_251_796_950_380_271,
    1_125_899_548_928_887,
    562_949_908_682_076,
    281_474_971_118_251,
    140_737_487_656_277,
    70_368_744_090_283,
    35_184_372_077_909,
];
/// `pi / 2` in [`ArcAngle`](crate::format::ArcAngle) raw units.
const HALF_PI_Q60: i64 = 1_811_004_864_519_280_711;

// ---------------------------------------------------------------------------
// Integer helpers shared by the numerics stages (model, scale, refine).
// ---------------------------------------------------------------------------

/// `x` saturated into `i64`.
pub(crate) fn sat64(x: i128) -> i64 {
    i64::try_from(x).unwrap_or(if x < 0 { i64::MIN } else { i64::MAX })
}

/// `n / d` rounded to nearest (ties away from zero); 0 when `d == 0`.
pub(crate) fn div_round(n: i128, d: i128) -> i128 {
    if d == 0 {
        return 0;
    }
    let (n, d) = if d < 0 {
        (n.saturating_neg(), d.saturating_neg())
    } else {
        (n, d)
    };
    let half = d >> 1;
    if n >= 0 {
        n.saturating_add(half).checked_div(d).unwrap_or(0)
    } else {
        n.saturating_neg()
            .saturating_add(half)
            .checked_div(d)
            .unwrap_or(0)
            .saturating_neg()
    }
}

/// `(a * b) >> sh` rounded to nearest, in `i128`, saturated into `i64`.
pub(crate) fn mul_shr(a: i64, b: i64, sh: u32) -> i64 {
    // The same bits in i64 whenever the product and the rounding bias fit.
    if (1..64).contains(&sh) {
        if let Some(x) = a
            .checked_mul(b)
            .and_then(|p| p.checked_add(1i64 << sh.saturating_sub(1)))
        {
            return x >> sh;
        }
    }
    // |a b| <= 2^126: the i128 product is exact (the saturating form never
    // saturated; this one needs no overflow check).
    let p = i128::from(a).wrapping_mul(i128::from(b));
    sat64(shr_round(p, sh))
}

/// `x >> sh` rounded to nearest (ties toward +infinity); `sh < 127`.
pub(crate) fn shr_round(x: i128, sh: u32) -> i128 {
    if sh == 0 {
        return x;
    }
    x.saturating_add(1i128 << (sh.min(126).saturating_sub(1))) >> sh.min(126)
}

/// `floor(sqrt(x))` by the bitwise (digit-by-digit) method.
///
/// # Work bound
/// Exactly 32 steps of a compare, a subtraction and two shifts, no
/// data-dependent branch.
pub fn isqrt_u64(x: u64) -> u64 {
    let mut rem = x;
    let mut root: u64 = 0;
    let mut bit: u64 = 1 << 62;
    for _ in 0..32 {
        let trial = root.saturating_add(bit);
        // take = all ones when rem >= trial, else 0: no data-dependent branch.
        let take = u64::from(rem >= trial).wrapping_neg();
        rem = rem.wrapping_sub(trial & take);
        root = (root >> 1).wrapping_add(bit & take);
        bit >>= 2;
    }
    root
}

/// `floor(sqrt(x))` for 128-bit `x`.
///
/// # Work bound
/// Exactly 64 steps, no data-dependent branch.
pub fn isqrt_u128(x: u128) -> u128 {
    let mut rem = x;
    let mut root: u128 = 0;
    let mut bit: u128 = 1 << 126;
    for _ in 0..64 {
        let trial = root.saturating_add(bit);
        let take = u128::from(rem >= trial).wrapping_neg();
        rem = rem.wrapping_sub(trial & take);
        root = (root >> 1).wrapping_add(bit & take);
        bit >>= 2;
    }
    root
}

/// `atan2(y, x)` in [`ArcAngle`](crate::format::ArcAngle) raw units
/// (radians, Q4.60), in `[-pi, pi]`: a quarter-turn pre-rotation, then
/// [`CORDIC_STEPS`] CORDIC vectoring steps, then the residual angle taken as
/// `y / x` (one division). `x` and `y` share any scale, with
/// `|x|, |y| < 2^62`; `(0, 0)` gives 0.
///
/// # Accuracy
/// After 16 steps the residual angle `phi` is at most `atan(2^-15)`;
/// replacing `atan(y / x)` by `y / x` errs by `phi^3 / 3 < 1.1e-14` rad, the
/// table and the shifts add at most `20 * 2^-56` (relative to the input
/// length, which every use here keeps above `2^56`): below `1e-15` rad in
/// all, far below the `3e-7` of [`sin_cos_fine`].
///
/// # Work bound
/// Exactly [`CORDIC_STEPS`] steps of two shifts and three additions, no
/// data-dependent branch, and one `i128` division.
pub fn atan2(y: i64, x: i64) -> i64 {
    if x == 0 && y == 0 {
        return 0;
    }
    // Four bits of headroom: the CORDIC gain (1.647) times sqrt(2).
    let (mut x, mut y) = (x >> 4, y >> 4);
    let mut z: i64 = 0;
    if x < 0 {
        if y >= 0 {
            (x, y) = (y, x.saturating_neg());
            z = HALF_PI_Q60;
        } else {
            (x, y) = (y.saturating_neg(), x);
            z = HALF_PI_Q60.saturating_neg();
        }
    }
    for (i, t) in ATAN_Q60.iter().take(CORDIC_STEPS).enumerate() {
        // neg = -1 when y <= 0 (rotate the other way), else 0; v ^ neg - neg
        // is v or -v without a branch.
        let neg = i64::from(y <= 0).wrapping_neg();
        let flip = |v: i64| (v ^ neg).wrapping_sub(neg);
        let (dx, dy) = (y >> i, x >> i);
        x = x.saturating_add(flip(dx));
        y = y.saturating_sub(flip(dy));
        z = z.saturating_add(flip(*t));
    }
    // x > 0 here (the pre-rotation and the CORDIC gain keep it positive).
    z.saturating_add(sat64(div_round(
        i128::from(y).saturating_mul(1i128 << 60),
        i128::from(x),
    )))
}

// ---------------------------------------------------------------------------
// Pose and contrast.
// ---------------------------------------------------------------------------

/// Marker-to-image pose (MARKER.md §2): `p = c + R(theta) diag(sx, sy) q`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Pose {
    /// Centre column, pixels.
    pub x: Coord,
    /// Centre row, pixels (y grows down).
    pub y: Coord,
    /// Angle of the marker `u` axis from image `+x` toward `+y`.
    pub theta: FineAngle,
    /// Outer-ring semi-axis along `u`, pixels.
    pub sx: Length,
    /// Outer-ring semi-axis along `v`, pixels.
    pub sy: Length,
}

impl Pose {
    /// Diameter `d = sx + sy`, pixels (saturating).
    ///
    /// # Work bound
    /// Constant: one saturating addition.
    pub fn diameter(&self) -> Length {
        self.sx.saturating_add(self.sy)
    }
}

/// The contrast curve through the black point `(xb, yb)` and the white point
/// `(xw, yw)` (MARKER.md §3): input side in coverage units `0..1`
/// ([`Cover`]), output side in grey levels `0..255` ([`Level`], so that an
/// 8-bit sample is exact).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Contrast {
    /// Black point, input side.
    pub xb: Cover,
    /// Black point, output side, grey levels.
    pub yb: Level,
    /// White point, input side.
    pub xw: Cover,
    /// White point, output side, grey levels.
    pub yw: Level,
}

/// All 9 estimated parameters of one marker (MARKER.md §4).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Params {
    /// Geometry.
    pub pose: Pose,
    /// Contrast curve.
    pub contrast: Contrast,
}

/// Narrowest linear part `xw - xb` a curve may have (`2^-10`): keeps its
/// slope, `1 / (xw - xb)`, within 11 integer bits.
pub const MIN_CURVE_WIDTH_Q30: i64 = 1 << 20;

/// A contrast curve prepared for evaluation: raw values and `1 / (xw - xb)`.
///
/// Ranges (the wrapping operations of the methods rest on them): `xb`, `xw`
/// (raw [`Cover`]) and `yb` (raw [`Level`]) come from `i32` bits, so the
/// width `w = xw - xb` lies in `[2^20, 2^32)` ([`MIN_CURVE_WIDTH_Q30`]) and
/// `|dy| < 2^32`; `inv_w = round(2^60 / w) <= 2^40`. An offset `0 < x < w`
/// on the linear part has `x inv_w <= (w - 1) (2^60 / w + 1/2) < 2^60 +
/// 2^31`, so its position `s = (x inv_w + 2^29) >> 30` lies in `[0, 2^30 +
/// 2]`, and `|dy s| + 2^29 < 2^32 (2^30 + 3) < 2^63`: every product and
/// bias below fits `i64`, where `mul_shr` takes its `i64` branch with the
/// same bits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Curve {
    xb: i64,
    xw: i64,
    yb: i64,
    dy: i64,
    /// `1 / (xw - xb)`, 30 fraction bits.
    inv_w: i64,
    /// The linear part's slope `dy / (xw - xb)`, raw [`Level`] per unit of
    /// coverage: `mul_shr(dy, inv_w, 30)`.
    dyw: i64,
}

/// Shift from a [`Cover`] ratio (30 fraction bits) to [`Level`] (22).
const COVER_TO_LEVEL: u32 = 8;

impl Curve {
    /// Prepare `c`.
    ///
    /// # Errors
    /// [`Error::BadConfig`] when `xw - xb` is below [`MIN_CURVE_WIDTH_Q30`].
    ///
    /// # Work bound
    /// Constant: one division.
    pub fn new(c: &Contrast) -> Result<Self, Error> {
        let (xb, xw) = (i64::from(c.xb.to_bits()), i64::from(c.xw.to_bits()));
        let w = xw.saturating_sub(xb);
        if w < MIN_CURVE_WIDTH_Q30 {
            return Err(Error::BadConfig);
        }
        let (yb, yw) = (i64::from(c.yb.to_bits()), i64::from(c.yw.to_bits()));
        let dy = yw.saturating_sub(yb);
        let inv_w = sat64(div_round(1i128 << 60, i128::from(w)));
        Ok(Curve {
            xb,
            xw,
            yb,
            dy,
            inv_w,
            dyw: mul_shr(dy, inv_w, 30),
        })
    }

    /// `x inv_w` for an offset `0 < x < w` from `xb` on the linear part,
    /// 60 fraction bits (below `2^60 + 2^31`, see [`Curve`]).
    fn offset_q60(&self, x: i64) -> i64 {
        x.wrapping_mul(self.inv_w)
    }

    /// The position `s` of a linear-part offset from its [`Curve::offset_q60`]
    /// `p` (`0 <= p < 2^61`): `(p + 2^29) >> 30`, in `[0, 2^30 + 2]`.
    fn pos_of(p: i64) -> i64 {
        p.wrapping_add(1 << 29) >> 30
    }

    /// `C(s) - yb = mul_shr(dy, s, 30)` for a position `s` in `[0, 2^30 + 2]`
    /// (below `2^33` in magnitude; see [`Curve`]).
    fn rise(&self, s: i64) -> i64 {
        self.dy.wrapping_mul(s).wrapping_add(1 << 29) >> 30
    }

    /// `(s, state)`: the position `s = (m - xb) / (xw - xb)` of coverage `m`
    /// (raw [`Cover`]) on the linear part, 30 fraction bits, and whether the
    /// curve saturates (`-1` black, `1` white, `0` linear).
    fn locate(&self, m: i64) -> (i64, i8) {
        if m <= self.xb {
            (0, -1)
        } else if m >= self.xw {
            (ONE_Q30, 1)
        } else {
            // xb < m < xw (both from i32 bits): 0 < m - xb < w, no wrap; the
            // i64 form of `mul_shr(m - xb, inv_w, 30)` (see [`Curve`]).
            (Self::pos_of(self.offset_q60(m.wrapping_sub(self.xb))), 0)
        }
    }

    /// `C(m)` in raw [`Level`] units for a raw [`Cover`] `m`.
    ///
    /// # Work bound
    /// Two compares, two multiplications.
    pub fn apply_raw(&self, m: i64) -> i64 {
        let (s, _) = self.locate(m);
        // |yb| < 2^31 and |rise| < 2^33: the sum cannot wrap (the same bits
        // as the saturating one).
        self.yb.wrapping_add(self.rise(s))
    }

    /// The secants `C(m + h_k) - C(m - h_k)`, `h_k = dm_k >> 1`, each `0`
    /// where `h_k = 0`, raw [`Level`]: bit for bit the differences of
    /// [`Curve::apply_raw`] at the two ends (`m +- h_k` saturating).
    ///
    /// With `m` on the linear part and `|h| < min(m - xb, xw - m)`, both
    /// ends lie on it: their offsets share the product `(m - xb) inv_w`
    /// (exact integer arithmetic: `(m +- h - xb) inv_w = (m - xb) inv_w +-
    /// h inv_w`, every term below `2^61`), and `yb` cancels (`|C - yb| <
    /// 2^33`: no sum saturates). With `m` on a saturated side and `|h|` at
    /// most its distance from the kink, both ends lie on that side: `0`.
    /// Any other secant takes the two [`Curve::apply_raw`].
    ///
    /// # Work bound
    /// One multiplication, then per `k` (at most `N_POSE`) two compares and
    /// three multiplications, or two [`Curve::apply_raw`].
    #[inline(always)]
    pub fn secants(&self, m: i64, dm: &[i64; N_POSE]) -> [i64; N_POSE] {
        let mut out = [0i64; N_POSE];
        // `room`: how far m lies from the nearest kink, on its own side.
        let (linear, room) = if m <= self.xb {
            (false, self.xb.saturating_sub(m))
        } else if m >= self.xw {
            (false, m.saturating_sub(self.xw))
        } else {
            // xb < m < xw (i32 bits): no difference below can wrap.
            (true, m.wrapping_sub(self.xb).min(self.xw.wrapping_sub(m)))
        };
        let room = room.unsigned_abs();
        // The centre's offset (used only where m lies on the linear part:
        // then 0 < m - xb < w).
        let pm = self.offset_q60(m.wrapping_sub(self.xb));
        for (cell, d) in out.iter_mut().zip(dm) {
            let h = *d >> 1;
            if h == 0 {
                continue;
            }
            let ah = h.unsigned_abs();
            *cell = if linear && ah < room {
                // xb < m - |h| and m + |h| < xw: |h| < w / 2 (no wrap
                // below), and both offsets lie in (0, w).
                let ph = self.offset_q60(h);
                let t_hi = self.rise(Self::pos_of(pm.wrapping_add(ph)));
                let t_lo = self.rise(Self::pos_of(pm.wrapping_sub(ph)));
                t_hi.wrapping_sub(t_lo)
            } else if !linear && ah <= room {
                // Both ends on m's saturated side: C(m + h) = C(m - h).
                0
            } else {
                self.apply_raw(m.saturating_add(h))
                    .saturating_sub(self.apply_raw(m.saturating_sub(h)))
            };
        }
        out
    }

    /// `C'(m)`: grey levels per unit of coverage (raw [`Level`], 22 fraction
    /// bits), zero where the curve saturates (`m <= xb` or `m >= xw`).
    ///
    /// # Work bound
    /// Constant: two compares and a multiplication.
    pub fn slope_at(&self, m: i64) -> i64 {
        match self.locate(m).1 {
            0 => self.dyw,
            _ => 0,
        }
    }

    /// `C(m)`.
    ///
    /// # Work bound
    /// Constant: as [`Curve::apply_raw`].
    pub fn apply(&self, m: Cover) -> Level {
        Level::from_bits(
            self.apply_raw(i64::from(m.to_bits()))
                .clamp(i64::from(i32::MIN), i64::from(i32::MAX)) as i32,
        )
    }

    /// `Some((C(m), k))` where the curve saturates at `m`, `k` the index
    /// (0 to 3 in `(xb, yb, xw, yw)`) of the one parameter `C` then depends
    /// on (`yb` below `xb`, `yw` above `xw`), with derivative one grey level
    /// (as [`Curve::value_and_gradient`] gives it); `None` on the linear part.
    ///
    /// # Work bound
    /// Two compares.
    pub fn saturated(&self, m: i64) -> Option<(i64, usize)> {
        if m <= self.xb {
            Some((self.yb, 1))
        } else if m >= self.xw {
            Some((self.yb.saturating_add(self.dy), 3))
        } else {
            None
        }
    }

    /// `C(m)` and its derivatives with respect to `(xb, yb, xw, yw)`, each
    /// times that parameter's unit (`2^-8` of coverage for `xb`, `xw`; one
    /// grey level for `yb`, `yw`), all in raw [`Level`] units.
    ///
    /// # Work bound
    /// At most six multiplications.
    pub fn value_and_gradient(&self, m: i64) -> (i64, [i64; 4]) {
        let (s, state) = self.locate(m);
        // As in `apply_raw`: cannot wrap.
        let value = self.yb.wrapping_add(self.rise(s));
        let level = 1i64 << 22;
        let g = match state {
            -1 => [0, level, 0, 0],
            1 => [0, 0, 0, level],
            _ => {
                // dC/dxb = dy (s - 1) / w, dC/dxw = -dy s / w; times 2^-8.
                let dyw = self.dyw;
                [
                    mul_shr(dyw, s.saturating_sub(ONE_Q30), 30 + COVER_TO_LEVEL),
                    ONE_Q30.saturating_sub(s) >> COVER_TO_LEVEL,
                    mul_shr(dyw, s, 30 + COVER_TO_LEVEL).saturating_neg(),
                    s >> COVER_TO_LEVEL,
                ]
            }
        };
        (value, g)
    }
}

// ---------------------------------------------------------------------------
// Geometry on marker-local coordinates.
// ---------------------------------------------------------------------------

/// A point in marker-local coordinates, raw [`Local`] (30 fraction bits).
type P2 = (i64, i64);

/// `a x b` in raw [`LocalArea`](crate::format::LocalArea) units. `|a|, |b| < 2` so each product and
/// the difference stay below 4 (Cauchy–Schwarz): no overflow.
fn cross(a: P2, b: P2) -> i64 {
    a.0.saturating_mul(b.1)
        .saturating_sub(a.1.saturating_mul(b.0))
}

/// `a . b` in raw [`LocalArea`](crate::format::LocalArea) units.
fn dot(a: P2, b: P2) -> i64 {
    a.0.saturating_mul(b.0)
        .saturating_add(a.1.saturating_mul(b.1))
}

fn norm2(a: P2) -> i64 {
    dot(a, a)
}

/// A small convex polygon with inline storage.
#[derive(Debug, Clone, Copy)]
struct Poly {
    v: [P2; MAX_VERTS],
    n: usize,
}

/// Which half-plane a clip keeps.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Half {
    UPos,
    VPos,
    UNeg,
    VNeg,
}

impl Poly {
    fn quad(c: [P2; 4]) -> Self {
        let mut v = [(0, 0); MAX_VERTS];
        for (d, s) in v.iter_mut().zip(c) {
            *d = s;
        }
        Poly { v, n: 4 }
    }

    fn vert(&self, k: usize) -> P2 {
        self.v.get(k).copied().unwrap_or((0, 0))
    }

    /// The vertex after `k` (cyclic).
    fn next(&self, k: usize) -> P2 {
        let k1 = k.saturating_add(1);
        self.vert(if k1 < self.n { k1 } else { 0 })
    }

    fn push(&mut self, p: P2) {
        if let Some(slot) = self.v.get_mut(self.n) {
            *slot = p;
            self.n = self.n.saturating_add(1);
        }
    }

    /// Twice the signed area (shoelace), raw [`LocalArea`](crate::format::LocalArea).
    fn area2(&self) -> i64 {
        let mut a: i64 = 0;
        for k in 0..MAX_VERTS {
            if k < self.n {
                a = a.saturating_add(cross(self.vert(k), self.next(k)));
            }
        }
        a
    }

    /// Largest squared vertex distance from the origin.
    fn max_norm2(&self) -> i64 {
        let mut m: i64 = 0;
        for k in 0..MAX_VERTS {
            if k < self.n {
                m = m.max(norm2(self.vert(k)));
            }
        }
        m
    }

    /// Clip by a half-plane through the origin (Sutherland–Hodgman, one edge).
    /// The crossing point lies exactly on the axis.
    fn clip(&self, half: Half) -> Poly {
        let mut out = Poly {
            v: [(0, 0); MAX_VERTS],
            n: 0,
        };
        for k in 0..MAX_VERTS {
            if k >= self.n {
                continue;
            }
            let (a, b) = (self.vert(k), self.next(k));
            let (da, db) = (half_dist(a, half), half_dist(b, half));
            if da >= 0 {
                out.push(a);
            }
            if (da >= 0) != (db >= 0) {
                out.push(axis_crossing(a, b, half).0);
            }
        }
        out
    }

    /// Twice the signed area of the intersection with the disk `|q|^2 < r2`
    /// (`r2` with 30 fraction bits), raw [`LocalArea`](crate::format::LocalArea).
    ///
    /// # Work bound
    /// At most [`MAX_VERTS`] edge cuts ([`edge_cut`]) and one circular sector
    /// per crossing pair (see [`DiskWalk`]).
    fn disk_area2(&self, r2: i64) -> i64 {
        if self.n < 3 {
            return 0;
        }
        if self.max_norm2() <= r2 << 30 {
            // Convex and every vertex inside: wholly inside.
            return self.area2();
        }
        let mut walk = DiskWalk::new(r2);
        for k in 0..MAX_VERTS {
            if k < self.n {
                walk.edge(&edge_cut(self.vert(k), self.next(k), r2));
            }
        }
        walk.area2()
    }
}

/// Twice the circular sector `r2 * angle(p, q)`, raw [`LocalArea`](crate::format::LocalArea).
fn sector2(p: P2, q: P2, r2: i64) -> i64 {
    if p == q {
        return 0;
    }
    mul_shr(r2, atan2(cross(p, q), dot(p, q)), 30)
}

/// How one polygon edge `a -> b` meets the disk `|q|^2 < r2`.
#[derive(Debug, Clone, Copy)]
struct EdgeCut {
    /// The endpoints lie inside the disk.
    a_in: bool,
    b_in: bool,
    /// The inside piece `[s1, s2]` of the segment (30 fraction bits; `s1 ==
    /// s2` when none of it is inside) and its end points.
    s1: i64,
    s2: i64,
    p1: P2,
    p2: P2,
}

impl EdgeCut {
    /// The boundary enters the disk on this edge (at `p1`).
    fn enters(&self) -> bool {
        !self.a_in && (self.b_in || self.s1 < self.s2)
    }
    /// The boundary leaves the disk on this edge (at `p2`).
    fn leaves(&self) -> bool {
        !self.b_in && (self.a_in || self.s1 < self.s2)
    }
}

/// The inside piece of segment `a -> b` in the disk `|q|^2 < r2`.
///
/// The line `a + t (b - a)` meets the circle at
/// `t = (-(a.d) -+ sqrt(disc)) / |d|^2`, `disc = |d|^2 r^2 - (a x d)^2`
/// (Lagrange's identity, free of cancellation). With `s1 <= s2` those roots
/// clamped to `[0, 1]`, `[s1, s2]` lies inside. A crossing point rounded
/// along the segment changes the area only to second order (the triangle
/// and the sector it trades have equal derivatives there).
///
/// # Work bound
/// At most one square root (32 steps) and two `i128` divisions.
fn edge_cut(a: P2, b: P2, r2: i64) -> EdgeCut {
    let r2_q60 = r2 << 30;
    let (a_in, b_in) = (norm2(a) <= r2_q60, norm2(b) <= r2_q60);
    let mut cut = EdgeCut {
        a_in,
        b_in,
        s1: 0,
        s2: 0,
        p1: a,
        p2: a,
    };
    if a_in && b_in {
        // The disk is convex: the whole segment lies inside.
        cut.s2 = ONE_Q30;
        cut.p2 = b;
        return cut;
    }
    let d = (b.0.saturating_sub(a.0), b.1.saturating_sub(a.1));
    let qa = norm2(d);
    if qa == 0 {
        return cut;
    }
    let hb = dot(a, d);
    let cr = cross(a, d);
    // disc with 60 fraction bits: qa r2 (90) >> 30, cr^2 (120) >> 60.
    let disc = shr_round(i128::from(qa).saturating_mul(i128::from(r2)), 30)
        .saturating_sub(shr_round(i128::from(cr).saturating_mul(i128::from(cr)), 60));
    if disc <= 0 {
        // The line misses the disk: the whole segment lies outside.
        return cut;
    }
    let sq = i128::from(isqrt_u64(u64::try_from(disc).unwrap_or(u64::MAX))) << 30;
    let nhb = i128::from(hb).saturating_neg();
    let root = |num: i128| {
        sat64(
            div_round(num.saturating_mul(1i128 << 30), i128::from(qa))
                .clamp(0, i128::from(ONE_Q30)),
        )
    };
    // An endpoint inside the disk is its own crossing (its root lies beyond it).
    let s1 = if a_in {
        0
    } else {
        root(nhb.saturating_sub(sq))
    };
    let s2 = if b_in {
        ONE_Q30
    } else {
        root(nhb.saturating_add(sq))
    };
    let at = |s: i64| -> P2 {
        (
            a.0.saturating_add(mul_shr(d.0, s, 30)),
            a.1.saturating_add(mul_shr(d.1, s, 30)),
        )
    };
    cut.s1 = s1;
    cut.s2 = s2.max(s1);
    cut.p1 = at(s1);
    cut.p2 = at(cut.s2);
    cut
}

/// Twice the area of (convex polygon ∩ disk), accumulated edge by edge in
/// boundary order: the triangle `(0, p1, p2)` of every inside piece, and for
/// every stretch of the boundary outside the disk, from the point where it
/// leaves to the point where it re-enters, the circular sector between the
/// two (the sectors of the triangle fan over the outside pieces, summed:
/// their angles add up to the angle between the stretch's ends, which is
/// below pi for a pixel-sized polygon). A polygon that misses the disk has
/// no crossing and no area. One sector per crossing pair instead of one per
/// outside piece: a pixel crossed by one circle takes one `atan2`.
struct DiskWalk {
    r2: i64,
    area: i64,
    /// Where the boundary last left the disk, not yet re-entered.
    open: Option<P2>,
    /// Where it first entered before any exit was seen (closes the cycle).
    first_entry: Option<P2>,
}

impl DiskWalk {
    fn new(r2: i64) -> Self {
        DiskWalk {
            r2,
            area: 0,
            open: None,
            first_entry: None,
        }
    }

    fn edge(&mut self, c: &EdgeCut) {
        if c.enters() {
            match self.open.take() {
                Some(exit) => self.area = self.area.saturating_add(sector2(exit, c.p1, self.r2)),
                None => {
                    if self.first_entry.is_none() {
                        self.first_entry = Some(c.p1);
                    }
                }
            }
        }
        self.area = self.area.saturating_add(cross(c.p1, c.p2));
        if c.leaves() {
            self.open = Some(c.p2);
        }
    }

    fn area2(&self) -> i64 {
        match (self.open, self.first_entry) {
            (Some(exit), Some(entry)) => self.area.saturating_add(sector2(exit, entry, self.r2)),
            _ => self.area,
        }
    }
}

// ---------------------------------------------------------------------------
// Pose derivatives: polygons whose vertices carry their velocities.
// ---------------------------------------------------------------------------

/// Pose parameters the model differentiates: `x, y, theta, sx, sy`.
pub const N_POSE: usize = 5;

/// log2 of the unit of each pose parameter in which [`MarkerFrame::white_grad_raw`]
/// gives its derivatives, in raw LSB of the parameter's format: `2^7` LSB of
/// [`Coord`] / [`Length`] (`2^-9` px) for `x, y, sx, sy`, `2^17` LSB of
/// [`FineAngle`] (`pi 2^-15` rad) for `theta`.
pub const POSE_UNIT_SHIFT: [u32; N_POSE] = [7, 7, 17, 7, 7];

/// The velocity of a local point per unit of each pose parameter, raw Q.40
/// local units: `|v| <= 2^-9 / S_MIN * 2` (below `2^31` raw) for positions
/// and scales; for `theta`, `|q| pi 2^-15 s_max / s_min < 2 pi 2^-15 2^9`
/// (below `2^37` raw) over the whole [`S_MIN`]..[`S_MAX`] range.
type Vel = [P2; N_POSE];

/// A [`Poly`] whose vertices carry their velocities, and whose edges know
/// whether they are pieces of the pixel square's edges (they move with the
/// pose) or of a clip axis (they do not).
#[derive(Debug, Clone, Copy)]
struct PolyV {
    p: Poly,
    vel: [Vel; MAX_VERTS],
    moving: [bool; MAX_VERTS],
}

/// The point where segment `a -> b` crosses the line of `half`, exactly on it,
/// and the signed distances of `a` and `b` to the line (`da >= 0 > db` or the
/// reverse). Shared by [`Poly::clip`] and [`PolyV::clip`].
fn axis_crossing(a: P2, b: P2, half: Half) -> (P2, i64, i64) {
    let split = |p: P2| -> (i64, i64) {
        match half {
            Half::UPos => (p.0, p.1),
            Half::UNeg => (p.0.saturating_neg(), p.1),
            Half::VPos => (p.1, p.0),
            Half::VNeg => (p.1.saturating_neg(), p.0),
        }
    };
    let ((da, ta), (db, tb)) = (split(a), split(b));
    // t = da / (da - db) in (0, 1]; da - db != 0 where the signs differ.
    let along = ta.saturating_add(sat64(div_round(
        i128::from(tb.saturating_sub(ta)).saturating_mul(i128::from(da)),
        i128::from(da.saturating_sub(db)),
    )));
    let p = match half {
        Half::UPos | Half::UNeg => (0, along),
        Half::VPos | Half::VNeg => (along, 0),
    };
    (p, da, db)
}

/// The signed distance of `p` to the line of `half` (inside when `>= 0`).
fn half_dist(p: P2, half: Half) -> i64 {
    match half {
        Half::UPos => p.0,
        Half::UNeg => p.0.saturating_neg(),
        Half::VPos => p.1,
        Half::VNeg => p.1.saturating_neg(),
    }
}

impl PolyV {
    fn quad(c: [P2; 4], vel: [Vel; 4]) -> Self {
        let mut v = [[(0, 0); N_POSE]; MAX_VERTS];
        for (d, s) in v.iter_mut().zip(vel) {
            *d = s;
        }
        let mut moving = [false; MAX_VERTS];
        for m in moving.iter_mut().take(4) {
            *m = true;
        }
        PolyV {
            p: Poly::quad(c),
            vel: v,
            moving,
        }
    }

    fn vel_at(&self, k: usize) -> Vel {
        self.vel.get(k).copied().unwrap_or([(0, 0); N_POSE])
    }

    fn next_vel(&self, k: usize) -> Vel {
        let k1 = k.saturating_add(1);
        self.vel_at(if k1 < self.p.n { k1 } else { 0 })
    }

    fn push(&mut self, p: P2, v: Vel, moving: bool) {
        let n = self.p.n;
        if let (Some(vs), Some(ms)) = (self.vel.get_mut(n), self.moving.get_mut(n)) {
            *vs = v;
            *ms = moving;
            self.p.push(p);
        }
    }

    /// Clip as [`Poly::clip`] (the same vertices, bit for bit), carrying the
    /// velocities (interpolated along the edge at a crossing) and the moving
    /// flags (a crossing that leaves the half-plane starts an axis edge).
    fn clip(&self, half: Half) -> PolyV {
        let mut out = PolyV {
            p: Poly {
                v: [(0, 0); MAX_VERTS],
                n: 0,
            },
            vel: [[(0, 0); N_POSE]; MAX_VERTS],
            moving: [false; MAX_VERTS],
        };
        for k in 0..MAX_VERTS {
            if k >= self.p.n {
                continue;
            }
            let (a, b) = (self.p.vert(k), self.p.next(k));
            let (da, db) = (half_dist(a, half), half_dist(b, half));
            let mov = self.moving.get(k).copied().unwrap_or(false);
            if da >= 0 {
                out.push(a, self.vel_at(k), mov);
            }
            if (da >= 0) != (db >= 0) {
                let (p, da, db) = axis_crossing(a, b, half);
                let tau = sat64(div_round(
                    i128::from(da) << 30,
                    i128::from(da.saturating_sub(db)),
                ));
                let (va, vb) = (self.vel_at(k), self.next_vel(k));
                let mut v = va;
                for ((w, x), y) in v.iter_mut().zip(va).zip(vb) {
                    *w = (
                        x.0.saturating_add(mul_shr(y.0.saturating_sub(x.0), tau, 30)),
                        x.1.saturating_add(mul_shr(y.1.saturating_sub(x.1), tau, 30)),
                    );
                }
                out.push(p, v, da < 0 && mov);
            }
        }
        out
    }

    /// Twice the area of the intersection with the disk `|q|^2 < r2` (as
    /// [`Poly::disk_area2`], bit for bit; `r2 = None` for the whole polygon)
    /// and its derivatives per pose unit, Q.70: the moving boundary inside the
    /// disk swept along its velocity, `2 sum over edges of the integral of
    /// v . n ds` over the inside piece `[s1, s2]` (`v` linear along an edge,
    /// `n |d| = (d.y, -d.x)` outward for the counter-clockwise polygon).
    fn disk_area2_grad(&self, r2: Option<i64>) -> (i64, [i128; N_POSE]) {
        let mut g = [0i128; N_POSE];
        if self.p.n < 3 {
            return (0, g);
        }
        let inside = r2.is_none_or(|r2| self.p.max_norm2() <= r2 << 30);
        let mut walk = DiskWalk::new(r2.unwrap_or(0));
        for k in 0..MAX_VERTS {
            if k >= self.p.n {
                continue;
            }
            let (a, b) = (self.p.vert(k), self.p.next(k));
            let (s1, s2) = match r2 {
                Some(r2) if !inside => {
                    let c = edge_cut(a, b, r2);
                    walk.edge(&c);
                    (c.s1, c.s2)
                }
                _ => (0, ONE_Q30),
            };
            if !self.moving.get(k).copied().unwrap_or(false) || s2 <= s1 {
                continue;
            }
            let d = (b.0.saturating_sub(a.0), b.1.saturating_sub(a.1));
            // Ranges (no operation below can wrap): an edge of a pixel-sized
            // polygon is shorter than twice the reach, |d| < 2^30 raw; a
            // velocity component is below 2^37 raw (see `Vel`), so a
            // velocity difference is below 2^38; `0 <= s1 <= s2 <= 2^30`.
            // Hence |v . n| < 2 * 2^38 * 2^30 = 2^69, each flux term below
            // 2^69 * 2^31 = 2^100, and the sum over at most 3 polygons of
            // `MAX_VERTS` edges below 2^105: every i128 operation is exact.
            let nrm = (i128::from(d.1), i128::from(d.0).saturating_neg());
            let ds = i128::from(s2.saturating_sub(s1));
            let ds2 = i128::from(s2.saturating_mul(s2).saturating_sub(s1.saturating_mul(s1)) >> 30);
            let (va, vb) = (self.vel_at(k), self.next_vel(k));
            for ((gj, x), y) in g.iter_mut().zip(va).zip(vb) {
                let dot_n = |v: (i64, i64)| {
                    i128::from(v.0)
                        .wrapping_mul(nrm.0)
                        .wrapping_add(i128::from(v.1).wrapping_mul(nrm.1))
                };
                let (an, dn) = (
                    dot_n(x),
                    dot_n((y.0.wrapping_sub(x.0), y.1.wrapping_sub(x.1))),
                );
                *gj = gj
                    .wrapping_add(an.wrapping_mul(ds).wrapping_mul(2) >> 30)
                    .wrapping_add(dn.wrapping_mul(ds2) >> 30);
            }
        }
        let area = if inside { self.p.area2() } else { walk.area2() };
        (area, g)
    }
}

// ---------------------------------------------------------------------------
// The single-edge path: a pixel that one straight axis or one circle crosses.
// ---------------------------------------------------------------------------

/// Smallest `min(sx, sy)^2 / max(sx, sy)` (pixels: the outer ring's
/// tightest radius of curvature in the image) for which the single-edge
/// path is used, `8` (the ring of a round marker of 16 px; its sector
/// circle curves with a radius of 5.6 px). Below it, a pixel is too large
/// against the curvature for the first-order curvature term (and, for a
/// round marker, the bands of the two circles would come close): such
/// poses take the exact path everywhere.
const EDGE_CURVE_MIN_PX: i128 = 8;

/// A circle of the marker as the single-edge path needs it, raw Q30:
/// `R^2`, `1 / R^2` and `1 / (2 R^2)` (the curvature `1 / (2 R)` over `r`
/// at `r = R`).
struct Circle {
    r2: i64,
    inv_r2: i64,
    half_inv_r2: i64,
}

/// The sector circle, `R = 0.7`.
const SECTOR_CIRCLE: Circle = Circle {
    r2: R2_SECTOR_Q30,
    inv_r2: 2_191_309_845,
    half_inv_r2: 1_095_654_922,
};

/// The ring circle, `R = 1`.
const RING_CIRCLE: Circle = Circle {
    r2: ONE_Q30,
    inv_r2: ONE_Q30,
    half_inv_r2: 1 << 29,
};

/// `sqrt(1 + e) - 1 = e (1/2 - e (1/8 - e (1/16 - ...)))`: the Taylor
/// coefficients of `e^1 .. e^8`, raw Q30 (rounded). On the single-edge
/// path `|e| < 0.27` (`r` within the reach of `R`, reach below `0.0884`
/// for `min(sx, sy) >= 8`), where the first left-out term is below
/// `1e-7` of `R`.
const SQRT_SERIES: [i64; 8] = [
    536_870_912,
    -134_217_728,
    67_108_864,
    -41_943_040,
    29_360_128,
    -22_020_096,
    17_301_504,
    -14_057_472,
];

/// `1 / sqrt(1 + e) - 1`: the Taylor coefficients of `e^1 .. e^7`, raw Q30;
/// the first left-out term is below `3e-5` of the curvature term (itself
/// below `0.05` of a pixel).
const INV_SQRT_SERIES: [i64; 7] = [
    -536_870_912,
    402_653_184,
    -335_544_320,
    293_601_280,
    -264_241_152,
    242_221_056,
    -224_919_552,
];

/// `(a b) >> 30`, rounded; callers keep `|a|, |b| < 2^31` (so `|a b| <
/// 2^62`: the wrapping operations cannot wrap).
fn m30(a: i64, b: i64) -> i64 {
    a.wrapping_mul(b).wrapping_add(1 << 29) >> 30
}

/// `sum_k c_k e^(k+1)` by Horner's rule in Q30 (`|e| < 1`, `|c_k| < 1`).
fn horner(e: i64, c: &[i64]) -> i64 {
    let mut acc: i64 = 0;
    for ck in c.iter().rev() {
        acc = m30(acc.saturating_add(*ck), e);
    }
    acc
}

/// The share of a pixel on one side of an edge, with what its pose
/// derivatives need.
#[derive(Debug, Clone, Copy)]
struct EdgeShare {
    /// Share of the pixel on the inner side (`sigma < delta`), raw [`Cover`].
    cover: i64,
    /// `d cover / d delta`: the chord's density, raw Q30 per raw-Q30 unit of
    /// `sigma` (below `2^41`).
    density: i64,
    /// The chord's midpoint as pixel offsets `(alpha, beta)` from the pixel
    /// centre, raw Q30 in `[-1/2, 1/2]`.
    mid: P2,
}

/// `n / d` truncated toward zero (0 when `d == 0`); every use has `d > 0`
/// and a quotient proven below `2^42`.
fn quot(n: i64, d: i64) -> i64 {
    n.checked_div(d).unwrap_or(0)
}

/// The share of the unit square `(alpha, beta) in [-1/2, 1/2]^2` where
/// `sigma = alpha a + beta b < delta - kappa tau^2`, `tau = alpha a' + beta
/// b'`: a straight edge (`kappa = 0`, exact) or a circle of curvature
/// `2 kappa` in the tangent frame `(sigma, tau)` of the pixel centre
/// (first order in `kappa`: the tangent half-plane's share minus `kappa`
/// times the chord's second moment `int tau^2`).
///
/// All inputs raw Q30 with `|a|, |b|, |a'|, |b'|, |delta| < 2^30`; `kappa`
/// in `[0, 2^31)`. Ranges (no operation below can wrap): after the
/// reflections `|alpha|, |beta| <= 1/2` on the chord, so `|tau| < 2^30`;
/// every product of two such values is below `2^60`; `u`, `beta`, `y` are
/// at most `2^30` and the density below `2^41` (the bend takes `i128`).
///
/// The half-plane share of the unit square, for `A = max(|a|, |b|) >= B =
/// min(|a|, |b|)`, `u = |delta| / A`, `beta = B / A`, is `1/2 + u` while
/// the line crosses the two long sides (`u <= (1 - beta) / 2`), then `1/2 +
/// u - x^2 / (2 beta)` with `x = u - (1 - beta) / 2` while it cuts a corner
/// (`x < beta`), and 1 beyond; the share below `-delta` is its complement.
///
/// # Work bound
/// At most two `i64` divisions (one unless the line cuts a corner) and 25
/// multiplications, no loop.
#[inline(always)]
fn edge_share(ab: P2, ab_t: P2, delta: i64, kappa: i64) -> EdgeShare {
    let (mut a, mut b) = ab;
    let (mut at, mut bt) = ab_t;
    // Reflect each axis so that a, b >= 0 (flipping alpha flips a and a'),
    // then swap so that a >= b; `fa`, `fb`, `swap` undo it for the midpoint.
    let fa = a < 0;
    if fa {
        a = a.wrapping_neg();
        at = at.wrapping_neg();
    }
    let fb = b < 0;
    if fb {
        b = b.wrapping_neg();
        bt = bt.wrapping_neg();
    }
    let swap = b > a;
    if swap {
        core::mem::swap(&mut a, &mut b);
        core::mem::swap(&mut at, &mut bt);
    }
    // The tangent line shifted by the circle's mean offset over the square,
    // kappa <tau^2> with <tau^2> = (a'^2 + b'^2) / 12: the chord's second
    // moment then enters only as its excess over that mean.
    let mean_sq_sq = ((at.wrapping_mul(at) >> 30).wrapping_add(bt.wrapping_mul(bt) >> 30)) / 12;
    let shift = mul_shr(kappa, mean_sq_sq, 30);
    let delta = delta.wrapping_sub(shift);
    let neg = delta < 0;
    let s = delta.wrapping_abs();
    // One division for three quotients: 1 / a with 60 fraction bits (a >
    // 2^18 for every pose of the path: |e| >= 1 / S_MAX, |q| > 0.6; so
    // below 2^42).
    let inv_a = if a > 0 { quot(1 << 60, a) } else { 0 };
    let half = ONE_Q30 >> 1;
    // Beyond the far corner (or a degenerate square): the whole square.
    let (share, dbeta, p1, p2) = if a <= 0 || s.wrapping_mul(2) >= a.wrapping_add(b) {
        (ONE_Q30, 0, (0, 0), (0, 0))
    } else {
        // u = s / a < (1 + beta) / 2 <= 1 and beta = b / a <= 1, by
        // widening products with 1 / a, truncated.
        let over_a = |x: i64| sat64((i128::from(x).wrapping_mul(i128::from(inv_a))) >> 60);
        let u = over_a(s << 30);
        let bh = over_a(b << 30).min(ONE_Q30);
        let x = u.wrapping_sub((ONE_Q30.wrapping_sub(bh)) >> 1);
        if x <= 0 || bh <= 0 {
            // The line crosses both long sides: the chord spans beta in [-1/2, 1/2].
            (
                half.wrapping_add(u),
                ONE_Q30,
                (u.wrapping_add(bh >> 1), half.wrapping_neg()),
                (u.wrapping_sub(bh >> 1), half),
            )
        } else {
            // It cuts the corner (1/2, 1/2): 0 < x < beta, y = x / beta in (0, 1).
            let y = quot(x << 30, bh).min(ONE_Q30);
            (
                half.wrapping_add(u).wrapping_sub(x.wrapping_mul(y) >> 31),
                ONE_Q30.wrapping_sub(y),
                (half, y.wrapping_sub(half)),
                (u.wrapping_sub(bh >> 1), half),
            )
        }
    };
    // The chord's density in sigma: dbeta / a (a > 0 where dbeta > 0).
    let density = if dbeta > 0 {
        sat64((i128::from(dbeta).wrapping_mul(i128::from(inv_a))) >> 30)
    } else {
        0
    };
    // Its second moment: density times the mean of tau^2 over the chord
    // (tau linear along it): (t1^2 + t1 t2 + t2^2) / 3.
    let bend = if kappa == 0 {
        // A straight edge: no curvature term.
        0
    } else {
        let tau = |p: P2| (p.0.wrapping_mul(at).wrapping_add(p.1.wrapping_mul(bt))) >> 30;
        let (t1, t2) = (tau(p1), tau(p2));
        let mean_sq = ((t1.wrapping_mul(t1) >> 30)
            .wrapping_add(t1.wrapping_mul(t2) >> 30)
            .wrapping_add(t2.wrapping_mul(t2) >> 30))
            / 3;
        sat64(
            (i128::from(kappa).wrapping_mul(i128::from(density)) >> 30)
                .wrapping_mul(i128::from(mean_sq.wrapping_sub(mean_sq_sq)))
                >> 30,
        )
    };
    // Back to the caller's sign of delta: the share below -s is 1 - share.
    let inner = if neg {
        ONE_Q30.wrapping_sub(share)
    } else {
        share
    };
    let cover = inner.wrapping_sub(bend).clamp(0, ONE_Q30);
    // The chord's midpoint in the caller's (alpha, beta), reflections undone.
    let mut m = (p1.0.wrapping_add(p2.0) >> 1, p1.1.wrapping_add(p2.1) >> 1);
    if neg {
        m = (m.0.wrapping_neg(), m.1.wrapping_neg());
    }
    if swap {
        m = (m.1, m.0);
    }
    if fa {
        m.0 = m.0.wrapping_neg();
    }
    if fb {
        m.1 = m.1.wrapping_neg();
    }
    EdgeShare {
        cover,
        density,
        mid: m,
    }
}

/// The single edge that crosses a pixel, when only one does.
#[derive(Debug, Clone, Copy)]
struct SingleEdge {
    /// The white share, raw [`Cover`].
    m: i64,
    /// `dm / d sigma` where `sigma = n . w` (see `n`), signed: positive when
    /// the white side is `sigma > delta`.
    slope: i64,
    /// The (unnormalised) edge normal in local units the share is measured
    /// along, raw [`Local`].
    n: P2,
    /// The pixel centre, local, raw [`Local`].
    q: P2,
    /// The chord's midpoint as pixel offsets `(alpha, beta)`, raw Q30.
    mid: P2,
}

impl MarkerFrame {
    /// The single-edge path: `Some` when exactly one edge can cross the pixel
    /// centred at local `q` (`|q|^2 = r2`) and it is an axis or a circle.
    ///
    /// - An axis (inside the sector disk, clear of the other axis): the
    ///   exact share of the pixel on one side of the line.
    /// - A circle (clear of the other circle and, for the sector circle, of
    ///   both axes): the tangent half-plane at the pixel centre's radial
    ///   line, exactly, minus the curvature term (first order in the pixel
    ///   size over the radius; errors in [`MarkerFrame`]'s docs).
    ///
    /// The pixel is a parallelogram in local coordinates, `q + alpha e1 +
    /// beta e2`, so shares are those of the unit square in `(alpha, beta)`.
    ///
    /// # Work bound
    /// For a circle two Taylor series (15 multiply-adds); one [`edge_share`].
    #[inline(always)]
    fn single_edge(&self, q: P2, r2: i64) -> Option<SingleEdge> {
        if !self.edge_ok {
            return None;
        }
        let h = self.reach;
        let clear_u = q.0.abs() >= h;
        let clear_v = q.1.abs() >= h;
        // |q| < 1.2 (a band of the circles, reach below 0.09) and |e| <=
        // 1/8 (min(sx, sy) >= 8 on this path): the products stay below
        // 2^58, the wrapping operations cannot wrap.
        let dotq = |e: P2| (q.0.wrapping_mul(e.0).wrapping_add(q.1.wrapping_mul(e.1))) >> 30;
        let perp = |e: P2| (q.0.wrapping_mul(e.1).wrapping_sub(q.1.wrapping_mul(e.0))) >> 30;
        if r2 <= self.t_sec_in {
            // Inside the sector disk: one axis, the other clear.
            let (n, delta, ab, white_inner) = if clear_v && !clear_u {
                // u = q.u + alpha e1.u + beta e2.u; inner side u < 0 is white where v < 0.
                (
                    (ONE_Q30, 0),
                    q.0.saturating_neg(),
                    (self.e1.0, self.e2.0),
                    q.1 < 0,
                )
            } else if clear_u && !clear_v {
                (
                    (0, ONE_Q30),
                    q.1.saturating_neg(),
                    (self.e1.1, self.e2.1),
                    q.0 < 0,
                )
            } else {
                return None;
            };
            let es = edge_share(ab, (0, 0), delta, 0);
            return Some(self.finish(es, n, q, white_inner));
        }
        let (circle, white_inner) = if r2 > self.t_ring_in && r2 < self.t_ring_out {
            // The ring circle: inside black (the ring), outside white.
            (&RING_CIRCLE, false)
        } else if r2 > self.t_sec_in && r2 < self.t_sec_out && clear_u && clear_v {
            if (q.0 > 0) != (q.1 > 0) {
                // A black sector meets the black ring: no edge at all.
                return Some(SingleEdge {
                    m: 0,
                    slope: 0,
                    n: (0, 0),
                    q,
                    mid: (0, 0),
                });
            }
            (&SECTOR_CIRCLE, true)
        } else {
            return None;
        };
        // The normal n = q (length r): sigma = q . w and tau = q x w are r
        // times their unit-frame values, so delta becomes r (R - r) = -R^2 g
        // (1 + g) with r = R (1 + g), and kappa becomes kappa / r.
        let eps = m30((r2 >> 30).saturating_sub(circle.r2), circle.inv_r2);
        let g = horner(eps, &SQRT_SERIES);
        let delta = m30(circle.r2, m30(g, ONE_Q30.saturating_add(g))).saturating_neg();
        let kappa_r = m30(
            circle.half_inv_r2,
            ONE_Q30.saturating_add(horner(eps, &INV_SQRT_SERIES)),
        );
        let ab = (dotq(self.e1), dotq(self.e2));
        let ab_t = (perp(self.e1), perp(self.e2));
        let es = edge_share(ab, ab_t, delta, kappa_r);
        Some(self.finish(es, q, q, white_inner))
    }

    /// A [`SingleEdge`] from an [`EdgeShare`] along normal `n` of the pixel
    /// centred at `q`; `white_inner` when the inner side is the white one.
    fn finish(&self, es: EdgeShare, n: P2, q: P2, white_inner: bool) -> SingleEdge {
        let (m, slope) = if white_inner {
            (es.cover, es.density.saturating_neg())
        } else {
            (ONE_Q30.saturating_sub(es.cover), es.density)
        };
        SingleEdge {
            m,
            slope,
            n,
            q,
            mid: es.mid,
        }
    }

    /// The pose derivatives of a [`SingleEdge`] share, as
    /// [`MarkerFrame::white_grad_raw`]: the chord swept by the velocity at
    /// its midpoint (exact for a straight edge, whose velocity is affine along
    /// it), `dm = slope (n . v)`.
    fn single_grad(&self, e: &SingleEdge) -> [i64; N_POSE] {
        let mut dm = [0i64; N_POSE];
        if e.slope == 0 {
            return dm;
        }
        // The chord's midpoint in local coordinates: q + alpha e1 + beta e2.
        let (al, be) = e.mid;
        let mid = (
            e.q.0
                .saturating_add(mul_shr(al, self.e1.0, 30))
                .saturating_add(mul_shr(be, self.e2.0, 30)),
            e.q.1
                .saturating_add(mul_shr(al, self.e1.1, 30))
                .saturating_add(mul_shr(be, self.e2.1, 30)),
        );
        let vel = self.velocity(mid);
        for (d, v) in dm.iter_mut().zip(vel) {
            // n (Q30, |n| < 2) . v (Q40, below 2^37): Q70 below 2^69;
            // times the slope (below 2^41): below 2^110. Each i64 x i64
            // product is exact in i128 (no overflow check needed); the last
            // one is too whenever |n . v| < 2^64 (|slope| <= 2^63), which
            // the bounds above give; the saturating form stays for the rest.
            let nv = i128::from(e.n.0)
                .wrapping_mul(i128::from(v.0))
                .saturating_add(i128::from(e.n.1).wrapping_mul(i128::from(v.1)));
            let slope = i128::from(e.slope);
            let p = if nv.unsigned_abs() < 1u128 << 64 {
                nv.wrapping_mul(slope)
            } else {
                nv.saturating_mul(slope)
            };
            *d = sat64(shr_round(p, 70));
        }
        dm
    }
}

// ---------------------------------------------------------------------------
// The marker frame: a pose prepared for pixel coverage.
// ---------------------------------------------------------------------------

/// How one pixel square meets a marker (as `host::reference::model::Coverage`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Coverage {
    /// Share of the pixel area inside the mask disk `rho < 1.3`.
    pub mask: Cover,
    /// Share of the pixel area that is inside the mask and white.
    pub white: Cover,
    /// The whole pixel square lies inside the mask (the fit uses only these).
    pub inside: bool,
}

/// The local centres of one row of pixels, stepped exactly
/// ([`MarkerFrame::row_centres`]).
#[derive(Debug, Clone, Copy)]
pub(crate) struct RowCentres {
    /// `A (p - c)` of the current pixel before its rounding, 48 fraction bits.
    u: i64,
    v: i64,
    /// Its change per column, `A e_x 2^16`.
    du: i64,
    dv: i64,
}

impl RowCentres {
    /// The current pixel's local centre, raw [`Local`], bit for bit
    /// [`MarkerFrame::centre`]'s; then one column on.
    ///
    /// # Work bound
    /// Constant: four additions.
    pub(crate) fn next_centre(&mut self) -> P2 {
        let half = 1i64 << (LOCAL_SHIFT - 1);
        // |u|, |v| < 2^62 (see `row_centres`): cannot wrap.
        let q = (
            self.u.wrapping_add(half) >> LOCAL_SHIFT,
            self.v.wrapping_add(half) >> LOCAL_SHIFT,
        );
        self.u = self.u.wrapping_add(self.du);
        self.v = self.v.wrapping_add(self.dv);
        q
    }
}

/// A fast path's decision on one pixel ([`MarkerFrame::fast_class`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Fast {
    /// So far out that the pixel is plain quiet zone, outside the mask.
    Far,
    /// Clear of every edge: white share exactly 0 or 1, zero derivatives;
    /// `inside` when its square lies wholly inside the mask.
    Clear { white: bool, inside: bool },
    /// An edge may cross it: the single-edge or exact path decides.
    Edge,
}

/// A pose prepared for mapping pixels to marker-local coordinates.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MarkerFrame {
    /// Centre, raw [`Coord`].
    cx: i64,
    cy: i64,
    /// Rows of `diag(1/sx, 1/sy) R(-theta)`, raw [`InvScale`](crate::format::InvScale) (Q32.32).
    a: [i64; 4],
    /// Bound on how far a pixel corner lies from the pixel centre, raw [`Local`].
    reach: i64,
    /// Squared thresholds of the fast paths, raw [`LocalArea`](crate::format::LocalArea):
    /// `(1 + h)^2`, `(1 - h)^2`, `(0.7 + h)^2`, `(0.7 - h)^2`, `(1.3 - h)^2`,
    /// `(1.3 + h)^2` (`h` the reach; a negative value disables a test).
    t_ring_out: i64,
    t_ring_in: i64,
    t_sec_out: i64,
    t_sec_in: i64,
    t_mask_in: i64,
    t_mask_out: i64,
    /// Velocity factors of the pose derivatives, raw Q.40: `-2^-9 A e_x`,
    /// `-2^-9 A e_y` (constant velocities of `x`, `y`), `pi 2^-15 sy / sx`
    /// and `pi 2^-15 sx / sy` (theta), `2^-9 / sx`, `2^-9 / sy` (scales).
    k_x: P2,
    k_y: P2,
    k_tu: i64,
    k_tv: i64,
    k_sx: i64,
    k_sy: i64,
    /// The pixel's edge vectors in local units, `A e_x` and `A e_y`, raw
    /// [`Local`] (each component at most `1 / S_MIN = 0.5`).
    e1: P2,
    e2: P2,
    /// The pose curves gently enough for the single-edge path
    /// ([`EDGE_CURVE_MIN_PX`]).
    edge_ok: bool,
}

/// `pi` with 30 fraction bits, rounded.
const PI_Q30: i128 = 3_373_259_426;

/// Fraction bits of [`Coord`].
const COORD_FRAC: u32 = 16;
/// Shift from `InvScale * Coord` (48 fraction bits) to [`Local`] (30).
const LOCAL_SHIFT: u32 = 32 + COORD_FRAC - 30;

/// `|q|^2` for `|q.0|, |q.1| < FAR` (below 1.91 2^30 < 2^31): each
/// coordinate fits i32 (the casts keep every bit), each square is one 32 x
/// 32 -> 64 multiplication, and the sum, below 7.3 2^60, cannot wrap.
fn norm2_near(q: P2) -> i64 {
    let (u, v) = (i64::from(q.0 as i32), i64::from(q.1 as i32));
    u.wrapping_mul(u).wrapping_add(v.wrapping_mul(v))
}

fn sq_q60(x: i64) -> i64 {
    if x < 0 {
        -1
    } else {
        x.saturating_mul(x)
    }
}

impl MarkerFrame {
    /// Prepare `pose`.
    ///
    /// # Errors
    /// [`Error::BadConfig`] when a semi-axis lies outside [`S_MIN`]..=[`S_MAX`].
    ///
    /// # Work bound
    /// One `sin_cos_fine`, six divisions.
    pub fn new(pose: &Pose) -> Result<Self, Error> {
        if pose.sx < S_MIN || pose.sy < S_MIN || pose.sx > S_MAX || pose.sy > S_MAX {
            return Err(Error::BadConfig);
        }
        let (sx, sy) = (i128::from(pose.sx.to_bits()), i128::from(pose.sy.to_bits()));
        let (s, c) = sin_cos_fine(pose.theta);
        let (s, c) = (i128::from(s.to_bits()), i128::from(c.to_bits()));
        // Trig (30 fraction bits) / Length (16) -> 32 fraction bits: << 18.
        let e = |t: i128, l: i128| sat64(div_round(t << 18, l));
        let a = [e(c, sx), e(s, sx), e(s.saturating_neg(), sy), e(c, sy)];
        // max(1/sx, 1/sy) with 30 fraction bits, rounded up.
        let inv = |l: i128| sat64(div_round(1i128 << 46, l)).saturating_add(1);
        let inv_max = inv(sx).max(inv(sy));
        let reach = sat64(
            i128::from(inv_max)
                .saturating_mul(i128::from(HALF_DIAG_Q30))
                .saturating_add((1i128 << 30).saturating_sub(1))
                >> 30,
        )
        .saturating_add(REACH_MARGIN);
        Ok(MarkerFrame {
            cx: i64::from(pose.x.to_bits()),
            cy: i64::from(pose.y.to_bits()),
            a,
            reach: 0,
            t_ring_out: 0,
            t_ring_in: 0,
            t_sec_out: 0,
            t_sec_in: 0,
            t_mask_in: 0,
            t_mask_out: 0,
            // A (32 fraction bits) 2^-9 with 40: A >> 1.
            k_x: (
                (a[0].saturating_add(1) >> 1).saturating_neg(),
                (a[2].saturating_add(1) >> 1).saturating_neg(),
            ),
            k_y: (
                (a[1].saturating_add(1) >> 1).saturating_neg(),
                (a[3].saturating_add(1) >> 1).saturating_neg(),
            ),
            // s_a / s_b pi 2^-15 with 40 fraction bits: s_a (pi 2^30) / (s_b 2^5).
            k_tu: sat64(div_round(sy.saturating_mul(PI_Q30), sx.saturating_mul(32))),
            k_tv: sat64(div_round(sx.saturating_mul(PI_Q30), sy.saturating_mul(32))),
            // 2^-9 / s px with 40 fraction bits: 2^47 / s raw.
            k_sx: sat64(div_round(1i128 << 47, sx)),
            k_sy: sat64(div_round(1i128 << 47, sy)),
            // A (32 fraction bits) e_x, e_y with 30: >> 2, rounded.
            e1: ((a[0].saturating_add(2)) >> 2, (a[2].saturating_add(2)) >> 2),
            e2: ((a[1].saturating_add(2)) >> 2, (a[3].saturating_add(2)) >> 2),
            // min^2 >= 8 max in raw Length (16 fraction bits): min^2 >= 8 max 2^16.
            edge_ok: sx.min(sy).saturating_mul(sx.min(sy))
                >= (EDGE_CURVE_MIN_PX << 16).saturating_mul(sx.max(sy)),
        }
        .with_reach(reach))
    }

    /// The velocity of local point `q` per unit of each pose parameter
    /// ([`POSE_UNIT_SHIFT`]), raw Q.40: `dq/dx = -A e_x`, `dq/dy = -A e_y`,
    /// `dq/dtheta = (q_v sy / sx, -q_u sx / sy)`, `dq/dsx = (-q_u / sx, 0)`,
    /// `dq/dsy = (0, -q_v / sy)`.
    fn velocity(&self, q: P2) -> Vel {
        let m = |a: i64, k: i64| mul_shr(a, k, 30);
        [
            self.k_x,
            self.k_y,
            (m(q.1, self.k_tu), m(q.0, self.k_tv).saturating_neg()),
            (m(q.0, self.k_sx).saturating_neg(), 0),
            (0, m(q.1, self.k_sy).saturating_neg()),
        ]
    }

    /// This frame with the fast-path thresholds of reach `reach` (raw [`Local`]).
    fn with_reach(self, reach: i64) -> Self {
        let plus = |r: i64| sq_q60(r.saturating_add(reach));
        let minus = |r: i64| sq_q60(r.saturating_sub(reach));
        MarkerFrame {
            reach,
            t_ring_out: plus(R_RING_Q30),
            t_ring_in: minus(R_RING_Q30),
            t_sec_out: plus(R_SECTOR_Q30),
            t_sec_in: minus(R_SECTOR_Q30),
            t_mask_in: minus(R_MASK_Q30),
            t_mask_out: plus(R_MASK_Q30),
            ..self
        }
    }

    /// The white share of pixel `(i, j)` (raw [`Cover`], quiet zone
    /// unbounded) when a fast path decides it, else `None`.
    ///
    /// # Work bound
    /// One affine map and at most six compares.
    pub fn white_fast_raw(&self, i: i32, j: i32) -> Option<i64> {
        let Some((q, r2)) = self.centre_r2(i, j) else {
            return Some(ONE_Q30);
        };
        self.white_fast(q, r2)
    }

    /// The reach bound: no corner of a pixel square lies farther than this
    /// from the square's centre, in marker-local units.
    ///
    /// # Work bound
    /// Constant.
    pub fn reach(&self) -> Local {
        Local::from_bits(self.reach.clamp(0, i64::from(i32::MAX)) as i32)
    }

    /// Local coordinates of the image point with raw [`Coord`] coordinates,
    /// raw [`Local`] (saturated far outside the marker).
    fn local_raw(&self, px: i64, py: i64) -> P2 {
        // Offsets clamped to 2^14 px (beyond S_MAX * 1.3 + S_MAX: still far
        // outside): |entry| <= 2^31, |offset| <= 2^30, two terms < 2^62.
        let lim = 1i64 << (14 + COORD_FRAC);
        // |px|, |cx| < 2^47 (i32 pixels in Coord): the differences cannot wrap.
        let dx = px.wrapping_sub(self.cx).clamp(lim.wrapping_neg(), lim);
        let dy = py.wrapping_sub(self.cy).clamp(lim.wrapping_neg(), lim);
        // |entry| <= 2^31 (1 / S_MIN with 32 fraction bits), |offset| <=
        // 2^30: the wrapping operations cannot wrap.
        let [a0, a1, a2, a3] = self.a;
        let u = a0.wrapping_mul(dx).wrapping_add(a1.wrapping_mul(dy));
        let v = a2.wrapping_mul(dx).wrapping_add(a3.wrapping_mul(dy));
        let half = 1i64 << (LOCAL_SHIFT - 1);
        (
            u.wrapping_add(half) >> LOCAL_SHIFT,
            v.wrapping_add(half) >> LOCAL_SHIFT,
        )
    }

    /// Marker-local coordinates of image point `(px, py)`.
    ///
    /// # Work bound
    /// Constant: one affine map (four multiplications).
    pub fn to_local(&self, px: Coord, py: Coord) -> (Local, Local) {
        let (u, v) = self.local_raw(i64::from(px.to_bits()), i64::from(py.to_bits()));
        let c = |t: i64| Local::from_bits(t.clamp(i64::from(i32::MIN), i64::from(i32::MAX)) as i32);
        (c(u), c(v))
    }

    fn centre(&self, i: i32, j: i32) -> P2 {
        self.local_raw(i64::from(i) << COORD_FRAC, i64::from(j) << COORD_FRAC)
    }

    /// The four corners of pixel `(i, j)` in local coordinates, in the order
    /// `(-,-), (+,-), (+,+), (-,+)` of image offsets (counter-clockwise with
    /// positive area, as `det A > 0`).
    fn corners(&self, i: i32, j: i32) -> [P2; 4] {
        let h = 1i64 << (COORD_FRAC - 1);
        let (x, y) = (i64::from(i) << COORD_FRAC, i64::from(j) << COORD_FRAC);
        let (x0, x1, y0, y1) = (
            x.saturating_sub(h),
            x.saturating_add(h),
            y.saturating_sub(h),
            y.saturating_add(h),
        );
        [
            self.local_raw(x0, y0),
            self.local_raw(x1, y0),
            self.local_raw(x1, y1),
            self.local_raw(x0, y1),
        ]
    }

    /// The fast-path white share (raw [`Cover`]) of a pixel whose centre maps
    /// to `q` with `|q|^2 = r2`, or `None` when an edge may cross it.
    fn white_fast(&self, q: P2, r2: i64) -> Option<i64> {
        if r2 >= self.t_ring_out {
            return Some(ONE_Q30);
        }
        if r2 <= self.t_ring_in && r2 >= self.t_sec_out {
            return Some(0);
        }
        if r2 <= self.t_sec_in && q.0.abs() >= self.reach && q.1.abs() >= self.reach {
            return Some(if (q.0 > 0) == (q.1 > 0) { ONE_Q30 } else { 0 });
        }
        None
    }

    /// `(centre, |centre|^2)`, or `None` when the centre lies so far out that
    /// the pixel is plain quiet zone (saves the squares).
    fn centre_r2(&self, i: i32, j: i32) -> Option<(P2, i64)> {
        Self::near(self.centre(i, j))
    }

    /// [`MarkerFrame::centre_r2`] of a pixel whose centre maps to `q`.
    #[inline(always)]
    fn near(q: P2) -> Option<(P2, i64)> {
        if q.0.abs() >= FAR_Q30 || q.1.abs() >= FAR_Q30 {
            return None;
        }
        // |q.0|, |q.1| < FAR (below 1.91 2^30): the sum of squares is below
        // 7.3 2^60 < 2^63, the wrapping operations cannot wrap.
        Some((q, norm2_near(q)))
    }

    /// The local centres of the pixels `(i0 + k, j)`, `k = 0..=n`, stepping
    /// one column at a time; `None` when an offset of the row from the
    /// centre passes the map's clamp (2^14 px: never for a fit box).
    ///
    /// # Work bound
    /// Constant: four multiplications.
    pub(crate) fn row_centres(&self, i0: i32, j: i32, n: usize) -> Option<RowCentres> {
        let lim = 1i64 << (14 + COORD_FRAC);
        let n = i64::try_from(n).ok().filter(|&n| n < 1 << 16)?;
        // |i0|, |j| < 2^31 and n < 2^16: every term below stays under 2^48,
        // the wrapping operations cannot wrap.
        let dx0 = (i64::from(i0) << COORD_FRAC).wrapping_sub(self.cx);
        let dx1 = dx0.wrapping_add(n << COORD_FRAC);
        let dy = (i64::from(j) << COORD_FRAC).wrapping_sub(self.cy);
        if dx0.abs() > lim || dx1.abs() > lim || dy.abs() > lim {
            return None;
        }
        // As in `local_raw` with no clamp active: |entry| <= 2^31 and every
        // offset of the row (dx0 + k 2^16, k <= n) within 2^30, so the value
        // after each step is the exact `a0 dx + a1 dy` (below 2^62).
        let [a0, a1, a2, a3] = self.a;
        Some(RowCentres {
            u: a0.wrapping_mul(dx0).wrapping_add(a1.wrapping_mul(dy)),
            v: a2.wrapping_mul(dx0).wrapping_add(a3.wrapping_mul(dy)),
            du: a0.wrapping_mul(1 << COORD_FRAC),
            dv: a2.wrapping_mul(1 << COORD_FRAC),
        })
    }

    /// What the fast paths decide for pixel `(i, j)` whose centre maps to
    /// `q` (from [`MarkerFrame::row_centres`]): the same decisions, in the
    /// same order, as [`MarkerFrame::white_grad_raw`] and
    /// [`MarkerFrame::white_inside_raw`] take before their edge paths.
    ///
    /// # Work bound
    /// As [`MarkerFrame::white_fast_raw`] plus at most 4 corner maps.
    #[inline(always)]
    pub(crate) fn fast_class(&self, q: P2, i: i32, j: i32) -> Fast {
        self.fast_class_with(q, Some((i, j)))
    }

    /// [`MarkerFrame::fast_class`] without the mask test (`inside` is
    /// `false`): for a pass over pixels already known to be fit pixels.
    ///
    /// # Work bound
    /// As [`MarkerFrame::white_fast_raw`].
    #[inline(always)]
    pub(crate) fn fast_share(&self, q: P2) -> Fast {
        self.fast_class_with(q, None)
    }

    /// For a pixel [`Fast::Clear`] at local centre `q`: whether it lies in
    /// the ring or the quiet zone (else in a sector). Of the fast paths'
    /// three clear cases only the sectors' lies at `|q|^2 <= (0.7 - h)^2`,
    /// the ring's and the quiet zone's at `|q|^2 >= (0.7 + h)^2`.
    ///
    /// # Work bound
    /// Constant: two multiplications.
    #[inline(always)]
    pub(crate) fn clear_outside_sectors(&self, q: P2) -> bool {
        norm2_near(q) > self.t_sec_in
    }

    #[inline(always)]
    fn fast_class_with(&self, q: P2, at: Option<(i32, i32)>) -> Fast {
        if q.0.abs() >= FAR_Q30 || q.1.abs() >= FAR_Q30 {
            return Fast::Far;
        }
        let r2 = norm2_near(q);
        match self.white_fast(q, r2) {
            Some(w) => Fast::Clear {
                white: w == ONE_Q30,
                inside: at.is_some_and(|(i, j)| self.inside_at(i, j, r2)),
            },
            None => Fast::Edge,
        }
    }

    /// Twice the area of the white part of the square given by `corners`
    /// (the quiet zone continuing beyond the mask), twice the square's area,
    /// and twice the area of the black ring disk (`rho < 1`).
    fn exact_parts(&self, corners: [P2; 4], r2: i64) -> (i64, i64, i64) {
        let quad = Poly::quad(corners);
        let area = quad.area2();
        let ring = quad.disk_area2(R2_RING_Q30);
        let sectors = if r2 >= self.t_sec_out {
            0
        } else if let Some(white) = self.one_quadrant(corners) {
            // No axis crosses the square: it lies in one quadrant.
            if white {
                quad.disk_area2(R2_SECTOR_Q30)
            } else {
                0
            }
        } else {
            let q1 = quad.clip(Half::UPos).clip(Half::VPos);
            let q3 = quad.clip(Half::UNeg).clip(Half::VNeg);
            q1.disk_area2(R2_SECTOR_Q30)
                .saturating_add(q3.disk_area2(R2_SECTOR_Q30))
        };
        (
            area.saturating_sub(ring).saturating_add(sectors),
            area,
            ring,
        )
    }

    /// `Some(white)` when all four corners lie strictly on one side of both
    /// axes (the square lies in one quadrant, white for `u v > 0`), `None`
    /// when an axis may cross it. The clips of such a square give the
    /// square itself or nothing, so the shortcut changes no bit.
    fn one_quadrant(&self, corners: [P2; 4]) -> Option<bool> {
        let side = |f: fn(&P2) -> i64| {
            let pos = corners.iter().all(|c| f(c) > 0);
            let neg = corners.iter().all(|c| f(c) < 0);
            if pos {
                Some(true)
            } else if neg {
                Some(false)
            } else {
                None
            }
        };
        let u = side(|c| c.0)?;
        let v = side(|c| c.1)?;
        Some(u == v)
    }

    fn ratio(num: i64, den: i64) -> i64 {
        if den <= 0 {
            return 0;
        }
        sat64(div_round(i128::from(num) << 30, i128::from(den))).clamp(0, ONE_Q30)
    }

    /// White share of pixel `(i, j)` with the quiet zone continuing beyond the
    /// mask, raw [`Cover`]; equal to [`Coverage::white`] on every pixel whose
    /// square lies inside the mask, except on the single-edge path (see the
    /// module: within its stated bounds). This is the value the fit compares.
    ///
    /// # Work bound
    /// See the module: fast path or exact path, no loop beyond constant bounds.
    pub fn white_raw(&self, i: i32, j: i32) -> i64 {
        self.white_raw_at(self.centre(i, j), i, j)
    }

    /// [`MarkerFrame::white_raw`] of pixel `(i, j)` whose centre maps to `q`
    /// (from [`MarkerFrame::row_centres`], the same bits as the pixel's own
    /// map): without that map.
    ///
    /// # Work bound
    /// As [`MarkerFrame::white_raw`].
    pub(crate) fn white_raw_at(&self, q: P2, i: i32, j: i32) -> i64 {
        let Some((q, r2)) = Self::near(q) else {
            return ONE_Q30;
        };
        if let Some(w) = self.white_fast(q, r2) {
            return w;
        }
        if let Some(e) = self.single_edge(q, r2) {
            return e.m;
        }
        let (white, area, _) = self.exact_parts(self.corners(i, j), r2);
        Self::ratio(white, area)
    }

    /// [`MarkerFrame::white_raw`] as a [`Cover`].
    ///
    /// # Work bound
    /// As [`MarkerFrame::white_raw`].
    pub fn white(&self, i: i32, j: i32) -> Cover {
        Cover::from_bits(self.white_raw(i, j) as i32)
    }

    /// Whether the square of pixel `(i, j)` lies wholly inside the mask.
    #[inline]
    fn inside_at(&self, i: i32, j: i32, r2: i64) -> bool {
        if r2 < self.t_mask_in {
            return true;
        }
        if r2 >= self.t_mask_out {
            return false;
        }
        self.corners_inside(i, j)
    }

    /// Whether every corner of pixel `(i, j)` lies inside the mask (the
    /// pixels near the mask's edge).
    #[cold]
    fn corners_inside(&self, i: i32, j: i32) -> bool {
        self.corners(i, j)
            .iter()
            .all(|c| norm2(*c) < R2_MASK_Q30 << 30)
    }

    /// [`MarkerFrame::white_inside_raw`] and the derivatives of the white
    /// share with respect to `x, y, theta, sx, sy`, each per unit of
    /// [`POSE_UNIT_SHIFT`], raw [`Cover`] (30 fraction bits). The value is
    /// bit for bit that of [`MarkerFrame::white_raw`].
    ///
    /// The derivative of the area of (pixel square ∩ region) is the flux of
    /// the square's boundary velocity through the part of its boundary inside
    /// the region (the region's own boundary, circles and axes, does not
    /// move); then `dm = (dW - m dA) / A` for `m = W / A`. A pixel a fast path
    /// decides has zero derivatives (it lies clear of every edge).
    ///
    /// # Work bound
    /// The exact path of [`MarkerFrame::white_raw`] plus, per edge piece
    /// inside a disk, `N_POSE` times six `i128` multiplications.
    pub fn white_grad_raw(&self, i: i32, j: i32) -> (i64, bool, [i64; N_POSE]) {
        self.white_grad_at(self.centre(i, j), i, j)
    }

    /// [`MarkerFrame::white_grad_raw`] of pixel `(i, j)` whose centre maps
    /// to `q` (from [`MarkerFrame::row_centres`]): without that map.
    ///
    /// # Work bound
    /// As [`MarkerFrame::white_grad_raw`].
    pub(crate) fn white_grad_at(&self, q: P2, i: i32, j: i32) -> (i64, bool, [i64; N_POSE]) {
        let Some((q, r2)) = Self::near(q) else {
            return (ONE_Q30, false, [0; N_POSE]);
        };
        let inside = self.inside_at(i, j, r2);
        if let Some(w) = self.white_fast(q, r2) {
            return (w, inside, [0; N_POSE]);
        }
        if let Some(e) = self.single_edge(q, r2) {
            return (e.m, inside, self.single_grad(&e));
        }
        let corners = self.corners(i, j);
        let quad = PolyV::quad(corners, corners.map(|c| self.velocity(c)));
        let (area, d_area) = quad.disk_area2_grad(None);
        // A square wholly inside the ring disk: the disk part is the square.
        let (ring, d_ring) = if quad.p.max_norm2() <= R2_RING_Q30 << 30 {
            (area, d_area)
        } else {
            quad.disk_area2_grad(Some(R2_RING_Q30))
        };
        let (sectors, d_sec) = if r2 >= self.t_sec_out {
            (0, [0i128; N_POSE])
        } else if let Some(white) = self.one_quadrant(corners) {
            // In one quadrant: the clips give the square or nothing.
            if white {
                quad.disk_area2_grad(Some(R2_SECTOR_Q30))
            } else {
                (0, [0i128; N_POSE])
            }
        } else {
            let q1 = quad.clip(Half::UPos).clip(Half::VPos);
            let q3 = quad.clip(Half::UNeg).clip(Half::VNeg);
            let (a1, g1) = q1.disk_area2_grad(Some(R2_SECTOR_Q30));
            let (a3, g3) = q3.disk_area2_grad(Some(R2_SECTOR_Q30));
            let mut g = g1;
            for (x, y) in g.iter_mut().zip(g3) {
                *x = x.saturating_add(y);
            }
            (a1.saturating_add(a3), g)
        };
        let white = area.saturating_sub(ring).saturating_add(sectors);
        let m = Self::ratio(white, area);
        let mut dm = [0i64; N_POSE];
        for (k, d) in dm.iter_mut().enumerate() {
            let (da, dr, ds) = (
                d_area.get(k).copied().unwrap_or(0),
                d_ring.get(k).copied().unwrap_or(0),
                d_sec.get(k).copied().unwrap_or(0),
            );
            // (dW - m dA) with 70 fraction bits, / A (60) -> 30: * 2^20.
            let num = da
                .saturating_sub(dr)
                .saturating_add(ds)
                .saturating_sub(da.saturating_mul(i128::from(m)) >> 30);
            *d = if area > 0 {
                sat64(div_round(num.saturating_mul(1 << 20), i128::from(area)))
            } else {
                0
            };
        }
        (m, inside, dm)
    }

    /// [`MarkerFrame::white_raw`] and whether the pixel square lies wholly
    /// inside the mask (the fit's pixel set).
    ///
    /// # Work bound
    /// [`MarkerFrame::white_raw`] plus at most 4 corner maps.
    pub fn white_inside_raw(&self, i: i32, j: i32) -> (i64, bool) {
        self.white_inside_at(self.centre(i, j), i, j)
    }

    /// [`MarkerFrame::white_inside_raw`] of pixel `(i, j)` whose centre
    /// maps to `q` (from [`MarkerFrame::row_centres`]): without that map.
    ///
    /// # Work bound
    /// As [`MarkerFrame::white_inside_raw`].
    pub(crate) fn white_inside_at(&self, q: P2, i: i32, j: i32) -> (i64, bool) {
        let Some((q, r2)) = Self::near(q) else {
            return (ONE_Q30, false);
        };
        let inside = self.inside_at(i, j, r2);
        if let Some(w) = self.white_fast(q, r2) {
            return (w, inside);
        }
        if let Some(e) = self.single_edge(q, r2) {
            return (e.m, inside);
        }
        let (white, area, _) = self.exact_parts(self.corners(i, j), r2);
        (Self::ratio(white, area), inside)
    }

    /// Exact area coverage of pixel `(i, j)`, with the mask (as the f64
    /// reference's `MarkerFrame::coverage`). `exact` forces the exact path
    /// (for the tests of the fast path).
    ///
    /// # Work bound
    /// As [`MarkerFrame::white_raw`] plus one disk intersection.
    pub fn coverage_with(&self, i: i32, j: i32, exact: bool) -> Coverage {
        let q = self.centre(i, j);
        let far = q.0.abs() >= FAR_Q30 || q.1.abs() >= FAR_Q30;
        let r2 = if far { i64::MAX } else { norm2(q) };
        let full = |m: i64, w: i64, inside: bool| Coverage {
            mask: Cover::from_bits(m as i32),
            white: Cover::from_bits(w as i32),
            inside,
        };
        if !exact {
            if r2 >= self.t_mask_out {
                return full(0, 0, false);
            }
            if r2 < self.t_mask_in {
                if let Some(w) = self.white_fast(q, r2) {
                    return full(ONE_Q30, w, true);
                }
            }
        }
        if far {
            return full(0, 0, false);
        }
        let corners = self.corners(i, j);
        let inside = corners.iter().all(|c| norm2(*c) < R2_MASK_Q30 << 30);
        let quad = Poly::quad(corners);
        let (white, area, _) = self.exact_parts(corners, if exact { 0 } else { r2 });
        let mask = if inside {
            area
        } else {
            quad.disk_area2(R2_MASK_Q30)
        };
        // White inside the mask: the quiet zone beyond the mask removed.
        let white_in = white.saturating_sub(area.saturating_sub(mask));
        full(Self::ratio(mask, area), Self::ratio(white_in, area), inside)
    }

    /// [`MarkerFrame::coverage_with`] with the fast paths.
    ///
    /// # Work bound
    /// As [`MarkerFrame::coverage_with`].
    pub fn coverage(&self, i: i32, j: i32) -> Coverage {
        self.coverage_with(i, j, false)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    extern crate std;

    fn pose(x: f64, y: f64, deg: f64, sx: f64, sy: f64) -> Pose {
        Pose {
            x: Coord::from_num(x),
            y: Coord::from_num(y),
            theta: FineAngle((deg / 180.0 * 4294967296.0).round() as i64 as u32),
            sx: Length::from_num(sx),
            sy: Length::from_num(sy),
        }
    }

    #[test]
    fn isqrt_is_floor_sqrt() {
        for x in [
            0u64,
            1,
            2,
            3,
            4,
            15,
            16,
            17,
            1 << 40,
            u64::MAX,
            999_999_999_999,
        ] {
            let r = isqrt_u64(x);
            assert!(u128::from(r) * u128::from(r) <= u128::from(x));
            assert!(u128::from(r + 1) * u128::from(r + 1) > u128::from(x), "{x}");
        }
        for x in [0u128, 5, 1 << 100, u128::MAX / 3] {
            let r = isqrt_u128(x);
            assert!(r * r <= x && (r + 1) * (r + 1) > x);
        }
    }

    #[test]
    fn cordic_atan2_is_accurate() {
        let mut worst: f64 = 0.0;
        for k in 0..2000 {
            let t = -3.1 + 6.2 * (k as f64) / 2000.0;
            let r = 0.3 + (k % 7) as f64 * 0.4;
            let (y, x) = (
                (r * t.sin() * 2f64.powi(60)) as i64,
                (r * t.cos() * 2f64.powi(60)) as i64,
            );
            let z = atan2(y, x) as f64 / 2f64.powi(60);
            worst = worst.max((z - (y as f64).atan2(x as f64)).abs());
        }
        assert!(worst < 1e-13, "{worst}");
    }

    #[test]
    fn contrast_curve_matches_its_formula() {
        let c = Contrast {
            xb: Cover::from_num(0.1),
            yb: Level::from_num(12.75),
            xw: Cover::from_num(0.9),
            yw: Level::from_num(242.25),
        };
        let k = Curve::new(&c).unwrap();
        assert_eq!(k.apply(Cover::from_num(0.0)), c.yb);
        assert_eq!(k.apply(Cover::from_num(1.0)), c.yw);
        let mid = k.apply(Cover::from_num(0.5)).to_num::<f64>();
        assert!((mid - 127.5).abs() < 1e-5, "{mid}");
        // Gradient against central differences of the f64 formula.
        let f = |xb: f64, yb: f64, xw: f64, yw: f64, t: f64| yb + (yw - yb) * (t - xb) / (xw - xb);
        let t = 0.37;
        let (_, g) = k.value_and_gradient((t * 2f64.powi(30)) as i64);
        let (xb, yb, xw, yw) = (0.1, 12.75, 0.9, 242.25);
        let e = 1e-6;
        let fd = [
            (f(xb + e, yb, xw, yw, t) - f(xb - e, yb, xw, yw, t)) / (2.0 * e) / 256.0,
            (f(xb, yb + e, xw, yw, t) - f(xb, yb - e, xw, yw, t)) / (2.0 * e),
            (f(xb, yb, xw + e, yw, t) - f(xb, yb, xw - e, yw, t)) / (2.0 * e) / 256.0,
            (f(xb, yb, xw, yw + e, t) - f(xb, yb, xw, yw - e, t)) / (2.0 * e),
        ];
        for kk in 0..4 {
            let got = g[kk] as f64 / 2f64.powi(22);
            assert!(
                (got - fd[kk]).abs() < 1e-4 * fd[kk].abs().max(1.0),
                "{kk}: {got} {}",
                fd[kk]
            );
        }
        assert!(Curve::new(&Contrast { xw: c.xb, ..c }).is_err());
    }

    #[test]
    fn secants_are_the_differences_of_the_curve() {
        // Curves from the narrowest to the widest, levels of both signs;
        // coverages around and beyond both kinks, steps of every size.
        let curves = [
            (0.1, 12.75, 0.9, 242.25),
            (0.0, 0.0, 1.0, 255.0),
            (0.45, -300.0, 0.45 + 1.0 / 1024.0, 400.0),
            (-1.5, 500.0, 1.9, -500.0),
        ];
        let mut n = 0;
        for &(xb, yb, xw, yw) in &curves {
            let k = Curve::new(&Contrast {
                xb: Cover::from_num(xb),
                yb: Level::from_num(yb),
                xw: Cover::from_num(xw),
                yw: Level::from_num(yw),
            })
            .unwrap();
            // The curve's formula with saturating operations throughout.
            let apply = |m: i64| {
                let s = if m <= k.xb {
                    0
                } else if m >= k.xw {
                    ONE_Q30
                } else {
                    mul_shr(m.saturating_sub(k.xb), k.inv_w, 30)
                };
                k.yb.saturating_add(mul_shr(k.dy, s, 30))
            };
            assert_eq!(k.dyw, mul_shr(k.dy, k.inv_w, 30));
            let mut seed: u64 = 0x2545_f491_4f6c_dd1d;
            let mut next = || {
                seed = seed.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1);
                seed >> 11
            };
            for _ in 0..4000 {
                let m = match next() % 4 {
                    0 => k.xb + (next() % 64) as i64 - 32,
                    1 => k.xw + (next() % 64) as i64 - 32,
                    _ => (next() % (3 << 30)) as i64 - (1 << 30),
                };
                let dm: [i64; N_POSE] = core::array::from_fn(|_| {
                    let mag = (next() >> (next() % 52)) as i64;
                    match next() % 6 {
                        0 => 0,
                        1 => i64::MAX - (mag & 3),
                        2 => i64::MIN + (mag & 3),
                        3 => -mag,
                        _ => mag,
                    }
                });
                let got = k.secants(m, &dm);
                for (g, d) in got.iter().zip(dm) {
                    let h = d >> 1;
                    let want = if h == 0 {
                        0
                    } else {
                        apply(m.saturating_add(h)).saturating_sub(apply(m.saturating_sub(h)))
                    };
                    assert_eq!(*g, want, "{m} {h} {k:?}");
                    n += 1;
                }
            }
            for _ in 0..4000 {
                let m = (next() % (3 << 30)) as i64 - (1 << 30);
                assert_eq!(k.apply_raw(m), apply(m));
                assert_eq!(k.value_and_gradient(m).0, apply(m));
            }
            for m in [k.xb, k.xb + 1, k.xw - 1, k.xw, i64::MIN, i64::MAX] {
                assert_eq!(k.apply_raw(m), apply(m));
            }
        }
        assert!(n > 50_000);
    }

    #[test]
    fn total_white_area_matches_geometry() {
        let p = pose(40.3, 39.7, 27.0, 17.0, 13.5);
        let f = MarkerFrame::new(&p).unwrap();
        let (mut white, mut mask) = (0.0, 0.0);
        for j in 0..80 {
            for i in 0..80 {
                let c = f.coverage(i, j);
                white += c.white.to_num::<f64>();
                mask += c.mask.to_num::<f64>();
            }
        }
        let ab = core::f64::consts::PI * 17.0 * 13.5;
        let want_white = ab * (1.69 - 1.0 + 0.5 * 0.49);
        assert!((white - want_white).abs() < 1e-3, "{white} vs {want_white}");
        assert!((mask - ab * 1.69).abs() < 1e-3, "{mask}");
    }

    #[test]
    fn row_centres_and_fast_class_match_the_per_pixel_path() {
        for (k, &(deg, sx, sy)) in [
            (0.0, 3.0, 3.0),
            (33.0, 9.0, 7.5),
            (91.0, 20.0, 12.0),
            (147.3, 24.0, 9.5),
            (179.9, 2.0, 2.5),
        ]
        .iter()
        .enumerate()
        {
            let f = MarkerFrame::new(&pose(30.0 + 0.17 * k as f64, 30.4, deg, sx, sy)).unwrap();
            let (mut far, mut clear, mut edge) = (0, 0, 0);
            for j in -5..65 {
                let mut row = f.row_centres(-5, j, 70).unwrap();
                for i in -5..65 {
                    let q = row.next_centre();
                    assert_eq!(q, f.centre(i, j), "{i} {j}");
                    let (m, inside, dm) = f.white_grad_raw(i, j);
                    assert_eq!(f.white_inside_raw(i, j), (m, inside));
                    // The forms that take the stepped centre: the same bits.
                    assert_eq!(f.white_grad_at(q, i, j), (m, inside, dm));
                    assert_eq!(f.white_inside_at(q, i, j), (m, inside));
                    assert_eq!(f.white_raw_at(q, i, j), f.white_raw(i, j));
                    match f.fast_class(q, i, j) {
                        Fast::Far => {
                            far += 1;
                            assert_eq!((m, inside, dm), (ONE_Q30, false, [0; N_POSE]));
                        }
                        Fast::Clear { white, inside: a } => {
                            let ring = f.clear_outside_sectors(q);
                            assert_eq!(ring, norm2(q) > R2_SECTOR_Q30 << 30, "{i} {j}");
                            clear += 1;
                            let w = if white { ONE_Q30 } else { 0 };
                            assert_eq!((m, inside, dm), (w, a, [0; N_POSE]));
                            assert_eq!(f.white_raw(i, j), w);
                            assert_eq!(
                                f.fast_share(q),
                                Fast::Clear {
                                    white,
                                    inside: false
                                }
                            );
                        }
                        Fast::Edge => {
                            edge += 1;
                            assert_eq!(f.fast_share(q), Fast::Edge);
                            assert_eq!(f.white_fast_raw(i, j), None);
                        }
                    }
                }
            }
            assert!(clear > 0 && edge > 0 && far + clear + edge == 70 * 70);
        }
        // Offsets past the map's clamp: no row cursor.
        let f = MarkerFrame::new(&pose(30.0, 30.0, 0.0, 5.0, 5.0)).unwrap();
        assert!(f.row_centres(30 - (1 << 14) - 1, 30, 4).is_none());
        assert!(f.row_centres(30, 30 + (1 << 14) + 1, 4).is_none());
        assert!(f.row_centres(30, 30, 1 << 16).is_none());
    }

    #[test]
    fn fast_paths_equal_the_exact_path() {
        let mut worst: f64 = 0.0;
        for (k, &(deg, sx, sy)) in [
            (0.0, 3.0, 3.0),
            (33.0, 9.0, 7.5),
            (91.0, 20.0, 12.0),
            (179.9, 2.0, 2.5),
        ]
        .iter()
        .enumerate()
        {
            let f = MarkerFrame::new(&pose(30.0 + 0.17 * k as f64, 30.4, deg, sx, sy)).unwrap();
            for j in 0..60 {
                for i in 0..60 {
                    let a = f.coverage(i, j);
                    let b = f.coverage_with(i, j, true);
                    assert_eq!(a.inside, b.inside);
                    worst = worst
                        .max((a.white.to_num::<f64>() - b.white.to_num::<f64>()).abs())
                        .max((a.mask.to_num::<f64>() - b.mask.to_num::<f64>()).abs());
                    if a.inside {
                        let (w, inside) = f.white_inside_raw(i, j);
                        assert!(inside);
                        assert_eq!(w, i64::from(f.white(i, j).to_bits()));
                        // The fit's value: the exact one but on the
                        // single-edge path (tested on its own below).
                        let single = f.centre_r2(i, j).is_some_and(|(q, r2)| {
                            f.white_fast(q, r2).is_none() && f.single_edge(q, r2).is_some()
                        });
                        let tol = if single { 1 << 23 } else { 1 << 10 };
                        assert!(
                            (w - i64::from(a.white.to_bits())).abs() < tol,
                            "{i} {j} {w} {a:?} {b:?}"
                        );
                    }
                }
            }
        }
        assert!(worst < 1e-6, "{worst}");
    }

    #[test]
    fn pose_gradient_matches_central_differences() {
        // Central differences of the model itself, with steps of 2^-12 px and
        // 2^14 LSB of theta: truncation (the coverage is piecewise smooth,
        // with kinks where a corner crosses an edge) and rounding (1e-9 / step)
        // stay far below the derivatives' scale (about 2^-9 of a pixel move).
        let mut worst: f64 = 0.0;
        let mut worst_single: f64 = 0.0;
        let mut scale: f64 = 0.0;
        let mut n = 0;
        for (k, &(deg, sx, sy)) in [(12.0, 9.0, 8.0), (77.7, 14.0, 14.0), (133.0, 20.0, 12.5)]
            .iter()
            .enumerate()
        {
            let p = pose(30.0 + 0.37 * k as f64, 29.83, deg, sx, sy);
            let f = MarkerFrame::new(&p).unwrap();
            for j in 0..60 {
                for i in 0..60 {
                    let (m, inside, g) = f.white_grad_raw(i, j);
                    assert_eq!(m, f.white_raw(i, j));
                    assert_eq!(inside, f.white_inside_raw(i, j).1);
                    for (kk, gk) in g.iter().enumerate() {
                        let step: i64 = if kk == 2 { 1 << 14 } else { 1 << 4 };
                        let unit: f64 = if kk == 2 { 2f64.powi(17) } else { 2f64.powi(7) };
                        let moved = |d: i64| {
                            let mut q = p;
                            match kk {
                                0 => q.x = Coord::from_bits(q.x.to_bits() + d as i32),
                                1 => q.y = Coord::from_bits(q.y.to_bits() + d as i32),
                                2 => q.theta = q.theta.wrapping_offset(d as i32),
                                3 => q.sx = Length::from_bits(q.sx.to_bits() + d as i32),
                                _ => q.sy = Length::from_bits(q.sy.to_bits() + d as i32),
                            }
                            MarkerFrame::new(&q).unwrap().white_raw(i, j) as f64
                        };
                        let fd = (moved(step) - moved(-step)) / (2.0 * step as f64) * unit;
                        let got = *gk as f64;
                        let single = f.centre_r2(i, j).is_some_and(|(q, r2)| {
                            f.white_fast(q, r2).is_none() && f.single_edge(q, r2).is_some()
                        });
                        if single {
                            worst_single = worst_single.max((got - fd).abs());
                        } else {
                            worst = worst.max((got - fd).abs());
                        }
                        scale = scale.max(fd.abs());
                        n += 1;
                    }
                }
            }
        }
        // In units of the largest derivative (raw Cover per unit).
        std::eprintln!(
            "gradient vs differences: worst {worst:.3e} (exact path), {worst_single:.3e} (single edge) of {scale:.3e} over {n}"
        );
        assert!(n > 0 && worst < 2e-3 * scale, "worst {worst} of {scale}");
        // The single-edge path sweeps the chord at its midpoint and leaves
        // out the curvature term's own derivative: a few percent, which
        // costs Gauss-Newton a little speed, not its fixed point's accuracy
        // (the ES steps and the cost use the value).
        assert!(
            worst_single < 8e-2 * scale,
            "single edge: worst {worst_single} of {scale}"
        );
    }

    #[test]
    fn single_edge_path_is_close_to_the_exact_path() {
        // The single-edge pixels of the 260x260 box: (fit value - exact).
        fn errors(f: &MarkerFrame) -> std::vec::Vec<f64> {
            let mut out = std::vec::Vec::new();
            for j in 0..260 {
                for i in 0..260 {
                    let Some((q, r2)) = f.centre_r2(i, j) else {
                        continue;
                    };
                    if f.white_fast(q, r2).is_some() || f.single_edge(q, r2).is_none() {
                        continue;
                    }
                    let (w, a, _) = f.exact_parts(f.corners(i, j), 0);
                    let exact = MarkerFrame::ratio(w, a) as f64 / 2f64.powi(30);
                    out.push(f.white_raw(i, j) as f64 / 2f64.powi(30) - exact);
                }
            }
            out
        }
        // The bands go by the tightest image radius of curvature of the
        // outer ring, rho = min(sx, sy)^2 / max(sx, sy), as the diameter of
        // the round marker with that radius, 2 rho.
        let band_of = |sx: f64, sy: f64| {
            let two_rho = 2.0 * sx.min(sy).powi(2) / sx.max(sy);
            if two_rho < 16.0 {
                0
            } else if two_rho < 24.0 {
                1
            } else if two_rho < 48.0 {
                2
            } else {
                3
            }
        };
        let mut worst = [0.0f64; 4];
        let (mut sq, mut cnt) = ([0.0f64; 4], [0.0f64; 4]);
        let mut n_edge = 0usize;
        let mut add = |sx: f64, sy: f64, f: &MarkerFrame| {
            let band = band_of(sx, sy);
            for e in errors(f) {
                worst[band] = worst[band].max(e.abs());
                sq[band] += e * e;
                cnt[band] += 1.0;
                n_edge += 1;
            }
        };
        // Poses from a fixed LCG: 2 rho from 16 to 96 px, aspect up to 2.5
        // (foreshortening at 66 degrees of tilt), any angle, any sub-pixel
        // centre.
        let mut seed: u64 = 0x9e37_79b9_7f4a_7c15;
        let mut next = || {
            seed = seed.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1);
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        for k in 0..160 {
            let two_rho = 16.0 + 80.0 * (k as f64 / 160.0);
            let asp = 1.0 + 1.5 * next() * next();
            let (sx, sy) = (two_rho / 2.0 * asp, two_rho / 2.0 * asp * asp);
            let p = pose(130.0 + next(), 130.0 + next(), 180.0 * next(), sx, sy);
            add(sx, sy, &MarkerFrame::new(&p).unwrap());
        }
        // Large and strongly foreshortened markers (the ranges of the
        // wrapping arithmetic at the far end): centres placed so that the
        // sector circle and the ring cross the scanned box.
        for (k, &(sx, sy)) in [
            (100.0, 120.0),
            (300.0, 900.0),
            (1000.0, 1020.0),
            (40.0, 160.0),
        ]
        .iter()
        .enumerate()
        {
            let (x, y, deg) = (
                130.0 - 0.85 * sx,
                130.0 + 0.3 * k as f64,
                7.0 + 41.0 * k as f64,
            );
            add(sx, sy, &MarkerFrame::new(&pose(x, y, deg, sx, sy)).unwrap());
        }
        let rms: [f64; 4] = core::array::from_fn(|k| (sq[k] / cnt[k].max(1.0)).sqrt());
        std::eprintln!(
            "single-edge vs exact over {n_edge} pixels, d <16 / <24 / <48 / >=48: worst {worst:?}, rms {rms:?}"
        );
        assert!(n_edge > 50_000);
        // The bounds the module docs state (second order in pixel / radius).
        let bound = [2e-3, 2e-3, 1.5e-3, 5e-4];
        for k in 0..4 {
            assert!(worst[k] < bound[k], "band {k}: {worst:?}");
            assert!(rms[k] < bound[k] / 8.0, "band {k}: rms {rms:?}");
        }
    }

    #[test]
    fn out_of_range_scales_are_refused() {
        assert!(MarkerFrame::new(&pose(0.0, 0.0, 0.0, 1.9, 5.0)).is_err());
        assert!(MarkerFrame::new(&pose(0.0, 0.0, 0.0, 5.0, 1100.0)).is_err());
    }
}
