//! The f64 reference: the marker model and the seed paper's estimator, written
//! for clarity. It is the yardstick the fixed-point firmware is checked against,
//! and shares no code with it.

pub mod geometry;
pub mod model;
