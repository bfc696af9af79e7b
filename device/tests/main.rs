//! The device layer's integration tests, one binary: each file of `tests/`
//! is a module here.

mod calibration;
mod firmware;
mod homing;
mod protocol_fuzz;
mod protocol_vectors;
mod state_table;
mod supervisor;
