//! Kinematics of the dual-segment concentric push/pull dissector.
//!
//! The contract is `shared/spec/kinematics.md`: frames, units (mm, rad), the
//! nested rule and the transmission. This crate does no IO and knows no
//! clock, thread, GUI or async runtime: it is plain functions of its inputs,
//! so that the control loop, the simulator and the tests are deterministic.
//!
//! - [`config`]: the robot description (`assets/robot.toml`), validated;
//! - [`kinematics`]: forward kinematics, the analytic Jacobian, the backbone;
//! - [`transmission`]: joints ↔ gear outputs ↔ motor angles ↔ encoder counts;
//! - [`ik`]: inverse kinematics, bounded time, warm-started;
//! - [`workspace`]: the task-space volume;
//! - [`paths`]: the spiral and circle paths and the path-following report;
//! - [`phantom`]: the vessel phantom of demo mode, clearances, ray casts;
//! - [`validation`]: tracker data against the model: time alignment, rigid
//!   registration, tip error.

pub mod arc;
pub mod calibration;
pub mod config;
pub mod ik;
pub mod kinematics;
pub mod paths;
pub mod phantom;
pub mod transmission;
pub mod validation;
pub mod workspace;

pub use config::{ConfigError, Range, Robot};
pub use ik::{IkOptions, IkSolution, IkSolver, IkStatus, IkTarget};
pub use kinematics::{BackbonePoint, Forward, INPUT_LIMIT, Joints, Section, TaskJacobian, unit_direction};
