//! Calibration files on disk: a unit's calibration lives in
//! `<calibration_dir>/<serial>.toml`. It is written atomically: the whole
//! text into a temporary file beside it, flushed to the disk, then renamed
//! over the old one (a rename within a directory is atomic on POSIX file
//! systems), so a crash or a kill at any moment leaves either the old
//! calibration or the new one, never half of one.

use dissector_core::Robot;
use dissector_core::calibration::{CalibrationFile, Reference};
use dissector_device::link::UnitInfo;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// Where the console takes a unit's calibration from.
#[derive(Debug, Clone, PartialEq)]
pub enum CalibrationSource {
    /// The simulated unit of demo mode ships its own (zero offsets).
    BuiltIn,
    /// `<dir>/<serial>.toml`.
    Dir(PathBuf),
}

impl CalibrationSource {
    /// The calibration of the unit that answered, and where it came from
    /// (in words, for the log): built in for the simulated unit of demo
    /// mode (zero offsets over `robot`), else its file.
    ///
    /// # Errors
    /// No usable file for this unit, in words.
    pub fn lookup(&self, robot: &Robot, unit: &UnitInfo) -> Result<(CalibrationFile, String), String> {
        match self {
            CalibrationSource::BuiltIn => {
                let fw = format!("{}.{}.{}", unit.firmware[0], unit.firmware[1], unit.firmware[2]);
                Ok((
                    CalibrationFile::identity(robot, &unit.serial, &fw, unit.protocol_version),
                    "built in (simulated unit)".to_owned(),
                ))
            }
            CalibrationSource::Dir(dir) => {
                let path = path_for(dir, &unit.serial);
                load(&path, &unit.serial).map(|c| (c, path.display().to_string()))
            }
        }
    }
}

/// The file holding what homing found for unit `serial` in its latest
/// power-up: beside its calibration.
#[must_use]
pub fn reference_path_for(dir: &Path, serial: &str) -> PathBuf {
    path_for(dir, serial).with_extension("reference.toml")
}

impl CalibrationSource {
    /// What homing found for unit `serial` the last time, if it was kept
    /// (a file beside its calibration; nothing is kept for the simulated
    /// unit of demo mode, whose power-up is the console's).
    #[must_use]
    pub fn stored_reference(&self, serial: &str) -> Option<Reference> {
        let CalibrationSource::Dir(dir) = self else { return None };
        let text = crate::limits::read_text(&reference_path_for(dir, serial), crate::limits::REFERENCE).ok()?;
        toml::from_str(&text).ok()
    }

    /// Keeps what homing found for unit `serial` (atomically), so that a
    /// console started again in the same power-up of the unit need not
    /// home it again.
    ///
    /// # Errors
    /// The file cannot be written, in words.
    pub fn store_reference(&self, serial: &str, r: &Reference) -> Result<(), String> {
        let CalibrationSource::Dir(dir) = self else { return Ok(()) };
        let path = reference_path_for(dir, serial);
        let body = toml::to_string(r).map_err(|e| e.to_string())?;
        let text = format!(
            "# dissector-console: where unit {serial}'s zeros lie in its power-up {}; written by homing.\n{body}",
            r.boot_id
        );
        save_atomic(&path, &text, None).map_err(|e| format!("cannot write {}: {e}", path.display()))
    }
}

/// The file of unit `serial` in `dir`.
#[must_use]
pub fn path_for(dir: &Path, serial: &str) -> PathBuf {
    let safe: String = serial
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect();
    dir.join(format!("{safe}.toml"))
}

/// Reads and checks the calibration of unit `serial` from `path`.
///
/// # Errors
/// Missing, unreadable, malformed, or another unit's; in words.
pub fn load(path: &Path, serial: &str) -> Result<CalibrationFile, String> {
    let name = path.display().to_string();
    let text = crate::limits::read_text(path, crate::limits::CALIBRATION).map_err(|e| match e {
        crate::limits::ReadError::Io { source, .. } if source.kind() == std::io::ErrorKind::NotFound => {
            format!("{name} does not exist")
        }
        e => e.to_string(),
    })?;
    let c = CalibrationFile::from_toml_str(&name, &text).map_err(|e| e.to_string())?;
    c.check_unit(&name, serial).map_err(|e| e.to_string())?;
    Ok(c)
}

/// Writes `text` to `path` atomically (temporary file, flush to disk,
/// rename, flush the folder). `stall` pauses halfway through the temporary
/// file: only for the test that kills a save.
///
/// # Errors
/// The folder or the file cannot be written; nothing at `path` has changed.
pub fn save_atomic(path: &Path, text: &str, stall: Option<Duration>) -> std::io::Result<()> {
    // a FIFO, a device node or a folder is not a file to replace
    if let Ok(meta) = std::fs::symlink_metadata(path)
        && !meta.file_type().is_file()
    {
        return Err(std::io::Error::other(format!(
            "{} exists and is not a regular file: nothing was written",
            path.display()
        )));
    }
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir)?;
    let name = path
        .file_name()
        .map_or_else(|| "calibration".into(), |n| n.to_string_lossy().to_string());
    // what a save killed halfway left behind
    let stale = format!(".{name}.tmp-");
    if let Ok(entries) = std::fs::read_dir(dir) {
        for e in entries.flatten() {
            if e.file_name().to_string_lossy().starts_with(&stale) && e.file_type().is_ok_and(|t| t.is_file()) {
                let _ = std::fs::remove_file(e.path());
            }
        }
    }
    let tmp = dir.join(format!(".{name}.tmp-{}", std::process::id()));
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        let bytes = text.as_bytes();
        let half = bytes.len() / 2;
        f.write_all(&bytes[..half])?;
        if let Some(d) = stall {
            f.flush()?;
            std::thread::sleep(d);
        }
        f.write_all(&bytes[half..])?;
        f.sync_all()?;
        drop(f);
        std::fs::rename(&tmp, path)?;
        // the rename itself reaches the disk with the folder
        if let Ok(d) = std::fs::File::open(dir) {
            let _ = d.sync_all();
        }
        Ok(())
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_saved_file_loads_for_its_unit_only() {
        let dir = std::env::temp_dir().join(format!("dissector-cal-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let c = CalibrationFile::identity(&Robot::default(), "DSX-0002", "1.0.0", 2);
        let path = path_for(&dir, "DSX-0002");
        save_atomic(&path, &c.to_toml(), None).unwrap();
        assert_eq!(load(&path, "DSX-0002").unwrap(), c);
        assert!(load(&path, "DSX-0003").unwrap_err().contains("is the calibration of unit DSX-0002"));
        assert!(load(&dir.join("none.toml"), "X").unwrap_err().contains("does not exist"));
        std::fs::write(&path, "garbage = [").unwrap();
        assert!(load(&path, "DSX-0002").unwrap_err().contains("not a calibration file"));
        // no temporary file is left behind by a save
        save_atomic(&path, &c.to_toml(), None).unwrap();
        let names: Vec<_> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names.len(), 1, "{names:?}");
        assert_eq!(path_for(&dir, "a/b"), dir.join("a_b.toml"));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[cfg(unix)]
    #[test]
    fn a_save_refuses_what_is_not_a_regular_file_and_clears_a_killed_saves_leftovers() {
        use std::os::unix::fs::FileTypeExt;
        let dir = std::env::temp_dir().join(format!("dissector-cal-fifo-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let fifo = dir.join("pipe.toml");
        assert!(std::process::Command::new("mkfifo").arg(&fifo).status().unwrap().success());
        let e = save_atomic(&fifo, "x = 1", None).unwrap_err();
        assert!(e.to_string().contains("not a regular file"), "{e}");
        assert!(
            std::fs::symlink_metadata(&fifo).unwrap().file_type().is_fifo(),
            "the FIFO is left as it was"
        );
        assert!(save_atomic(&dir, "x = 1", None).is_err(), "a folder neither");
        // a killed save's temporary file is gone after the next save
        let path = dir.join("u.toml");
        std::fs::write(dir.join(".u.toml.tmp-999999"), "half").unwrap();
        save_atomic(&path, "x = 1", None).unwrap();
        let names: Vec<String> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert!(!names.iter().any(|n| n.contains(".tmp-")), "{names:?}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_reference_is_kept_beside_the_calibration() {
        let dir = std::env::temp_dir().join(format!("dissector-ref-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let source = CalibrationSource::Dir(dir.clone());
        assert_eq!(source.stored_reference("DSX-1"), None);
        let r = Reference {
            boot_id: 77,
            zero_offset_counts: [1.5, -2.0, 3.25, 0.0, 1e6, -7.0],
        };
        source.store_reference("DSX-1", &r).unwrap();
        assert_eq!(source.stored_reference("DSX-1"), Some(r));
        assert!(reference_path_for(&dir, "DSX-1").ends_with("DSX-1.reference.toml"));
        assert_eq!(CalibrationSource::BuiltIn.stored_reference("DSX-1"), None);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
