//! quadmark firmware: the `no_std`, fixed-point streaming pipeline that runs
//! inside a smart camera (detect → capture → grid → refine → pose).
//!
//! This crate is the arithmetic specification the FPGA model must match bit
//! for bit. Its pipeline lands with the firmware issue; what is fixed now is
//! the contract every function in it will keep:
//!
//! - **No panics.** No `unwrap`, `expect`, `panic!`, unchecked indexing or
//!   overflowing arithmetic; every fallible step returns `Result`.
//! - **No heap, no floats** in the processing path; fixed-point formats are
//!   named once, with their Q format and range.
//! - **Bounded work.** Every loop has a constant bound; the work of a frame
//!   depends on the configuration and the candidate count only.
//!
//! The lints below enforce the first point outside tests.
#![no_std]
#![cfg_attr(
    not(test),
    deny(
        clippy::unwrap_used,
        clippy::expect_used,
        clippy::panic,
        clippy::indexing_slicing,
        clippy::arithmetic_side_effects
    )
)]

pub mod blur;
pub mod capture;
#[cfg(feature = "defmt")]
mod defmt_impls;
pub mod detect;
pub mod error;
pub mod format;
pub mod grid;
pub mod hal;
pub mod junction;
pub mod model;
pub mod normal_table;
pub mod pipeline;
pub mod refine;
pub mod rng;
pub mod scale;
pub mod selftest;
mod trig_table;
