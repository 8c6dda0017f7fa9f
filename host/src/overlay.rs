//! Overlays: marker poses drawn on an RGB copy of a frame, saved as PNG, to see
//! at a glance what the estimator found (and, for synthetic frames, what it
//! should have found).
//!
//! Each pose is drawn with the model of MARKER.md §2, `p = c + R(theta) diag(sx, sy) q`
//! (`y` grows down): a cross at the centre, the `u` half-axis `q = (1, 0)` and
//! the `v` half-axis `q = (0, 1)` in two colours, the outer ring `|q| = 1`, and
//! the fit mask `|q| = 1.3` dashed, and (for estimates) the fit residual `l2`
//! written beside the mask in a 3x5-pixel digit font. Drawing is clipped to the image: poses
//! partly or wholly outside it, huge or not finite, never panic and cost a
//! bounded amount of work.

use crate::gray::Gray8;
use crate::reference::model::{Pose, R_MASK, R_RING};
use image::{Rgb, RgbImage};
use std::path::{Path, PathBuf};

/// Why an overlay could not be made or saved.
#[derive(Debug, thiserror::Error)]
pub enum OverlayError {
    /// The frame is larger than an image buffer can hold.
    #[error("frame {width}x{height} is too large for an overlay image")]
    TooLarge {
        /// Columns.
        width: usize,
        /// Rows.
        height: usize,
    },
    /// Encoding or writing the PNG failed.
    #[error("{path}: cannot write {width}x{height} PNG overlay: {source}")]
    Write {
        /// The file.
        path: PathBuf,
        /// Columns.
        width: u32,
        /// Rows.
        height: u32,
        /// The underlying error.
        source: image::ImageError,
    },
}

/// The colours one pose is drawn in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PoseStyle {
    /// Centre cross.
    pub centre: Rgb<u8>,
    /// The `u` half-axis, length `sx`, at angle `theta`.
    pub u_axis: Rgb<u8>,
    /// The `v` half-axis, length `sy`, at `theta + 90` degrees.
    pub v_axis: Rgb<u8>,
    /// The outer ring ellipse (`|q| = 1`).
    pub ring: Rgb<u8>,
    /// The mask ellipse (`|q| = 1.3`), dashed; not drawn when `None`.
    pub mask: Option<Rgb<u8>>,
}

impl PoseStyle {
    /// Estimated poses: yellow centre, red `u`, blue `v`, green ring, dark green dashed mask.
    pub const DETECTED: PoseStyle = PoseStyle {
        centre: Rgb([255, 255, 0]),
        u_axis: Rgb([255, 0, 0]),
        v_axis: Rgb([0, 96, 255]),
        ring: Rgb([0, 230, 0]),
        mask: Some(Rgb([0, 140, 0])),
    };
    /// True poses (synthetic frames): all magenta, no mask, drawn under the estimates.
    pub const TRUTH: PoseStyle = PoseStyle {
        centre: Rgb([255, 0, 255]),
        u_axis: Rgb([255, 0, 255]),
        v_axis: Rgb([255, 0, 255]),
        ring: Rgb([255, 0, 255]),
        mask: None,
    };
}

/// Half the length of each arm of the centre cross, pixels.
pub const CROSS_HALF: f64 = 3.0;

/// Ellipses are drawn as polygons whose sides are about this long, pixels
/// (on a 12 px radius the chord strays 0.1 px from the curve).
const SEGMENT_PX: f64 = 3.0;
/// Fewest polygon sides per ellipse (small ellipses stay round).
const MIN_SEGMENTS: usize = 24;
/// Most polygon sides per ellipse: the work bound for huge ellipses.
const MAX_SEGMENTS: usize = 4096;

/// The frame as RGB (grey in all three channels).
///
/// # Errors
/// [`OverlayError::TooLarge`] when a side does not fit a `u32`. Samples missing
/// from a malformed frame (`data` shorter than `width * height`) read as black.
pub fn to_rgb(frame: &Gray8) -> Result<RgbImage, OverlayError> {
    let too_large = || OverlayError::TooLarge {
        width: frame.width,
        height: frame.height,
    };
    let w = u32::try_from(frame.width).map_err(|_| too_large())?;
    let h = u32::try_from(frame.height).map_err(|_| too_large())?;
    // RgbImage sizes its buffer as 3 * w * h in usize; refuse what would overflow.
    frame
        .width
        .checked_mul(frame.height)
        .and_then(|n| n.checked_mul(3))
        .ok_or_else(too_large)?;
    Ok(RgbImage::from_fn(w, h, |x, y| {
        let v = frame.get(i64::from(x), i64::from(y)).unwrap_or(0);
        Rgb([v, v, v])
    }))
}

/// Set pixel `(x, y)` when it lies in the image.
pub fn put(img: &mut RgbImage, x: i64, y: i64, c: Rgb<u8>) {
    if let (Ok(x), Ok(y)) = (u32::try_from(x), u32::try_from(y)) {
        if x < img.width() && y < img.height() {
            img.put_pixel(x, y, c);
        }
    }
}

/// Draw the segment from `a` to `b` (image coordinates, pixel centres at
/// integers), clipped to the image. Nothing is drawn when a coordinate is not
/// finite.
///
/// # Work bound
/// At most `width + height + 3` pixels are set, whatever the endpoints.
pub fn line(img: &mut RgbImage, a: (f64, f64), b: (f64, f64), c: Rgb<u8>) {
    let lo = (-1.0, -1.0);
    let hi = (f64::from(img.width()), f64::from(img.height()));
    let Some((a, b)) = clip(a, b, lo, hi) else {
        return;
    };
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    // Both ends lie in the clip box, so this is at most width + height + 2.
    let steps = dx.abs().max(dy.abs()).ceil().max(1.0) as i64;
    for k in 0..=steps {
        let t = k as f64 / steps as f64;
        put(
            img,
            (a.0 + t * dx).round() as i64,
            (a.1 + t * dy).round() as i64,
            c,
        );
    }
}

/// Liang–Barsky: the part of segment `a`–`b` inside the box `lo..=hi`, or
/// `None` when no part is (or a coordinate is not finite).
fn clip(
    a: (f64, f64),
    b: (f64, f64),
    lo: (f64, f64),
    hi: (f64, f64),
) -> Option<((f64, f64), (f64, f64))> {
    if ![a.0, a.1, b.0, b.1].iter().all(|v| v.is_finite()) {
        return None;
    }
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    if !(dx.is_finite() && dy.is_finite()) {
        return None;
    }
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for (p, q) in [
        (-dx, a.0 - lo.0),
        (dx, hi.0 - a.0),
        (-dy, a.1 - lo.1),
        (dy, hi.1 - a.1),
    ] {
        if p == 0.0 {
            if q < 0.0 {
                return None;
            }
        } else {
            let r = q / p;
            if p < 0.0 {
                t0 = t0.max(r);
            } else {
                t1 = t1.min(r);
            }
        }
    }
    let at = |t: f64| (a.0 + t * dx, a.1 + t * dy);
    (t0 <= t1).then_some((at(t0), at(t1)))
}

/// Image point of marker-local point `q = (u, v)`: `c + R(theta) diag(sx, sy) q`.
pub fn to_image(pose: &Pose, u: f64, v: f64) -> (f64, f64) {
    let (s, c) = pose.theta.sin_cos();
    let (a, b) = (pose.sx * u, pose.sy * v);
    (pose.x + c * a - s * b, pose.y + s * a + c * b)
}

/// Draw the ellipse `|q| = r` of `pose`, solid or dashed (every other side of
/// the polygon left out).
///
/// # Work bound
/// At most 4096 clipped [`line()`]s (the polygon has 24 to 4096 sides, about 3 px each).
pub fn ellipse(img: &mut RgbImage, pose: &Pose, r: f64, c: Rgb<u8>, dashed: bool) {
    let semi = r * pose.sx.abs().max(pose.sy.abs());
    if !semi.is_finite() {
        return;
    }
    // Even, so that a dashed ellipse closes on a gap.
    let n = ((std::f64::consts::TAU * semi / SEGMENT_PX).ceil() as usize)
        .clamp(MIN_SEGMENTS, MAX_SEGMENTS)
        & !1;
    let at = |k: usize| {
        let phi = std::f64::consts::TAU * k as f64 / n as f64;
        to_image(pose, r * phi.cos(), r * phi.sin())
    };
    for k in 0..n {
        if !dashed || k % 2 == 0 {
            line(img, at(k), at(k + 1), c);
        }
    }
}

/// Draw one pose: mask (dashed), ring, `v` then `u` half-axis, centre cross.
pub fn draw_pose(img: &mut RgbImage, pose: &Pose, style: &PoseStyle) {
    if let Some(m) = style.mask {
        ellipse(img, pose, R_MASK, m, true);
    }
    ellipse(img, pose, R_RING, style.ring, false);
    let c = (pose.x, pose.y);
    line(img, c, to_image(pose, 0.0, 1.0), style.v_axis);
    line(img, c, to_image(pose, 1.0, 0.0), style.u_axis);
    line(
        img,
        (c.0 - CROSS_HALF, c.1),
        (c.0 + CROSS_HALF, c.1),
        style.centre,
    );
    line(
        img,
        (c.0, c.1 - CROSS_HALF),
        (c.0, c.1 + CROSS_HALF),
        style.centre,
    );
}

/// The frame in RGB with `truth` drawn in [`PoseStyle::TRUTH`], then `detected`
/// on top in [`PoseStyle::DETECTED`].
///
/// # Errors
/// As [`to_rgb`].
pub fn render(frame: &Gray8, detected: &[Pose], truth: &[Pose]) -> Result<RgbImage, OverlayError> {
    let mut img = to_rgb(frame)?;
    for p in truth {
        draw_pose(&mut img, p, &PoseStyle::TRUTH);
    }
    for p in detected {
        draw_pose(&mut img, p, &PoseStyle::DETECTED);
    }
    Ok(img)
}

/// [`render`] with each estimate's `l2` written to the upper right of its
/// mask (yellow digits, [`LABEL_SCALE`] screen pixels per font pixel).
///
/// # Errors
/// As [`render`].
pub fn render_with_l2(
    frame: &Gray8,
    detected: &[(Pose, f64)],
    truth: &[Pose],
) -> Result<RgbImage, OverlayError> {
    let poses: Vec<Pose> = detected.iter().map(|(p, _)| *p).collect();
    let mut img = render(frame, &poses, truth)?;
    for (p, l2) in detected {
        let reach = R_MASK * p.sx.abs().max(p.sy.abs());
        let (x, y) = (p.x + 0.71 * reach + 2.0, p.y - 0.71 * reach - 12.0);
        if x.is_finite() && y.is_finite() && l2.is_finite() {
            text(
                &mut img,
                x.round() as i64,
                y.round() as i64,
                &format!("{l2:.3}"),
                LABEL,
            );
        }
    }
    Ok(img)
}

/// Colour of the `l2` labels.
pub const LABEL: Rgb<u8> = Rgb([255, 230, 0]);
/// Screen pixels per font pixel of the labels.
pub const LABEL_SCALE: i64 = 2;

/// The 3x5 glyph of `c` (rows top to bottom, 3 bits each, high bit left), or
/// `None` for a character the font lacks (drawn as a gap).
fn glyph(c: char) -> Option<[u8; 5]> {
    Some(match c {
        '0' => [0b111, 0b101, 0b101, 0b101, 0b111],
        '1' => [0b010, 0b110, 0b010, 0b010, 0b111],
        '2' => [0b111, 0b001, 0b111, 0b100, 0b111],
        '3' => [0b111, 0b001, 0b011, 0b001, 0b111],
        '4' => [0b101, 0b101, 0b111, 0b001, 0b001],
        '5' => [0b111, 0b100, 0b111, 0b001, 0b111],
        '6' => [0b111, 0b100, 0b111, 0b101, 0b111],
        '7' => [0b111, 0b001, 0b010, 0b010, 0b010],
        '8' => [0b111, 0b101, 0b111, 0b101, 0b111],
        '9' => [0b111, 0b101, 0b111, 0b001, 0b111],
        '.' => [0b000, 0b000, 0b000, 0b000, 0b010],
        '-' => [0b000, 0b000, 0b111, 0b000, 0b000],
        _ => return None,
    })
}

/// Write `s` with its top-left corner at `(x, y)`, clipped to the image
/// (at most 32 characters: bounded work).
pub fn text(img: &mut RgbImage, x: i64, y: i64, s: &str, c: Rgb<u8>) {
    for (k, ch) in s.chars().take(32).enumerate() {
        let Some(rows) = glyph(ch) else { continue };
        let x0 = x.saturating_add((k as i64) * 4 * LABEL_SCALE);
        for (r, bits) in rows.iter().enumerate() {
            for col in 0..3i64 {
                if bits & (0b100 >> col) == 0 {
                    continue;
                }
                for dy in 0..LABEL_SCALE {
                    for dx in 0..LABEL_SCALE {
                        put(
                            img,
                            x0.saturating_add(col * LABEL_SCALE + dx),
                            y.saturating_add(r as i64 * LABEL_SCALE + dy),
                            c,
                        );
                    }
                }
            }
        }
    }
}

/// Save an image as PNG.
///
/// # Errors
/// [`OverlayError::Write`], naming the file and the size, when encoding or
/// writing fails.
pub fn save_png(img: &RgbImage, path: &Path) -> Result<(), OverlayError> {
    img.save_with_format(path, image::ImageFormat::Png)
        .map_err(|source| OverlayError::Write {
            path: path.to_path_buf(),
            width: img.width(),
            height: img.height(),
            source,
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn l2_labels_are_drawn_beside_the_mask_and_clipped() {
        let frame = Gray8::filled(120, 80, 128);
        let p = Pose {
            x: 40.0,
            y: 50.0,
            theta: 0.0,
            sx: 10.0,
            sy: 10.0,
        };
        let img = render_with_l2(&frame, &[(p, 1.25)], &[]).unwrap();
        let label: Vec<(u32, u32)> = img
            .enumerate_pixels()
            .filter(|(_, _, c)| **c == LABEL)
            .map(|(x, y, _)| (x, y))
            .collect();
        // "1.250": 4 digits and a dot, each a few font pixels of 2x2.
        assert!(label.len() >= 4 * 7 * 4, "{}", label.len());
        let reach = R_MASK * 10.0;
        for &(x, y) in &label {
            assert!(f64::from(x) > 40.0 + 0.7 * reach, "label at {x}");
            assert!(f64::from(y) < 50.0 - 0.7 * reach + 1.0, "label at {y}");
        }
        // Off-image labels and non-finite values draw nothing and do not panic.
        let far = Pose { x: 1e9, ..p };
        let img = render_with_l2(&frame, &[(far, 1.0), (p, f64::NAN)], &[]).unwrap();
        assert_eq!(
            img.enumerate_pixels()
                .filter(|(_, _, c)| **c == LABEL)
                .count(),
            0
        );
    }

    const BLACK: Rgb<u8> = Rgb([0, 0, 0]);
    const RED: Rgb<u8> = Rgb([255, 0, 0]);

    fn circle(x: f64, y: f64, theta_deg: f64, sx: f64, sy: f64) -> Pose {
        Pose {
            x,
            y,
            theta: theta_deg.to_radians(),
            sx,
            sy,
        }
    }

    fn pixels_of(img: &RgbImage, c: Rgb<u8>) -> Vec<(f64, f64)> {
        img.enumerate_pixels()
            .filter(|(_, _, p)| **p == c)
            .map(|(x, y, _)| (f64::from(x), f64::from(y)))
            .collect()
    }

    #[test]
    fn rgb_copy_has_the_frame_size_and_values() {
        let frame = Gray8 {
            width: 3,
            height: 2,
            data: vec![0, 10, 20, 30, 40, 50],
        };
        let img = to_rgb(&frame).unwrap();
        assert_eq!(img.dimensions(), (3, 2));
        assert_eq!(*img.get_pixel(2, 1), Rgb([50, 50, 50]));
        // A malformed frame (short data) reads as black instead of panicking.
        let short = Gray8 {
            width: 3,
            height: 2,
            data: vec![7],
        };
        let img = to_rgb(&short).unwrap();
        assert_eq!(*img.get_pixel(0, 0), Rgb([7, 7, 7]));
        assert_eq!(*img.get_pixel(2, 1), BLACK);
        let huge = Gray8 {
            width: usize::MAX,
            height: 2,
            data: vec![],
        };
        assert!(matches!(to_rgb(&huge), Err(OverlayError::TooLarge { .. })));
    }

    #[test]
    fn ellipse_pixels_lie_on_the_ellipse_and_cover_it() {
        let mut img = RgbImage::new(120, 100);
        let pose = circle(60.3, 49.6, 30.0, 25.0, 15.0);
        ellipse(&mut img, &pose, 1.0, RED, false);
        let on = pixels_of(&img, RED);
        assert!(on.len() > 100, "{}", on.len());
        // Every drawn pixel is within a pixel of the curve: its local radius is
        // 1 within 1 px / smallest semi-axis.
        let frame = crate::reference::model::MarkerFrame::new(&pose);
        for &(x, y) in &on {
            let rho = frame.to_local(x, y).norm();
            assert!(
                (rho - 1.0).abs() < 1.0 / 15.0 + 1e-9,
                "({x}, {y}) at rho {rho}"
            );
        }
        // Every point of the curve has a drawn pixel among its nearest four.
        for k in 0..360 {
            let phi = f64::from(k).to_radians();
            let (px, py) = to_image(&pose, phi.cos(), phi.sin());
            let hit = on
                .iter()
                .any(|&(x, y)| (x - px).abs() <= 1.0 && (y - py).abs() <= 1.0);
            assert!(hit, "curve point ({px:.2}, {py:.2}) not drawn");
        }
    }

    #[test]
    fn dashed_ellipse_draws_about_half() {
        let pose = circle(50.0, 50.0, 0.0, 30.0, 30.0);
        let mut solid = RgbImage::new(100, 100);
        ellipse(&mut solid, &pose, 1.0, RED, false);
        let mut dashed = RgbImage::new(100, 100);
        ellipse(&mut dashed, &pose, 1.0, RED, true);
        let (s, d) = (pixels_of(&solid, RED).len(), pixels_of(&dashed, RED).len());
        assert!(d * 10 > s * 4 && d * 10 < s * 7, "solid {s}, dashed {d}");
        // Dashed pixels are a subset of the solid ones.
        assert!(pixels_of(&dashed, RED)
            .iter()
            .all(|&(x, y)| *solid.get_pixel(x as u32, y as u32) == RED));
    }

    #[test]
    fn axes_follow_theta_with_y_down() {
        let st = PoseStyle::DETECTED;
        // theta = 90 degrees: u points down (+y), v points left (-x).
        let mut img = RgbImage::new(100, 100);
        draw_pose(&mut img, &circle(50.0, 50.0, 90.0, 20.0, 10.0), &st);
        assert_eq!(*img.get_pixel(50, 60), st.u_axis);
        assert_eq!(*img.get_pixel(50, 68), st.u_axis);
        assert_eq!(*img.get_pixel(45, 50), st.v_axis);
        assert_ne!(*img.get_pixel(50, 40), st.u_axis);
        assert_ne!(*img.get_pixel(55, 50), st.v_axis);
        // Ring: u semi-axis 20 along +-y, v semi-axis 10 along +-x.
        assert_eq!(*img.get_pixel(50, 30), st.ring);
        assert_eq!(*img.get_pixel(60, 50), st.ring);
        // Mask ellipse at 1.3: 26 px along -y (a dash or a gap, so look along the curve).
        let mask = st.mask.unwrap();
        assert!(pixels_of(&img, mask)
            .iter()
            .any(|&(x, y)| (y - 24.0).abs() < 1.0 && (x - 50.0).abs() < 6.0));
        // Centre cross.
        assert_eq!(*img.get_pixel(47, 50), st.centre);
        assert_eq!(*img.get_pixel(50, 53), st.centre);
        // theta = 30 degrees: the u end is at c + 20 (cos 30, sin 30).
        let mut img = RgbImage::new(100, 100);
        draw_pose(&mut img, &circle(50.0, 50.0, 30.0, 20.0, 20.0), &st);
        let (ux, uy) = to_image(&circle(50.0, 50.0, 30.0, 20.0, 20.0), 0.9, 0.0);
        assert_eq!(
            *img.get_pixel(ux.round() as u32, uy.round() as u32),
            st.u_axis
        );
        assert!((ux - (50.0 + 18.0 * 30f64.to_radians().cos())).abs() < 1e-9);
    }

    #[test]
    fn drawing_off_the_image_or_with_absurd_poses_does_not_panic() {
        let mut img = RgbImage::new(40, 30);
        for p in [
            circle(-100.0, -100.0, 10.0, 20.0, 20.0),
            circle(1e9, -1e9, 10.0, 20.0, 20.0),
            circle(20.0, 15.0, 10.0, 1e12, 1e12),
            circle(20.0, 15.0, 10.0, 0.0, 0.0),
            circle(20.0, 15.0, 10.0, -5.0, 3.0),
            circle(f64::NAN, 15.0, 10.0, 5.0, 5.0),
            circle(20.0, 15.0, f64::INFINITY, 5.0, 5.0),
            circle(20.0, 15.0, 10.0, f64::INFINITY, 5.0),
            circle(39.0, 29.0, 45.0, 30.0, 30.0),
        ] {
            draw_pose(&mut img, &p, &PoseStyle::DETECTED);
        }
        // Far-off ends are clipped, not walked.
        line(&mut img, (-1e7, 5.0), (1e7, 5.0), RED);
        assert_eq!(*img.get_pixel(0, 5), RED);
        assert_eq!(*img.get_pixel(39, 5), RED);
        // Absurd ends lose all precision, but still draw a bounded, clipped line.
        line(&mut img, (-1e300, 5.0), (1e300, 5.0), RED);
        line(&mut img, (0.0, -f64::MAX), (0.0, f64::MAX), RED);
        line(&mut img, (f64::NAN, 0.0), (3.0, 3.0), RED);
        // Empty images take drawing too.
        draw_pose(
            &mut RgbImage::new(0, 0),
            &circle(0.0, 0.0, 0.0, 5.0, 5.0),
            &PoseStyle::TRUTH,
        );
        assert_eq!(img.dimensions(), (40, 30));
    }

    #[test]
    fn render_and_save_round_trip() {
        let frame = Gray8::filled(64, 48, 128);
        let det = [circle(30.0, 20.0, 20.0, 10.0, 9.0)];
        let truth = [circle(31.0, 21.0, 25.0, 10.0, 10.0)];
        let img = render(&frame, &det, &truth).unwrap();
        assert_eq!(img.dimensions(), (64, 48));
        assert!(!pixels_of(&img, PoseStyle::TRUTH.ring).is_empty());
        assert!(!pixels_of(&img, PoseStyle::DETECTED.ring).is_empty());
        assert_eq!(*img.get_pixel(0, 0), Rgb([128, 128, 128]));

        let dir =
            std::env::temp_dir().join(format!("quadmark-overlay-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("o.png");
        save_png(&img, &path).unwrap();
        let back = image::open(&path).unwrap().to_rgb8();
        assert_eq!(back, img);
        let _ = std::fs::remove_dir_all(&dir);

        let bad = Path::new("/nonexistent-dir/quadmark/o.png");
        let e = save_png(&img, bad).unwrap_err().to_string();
        assert!(
            e.contains("/nonexistent-dir/quadmark/o.png") && e.contains("64x48"),
            "{e}"
        );
    }
}
