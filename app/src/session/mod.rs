//! The session on disk: recording it (MCAP, on the `recorder` thread),
//! reading it back, replaying it on the screen, and validating the model's
//! tip against a tracker over it. Imports only the control loop's contract
//! (`control::contract`, `control::records`), never the loop itself.

pub mod channels;
pub mod failure;
pub mod read;
pub mod record;
pub mod replay;
pub mod validation;
pub mod video;
