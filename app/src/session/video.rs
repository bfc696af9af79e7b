//! The endoscope video into the recording: the screen offers the panel's
//! image at most [`MAX_RATE_HZ`] times a second; a `video encode` thread
//! makes it a JPEG and hands it to the recording as one more record. The
//! screen never waits: an image offered while the encoder is still busy
//! with the last one is dropped and counted, and the screen does not even
//! read its pixels back then ([`VideoTap::wants`]).

use crate::control::records::{ImageRecord, Record, RecordSink};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{SyncSender, TrySendError};

/// The most images a second the recording takes.
pub const MAX_RATE_HZ: u64 = 15;
/// JPEG quality (0-100).
const QUALITY: u8 = 80;

/// One image to encode: (console clock µs, width, height, RGBA rows).
type Raw = (u64, u32, u32, Vec<u8>);

/// The screen's end of the video recording.
pub struct VideoTap {
    tx: SyncSender<Raw>,
    busy: Arc<AtomicBool>,
    dropped: Arc<AtomicU64>,
    encoded: Arc<AtomicU64>,
    last_us: Option<u64>,
}

impl VideoTap {
    /// Starts the encoder thread, handing its images to `sink`.
    ///
    /// # Errors
    /// The thread could not be started.
    pub fn start(sink: Box<dyn RecordSink + Send>) -> std::io::Result<Self> {
        let (tx, rx) = std::sync::mpsc::sync_channel::<Raw>(1);
        let busy = Arc::new(AtomicBool::new(false));
        let (encoded, dropped) = (Arc::new(AtomicU64::new(0)), Arc::new(AtomicU64::new(0)));
        let (b, e, d) = (busy.clone(), encoded.clone(), dropped.clone());
        std::thread::Builder::new().name("video encode".into()).spawn(move || {
            // the screen's thread is the only sender: waiting here is fine
            while let Ok((t_us, w, h, rgba)) = rx.recv() {
                match jpeg(w, h, &rgba) {
                    Some(bytes) => {
                        sink.emit(Record::Image(ImageRecord {
                            t_us,
                            jpeg: Arc::new(bytes),
                        }));
                        e.fetch_add(1, Ordering::Relaxed);
                    }
                    None => {
                        d.fetch_add(1, Ordering::Relaxed);
                    }
                }
                b.store(false, Ordering::Release);
            }
        })?;
        Ok(Self {
            tx,
            busy,
            dropped,
            encoded,
            last_us: None,
        })
    }

    /// Whether an image at `now_us` would be taken: due by the rate, and
    /// the encoder free (otherwise the image is counted as dropped, and the
    /// caller need not read its pixels).
    pub fn wants(&mut self, now_us: u64) -> bool {
        let due = self.last_us.is_none_or(|t| now_us.saturating_sub(t) >= 1_000_000 / MAX_RATE_HZ);
        if !due {
            return false;
        }
        if self.busy.load(Ordering::Acquire) {
            self.dropped.fetch_add(1, Ordering::Relaxed);
            self.last_us = Some(now_us);
            return false;
        }
        true
    }

    /// Hands one image over (never waits).
    pub fn offer(&mut self, t_us: u64, width: u32, height: u32, rgba: Vec<u8>) {
        self.last_us = Some(t_us);
        self.busy.store(true, Ordering::Release);
        match self.tx.try_send((t_us, width, height, rgba)) {
            Ok(()) => {}
            Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => {
                self.busy.store(false, Ordering::Release);
                self.dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
    }

    /// (images encoded, images dropped) so far.
    #[must_use]
    pub fn counts(&self) -> (u64, u64) {
        (self.encoded.load(Ordering::Relaxed), self.dropped.load(Ordering::Relaxed))
    }
}

/// RGBA rows as a JPEG.
fn jpeg(w: u32, h: u32, rgba: &[u8]) -> Option<Vec<u8>> {
    if rgba.len() != (w as usize) * (h as usize) * 4 || w == 0 || h == 0 {
        return None;
    }
    let rgb: Vec<u8> = rgba.chunks_exact(4).flat_map(|p| [p[0], p[1], p[2]]).collect();
    let mut out = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, QUALITY)
        .encode(&rgb, w, h, image::ExtendedColorType::Rgb8)
        .ok()?;
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Mutex;

    struct Collect(Arc<Mutex<Vec<Record>>>);
    impl RecordSink for Collect {
        fn emit(&self, r: Record) {
            self.0.lock().unwrap().push(r);
        }
        fn take_notice(&self) -> Option<String> {
            None
        }
    }

    #[test]
    fn images_are_encoded_at_most_at_the_rate_and_dropped_when_busy() {
        let got = Arc::new(Mutex::new(Vec::new()));
        let mut tap = VideoTap::start(Box::new(Collect(got.clone()))).unwrap();
        let (w, h) = (64, 48);
        let px: Vec<u8> = (0..w * h * 4).map(|k| (k % 251) as u8).collect();
        assert!(tap.wants(0));
        tap.offer(0, w, h, px.clone());
        // within the rate's period: not wanted
        assert!(!tap.wants(10_000));
        while got.lock().unwrap().is_empty() {
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
        std::thread::sleep(std::time::Duration::from_millis(5));
        assert!(tap.wants(100_000));
        tap.offer(100_000, w, h, px);
        while got.lock().unwrap().len() < 2 {
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
        let recs = got.lock().unwrap();
        let Record::Image(i) = &recs[1] else { panic!() };
        assert_eq!(i.t_us, 100_000);
        // a JPEG: SOI and EOI markers, decodable at its size
        assert_eq!(&i.jpeg[..2], &[0xff, 0xd8]);
        let back = image::load_from_memory_with_format(&i.jpeg, image::ImageFormat::Jpeg).unwrap();
        assert_eq!((back.width(), back.height()), (w, h));
        assert_eq!(tap.counts().0, 2);
        // a bad image is dropped, not encoded
        assert!(jpeg(4, 4, &[0; 10]).is_none());
    }
}
