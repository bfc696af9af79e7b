//! How a configuration's errors are worded: the file, the field, the value
//! and what is allowed.

/// A sentence naming the file, the field, the value and what is allowed.
#[must_use]
pub fn field(file: &str, name: &str, value: impl std::fmt::Display, allowed: &str) -> String {
    let value = crate::limits::quote(&value.to_string(), crate::limits::QUOTE_MAX_CHARS);
    format!("{file}: `{name}` = {value} is not valid: {allowed}")
}
