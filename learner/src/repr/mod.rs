//! The action-chunk representation (issue 9).
