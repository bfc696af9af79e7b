//! The surgeon console of the robotized steerable dissector: the GUI, the
//! control thread, input devices, and the headless command lines. The
//! binary `dissector-console` (main.rs) only parses arguments.

pub mod calibration;
pub mod calibration_view;
pub mod config;
pub mod control;
pub mod demo;
pub mod endoscope;
pub mod gui;
pub mod input;
pub mod joystick_cmd;
pub mod kin;
pub mod record;
pub mod replay;
pub mod scene;
pub mod signals;
pub mod sim_cmd;
pub mod validate_cmd;
pub mod validation_view;
pub mod video;
pub mod video_view;
