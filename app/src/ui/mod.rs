//! The screen: the teleoperation window (`app`) and its panels and windows,
//! one file each (`status`, `video_panel` with `endoscope` and `sim_callback`, `view3d` with
//! `scene` and `scene_renderer`, `plots`, `calibration_window`,
//! `validation_panel`, `homing_window`, `image_motion`), with `gpu` and `style` shared by them. It sees the
//! control loop only through `control::contract` and sends it only
//! intents; it imports `session` (validation), `unit` (calibration files),
//! `config` and `video`, never the loop's internals or the command lines.

pub mod app;
pub mod budget;
pub mod calibration_window;
pub mod endoscope;
pub mod gpu;
pub mod gpu_timing;
pub mod homing_window;
pub mod image_motion;
pub mod plots;
pub mod scene;
pub mod scene_renderer;
pub mod sim_callback;
pub mod status;
pub mod style;
pub mod validation_panel;
pub mod video_panel;
pub mod view3d;
