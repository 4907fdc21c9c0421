//! PLAS, the paper's "reconstruction" baseline (appendix B.2.2, Table 1; Zhou, Bajracharya,
//! Held, CoRL 2020): a state-conditioned VAE over single actions whose decoder is the latent
//! policy's action space, online, on the engine both state-conditioned VAEs share
//! ([`super::cond_vae`]). `docs/plas.md` is what this is held to: the official code
//! (`Wenxuan-Zhou/PLAS`, commit `9fbc6ff`), file by file.
//!
//! The networks: the encoder `q(z | s, a)`, `[s, a] → 256 → 256` (ReLU), heads `μ` and `log σ`
//! (clamped to `[−4, 15]`, the official clamp); the decoder `[s, z] → 256 → 256 → a` (ReLU), the
//! action squashed into the bounds (the official `max_action · tanh`). Latent size `2 · act_dim`
//! (Table 1 and the code). The loss (the official `VAEModule.loss`, means): `MSE(â, a) + kl ·
//! KL(q ‖ N(0, I))`, `kl` 0.5. Adam, lr `1e-4`, batch 100.
//!
//! The range is PLAS's, fixed: its latent actor outputs `max_latent_action · tanh(·)` with
//! `max_latent_action = 2` (about 95 % of the prior's mass per dimension), the decoder reads that
//! `z` as it is: in our terms `μ = 0`, `σ = 1`, `b = 2`, never recomputed.
//!
//! # Differences from the official code (each a decision, `docs/plas.md`'s last section)
//! - Width 256 (Table 1) with two hidden layers (the code's depth; Table 1's "3 hidden layers"
//!   read as its three linear layers e1, e2, head), where the code has 750.
//! - Online: stage 1 trains the VAE on `D_r`'s uniform random actions (the official code trains
//!   it offline for 500k steps on a D4RL dataset), `pretrain_steps` steps; and, as issue 38 asks
//!   of every baseline, it is updated periodically on ACR's schedule (`periodic_steps` per
//!   `acr.update_interval`), where the official VAE is frozen after its training
//!   (`periodic_steps = 0` is that).
//! - The critic is the project's TD3 critic over the latent, `Q(s, z)`, as for every latent
//!   representation here, where PLAS's critic reads the decoded action `Q(s, D(s, z))` with the
//!   actor's gradient through the frozen decoder; and TD3's target (the minimum of the twins,
//!   smoothing, the delayed actor) rather than PLAS's BCQ-style `0.75 · min + 0.25 · max`. The
//!   exploration and smoothing noise are TD3's, in units of `b` (`td3.noise_unit = "b"`) or of
//!   the latent as configured; PLAS itself adds none (offline).

use serde::{Deserialize, Serialize};

use super::cond_vae::{CondVae, RangeRule, Shape, StateHead, VaeSpec};
use crate::checks::{RangeError, check_range};
use crate::frame::Kind;

/// The PLAS representation (see the module docs).
pub type Plas = CondVae<PlasConfig>;

/// `[plas]`: PLAS's hyperparameters (Table 1 and the official code, `docs/plas.md`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlasConfig {
    /// Latent size; `None` means `2 · act_dim` (Table 1, the official `latent_dim = action_dim *
    /// 2`).
    pub latent_dim: Option<usize>,
    /// Width of both hidden layers of the encoder and the decoder (256, Table 1; the code: 750).
    pub hidden: usize,
    /// Weight of the KL term (0.5, the official).
    pub kl: f32,
    /// Adam's learning rate (1e-4).
    pub lr: f64,
    /// Transitions per step (100).
    pub batch_size: usize,
    /// Gradient steps in stage 1 (10000; the official offline training takes 500k).
    pub pretrain_steps: usize,
    /// Gradient steps per periodic update in stage 2 (1; 0 keeps the VAE frozen after stage 1,
    /// as the official code does).
    pub periodic_steps: usize,
    /// The latent actor's bound `max_latent_action` (2), the policy's `b`.
    pub max_latent_action: f32,
}

impl Default for PlasConfig {
    fn default() -> Self {
        Self { latent_dim: None, hidden: 256, kl: 0.5, lr: 1e-4, batch_size: 100, pretrain_steps: 10_000, periodic_steps: 1, max_latent_action: 2.0 }
    }
}

impl VaeSpec for PlasConfig {
    const NAME: &'static str = "plas";
    const LABEL: &'static str = "PLAS";
    const STATE_KIND: Kind = Kind {
        magic: *b"PLASREPR",
        version: 1,
        name: "a PLAS representation state",
        old_version_hint: " (it was written by an older build: start a new run)",
    };

    fn validate(&self) -> Result<(), RangeError> {
        if let Some(d) = self.latent_dim {
            check_range("plas.latent_dim", d, 1..=4096)?;
        }
        check_range("plas.hidden", self.hidden, 1..=65536)?;
        check_range("plas.kl", self.kl, 0.0..=1e3)?;
        check_range("plas.lr", self.lr, 1e-12..=1.0)?;
        check_range("plas.batch_size", self.batch_size, 2..=1_000_000)?;
        check_range("plas.pretrain_steps", self.pretrain_steps, 0..=100_000_000)?;
        check_range("plas.periodic_steps", self.periodic_steps, 0..=1_000_000)?;
        check_range("plas.max_latent_action", self.max_latent_action, 1e-3..=1e3)?;
        Ok(())
    }

    fn shape(&self, act_dim: usize) -> Shape {
        Shape {
            latent_dim: self.latent_dim.unwrap_or(2 * act_dim),
            enc_hidden: vec![self.hidden; 2],
            dec_hidden: vec![self.hidden; 2],
            head: StateHead::None,
            kl: self.kl,
            action_weight: 1.0,
            residual_weight: 0.0,
            lr: self.lr,
            batch_size: self.batch_size,
            pretrain_steps: self.pretrain_steps,
            periodic_steps: self.periodic_steps,
            stat_samples: 0,
            range: RangeRule::Fixed { b: self.max_latent_action },
        }
    }
}
