//! Printable markers (`quadmark marker`): the marker of MARKER.md §1 as an
//! SVG in exact physical units and as a PNG rendered with the exact
//! area-coverage model at a given DPI.
//!
//! Size: `diameter_mm` is the outer diameter of the black ring, the `d = sx +
//! sy` the estimator reports (in pixels) for a frontal view. Both files cover
//! the square around the quiet zone, side `1.30 d` (`R_MASK`): white
//! everywhere outside the ring, so the white quiet zone `1.00 <= rho < 1.30`
//! is part of the print. Leave the paper around it white too, or at least
//! free of dark edges close to it.
//!
//! Orientation: `rotation_deg` turns the marker's `u` axis from `+x` toward
//! `+y` (clockwise on the page, whose `y` grows down, as in images), so a
//! frontal, upright photograph of the print shows `theta = rotation_deg`
//! modulo 180.

use crate::gray::Gray8;
use crate::reference::model::{MarkerFrame, Pose, R_MASK, R_RING, R_SECTOR};
use std::fmt::Write as _;

/// Millimetres per inch.
pub const MM_PER_INCH: f64 = 25.4;

/// Largest PNG side accepted, pixels (a guard against absurd sizes).
pub const MAX_SIDE_PX: usize = 20_000;

/// What to print.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PrintSpec {
    /// Outer diameter of the black ring, millimetres.
    pub diameter_mm: f64,
    /// Resolution of the PNG, dots per inch.
    pub dpi: f64,
    /// Rotation of the marker's `u` axis, degrees.
    pub rotation_deg: f64,
}

impl PrintSpec {
    /// Check the values: finite, diameter and DPI positive, the PNG at most
    /// [`MAX_SIDE_PX`] and at least 8 pixels on a side.
    ///
    /// # Errors
    /// A message saying which value is wrong.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.diameter_mm.is_finite() && self.diameter_mm > 0.0) {
            return Err(format!(
                "--diameter-mm must be a positive number, got {}",
                self.diameter_mm
            ));
        }
        if !(self.dpi.is_finite() && self.dpi > 0.0) {
            return Err(format!("--dpi must be a positive number, got {}", self.dpi));
        }
        if !self.rotation_deg.is_finite() {
            return Err(format!(
                "--rotation-deg must be finite, got {}",
                self.rotation_deg
            ));
        }
        let side = R_MASK * self.diameter_mm / MM_PER_INCH * self.dpi;
        if !(8.0..=MAX_SIDE_PX as f64).contains(&side) {
            return Err(format!(
                "the PNG would be {side:.0} px on a side at {} dpi; choose a size and dpi giving 8 to {MAX_SIDE_PX} px",
                self.dpi
            ));
        }
        Ok(())
    }

    /// Side of the printed square (the quiet zone's outer diameter), mm.
    pub fn side_mm(&self) -> f64 {
        R_MASK * self.diameter_mm
    }

    /// Outer ring radius in PNG pixels.
    pub fn radius_px(&self) -> f64 {
        0.5 * self.diameter_mm / MM_PER_INCH * self.dpi
    }

    /// PNG side, pixels: the quiet zone's diameter rounded up.
    pub fn side_px(&self) -> usize {
        (2.0 * R_MASK * self.radius_px() - 1e-9).ceil().max(1.0) as usize
    }

    /// The marker's pose in the PNG: centred, `sx = sy =` [`Self::radius_px`].
    pub fn pose(&self) -> Pose {
        let c = (self.side_px() as f64 - 1.0) / 2.0;
        Pose {
            x: c,
            y: c,
            theta: self.rotation_deg.to_radians(),
            sx: self.radius_px(),
            sy: self.radius_px(),
        }
    }
}

/// `x` with at most 6 decimals, trailing zeros dropped (`13`, `2.6`, `-1.3`).
fn num(x: f64) -> String {
    let s = format!("{x:.6}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" {
        "0".to_string()
    } else {
        s.to_string()
    }
}

/// The SVG: `width`/`height` in millimetres, user units of one ring radius
/// (`viewBox` from -1.3 to 1.3), a white square, the black disk of radius 1
/// and the two white sectors `u * v > 0` of radius 0.7, turned by the
/// rotation.
pub fn svg(spec: &PrintSpec) -> String {
    let side = num(spec.side_mm());
    let (m, r, s) = (num(R_MASK), num(R_RING), num(R_SECTOR));
    let m2 = num(2.0 * R_MASK);
    let mut out = String::new();
    let _ = writeln!(out, r#"<?xml version="1.0" encoding="UTF-8"?>"#);
    let _ = writeln!(
        out,
        r#"<svg xmlns="http://www.w3.org/2000/svg" version="1.1" width="{side}mm" height="{side}mm" viewBox="-{m} -{m} {m2} {m2}">"#
    );
    let _ = writeln!(
        out,
        "<title>quadmark marker (MARKER.md spec v1): ring diameter {} mm, quiet zone to {side} mm, rotation {} deg</title>",
        num(spec.diameter_mm),
        num(spec.rotation_deg)
    );
    let _ = writeln!(
        out,
        r##"<rect x="-{m}" y="-{m}" width="{m2}" height="{m2}" fill="#ffffff"/>"##
    );
    let _ = writeln!(out, r#"<g transform="rotate({})">"#, num(spec.rotation_deg));
    let _ = writeln!(out, r##"<circle cx="0" cy="0" r="{r}" fill="#000000"/>"##);
    // Quadrants u > 0, v > 0 and u < 0, v < 0: arcs with increasing angle
    // (sweep flag 1), from the u axis to the v axis.
    let _ = writeln!(
        out,
        r##"<path d="M 0 0 L {s} 0 A {s} {s} 0 0 1 0 {s} Z" fill="#ffffff"/>"##
    );
    let _ = writeln!(
        out,
        r##"<path d="M 0 0 L -{s} 0 A {s} {s} 0 0 1 0 -{s} Z" fill="#ffffff"/>"##
    );
    let _ = writeln!(out, "</g>\n</svg>");
    out
}

/// The PNG's pixels: reflectance by exact area coverage
/// ([`MarkerFrame::coverage`]), white outside the mask, `round(255 v)`.
pub fn render(spec: &PrintSpec) -> Gray8 {
    let n = spec.side_px();
    let frame = MarkerFrame::new(&spec.pose());
    let mut img = Gray8::filled(n, n, 255);
    for j in 0..n {
        for i in 0..n {
            let c = frame.coverage(i as f64, j as f64);
            let v = c.white + (1.0 - c.mask);
            img.data[j * n + i] = crate::synth::quantise(v);
        }
    }
    img
}

/// CRC-32 (ISO-HDLC, as PNG uses) of `bytes`.
fn crc32(bytes: &[u8]) -> u32 {
    let mut c = 0xffff_ffffu32;
    for &b in bytes {
        c ^= u32::from(b);
        for _ in 0..8 {
            c = if c & 1 != 0 {
                0xedb8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
        }
    }
    !c
}

/// Encode a greyscale image as PNG with a `pHYs` chunk giving `dpi`, so that
/// a viewer or printer prints it at its physical size.
///
/// # Errors
/// The PNG encoder's error.
pub fn encode_png(img: &Gray8, dpi: f64) -> Result<Vec<u8>, image::ImageError> {
    use image::ImageEncoder as _;
    let mut png = Vec::new();
    image::codecs::png::PngEncoder::new(&mut png).write_image(
        &img.data,
        img.width as u32,
        img.height as u32,
        image::ExtendedColorType::L8,
    )?;
    // pHYs after IHDR (8-byte signature + 25-byte IHDR chunk): pixels per
    // metre in x and y, unit 1 (metre).
    let ppm = (dpi / (MM_PER_INCH / 1000.0)).round() as u32;
    let mut chunk = Vec::with_capacity(21);
    chunk.extend_from_slice(&9u32.to_be_bytes());
    let mut body = b"pHYs".to_vec();
    body.extend_from_slice(&ppm.to_be_bytes());
    body.extend_from_slice(&ppm.to_be_bytes());
    body.push(1);
    chunk.extend_from_slice(&body);
    chunk.extend_from_slice(&crc32(&body).to_be_bytes());
    let at = 8 + 25;
    if png.len() >= at && &png[12..16] == b"IHDR" {
        png.splice(at..at, chunk);
    }
    Ok(png)
}

/// The `pHYs` resolution of a PNG, dots per inch, if it has the chunk.
pub fn png_dpi(png: &[u8]) -> Option<f64> {
    let mut at = 8usize;
    while at + 12 <= png.len() {
        let len = u32::from_be_bytes(png.get(at..at + 4)?.try_into().ok()?) as usize;
        let kind = png.get(at + 4..at + 8)?;
        if kind == b"pHYs" && len == 9 {
            let d = png.get(at + 8..at + 17)?;
            let ppm = u32::from_be_bytes(d.get(0..4)?.try_into().ok()?);
            return (d.get(8) == Some(&1)).then_some(f64::from(ppm) * MM_PER_INCH / 1000.0);
        }
        at = at.checked_add(12 + len)?;
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reference::estimator::{estimate_frame, EstimatorConfig};
    use crate::reference::model::rotation_error_deg;

    #[test]
    fn crc_of_a_known_string() {
        assert_eq!(crc32(b"123456789"), 0xcbf4_3926);
        assert_eq!(crc32(b"IEND"), 0xae42_6082);
    }

    #[test]
    fn png_black_area_is_the_model_and_the_estimator_finds_the_pose() {
        // 10 mm at 101.6 dpi: a ring radius of exactly 20 px.
        let spec = PrintSpec {
            diameter_mm: 10.0,
            dpi: 101.6,
            rotation_deg: 30.0,
        };
        spec.validate().unwrap();
        assert!((spec.radius_px() - 20.0).abs() < 1e-12);
        assert_eq!(spec.side_px(), 52);
        let img = render(&spec);
        // Black area: the ring (pi (1 - 0.49) r^2) and two sectors (pi 0.49 r^2 / 2).
        let r = spec.radius_px();
        let pi = std::f64::consts::PI;
        let want = pi * r * r * ((1.0 - R_SECTOR * R_SECTOR) + 0.5 * R_SECTOR * R_SECTOR);
        let black: f64 = img.data.iter().map(|&v| 1.0 - f64::from(v) / 255.0).sum();
        // 8-bit rounding: at most half a level on each of the edge pixels.
        assert!(
            (black - want).abs() < 2.0,
            "black {black:.2} px^2, model {want:.2}"
        );
        // Corners and the quiet zone are white.
        assert_eq!(img.data[0], 255);
        let p = spec.pose();
        let qz = (p.x + 1.15 * r).round() as usize + (p.y.round() as usize) * img.width;
        assert_eq!(img.data[qz], 255);

        // Padded onto a larger white page, the estimator recovers the pose.
        let pad = 20;
        let w = img.width + 2 * pad;
        let mut page = Gray8::filled(w, w, 255);
        for j in 0..img.height {
            let row = &img.data[j * img.width..(j + 1) * img.width];
            page.data[(j + pad) * w + pad..(j + pad) * w + pad + img.width].copy_from_slice(row);
        }
        let found = estimate_frame(&page, &EstimatorConfig::for_diameters(30.0, 50.0));
        assert_eq!(found.len(), 1);
        let e = found[0].params.pose;
        assert!((e.x - (p.x + pad as f64)).abs() < 0.01, "{e:?}");
        assert!((e.y - (p.y + pad as f64)).abs() < 0.01, "{e:?}");
        assert!((e.diameter() - 40.0).abs() < 0.02, "{e:?}");
        assert!(rotation_error_deg(e.theta_deg(), 30.0) < 0.1, "{e:?}");
    }

    #[test]
    fn png_carries_its_dpi_and_decodes() {
        let spec = PrintSpec {
            diameter_mm: 5.0,
            dpi: 300.0,
            rotation_deg: 0.0,
        };
        let img = render(&spec);
        let png = encode_png(&img, 300.0).unwrap();
        assert!((png_dpi(&png).unwrap() - 300.0).abs() < 0.01);
        let back = image::load_from_memory(&png).unwrap().to_luma8();
        assert_eq!(
            (back.width() as usize, back.height() as usize),
            (img.width, img.height)
        );
        assert_eq!(back.into_raw(), img.data);
    }

    #[test]
    fn svg_has_physical_size_and_the_geometry() {
        let spec = PrintSpec {
            diameter_mm: 40.0,
            dpi: 300.0,
            rotation_deg: 15.0,
        };
        let s = svg(&spec);
        assert!(s.contains(r#"width="52mm" height="52mm""#), "{s}");
        assert!(s.contains(r#"viewBox="-1.3 -1.3 2.6 2.6""#), "{s}");
        assert!(s.contains(r##"<circle cx="0" cy="0" r="1" fill="#000000"/>"##));
        assert!(s.contains("A 0.7 0.7 0 0 1 0 0.7 Z") && s.contains("rotate(15)"));
        // Balanced tags.
        assert_eq!(s.matches("<svg").count(), s.matches("</svg>").count());
        assert_eq!(s.matches("<g ").count(), s.matches("</g>").count());
        for bad in [
            PrintSpec {
                diameter_mm: 0.0,
                ..spec
            },
            PrintSpec {
                dpi: f64::NAN,
                ..spec
            },
            PrintSpec {
                rotation_deg: f64::INFINITY,
                ..spec
            },
            PrintSpec {
                diameter_mm: 1e6,
                ..spec
            },
            PrintSpec {
                diameter_mm: 0.1,
                dpi: 10.0,
                ..spec
            },
        ] {
            assert!(bad.validate().is_err(), "{bad:?}");
        }
    }
}
