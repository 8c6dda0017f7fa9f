//! Exact plane geometry for area sampling: convex polygons clipped by half-planes
//! and intersected with origin-centred disks.
//!
//! Everything here is closed-form (no sampling), so the only error is f64 rounding.

/// A point or vector in the plane.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct V2 {
    /// First coordinate.
    pub x: f64,
    /// Second coordinate.
    pub y: f64,
}

impl V2 {
    /// A new vector.
    pub const fn new(x: f64, y: f64) -> Self {
        Self { x, y }
    }
    /// Euclidean norm.
    pub fn norm(self) -> f64 {
        self.x.hypot(self.y)
    }
    /// Squared Euclidean norm.
    pub fn norm2(self) -> f64 {
        self.x * self.x + self.y * self.y
    }
    fn cross(self, o: V2) -> f64 {
        self.x * o.y - self.y * o.x
    }
    fn dot(self, o: V2) -> f64 {
        self.x * o.x + self.y * o.y
    }
    fn lerp(self, o: V2, t: f64) -> V2 {
        V2::new(self.x + (o.x - self.x) * t, self.y + (o.y - self.y) * t)
    }
}

/// Largest vertex count a clipped quadrilateral can reach (4 + one per half-plane).
pub const MAX_VERTS: usize = 8;

/// A small convex polygon with inline storage (no allocation on the hot path).
#[derive(Debug, Clone, Copy)]
pub struct Poly {
    v: [V2; MAX_VERTS],
    n: usize,
}

impl Poly {
    /// A quadrilateral from its four corners in order.
    pub fn quad(c: [V2; 4]) -> Self {
        let mut v = [V2::new(0.0, 0.0); MAX_VERTS];
        v[..4].copy_from_slice(&c);
        Self { v, n: 4 }
    }
    /// The vertices.
    pub fn verts(&self) -> &[V2] {
        &self.v[..self.n]
    }
    /// Signed area (positive for counter-clockwise order).
    pub fn area(&self) -> f64 {
        let vs = self.verts();
        let mut a = 0.0;
        for i in 0..vs.len() {
            a += vs[i].cross(vs[(i + 1) % vs.len()]);
        }
        0.5 * a
    }
    /// Clip by the half-plane `n . p >= 0` (Sutherland–Hodgman on one edge).
    pub fn clip(&self, n: V2) -> Poly {
        let mut out = Poly {
            v: [V2::new(0.0, 0.0); MAX_VERTS],
            n: 0,
        };
        let vs = self.verts();
        for i in 0..vs.len() {
            let a = vs[i];
            let b = vs[(i + 1) % vs.len()];
            let da = n.dot(a);
            let db = n.dot(b);
            if da >= 0.0 {
                out.push(a);
            }
            if (da >= 0.0) != (db >= 0.0) {
                out.push(a.lerp(b, da / (da - db)));
            }
        }
        out
    }
    fn push(&mut self, p: V2) {
        if self.n < MAX_VERTS {
            self.v[self.n] = p;
            self.n += 1;
        }
    }
    /// Signed area of the intersection with the disk of radius `r` centred at the origin.
    pub fn area_in_disk(&self, r: f64) -> f64 {
        let vs = self.verts();
        let mut a = 0.0;
        for i in 0..vs.len() {
            a += triangle_disk_area(vs[i], vs[(i + 1) % vs.len()], r);
        }
        a
    }
}

/// Signed area of triangle `(0, a, b)` intersected with the disk `|p| < r`.
///
/// The segment `a -> b` is split where it crosses the circle; a piece inside the
/// disk contributes its triangle, a piece outside contributes the circular sector
/// it subtends.
pub fn triangle_disk_area(a: V2, b: V2, r: f64) -> f64 {
    let r2 = r * r;
    let d = V2::new(b.x - a.x, b.y - a.y);
    let qa = d.norm2();
    if qa == 0.0 {
        return 0.0;
    }
    // |a + t d|^2 = r^2  =>  qa t^2 + 2 (a.d) t + |a|^2 - r^2 = 0
    let hb = a.dot(d);
    let c = a.norm2() - r2;
    let disc = hb * hb - qa * c;
    let mut ts = [0.0, 1.0, 1.0, 1.0];
    let mut nt = 1;
    if disc > 0.0 {
        let s = disc.sqrt();
        for t in [(-hb - s) / qa, (-hb + s) / qa] {
            if t > 0.0 && t < 1.0 {
                ts[nt] = t;
                nt += 1;
            }
        }
    }
    ts[nt] = 1.0;
    nt += 1;
    let mut area = 0.0;
    for k in 0..nt - 1 {
        let p = a.lerp(b, ts[k]);
        let q = a.lerp(b, ts[k + 1]);
        let m = a.lerp(b, 0.5 * (ts[k] + ts[k + 1]));
        if m.norm2() <= r2 {
            area += 0.5 * p.cross(q);
        } else {
            area += 0.5 * r2 * p.cross(q).atan2(p.dot(q));
        }
    }
    area
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square(cx: f64, cy: f64, h: f64) -> Poly {
        Poly::quad([
            V2::new(cx - h, cy - h),
            V2::new(cx + h, cy - h),
            V2::new(cx + h, cy + h),
            V2::new(cx - h, cy + h),
        ])
    }

    #[test]
    fn square_inside_disk_keeps_its_area() {
        let p = square(0.1, -0.2, 0.25);
        assert!((p.area_in_disk(5.0) - 0.25).abs() < 1e-14);
    }

    #[test]
    fn disk_inside_square_gives_pi_r2() {
        let p = square(0.0, 0.0, 3.0);
        let a = p.area_in_disk(1.5);
        assert!((a - std::f64::consts::PI * 2.25).abs() < 1e-12, "{a}");
    }

    #[test]
    fn half_disk_by_clipping() {
        let p = square(0.0, 0.0, 3.0).clip(V2::new(1.0, 0.0));
        assert!((p.area() - 18.0).abs() < 1e-12);
        let a = p.area_in_disk(1.0);
        assert!((a - std::f64::consts::FRAC_PI_2).abs() < 1e-12, "{a}");
    }

    #[test]
    fn disk_segment_matches_closed_form() {
        // Square [0.5, 3] x [-3, 3] cut from the unit disk: a circular segment.
        let p = Poly::quad([
            V2::new(0.5, -3.0),
            V2::new(3.0, -3.0),
            V2::new(3.0, 3.0),
            V2::new(0.5, 3.0),
        ]);
        let h: f64 = 0.5;
        let want = h.acos() - h * (1.0 - h * h).sqrt();
        assert!((p.area_in_disk(1.0) - want).abs() < 1e-12);
    }
}
