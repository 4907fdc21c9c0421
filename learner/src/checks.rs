//! Range checks of configuration values: the leaf that `config` and the
//! modules' own config structs (`repr::AcrConfig`, `td3::Td3Config`, `replay::ReplayConfig`)
//! share.
//!
//! It imports nothing from the crate, so the dependency runs one way: `config` composes the
//! sections that `repr` and `td3` define, and all three check their fields with this module.

use std::fmt::Display;
use std::ops::RangeInclusive;

/// A config value outside its allowed range, named by its dotted path (`replay.batch_size`).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("field `{field}`: expected {expected}, found {found}")]
pub struct RangeError {
    pub field: String,
    pub expected: String,
    pub found: String,
}

/// Checks that `value` lies in `range`; `field` is the dotted path used in the error.
pub fn check_range<T: PartialOrd + Display>(
    field: &str,
    value: T,
    range: RangeInclusive<T>,
) -> Result<(), RangeError> {
    if range.contains(&value) {
        Ok(())
    } else {
        Err(RangeError {
            field: field.to_string(),
            expected: format!("a value in {}..={}", range.start(), range.end()),
            found: value.to_string(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn check_range_accepts_the_ends_and_rejects_outside() {
        assert!(check_range("a.b", 1, 1..=3).is_ok());
        assert!(check_range("a.b", 3, 1..=3).is_ok());
        let err = check_range("a.b", 4, 1..=3).unwrap_err();
        assert_eq!(err.to_string(), "field `a.b`: expected a value in 1..=3, found 4");
    }
}
