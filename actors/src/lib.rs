//! ACR actors: the nine MuJoCo tasks of the paper, and the actor process that runs
//! them under the latent policy and streams chunk transitions to the learner.
//!
//! # Layout
//! - [`envs`]: the nine tasks behind one gymnasium-style [`envs::Env`] interface, with
//!   [`envs::spec`] (no MuJoCo needed) and [`envs::make`]. Our own MJCF lives in `models/`.
//! - [`rollout`]: the learner-free check mode (all-zero or uniform-random policy).
//! - [`actor`]: the learner-connected actor process (issue 6): phases, seeds, batched inference,
//!   chunk streaming and shutdown.

pub mod actor;
pub mod envs;
pub mod rollout;
