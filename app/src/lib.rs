//! The surgeon console of the robotized steerable dissector, as a library
//! (so tests reach every part); the binary `dissector-console` (main.rs)
//! only parses arguments. The folders are layers, each importing only those
//! below it (`tests/architecture.rs` checks it; ARCHITECTURE.md maps them):
//!
//! ```text
//! cli                         headless command lines
//! launch                      the console put together and started
//! ui                          the screen
//! input · session             input devices · recording, replay, validation
//! control                     the control loop (contract, controller, thread)
//! unit                        the actuation unit opened, calibration files
//! config                      the device configuration file
//! platform · signals · video  the operating system, signals, video capture
//! limits                      every input's limit; the one bounded reader
//! ```

pub mod cli;
pub mod config;
pub mod control;
pub mod input;
pub mod launch;
pub mod limits;
pub mod platform;
pub mod session;
pub mod signals;
pub mod ui;
pub mod unit;
pub mod video;
