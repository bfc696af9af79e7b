//! Input devices for the control thread, each read on its own thread
//! (`thread`): a gamepad through gilrs (`gamepad`), the wireless joystick
//! (`joystick`, its last counter kept across restarts). The keyboard comes from the screen, as
//! intents. Each is an `InputPoller` of `control::contract`; this folder
//! imports only that file, `config` and `platform`.

pub mod gamepad;
pub mod joystick;
pub mod thread;
