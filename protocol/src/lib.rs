//! The contract between the ACR learner and its actors.
//!
//! Every type that crosses a process boundary, every service name and the endpoints that open
//! them live here. Architecture invariant: this crate knows nothing of burn or MuJoCo.
//!
//! # Layout
//! - [`snapshot`]: the flat `[f32]` weights layout (policy, decoder, `μ`, `σ`) and a plain-Rust
//!   forward over it, which actors run without autodiff.

pub mod snapshot;
