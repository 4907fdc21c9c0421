//! The learner configuration (issue 2).
