//! What a recording does when its disk fails: the failure in words, the
//! file finished all the same, and a file that fills up on purpose (the
//! tests' full disk).

use std::io::{Seek, Write};
use std::path::Path;
use std::sync::Arc;

/// Free space of the file system holding a path, bytes.
pub type DiskProbe = Arc<dyn Fn(&Path) -> std::io::Result<u64> + Send + Sync>;

/// A write error in words: a full disk says so, with what is free where.
pub fn write_failure(e: &mcap::McapError, path: &Path, free_bytes: &DiskProbe) -> String {
    let io = match e {
        mcap::McapError::Io(io) => Some(io),
        _ => None,
    };
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    match io.and_then(std::io::Error::raw_os_error) {
        Some(28) => format!(
            "the disk is full: {} bytes free on {}",
            free_bytes(path).map_or_else(|_| "no".to_owned(), |f| f.to_string()),
            dir.display()
        ),
        Some(122) => format!("the disk quota on {} is used up", dir.display()),
        _ => e.to_string(),
    }
}

/// A file that fails with "no space left" after `limit` bytes: the disk
/// filling under a recording, for tests and `demo --fail-record-after-bytes`.
pub struct FillingFile {
    file: std::fs::File,
    left: u64,
}

impl FillingFile {
    #[must_use]
    pub fn new(file: std::fs::File, limit: u64) -> Self {
        Self { file, left: limit }
    }
}

impl Write for FillingFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        if self.left == 0 {
            return Err(std::io::Error::from_raw_os_error(28));
        }
        let n = buf.len().min(usize::try_from(self.left).unwrap_or(usize::MAX));
        let n = self.file.write(buf.get(..n).unwrap_or_default())?;
        self.left -= n as u64;
        Ok(n)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.file.flush()
    }
}

impl Seek for FillingFile {
    fn seek(&mut self, pos: std::io::SeekFrom) -> std::io::Result<u64> {
        self.file.seek(pos)
    }
}

/// Ends a recording whose writing failed as a finished MCAP file: cut back
/// to the end of its last whole record (the writes went in order: every
/// record before is intact) and closed with a DataEnd record, a footer
/// without a summary, and the magic — 50 bytes, fewer than the failed
/// write freed. `w` is forgotten, not dropped: its drop would try to finish
/// and append to what failed (its buffers stay allocated until the process
/// ends).
pub fn seal<W: Write + Seek>(w: mcap::Writer<W>, path: &Path) -> std::io::Result<()> {
    use std::io::Read;
    std::mem::forget(w);
    let mut f = std::fs::OpenOptions::new().read(true).write(true).open(path)?;
    let len = f.metadata()?.len();
    // walk the records' headers (opcode, length) to the last one whole
    let mut good = 8u64;
    let mut head = [0u8; 9];
    loop {
        f.seek(std::io::SeekFrom::Start(good))?;
        if f.read_exact(&mut head).is_err() {
            break;
        }
        let body = u64::from_le_bytes([head[1], head[2], head[3], head[4], head[5], head[6], head[7], head[8]]);
        match good.checked_add(9).and_then(|x| x.checked_add(body)) {
            Some(end) if end <= len => good = end,
            _ => break,
        }
    }
    f.set_len(good.min(len))?;
    f.seek(std::io::SeekFrom::End(0))?;
    let mut tail = Vec::with_capacity(58);
    tail.push(0x0f); // DataEnd: its data section CRC (0: not computed)
    tail.extend_from_slice(&4u64.to_le_bytes());
    tail.extend_from_slice(&0u32.to_le_bytes());
    tail.push(0x02); // Footer: no summary
    tail.extend_from_slice(&20u64.to_le_bytes());
    tail.extend_from_slice(&[0u8; 20]);
    tail.extend_from_slice(b"\x89MCAP0\r\n");
    f.write_all(&tail)?;
    f.sync_all()
}
