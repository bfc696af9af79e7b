//! Helpers shared by the integration tests.

pub mod bench;
pub mod mcap_bytes;

/// `make soak` (SOAK=1): the long versions of the tests that have one (a
/// hundred power cycles, twenty thousand fuzz cases); `make test` runs
/// their short versions, which still fail on the defect each defends.
#[must_use]
pub fn soak() -> bool {
    std::env::var_os("SOAK").is_some_and(|v| v != "0")
}

/// `short` in `make test`, `long` in `make soak`.
#[must_use]
pub fn soak_or<T>(short: T, long: T) -> T {
    if soak() { long } else { short }
}

/// A file that several tests read and none changes (a recorded session, a
/// calibration the wizard wrote), made once for every test process of this
/// build: cargo-nextest runs each test in a process of its own, where a
/// `OnceLock` would make it again in each. Kept in the build's own scratch
/// folder under a name that carries the console binary's build time (a new
/// build makes it anew); the first process makes it under a lock while the
/// others wait, and it appears whole (written aside, then renamed).
pub fn shared_file(name: &str, make: impl FnOnce(&std::path::Path)) -> std::path::PathBuf {
    use std::time::UNIX_EPOCH;
    let built = std::fs::metadata(env!("CARGO_BIN_EXE_dissector-console"))
        .and_then(|m| m.modified())
        .ok()
        .and_then(|t| t.duration_since(UNIX_EPOCH).ok())
        .map_or(0, |d| d.as_nanos());
    let dir = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("shared-fixtures");
    std::fs::create_dir_all(&dir).expect("the build's scratch folder");
    let path = dir.join(format!("{built}-{name}"));
    if path.exists() {
        return path;
    }
    let lock = std::fs::File::create(dir.join(format!("{built}-{name}.lock"))).expect("the fixture's lock file");
    lock.lock().expect("the fixture's lock");
    if !path.exists() {
        let aside = dir.join(format!("{built}-{name}.{}.part", std::process::id()));
        make(&aside);
        std::fs::rename(&aside, &path).expect("the fixture moved into place");
    }
    path
}
