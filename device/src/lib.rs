//! The actuation unit as the console sees it: wire protocol, transports
//! (serial, UDP, in-process), the simulated unit, the safety supervisor and
//! the wireless-joystick link.
//!
//! This crate knows wire formats and transports but no GUI; it converts
//! explicitly between wire types and the kinematic types of
//! `dissector_core`. It is filled by its own issue ("`device`: actuation-unit
//! protocol, serial and UDP transports, the simulated unit, the wireless
//! joystick link"); so far it holds the wire protocol.

pub mod calibration;
pub mod crosscheck;
pub mod homing;
pub mod joystick;
pub mod link;
pub mod protocol;
pub mod server;
pub mod sim;
pub mod supervisor;
