//! Reading a console recording back: every message of its MCAP file, in
//! file order, also from a recording cut short by a kill.

use std::path::Path;

/// Every message of a console recording, in file order: (topic, log time
/// ns, the JSON message). A recording cut short (a killed process) is read
/// up to where it ends; messages that are not JSON are skipped.
///
/// # Errors
/// The file cannot be read or is not MCAP.
pub fn read_messages(path: &Path) -> Result<Vec<(String, u64, serde_json::Value)>, String> {
    let bytes = std::fs::read(path).map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    if !bytes.starts_with(mcap::MAGIC) {
        return Err(format!("{}: not an MCAP recording", path.display()));
    }
    let stream = mcap::MessageStream::new_with_options(&bytes, mcap::read::Options::IgnoreEndMagic.into())
        .map_err(|e| format!("{}: {e}", path.display()))?;
    let mut out = Vec::new();
    for m in stream {
        // a recording killed mid-chunk ends in an error: keep what came before
        let Ok(m) = m else { break };
        if let Ok(v) = serde_json::from_slice(&m.data) {
            out.push((m.channel.topic.clone(), m.log_time, v));
        }
    }
    Ok(out)
}
