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
