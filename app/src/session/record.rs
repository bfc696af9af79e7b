//! Session recording in MCAP (the format Foxglove and the `mcap` tools
//! read): one channel per kind of record, JSON messages with a JSON schema
//! each, chunked, and flushed every 0.5 s so that a killed process loses at
//! most that.
//!
//! The control loop never writes a file: it hands records to a bounded
//! channel without waiting (a full channel drops the record and counts it);
//! the named `recorder` thread writes them.

use crate::control::records::{Record, RecordSink};
use crate::session::channels::{CHANNELS, channel, channels};
use crate::session::failure::{DiskProbe, FillingFile, seal, write_failure};
use std::io::{BufWriter, Seek, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError};
use std::time::{Duration, Instant};

/// Where records go: cheap to clone, never blocks.
#[derive(Debug, Clone)]
pub struct ChannelSink {
    tx: SyncSender<Record>,
    dropped: Arc<AtomicU64>,
    /// A sentence for the operator from the recorder thread (disk space, a
    /// write error), taken once.
    notice: Arc<std::sync::Mutex<Option<String>>>,
}

/// Free space on the file system holding `path`, bytes.
///
/// # Errors
/// The file system cannot be asked.
pub fn free_bytes(path: &Path) -> std::io::Result<u64> {
    let dir = if path.is_dir() {
        path
    } else {
        path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."))
    };
    let v = rustix::fs::statvfs(dir)?;
    Ok(v.f_bavail.saturating_mul(v.f_frsize))
}

/// Below this much free space a recording warns.
pub const WARN_FREE_BYTES: u64 = 1 << 30;
/// Below this much it stops (the file is finished and kept), so that the
/// disk never fills up under the console.
pub const STOP_FREE_BYTES: u64 = 100 << 20;

impl ChannelSink {
    /// Records dropped so far.
    #[must_use]
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }
}

impl RecordSink for ChannelSink {
    /// Hands a record to the recorder; drops it (and counts it) when the
    /// recorder is behind or gone.
    fn emit(&self, r: Record) {
        match self.tx.try_send(r) {
            Ok(()) => {}
            Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => {
                self.dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
    }

    /// The recorder's latest sentence for the operator, once.
    fn take_notice(&self) -> Option<String> {
        self.notice.try_lock().ok().and_then(|mut n| n.take())
    }
}

/// The recorder thread and its file.
pub struct Recorder {
    sink: Option<ChannelSink>,
    thread: Option<std::thread::JoinHandle<RecordSummary>>,
    /// Set by [`Recorder::finish`]: the file ends once what was handed over
    /// is written, even while a sink is still held somewhere.
    closing: Arc<AtomicBool>,
    path: PathBuf,
}

/// Why recording could not start or went wrong.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("cannot create the recording {path}: {source}")]
    Create { path: String, source: std::io::Error },
    #[error("the recording {path} cannot be written: {why}")]
    Write { path: String, why: String },
}

/// The file name of a new recording: date, time (UTC) and unit serial.
#[must_use]
pub fn file_name(at: jiff::Timestamp, unit_serial: &str) -> String {
    let serial: String = unit_serial
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() || c == '-' { c } else { '_' })
        .collect();
    format!("dissector-{}-{serial}.mcap", at.strftime("%Y%m%d-%H%M%S"))
}

/// The recording's path: `target` itself, or a new name in it when it is a folder.
#[must_use]
pub fn recording_path(target: &std::path::Path, unit_serial: &str) -> std::path::PathBuf {
    if target.is_dir() {
        target.join(file_name(jiff::Timestamp::now(), unit_serial))
    } else {
        target.to_owned()
    }
}

/// How often the recorder looks for new records (the queue holds seconds' worth).
const POLL_EVERY: Duration = Duration::from_millis(5);

/// How often the open chunk is closed and the file flushed.
pub const FLUSH_EVERY: Duration = Duration::from_millis(500);

fn write_all<W: Write + Seek>(
    w: &mut mcap::Writer<W>,
    ids: &[u16; CHANNELS],
    seq: &mut [u32; CHANNELS],
    epoch_ns: u64,
    r: &Record,
) -> Result<(), mcap::McapError> {
    let ch = channel(r);
    seq[ch] += 1;
    // log and publish times in ns since the Unix epoch (UTC), as MCAP
    // readers expect: the console clock's zero plus the record's time
    let t_ns = epoch_ns.saturating_add(r.t_us().saturating_mul(1000));
    let data = match r {
        Record::Image(i) => {
            use base64::Engine;
            serde_json::to_vec(&serde_json::json!({
                "timestamp": { "sec": t_ns / 1_000_000_000, "nsec": t_ns % 1_000_000_000 },
                "frame_id": "endoscope",
                "format": "jpeg",
                "data": base64::engine::general_purpose::STANDARD.encode(i.jpeg.as_slice()),
            }))
        }
        _ => serde_json::to_vec(r),
    }
    .unwrap_or_default();
    w.write_to_known_channel(
        &mcap::records::MessageHeader {
            channel_id: ids[ch],
            sequence: seq[ch],
            log_time: t_ns,
            publish_time: t_ns,
        },
        &data,
    )
}

/// What the recorder thread ends with.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RecordSummary {
    /// Messages written.
    pub messages: u64,
    /// Records not written: the queue full, or handed over after the
    /// recording stopped (a full disk, a write failure).
    pub dropped: u64,
    /// The write failure, in words.
    pub failure: Option<String>,
    /// Whether the file got its summary and footer (a finished file).
    pub finished: bool,
}

/// How a recording is made.
#[derive(Clone)]
pub struct RecordOptions {
    /// The Unix time of the console clock's zero, ns: log times are it plus
    /// each record's `t_us`.
    pub clock_epoch_unix_ns: u64,
    /// Write over an existing file.
    pub overwrite: bool,
    /// Free space of the recording's file system.
    pub free_bytes: DiskProbe,
    /// How often the recorder asks it.
    pub check_every: Duration,
    /// Fail writes after this many bytes (a disk filling up).
    pub fail_after_bytes: Option<u64>,
}

impl RecordOptions {
    /// The Unix time (ns) of an instant of the monotonic clock.
    #[must_use]
    pub fn epoch_of(start: Instant) -> u64 {
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64);
        now.saturating_sub(start.elapsed().as_nanos() as u64)
    }

    /// A new file, the real disk probe every 5 s, the console clock's zero at `start`.
    #[must_use]
    pub fn new(start: Instant) -> Self {
        Self {
            clock_epoch_unix_ns: Self::epoch_of(start),
            overwrite: false,
            free_bytes: Arc::new(free_bytes),
            check_every: Duration::from_secs(5),
            fail_after_bytes: None,
        }
    }
}

impl Recorder {
    /// Starts recording to `path` (a new file). `metadata` goes into the
    /// file's header metadata (unit serial, console version …).
    ///
    /// # Errors
    /// The file exists (without `overwrite`), cannot be created or its
    /// header written.
    #[allow(clippy::too_many_lines)] // the recorder thread's loop reads best whole
    pub fn start(path: &Path, metadata: &[(&str, String)], opts: RecordOptions) -> Result<Self, RecordError> {
        let RecordOptions {
            clock_epoch_unix_ns: epoch_ns,
            overwrite,
            free_bytes,
            check_every,
            fail_after_bytes,
        } = opts;
        let shown = path.display().to_string();
        if let Ok(free) = free_bytes(path)
            && free < STOP_FREE_BYTES
        {
            return Err(RecordError::Write {
                path: shown,
                why: format!("only {} MB free on its disk", free >> 20),
            });
        }
        // a FIFO or a device would block or swallow the session
        crate::limits::writable_as_file(path, "the recording").map_err(|why| RecordError::Write { path: shown.clone(), why })?;
        let mut open = std::fs::OpenOptions::new();
        open.write(true);
        if overwrite {
            open.create(true).truncate(true);
        } else {
            open.create_new(true);
        }
        let file = open.open(path).map_err(|e| {
            if e.kind() == std::io::ErrorKind::AlreadyExists {
                RecordError::Write {
                    path: shown.clone(),
                    why: "the file exists; give a new name, or --overwrite".into(),
                }
            } else {
                RecordError::Create {
                    path: shown.clone(),
                    source: e,
                }
            }
        })?;
        let file = FillingFile::new(file, fail_after_bytes.unwrap_or(u64::MAX));
        let name = shown.clone();
        let werr = |e: mcap::McapError| RecordError::Write {
            path: name.clone(),
            why: e.to_string(),
        };
        let mut w = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .profile("")
            .library(concat!("dissector-console ", env!("CARGO_PKG_VERSION")))
            .chunk_size(Some(256 * 1024))
            .create(BufWriter::new(file))
            .map_err(werr)?;
        let mut ids = [0u16; CHANNELS];
        for (k, (topic, schema, json_schema)) in channels().into_iter().enumerate() {
            let bytes = serde_json::to_vec(&json_schema).unwrap_or_default();
            let sid = w.add_schema(schema, "jsonschema", &bytes).map_err(werr)?;
            ids[k] = w
                .add_channel(sid, topic, "json", &std::collections::BTreeMap::new())
                .map_err(werr)?;
        }
        let mut entries: std::collections::BTreeMap<String, String> = metadata.iter().map(|(k, v)| ((*k).to_owned(), v.clone())).collect();
        entries.insert("clock_epoch_unix_ns".into(), epoch_ns.to_string());
        entries.insert(
            "time".into(),
            "log_time and publish_time: ns since the Unix epoch (UTC); t_us in each message: the console clock, µs".into(),
        );
        w.write_metadata(&mcap::records::Metadata {
            name: "session".into(),
            metadata: entries,
        })
        .map_err(werr)?;
        w.flush().map_err(werr)?;
        let (tx, rx): (SyncSender<Record>, Receiver<Record>) = std::sync::mpsc::sync_channel(16_384);
        let dropped = Arc::new(AtomicU64::new(0));
        let notice: Arc<std::sync::Mutex<Option<String>>> = Arc::default();
        let (note, where_, dropped_here) = (notice.clone(), path.to_owned(), dropped.clone());
        let closing = Arc::new(AtomicBool::new(false));
        let closing_here = closing.clone();
        let say = move |text: String| {
            if let Ok(mut n) = note.lock() {
                *n = Some(text);
            }
        };
        if let Ok(free) = free_bytes(path)
            && free < WARN_FREE_BYTES
        {
            say(format!("Recording with only {} MB free on the disk.", free >> 20));
        }
        let thread = std::thread::Builder::new()
            .name("recorder".into())
            .spawn(move || {
                let mut seq = [0u32; CHANNELS];
                let mut out = RecordSummary::default();
                let mut last_flush = Instant::now();
                let mut last_disk = Instant::now();
                let mut warned = false;
                let failed = |e: &mcap::McapError, out: &mut RecordSummary| {
                    let why = write_failure(e, &where_, &free_bytes);
                    say(format!(
                        "Recording failed: {why}. What was written before is kept in {}; nothing more is recorded.",
                        where_.display()
                    ));
                    out.failure = Some(why);
                };
                // after a failure: the file finished with what was flushed
                let sealed = |w, out: &mut RecordSummary| {
                    out.finished = seal(w, &where_).is_ok();
                    // what was handed over meanwhile is dropped, and counted
                    while rx.try_recv().is_ok() {
                        dropped_here.fetch_add(1, Ordering::Relaxed);
                    }
                };
                loop {
                    // free disk, every 5 s: warn once when low, stop before full
                    if last_disk.elapsed() >= check_every {
                        last_disk = Instant::now();
                        if let Ok(free) = free_bytes(&where_) {
                            if free < STOP_FREE_BYTES {
                                say(format!(
                                    "Recording stopped: only {} MB left on the disk. What was recorded is kept in {}.",
                                    free >> 20,
                                    where_.display()
                                ));
                                break;
                            }
                            if free < WARN_FREE_BYTES && !warned {
                                warned = true;
                                say(format!("The disk holding the recording has only {} MB free.", free >> 20));
                            }
                        }
                    }
                    // Polled, never waited on: a receiver asleep in the
                    // channel makes every send of the (real-time) control
                    // thread take the channel's wake-up lock, which this
                    // ordinary thread may hold when it is preempted. Polling
                    // keeps the control thread's sends lock-free.
                    let mut any = false;
                    loop {
                        match rx.try_recv() {
                            Ok(r) => {
                                any = true;
                                if let Err(e) = write_all(&mut w, &ids, &mut seq, epoch_ns, &r) {
                                    // said at once; the file is finished
                                    // with what was written before; the
                                    // thread ends, so every record handed
                                    // over from now on is counted as
                                    // dropped by the sink
                                    failed(&e, &mut out);
                                    dropped_here.fetch_add(1, Ordering::Relaxed);
                                    sealed(w, &mut out);
                                    return out;
                                }
                                out.messages += 1;
                            }
                            // every sender gone, or finish asked for with
                            // some still held (a display lost under the
                            // window, whose video tap outlives the loop):
                            // what was handed over is written, then the end
                            Err(std::sync::mpsc::TryRecvError::Empty) if !closing_here.load(Ordering::Acquire) => break,
                            Err(std::sync::mpsc::TryRecvError::Empty | std::sync::mpsc::TryRecvError::Disconnected) => {
                                match w.finish() {
                                    Ok(_) => out.finished = true,
                                    Err(e) => {
                                        failed(&e, &mut out);
                                        sealed(w, &mut out);
                                    }
                                }
                                return out;
                            }
                        }
                    }
                    if !any {
                        std::thread::sleep(POLL_EVERY);
                    }
                    if last_flush.elapsed() >= FLUSH_EVERY {
                        if let Err(e) = w.flush() {
                            failed(&e, &mut out);
                            sealed(w, &mut out);
                            return out;
                        }
                        last_flush = Instant::now();
                    }
                }
                // stopped for the disk: finished; what follows is counted
                // as dropped by the sink (the receiver is gone)
                match w.finish() {
                    Ok(_) => out.finished = true,
                    Err(e) => {
                        failed(&e, &mut out);
                        sealed(w, &mut out);
                    }
                }
                out
            })
            .map_err(|e| RecordError::Create {
                path: path.display().to_string(),
                source: e,
            })?;
        Ok(Self {
            sink: Some(ChannelSink { tx, dropped, notice }),
            thread: Some(thread),
            closing,
            path: path.to_owned(),
        })
    }

    /// Where the control loop hands its records.
    #[must_use]
    pub fn sink(&self) -> ChannelSink {
        self.sink.clone().expect("a running recorder has a sink")
    }

    #[must_use]
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Ends the recording: the file gets its summary and footer (unless
    /// writing failed: then it holds what was written before). What the
    /// recorder did.
    #[must_use]
    pub fn finish(mut self) -> RecordSummary {
        self.closing.store(true, Ordering::Release);
        let dropped = self.sink.take().map(|s| s.dropped);
        let mut out = self.thread.take().map_or_else(RecordSummary::default, |t| {
            t.join().unwrap_or_else(|_| RecordSummary {
                failure: Some("the recorder thread panicked".into()),
                ..RecordSummary::default()
            })
        });
        out.dropped = dropped.map_or(0, |d| d.load(Ordering::Relaxed));
        out
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        self.sink = None;
        self.closing.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::records::LogRecord;
    use crate::session::read::read_messages;

    #[test]
    fn names_carry_date_time_and_serial() {
        let at: jiff::Timestamp = "2026-12-13T08:09:10Z".parse().unwrap();
        assert_eq!(file_name(at, "DSX-0007"), "dissector-20261213-080910-DSX-0007.mcap");
        assert_eq!(file_name(at, "a/b c"), "dissector-20261213-080910-a_b_c.mcap");
    }

    #[test]
    fn a_full_channel_drops_and_counts_instead_of_blocking() {
        let (tx, _rx) = std::sync::mpsc::sync_channel(2);
        let sink = ChannelSink {
            tx,
            dropped: Arc::default(),
            notice: Arc::default(),
        };
        for k in 0..5 {
            sink.emit(Record::Log(LogRecord {
                t_us: k,
                severity: "Info".into(),
                text: "x".into(),
            }));
        }
        assert_eq!(sink.dropped(), 3);
    }

    fn log(k: u64) -> Record {
        Record::Log(LogRecord {
            t_us: k,
            severity: "Info".into(),
            text: format!("line {k}"),
        })
    }

    #[test]
    fn a_disk_too_full_refuses_warns_and_stops_keeping_what_was_recorded() {
        let dir = std::env::temp_dir().join(format!("dissector-disk-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let fixed = |mb: u64| -> DiskProbe { Arc::new(move |_: &Path| Ok(mb << 20)) };
        // under 100 MB: refused, said, no file made
        let opts = |free: DiskProbe| RecordOptions {
            free_bytes: free,
            check_every: Duration::from_millis(20),
            ..RecordOptions::new(Instant::now())
        };
        let e = Recorder::start(&dir.join("a.mcap"), &[], opts(fixed(60))).err().expect("refused");
        assert!(e.to_string().contains("only 60 MB free"), "{e}");
        assert!(!dir.join("a.mcap").exists());
        // under 1 GB: records, with a warning
        let r = Recorder::start(&dir.join("b.mcap"), &[], opts(fixed(500))).unwrap();
        assert!(r.sink().take_notice().unwrap().contains("only 500 MB free"));
        r.sink().emit(log(1));
        assert_eq!(r.finish().messages, 1);
        // a disk that fills during the session: stopped, said, the file kept
        let free_mb = Arc::new(AtomicU64::new(5000));
        let f2 = free_mb.clone();
        let probe: DiskProbe = Arc::new(move |_: &Path| Ok(f2.load(Ordering::Relaxed) << 20));
        let path = dir.join("c.mcap");
        let r = Recorder::start(&path, &[], opts(probe)).unwrap();
        let sink = r.sink();
        for k in 0..10 {
            sink.emit(log(k));
        }
        std::thread::sleep(Duration::from_millis(100));
        assert_eq!(sink.take_notice(), None, "plenty of space: nothing to say");
        free_mb.store(800, Ordering::Relaxed);
        std::thread::sleep(Duration::from_millis(100));
        assert!(sink.take_notice().unwrap().contains("only 800 MB free"));
        free_mb.store(40, Ordering::Relaxed);
        std::thread::sleep(Duration::from_millis(150));
        let n = sink.take_notice().unwrap();
        assert!(n.starts_with("Recording stopped: only 40 MB left") && n.contains("c.mcap"), "{n}");
        sink.emit(log(99)); // after the stop: dropped, not written
        let done = r.finish();
        assert_eq!(done.messages, 10);
        assert!(done.finished);
        assert_eq!(done.dropped, 1);
        let back = read_messages(&path).unwrap();
        assert_eq!(back.len(), 10, "every record before the stop is in the finished file");
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// A display lost under the window ends the session while the screen's
    /// video tap still holds a sink: the recording ends anyway, with every
    /// record handed over before, and what comes after is counted dropped.
    #[test]
    fn finishing_with_a_sink_still_held_ends_the_file_with_what_was_handed_over() {
        let dir = std::env::temp_dir().join(format!("dissector-held-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("held.mcap");
        let r = Recorder::start(&path, &[], RecordOptions::new(Instant::now())).unwrap();
        let held = r.sink();
        for k in 0..25 {
            held.emit(log(k));
        }
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || tx.send(r.finish()));
        let done = rx
            .recv_timeout(Duration::from_secs(10))
            .expect("finish returns while a sink is held");
        assert!(done.finished && done.failure.is_none(), "{done:?}");
        assert_eq!(done.messages, 25);
        held.emit(log(99));
        assert_eq!(held.dropped(), 1, "after the end: counted, not written");
        assert_eq!(read_messages(&path).unwrap().len(), 25);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn free_space_is_read_for_a_file_to_be() {
        let free = free_bytes(&std::env::temp_dir().join("not-yet-there.mcap")).unwrap();
        assert!(free > 0);
    }

    #[test]
    fn a_write_that_fails_says_why_at_once_counts_what_follows_and_keeps_what_was_written() {
        let dir = std::env::temp_dir().join(format!("dissector-fill-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("f.mcap");
        let r = Recorder::start(
            &path,
            &[],
            RecordOptions {
                fail_after_bytes: Some(200_000),
                ..RecordOptions::new(Instant::now())
            },
        )
        .unwrap();
        let sink = r.sink();
        // about 60 bytes a record compressed: the disk fills within seconds' worth
        let mut k = 0;
        let notice = loop {
            for _ in 0..2000 {
                sink.emit(Record::Log(LogRecord {
                    t_us: k,
                    severity: "Info".into(),
                    text: format!("line {k} {}", k.wrapping_mul(0x9E37_79B9_7F4A_7C15)),
                }));
                k += 1;
            }
            std::thread::sleep(Duration::from_millis(20));
            if let Some(n) = sink.take_notice() {
                break n;
            }
            assert!(k < 2_000_000, "never failed");
        };
        assert!(notice.starts_with("Recording failed: the disk is full: "), "{notice}");
        assert!(notice.contains("f.mcap"), "{notice}");
        for _ in 0..10 {
            sink.emit(log(k));
        }
        let done = r.finish();
        assert!(done.failure.as_deref().unwrap().starts_with("the disk is full"), "{done:?}");
        // finished all the same: cut back to the last records flushed whole
        // and closed (DataEnd, footer)
        assert!(done.finished, "{done:?}");
        assert!(done.dropped >= 10, "{done:?}");
        // what was flushed before is there, in order, and said to be cut short
        let back = crate::session::read::read_recording(&path).unwrap();
        assert!(back.messages.len() > 100, "{}", back.messages.len());
        assert!(!back.damage.any(), "a finished file: {:?}", back.damage);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn an_existing_file_is_refused_without_overwrite_and_times_are_utc() {
        let dir = std::env::temp_dir().join(format!("dissector-exists-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("e.mcap");
        std::fs::write(&path, b"precious").unwrap();
        let e = Recorder::start(&path, &[], RecordOptions::new(Instant::now())).err().unwrap();
        assert!(e.to_string().contains("--overwrite"), "{e}");
        assert_eq!(std::fs::read(&path).unwrap(), b"precious");
        let start = Instant::now();
        let opts = RecordOptions {
            overwrite: true,
            ..RecordOptions::new(start)
        };
        let epoch = opts.clock_epoch_unix_ns;
        let r = Recorder::start(&path, &[("unit_serial", "X".into())], opts).unwrap();
        r.sink().emit(log(2_000_000));
        assert!(r.finish().finished);
        let back = crate::session::read::read_recording(&path).unwrap();
        assert!(!back.damage.any(), "{:?}", back.damage);
        let (_, t_ns, _) = &back.messages[0];
        assert_eq!(*t_ns, epoch + 2_000_000_000);
        // after 2026-01-01 in UTC, nanoseconds
        assert!(*t_ns > 1_767_225_600_000_000_000, "{t_ns}");
        assert_eq!(back.clock_epoch_unix_ns(), epoch);
        assert_eq!(back.metadata["unit_serial"], "X");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
