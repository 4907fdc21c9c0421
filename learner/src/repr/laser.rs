//! LASER, the paper's second "forward prediction" baseline (appendix B.2.2, Table 3; Allshire,
//! Martín-Martín, Lin, Manuel, Savarese, Garg, ICRA 2021): "similar to CVAE but replaces the
//! cascaded network with an additional transition model to predict the next state", which the
//! paper's authors implemented by modifying PLAS's code. On the engine the state-conditioned
//! VAEs share ([`super::cond_vae`]), single-step (`k = 1`).
//!
//! The networks (Table 3): the encoder `q(z | s, a)`, `[s, a] → 256 → 256` (ReLU), heads `μ` and
//! `log σ` (clamped to `[−4, 15]`, PLAS's clamp); the decoder `[s, z] → 256 → a` (ReLU, one hidden
//! layer), the action squashed into the bounds (PLAS's `max_action · tanh`); the transition model
//! `[s, z] → 256 → LayerNorm → ReLU → obs_dim`, on the sampled `z = μ + σ ε`. Latent size 4.
//! Adam, lr `1e-4`, batch 100.
//!
//! The loss, means: `MSE(â, a) + transition_weight · MSE(ŝ, s_w) + kl · KL(q ‖ N(0, I))`, weights
//! 1, 1, 0.5 (PLAS's `kl`). The range is PLAS's, fixed, as the code LASER was built from:
//! `max_latent_action · tanh` with `max_latent_action = 2`, `μ = 0`, `σ = 1`, never recomputed.
//!
//! # Decisions where the paper and Table 3 are silent
//! - The transition model predicts the whitened change of state `(s' − s − mean) / std` (the
//!   whitening over `stat_samples` transitions of `D_r`, as the CVAE's residual): the next state
//!   is `s + mean + std ⊙ ŝ`, the same information, at a scale where every dimension counts
//!   alike. Raw MuJoCo next states would let the largest-spread dimensions (the velocities) own
//!   the term.
//! - The loss weights: LASER's paper sums its reconstruction and dynamics terms; 1 and 1, with
//!   PLAS's `kl` 0.5 on the KL (the code LASER was made from).
//! - Online as PLAS here: stage 1 on `D_r`'s uniform random actions (`pretrain_steps`), then the
//!   periodic update on ACR's schedule (`periodic_steps` per `acr.update_interval`).
//! - The critic and the noise are the project's TD3 over the latent, as for PLAS (`plas.rs`).

use serde::{Deserialize, Serialize};

use super::cond_vae::{CondVae, RangeRule, Shape, StateHead, VaeSpec};
use crate::checks::{RangeError, check_range};
use crate::frame::Kind;

/// The LASER representation (see the module docs).
pub type Laser = CondVae<LaserConfig>;

/// `[laser]`: LASER's hyperparameters (Table 3).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LaserConfig {
    /// Latent size (4, Table 3).
    pub latent_dim: usize,
    /// Width of the encoder's two hidden layers, the decoder's one and the transition model's
    /// (256).
    pub hidden: usize,
    /// Weight of the KL term (0.5, PLAS's).
    pub kl: f32,
    /// Weight of the transition model's term (1).
    pub transition_weight: f32,
    /// Adam's learning rate (1e-4).
    pub lr: f64,
    /// Transitions per step (100).
    pub batch_size: usize,
    /// Gradient steps in stage 1 (10000, as PLAS's here).
    pub pretrain_steps: usize,
    /// Gradient steps per periodic update in stage 2 (1; 0 keeps it frozen after stage 1).
    pub periodic_steps: usize,
    /// Transitions the state change's whitening is computed over (10000).
    pub stat_samples: usize,
    /// The latent actor's bound `max_latent_action` (2, PLAS's), the policy's `b`.
    pub max_latent_action: f32,
}

impl Default for LaserConfig {
    fn default() -> Self {
        Self {
            latent_dim: 4,
            hidden: 256,
            kl: 0.5,
            transition_weight: 1.0,
            lr: 1e-4,
            batch_size: 100,
            pretrain_steps: 10_000,
            periodic_steps: 1,
            stat_samples: 10_000,
            max_latent_action: 2.0,
        }
    }
}

impl VaeSpec for LaserConfig {
    const NAME: &'static str = "laser";
    const LABEL: &'static str = "LASER";
    const STATE_KIND: Kind = Kind {
        magic: *b"LASERREP",
        version: 1,
        name: "a LASER representation state",
        old_version_hint: " (it was written by an older build: start a new run)",
    };

    fn validate(&self) -> Result<(), RangeError> {
        check_range("laser.latent_dim", self.latent_dim, 1..=4096)?;
        check_range("laser.hidden", self.hidden, 1..=65536)?;
        check_range("laser.kl", self.kl, 0.0..=1e3)?;
        check_range("laser.transition_weight", self.transition_weight, 0.0..=1e3)?;
        check_range("laser.lr", self.lr, 1e-12..=1.0)?;
        check_range("laser.batch_size", self.batch_size, 2..=1_000_000)?;
        check_range("laser.pretrain_steps", self.pretrain_steps, 0..=100_000_000)?;
        check_range("laser.periodic_steps", self.periodic_steps, 0..=1_000_000)?;
        check_range("laser.stat_samples", self.stat_samples, 2..=10_000_000)?;
        check_range("laser.max_latent_action", self.max_latent_action, 1e-3..=1e3)?;
        Ok(())
    }

    fn shape(&self, _act_dim: usize) -> Shape {
        Shape {
            latent_dim: self.latent_dim,
            enc_hidden: vec![self.hidden; 2],
            dec_hidden: vec![self.hidden],
            head: StateHead::Transition { hidden: self.hidden },
            kl: self.kl,
            action_weight: 1.0,
            residual_weight: self.transition_weight,
            lr: self.lr,
            batch_size: self.batch_size,
            pretrain_steps: self.pretrain_steps,
            periodic_steps: self.periodic_steps,
            stat_samples: self.stat_samples,
            range: RangeRule::Fixed { b: self.max_latent_action },
        }
    }
}
