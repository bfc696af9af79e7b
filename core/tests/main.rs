//! The kinematics core's integration tests, one binary: each file of
//! `tests/` is a module here.

mod common;

mod ik_random;
mod properties;
mod workspace_paths;
