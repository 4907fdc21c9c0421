//! What the representations' training states ([`Representation::state_to_bytes`]) share:
//! each is a [`crate::frame`] of its own kind (`ACRREPR`, `IDREPR`, `CHREPR`), whose
//! sections the implementation lays out (see `acr.rs` and `identity.rs`); this module holds
//! their error for a state that is well-formed but does not fit the representation.
//!
//! [`Representation::state_to_bytes`]: super::Representation::state_to_bytes

use super::ReprError;

/// A state that does not fit: `what` was `found`, the representation has `expected`.
pub(crate) fn bad(what: &'static str, expected: impl Into<String>, found: impl Into<String>) -> ReprError {
    ReprError::State { what, expected: expected.into(), found: found.into() }
}
