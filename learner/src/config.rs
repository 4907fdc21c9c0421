//! The learner configuration: a TOML file read with serde `deny_unknown_fields`, every field
//! documented and range-checked.
//!
//! Hyperparameter structs live beside the algorithm they configure (`repr`, `td3`, …); each
//! derives `Deserialize` with `#[serde(default, deny_unknown_fields)]`, has the paper's values
//! as its `Default`, and checks its ranges with [`check_range`] in a `validate` method.

use std::fmt::Display;
use std::ops::RangeInclusive;

/// A config value outside its allowed range, named by its dotted path (`td3.batch_size`).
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
