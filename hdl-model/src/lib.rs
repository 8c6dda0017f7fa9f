//! quadmark hdl-model: the bit-accurate, cycle-stepped model of the FPGA
//! version of the pipeline (detect and grid in fabric), bit-exact with
//! `quadmark-firmware`, with cycle counts and test vectors for RTL
//! testbenches.
//!
//! Nothing is modelled yet: the stages arrive once the firmware defines their
//! arithmetic (the firmware issue), each as a pure step function
//! `(inputs, registers) -> (outputs, next registers)` with its latency as a
//! constant, as `docs/DESIGN.md` lays out.
#![no_std]
