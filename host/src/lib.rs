//! quadmark host library: the f64 reference model and estimator, synthetic
//! frames, PGM input and the JSON-lines output contract (MARKER.md).

pub mod compare;
pub mod fixed_engine;
pub mod gray;
pub mod latency;
pub mod output;
pub mod overlay;
pub mod pgm;
pub mod printable;
pub mod reference;
pub mod report;
pub mod source;
pub mod synth;
