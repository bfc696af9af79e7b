//! Where the console is put together and started: the window on a live
//! session or on a recording. The only place, with the command lines, that
//! wires the control loop's thread, its inputs, the recorder and the screen
//! together; everything below it imports none of that.

pub mod display_lost;
pub mod window;
