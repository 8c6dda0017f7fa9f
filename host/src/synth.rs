//! Synthetic frames made the way MARKER.md §3 says a camera makes them:
//! area-sampled reflectance, a per-marker contrast curve applied to reflectance
//! plus Gaussian noise, 8-bit quantisation; plus what real scenes add (clutter,
//! look-alike X crossings and ringless sector disks, uneven light, optical and
//! motion blur, a gamma-encoded output, markers cut by the frame border, and
//! markers tilted in perspective). Deterministic by seed.

use crate::gray::Gray8;
use crate::reference::model::{Contrast, MarkerFrame, Params, Pose, R_MASK, R_RING, R_SECTOR};
use nalgebra::{Matrix3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

/// Uniform ranges the contrast points are drawn from, per marker.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContrastRange {
    /// Range of `Xb`.
    pub xb: (f64, f64),
    /// Range of `Yb`.
    pub yb: (f64, f64),
    /// Range of `Xw`.
    pub xw: (f64, f64),
    /// Range of `Yw`.
    pub yw: (f64, f64),
}

impl ContrastRange {
    /// The Monte Carlo default: black and white points within 0.1 of the ends on
    /// the input side, within 0.2 on the output side (a camera that clips a
    /// little and does not use its full range).
    pub const PROTOCOL: ContrastRange = ContrastRange {
        xb: (0.0, 0.1),
        yb: (0.0, 0.2),
        xw: (0.9, 1.0),
        yw: (0.8, 1.0),
    };

    /// Draw one contrast curve.
    pub fn sample<R: Rng>(&self, rng: &mut R) -> Contrast {
        let u = |rng: &mut R, (a, b): (f64, f64)| if b > a { rng.gen_range(a..b) } else { a };
        Contrast {
            xb: u(rng, self.xb),
            yb: u(rng, self.yb),
            xw: u(rng, self.xw),
            yw: u(rng, self.yw),
        }
    }
}

/// What to draw in a synthetic frame.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneConfig {
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// Markers to place (fewer if they do not fit without overlapping).
    pub markers: usize,
    /// Smallest diameter `sx + sy`, pixels.
    pub d_min: f64,
    /// Largest diameter, pixels.
    pub d_max: f64,
    /// Largest foreshortening: `sy / sx` is drawn from `[1 - aniso, 1]`.
    pub aniso: f64,
    /// Noise standard deviation, before the contrast curve (MARKER.md §3).
    pub sigma: f64,
    /// Contrast point ranges.
    pub contrast: ContrastRange,
    /// Clutter objects in the background (rectangles and bars).
    pub clutter: usize,
    /// Look-alikes: checkerboard X crossings and sector disks without ring.
    pub lookalikes: usize,
    /// Gaussian optical blur, pixels (0: none, the exact area-sampled model).
    pub blur: f64,
    /// Motion blur: the length, pixels, of the straight path the image moves
    /// along during the exposure (0: none), centred on the pose drawn (the
    /// truth is the pose at mid-exposure).
    pub motion_blur: f64,
    /// Direction of the motion blur, radians from the `x` axis towards `y`.
    pub motion_angle: f64,
    /// Illumination falls off by this fraction from one corner to the other.
    pub light_gradient: f64,
    /// Display gamma of the sensor's output encoding: each intensity `I`
    /// becomes `I^(1 / gamma)` after the contrast curve (1: linear, the
    /// MARKER.md model; 2.2 an sRGB-like camera), so the curve the estimator
    /// fits is no longer piecewise linear.
    pub gamma: f64,
    /// Let markers be cut by the frame border.
    pub border_cut: bool,
    /// Largest tilt of a marker's plane out of the image plane, degrees (0:
    /// the affine model of MARKER.md §2). Each marker is then drawn in
    /// perspective through a pinhole camera (see [`PerspectiveMarker`]),
    /// tilted about its own `u` or `v` axis by an angle uniform in `[0,
    /// tilt_deg]`; `aniso` is ignored for it.
    pub tilt_deg: f64,
    /// Focal length of that camera, pixels (principal point at the frame
    /// centre). 600 is a VGA camera of about 56 degrees horizontal view.
    pub focal_px: f64,
    /// A specular highlight on every marker (0: none): a Gaussian spot of
    /// light added to the reflectance, peak `highlight` (on the coverage
    /// scale: 0.3 is 30 % of the black-to-white step), standard deviation
    /// 0.2 of the mask radius (`0.26 s`, `s` the mean semi-axis), centred
    /// `0.52 s` from the marker's centre in a random direction (on the
    /// sectors near the ring). Added before the blur and the noise, as the
    /// light a glossy print reflects; the contrast curve clips it where it
    /// lands on white.
    pub highlight: f64,
    /// Random seed: the same seed gives the same frame, bit for bit.
    pub seed: u64,
}

impl Default for SceneConfig {
    fn default() -> Self {
        SceneConfig {
            width: 640,
            height: 480,
            markers: 8,
            d_min: 24.0,
            d_max: 48.0,
            aniso: 0.0,
            sigma: 0.05,
            contrast: ContrastRange::PROTOCOL,
            clutter: 0,
            lookalikes: 0,
            blur: 0.0,
            motion_blur: 0.0,
            motion_angle: 0.0,
            light_gradient: 0.0,
            gamma: 1.0,
            border_cut: false,
            tilt_deg: 0.0,
            focal_px: 600.0,
            highlight: 0.0,
            seed: 1,
        }
    }
}

/// A rendered frame with its ground truth.
#[derive(Debug, Clone)]
pub struct Scene {
    /// The 8-bit frame.
    pub image: Gray8,
    /// The markers drawn, in placement order.
    pub truth: Vec<Params>,
}

/// Draw a random marker pose and contrast per the configuration, centred at `(x, y)`.
pub fn random_marker<R: Rng>(rng: &mut R, cfg: &SceneConfig, x: f64, y: f64) -> Params {
    let d = if cfg.d_max > cfg.d_min {
        rng.gen_range(cfg.d_min..cfg.d_max)
    } else {
        cfg.d_min
    };
    let ratio = if cfg.aniso > 0.0 {
        rng.gen_range(1.0 - cfg.aniso..=1.0)
    } else {
        1.0
    };
    let sx = d / (1.0 + ratio);
    Params {
        pose: Pose {
            x,
            y,
            theta: rng.gen_range(0.0..std::f64::consts::PI),
            sx,
            sy: d - sx,
        },
        contrast: cfg.contrast.sample(rng),
    }
}

/// Render a scene.
pub fn render(cfg: &SceneConfig) -> Scene {
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let (w, h) = (cfg.width, cfg.height);
    let mut truth = place_markers(&mut rng, cfg);
    let mut refl = background(&mut rng, cfg, &truth);
    // Owner of each pixel: the marker whose contrast curve the camera applies there.
    let mut owner: Vec<Option<usize>> = vec![None; w * h];
    if cfg.tilt_deg > 0.0 {
        // Tilts from a stream of their own: the frame is otherwise the
        // affine scene of the same seed.
        let mut trng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x7111_7111_7111_7111);
        for (k, p) in truth.iter_mut().enumerate() {
            let tilt = trng.gen_range(0.0..=cfg.tilt_deg).to_radians();
            let about_u = trng.gen_bool(0.5);
            let tilt = if trng.gen_bool(0.5) { tilt } else { -tilt };
            let (cx, cy) = (0.5 * (w as f64 - 1.0), 0.5 * (h as f64 - 1.0));
            let m = PerspectiveMarker::new(
                &Pose {
                    sx: 0.5 * (p.pose.sx + p.pose.sy),
                    sy: 0.5 * (p.pose.sx + p.pose.sy),
                    ..p.pose
                },
                tilt,
                about_u,
                cfg.focal_px,
                (cx, cy),
            );
            m.paint(&mut refl, &mut owner, w, h, k);
            p.pose = m.affine_pose();
        }
    } else {
        for (k, p) in truth.iter().enumerate() {
            paint_marker(&mut refl, &mut owner, w, h, &p.pose, k);
        }
    }
    if cfg.highlight != 0.0 {
        // Directions from a stream of their own: the frame is otherwise the
        // scene of the same seed.
        let mut hrng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x5bec_5bec_5bec_5bec);
        for p in &truth {
            let phi: f64 = hrng.gen_range(0.0..std::f64::consts::TAU);
            add_highlight(&mut refl, w, h, &p.pose, phi, cfg.highlight);
        }
    }
    if cfg.blur > 0.0 {
        refl = gaussian_blur(&refl, w, h, cfg.blur);
    }
    if cfg.motion_blur > 0.0 {
        refl = motion_blur(&refl, w, h, cfg.motion_blur, cfg.motion_angle);
    }
    if cfg.light_gradient != 0.0 {
        let diag = ((w * w + h * h) as f64).sqrt();
        for j in 0..h {
            for i in 0..w {
                let t = (i as f64 * w as f64 + j as f64 * h as f64) / (diag * diag);
                refl[j * w + i] *= 1.0 - cfg.light_gradient * t;
            }
        }
    }
    let mut data = vec![0u8; w * h];
    for (k, v) in data.iter_mut().enumerate() {
        let n: f64 = StandardNormal.sample(&mut rng);
        let c = owner[k].map_or(Contrast::IDENTITY, |o| truth[o].contrast);
        let i = c.apply(refl[k] + cfg.sigma * n);
        *v = quantise(if cfg.gamma == 1.0 {
            i
        } else {
            i.clamp(0.0, 1.0).powf(1.0 / cfg.gamma)
        });
    }
    Scene {
        image: Gray8 {
            width: w,
            height: h,
            data,
        },
        truth,
    }
}

/// Add [`SceneConfig::highlight`]'s spot of peak `peak` to `refl` for the
/// marker at `pose`, in direction `phi` (radians) from its centre.
fn add_highlight(refl: &mut [f64], w: usize, h: usize, pose: &Pose, phi: f64, peak: f64) {
    let s = 0.5 * (pose.sx + pose.sy);
    let (cx, cy) = (pose.x + 0.52 * s * phi.cos(), pose.y + 0.52 * s * phi.sin());
    let sd = 0.2 * 1.3 * s;
    let reach = 4.0 * sd;
    let (i0, i1) = ((cx - reach).floor().max(0.0), (cx + reach).ceil());
    let (j0, j1) = ((cy - reach).floor().max(0.0), (cy + reach).ceil());
    for j in (j0 as usize)..(j1 as usize).min(h) {
        for i in (i0 as usize)..(i1 as usize).min(w) {
            let d2 = (i as f64 - cx).powi(2) + (j as f64 - cy).powi(2);
            refl[j * w + i] += peak * (-d2 / (2.0 * sd * sd)).exp();
        }
    }
}

/// The one-marker benchmark's window (`tools/benches`, `one marker`): a
/// marker of diameter `d` centred at `(37.3, 36.8)` in a 75x75 window, its
/// angle in `[0, 3.1)` rad and its contrast from [`ContrastRange::PROTOCOL`]
/// drawn by a generator seeded with `d` (truncated), noise `sigma`.
pub fn single_window(d: f64, sigma: f64) -> (Params, Gray8) {
    let mut rng = ChaCha8Rng::seed_from_u64(d as u64);
    let truth = Params {
        pose: Pose {
            x: 37.3,
            y: 36.8,
            theta: rng.gen_range(0.0..3.1),
            sx: 0.5 * d,
            sy: 0.5 * d,
        },
        contrast: ContrastRange::PROTOCOL.sample(&mut rng),
    };
    let img = render_single(&mut rng, &truth, 75, 75, sigma);
    (truth, img)
}

/// Render one marker with the given parameters on a white background, the
/// Monte Carlo case: `I = C(m + n)` on every pixel, 8-bit.
pub fn render_single<R: Rng>(
    rng: &mut R,
    params: &Params,
    width: usize,
    height: usize,
    sigma: f64,
) -> Gray8 {
    let mut refl = vec![1.0; width * height];
    let mut owner = vec![None; width * height];
    paint_marker(&mut refl, &mut owner, width, height, &params.pose, 0);
    let data = refl
        .iter()
        .map(|&m| {
            let n: f64 = StandardNormal.sample(rng);
            quantise(params.contrast.apply(m + sigma * n))
        })
        .collect();
    Gray8 {
        width,
        height,
        data,
    }
}

/// Render the given markers on a uniform background of reflectance
/// `background`: `I = C(m + n)` with each marker's contrast curve on the
/// pixels it touches, the identity elsewhere, 8-bit. Markers later in the
/// list are painted over earlier ones. The synthetic video source draws its
/// moving markers with this.
pub fn render_markers<R: Rng>(
    rng: &mut R,
    markers: &[Params],
    width: usize,
    height: usize,
    background: f64,
    sigma: f64,
) -> Gray8 {
    let mut refl = vec![background; width * height];
    let mut owner = vec![None; width * height];
    for (k, p) in markers.iter().enumerate() {
        paint_marker(&mut refl, &mut owner, width, height, &p.pose, k);
    }
    let data = refl
        .iter()
        .zip(&owner)
        .map(|(&m, o)| {
            let n: f64 = StandardNormal.sample(rng);
            let c = o.map_or(Contrast::IDENTITY, |o: usize| markers[o].contrast);
            quantise(c.apply(m + sigma * n))
        })
        .collect();
    Gray8 {
        width,
        height,
        data,
    }
}

/// `round(255 v)` clamped to `0..=255` (MARKER.md §3).
pub fn quantise(v: f64) -> u8 {
    (255.0 * v).round().clamp(0.0, 255.0) as u8
}

fn paint_marker(
    refl: &mut [f64],
    owner: &mut [Option<usize>],
    w: usize,
    h: usize,
    pose: &Pose,
    k: usize,
) {
    let f = MarkerFrame::new(pose);
    let (i0, i1, j0, j1) = crate::reference::model::pixel_bounds(pose, R_MASK, w, h);
    for j in j0..=j1 {
        for i in i0..=i1 {
            let c = f.coverage(i as f64, j as f64);
            if c.mask > 0.0 {
                let at = j as usize * w + i as usize;
                refl[at] = c.white + (1.0 - c.mask) * refl[at];
                owner[at] = Some(k);
            }
        }
    }
}

/// A marker seen in perspective: a plane at depth `f / s` (so that it would
/// image with semi-axes `s` untilted), turned out of the image plane by
/// `tilt` radians about its `u` or `v` axis, through a pinhole camera of
/// focal length `f` pixels and principal point `c`. The centre projects
/// exactly to the pose's `(x, y)`: the truth the estimator's position is
/// scored against (MARKER.md §2). The ring images as an ellipse whose
/// centre is not that point, and the sector lines no longer cross at
/// right angles: the affine model's mismatch, which this measures.
#[derive(Debug, Clone, Copy)]
pub struct PerspectiveMarker {
    /// Image from marker plane: `(x w, y w, w) = H (U, V, 1)`, `(U, V)` in
    /// units of the outer ring's radius.
    h: Matrix3<f64>,
    /// Its inverse.
    h_inv: Matrix3<f64>,
}

impl PerspectiveMarker {
    /// The marker whose untilted image is `pose` (round: `sx = sy`), tilted
    /// by `tilt` radians about its `u` axis (`about_u`) or `v` axis.
    pub fn new(pose: &Pose, tilt: f64, about_u: bool, f: f64, c: (f64, f64)) -> Self {
        let z = f / pose.sx.max(1e-9);
        let centre = Vector3::new((pose.x - c.0) / f * z, (pose.y - c.1) / f * z, z);
        let (ct, st) = (pose.theta.cos(), pose.theta.sin());
        let (eu, ev) = (Vector3::new(ct, st, 0.0), Vector3::new(-st, ct, 0.0));
        let n = Vector3::new(0.0, 0.0, 1.0);
        let (eu, ev) = if about_u {
            (eu, ev * tilt.cos() + n * tilt.sin())
        } else {
            (eu * tilt.cos() - n * tilt.sin(), ev)
        };
        let k = Matrix3::new(f, 0.0, c.0, 0.0, f, c.1, 0.0, 0.0, 1.0);
        let h = k * Matrix3::from_columns(&[eu, ev, centre]);
        let h_inv = h.try_inverse().unwrap_or_else(Matrix3::identity);
        PerspectiveMarker { h, h_inv }
    }

    /// The image of marker-plane point `(u, v)`.
    pub fn project(&self, u: f64, v: f64) -> (f64, f64) {
        let p = self.h * Vector3::new(u, v, 1.0);
        (p.x / p.z, p.y / p.z)
    }

    /// The marker-plane point imaged at `(x, y)`.
    pub fn unproject(&self, x: f64, y: f64) -> (f64, f64) {
        let p = self.h_inv * Vector3::new(x, y, 1.0);
        (p.x / p.z, p.y / p.z)
    }

    /// The affine pose that best stands for it: the centre's image, and from
    /// the images `a_u`, `a_v` of the `u` and `v` unit vectors there (the
    /// projection's derivative at the centre) `sx = |a_u|`, `sy = |a_v|`
    /// and `theta` halfway between the direction of `a_u` and that of `a_v`
    /// turned back by 90 degrees. Exact for the position. Off the optical
    /// axis a tilt shears the axes' images (up to about 25 degrees at 35
    /// degrees of tilt in a corner of a VGA frame at `f = 600`), which the
    /// orthogonal axes of the model cannot follow: `theta`, `sx`, `sy` are
    /// the first-order truth, and a rotation error of the order of the
    /// shear is the model's, not the estimator's. (The ring ellipse's own
    /// axes are no better a truth: near-round, their direction is
    /// arbitrary, and the estimators follow the sector lines.)
    pub fn affine_pose(&self) -> Pose {
        let (x, y) = self.project(0.0, 0.0);
        let e = 1e-6;
        let d = |u: f64, v: f64| {
            let (a, b) = self.project(u * e, v * e);
            let (c, d) = self.project(-u * e, -v * e);
            ((a - c) / (2.0 * e), (b - d) / (2.0 * e))
        };
        let (au, av) = (d(1.0, 0.0), d(0.0, 1.0));
        let (pi, half) = (std::f64::consts::PI, std::f64::consts::FRAC_PI_2);
        let alpha = au.1.atan2(au.0);
        // The shear: a_v's direction less a_u's less 90 degrees, folded
        // into [-90, 90) degrees.
        let shear = (av.1.atan2(av.0) - alpha).rem_euclid(pi) - half;
        Pose {
            x,
            y,
            theta: (alpha + 0.5 * shear).rem_euclid(pi),
            sx: au.0.hypot(au.1),
            sy: av.0.hypot(av.1),
        }
    }

    /// Paint it, supersampled 8x8 per pixel, as [`paint_marker`] paints an
    /// affine one (the marker's share of each pixel replaces the
    /// background's).
    fn paint(&self, refl: &mut [f64], owner: &mut [Option<usize>], w: usize, h: usize, k: usize) {
        const SS: usize = 8;
        // The mask's image bounds, from its boundary circle.
        let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for a in 0..256 {
            let t = a as f64 * std::f64::consts::TAU / 256.0;
            let (x, y) = self.project(R_MASK * t.cos(), R_MASK * t.sin());
            (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
        }
        let clampi = |v: f64, n: usize| (v.max(0.0) as usize).min(n.saturating_sub(1));
        let (i0, i1) = (clampi(x0 - 1.0, w), clampi(x1 + 2.0, w));
        let (j0, j1) = (clampi(y0 - 1.0, h), clampi(y1 + 2.0, h));
        for j in j0..=j1 {
            for i in i0..=i1 {
                let (mut white, mut inside) = (0usize, 0usize);
                for sj in 0..SS {
                    for si in 0..SS {
                        let x = i as f64 - 0.5 + (si as f64 + 0.5) / SS as f64;
                        let y = j as f64 - 0.5 + (sj as f64 + 0.5) / SS as f64;
                        let (u, v) = self.unproject(x, y);
                        let rho = u.hypot(v);
                        if rho >= R_MASK {
                            continue;
                        }
                        inside += 1;
                        let lit = if rho < R_SECTOR {
                            u * v > 0.0
                        } else {
                            rho >= R_RING
                        };
                        white += usize::from(lit);
                    }
                }
                if inside > 0 {
                    let n = (SS * SS) as f64;
                    let at = j * w + i;
                    refl[at] = white as f64 / n + (1.0 - inside as f64 / n) * refl[at];
                    owner[at] = Some(k);
                }
            }
        }
    }
}

fn place_markers<R: Rng>(rng: &mut R, cfg: &SceneConfig) -> Vec<Params> {
    let mut out: Vec<Params> = Vec::new();
    let (w, h) = (cfg.width as f64, cfg.height as f64);
    for _ in 0..cfg.markers * 200 {
        if out.len() >= cfg.markers {
            break;
        }
        let (x, y) = (rng.gen_range(-0.5..w - 0.5), rng.gen_range(-0.5..h - 0.5));
        let p = random_marker(rng, cfg, x, y);
        let r = R_MASK * p.pose.sx.max(p.pose.sy);
        let inside = x - r > 1.0 && y - r > 1.0 && x + r < w - 2.0 && y + r < h - 2.0;
        if !cfg.border_cut && !inside {
            continue;
        }
        let clear = out.iter().all(|q| {
            let rq = R_MASK * q.pose.sx.max(q.pose.sy);
            (q.pose.x - x).hypot(q.pose.y - y) > r + rq + 2.0
        });
        if clear {
            out.push(p);
        }
    }
    out
}

/// Background reflectance: a grey level, clutter rectangles and bars, and
/// look-alikes kept clear of the markers. Supersampled 4x4 per pixel.
fn background<R: Rng>(rng: &mut R, cfg: &SceneConfig, markers: &[Params]) -> Vec<f64> {
    #[derive(Clone, Copy)]
    enum Shape {
        Rect {
            cx: f64,
            cy: f64,
            hw: f64,
            hh: f64,
            c: f64,
            s: f64,
            v: f64,
        },
        Checker {
            cx: f64,
            cy: f64,
            r: f64,
            c: f64,
            s: f64,
            lo: f64,
            hi: f64,
        },
        SectorDisk {
            cx: f64,
            cy: f64,
            r: f64,
            c: f64,
            s: f64,
            lo: f64,
            hi: f64,
        },
    }
    let (w, h) = (cfg.width, cfg.height);
    let base = rng.gen_range(0.35..0.75);
    let mut shapes = Vec::new();
    for _ in 0..cfg.clutter {
        let ang: f64 = rng.gen_range(0.0..std::f64::consts::PI);
        let bar = rng.gen_bool(0.4);
        let (hw, hh) = if bar {
            (rng.gen_range(20.0..200.0), rng.gen_range(1.0..4.0))
        } else {
            (rng.gen_range(5.0..60.0), rng.gen_range(5.0..60.0))
        };
        shapes.push(Shape::Rect {
            cx: rng.gen_range(0.0..w as f64),
            cy: rng.gen_range(0.0..h as f64),
            hw,
            hh,
            c: ang.cos(),
            s: ang.sin(),
            v: rng.gen_range(0.0..1.0),
        });
    }
    let mut placed = 0;
    for _ in 0..cfg.lookalikes * 200 {
        if placed >= cfg.lookalikes {
            break;
        }
        let r = rng.gen_range(cfg.d_min * 0.5..cfg.d_max * 0.6);
        let (cx, cy) = (
            rng.gen_range(r..w as f64 - r),
            rng.gen_range(r..h as f64 - r),
        );
        let clear = markers.iter().all(|m| {
            (m.pose.x - cx).hypot(m.pose.y - cy) > r + R_MASK * m.pose.sx.max(m.pose.sy) + 2.0
        });
        if !clear {
            continue;
        }
        let ang: f64 = rng.gen_range(0.0..std::f64::consts::PI);
        let (lo, hi) = (rng.gen_range(0.0..0.3), rng.gen_range(0.7..1.0));
        let shape = if placed % 2 == 0 {
            Shape::Checker {
                cx,
                cy,
                r,
                c: ang.cos(),
                s: ang.sin(),
                lo,
                hi,
            }
        } else {
            Shape::SectorDisk {
                cx,
                cy,
                r,
                c: ang.cos(),
                s: ang.sin(),
                lo,
                hi,
            }
        };
        shapes.push(shape);
        placed += 1;
    }
    let value = |px: f64, py: f64| -> f64 {
        let mut v = base;
        for s in &shapes {
            match *s {
                Shape::Rect {
                    cx,
                    cy,
                    hw,
                    hh,
                    c,
                    s,
                    v: val,
                } => {
                    let (dx, dy) = (px - cx, py - cy);
                    let (u, t) = (c * dx + s * dy, -s * dx + c * dy);
                    if u.abs() < hw && t.abs() < hh {
                        v = val;
                    }
                }
                Shape::Checker {
                    cx,
                    cy,
                    r,
                    c,
                    s,
                    lo,
                    hi,
                } => {
                    // A 2x2 checkerboard square: an X crossing with no ring.
                    let (dx, dy) = (px - cx, py - cy);
                    let (u, t) = (c * dx + s * dy, -s * dx + c * dy);
                    if u.abs() < r && t.abs() < r {
                        v = if u * t > 0.0 { hi } else { lo };
                    }
                }
                Shape::SectorDisk {
                    cx,
                    cy,
                    r,
                    c,
                    s,
                    lo,
                    hi,
                } => {
                    let (dx, dy) = (px - cx, py - cy);
                    let (u, t) = (c * dx + s * dy, -s * dx + c * dy);
                    if u * u + t * t < r * r {
                        v = if u * t > 0.0 { hi } else { lo };
                    }
                }
            }
        }
        v
    };
    let mut out = vec![0.0; w * h];
    const SS: usize = 4;
    for j in 0..h {
        for i in 0..w {
            let mut acc = 0.0;
            for a in 0..SS {
                for b in 0..SS {
                    let px = i as f64 - 0.5 + (a as f64 + 0.5) / SS as f64;
                    let py = j as f64 - 0.5 + (b as f64 + 0.5) / SS as f64;
                    acc += value(px, py);
                }
            }
            out[j * w + i] = acc / (SS * SS) as f64;
        }
    }
    out
}

/// Linear motion blur with clamped edges: each pixel is the mean of the
/// image over a segment of `length` pixels through its centre in direction
/// `angle` (radians from `x` towards `y`), sampled at `ceil(length) * 4 + 1`
/// evenly spaced points with bilinear interpolation. `length <= 0` copies
/// the image.
pub fn motion_blur(src: &[f64], w: usize, h: usize, length: f64, angle: f64) -> Vec<f64> {
    if length.is_nan() || length <= 0.0 || w == 0 || h == 0 {
        return src.to_vec();
    }
    let n = (length.ceil() as usize) * 4 + 1;
    let (c, s) = (angle.cos(), angle.sin());
    let at = |x: f64, y: f64| {
        let x = x.clamp(0.0, (w - 1) as f64);
        let y = y.clamp(0.0, (h - 1) as f64);
        let (i0, j0) = (x.floor() as usize, y.floor() as usize);
        let (i1, j1) = ((i0 + 1).min(w - 1), (j0 + 1).min(h - 1));
        let (fx, fy) = (x - i0 as f64, y - j0 as f64);
        let row = |j: usize| src[j * w + i0] * (1.0 - fx) + src[j * w + i1] * fx;
        row(j0) * (1.0 - fy) + row(j1) * fy
    };
    let mut out = vec![0.0; w * h];
    for j in 0..h {
        for i in 0..w {
            let mut acc = 0.0;
            for k in 0..n {
                let t = length * (k as f64 / (n - 1) as f64 - 0.5);
                acc += at(i as f64 + t * c, j as f64 + t * s);
            }
            out[j * w + i] = acc / n as f64;
        }
    }
    out
}

/// Separable Gaussian blur with clamped edges.
pub fn gaussian_blur(src: &[f64], w: usize, h: usize, sigma: f64) -> Vec<f64> {
    let rad = (3.0 * sigma).ceil() as i64;
    let mut k: Vec<f64> = (-rad..=rad)
        .map(|t| (-(t * t) as f64 / (2.0 * sigma * sigma)).exp())
        .collect();
    let sum: f64 = k.iter().sum();
    k.iter_mut().for_each(|v| *v /= sum);
    let mut tmp = vec![0.0; w * h];
    for j in 0..h {
        for i in 0..w {
            let mut acc = 0.0;
            for (t, kv) in (-rad..=rad).zip(&k) {
                let ii = (i as i64 + t).clamp(0, w as i64 - 1) as usize;
                acc += kv * src[j * w + ii];
            }
            tmp[j * w + i] = acc;
        }
    }
    let mut out = vec![0.0; w * h];
    for j in 0..h {
        for i in 0..w {
            let mut acc = 0.0;
            for (t, kv) in (-rad..=rad).zip(&k) {
                let jj = (j as i64 + t).clamp(0, h as i64 - 1) as usize;
                acc += kv * tmp[jj * w + i];
            }
            out[j * w + i] = acc;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_bits() {
        let cfg = SceneConfig {
            width: 160,
            height: 120,
            markers: 3,
            clutter: 5,
            lookalikes: 2,
            ..SceneConfig::default()
        };
        let a = render(&cfg);
        let b = render(&cfg);
        assert_eq!(a.image, b.image);
        assert_eq!(a.truth, b.truth);
        let c = render(&SceneConfig { seed: 2, ..cfg });
        assert_ne!(a.image, c.image);
    }

    #[test]
    fn noise_free_marker_pixels_follow_the_contrast_curve() {
        let cfg = SceneConfig {
            width: 100,
            height: 100,
            markers: 1,
            sigma: 0.0,
            ..SceneConfig::default()
        };
        let s = render(&cfg);
        let p = s.truth[0];
        let f = MarkerFrame::new(&p.pose);
        // Every pixel fully inside the mask is exactly C(white coverage), 8-bit.
        let mut checked = 0;
        for j in 0..100 {
            for i in 0..100 {
                let c = f.coverage(i as f64, j as f64);
                if c.inside {
                    let want = quantise(p.contrast.apply(c.white));
                    assert_eq!(s.image.data[j * 100 + i], want);
                    checked += 1;
                }
            }
        }
        assert!(checked > 300);
    }

    #[test]
    fn markers_do_not_overlap_and_stay_inside_without_border_cut() {
        let cfg = SceneConfig {
            markers: 12,
            ..SceneConfig::default()
        };
        let s = render(&cfg);
        assert!(s.truth.len() >= 8);
        for (a, p) in s.truth.iter().enumerate() {
            let r = R_MASK * p.pose.sx.max(p.pose.sy);
            assert!(p.pose.x - r > 0.0 && p.pose.x + r < 640.0);
            for q in &s.truth[a + 1..] {
                let rq = R_MASK * q.pose.sx.max(q.pose.sy);
                assert!((p.pose.x - q.pose.x).hypot(p.pose.y - q.pose.y) > r + rq);
            }
        }
    }
    #[test]
    fn motion_blur_averages_along_its_direction_only() {
        let (w, h) = (40, 30);
        // Vertical stripes (constant along y): a blur along y leaves them.
        let stripes: Vec<f64> = (0..w * h).map(|k| ((k % w) / 4 % 2) as f64).collect();
        let along = motion_blur(&stripes, w, h, 6.0, std::f64::consts::FRAC_PI_2);
        assert!(along
            .iter()
            .zip(&stripes)
            .all(|(a, b)| (a - b).abs() < 1e-12));
        // Across them (along x), an interior step of 4 px stripes under a
        // 6 px blur: every value between the stripes' levels, contrast lost.
        let across = motion_blur(&stripes, w, h, 6.0, 0.0);
        assert!(across.iter().all(|&v| (-1e-12..=1.0 + 1e-12).contains(&v)));
        let row = &across[15 * w + 8..15 * w + 32];
        let (lo, hi) = row
            .iter()
            .fold((1.0f64, 0.0f64), |(l, u), &v| (l.min(v), u.max(v)));
        assert!(hi - lo < 0.6, "{lo} {hi}");
        // The mean is kept away from the clamped edges (a centred kernel).
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        assert!((mean(row) - mean(&stripes[15 * w + 8..15 * w + 32])).abs() < 0.05);
        // Length 0 copies; a point spreads to a segment symmetric about it.
        assert_eq!(motion_blur(&stripes, w, h, 0.0, 1.0), stripes);
        let mut dot = vec![0.0; w * h];
        dot[15 * w + 20] = 1.0;
        let b = motion_blur(&dot, w, h, 8.0, 0.3);
        let (mut sx, mut sy, mut sum) = (0.0, 0.0, 0.0);
        for j in 0..h {
            for i in 0..w {
                let v = b[j * w + i];
                sx += v * i as f64;
                sy += v * j as f64;
                sum += v;
            }
        }
        assert!((sum - 1.0).abs() < 1e-9, "{sum}");
        assert!((sx / sum - 20.0).abs() < 1e-9 && (sy / sum - 15.0).abs() < 1e-9);
    }

    #[test]
    fn a_highlight_brightens_its_spot_and_nothing_far_from_it() {
        let cfg = SceneConfig {
            width: 160,
            height: 120,
            markers: 2,
            sigma: 0.0,
            ..SceneConfig::default()
        };
        let plain = render(&cfg);
        let lit = render(&SceneConfig {
            highlight: 0.3,
            ..cfg
        });
        assert_eq!(plain.truth, lit.truth);
        let (w, mut brighter) = (cfg.width, 0);
        for (k, (&a, &b)) in plain.image.data.iter().zip(&lit.image.data).enumerate() {
            let (i, j) = ((k % w) as f64, (k / w) as f64);
            // Beyond 0.52 s + 4 sd = 1.56 s of every centre the spots add
            // less than 0.3 exp(-8) (no level).
            let far = plain.truth.iter().all(|t| {
                let s = 0.5 * (t.pose.sx + t.pose.sy);
                (i - t.pose.x).hypot(j - t.pose.y) > 1.6 * s
            });
            if far {
                assert_eq!(a, b, "pixel {i}, {j}");
            } else {
                // Light only adds.
                assert!(b >= a, "pixel {i}, {j}: {a} -> {b}");
                brighter += usize::from(b > a);
            }
        }
        // Each spot (sd 0.26 s) brightens the sectors it lands on.
        assert!(brighter > 50, "{brighter}");
    }

    #[test]
    fn gamma_brightens_mid_tones_and_keeps_the_ends() {
        let cfg = SceneConfig {
            width: 120,
            height: 90,
            markers: 1,
            sigma: 0.0,
            ..SceneConfig::default()
        };
        let lin = render(&cfg);
        let enc = render(&SceneConfig { gamma: 2.2, ..cfg });
        assert_eq!(lin.truth, enc.truth);
        let mut mids = 0;
        for (&a, &b) in lin.image.data.iter().zip(&enc.image.data) {
            match a {
                0 | 255 => assert_eq!(a, b),
                // Above the darkest levels (where the encoding's slope
                // magnifies the linear value's rounding), within one level
                // of encoding the 8-bit linear value, and brighter.
                20.. => {
                    let want = quantise((f64::from(a) / 255.0).powf(1.0 / 2.2));
                    assert!(want.abs_diff(b) <= 1, "{a} -> {b}, want {want}");
                    if a < 235 {
                        mids += 1;
                        assert!(b > a, "{a} -> {b}");
                    }
                }
                _ => assert!(b >= a, "{a} -> {b}"),
            }
        }
        assert!(mids > 0);
    }
    #[test]
    fn a_marker_in_perspective_is_the_affine_one_untilted_and_foreshortened_by_the_tilt() {
        let pose = Pose {
            x: 60.3,
            y: 50.7,
            theta: 0.4,
            sx: 18.0,
            sy: 18.0,
        };
        let (w, h) = (120, 100);
        let c = (0.5 * (w as f64 - 1.0), 0.5 * (h as f64 - 1.0));
        // Untilted: the affine model, to the 8x8 supersampling.
        let m = PerspectiveMarker::new(&pose, 0.0, true, 600.0, c);
        let a = m.affine_pose();
        assert!((a.x - pose.x).abs() < 1e-9 && (a.y - pose.y).abs() < 1e-9);
        assert!((a.sx - 18.0).abs() < 1e-6 && (a.sy - 18.0).abs() < 1e-6);
        assert!((a.theta - 0.4).abs() < 1e-9);
        let (mut persp, mut affine) = (vec![0.5; w * h], vec![0.5; w * h]);
        let (mut o1, mut o2) = (vec![None; w * h], vec![None; w * h]);
        m.paint(&mut persp, &mut o1, w, h, 0);
        paint_marker(&mut affine, &mut o2, w, h, &pose, 0);
        let diff: Vec<f64> = persp
            .iter()
            .zip(&affine)
            .map(|(p, q)| (p - q).abs())
            .collect();
        let mean = diff.iter().sum::<f64>() / diff.len() as f64;
        let max = diff.iter().copied().fold(0.0, f64::max);
        assert!(mean < 2e-3 && max < 0.1, "mean {mean}, max {max}");
        // Tilted 30 degrees about u: v foreshortened by cos 30 (to first
        // order, off the optical axis by about 10 px), the centre still at
        // the pose's point, the ring's image centred elsewhere.
        for about_u in [true, false] {
            let t = 30f64.to_radians();
            let m = PerspectiveMarker::new(&pose, t, about_u, 600.0, c);
            let a = m.affine_pose();
            assert!((a.x - pose.x).abs() < 1e-9 && (a.y - pose.y).abs() < 1e-9);
            let ratio = if about_u { a.sy / a.sx } else { a.sx / a.sy };
            assert!((ratio - t.cos()).abs() < 0.01, "{ratio}");
            // The ring's image: its extreme points along the tilted axis.
            let (p, q) = if about_u {
                (m.project(0.0, 1.0), m.project(0.0, -1.0))
            } else {
                (m.project(1.0, 0.0), m.project(-1.0, 0.0))
            };
            let off = (0.5 * (p.0 + q.0) - pose.x).hypot(0.5 * (p.1 + q.1) - pose.y);
            // MARKER.md §2: 0.2-0.5 px at 20-35 degrees; here (36 px at
            // f = 600) 0.23: f cos t sin t / (z^2 - sin^2 t), z = f / s.
            assert!((0.1..0.6).contains(&off), "ring centre off by {off} px");
        }
    }
}
