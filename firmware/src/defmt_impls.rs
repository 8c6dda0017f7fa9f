//! `defmt::Format` for the public types that hold `fixed` numbers, which do
//! not implement it themselves: each fixed-point field prints as its raw
//! bits with its format named (decode on the host with the format's scale).

use crate::blur::BlurOutcome;
use crate::detect::Candidate;
use crate::grid::{GridConfig, GridResult};
use crate::model::{Contrast, Params, Pose};
use crate::pipeline::Marker;
use crate::refine::{Fit, PoseStd};
use defmt::{write, Format, Formatter};

impl Format for Candidate {
    fn format(&self, f: Formatter) {
        write!(
            f,
            "Candidate {{ x: {=i32} (Q16.16), y: {=i32} (Q16.16), response: {=i32} }}",
            self.x.to_bits(),
            self.y.to_bits(),
            self.response
        )
    }
}

impl Format for GridConfig {
    fn format(&self, f: Formatter) {
        write!(
            f,
            "GridConfig {{ half_range: {=i32} (Q16.16), positions: {=u16}, angles: {=u16}, window: {=i32} (Q16.16), coarse_r2: {} (Q2.30) }}",
            self.half_range.to_bits(),
            self.positions,
            self.angles,
            self.window.to_bits(),
            self.coarse_r2.map(|r| r.to_bits())
        )
    }
}

impl Format for GridResult {
    fn format(&self, f: Formatter) {
        write!(
            f,
            "GridResult {{ x: {=i32} (Q16.16), y: {=i32} (Q16.16), theta: {=u16} (2^16 = 180 deg), lo: {=i32} (Q10.22), hi: {=i32} (Q10.22), r2: {=i32} (Q2.30) }}",
            self.x.to_bits(),
            self.y.to_bits(),
            self.theta.0,
            self.lo.to_bits(),
            self.hi.to_bits(),
            self.r2.to_bits()
        )
    }
}

impl Format for Pose {
    fn format(&self, f: Formatter) {
        write!(
            f,
            "Pose {{ x: {=i32}, y: {=i32} (Q16.16 px), theta: {=u32} (2^32 = 180 deg), sx: {=i32}, sy: {=i32} (Q16.16 px) }}",
            self.x.to_bits(),
            self.y.to_bits(),
            self.theta.0,
            self.sx.to_bits(),
            self.sy.to_bits()
        )
    }
}

impl Format for Contrast {
    fn format(&self, f: Formatter) {
        write!(
            f,
            "Contrast {{ xb: {=i32} (Q2.30), yb: {=i32} (Q10.22 levels), xw: {=i32} (Q2.30), yw: {=i32} (Q10.22 levels) }}",
            self.xb.to_bits(),
            self.yb.to_bits(),
            self.xw.to_bits(),
            self.yw.to_bits()
        )
    }
}

impl Format for Params {
    fn format(&self, f: Formatter) {
        write!(
            f,
            "Params {{ pose: {}, contrast: {} }}",
            self.pose, self.contrast
        )
    }
}

impl Format for PoseStd {
    fn format(&self, f: Formatter) {
        write!(
            f,
            "PoseStd {{ x: {=i32}, y: {=i32} (Q16.16 px), theta_deg: {=i32} (Q16.16), d: {=i32} (Q16.16 px) }}",
            self.x.to_bits(),
            self.y.to_bits(),
            self.theta_deg.to_bits(),
            self.d.to_bits()
        )
    }
}

impl Format for Fit {
    fn format(&self, f: Formatter) {
        write!(
            f,
            "Fit {{ params: {}, l2: {=u32} (U16.16), n_pixels: {=u32}, r2: {=i32} (Q2.30), visible: {=i32} (Q2.30), ring: {=i32} (Q2.30), std: {} }}",
            self.params,
            self.l2.to_bits(),
            self.n_pixels,
            self.r2.to_bits(),
            self.visible.to_bits(),
            self.ring.to_bits(),
            self.std
        )
    }
}

impl Format for Marker {
    fn format(&self, f: Formatter) {
        write!(
            f,
            "Marker {{ candidate: {}, fit: {}, junction: {}, blur: {}, emitted_at_row: {=u16} }}",
            self.candidate, self.fit, self.junction, self.blur, self.emitted_at_row
        )
    }
}

impl Format for BlurOutcome {
    fn format(&self, f: Formatter) {
        write!(
            f,
            "BlurOutcome {{ accepted: {=bool}, w: {=i32} (Q16.16), lr: {=u32} (Q24.8) }}",
            self.accepted,
            self.w.to_bits(),
            self.lr
        )
    }
}
