//! Flat weights snapshots (issue 9).
