//! The actuation unit as the console opens it: the device a configuration
//! names (serial, UDP, or the simulated unit of demo mode) and each unit's
//! calibration file on disk. The screen, the headless demo and the control
//! loop all take the unit from here, so none imports another to get it.
//! Imports only `config`.

pub mod calibrations;
pub mod open;
