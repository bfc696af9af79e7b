//! Reading a console recording back, trusting nothing in it: every length
//! checked against the file before it is followed, every chunk's CRC
//! checked before its messages are used, a damaged chunk skipped (the next
//! one found through the summary's chunk index, or by looking for the next
//! chunk that holds), and every loss reported: where, why, which time span,
//! how many messages.
//!
//! Written here rather than read through the `mcap` crate's reader, which
//! stops at the first damaged record (and trusts the lengths it reads: a
//! length near 2^64 overflowed its arithmetic); the format is the MCAP
//! specification's, records (opcode u8, length u64, body) little-endian.

#![cfg_attr(not(test), deny(clippy::unwrap_used, clippy::indexing_slicing))]

use crate::limits;
use std::collections::BTreeMap;
use std::path::Path;

/// One message: topic, log time (ns since the Unix epoch), the JSON message.
pub type Message = (String, u64, serde_json::Value);

/// What of a recording could not be used.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Damage {
    /// Each damaged region: byte offset, length, why, and the time span
    /// (log time, ns) it held when that is known.
    pub regions: Vec<DamagedRegion>,
    /// Messages the file's summary says it holds, when its summary is intact.
    pub messages_expected: Option<u64>,
    /// Messages read (JSON or not).
    pub messages_read: u64,
    /// The file ends without its summary: a session cut short (killed), or
    /// a damaged tail.
    pub cut_short: bool,
}

#[derive(Debug, Clone, PartialEq)]
pub struct DamagedRegion {
    pub offset: u64,
    pub bytes: u64,
    pub why: String,
    pub span_ns: Option<(u64, u64)>,
}

impl Damage {
    /// Whether anything was lost.
    #[must_use]
    pub fn any(&self) -> bool {
        !self.regions.is_empty() || self.cut_short || self.messages_lost().is_some_and(|n| n > 0)
    }

    /// Messages lost, when the summary says how many there were.
    #[must_use]
    pub fn messages_lost(&self) -> Option<u64> {
        self.messages_expected.map(|e| e.saturating_sub(self.messages_read))
    }

    /// In words, for the person: what was lost, where and when (log times
    /// given as seconds after `t0_ns`).
    #[must_use]
    pub fn sentence(&self, t0_ns: u64) -> String {
        let mut parts = Vec::new();
        if let Some(n) = self.messages_lost().filter(|&n| n > 0) {
            parts.push(format!("{n} messages lost"));
        }
        for r in self.regions.iter().take(5) {
            let s = |t: u64| t.saturating_sub(t0_ns) as f64 * 1e-9;
            let when = r.span_ns.map_or(String::new(), |(a, b)| {
                if a == b {
                    format!(", from {:.2} s", s(a))
                } else {
                    format!(", {:.2}-{:.2} s", s(a), s(b))
                }
            });
            parts.push(format!("{} bytes at byte {} ({}{when})", r.bytes, r.offset, r.why));
        }
        if self.regions.len() > 5 {
            parts.push(format!("and {} more damaged regions", self.regions.len() - 5));
        }
        if self.cut_short {
            parts.push("the file ends without its summary (cut short)".into());
        }
        if parts.is_empty() {
            "intact".into()
        } else {
            format!("damaged: {}", parts.join("; "))
        }
    }

    /// The report as JSON (for `validate` and the headless demo).
    #[must_use]
    pub fn json(&self) -> serde_json::Value {
        serde_json::json!({
            "damaged": self.any(),
            "messages_read": self.messages_read,
            "messages_expected": self.messages_expected,
            "messages_lost": self.messages_lost(),
            "cut_short": self.cut_short,
            "regions": self.regions.iter().map(|r| serde_json::json!({
                "offset": r.offset, "bytes": r.bytes, "why": r.why,
                "span_ns": r.span_ns.map(|(a, b)| [a, b]),
            })).collect::<Vec<_>>(),
        })
    }
}

/// A recording as read: its messages in file order, its metadata, and what
/// was lost.
#[derive(Debug, Clone, Default)]
pub struct RecordingFile {
    pub messages: Vec<Message>,
    /// Every metadata record's entries (later records win).
    pub metadata: BTreeMap<String, String>,
    pub damage: Damage,
}

impl RecordingFile {
    /// The Unix time (ns) of the console clock's zero, from the metadata
    /// (recordings before it had none: their log times were the clock's).
    #[must_use]
    pub fn clock_epoch_unix_ns(&self) -> u64 {
        self.metadata.get("clock_epoch_unix_ns").and_then(|s| s.parse().ok()).unwrap_or(0)
    }
}

/// Every message of a console recording, in file order: (topic, log time
/// ns, the JSON message); messages that are not JSON are skipped. Damage is
/// skipped too: [`read_recording`] says what was lost.
///
/// # Errors
/// The file cannot be read, is larger than [`limits::RECORDING`] allows,
/// or is not MCAP.
pub fn read_messages(path: &Path) -> Result<Vec<Message>, String> {
    read_recording(path).map(|r| r.messages)
}

/// The recording at `path`, with its metadata and its damage.
///
/// # Errors
/// As [`read_messages`].
pub fn read_recording(path: &Path) -> Result<RecordingFile, String> {
    let bytes = limits::read_bytes(path, limits::RECORDING).map_err(|e| e.to_string())?;
    recording_of(&path.display().to_string(), &bytes)
}

/// [`read_messages`] of the bytes of a file named `name`.
///
/// # Errors
/// Not MCAP.
pub fn messages_of(name: &str, bytes: &[u8]) -> Result<Vec<Message>, String> {
    recording_of(name, bytes).map(|r| r.messages)
}

const MAGIC: &[u8] = b"\x89MCAP0\r\n";
const OP_FOOTER: u8 = 0x02;
const OP_CHANNEL: u8 = 0x04;
const OP_MESSAGE: u8 = 0x05;
const OP_CHUNK: u8 = 0x06;
const OP_CHUNK_INDEX: u8 = 0x08;
const OP_STATISTICS: u8 = 0x0B;
const OP_METADATA: u8 = 0x0C;
const OP_DATA_END: u8 = 0x0F;
/// The largest uncompressed chunk taken (the console writes 256 KiB chunks).
const MAX_CHUNK_BYTES: u64 = 256 * 1024 * 1024;

/// A bounds-checked reader over one record's body.
struct Body<'a> {
    b: &'a [u8],
    at: usize,
}

impl<'a> Body<'a> {
    fn new(b: &'a [u8]) -> Self {
        Self { b, at: 0 }
    }
    fn take(&mut self, n: usize) -> Option<&'a [u8]> {
        let end = self.at.checked_add(n)?;
        let s = self.b.get(self.at..end)?;
        self.at = end;
        Some(s)
    }
    fn u16(&mut self) -> Option<u16> {
        Some(u16::from_le_bytes(self.take(2)?.try_into().ok()?))
    }
    fn u32(&mut self) -> Option<u32> {
        Some(u32::from_le_bytes(self.take(4)?.try_into().ok()?))
    }
    fn u64(&mut self) -> Option<u64> {
        Some(u64::from_le_bytes(self.take(8)?.try_into().ok()?))
    }
    fn string(&mut self) -> Option<String> {
        let n = usize::try_from(self.u32()?).ok()?;
        String::from_utf8(self.take(n)?.to_vec()).ok()
    }
    fn rest(&mut self) -> &'a [u8] {
        let s = self.b.get(self.at..).unwrap_or_default();
        self.at = self.b.len();
        s
    }
    fn string_map(&mut self) -> Option<BTreeMap<String, String>> {
        let n = usize::try_from(self.u32()?).ok()?;
        let mut inner = Body::new(self.take(n)?);
        let mut m = BTreeMap::new();
        while inner.at < inner.b.len() {
            let k = inner.string()?;
            let v = inner.string()?;
            m.insert(k, v);
        }
        Some(m)
    }
}

/// One record at `at` of `b`: (opcode, body, the offset after it), if its
/// length holds within `end`.
fn record_at(b: &[u8], at: usize, end: usize) -> Option<(u8, &[u8], usize)> {
    let op = *b.get(at)?;
    let len = usize::try_from(u64::from_le_bytes(b.get(at + 1..at + 9)?.try_into().ok()?)).ok()?;
    let body_start = at.checked_add(9)?;
    let body_end = body_start.checked_add(len)?;
    if body_end > end {
        return None;
    }
    Some((op, b.get(body_start..body_end)?, body_end))
}

/// A chunk's header, and its records decompressed and CRC-checked.
struct Chunk {
    span_ns: (u64, u64),
    records: Result<Vec<u8>, String>,
}

fn chunk(body: &[u8]) -> Option<Chunk> {
    let mut c = Body::new(body);
    let start = c.u64()?;
    let end = c.u64()?;
    let size = c.u64()?;
    let crc = c.u32()?;
    let compression = c.string()?;
    let len = usize::try_from(c.u64()?).ok()?;
    let data = c.take(len)?;
    let records = if size > MAX_CHUNK_BYTES {
        Err(format!("a chunk claims {size} bytes uncompressed"))
    } else {
        let size = usize::try_from(size).unwrap_or(usize::MAX);
        let raw = match compression.as_str() {
            "" => Ok(data.to_vec()),
            "zstd" => zstd::bulk::decompress(data, size).map_err(|e| format!("zstd: {e}")),
            other => Err(format!("compression {:?} is not read here", limits::quote(other, 20))),
        };
        raw.and_then(|r| {
            if r.len() != size {
                Err(format!("{} bytes uncompressed where the chunk says {size}", r.len()))
            } else if crc != 0 && crc32fast::hash(&r) != crc {
                Err("the chunk's CRC does not match its contents".to_owned())
            } else {
                Ok(r)
            }
        })
    };
    Some(Chunk {
        span_ns: (start, end),
        records,
    })
}

/// What the summary (after DataEnd) says, if the footer and summary hold.
struct Summary {
    data_end: usize,
    chunk_starts: Vec<usize>,
    /// Each chunk's (start offset, end offset, first and last log time).
    chunk_spans: Vec<(usize, usize, u64, u64)>,
    message_count: Option<u64>,
}

impl Summary {
    /// The log times of the chunks that lie within `from..to` in part.
    fn span_of(&self, from: usize, to: usize) -> Option<(u64, u64)> {
        self.chunk_spans
            .iter()
            .filter(|(start, end, _, _)| *start < to && *end > from)
            .fold(None, |acc, &(_, _, a, b)| {
                Some(acc.map_or((a, b), |(x, y): (u64, u64)| (x.min(a), y.max(b))))
            })
    }
}

fn summary(b: &[u8]) -> Option<Summary> {
    if !b.ends_with(MAGIC) || b.len() < MAGIC.len() * 2 + 29 {
        return None;
    }
    let footer_at = b.len() - MAGIC.len() - 29;
    let (op, body, _) = record_at(b, footer_at, b.len() - MAGIC.len())?;
    if op != OP_FOOTER {
        return None;
    }
    let mut f = Body::new(body);
    let summary_start = usize::try_from(f.u64()?).ok()?;
    let _summary_offset_start = f.u64()?;
    let summary_crc = f.u32()?;
    if summary_start == 0 || summary_start > footer_at {
        return None;
    }
    // the CRC covers the summary up to the footer's summary_crc field
    if summary_crc != 0 && crc32fast::hash(b.get(summary_start..footer_at + 9 + 16)?) != summary_crc {
        return None;
    }
    let mut chunk_starts = Vec::new();
    let mut chunk_spans = Vec::new();
    let mut message_count = None;
    let mut at = summary_start;
    while let Some((op, body, next)) = record_at(b, at, footer_at) {
        let mut r = Body::new(body);
        match op {
            OP_CHUNK_INDEX => {
                let (t0, t1) = (r.u64()?, r.u64()?);
                let start = usize::try_from(r.u64()?).ok()?;
                let len = usize::try_from(r.u64()?).ok()?;
                chunk_starts.push(start);
                chunk_spans.push((start, start.saturating_add(len), t0, t1));
            }
            OP_STATISTICS => message_count = Some(r.u64()?),
            _ => {}
        }
        at = next;
    }
    chunk_starts.sort_unstable();
    Some(Summary {
        // DataEnd is the record just before the summary
        data_end: summary_start,
        chunk_starts,
        chunk_spans,
        message_count,
    })
}

/// Where to go on after damage at `at`: the next chunk the summary lists, or
/// else the next offset where a chunk record holds (its CRC good).
fn resync(b: &[u8], at: usize, end: usize, summary: Option<&Summary>) -> Option<usize> {
    if let Some(s) = summary {
        return s.chunk_starts.iter().copied().find(|&c| c > at && c < end);
    }
    (at + 1..end).find(|&i| {
        b.get(i) == Some(&OP_CHUNK) && record_at(b, i, end).is_some_and(|(_, body, _)| chunk(body).is_some_and(|c| c.records.is_ok()))
    })
}

/// Channel id → topic, as the file declares them.
type Channels = BTreeMap<u16, String>;

/// The messages of `records` (a chunk's, or the data section's own).
fn messages_in(records: &[u8], channels: &mut Channels, out: &mut RecordingFile) -> Result<(), String> {
    let mut at = 0;
    while at < records.len() {
        let Some((op, body, next)) = record_at(records, at, records.len()) else {
            return Err(format!("a record inside a chunk runs past it (at {at})"));
        };
        take_record(op, body, channels, out);
        at = next;
    }
    Ok(())
}

fn take_record(op: u8, body: &[u8], channels: &mut Channels, out: &mut RecordingFile) {
    let mut r = Body::new(body);
    match op {
        OP_CHANNEL => {
            if let (Some(id), Some(_schema), Some(topic)) = (r.u16(), r.u16(), r.string()) {
                channels.insert(id, topic);
            }
        }
        OP_MESSAGE => {
            if let (Some(ch), Some(_seq), Some(log_time), Some(_publish)) = (r.u16(), r.u32(), r.u64(), r.u64()) {
                out.damage.messages_read += 1;
                let data = r.rest();
                if let (Some(topic), Ok(v)) = (channels.get(&ch), serde_json::from_slice(data)) {
                    out.messages.push((topic.clone(), log_time, v));
                }
            }
        }
        OP_METADATA => {
            if let (Some(_name), Some(m)) = (r.string(), r.string_map()) {
                out.metadata.extend(m);
            }
        }
        _ => {} // schemas (the console knows its own), indexes, attachments
    }
}

/// The recording in `bytes`, read as the module documentation says.
///
/// # Errors
/// Not MCAP (no magic).
pub fn recording_of(name: &str, bytes: &[u8]) -> Result<RecordingFile, String> {
    if !bytes.starts_with(MAGIC) {
        return Err(format!("{name}: not an MCAP recording"));
    }
    let summary = summary(bytes);
    let mut out = RecordingFile::default();
    out.damage.messages_expected = summary.as_ref().and_then(|s| s.message_count);
    let end = summary.as_ref().map_or(bytes.len(), |s| s.data_end);
    let mut channels = Channels::new();
    let mut at = MAGIC.len();
    let mut ended = false;
    while at < end {
        let Some((op, body, next)) = record_at(bytes, at, end) else {
            let why = if at + 9 > end {
                "the file ends inside a record"
            } else {
                "a record's length runs past the file"
            };
            match resync(bytes, at, end, summary.as_ref()) {
                Some(to) => {
                    out.damage.regions.push(DamagedRegion {
                        offset: at as u64,
                        bytes: (to - at) as u64,
                        why: why.into(),
                        span_ns: None,
                    });
                    at = to;
                    continue;
                }
                None => {
                    if summary.is_some() || at + 9 <= end {
                        out.damage.regions.push(DamagedRegion {
                            offset: at as u64,
                            bytes: (end - at) as u64,
                            why: why.into(),
                            span_ns: None,
                        });
                    }
                    break;
                }
            }
        };
        match op {
            OP_CHUNK => {
                let c = chunk(body);
                let failed = match c {
                    Some(Chunk { span_ns, records: Ok(r) }) => messages_in(&r, &mut channels, &mut out).err().map(|w| (w, Some(span_ns))),
                    Some(Chunk {
                        span_ns,
                        records: Err(why),
                    }) => Some((why, Some(span_ns))),
                    None => Some(("a chunk whose header does not hold".to_owned(), None)),
                };
                if let Some((why, span_ns)) = failed {
                    // its length may be the damage: go on at the next chunk
                    // that holds, not where this one says it ends
                    let to = resync(bytes, at, end, summary.as_ref()).unwrap_or(next);
                    out.damage.regions.push(DamagedRegion {
                        offset: at as u64,
                        bytes: (to.max(next).min(end) - at) as u64,
                        why,
                        span_ns,
                    });
                    at = to;
                    continue;
                }
                // a chunk read well whose length runs over chunks the index
                // lists after it: its length is damaged; go back to them
                if let Some(&c) = summary.as_ref().and_then(|s| s.chunk_starts.iter().find(|&&c| c > at && c < next)) {
                    out.damage.regions.push(DamagedRegion {
                        offset: at as u64,
                        bytes: (next - at) as u64,
                        why: "a chunk's length runs over the chunks after it".into(),
                        span_ns: None,
                    });
                    at = c;
                    continue;
                }
            }
            OP_DATA_END => {
                ended = true;
                break;
            }
            OP_FOOTER => {
                ended = true;
                break;
            }
            _ => take_record(op, body, &mut channels, &mut out),
        }
        at = next;
    }
    // what the summary's chunk index says each damaged region held; a lost
    // tail runs from the last message read
    let last_read = out.messages.iter().map(|m| m.1).max();
    for r in &mut out.damage.regions {
        if r.span_ns.is_none() {
            let (from, to) = (r.offset as usize, (r.offset + r.bytes) as usize);
            r.span_ns = match &summary {
                Some(s) => s.span_of(from, to),
                None if to >= end => last_read.map(|t| (t, t)),
                None => None,
            };
        }
    }
    out.damage.cut_short = summary.is_none() && !ended;
    // a file whose summary holds but whose data ends early has lost its end
    if summary.is_some() && !ended && out.damage.regions.is_empty() {
        out.damage.regions.push(DamagedRegion {
            offset: at as u64,
            bytes: (end.saturating_sub(at)) as u64,
            why: "the data section ends before its end record".into(),
            span_ns: None,
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_length_near_two_to_the_sixty_four_is_damage_not_a_panic() {
        let mut b = MAGIC.to_vec();
        b.push(0x01);
        b.extend_from_slice(&u64::MAX.to_le_bytes());
        b.extend_from_slice(b"xx");
        let r = recording_of("b.mcap", &b).unwrap();
        assert!(r.messages.is_empty());
        assert!(r.damage.any(), "{:?}", r.damage);
        assert!(recording_of("c", b"not mcap").is_err());
    }
}
