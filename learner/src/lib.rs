//! The ACR learner: everything that trains.
//!
//! It keeps the replay buffers, learns the action-chunk representation (a causal Transformer
//! encoder trained with the action-chunk bisimulation metric, and its decoder), keeps the
//! representation valid with periodic updates and the adaptive range, runs TD3 in the latent
//! space, and publishes new weights to the actors.
//!
//! # Layout
//! - [`config`]: the TOML run configuration, validated field by field; it composes the
//!   representations' sections (`[acr]`, `[dyne]`, defined in [`repr`]), the algorithms'
//!   (`[td3]`, in [`algo`]) and the shared ones (`[policy]`, `[replay]`, `[schedule]`, …).
//! - [`budget`]: the schedule a budget implies (stage 1, pre-training, the range batch, the
//!   evaluation period) and the rule a schedule keeps to fit its budget; the one code that the
//!   config (`schedule.from_budget`) and the grid (`schedule_from_budget`) derive with.
//! - [`checks`]: `check_range` and `RangeError`, the leaf all config sections validate with
//!   (so `repr` and `td3` never import `config`).
//! - [`batch`]: the batch types that flow from the replay buffer into the pure updates.
//! - [`repr`]: the representation interface, ACR and the identity representation (pure).
//! - [`algo`]: the RL algorithm interface, [`algo::Algorithm`], and TD3 over latent chunks
//!   ([`td3`], re-exported here) as a pure update (pure).
//! - [`scalars`]: the named scalars both interfaces report their steps with.
//! - [`replay`]: the chunk replay buffers `D_r` and `D`.
//! - [`nn`]: the numerical kit of the plain-Rust paths: the run-time SIMD choice, the fused
//!   Adam, matrix views, `gemm` and dense layers (used by `td3` and `repr`).
//! - [`frame`]: the one byte format of checkpoints, replay buffers and training states.
//! - [`files`]: small files written whole (temporary, `fsync`, rename): `config.toml`,
//!   `summary.json`, the grid's cell records and reports.
//! - [`grid`]: experiment grids of learner runs (the `acr-grid` binary): run, resume, report.
//!
//! The algorithm modules (`repr`, `algo`) do no IPC, no file IO and read no clock.

pub mod algo;
pub mod batch;
pub mod budget;
pub mod checks;
pub mod config;
pub mod files;
pub mod frame;
pub mod grid;
pub mod nn;
pub mod repr;
pub mod replay;
pub mod scalars;
pub mod service;
pub use algo::td3;
