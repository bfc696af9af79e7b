//! Reading a console recording back: every message of its MCAP file, in
//! file order, also from a recording cut short by a kill.

// A parser of outside input: no unwrap, no unchecked index (a crafted
// input must give an error, never a panic).
#![cfg_attr(not(test), deny(clippy::unwrap_used, clippy::indexing_slicing))]

use crate::limits;
use std::path::Path;

/// Every message of a console recording, in file order: (topic, log time
/// ns, the JSON message). A recording cut short (a killed process) is read
/// up to where it ends; messages that are not JSON are skipped.
///
/// # Errors
/// The file cannot be read, is larger than [`limits::RECORDING`] allows,
/// or is not MCAP.
pub fn read_messages(path: &Path) -> Result<Vec<(String, u64, serde_json::Value)>, String> {
    let bytes = limits::read_bytes(path, limits::RECORDING).map_err(|e| e.to_string())?;
    messages_of(&path.display().to_string(), &bytes)
}

/// [`read_messages`] of the bytes of a file named `name`.
///
/// # Errors
/// Not MCAP.
pub fn messages_of(name: &str, bytes: &[u8]) -> Result<Vec<(String, u64, serde_json::Value)>, String> {
    if !bytes.starts_with(mcap::MAGIC) {
        return Err(format!("{name}: not an MCAP recording"));
    }
    // The mcap crate trusts the lengths it reads (a length near 2^64
    // overflows its arithmetic, a huge chunk size is allocated): only the
    // records whose lengths hold are given to it, and it runs guarded.
    let whole = checked_prefix(bytes);
    let bytes = bytes.get(..whole).unwrap_or(bytes);
    limits::without_panic(name, || {
        let stream =
            mcap::MessageStream::new_with_options(bytes, mcap::read::Options::IgnoreEndMagic.into()).map_err(|e| format!("{name}: {e}"))?;
        let mut out = Vec::new();
        for m in stream {
            // a recording killed mid-chunk ends in an error: keep what came before
            let Ok(m) = m else { break };
            if let Ok(v) = serde_json::from_slice(&m.data) {
                out.push((m.channel.topic.clone(), m.log_time, v));
            }
        }
        Ok(out)
    })?
}

/// The largest uncompressed chunk taken (the console writes ~1 MiB chunks).
const MAX_CHUNK_BYTES: u64 = 256 * 1024 * 1024;

const OP_CHUNK: u8 = 0x06;

fn u32_at(b: &[u8], at: usize) -> Option<u32> {
    Some(u32::from_le_bytes(b.get(at..at.checked_add(4)?)?.try_into().ok()?))
}

fn u64_at(b: &[u8], at: usize) -> Option<u64> {
    Some(u64::from_le_bytes(b.get(at..at.checked_add(8)?)?.try_into().ok()?))
}

/// Walks records (opcode u8, length u64, body) from `at` to `end`; the
/// offset where the first record that does not hold starts, or `end`.
fn records_hold(b: &[u8], mut at: usize, end: usize, inside_chunk: bool) -> usize {
    while at < end {
        let start = at;
        let (Some(&op), Some(len)) = (b.get(at), u64_at(b, at + 1)) else {
            return start;
        };
        let body = at + 9;
        let Some(body_end) = usize::try_from(len).ok().and_then(|l| body.checked_add(l)) else {
            return start;
        };
        if body_end > end {
            return start;
        }
        if op == OP_CHUNK && !inside_chunk && !chunk_holds(b, body, body_end) {
            return start;
        }
        at = body_end;
    }
    end
}

/// A chunk: start u64, end u64, uncompressed size u64, crc u32,
/// compression (u32 length + text), records length u64, records.
fn chunk_holds(b: &[u8], body: usize, body_end: usize) -> bool {
    let check = || -> Option<bool> {
        let size = u64_at(b, body + 16)?;
        let comp_len = usize::try_from(u32_at(b, body + 28)?).ok()?;
        let records_len_at = (body + 32).checked_add(comp_len)?;
        let compression = b.get(body + 32..records_len_at)?;
        let records_len = usize::try_from(u64_at(b, records_len_at)?).ok()?;
        let records = records_len_at + 8;
        let records_end = records.checked_add(records_len)?;
        if records_end > body_end || size > MAX_CHUNK_BYTES {
            return Some(false);
        }
        Some(if compression.is_empty() {
            size as usize == records_len && records_hold(b, records, records_end, true) == records_end
        } else {
            true
        })
    };
    check().unwrap_or(false)
}

/// How many leading bytes of an MCAP file are records whose lengths hold.
fn checked_prefix(b: &[u8]) -> usize {
    records_hold(b, mcap::MAGIC.len(), b.len(), false)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_length_near_two_to_the_sixty_four_is_not_given_to_the_reader() {
        let mut b = mcap::MAGIC.to_vec();
        b.push(0x01);
        b.extend_from_slice(&u64::MAX.to_le_bytes());
        b.extend_from_slice(b"xx");
        assert_eq!(checked_prefix(&b), 8);
        assert_eq!(messages_of("b.mcap", &b), Ok(vec![]));
        // a chunk claiming 2^40 uncompressed bytes
        let mut c = mcap::MAGIC.to_vec();
        let mut body = Vec::new();
        body.extend_from_slice(&0u64.to_le_bytes());
        body.extend_from_slice(&0u64.to_le_bytes());
        body.extend_from_slice(&(1u64 << 40).to_le_bytes());
        body.extend_from_slice(&0u32.to_le_bytes());
        body.extend_from_slice(&0u32.to_le_bytes());
        body.extend_from_slice(&0u64.to_le_bytes());
        c.push(OP_CHUNK);
        c.extend_from_slice(&(body.len() as u64).to_le_bytes());
        c.extend_from_slice(&body);
        assert_eq!(checked_prefix(&c), 8);
        assert!(messages_of("c.mcap", &c).is_ok());
    }
}
