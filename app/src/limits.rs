//! Every input's stated limit, and the one way the program reads files and
//! lines from outside. Imports nothing of the crate (the bottom layer).
//!
//! - Files: only regular files (a FIFO, a device, a directory is refused
//!   before it can block or stream forever), at most the size stated for
//!   their kind, read through a `take` so a file growing while it is read is
//!   bounded too. The error names the file, the kind, and the limit.
//! - Lines (JSON lines, CSV rows, commands on stdin): at most
//!   [`LINE_MAX_BYTES`]; a longer line ends the input with an error naming
//!   its number (its end may be gigabytes away, or never come), a line that
//!   is not UTF-8 is an error of its own and the next line is read.
//! - Numbers from the command line: finite and within a stated range, the
//!   error quoting what was typed (cut to [`QUOTE_MAX_CHARS`]).
//! - A third-party reader that may panic on crafted bytes runs inside
//!   [`without_panic`], which turns the panic into an error, said once.

// A parser of outside input: no unwrap, no unchecked index (a crafted
// input must give an error, never a panic).
#![cfg_attr(not(test), deny(clippy::unwrap_used, clippy::indexing_slicing))]

use std::io::{BufRead, Read};
use std::path::Path;

/// One kind of file, with its size limit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FileKind {
    /// What the person calls it ("device configuration").
    pub what: &'static str,
    pub max_bytes: u64,
}

const KIB: u64 = 1024;
const MIB: u64 = 1024 * KIB;
const GIB: u64 = 1024 * MIB;

/// A device configuration (TOML; the shipped one is about 2 KiB).
pub const CONFIG: FileKind = FileKind {
    what: "device configuration",
    max_bytes: MIB,
};
/// A robot description (TOML; the shipped one is about 3 KiB).
pub const ROBOT: FileKind = FileKind {
    what: "robot description",
    max_bytes: MIB,
};
/// A vessel phantom (TOML: a few hundred vessels at most).
pub const PHANTOM: FileKind = FileKind {
    what: "phantom",
    max_bytes: 4 * MIB,
};
/// A unit's calibration (TOML; a real one is about 4 KiB).
pub const CALIBRATION: FileKind = FileKind {
    what: "calibration",
    max_bytes: MIB,
};
/// What homing found, kept beside the calibration.
pub const REFERENCE: FileKind = FileKind {
    what: "homing reference",
    max_bytes: 64 * KIB,
};
/// The wireless joystick's last accepted counter.
pub const COUNTER: FileKind = FileKind {
    what: "joystick counter file",
    max_bytes: 4 * KIB,
};
/// A tracker export (CSV): an hour at 100 Hz is about 25 MB.
pub const TRACKER: FileKind = FileKind {
    what: "tracker file",
    max_bytes: 512 * MIB,
};
/// A session recording (MCAP): about 3 GB an hour uncompressed.
pub const RECORDING: FileKind = FileKind {
    what: "recording",
    max_bytes: 16 * GIB,
};

/// The longest line of any line-oriented input.
pub const LINE_MAX_BYTES: usize = MIB as usize;

/// The most of a person's text an error repeats.
pub const QUOTE_MAX_CHARS: usize = 80;

/// Why a file was not read.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    #[error("cannot read {what} {path}: {source}")]
    Io {
        what: &'static str,
        path: String,
        source: std::io::Error,
    },
    #[error("{what} {path} is not a regular file ({found}); give the path of a file")]
    NotRegular {
        what: &'static str,
        path: String,
        found: &'static str,
    },
    #[error("{what} {path} is larger than {limit}, the limit for a {what}")]
    TooLarge { what: &'static str, path: String, limit: String },
    #[error("{what} {path} is not UTF-8 text (byte {offset} is not)")]
    NotText { what: &'static str, path: String, offset: usize },
}

/// "1 MiB", "512 MiB", "16 GiB", "4 KiB", or bytes.
#[must_use]
pub fn size_text(bytes: u64) -> String {
    if bytes >= GIB && bytes.is_multiple_of(GIB) {
        format!("{} GiB", bytes / GIB)
    } else if bytes >= MIB && bytes.is_multiple_of(MIB) {
        format!("{} MiB", bytes / MIB)
    } else if bytes >= KIB && bytes.is_multiple_of(KIB) {
        format!("{} KiB", bytes / KIB)
    } else {
        format!("{bytes} bytes")
    }
}

fn file_type_name(t: std::fs::FileType) -> &'static str {
    use std::os::unix::fs::FileTypeExt;
    if t.is_dir() {
        "a directory"
    } else if t.is_fifo() {
        "a FIFO"
    } else if t.is_char_device() {
        "a character device"
    } else if t.is_block_device() {
        "a block device"
    } else if t.is_socket() {
        "a socket"
    } else {
        "not a file"
    }
}

/// Opens `path` without blocking (a FIFO would wait for a writer) and
/// keeps it only if it is a regular file.
fn open_regular(path: &Path, kind: FileKind) -> Result<std::fs::File, ReadError> {
    use std::os::unix::fs::OpenOptionsExt;
    let shown = path.display().to_string();
    let io = |source| ReadError::Io {
        what: kind.what,
        path: shown.clone(),
        source,
    };
    let file = std::fs::OpenOptions::new()
        .read(true)
        .custom_flags(rustix::fs::OFlags::NONBLOCK.bits() as i32)
        .open(path)
        .map_err(io)?;
    let meta = file.metadata().map_err(io)?;
    if !meta.file_type().is_file() {
        return Err(ReadError::NotRegular {
            what: kind.what,
            path: shown,
            found: file_type_name(meta.file_type()),
        });
    }
    Ok(file)
}

/// Whether `path` is absent or a regular file: the check before writing
/// over it (a FIFO or a device is never replaced).
///
/// # Errors
/// A sentence naming the path and what it is.
pub fn writable_as_file(path: &Path, what: &str) -> Result<(), String> {
    match std::fs::metadata(path) {
        Ok(m) if !m.file_type().is_file() => Err(format!(
            "{what} {} is not a regular file ({}); give the path of a file",
            path.display(),
            file_type_name(m.file_type())
        )),
        _ => Ok(()),
    }
}

/// The bytes of a regular file of at most `kind.max_bytes`.
///
/// # Errors
/// [`ReadError`]: cannot open, not a regular file, too large.
pub fn read_bytes(path: &Path, kind: FileKind) -> Result<Vec<u8>, ReadError> {
    let file = open_regular(path, kind)?;
    let shown = path.display().to_string();
    let hint = file.metadata().map_or(0, |m| m.len()).min(kind.max_bytes);
    let mut bytes = Vec::with_capacity(usize::try_from(hint).unwrap_or(0));
    file.take(kind.max_bytes + 1)
        .read_to_end(&mut bytes)
        .map_err(|source| ReadError::Io {
            what: kind.what,
            path: shown.clone(),
            source,
        })?;
    if bytes.len() as u64 > kind.max_bytes {
        return Err(ReadError::TooLarge {
            what: kind.what,
            path: shown,
            limit: size_text(kind.max_bytes),
        });
    }
    Ok(bytes)
}

/// The UTF-8 text of a regular file of at most `kind.max_bytes`.
///
/// # Errors
/// As [`read_bytes`], and text that is not UTF-8.
pub fn read_text(path: &Path, kind: FileKind) -> Result<String, ReadError> {
    let bytes = read_bytes(path, kind)?;
    String::from_utf8(bytes).map_err(|e| ReadError::NotText {
        what: kind.what,
        path: path.display().to_string(),
        offset: e.utf8_error().valid_up_to(),
    })
}

/// Why a line was not read.
#[derive(Debug, thiserror::Error)]
pub enum LineError {
    /// The input ends here: the rest of this line was not read.
    #[error("line {line}: longer than {}, the limit for a line; the input ends here", size_text(*limit as u64))]
    TooLong { line: usize, limit: usize },
    #[error("line {line}: not UTF-8 text (byte {offset} of the line is not)")]
    NotText { line: usize, offset: usize },
    #[error("line {line}: cannot be read: {source}")]
    Io { line: usize, source: std::io::Error },
}

impl LineError {
    /// The line's number (from 1).
    #[must_use]
    pub fn line(&self) -> usize {
        match self {
            Self::TooLong { line, .. } | Self::NotText { line, .. } | Self::Io { line, .. } => *line,
        }
    }
    /// Whether reading ends with this error.
    #[must_use]
    pub fn ends_input(&self) -> bool {
        !matches!(self, Self::NotText { .. })
    }
}

/// The lines of `input`, each at most `max` bytes, numbered from 1, without
/// their `\n` or `\r\n`. After [`LineError::TooLong`] or an I/O error the
/// iterator ends.
pub struct Lines<R> {
    input: R,
    max: usize,
    number: usize,
    done: bool,
}

/// [`Lines`] with [`LINE_MAX_BYTES`].
pub fn lines<R: BufRead>(input: R) -> Lines<R> {
    lines_of_at_most(input, LINE_MAX_BYTES)
}

/// [`Lines`] with a limit of its own.
pub fn lines_of_at_most<R: BufRead>(input: R, max: usize) -> Lines<R> {
    Lines {
        input,
        max,
        number: 0,
        done: false,
    }
}

impl<R: BufRead> Iterator for Lines<R> {
    type Item = Result<String, LineError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.done {
            return None;
        }
        let line = self.number + 1;
        let mut buf = Vec::new();
        loop {
            let chunk = match self.input.fill_buf() {
                Ok(c) => c,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(source) => {
                    self.done = true;
                    return Some(Err(LineError::Io { line, source }));
                }
            };
            if chunk.is_empty() {
                // end of input: a last line without its newline still counts
                self.done = true;
                if buf.is_empty() {
                    return None;
                }
                break;
            }
            let (take, found) = match chunk.iter().position(|&b| b == b'\n') {
                Some(i) => (i + 1, true),
                None => (chunk.len(), false),
            };
            let room = (self.max + 2).saturating_sub(buf.len()); // the line and "\r\n"
            let truncated = take > room;
            buf.extend_from_slice(chunk.get(..take.min(room)).unwrap_or_default());
            self.input.consume(take);
            if found && !truncated {
                break;
            }
            // not ended yet: longer than the limit (and a "\r" of "\r\n") is too long
            if buf.len() > self.max + 1 {
                self.done = true;
                return Some(Err(LineError::TooLong { line, limit: self.max }));
            }
        }
        self.number = line;
        if buf.last() == Some(&b'\n') {
            buf.pop();
        }
        if buf.last() == Some(&b'\r') {
            buf.pop();
        }
        if buf.len() > self.max {
            self.done = true;
            return Some(Err(LineError::TooLong { line, limit: self.max }));
        }
        Some(String::from_utf8(buf).map_err(|e| LineError::NotText {
            line,
            offset: e.utf8_error().valid_up_to(),
        }))
    }
}

/// At most `max` characters of `text`, cut on a character boundary, with
/// "…" and the full length when cut.
#[must_use]
pub fn quote(text: &str, max: usize) -> String {
    match text.char_indices().nth(max) {
        None => text.to_owned(),
        Some((at, _)) => format!("{}… ({} characters)", &text[..at], text.chars().count()),
    }
}

/// A number as a person reads it: plain, or in exponent form when it is
/// very large or very small (`1e300`, not three hundred digits).
#[must_use]
pub fn number(v: f64) -> String {
    if v != 0.0 && v.is_finite() && !(1e-4..1e7).contains(&v.abs()) {
        format!("{v:e}")
    } else {
        format!("{v}")
    }
}

/// A clap value parser: a finite number within `[lo, hi]`, the error
/// quoting what was typed.
pub fn finite_in(lo: f64, hi: f64, unit: &'static str) -> impl Fn(&str) -> Result<f64, String> + Clone + Send + Sync + 'static {
    move |text: &str| {
        let shown = quote(text, QUOTE_MAX_CHARS);
        let v: f64 = text.trim().parse().map_err(|_| format!("{shown:?} is not a number"))?;
        if !v.is_finite() {
            return Err(format!(
                "{shown:?} is not a finite number (allowed {} … {}{unit})",
                number(lo),
                number(hi)
            ));
        }
        if !(lo..=hi).contains(&v) {
            return Err(format!("{shown} is out of range: allowed {} … {}{unit}", number(lo), number(hi)));
        }
        Ok(v)
    }
}

/// A clap value parser: a whole number within `[lo, hi]`.
pub fn whole_in(lo: u64, hi: u64) -> impl Fn(&str) -> Result<u64, String> + Clone + Send + Sync + 'static {
    move |text: &str| {
        let shown = quote(text, QUOTE_MAX_CHARS);
        let v: u64 = text.trim().parse().map_err(|_| format!("{shown:?} is not a whole number"))?;
        if !(lo..=hi).contains(&v) {
            return Err(format!("{shown} is out of range: allowed {lo} … {hi}"));
        }
        Ok(v)
    }
}

thread_local! {
    static QUIET: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Runs `read`, a third-party reader that may panic on crafted input, and
/// turns a panic into an error naming `what`; the panic is not printed (the
/// person gets the error once, from the caller).
///
/// # Errors
/// "`what`: the reader failed on damaged data (…)" when `read` panicked.
pub fn without_panic<T>(what: &str, read: impl FnOnce() -> T) -> Result<T, String> {
    static HOOK: std::sync::Once = std::sync::Once::new();
    HOOK.call_once(|| {
        let default = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if !QUIET.with(std::cell::Cell::get) {
                default(info);
            }
        }));
    });
    let was = QUIET.with(|q| q.replace(true));
    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(read));
    QUIET.with(|q| q.set(was));
    result.map_err(|payload| {
        let why = payload
            .downcast_ref::<&str>()
            .map(|s| (*s).to_owned())
            .or_else(|| payload.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "no reason given".to_owned());
        format!("{what}: the reader failed on damaged data ({})", quote(&why, QUOTE_MAX_CHARS))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn all(text: &[u8], max: usize) -> Vec<Result<String, String>> {
        lines_of_at_most(text, max).map(|r| r.map_err(|e| e.to_string())).collect()
    }

    #[test]
    fn lines_are_cut_at_their_limit_and_a_long_one_ends_the_input() {
        assert_eq!(all(b"ab\ncd\r\nef", 4), [Ok("ab".into()), Ok("cd".into()), Ok("ef".into())]);
        assert_eq!(all(b"abcd\nabcd\r\n", 4), [Ok("abcd".into()), Ok("abcd".into())]);
        let r = all(b"ab\nabcde\nfg\n", 4);
        assert_eq!(r.len(), 2, "{r:?}");
        assert_eq!(
            r[1],
            Err("line 2: longer than 4 bytes, the limit for a line; the input ends here".into())
        );
        // not UTF-8: that line only
        let r = all(b"a\n\xff\xfe\nb\n", 8);
        assert_eq!(r[1], Err("line 2: not UTF-8 text (byte 0 of the line is not)".into()));
        assert_eq!(r[2], Ok("b".into()));
        assert!(all(b"", 4).is_empty());
    }

    #[test]
    fn an_endless_line_ends_in_bounded_memory() {
        let zero = std::io::BufReader::new(std::io::repeat(0).take(u64::MAX));
        let mut l = lines_of_at_most(zero, 1000);
        assert!(matches!(l.next(), Some(Err(LineError::TooLong { line: 1, .. }))));
        assert!(l.next().is_none());
    }

    #[test]
    fn files_that_are_not_regular_or_too_large_are_refused() {
        let e = read_bytes(Path::new("/dev/zero"), CONFIG).unwrap_err().to_string();
        assert_eq!(
            e,
            "device configuration /dev/zero is not a regular file (a character device); give the path of a file"
        );
        let e = read_bytes(Path::new("/tmp"), CONFIG).unwrap_err().to_string();
        assert!(e.contains("(a directory)"), "{e}");
        let dir = std::env::temp_dir().join(format!("limits-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let big = dir.join("big.toml");
        std::fs::write(&big, vec![b'#'; 5000]).unwrap();
        let small = FileKind {
            what: "thing",
            max_bytes: 4096,
        };
        let e = read_bytes(&big, small).unwrap_err().to_string();
        assert!(e.ends_with("is larger than 4 KiB, the limit for a thing"), "{e}");
        std::fs::write(&big, b"ok").unwrap();
        assert_eq!(read_text(&big, small).unwrap(), "ok");
        std::fs::write(&big, b"o\xffk").unwrap();
        assert!(read_text(&big, small).unwrap_err().to_string().contains("byte 1"));
        let fifo = dir.join("fifo");
        let _ = std::fs::remove_file(&fifo);
        assert!(std::process::Command::new("mkfifo").arg(&fifo).status().unwrap().success());
        let e = read_bytes(&fifo, small).unwrap_err().to_string();
        assert!(e.contains("(a FIFO)"), "{e}");
        assert!(writable_as_file(&fifo, "out").is_err());
        assert!(writable_as_file(&big, "out").is_ok());
        assert!(writable_as_file(&dir.join("absent"), "out").is_ok());
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn quotes_cut_on_character_boundaries() {
        assert_eq!(quote("abc", 5), "abc");
        assert_eq!(quote(&"€".repeat(10), 3), "€€€… (10 characters)");
    }

    #[test]
    fn numbers_from_the_command_line_are_finite_and_in_range() {
        let p = finite_in(0.0, 10.0, " s");
        assert_eq!(p("2.5"), Ok(2.5));
        assert_eq!(p("nan").unwrap_err(), "\"nan\" is not a finite number (allowed 0 … 10 s)");
        assert_eq!(p("1e300").unwrap_err(), "1e300 is out of range: allowed 0 … 10 s");
        assert!(p("x").is_err());
        let w = whole_in(2, 64);
        assert_eq!(w("16"), Ok(16));
        assert_eq!(w("512").unwrap_err(), "512 is out of range: allowed 2 … 64");
    }

    #[test]
    fn a_panicking_reader_is_an_error() {
        let e = without_panic("b.mcap", || -> u8 { panic!("attempt to add with overflow") }).unwrap_err();
        assert_eq!(e, "b.mcap: the reader failed on damaged data (attempt to add with overflow)");
        assert_eq!(without_panic("x", || 3), Ok(3));
    }
}
