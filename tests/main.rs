//! The console's integration tests, one binary (one link of the whole
//! console instead of one a file): each file of `tests/` is a module here.
//! `make test` runs them under cargo-nextest, each test in a process of
//! its own; `cargo test -p dissector-console --test it NAME` runs some.

mod support;

mod architecture;
mod bringup;
mod calibrate_cli;
mod control_loop;
mod endoscope;
mod frame_cost;
mod fuzz;
mod hostile;
mod joystick_link;
mod kin_cli;
mod power_cycle;
mod record;
mod render;
mod sensors;
mod sim_link;
mod ui;
mod validate_cli;
mod video;
