//! DDPG (Lillicrap et al., 2016) in the representation's latent space, `run.algorithm = "ddpg"`.
//!
//! The paper's DDPG is the official TD3 repository's (`sfujim/TD3`), which has two: `DDPG.py`,
//! the original paper's settings (400-300 networks, the action entering the critic's second
//! layer, actor Adam 1e-4, critic Adam 1e-3 with L2 1e-2, `τ = 0.001`), and `OurDDPG.py`, the
//! "re-tuned" DDPG the TD3 paper reports beside TD3: TD3's networks and optimiser (256-256 ReLU,
//! the action concatenated with the state at the input, Adam 3e-4 for both, `τ = 0.005`, batch
//! 256, exploration `N(0, 0.1²)`), with one critic, no target policy smoothing and no delay. This
//! is `OurDDPG`: it differs from TD3 in exactly TD3's three changes, so ACR's gain over DDPG and
//! over TD3 are measured on the same networks, batch and buffer.
//!
//! One update (critic, actor, both targets, every update, as `OurDDPG.train`):
//! 1. `y = Σ_{j<k−i} γ^j r_{t+i+j} + γ^{k−i}·notdone·Q̄(s_{t+k}, π̄(s_{t+k}), 0)` (Eq. 5 with one
//!    critic and no smoothing noise);
//! 2. critic loss `mean (Q(s_{t+i}, z, i) − y)²`, one Adam step;
//! 3. actor loss `−mean Q(s_t, π(s_t), 0)` (Eq. 6), one Adam step;
//! 4. soft target updates with `τ`.
//!
//! It is TD3's update in its general form ([`Td3State::with_critics`] with one critic, smoothing
//! std 0, `policy_frequency` 1): the same fast backend and burn reference, held to each other by
//! the same tests, so no kernel is written twice.
//!
//! # Deviations and decisions
//! - As TD3 here: the in-chunk step enters the critic as `i / k`, the policy's last layer is
//!   `b·tanh` and the exploration noise is in units of `ddpg.noise_unit` (`b` by default); the
//!   hidden width is `policy.hidden`, the batch and buffer `[replay]`'s (the paper's, TD3's).
//! - `OurDDPG` updates the critic's target after the actor's step; here the critic's target
//!   moves in the critic's Adam pass, before the actor's step. The same numbers: the actor's step
//!   reads the online critic and changes no critic parameter.

use protocol::policy_file::NamedTensor;
use protocol::snapshot::{NoiseUnit, PolicyLayout};
use serde::{Deserialize, Serialize};

use super::td3::{ActorStates, SmoothingUnit, Td3Backend, Td3Config, Td3Error, Td3Metrics, Td3State};
use super::{AlgoError, Algorithm, PolicyDims, Section, UpdateReport};
use crate::batch::TransitionBatch;
use crate::checks::{RangeError, check_range};

/// DDPG's hyperparameters (`[ddpg]`); the defaults are `OurDDPG.py`'s. The knobs every
/// algorithm shares are `[policy]`'s and `[replay]`'s.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DdpgConfig {
    /// Adam learning rate of the actor (`OurDDPG`: 3e-4).
    pub actor_lr: f64,
    /// Adam learning rate of the critic (`OurDDPG`: 3e-4).
    pub critic_lr: f64,
    /// Adam's ε (PyTorch's default 1e-8).
    pub adam_epsilon: f32,
    /// Discount factor `γ` (0.99).
    pub gamma: f32,
    /// Soft target update rate `τ` (`OurDDPG`: 0.005).
    pub tau: f32,
    /// Std of the Gaussian exploration noise at acting time, in units of `ddpg.noise_unit`
    /// (the official `main.py`: 0.1).
    pub exploration_noise: f32,
    /// What `exploration_noise` is relative to: `b` (default) or `one` (as `td3.noise_unit`).
    pub noise_unit: NoiseUnit,
}

impl Default for DdpgConfig {
    fn default() -> Self {
        Self { actor_lr: 3e-4, critic_lr: 3e-4, adam_epsilon: 1e-8, gamma: 0.99, tau: 0.005, exploration_noise: 0.1, noise_unit: NoiseUnit::B }
    }
}

impl DdpgConfig {
    /// Checks every field's range; errors name the field as `ddpg.<field>`.
    pub fn validate(&self) -> Result<(), RangeError> {
        check_range("ddpg.actor_lr", self.actor_lr, 1e-9..=1.0)?;
        check_range("ddpg.critic_lr", self.critic_lr, 1e-9..=1.0)?;
        check_range("ddpg.adam_epsilon", self.adam_epsilon, 1e-12..=1.0)?;
        check_range("ddpg.gamma", self.gamma, 0.0..=1.0)?;
        check_range("ddpg.tau", self.tau, 1e-6..=1.0)?;
        check_range("ddpg.exploration_noise", self.exploration_noise, 0.0..=10.0)?;
        Ok(())
    }

    /// The same update as TD3's general form: one critic (given to it separately), no
    /// smoothing noise, the actor and the targets every update.
    fn core(&self) -> Td3Config {
        Td3Config {
            actor_lr: self.actor_lr,
            critic_lr: self.critic_lr,
            adam_epsilon: self.adam_epsilon,
            gamma: self.gamma,
            tau: self.tau,
            policy_noise: 0.0,
            noise_clip: 0.0,
            policy_frequency: 1,
            exploration_noise: self.exploration_noise,
            noise_unit: self.noise_unit,
            smoothing_unit: SmoothingUnit::Same,
            actor_states: ActorStates::ChunkStart,
        }
    }
}

/// All of DDPG's training state: its actor, its one critic, their targets and optimisers.
pub struct DdpgState(Td3State);

impl DdpgState {
    /// Fresh networks drawn from `seed` (hidden layers `hidden` wide), range `b`, on the fast
    /// backend.
    pub fn new(config: &DdpgConfig, hidden: usize, dims: PolicyDims, b: f32, seed: u64) -> Result<Self, Td3Error> {
        Self::with_backend(config, hidden, dims, b, seed, Td3Backend::Fast)
    }

    /// As [`DdpgState::new`] on the given backend (the burn reference for the tests).
    pub fn with_backend(config: &DdpgConfig, hidden: usize, dims: PolicyDims, b: f32, seed: u64, backend: Td3Backend) -> Result<Self, Td3Error> {
        config.validate()?;
        Ok(Self(Td3State::with_critics(config.core(), 1, hidden, dims, b, seed, backend)?))
    }

    /// The update's state (its networks, for inspection and tests).
    pub fn core(&self) -> &Td3State {
        &self.0
    }

    /// One update (see the module docs), with its detailed metrics (`q2_mean` is `None`).
    pub fn step(&mut self, batch: &TransitionBatch) -> Result<Td3Metrics, Td3Error> {
        super::td3::update(&mut self.0, batch)
    }
}

impl Section for DdpgConfig {
    fn validate(&self) -> Result<(), RangeError> {
        DdpgConfig::validate(self)
    }

    fn acting_noise(&self) -> (f32, NoiseUnit) {
        (self.exploration_noise, self.noise_unit)
    }

    fn build(&self, hidden: usize, dims: PolicyDims, b: f32, seed: u64) -> Result<Box<dyn Algorithm + Send>, AlgoError> {
        Ok(Box::new(DdpgState::new(self, hidden, dims, b, seed)?))
    }
}

/// DDPG's named scalars (`docs/metrics.md`): TD3's names, one critic's values.
pub const SCALARS: [(&str, &str); 3] = [
    (super::td3::seam::QF_LOSS, "DDPG: its critic's mean squared TD error"),
    (super::td3::seam::QF1_VALUES, "DDPG: mean `Q` over the batch"),
    (super::td3::seam::ACTOR_LOSS, "DDPG: the actor's loss (`-Q`), mean over the interval's updates"),
];

impl Algorithm for DdpgState {
    fn name(&self) -> &'static str {
        "ddpg"
    }

    fn n_updates(&self) -> u64 {
        self.0.n_updates()
    }

    fn set_range(&mut self, b: f32) -> Result<(), AlgoError> {
        Ok(self.0.set_range(b)?)
    }

    fn update(&mut self, batch: &mut TransitionBatch, report: &mut UpdateReport) -> Result<(), AlgoError> {
        Algorithm::update(&mut self.0, batch, report)
    }

    fn discount(&self) -> f32 {
        self.0.config().gamma
    }

    fn policy_layout(&self) -> PolicyLayout {
        Algorithm::policy_layout(&self.0)
    }

    fn export_policy(&self, out: &mut [f32]) -> Result<(), AlgoError> {
        Algorithm::export_policy(&self.0, out)
    }

    fn non_finite_part(&self) -> Option<&'static str> {
        self.0.non_finite_part()
    }

    fn poison(&mut self, part: &str) -> Result<(), AlgoError> {
        Algorithm::poison(&mut self.0, part)
    }

    fn state_to_bytes(&self) -> Result<Vec<u8>, AlgoError> {
        Ok(self.0.to_bytes()?)
    }

    fn load_state(&mut self, bytes: &[u8]) -> Result<(), AlgoError> {
        self.0.load_checked(bytes, "DDPG")
    }

    fn extra_tensors(&self) -> (Vec<NamedTensor>, &'static str) {
        Algorithm::extra_tensors(&self.0)
    }
}
