//! The endoscope video, captured: the feed (`feed`: a capture thread per
//! source, a newest-frame-wins slot, reconnection, what it is doing), the
//! camera through nokhwa (`camera`), snapshots as PNG (`snapshot`). Sources
//! are `FrameSource`s: a camera, or anything else that yields RGBA frames
//! (the tests' synthetic sources). Imports nothing of the crate.

pub mod camera;
pub mod feed;
pub mod snapshot;
