//! The video feed: a capture thread per source that decodes frames into a
//! newest-frame-wins slot, reconnects a source that fails, and says what it
//! is doing. The UI thread only reads the newest frame; a stalled or
//! vanished camera never blocks it, nor the control loop. Time comes from
//! an injected clock, so that frame ages are deterministic in tests.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// Microseconds on the console's clock.
pub type Clock = Arc<dyn Fn() -> u64 + Send + Sync>;

/// One decoded frame, RGBA8, rows top to bottom.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// 1, 2, 3 … in capture order, over the feed's life.
    pub seq: u64,
    pub width: u32,
    pub height: u32,
    pub rgba: Arc<Vec<u8>>,
    /// When the decoded frame was ready (console clock).
    pub captured_us: u64,
    /// Capture-to-ready time when the source stamps its frames.
    pub source_latency_us: Option<u64>,
}

/// What a source hands over.
#[derive(Debug, Clone, PartialEq)]
pub struct RawFrame {
    pub width: u32,
    pub height: u32,
    pub rgba: Vec<u8>,
    /// How long ago the sensor captured it, when the source knows.
    pub age_at_delivery_us: Option<u64>,
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum VideoError {
    #[error("no camera {0}")]
    NotFound(String),
    #[error("the camera could not be opened: {0}")]
    Open(String),
    #[error("the camera stopped sending: {0}")]
    Disconnected(String),
    #[error("a frame could not be decoded: {0}")]
    Decode(String),
}

/// A format a camera offers.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CameraMode {
    pub width: u32,
    pub height: u32,
    pub fps: u32,
    /// In words, with the pixel format ("1280x720 30 fps MJPEG").
    pub label: String,
}

/// A source of frames, made and used on its capture thread only (so that it
/// need not be `Send`: nokhwa's camera is not).
pub trait FrameSource {
    /// Opens the device; returns its format in words and the formats it offers.
    ///
    /// # Errors
    /// Why it cannot be opened.
    fn open(&mut self) -> Result<(String, Vec<CameraMode>), VideoError>;
    /// Blocks until the next frame.
    ///
    /// # Errors
    /// The device is gone or sent something undecodable.
    fn next_frame(&mut self) -> Result<RawFrame, VideoError>;
}

/// Newest frame wins: a producer replaces the frame, a reader takes the
/// newest; nothing queues.
#[derive(Debug, Default)]
pub struct FrameSlot {
    inner: Mutex<SlotInner>,
}

#[derive(Debug, Default)]
struct SlotInner {
    latest: Option<Arc<Frame>>,
    /// Frames put in.
    produced: u64,
    /// Frames replaced before anyone read them.
    replaced_unread: u64,
    read_seq: u64,
}

impl FrameSlot {
    pub fn put(&self, frame: Frame) {
        let mut g = self.inner.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        if g.latest.as_ref().is_some_and(|f| f.seq > g.read_seq) {
            g.replaced_unread += 1;
        }
        g.latest = Some(Arc::new(frame));
        g.produced += 1;
    }

    /// The newest frame (the lock is held only to clone an `Arc`).
    pub fn latest(&self) -> Option<Arc<Frame>> {
        let mut g = self.inner.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        let f = g.latest.clone();
        if let Some(f) = &f {
            g.read_seq = g.read_seq.max(f.seq);
        }
        f
    }

    /// (frames put in, frames dropped unread).
    pub fn counts(&self) -> (u64, u64) {
        let g = self.inner.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        (g.produced, g.replaced_unread)
    }
}

/// What a feed is doing.
#[derive(Debug, Clone, PartialEq)]
pub enum FeedState {
    Opening,
    Streaming {
        format: String,
    },
    /// Failed; the next attempt is at `retry_at_us`.
    Lost {
        reason: String,
        attempt: u32,
        retry_at_us: u64,
    },
    Stopped,
}

#[derive(Debug, Clone, PartialEq)]
pub struct FeedStatus {
    pub source: String,
    pub state: FeedState,
    /// The formats the open device offers.
    pub formats: Vec<CameraMode>,
    /// Frames per second over the last second of frames.
    pub fps: f64,
}

/// A capture thread and its slot.
pub struct VideoFeed {
    slot: Arc<FrameSlot>,
    status: Arc<Mutex<FeedStatus>>,
    stop: Arc<AtomicBool>,
    clock: Clock,
}

/// How long a streaming feed may go without a frame before the screen says
/// it stalled.
pub const STALL_AFTER_US: u64 = 1_000_000;

impl VideoFeed {
    /// Starts a capture thread on the source `make` builds there, called
    /// `name` on screen; a failed source is opened again after `retry` (real
    /// time: the thread sleeps, nobody waits on it).
    #[must_use]
    pub fn start(name: &str, make: impl FnOnce() -> Box<dyn FrameSource> + Send + 'static, clock: Clock, retry: Duration) -> Self {
        let slot = Arc::new(FrameSlot::default());
        let status = Arc::new(Mutex::new(FeedStatus {
            source: name.to_owned(),
            state: FeedState::Opening,
            formats: Vec::new(),
            fps: 0.0,
        }));
        let stop = Arc::new(AtomicBool::new(false));
        let (s, st, stp, clk) = (slot.clone(), status.clone(), stop.clone(), clock.clone());
        let spawned = std::thread::Builder::new().name("video capture".into()).spawn(move || {
            let set = |f: &dyn Fn(&mut FeedStatus)| f(&mut st.lock().unwrap_or_else(std::sync::PoisonError::into_inner));
            let mut source = make();
            let mut seq = 0u64;
            let mut attempt = 0u32;
            let mut stamps = std::collections::VecDeque::new();
            while !stp.load(Ordering::Relaxed) {
                set(&|x| x.state = FeedState::Opening);
                let failure = match source.open() {
                    Err(e) => e,
                    Ok((format, formats)) => {
                        set(&|x| {
                            x.state = FeedState::Streaming { format: format.clone() };
                            x.formats = formats.clone();
                        });
                        loop {
                            if stp.load(Ordering::Relaxed) {
                                set(&|x| x.state = FeedState::Stopped);
                                return;
                            }
                            match source.next_frame() {
                                Ok(raw) => {
                                    attempt = 0;
                                    seq += 1;
                                    let now = clk();
                                    stamps.push_back(now);
                                    while stamps.front().is_some_and(|&t| now.saturating_sub(t) > 1_000_000) {
                                        stamps.pop_front();
                                    }
                                    let fps = if stamps.len() > 1 {
                                        (stamps.len() - 1) as f64 / ((now - stamps[0]) as f64 * 1e-6).max(1e-6)
                                    } else {
                                        0.0
                                    };
                                    set(&|x| x.fps = fps);
                                    if raw.rgba.len() != (raw.width as usize) * (raw.height as usize) * 4 {
                                        continue;
                                    }
                                    s.put(Frame {
                                        seq,
                                        width: raw.width,
                                        height: raw.height,
                                        rgba: Arc::new(raw.rgba),
                                        captured_us: now,
                                        source_latency_us: raw.age_at_delivery_us,
                                    });
                                }
                                // one bad frame is skipped; the stream goes on
                                Err(VideoError::Decode(_)) => {}
                                Err(e) => break e,
                            }
                        }
                    }
                };
                attempt += 1;
                let retry_at_us = clk() + retry.as_micros() as u64;
                set(&|x| {
                    x.state = FeedState::Lost {
                        reason: failure.to_string(),
                        attempt,
                        retry_at_us,
                    };
                    x.fps = 0.0;
                });
                stamps.clear();
                // sleep in slices so that a stop is seen soon
                let until = std::time::Instant::now() + retry;
                while std::time::Instant::now() < until && !stp.load(Ordering::Relaxed) {
                    std::thread::sleep(Duration::from_millis(20).min(retry));
                }
            }
            set(&|x| x.state = FeedState::Stopped);
        });
        if let Err(e) = spawned {
            *status.lock().unwrap_or_else(std::sync::PoisonError::into_inner) = FeedStatus {
                source: "video".into(),
                state: FeedState::Lost {
                    reason: format!("no capture thread: {e}"),
                    attempt: 1,
                    retry_at_us: u64::MAX,
                },
                formats: Vec::new(),
                fps: 0.0,
            };
        }
        Self { slot, status, stop, clock }
    }

    #[must_use]
    pub fn latest(&self) -> Option<Arc<Frame>> {
        self.slot.latest()
    }

    #[must_use]
    pub fn status(&self) -> FeedStatus {
        self.status.lock().unwrap_or_else(std::sync::PoisonError::into_inner).clone()
    }

    #[must_use]
    pub fn slot(&self) -> &FrameSlot {
        &self.slot
    }

    /// The sentence the screen shows over the video, if any: the feed is
    /// opening, lost, or has sent nothing for [`STALL_AFTER_US`].
    #[must_use]
    pub fn message(&self) -> Option<String> {
        let now = (self.clock)();
        let st = self.status();
        match &st.state {
            FeedState::Opening => Some(format!("Opening {} …", st.source)),
            FeedState::Stopped => Some(format!("{}: stopped", st.source)),
            FeedState::Lost {
                reason,
                attempt,
                retry_at_us,
            } => Some(format!(
                "{}: {reason}. Retrying in {:.0} s (attempt {attempt}). The robot is not affected.",
                st.source,
                (retry_at_us.saturating_sub(now) as f64 * 1e-6).ceil()
            )),
            FeedState::Streaming { .. } => {
                let age = self.latest().map(|f| now.saturating_sub(f.captured_us));
                match age {
                    None if st.fps == 0.0 => Some(format!("{}: waiting for the first image …", st.source)),
                    Some(a) if a > STALL_AFTER_US => Some(format!(
                        "{}: no new image for {:.1} s (camera stalled?). The robot is not affected.",
                        st.source,
                        a as f64 * 1e-6
                    )),
                    _ => None,
                }
            }
        }
    }
}

impl Drop for VideoFeed {
    /// Asks the thread to end; never waits for it (it may be blocked in a
    /// stalled driver).
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_slot_keeps_only_the_newest_frame_and_counts_the_dropped() {
        let slot = FrameSlot::default();
        let frame = |seq| Frame {
            seq,
            width: 1,
            height: 1,
            rgba: Arc::new(vec![0; 4]),
            captured_us: seq * 10,
            source_latency_us: None,
        };
        assert!(slot.latest().is_none());
        for k in 1..=5 {
            slot.put(frame(k));
        }
        assert_eq!(slot.latest().unwrap().seq, 5);
        // frames 1..4 were replaced before being read
        assert_eq!(slot.counts(), (5, 4));
        slot.put(frame(6));
        assert_eq!(slot.latest().unwrap().seq, 6);
        assert_eq!(slot.counts(), (6, 4));
    }
}
