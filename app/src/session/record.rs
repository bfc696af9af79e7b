//! Session recording in MCAP (the format Foxglove and the `mcap` tools
//! read): one channel per kind of record, JSON messages with a JSON schema
//! each, chunked, and flushed every 0.5 s so that a killed process loses at
//! most that.
//!
//! The control loop never writes a file: it hands records to a bounded
//! channel without waiting (a full channel drops the record and counts it);
//! the named `recorder` thread writes them.

use crate::control::records::{Record, RecordSink};
use serde_json::json;
use std::io::{BufWriter, Seek, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError};
use std::time::{Duration, Instant};

/// The MCAP channel of each kind of record, in [`channels`] order.
fn channel(r: &Record) -> usize {
    match r {
        Record::Tick(_) => 0,
        Record::Input(_) => 1,
        Record::Log(_) => 2,
        Record::Fault(_) => 3,
        Record::Stats(_) => 4,
    }
}

/// (topic, schema name, JSON schema) of each channel, in [`channel`] order.
fn channels() -> [(&'static str, &'static str, serde_json::Value); 5] {
    let joints = json!({
        "type": ["object", "null"],
        "properties": {
            "q_p": {"type": "number", "description": "proximal translation, mm"},
            "d_p": {"type": "number", "description": "proximal pull, mm"},
            "phi_p": {"type": "number", "description": "proximal rotation, rad"},
            "q_d": {"type": "number", "description": "distal translation, mm"},
            "d_d": {"type": "number", "description": "distal pull, mm"},
            "phi_d": {"type": "number", "description": "distal rotation, rad"}
        }
    });
    let counts = json!({"type": ["array", "null"], "items": {"type": "integer"}, "minItems": 6, "maxItems": 6});
    let log = json!({
        "type": "object",
        "properties": {
            "t_us": {"type": "integer"},
            "severity": {"type": "string", "enum": ["Info", "Warning", "Error"]},
            "text": {"type": "string"}
        },
        "required": ["t_us", "severity", "text"]
    });
    [
        (
            "/control/tick",
            "dissector.ControlTick",
            json!({
                "type": "object",
                "properties": {
                    "t_us": {"type": "integer", "description": "console clock, microseconds"},
                    "mode": {"type": "string", "enum": ["segment", "tip"]},
                    "segment": {"type": "string", "enum": ["proximal", "distal"]},
                    "deadman": {"type": "boolean"},
                    "enabled": {"type": "boolean"},
                    "estop": {"type": "boolean"},
                    "commanded": joints,
                    "measured": joints,
                    "motor_targets": counts,
                    "magnetic_counts": counts,
                    "ik_status": {"type": ["string", "null"]},
                    "ik_us": {"type": ["number", "null"], "description": "wall time of the inverse solve, microseconds"},
                    "ik_iterations": {"type": ["integer", "null"], "description": "FK + Jacobian evaluations of the solve"},
                    "out_of_reach": {"type": "boolean"},
                    "work_us": {"type": "number"}
                },
                "required": ["t_us", "mode", "segment", "deadman", "enabled", "estop"]
            }),
        ),
        (
            "/input",
            "dissector.Input",
            json!({
                "type": "object",
                "properties": {
                    "t_us": {"type": "integer"},
                    "source": {"type": "string"},
                    "x": {"type": "number"}, "y": {"type": "number"},
                    "advance": {"type": "number"}, "retract": {"type": "number"},
                    "deadman": {"type": "boolean"}, "clutch": {"type": "boolean"},
                    "segment": {"type": ["string", "null"], "enum": ["proximal", "distal", null]},
                    "toggle_segment": {"type": "boolean"}, "estop": {"type": "boolean"}
                },
                "required": ["t_us", "source", "x", "y", "deadman"]
            }),
        ),
        ("/log", "dissector.Log", log.clone()),
        ("/device/fault", "dissector.Fault", log),
        (
            "/control/stats",
            "dissector.LoopStats",
            json!({
                "type": "object",
                "properties": {
                    "t_us": {"type": "integer"},
                    "rate_hz": {"type": "number"},
                    "jitter_p99_us": {"type": "number"},
                    "overruns": {"type": "integer"},
                    "late_ticks": {"type": "integer"},
                    "latency_p99_us": {"type": "number"},
                    "work_p99_us": {"type": "number"}
                },
                "required": ["t_us", "rate_hz"]
            }),
        ),
    ]
}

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

/// Free space of the file system holding a path, bytes.
pub type DiskProbe = Arc<dyn Fn(&Path) -> std::io::Result<u64> + Send + Sync>;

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
    thread: Option<std::thread::JoinHandle<Result<u64, String>>>,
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

fn write_all<W: Write + Seek>(w: &mut mcap::Writer<W>, ids: &[u16; 5], seq: &mut [u32; 5], r: &Record) -> Result<(), String> {
    let data = serde_json::to_vec(r).map_err(|e| e.to_string())?;
    let ch = channel(r);
    seq[ch] += 1;
    let t_ns = r.t_us() * 1000;
    w.write_to_known_channel(
        &mcap::records::MessageHeader {
            channel_id: ids[ch],
            sequence: seq[ch],
            log_time: t_ns,
            publish_time: t_ns,
        },
        &data,
    )
    .map_err(|e| e.to_string())
}

impl Recorder {
    /// Starts recording to `path` (a new file). `metadata` goes into the
    /// file's header metadata (unit serial, console version …).
    ///
    /// # Errors
    /// The file cannot be created or its header written.
    pub fn start(path: &Path, metadata: &[(&str, String)]) -> Result<Self, RecordError> {
        Self::start_with(path, metadata, Arc::new(free_bytes), Duration::from_secs(5))
    }

    /// [`Self::start`] with the free-space probe and how often the recorder
    /// asks it (a test's small or filling disk).
    ///
    /// # Errors
    /// As [`Self::start`].
    pub fn start_with(path: &Path, metadata: &[(&str, String)], free_bytes: DiskProbe, check_every: Duration) -> Result<Self, RecordError> {
        if let Ok(free) = free_bytes(path)
            && free < STOP_FREE_BYTES
        {
            return Err(RecordError::Write {
                path: path.display().to_string(),
                why: format!("only {} MB free on its disk", free >> 20),
            });
        }
        // a FIFO or a device would block or swallow the session
        crate::limits::writable_as_file(path, "the recording").map_err(|why| RecordError::Write {
            path: path.display().to_string(),
            why,
        })?;
        let file = std::fs::File::create(path).map_err(|e| RecordError::Create {
            path: path.display().to_string(),
            source: e,
        })?;
        let name = path.display().to_string();
        let werr = |e: mcap::McapError| RecordError::Write {
            path: name.clone(),
            why: e.to_string(),
        };
        let mut w = mcap::WriteOptions::new()
            .compression(None)
            .profile("")
            .library(concat!("dissector-console ", env!("CARGO_PKG_VERSION")))
            .chunk_size(Some(256 * 1024))
            .create(BufWriter::new(file))
            .map_err(werr)?;
        let mut ids = [0u16; 5];
        for (k, (topic, schema, json_schema)) in channels().into_iter().enumerate() {
            let bytes = serde_json::to_vec(&json_schema).expect("a JSON value serialises");
            let sid = w.add_schema(schema, "jsonschema", &bytes).map_err(werr)?;
            ids[k] = w
                .add_channel(sid, topic, "json", &std::collections::BTreeMap::new())
                .map_err(werr)?;
        }
        let meta = mcap::records::Metadata {
            name: "session".into(),
            metadata: metadata.iter().map(|(k, v)| ((*k).to_owned(), v.clone())).collect(),
        };
        w.write_metadata(&meta).map_err(werr)?;
        w.flush().map_err(werr)?;
        let (tx, rx): (SyncSender<Record>, Receiver<Record>) = std::sync::mpsc::sync_channel(16_384);
        let dropped = Arc::new(AtomicU64::new(0));
        let notice: Arc<std::sync::Mutex<Option<String>>> = Arc::default();
        let (note, where_) = (notice.clone(), path.to_owned());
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
                let mut seq = [0u32; 5];
                let mut written = 0u64;
                let mut last_flush = Instant::now();
                let mut last_disk = Instant::now();
                let mut warned = false;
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
                    match rx.try_recv() {
                        Ok(r) => {
                            write_all(&mut w, &ids, &mut seq, &r)?;
                            written += 1;
                            // drain what queued meanwhile
                            while let Ok(r) = rx.try_recv() {
                                write_all(&mut w, &ids, &mut seq, &r)?;
                                written += 1;
                            }
                        }
                        Err(std::sync::mpsc::TryRecvError::Empty) => std::thread::sleep(POLL_EVERY),
                        Err(std::sync::mpsc::TryRecvError::Disconnected) => break,
                    }
                    if last_flush.elapsed() >= FLUSH_EVERY {
                        w.flush().map_err(|e| e.to_string())?;
                        last_flush = Instant::now();
                    }
                }
                w.finish().map_err(|e| e.to_string())?;
                Ok(written)
            })
            .map_err(|e| RecordError::Create {
                path: path.display().to_string(),
                source: e,
            })?;
        Ok(Self {
            sink: Some(ChannelSink { tx, dropped, notice }),
            thread: Some(thread),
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

    /// Ends the recording: the file gets its summary and footer. Returns the
    /// number of messages written.
    ///
    /// # Errors
    /// Writing failed (the file holds what was flushed before).
    pub fn finish(mut self) -> Result<u64, RecordError> {
        self.sink = None;
        let r = self
            .thread
            .take()
            .map_or(Ok(0), |t| t.join().unwrap_or_else(|_| Err("the recorder thread panicked".into())));
        r.map_err(|why| RecordError::Write {
            path: self.path.display().to_string(),
            why,
        })
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        self.sink = None;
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
        let e = Recorder::start_with(&dir.join("a.mcap"), &[], fixed(60), Duration::from_millis(20))
            .err()
            .expect("refused");
        assert!(e.to_string().contains("only 60 MB free"), "{e}");
        assert!(!dir.join("a.mcap").exists());
        // under 1 GB: records, with a warning
        let r = Recorder::start_with(&dir.join("b.mcap"), &[], fixed(500), Duration::from_millis(20)).unwrap();
        assert!(r.sink().take_notice().unwrap().contains("only 500 MB free"));
        r.sink().emit(log(1));
        assert_eq!(r.finish().unwrap(), 1);
        // a disk that fills during the session: stopped, said, the file kept
        let free_mb = Arc::new(AtomicU64::new(5000));
        let f2 = free_mb.clone();
        let probe: DiskProbe = Arc::new(move |_: &Path| Ok(f2.load(Ordering::Relaxed) << 20));
        let path = dir.join("c.mcap");
        let r = Recorder::start_with(&path, &[], probe, Duration::from_millis(20)).unwrap();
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
        assert_eq!(r.finish().unwrap(), 10);
        let back = read_messages(&path).unwrap();
        assert_eq!(back.len(), 10, "every record before the stop is in the finished file");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn free_space_is_read_for_a_file_to_be() {
        let free = free_bytes(&std::env::temp_dir().join("not-yet-there.mcap")).unwrap();
        assert!(free > 0);
    }
}
