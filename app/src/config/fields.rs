//! How a configuration's errors are worded: the file, the field, the value
//! and what is allowed.

/// A sentence naming the file, the field, the value and what is allowed.
#[must_use]
pub fn field(file: &str, name: &str, value: impl std::fmt::Display, allowed: &str) -> String {
    format!("{file}: `{name}` = {value} is not valid: {allowed}")
}
