//! The headless command lines, one file each: `kin` (the kinematics, JSON
//! lines), `sim` (the simulated unit on a real port), `joystick` (a
//! wireless joystick emulated), `validate` (the model against a tracker),
//! `calibrate` (the wizard against a simulated unit), `demo` (demo mode,
//! headless or in the window). The top of the crate: it may import any
//! part of it, and nothing imports it but `main.rs`.

pub mod calibrate;
pub mod demo;
pub mod joystick;
pub mod kin;
pub mod sim;
pub mod validate;
