//! CVAE, the paper's "forward prediction" baseline (appendix B.2.2, Table 2): HyAR's
//! conditional VAE (Li et al., ICLR 2022) without its embedding table for discrete actions, as
//! a single-step (`k = 1`), state-conditioned latent action space, on the engine both
//! state-conditioned VAEs share ([`super::cond_vae`]). `docs/cvae.md` is what this is held to:
//! the official code (`TJU-DRL-LAB/self-supervised-rl`, `HyAR/`, commit `ece9562`), file by
//! file.
//!
//! The networks (Table 2): the encoder `q(z | s, a)`, `[s, a] → 256 → 256` (ReLU), heads `μ` and
//! `log σ` (clamped to `[−4, 15]`, the official clamp); the decoder `[s, z] → 256 → 256` (ReLU)
//! with two heads on its last hidden layer: the action squashed into the bounds (the official
//! `max_action · tanh`), and the cascaded residual head `256 → 256 (ReLU) → obs_dim` predicting
//! the whitened state residual `(s' − s − mean) / std`.
//!
//! The loss (the official `loss`, means): `residual_weight · MSE(Δŝ, Δs_w) + action_weight ·
//! MSE(â, a) + kl · KL(q ‖ N(0, I))`; defaults 1, 2, 0.5 as the code's live line. Adam, lr
//! `1e-4`. Stage 1: the residual's whitening, `pretrain_steps` steps, the range. Stage 2: every
//! `acr.update_interval` environment steps, `periodic_steps` steps on the `β`-mix of `D_r` and
//! `D`, then the range again (HyAR recomputes its bounds after every VAE step).
//!
//! The range (HyAR's latent constraint): per latent dimension the `range_percentile`-th and
//! `(100 − range_percentile)`-th percentiles (2 and 98) of `range_samples` sampled encodings
//! `z = μ + σ ε`, onto which the policy's `[−1, 1]` maps linearly: `μ_range = (P_hi + P_lo) / 2`,
//! `σ_range = (P_hi − P_lo) / 2`, `b = 1`.
//!
//! # Differences from the official code (each a decision, `docs/cvae.md`'s last section)
//! - Table 2's network: `[s, a]` and `[s, z]` concatenated into two hidden layers, where the code
//!   gates a `(s, e_k)` branch with the action's (or latent's) branch and has a third layer; the
//!   gate exists to mix in the discrete embedding, which CVAE drops.
//! - Latent size `act_dim` (Table 2), where HyAR uses twice the continuous parameters' size.
//! - The residual target is whitened and predicted linearly: HyAR's `tanh(Δŝ)` relies on its
//!   states scaled into `[−1, 1]`; raw MuJoCo residuals are not.
//! - One persistent Adam (the code re-creates its Adam at every step, which makes each step
//!   about `lr · sign(g)`).
//! - Batch 100 (Table 2; the code's VAE uses 64). Pre-training data: `D_r`'s uniform random
//!   actions (HyAR's 5000 random episodes), drawn with replacement.
//! - The periodic update follows ACR's schedule, as issue 38 asks ("updated periodically as ACR
//!   is"), where HyAR takes one step every 10 episodes from episode 1000.
//! - HyAR's representation-shift correction (a sampled latent is re-encoded where the decoder's
//!   residual prediction misses by more than 5× its mean error) is not done here; the trainer's
//!   `acr.relabel` re-encodes sampled transitions unconditionally, with their state.

use serde::{Deserialize, Serialize};

use super::cond_vae::{CondVae, RangeRule, Shape, StateHead, VaeSpec};
use crate::checks::{RangeError, check_range};
use crate::frame::Kind;

/// The CVAE representation (see the module docs).
pub type Cvae = CondVae<CvaeConfig>;

/// `[cvae]`: the CVAE's hyperparameters (Table 2 and the official code, `docs/cvae.md`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CvaeConfig {
    /// Latent size; `None` means `act_dim` (Table 2).
    pub latent_dim: Option<usize>,
    /// Width of every hidden layer (256).
    pub hidden: usize,
    /// Weight of the KL term (0.5).
    pub kl: f32,
    /// Weight of the action reconstruction term (2.0).
    pub action_weight: f32,
    /// Weight of the state-residual term (1.0).
    pub residual_weight: f32,
    /// Adam's learning rate (1e-4).
    pub lr: f64,
    /// Transitions per step (100, Table 2).
    pub batch_size: usize,
    /// Gradient steps in stage 1 (5000, the official `vae_train(train_step=5000)`).
    pub pretrain_steps: usize,
    /// Gradient steps per periodic update in stage 2 (1, as HyAR's and ACR's).
    pub periodic_steps: usize,
    /// Transitions the residual's whitening is computed over (10000).
    pub stat_samples: usize,
    /// Sampled encodings the range's percentiles are computed over (5000, the official).
    pub range_samples: usize,
    /// The lower percentile of the range (2: the range is `[P2, P98]` per dimension).
    pub range_percentile: f32,
}

impl Default for CvaeConfig {
    fn default() -> Self {
        Self {
            latent_dim: None,
            hidden: 256,
            kl: 0.5,
            action_weight: 2.0,
            residual_weight: 1.0,
            lr: 1e-4,
            batch_size: 100,
            pretrain_steps: 5000,
            periodic_steps: 1,
            stat_samples: 10_000,
            range_samples: 5000,
            range_percentile: 2.0,
        }
    }
}

impl VaeSpec for CvaeConfig {
    const NAME: &'static str = "cvae";
    const LABEL: &'static str = "CVAE";
    const STATE_KIND: Kind = Kind {
        magic: *b"CVAEREPR",
        version: 1,
        name: "a CVAE representation state",
        old_version_hint: " (it was written by an older build: start a new run)",
    };

    fn validate(&self) -> Result<(), RangeError> {
        if let Some(d) = self.latent_dim {
            check_range("cvae.latent_dim", d, 1..=4096)?;
        }
        check_range("cvae.hidden", self.hidden, 1..=65536)?;
        check_range("cvae.kl", self.kl, 0.0..=1e3)?;
        check_range("cvae.action_weight", self.action_weight, 0.0..=1e3)?;
        check_range("cvae.residual_weight", self.residual_weight, 0.0..=1e3)?;
        check_range("cvae.lr", self.lr, 1e-12..=1.0)?;
        check_range("cvae.batch_size", self.batch_size, 2..=1_000_000)?;
        check_range("cvae.pretrain_steps", self.pretrain_steps, 0..=100_000_000)?;
        check_range("cvae.periodic_steps", self.periodic_steps, 0..=1_000_000)?;
        check_range("cvae.stat_samples", self.stat_samples, 2..=10_000_000)?;
        check_range("cvae.range_samples", self.range_samples, 2..=10_000_000)?;
        check_range("cvae.range_percentile", self.range_percentile, 0.0..=49.0)?;
        Ok(())
    }

    fn shape(&self, act_dim: usize) -> Shape {
        Shape {
            latent_dim: self.latent_dim.unwrap_or(act_dim),
            enc_hidden: vec![self.hidden; 2],
            dec_hidden: vec![self.hidden; 2],
            head: StateHead::Residual,
            kl: self.kl,
            action_weight: self.action_weight,
            residual_weight: self.residual_weight,
            lr: self.lr,
            batch_size: self.batch_size,
            pretrain_steps: self.pretrain_steps,
            periodic_steps: self.periodic_steps,
            stat_samples: self.stat_samples,
            range: RangeRule::Percentile { samples: self.range_samples, percentile: self.range_percentile },
        }
    }
}
