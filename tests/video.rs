//! The video pipeline fed synthetic frames (no camera): newest frame wins, a
//! stalled or vanished source gives its message and the reader never waits,
//! the feed reconnects, a snapshot is a valid PNG.

use dissector_console::video::feed::{Clock, FeedState, FrameSource, RawFrame, VideoError, VideoFeed};
use dissector_console::video::snapshot::save_snapshot;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, channel};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// What the test tells its source to do next.
enum Step {
    Frame(u8),
    /// Fail as an unplugged camera does.
    Vanish,
}

/// A source that does what the test says, and blocks (a stalled camera)
/// while the test says nothing.
struct Scripted {
    steps: Arc<Mutex<Receiver<Step>>>,
    opens: Arc<AtomicU64>,
}

impl FrameSource for Scripted {
    fn open(&mut self) -> Result<(String, Vec<dissector_console::video::feed::CameraMode>), VideoError> {
        self.opens.fetch_add(1, Ordering::SeqCst);
        Ok(("4x2 synthetic".into(), Vec::new()))
    }
    fn next_frame(&mut self) -> Result<RawFrame, VideoError> {
        match self.steps.lock().unwrap().recv() {
            Ok(Step::Frame(v)) => Ok(RawFrame {
                width: 4,
                height: 2,
                rgba: vec![v; 4 * 2 * 4],
                age_at_delivery_us: Some(3_000),
            }),
            Ok(Step::Vanish) => Err(VideoError::Disconnected("device unplugged".into())),
            // the test is over
            Err(_) => Err(VideoError::Disconnected("closed".into())),
        }
    }
}

fn feed(clock: Clock) -> (VideoFeed, std::sync::mpsc::Sender<Step>, Arc<AtomicU64>) {
    let (tx, rx) = channel();
    let opens = Arc::new(AtomicU64::new(0));
    let (steps, o) = (Arc::new(Mutex::new(rx)), opens.clone());
    let f = VideoFeed::start(
        "Synthetic",
        move || Box::new(Scripted { steps, opens: o }),
        clock,
        Duration::from_millis(50),
    );
    (f, tx, opens)
}

/// Waits (bounded) for a condition the capture thread brings about.
fn eventually(what: &str, mut f: impl FnMut() -> bool) {
    let until = Instant::now() + Duration::from_secs(10);
    while !f() {
        assert!(Instant::now() < until, "timed out waiting for: {what}");
        std::thread::sleep(Duration::from_millis(2));
    }
}

fn manual_clock() -> (Clock, Arc<AtomicU64>) {
    let t = Arc::new(AtomicU64::new(1_000_000));
    let t2 = t.clone();
    (Arc::new(move || t2.load(Ordering::SeqCst)), t)
}

#[test]
fn the_reader_gets_the_newest_frame_and_nothing_queues() {
    let (clock, _) = manual_clock();
    let (f, tx, _) = feed(clock);
    for v in 1..=50u8 {
        tx.send(Step::Frame(v)).unwrap();
    }
    eventually("all 50 frames produced", || f.slot().counts().0 == 50);
    let newest = f.latest().unwrap();
    assert_eq!(newest.seq, 50);
    assert_eq!(newest.rgba[0], 50, "the newest frame's pixels");
    // frames the reader never saw were dropped, not queued
    let (produced, dropped) = f.slot().counts();
    assert_eq!(produced, 50);
    assert!(dropped >= 40, "dropped {dropped}");
    assert_eq!(f.latest().unwrap().seq, 50, "reading again gives the same newest frame");
    assert_eq!(newest.source_latency_us, Some(3_000));
}

#[test]
fn a_stalled_source_is_reported_and_never_blocks_the_reader() {
    let (clock, t) = manual_clock();
    let (f, tx, _) = feed(clock);
    tx.send(Step::Frame(7)).unwrap();
    eventually("the first frame", || f.latest().is_some());
    assert_eq!(f.message(), None, "streaming: no message");
    // the source now blocks; time passes on the console's clock
    t.fetch_add(1_500_000, Ordering::SeqCst);
    // The reader's calls return while the source is still blocked: the
    // source gets its next step only after them, so a reader that waited
    // on it would never return. The deadline turns that hang into a
    // failure; it measures no speed.
    let f = Arc::new(f);
    let reader = std::thread::spawn({
        let f = f.clone();
        move || (f.message(), f.latest())
    });
    let deadline = Instant::now() + Duration::from_secs(30);
    while !reader.is_finished() {
        assert!(Instant::now() < deadline, "the reader waits on the blocked source");
        std::thread::sleep(Duration::from_millis(1));
    }
    let (m, latest) = reader.join().unwrap();
    let m = m.expect("a stall message");
    assert!(m.contains("no new image for 1.5 s") && m.contains("robot is not affected"), "{m}");
    assert_eq!(latest.unwrap().seq, 1, "the last frame stays on screen");
    // a new frame clears it
    tx.send(Step::Frame(8)).unwrap();
    eventually("the second frame", || f.latest().is_some_and(|x| x.seq == 2));
    assert_eq!(f.message(), None);
}

#[test]
fn a_vanished_source_says_why_retries_and_comes_back() {
    let (clock, _) = manual_clock();
    let (f, tx, opens) = feed(clock);
    tx.send(Step::Frame(1)).unwrap();
    eventually("the first frame", || f.latest().is_some());
    tx.send(Step::Vanish).unwrap();
    eventually("lost", || matches!(f.status().state, FeedState::Lost { .. }));
    let m = f.message().unwrap();
    assert!(m.contains("device unplugged") && m.contains("Retrying"), "{m}");
    assert_eq!(f.latest().unwrap().seq, 1, "what was shown is kept");
    // the feed opens the source again by itself
    eventually("reopened", || opens.load(Ordering::SeqCst) >= 2);
    tx.send(Step::Frame(2)).unwrap();
    eventually("streaming again", || f.latest().is_some_and(|x| x.seq == 2));
    assert!(matches!(f.status().state, FeedState::Streaming { .. }));
}

#[test]
fn a_snapshot_of_a_frame_is_a_png_named_by_time() {
    let (clock, _) = manual_clock();
    let (f, tx, _) = feed(clock);
    tx.send(Step::Frame(200)).unwrap();
    eventually("a frame", || f.latest().is_some());
    let fr = f.latest().unwrap();
    let dir = std::env::temp_dir().join(format!("dissector-video-test-{}", std::process::id()));
    let at: jiff::Timestamp = "2026-12-13T10:11:12.345Z".parse().unwrap();
    let path = save_snapshot(&dir, fr.width, fr.height, &fr.rgba, at).unwrap();
    assert!(path.ends_with("endoscope-20261213-101112.345.png"), "{}", path.display());
    let bytes = std::fs::read(&path).unwrap();
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
    let img = image::load_from_memory(&bytes).unwrap().to_rgba8();
    assert_eq!(img.dimensions(), (4, 2));
    assert!(img.pixels().all(|p| p.0 == [200; 4]));
    let _ = std::fs::remove_dir_all(&dir);
}
