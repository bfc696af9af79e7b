//! The control loop. `contract` and `records` are what the rest of the
//! console sees of it (intents, snapshots, the port, the records handed to
//! a sink); `controller` is one tick, as a pipeline of the stages beside it
//! (`inputs`, `modes`, `tour` and `tour_plan`, `calibration`, `homing`,
//! `environment`, `journal`, `figures`, `tick_record`); `realtime` runs it on its own thread, `stepped` on a
//! simulated clock. It imports `unit` (calibration files) and `platform`,
//! never the screen, the session or the command lines.

pub mod calibration;
pub mod contract;
pub mod controller;
pub mod environment;
pub mod figures;
pub mod homing;
pub mod inputs;
pub mod joint_paths;
pub mod journal;
pub mod modes;
pub mod realtime;
pub mod records;
pub mod ring;
pub mod stepped;
pub mod tick_record;
pub mod tour;
pub mod tour_branch;
pub mod tour_plan;

#[cfg(test)]
mod tests;
#[cfg(test)]
mod tour_tests;
