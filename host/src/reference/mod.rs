//! The f64 reference: the marker model and the seed paper's estimator, written
//! for clarity. It is the yardstick the fixed-point firmware is checked against,
//! and shares no code with it.
//!
//! Stages (the vocabulary of DESIGN.md): [`detect`] → [`grid`] → [`refine`],
//! on the [`model`]; [`crlb`] gives the physical limit and the reported `std`;
//! [`estimator`] ties them together for a frame.

pub mod blur;
pub mod crlb;
pub mod detect;
pub mod estimator;
pub mod geometry;
pub mod grid;
pub mod junction;
pub mod model;
pub mod refine;
