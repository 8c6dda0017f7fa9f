//! The JSON-lines output contract (MARKER.md §5), field by field.
//!
//! One [`FrameRecord`] per processed image or frame, serialised on one line.

use crate::reference::model::Params;
use serde::{Deserialize, Serialize};

/// One image or frame and the markers found in it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameRecord {
    /// The image path or frame id.
    pub image: String,
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// The markers found; empty when none is.
    pub markers: Vec<MarkerRecord>,
}

/// One estimated marker.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MarkerRecord {
    /// Centre column, pixels (pixel centres at integers).
    pub x: f64,
    /// Centre row, pixels (y grows down).
    pub y: f64,
    /// Orientation of the marker `u` axis, degrees in `[0, 180)`.
    pub theta_deg: f64,
    /// Outer-ring semi-axis along `u`, pixels.
    pub sx: f64,
    /// Outer-ring semi-axis along `v`, pixels.
    pub sy: f64,
    /// Contrast points `[Xb, Yb, Xw, Yw]`, intensities in `0..1`.
    pub contrast: [f64; 4],
    /// Fit residual `sqrt(sum (model - observed)^2)` over the mask, intensities in `0..1`.
    pub l2: f64,
    /// One-sigma uncertainty from the Fisher information of the final fit.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub std: Option<StdRecord>,
    /// The lens' blur (Gaussian sigma, pixels) where the blur stage fitted
    /// the marker with it; absent on a sharp marker.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub blur_px: Option<f64>,
}

/// One-sigma errors, in the units of the estimates (MARKER.md §5).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StdRecord {
    /// Of `x`, pixels.
    pub x: f64,
    /// Of `y`, pixels.
    pub y: f64,
    /// Of `theta_deg`, degrees.
    pub theta_deg: f64,
    /// Of the diameter `sx + sy`, pixels.
    pub d: f64,
}

/// A ground-truth marker of a synthetic frame (the same fields, no fit quality).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TruthMarker {
    /// Centre column, pixels.
    pub x: f64,
    /// Centre row, pixels.
    pub y: f64,
    /// Orientation, degrees in `[0, 180)`.
    pub theta_deg: f64,
    /// Semi-axis along `u`, pixels.
    pub sx: f64,
    /// Semi-axis along `v`, pixels.
    pub sy: f64,
    /// Contrast points `[Xb, Yb, Xw, Yw]`.
    pub contrast: [f64; 4],
}

impl TruthMarker {
    /// From model parameters.
    pub fn from_params(p: &Params) -> Self {
        let c = &p.contrast;
        TruthMarker {
            x: p.pose.x,
            y: p.pose.y,
            theta_deg: p.pose.theta_deg(),
            sx: p.pose.sx,
            sy: p.pose.sy,
            contrast: [c.xb, c.yb, c.xw, c.yw],
        }
    }
    /// As model parameters.
    pub fn to_params(&self) -> Params {
        let c = self.contrast;
        Params::from_array(&[
            self.x,
            self.y,
            self.theta_deg.to_radians(),
            self.sx,
            self.sy,
            c[0],
            c[1],
            c[2],
            c[3],
        ])
    }
}

/// The ground truth of one synthetic frame (one line of a truth file).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TruthRecord {
    /// The image file this truth belongs to.
    pub image: String,
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// Noise standard deviation used.
    pub sigma: f64,
    /// The markers drawn.
    pub markers: Vec<TruthMarker>,
}
