//! The marker, its pose and its image model in f64 (MARKER.md §1–§3).
//!
//! This is the reference renderer: area sampling by exact (analytic) coverage of
//! each pixel square, so a pixel value is exact up to f64 rounding. A pixel that
//! lies clear of every edge takes a closed-form fast path; only pixels an edge
//! passes through are clipped and intersected with the circles.

use super::geometry::{Poly, V2};

/// Radius of the four-sector disk, in outer-ring radii (MARKER.md §1).
pub const R_SECTOR: f64 = 0.70;
/// Outer radius of the black boundary ring: the unit of marker-local coordinates.
pub const R_RING: f64 = 1.00;
/// Outer radius of the white quiet zone; the fit mask is `rho < R_MASK`.
pub const R_MASK: f64 = 1.30;

/// Index of each of the 9 estimated parameters in a parameter vector.
pub mod idx {
    /// Centre x, pixels.
    pub const X: usize = 0;
    /// Centre y, pixels.
    pub const Y: usize = 1;
    /// Orientation, radians.
    pub const THETA: usize = 2;
    /// Semi-axis along marker `u`, pixels.
    pub const SX: usize = 3;
    /// Semi-axis along marker `v`, pixels.
    pub const SY: usize = 4;
    /// Contrast black point, input side.
    pub const XB: usize = 5;
    /// Contrast black point, output side.
    pub const YB: usize = 6;
    /// Contrast white point, input side.
    pub const XW: usize = 7;
    /// Contrast white point, output side.
    pub const YW: usize = 8;
    /// Number of parameters.
    pub const N: usize = 9;
    /// Number of geometric (pose) parameters, which come first.
    pub const N_POSE: usize = 5;
}

/// Marker-to-image pose (MARKER.md §2): `p = c + R(theta) diag(sx, sy) q`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Centre column, pixels.
    pub x: f64,
    /// Centre row, pixels (y grows down).
    pub y: f64,
    /// Angle of the marker `u` axis from image `+x` toward `+y`, radians.
    pub theta: f64,
    /// Outer-ring semi-axis along `u`, pixels.
    pub sx: f64,
    /// Outer-ring semi-axis along `v`, pixels.
    pub sy: f64,
}

impl Pose {
    /// Diameter `d = sx + sy`.
    pub fn diameter(&self) -> f64 {
        self.sx + self.sy
    }
    /// Orientation in degrees, folded into `[0, 180)`.
    pub fn theta_deg(&self) -> f64 {
        fold_deg_180(self.theta.to_degrees())
    }
    /// Half extents `(hx, hy)` of the axis-aligned box holding the marker out to
    /// local radius `r`.
    pub fn half_extent(&self, r: f64) -> (f64, f64) {
        let (s, c) = self.theta.sin_cos();
        let hx = r * ((self.sx * c).powi(2) + (self.sy * s).powi(2)).sqrt();
        let hy = r * ((self.sx * s).powi(2) + (self.sy * c).powi(2)).sqrt();
        (hx, hy)
    }
}

/// Fold an angle in degrees into `[0, 180)`.
pub fn fold_deg_180(deg: f64) -> f64 {
    let r = deg.rem_euclid(180.0);
    if r >= 180.0 {
        0.0
    } else {
        r
    }
}

/// Rotation error per MARKER.md §4: `|a - b|` folded into `[0, 90]` degrees.
pub fn rotation_error_deg(a_deg: f64, b_deg: f64) -> f64 {
    let d = (a_deg - b_deg).rem_euclid(180.0);
    d.min(180.0 - d)
}

/// The contrast curve through the black point `(xb, yb)` and white point `(xw, yw)`
/// (MARKER.md §3): `yb` below `xb`, `yw` above `xw`, linear in between.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Contrast {
    /// Black point, input side.
    pub xb: f64,
    /// Black point, output side.
    pub yb: f64,
    /// White point, input side.
    pub xw: f64,
    /// White point, output side.
    pub yw: f64,
}

impl Contrast {
    /// The identity curve `(0, 0)`–`(1, 1)`.
    pub const IDENTITY: Contrast = Contrast {
        xb: 0.0,
        yb: 0.0,
        xw: 1.0,
        yw: 1.0,
    };

    /// `C(t)`.
    pub fn apply(&self, t: f64) -> f64 {
        if t <= self.xb {
            self.yb
        } else if t >= self.xw {
            self.yw
        } else {
            self.yb + (self.yw - self.yb) * (t - self.xb) / (self.xw - self.xb)
        }
    }

    /// Slope of the linear part, `(yw - yb) / (xw - xb)`.
    pub fn slope(&self) -> f64 {
        (self.yw - self.yb) / (self.xw - self.xb)
    }

    /// `dC/dt` at `t` (zero in the saturated parts).
    pub fn dapply_dt(&self, t: f64) -> f64 {
        if t <= self.xb || t >= self.xw {
            0.0
        } else {
            self.slope()
        }
    }

    /// Partial derivatives of `C(t)` with respect to `(xb, yb, xw, yw)`.
    pub fn gradient(&self, t: f64) -> [f64; 4] {
        if t <= self.xb {
            [0.0, 1.0, 0.0, 0.0]
        } else if t >= self.xw {
            [0.0, 0.0, 0.0, 1.0]
        } else {
            let w = self.xw - self.xb;
            let dy = self.yw - self.yb;
            let s = (t - self.xb) / w;
            [
                dy * (t - self.xw) / (w * w),
                1.0 - s,
                -dy * (t - self.xb) / (w * w),
                s,
            ]
        }
    }
}

/// All 9 estimated parameters of one marker (MARKER.md §4).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Params {
    /// Geometry.
    pub pose: Pose,
    /// Contrast curve.
    pub contrast: Contrast,
}

impl Params {
    /// As a vector in the order of [`idx`].
    pub fn to_array(&self) -> [f64; idx::N] {
        let p = &self.pose;
        let c = &self.contrast;
        [p.x, p.y, p.theta, p.sx, p.sy, c.xb, c.yb, c.xw, c.yw]
    }
    /// From a vector in the order of [`idx`].
    pub fn from_array(a: &[f64; idx::N]) -> Self {
        Params {
            pose: Pose {
                x: a[0],
                y: a[1],
                theta: a[2],
                sx: a[3],
                sy: a[4],
            },
            contrast: Contrast {
                xb: a[5],
                yb: a[6],
                xw: a[7],
                yw: a[8],
            },
        }
    }
}

/// How one pixel square meets a marker.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Coverage {
    /// Fraction of the pixel area inside the mask disk `rho < R_MASK`.
    pub mask: f64,
    /// Fraction of the pixel area that is inside the mask and white.
    pub white: f64,
    /// The whole pixel square lies inside the mask (the fit uses only these).
    pub inside: bool,
}

/// A pose prepared for fast image-to-marker mapping.
#[derive(Debug, Clone, Copy)]
pub struct MarkerFrame {
    cx: f64,
    cy: f64,
    /// Rows of `diag(1/sx, 1/sy) R(theta)^T`.
    a: [[f64; 2]; 2],
    /// Bound on how far (in marker units) a pixel square reaches from its centre.
    reach: f64,
}

/// Half the diagonal of a unit pixel square, with a margin for rounding.
const HALF_DIAG: f64 = std::f64::consts::FRAC_1_SQRT_2 * (1.0 + 1e-9);

impl MarkerFrame {
    /// Prepare `pose`.
    pub fn new(pose: &Pose) -> Self {
        let (s, c) = pose.theta.sin_cos();
        let (ix, iy) = (1.0 / pose.sx, 1.0 / pose.sy);
        MarkerFrame {
            cx: pose.x,
            cy: pose.y,
            a: [[c * ix, s * ix], [-s * iy, c * iy]],
            reach: HALF_DIAG * ix.max(iy),
        }
    }

    /// Bound on how far (in marker units) a pixel square reaches from its
    /// centre.
    pub fn reach(&self) -> f64 {
        self.reach
    }

    /// Marker-local coordinates of image point `(px, py)`.
    pub fn to_local(&self, px: f64, py: f64) -> V2 {
        let dx = px - self.cx;
        let dy = py - self.cy;
        V2::new(
            self.a[0][0] * dx + self.a[0][1] * dy,
            self.a[1][0] * dx + self.a[1][1] * dy,
        )
    }

    /// Reflectance of the marker at local point `q` (1 white, 0 black), with the
    /// mask: `None` outside `rho < R_MASK`.
    pub fn reflectance_local(q: V2) -> Option<f64> {
        let r2 = q.norm2();
        if r2 >= R_MASK * R_MASK {
            None
        } else if r2 >= R_RING * R_RING {
            Some(1.0)
        } else if r2 >= R_SECTOR * R_SECTOR {
            Some(0.0)
        } else if q.x * q.y > 0.0 {
            Some(1.0)
        } else {
            Some(0.0)
        }
    }

    /// Exact area coverage of pixel `(i, j)` (the square `[i±0.5] x [j±0.5]`).
    pub fn coverage(&self, i: f64, j: f64) -> Coverage {
        let q = self.to_local(i, j);
        let rho = q.norm();
        let h = self.reach;
        // Fast paths: the square lies wholly inside one region.
        if rho - h >= R_MASK {
            return Coverage {
                mask: 0.0,
                white: 0.0,
                inside: false,
            };
        }
        if rho + h < R_MASK && rho - h > R_RING {
            return Coverage {
                mask: 1.0,
                white: 1.0,
                inside: true,
            };
        }
        if rho + h < R_RING && rho - h > R_SECTOR {
            return Coverage {
                mask: 1.0,
                white: 0.0,
                inside: true,
            };
        }
        if rho + h < R_SECTOR && q.x.abs() > h && q.y.abs() > h {
            let w = if q.x * q.y > 0.0 { 1.0 } else { 0.0 };
            return Coverage {
                mask: 1.0,
                white: w,
                inside: true,
            };
        }
        self.coverage_exact(i, j)
    }

    /// Exact area coverage without the fast paths (used by tests to check them).
    pub fn coverage_exact(&self, i: f64, j: f64) -> Coverage {
        let corners = [
            self.to_local(i - 0.5, j - 0.5),
            self.to_local(i + 0.5, j - 0.5),
            self.to_local(i + 0.5, j + 0.5),
            self.to_local(i - 0.5, j + 0.5),
        ];
        let inside = corners.iter().all(|c| c.norm2() < R_MASK * R_MASK);
        let poly = Poly::quad(corners);
        let area = poly.area();
        let a_mask = if inside {
            area
        } else {
            poly.area_in_disk(R_MASK)
        };
        let a_ring = poly.area_in_disk(R_RING);
        let q1 = poly.clip(V2::new(1.0, 0.0)).clip(V2::new(0.0, 1.0));
        let q3 = poly.clip(V2::new(-1.0, 0.0)).clip(V2::new(0.0, -1.0));
        let a_white_sectors = q1.area_in_disk(R_SECTOR) + q3.area_in_disk(R_SECTOR);
        Coverage {
            mask: (a_mask / area).clamp(0.0, 1.0),
            white: ((a_mask - a_ring + a_white_sectors) / area).clamp(0.0, 1.0),
            inside,
        }
    }
}

/// Integer pixel bounds `(i0, i1, j0, j1)` (inclusive) of the pixels that can touch
/// the marker out to local radius `r`, clipped to a `width x height` image.
/// Empty ranges (`i0 > i1`) when the marker lies outside the image.
pub fn pixel_bounds(pose: &Pose, r: f64, width: usize, height: usize) -> (i64, i64, i64, i64) {
    let (hx, hy) = pose.half_extent(r);
    let i0 = ((pose.x - hx - 0.5).floor() as i64).max(0);
    let i1 = ((pose.x + hx + 0.5).ceil() as i64).min(width as i64 - 1);
    let j0 = ((pose.y - hy - 0.5).floor() as i64).max(0);
    let j1 = ((pose.y + hy + 0.5).ceil() as i64).min(height as i64 - 1);
    (i0, i1, j0, j1)
}

/// Supersampled coverage of pixel `(i, j)`: `n x n` point samples (for tests and
/// as an independent check of [`MarkerFrame::coverage`]).
pub fn coverage_supersampled(frame: &MarkerFrame, i: f64, j: f64, n: usize) -> Coverage {
    let mut mask = 0.0;
    let mut white = 0.0;
    let inv = 1.0 / n as f64;
    for a in 0..n {
        for b in 0..n {
            let px = i - 0.5 + (a as f64 + 0.5) * inv;
            let py = j - 0.5 + (b as f64 + 0.5) * inv;
            if let Some(w) = MarkerFrame::reflectance_local(frame.to_local(px, py)) {
                mask += 1.0;
                white += w;
            }
        }
    }
    let nn = (n * n) as f64;
    Coverage {
        mask: mask / nn,
        white: white / nn,
        inside: mask == nn,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn pose(x: f64, y: f64, deg: f64, sx: f64, sy: f64) -> Pose {
        Pose {
            x,
            y,
            theta: deg.to_radians(),
            sx,
            sy,
        }
    }

    #[test]
    fn contrast_curve_saturates_and_interpolates() {
        let c = Contrast {
            xb: 0.1,
            yb: 0.05,
            xw: 0.9,
            yw: 0.95,
        };
        assert_eq!(c.apply(-1.0), 0.05);
        assert_eq!(c.apply(0.1), 0.05);
        assert_eq!(c.apply(2.0), 0.95);
        assert!((c.apply(0.5) - 0.5).abs() < 1e-12);
        // Analytic gradient against central differences.
        let t = 0.37;
        let g = c.gradient(t);
        let base = [c.xb, c.yb, c.xw, c.yw];
        for k in 0..4 {
            let mut p = base;
            let mut m = base;
            p[k] += 1e-6;
            m[k] -= 1e-6;
            let cp = Contrast {
                xb: p[0],
                yb: p[1],
                xw: p[2],
                yw: p[3],
            };
            let cm = Contrast {
                xb: m[0],
                yb: m[1],
                xw: m[2],
                yw: m[3],
            };
            let fd = (cp.apply(t) - cm.apply(t)) / 2e-6;
            assert!((fd - g[k]).abs() < 1e-6, "k={k} fd={fd} g={}", g[k]);
        }
    }

    #[test]
    fn rotation_error_folds_into_0_90() {
        assert!((rotation_error_deg(179.0, 1.0) - 2.0).abs() < 1e-12);
        assert!((rotation_error_deg(10.0, 100.0) - 90.0).abs() < 1e-12);
        assert!((rotation_error_deg(45.0, 40.0) - 5.0).abs() < 1e-12);
        assert_eq!(fold_deg_180(-20.0), 160.0);
    }

    #[test]
    fn total_white_area_matches_geometry() {
        // Sum of white coverage over all pixels = white area of the marker in pixels:
        // pi * sx * sy * (1.3^2 - 1^2 + 0.7^2 / 2).
        let p = pose(40.3, 39.7, 27.0, 17.0, 13.5);
        let f = MarkerFrame::new(&p);
        let (mut white, mut mask) = (0.0, 0.0);
        for j in 0..80 {
            for i in 0..80 {
                let c = f.coverage(i as f64, j as f64);
                white += c.white;
                mask += c.mask;
            }
        }
        let ab = std::f64::consts::PI * p.sx * p.sy;
        let want_white = ab * (R_MASK * R_MASK - R_RING * R_RING + 0.5 * R_SECTOR * R_SECTOR);
        assert!((white - want_white).abs() < 1e-8, "{white} vs {want_white}");
        assert!((mask - ab * R_MASK * R_MASK).abs() < 1e-8);
    }

    #[test]
    fn exact_coverage_agrees_with_dense_supersampling() {
        // 64x64 point sampling errs by at most about 1/64 on an edge pixel; the
        // mean absolute difference over edge pixels is far smaller.
        let p = pose(20.37, 21.81, 33.0, 9.0, 8.2);
        let f = MarkerFrame::new(&p);
        let mut worst: f64 = 0.0;
        for j in 5..38 {
            for i in 5..38 {
                let a = f.coverage(i as f64, j as f64);
                let b = coverage_supersampled(&f, i as f64, j as f64, 64);
                worst = worst
                    .max((a.white - b.white).abs())
                    .max((a.mask - b.mask).abs());
            }
        }
        assert!(worst < 2.0 / 64.0, "worst {worst}");
    }

    #[test]
    fn coarse_point_sampling_is_not_good_enough() {
        // The reason for analytic coverage: 16x16 point sampling misses by up to
        // several percent on some edge pixel, far above the 1/1000 target.
        let p = pose(20.37, 21.81, 33.0, 9.0, 8.2);
        let f = MarkerFrame::new(&p);
        let mut worst: f64 = 0.0;
        for j in 5..38 {
            for i in 5..38 {
                let a = f.coverage(i as f64, j as f64);
                let b = coverage_supersampled(&f, i as f64, j as f64, 16);
                worst = worst.max((a.white - b.white).abs());
            }
        }
        assert!(worst > 1e-3, "worst {worst}");
    }

    proptest! {
        #[test]
        fn fast_path_equals_exact(
            x in 10.0f64..11.0, y in 10.0f64..11.0, deg in 0.0f64..180.0,
            sx in 3.0f64..20.0, ratio in 0.6f64..1.0, i in -12i32..34, j in -12i32..34,
        ) {
            let f = MarkerFrame::new(&pose(x, y, deg, sx, sx * ratio));
            let a = f.coverage(i as f64, j as f64);
            let b = f.coverage_exact(i as f64, j as f64);
            prop_assert!((a.white - b.white).abs() < 1e-9);
            prop_assert!((a.mask - b.mask).abs() < 1e-9);
            prop_assert_eq!(a.inside, b.inside);
        }

        #[test]
        fn half_turn_is_identity_and_quarter_turn_swaps_sectors(
            x in 30.0f64..31.0, y in 30.0f64..31.0, deg in 0.0f64..180.0,
            s in 4.0f64..20.0, i in 5i32..56, j in 5i32..56,
        ) {
            let f0 = MarkerFrame::new(&pose(x, y, deg, s, s));
            let f180 = MarkerFrame::new(&pose(x, y, deg + 180.0, s, s));
            let f90 = MarkerFrame::new(&pose(x, y, deg + 90.0, s, s));
            let (fi, fj) = (i as f64, j as f64);
            let a = f0.coverage(fi, fj);
            let b = f180.coverage(fi, fj);
            prop_assert!((a.white - b.white).abs() < 1e-9);
            // A quarter turn swaps black and white sectors: the white coverage of
            // the sector disk becomes its black coverage, the ring and quiet zone stay.
            let c = f90.coverage(fi, fj);
            let q = f0.to_local(fi, fj);
            if q.norm() + 0.2 < R_SECTOR {
                // inside the sector disk: complementary
                prop_assert!((a.white + c.white - 1.0).abs() < 1e-9);
            } else if q.norm() - 0.2 > R_SECTOR {
                // ring / quiet zone / outside: unchanged
                prop_assert!((a.white - c.white).abs() < 1e-9);
            }
        }
    }
}
