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
