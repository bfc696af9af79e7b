//! The actuation unit as the console sees it: wire protocol, transports
//! (serial, UDP, in-process), the simulated unit, the safety supervisor and
//! the wireless-joystick link.
//!
//! This crate knows wire formats and transports but no GUI; it converts
//! explicitly between wire types and the kinematic types of
//! `dissector_core`. The wire protocol is the `dissector-protocol` crate
//! and the unit's own logic the `dissector-unit` crate, both `no_std` and
//! shared with the firmware; the simulator (`sim`) runs that logic against a
//! simulated plant (`dissector-plant`).

/// The wire protocol: its own `no_std` crate, shared with the unit's firmware.
pub use dissector_protocol as protocol;

pub mod calibration;
pub mod crosscheck;
pub mod homing;
pub mod joystick;
pub mod link;
pub mod server;
pub mod sim;
pub mod supervisor;
