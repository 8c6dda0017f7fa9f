//! Cross-validation tests across the quadmark crates. The tests live in
//! `tests/tests/`; this library holds what they share.

use quadmark_host::gray::Gray8;
use quadmark_host::reference::estimator::Estimate;
use quadmark_host::reference::model::{rotation_error_deg, Params};

/// The estimate nearest a true marker and its errors: position (px),
/// rotation (degrees, folded per MARKER.md §4) and relative diameter.
pub fn nearest<'a>(truth: &Params, found: &'a [Estimate]) -> Option<(&'a Estimate, f64, f64, f64)> {
    found
        .iter()
        .map(|e| {
            let p = &e.params.pose;
            let t = &truth.pose;
            (
                e,
                (p.x - t.x).hypot(p.y - t.y),
                rotation_error_deg(p.theta_deg(), t.theta_deg()),
                (p.diameter() - t.diameter()).abs() / t.diameter(),
            )
        })
        .min_by(|a, b| a.1.total_cmp(&b.1))
}

/// A frame of one constant value.
pub fn flat(width: usize, height: usize, value: u8) -> Gray8 {
    Gray8::filled(width, height, value)
}

/// A checkerboard of 14 px squares rotated by about 16 degrees, levels 40 and
/// 215: nothing but look-alike X crossings.
pub fn checkerboard(width: usize, height: usize) -> Gray8 {
    let mut img = Gray8::filled(width, height, 0);
    for j in 0..height {
        for i in 0..width {
            let a = ((i as f64 * 0.96 + j as f64 * 0.28) / 14.0).floor() as i64;
            let b = ((-(i as f64) * 0.28 + j as f64 * 0.96) / 14.0).floor() as i64;
            img.data[j * width + i] = if (a + b).rem_euclid(2) == 0 { 40 } else { 215 };
        }
    }
    img
}

/// The documented border behaviour of both engines, for a marker centred at
/// column `x`: when `expect`, it is reported with a good pose; otherwise it is
/// not reported (never a wrong pose).
pub fn assert_border_case(x: f64, expect: bool, truth: &Params, found: &[Estimate]) {
    match nearest(truth, found) {
        Some((_, pos, rot, scale)) => {
            assert!(expect, "x = {x}: reported though mostly cut off");
            assert!(
                pos < 0.05 && rot < 0.5 && scale < 0.005,
                "x = {x}: {pos} {rot} {scale}"
            );
        }
        None => assert!(!expect, "x = {x}: not found"),
    }
}
