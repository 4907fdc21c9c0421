//! TD3 over latent chunks (stage 2 of ACR, Eq. 5 and 6), as a pure update.
//!
//! Fujimoto, van Hoof, Meger: "Addressing Function Approximation Error in Actor-Critic Methods"
//! (TD3), run in the standardised latent space of the action-chunk representation. All training
//! state (actor `π_ω`, twin critics `Q_θ1, Q_θ2`, their targets, both Adam optimisers, the update
//! counter and the RNG) lives in one [`Td3State`]; [`update`] takes it and one
//! [`TransitionBatch`] of `(chunk, i)` samples and returns [`Td3Metrics`]. No IO, no clock.
//!
//! One update, in the paper's order:
//! 1. Select the target action with clipped noise (target policy smoothing):
//!    `z' = clip(π̄(s_{t+k}) + clip(N(0, (0.2 b)²), −0.5 b, 0.5 b), −b, b)`.
//! 2. Compute the target (Eq. 5, `r` indexed from `t+i`):
//!    `y = Σ_{j<k−i} γ^j r_{t+i+j} + γ^{k−i}·notdone·min_n Q̄_n(s_{t+k}, z', 0)`; the replay
//!    buffer has already reduced the first term and the bootstrap factor per sample.
//! 3. Critic loss (Eq. 5): `Σ_m mean (Q_m(s_{t+i}, z, i) − y)²`, one Adam step.
//! 4. Every `policy_frequency`-th update (delayed policy update): actor loss
//!    `−mean Q_1(s_t, π(s_t), 0)` (its gradient is Eq. 6), one Adam step, then soft target
//!    updates with `τ`.
//!
//! The policy's last layer is `b·tanh`; target smoothing and exploration are scaled by `b`.
//! With `k = 1` and the identity representation (`latent_dim = act_dim`, `b = 1` for actions
//! normalised to `[-1, 1]`) this is plain TD3 on raw actions, the RQ1 baseline: the step input is
//! then always 0 and its weights receive no gradient, so it is exactly the same code.
//!
//! # Layout
//! - this file: [`Td3Config`], [`Td3State`], [`update`], parameter init and export, the
//!   noise (the only randomness, drawn here so that both backends see the same);
//! - `fast`: the update in plain Rust with hand-written backward passes (the default backend);
//! - `reference`: the same update on burn-flex tensors (autodiff, burn's Adam), the reference.
//! - `seam`: TD3 as a [`crate::algo::Algorithm`] (what the trainer, checkpoints and export see:
//!   the metrics as named scalars, the refused steps by part, the state as bytes).
//!
//! # Deviations and decisions
//! - The in-chunk step enters the critic as one extra input `i / k ∈ [0, 1)` (scaled so that
//!   it has the size of the other inputs); the target's step is 0 (a chunk boundary).
//! - Both critics are stored stacked: their first layers side by side as one
//!   `[in, 2·hidden]` weight (one matmul for both), the later layers as `[2, d_in, d_out]` for a
//!   batched matmul. This is a storage choice only; each critic is still its own network.
//! - The actor loss is computed with the critic's weights held constant (gradients flow through
//!   `Q_1` into the actor only), which is what TD3's `actor_optimizer.step()` amounts to, and saves
//!   the critic's weight gradients.
//! - Initialisation follows PyTorch's `nn.Linear` default (weights and biases
//!   `U(±1/√fan_in)`), as the official TD3 does, drawn from the state's seeded RNG so that a
//!   seed gives the same network on every backend.
//! - Adam with `ε = 1e-8` (PyTorch's default, used by the official TD3; burn's default is 1e-5).
//! - Separate learning rates for actor and critic (both 3e-4 by default).
//! - `update` checks the batch's shapes and returns an error instead of panicking.
//! - The targets move only on delayed-policy updates (every `policy_frequency`-th, counting
//!   from 1: updates 2, 4, …), as in the official TD3.
//! - All randomness (initialisation, target smoothing noise) comes from the state's
//!   `ChaCha8Rng`, drawn on the CPU here, so one seed gives one run on either backend.
//! - **Two backends, plain Rust by default.** The target is one update at batch 100 in
//!   ≤ 2.5 ms on one thread. The burn-flex version with the structural fixes above (stacked
//!   critics, constant-weight actor pass, plain-device targets) measured 3.3–3.8 ms here (`cargo
//!   bench -p learner --bench td3_update`, 2 cores shared with other builds), about the 3.5 ms
//!   of a plain burn version: a profile showed its matrix kernels at roughly two thirds of the
//!   time and the rest in per-operation costs (graph recording, an allocation per result, one
//!   memory pass per elementwise op, Adam as about ten tensor ops per parameter tensor). The
//!   `fast` backend computes the same update over flat preallocated buffers: hand-written
//!   backward passes with bias, ReLU and masks fused into the passes, one Adam pass per network
//!   with the soft target update fused in (`crate::nn::adam`, shared with ACR's fast step),
//!   everything compiled for AVX2+FMA when the CPU has it (`crate::nn::simd`), and the kit's
//!   single-thread products (`crate::nn::gemm`). Its first version had hand-written AVX2
//!   products of its own (`td3::kernels`, written before the learner linked `gemm`), which
//!   measured about 2.1 ms at batch 100 in the quieter runs, and
//!   2.15–2.16 ms of on-CPU time in four runs at load averages 4–6 (wall time there was
//!   3.9–5.4 ms: the thread got about half a core); the floor at burn-flex's best on-CPU matrix
//!   speed (about 83 GFLOP/s for these shapes) plus Adam is about 2.05 ms. The tests
//!   hold both backends to each other parameter by parameter, and every behavioural test runs
//!   on both. Those kernels went once the kit's `gemm` (AVX-512 kernels on this machine)
//!   measured faster at these shapes: alternating the two in one process, 20 updates a turn,
//!   40 turns, three runs, the `gemm` update took 0.83-0.95x the kernels' time at batch 100
//!   and 0.85-0.90x at batch 256 (2026-12-21, the machine otherwise idle).

mod reference;
mod fast;
pub mod seam;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::batch::TransitionBatch;
use crate::checks::{RangeError, check_range};
use crate::frame::{self, FrameError, FrameReader, Kind};

/// TD3's hyperparameters; the defaults are the official implementation's. The knobs every
/// algorithm shares are not here (issue 34): the networks' width is `policy.hidden` (passed to
/// [`Td3State::new`]), the batch and buffer sizes are `[replay]`'s
/// (`replay::ReplayConfig`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Td3Config {
    /// Adam learning rate of the actor (TD3: 3e-4).
    pub actor_lr: f64,
    /// Adam learning rate of the critics (TD3: 3e-4).
    pub critic_lr: f64,
    /// Adam's ε (PyTorch's default 1e-8, which the official TD3 uses).
    pub adam_epsilon: f32,
    /// Discount factor `γ` (TD3: 0.99).
    pub gamma: f32,
    /// Soft target update rate `τ` (TD3: 0.005); 1 copies the online networks.
    pub tau: f32,
    /// Std of the target policy smoothing noise, in units of `td3.noise_unit` (TD3: 0.2).
    pub policy_noise: f32,
    /// Clip of the target policy smoothing noise, in units of `td3.noise_unit` (TD3: 0.5).
    pub noise_clip: f32,
    /// The actor and the targets are updated every `policy_frequency` critic updates (TD3: 2).
    pub policy_frequency: usize,
    /// Std of the Gaussian exploration noise at acting time, in units of `td3.noise_unit`
    /// (TD3: 0.1).
    pub exploration_noise: f32,
    /// What the three noise scales above are relative to: `b` (the default, docs/acr.md: the
    /// policy's bound, so TD3's numbers mean what they mean on a `[-1, 1]` action box) or `one`
    /// (absolute in the policy's coordinates: for ACR, whose `z` is standardised, in units of
    /// the latent's std, however far `b` reaches beyond the data). Plain TD3 (`b = 1`): the same.
    pub noise_unit: NoiseUnit,
    /// What the target policy smoothing noise (`policy_noise`, `noise_clip`) alone is relative
    /// to; exploration keeps `noise_unit`. `same` (default): `noise_unit`. `b_over_k`: `b / k`,
    /// DynE's (its TD3 over `k`-step embeddings smooths with `0.2 · max_embedding / k`), so the
    /// smoothing does not grow with the chunk. `b`, `one`: as for `noise_unit`.
    pub smoothing_unit: SmoothingUnit,
    /// Which states the delayed actor update maximises `Q_1(s, π(s), 0)` at: `chunk_start`
    /// (default, Eq. 6: the state each sampled chunk was chosen at) or `every_step` (the
    /// sampled in-chunk state `s_{t+i}` itself, as DynE's official code does: its policy acts at
    /// chunk boundaries only but is trained at every state of its buffer).
    pub actor_states: ActorStates,
}

/// The unit of TD3's noise scales ([`Td3Config::noise_unit`]); the actors share it.
pub use protocol::snapshot::NoiseUnit;

/// Where the actor update is taken ([`Td3Config::actor_states`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ActorStates {
    /// The chunk's start state `s_t` (Eq. 6).
    ChunkStart,
    /// The sampled step's state `s_{t+i}` (DynE's).
    EveryStep,
}

/// The unit of the target policy smoothing noise ([`Td3Config::smoothing_unit`]); learner-only.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SmoothingUnit {
    /// As `td3.noise_unit`.
    Same,
    /// The policy's bound `b`.
    B,
    /// `b / k`, DynE's.
    BOverK,
    /// 1, absolute in the policy's (standardised) coordinates.
    One,
}

impl SmoothingUnit {
    /// The unit for range `b`, chunk length `k` and the exploration unit `noise_unit`.
    pub fn scale(self, b: f32, k: usize, noise_unit: NoiseUnit) -> f32 {
        match self {
            SmoothingUnit::Same => noise_unit.scale(b),
            SmoothingUnit::B => b,
            SmoothingUnit::BOverK => b / k.max(1) as f32,
            SmoothingUnit::One => 1.0,
        }
    }
}

impl Default for Td3Config {
    fn default() -> Self {
        Self {
            actor_lr: 3e-4,
            critic_lr: 3e-4,
            adam_epsilon: 1e-8,
            gamma: 0.99,
            tau: 0.005,
            policy_noise: 0.2,
            noise_clip: 0.5,
            policy_frequency: 2,
            exploration_noise: 0.1,
            noise_unit: NoiseUnit::B,
            smoothing_unit: SmoothingUnit::Same,
            actor_states: ActorStates::ChunkStart,
        }
    }
}

impl Td3Config {
    /// Checks every field's range; errors name the field as `td3.<field>`.
    pub fn validate(&self) -> Result<(), RangeError> {
        check_range("td3.actor_lr", self.actor_lr, 1e-9..=1.0)?;
        check_range("td3.critic_lr", self.critic_lr, 1e-9..=1.0)?;
        check_range("td3.adam_epsilon", self.adam_epsilon, 1e-12..=1.0)?;
        check_range("td3.gamma", self.gamma, 0.0..=1.0)?;
        check_range("td3.tau", self.tau, 1e-6..=1.0)?;
        check_range("td3.policy_noise", self.policy_noise, 0.0..=10.0)?;
        check_range("td3.noise_clip", self.noise_clip, 0.0..=10.0)?;
        check_range("td3.policy_frequency", self.policy_frequency, 1..=1000)?;
        check_range("td3.exploration_noise", self.exploration_noise, 0.0..=10.0)?;
        Ok(())
    }
}

/// Sizes of the networks: the policy maps `obs_dim → latent_dim`, the critics take
/// `(s, z, i/k)` (every algorithm's, [`crate::algo::PolicyDims`]).
pub use crate::algo::PolicyDims as Td3Dims;

/// Errors of the TD3 module.
#[derive(Debug, thiserror::Error)]
pub enum Td3Error {
    #[error("batch field `{field}`: expected {expected}, found {found}")]
    Batch {
        field: &'static str,
        expected: String,
        found: String,
    },
    #[error("policy dims: expected obs_dim, latent_dim, k ≥ 1, found {0:?}")]
    Dims(Td3Dims),
    #[error("range b: expected a finite value > 0, found {0}")]
    Range(f32),
    #[error(transparent)]
    Config(#[from] RangeError),
    #[error("algorithm state: {what}: expected {expected}, found {found}")]
    Checkpoint {
        what: &'static str,
        expected: String,
        found: String,
    },
    /// The state's bytes are not a readable TD3 state frame (names what was wrong).
    #[error(transparent)]
    State(#[from] FrameError),
    #[error("{0} is not supported")]
    Unsupported(&'static str),
}

/// The TD3 state's frame ([`crate::frame`]). 2: the frame (version 1 had its own layout and
/// an FNV-1a checksum).
pub const STATE_KIND: Kind = Kind {
    magic: *b"ACRTD3\0\0",
    version: 2,
    name: "a TD3 state",
    old_version_hint: " (it was written by an older build: start a new run)",
};

/// The TD3 state's first section: everything but the eight float buffers, which follow as
/// `f32` sections in the order of `FastNets::buffers` (actor, actor target, actor Adam `m`,
/// `v`, critics, critic targets, critic Adam `m`, `v`), `buffer_lens` long.
#[derive(Serialize, Deserialize)]
struct StateHead {
    /// The config as JSON text, not bincode: bincode is positional, JSON lets a build that
    /// added a config field (with its default) still read the state (see [`crate::frame`]).
    /// It holds the hidden width too, as `hidden` beside the `[td3]` fields ([`config_json`]).
    config: String,
    obs_dim: usize,
    latent_dim: usize,
    k: usize,
    b: f32,
    n_updates: u64,
    rng_seed: [u8; 32],
    rng_stream: u64,
    rng_word_pos: u128,
    /// Adam's step counters of the actor and the critics.
    adam_steps: (i32, i32),
    buffer_lens: [u64; 8],
}

/// What one update did, for logging (`losses/qf_loss`, `losses/actor_loss`, …).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Td3Metrics {
    /// `mean (Q_1 − y)² + mean (Q_2 − y)²`.
    pub critic_loss: f32,
    /// `−mean Q_1(s_t, π(s_t), 0)`, on updates where the actor moved.
    pub actor_loss: Option<f32>,
    /// Mean of `Q_1(s_{t+i}, z, i)` over the batch.
    pub q1_mean: f32,
    /// Mean of `Q_2(s_{t+i}, z, i)` over the batch (`None` with one critic: DDPG).
    pub q2_mean: Option<f32>,
    /// Mean of the target `y`.
    pub target_mean: f32,
    /// Updates done so far, this one included.
    pub n_updates: u64,
    /// The step the divergence guard refused, if any: a refused critic step changes nothing
    /// (no critic, actor or target moved); a refused actor step leaves the actor and its
    /// target as they were (the critic's step, already checked, stands).
    pub refused: Option<Refused>,
}

/// What made the divergence guard refuse a step: its loss, or its gradient, was not finite
/// (NaN or ±∞). A refused step is not applied, so the parameters stay as they were.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Refused {
    CriticLoss,
    CriticGradient,
    ActorLoss,
    ActorGradient,
}

impl Refused {
    /// Whether the critic's step was refused (so nothing of the update was applied).
    pub fn critic(self) -> bool {
        matches!(self, Self::CriticLoss | Self::CriticGradient)
    }
}

impl std::fmt::Display for Refused {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::CriticLoss => "a non-finite critic loss",
            Self::CriticGradient => "a non-finite critic gradient",
            Self::ActorLoss => "a non-finite actor loss",
            Self::ActorGradient => "a non-finite actor gradient",
        })
    }
}

/// Flat parameters in the snapshot convention (the shared networks' [`crate::algo::nets`]).
pub use crate::algo::nets::FlatMlp;

/// Which implementation runs [`update`]. Both compute the same update from the same state;
/// the tests hold them to each other.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Td3Backend {
    /// Plain Rust over flat buffers with hand-written backward passes and the kit's
    /// single-thread `gemm` products (`fast`): the default, for speed.
    #[default]
    Fast,
    /// burn-flex tensors with autodiff and burn's Adam (`reference`): the reference.
    Burn,
}

/// What one update needs from the state besides the networks.
struct Step {
    n: usize,
    b: f32,
    tau: f32,
    actor_lr: f64,
    critic_lr: f64,
    update_actor: bool,
}

enum Nets {
    Fast(Box<fast::FastNets>),
    Burn(Box<reference::BurnNets>),
}

impl Nets {
    fn actor_flat(&self, target: bool) -> FlatMlp {
        match self {
            Self::Fast(n) => n.actor_flat(target),
            Self::Burn(n) => n.actor_flat(target),
        }
    }

    fn critic_flat(&self, m: usize, target: bool) -> FlatMlp {
        match self {
            Self::Fast(n) => n.critic_flat(m, target),
            Self::Burn(n) => n.critic_flat(m, target),
        }
    }

    fn policy(&self, states: &[f32], rows: usize, b: f32) -> Vec<f32> {
        match self {
            Self::Fast(n) => n.policy(states, rows, b),
            Self::Burn(n) => n.policy(states, rows, b),
        }
    }

    fn q_values(&self, m: usize, x: &[f32], rows: usize) -> Vec<f32> {
        match self {
            Self::Fast(n) => n.q_values(m, x, rows),
            Self::Burn(n) => n.q_values(m, x, rows),
        }
    }

    fn update(
        &mut self,
        step: &Step,
        critic_input: &[f32],
        batch: &TransitionBatch,
        noise: &[f32],
    ) -> Td3Metrics {
        match self {
            Self::Fast(n) => n.update(step, critic_input, batch, noise),
            Self::Burn(n) => n.update(step, critic_input, batch, noise),
        }
    }
}

/// All of TD3's training state.
pub struct Td3State {
    config: Td3Config,
    /// How many critics (TD3: 2, the min of both in the target; DDPG, built on this update
    /// with one critic, no smoothing and no delay: 1).
    critics: usize,
    /// Width of both hidden layers of the actor and of each critic (`policy.hidden`).
    hidden: usize,
    dims: Td3Dims,
    /// Half-width of the policy's box `[-b, b]^latent_dim` (the adaptive range).
    b: f32,
    n_updates: u64,
    rng: ChaCha8Rng,
    backend: Td3Backend,
    nets: Nets,
    /// Target smoothing noise of one update. `[batch, latent_dim]`
    noise: Vec<f32>,
    /// Critic input `(s_{t+i}, z, i/k)` of one update. `[batch, critic_in]`
    critic_input: Vec<f32>,
}

impl Td3State {
    /// Fresh networks drawn from `seed`, both hidden layers of the actor and of each critic
    /// `hidden` wide (`policy.hidden`: one width, which the fast backend's kernels are built
    /// for); `b` is the current range (1 for plain TD3). Runs on the default (fast) backend.
    pub fn new(config: Td3Config, hidden: usize, dims: Td3Dims, b: f32, seed: u64) -> Result<Self, Td3Error> {
        Self::with_backend(config, hidden, dims, b, seed, Td3Backend::default())
    }

    /// As [`Td3State::new`], on the given backend; the same seed gives the same networks on
    /// both.
    pub fn with_backend(
        config: Td3Config,
        hidden: usize,
        dims: Td3Dims,
        b: f32,
        seed: u64,
        backend: Td3Backend,
    ) -> Result<Self, Td3Error> {
        Self::with_critics(config, 2, hidden, dims, b, seed, backend)
    }

    /// The update's general form, with `critics` critics (1 or 2): TD3 is 2 (the target takes
    /// their minimum), DDPG 1 ([`crate::algo::ddpg`]). The same seed gives the same networks
    /// on both backends.
    pub fn with_critics(
        config: Td3Config,
        critics: usize,
        hidden: usize,
        dims: Td3Dims,
        b: f32,
        seed: u64,
        backend: Td3Backend,
    ) -> Result<Self, Td3Error> {
        config.validate()?;
        check_range("critics", critics, 1..=2)?;
        check_range("policy.hidden", hidden, 1..=8192)?;
        if dims.obs_dim == 0 || dims.latent_dim == 0 || dims.k == 0 {
            return Err(Td3Error::Dims(dims));
        }
        check_b(b)?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let h = hidden;
        let actor = FlatMlp::init(&[dims.obs_dim, h, h, dims.latent_dim], &mut rng);
        let critic_dims = [dims.critic_in(), h, h, 1];
        let nets: Vec<FlatMlp> = (0..critics).map(|_| FlatMlp::init(&critic_dims, &mut rng)).collect();
        let nets = match backend {
            Td3Backend::Fast => Nets::Fast(Box::new(fast::FastNets::new(
                config.adam_epsilon,
                &actor,
                &nets,
            ))),
            Td3Backend::Burn => Nets::Burn(Box::new(reference::BurnNets::new(
                &config, &actor, &nets,
            ))),
        };
        Ok(Self {
            config,
            critics,
            hidden,
            dims,
            b,
            backend,
            n_updates: 0,
            rng,
            nets,
            noise: Vec::new(),
            critic_input: Vec::new(),
        })
    }

    pub fn config(&self) -> &Td3Config {
        &self.config
    }

    /// How many critics (TD3: 2, DDPG: 1).
    pub fn critics(&self) -> usize {
        self.critics
    }

    /// Width of the hidden layers (`policy.hidden`).
    pub fn hidden(&self) -> usize {
        self.hidden
    }

    pub fn dims(&self) -> Td3Dims {
        self.dims
    }

    pub fn backend(&self) -> Td3Backend {
        self.backend
    }

    /// The current range `b`.
    pub fn range(&self) -> f32 {
        self.b
    }

    /// Sets a new range `b` after the adaptive constraint moved it (appendix A.1).
    pub fn set_range(&mut self, b: f32) -> Result<(), Td3Error> {
        check_b(b)?;
        self.b = b;
        Ok(())
    }

    /// Updates done so far.
    pub fn n_updates(&self) -> u64 {
        self.n_updates
    }

    /// The policy in the flat snapshot convention; its output map is `b·tanh`.
    pub fn policy_flat(&self) -> FlatMlp {
        self.nets.actor_flat(false)
    }

    /// The target policy `π̄`, flat.
    pub fn policy_target_flat(&self) -> FlatMlp {
        self.nets.actor_flat(true)
    }

    /// Critic `m < critics()` (`Q_θ1`, `Q_θ2`), flat, input `(s, z, i/k)`.
    pub fn critic_flat(&self, m: usize) -> FlatMlp {
        self.nets.critic_flat(m, false)
    }

    /// Target critic `m`, flat.
    pub fn critic_target_flat(&self, m: usize) -> FlatMlp {
        self.nets.critic_flat(m, true)
    }

    /// The first of the networks (policy, critics and their targets) that holds a NaN or an
    /// infinity, by name; `None` when every parameter is finite. What the learner checks
    /// before it checkpoints this state.
    pub fn non_finite_part(&self) -> Option<&'static str> {
        let finite = |m: FlatMlp| crate::nn::all_finite(&m.params);
        if !finite(self.policy_flat()) {
            Some("the policy")
        } else if !finite(self.policy_target_flat()) {
            Some("the target policy")
        } else if !(0..self.critics).all(|m| finite(self.critic_flat(m))) {
            Some("a critic")
        } else if !(0..self.critics).all(|m| finite(self.critic_target_flat(m))) {
            Some("a target critic")
        } else {
            None
        }
    }

    /// Fault injection for the divergence guard's tests: overwrites one parameter of the
    /// policy (`actor`) or of the critics with NaN. The fast backend only.
    pub fn poison(&mut self, actor: bool) -> Result<(), Td3Error> {
        match &mut self.nets {
            Nets::Fast(n) => {
                n.poison(actor);
                Ok(())
            }
            Nets::Burn(_) => Err(Td3Error::Unsupported("poisoning the reference backend")),
        }
    }

    /// `π(s)` for `rows` states (`[rows, obs_dim]` → `[rows, latent_dim]`), no noise.
    pub fn policy(&self, states: &[f32], rows: usize) -> Vec<f32> {
        self.nets.policy(states, rows, self.b)
    }

    /// `Q_m(s, z, i)` for `rows` samples, for inspection and tests.
    pub fn q_values(&self, m: usize, s: &[f32], z: &[f32], step: &[f32]) -> Vec<f32> {
        let rows = step.len();
        let mut x = Vec::with_capacity(rows * self.dims.critic_in());
        for r in 0..rows {
            x.extend_from_slice(&s[r * self.dims.obs_dim..(r + 1) * self.dims.obs_dim]);
            x.extend_from_slice(&z[r * self.dims.latent_dim..(r + 1) * self.dims.latent_dim]);
            x.push(step[r] / self.dims.k as f32);
        }
        self.nets.q_values(m, &x, rows)
    }
}

impl Td3State {
    /// The whole training state as bytes, for checkpoints (the caller writes them atomically):
    /// config, dims, `b`, the update counter, the RNG's exact position, and every parameter,
    /// target and Adam moment. A [`crate::frame`] of kind [`STATE_KIND`]: one structured
    /// section (`StateHead`: config as JSON, dims, `b`, `n_updates`, the RNG's seed, stream and word
    /// position, Adam's step counters, the buffers' lengths), then the eight float buffers as
    /// `f32` sections.
    ///
    /// Only the fast backend can be checkpointed (burn's optimiser state is not flat); for a
    /// burn state this is an error.
    pub fn to_bytes(&self) -> Result<Vec<u8>, Td3Error> {
        let Nets::Fast(nets) = &self.nets else {
            return Err(Td3Error::Checkpoint {
                what: "backend",
                expected: "the fast backend".into(),
                found: format!("{:?}", self.backend),
            });
        };
        let buffers = nets.buffers();
        let head = StateHead {
            config: config_json(&self.config, self.hidden, self.critics),
            obs_dim: self.dims.obs_dim,
            latent_dim: self.dims.latent_dim,
            k: self.dims.k,
            b: self.b,
            n_updates: self.n_updates,
            rng_seed: self.rng.get_seed(),
            rng_stream: self.rng.get_stream(),
            rng_word_pos: self.rng.get_word_pos(),
            adam_steps: nets.adam_steps(),
            buffer_lens: buffers.map(|b| b.len() as u64),
        };
        Ok(frame::to_vec(&STATE_KIND, |w| {
            w.structured(&head)?;
            for buf in buffers {
                w.f32s(&[buf])?;
            }
            Ok(())
        }))
    }

    /// Restores a state written by [`Td3State::to_bytes`], on the fast backend; continuing
    /// from it gives exactly the updates the original would have made. A damaged or foreign
    /// checkpoint is an error.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, Td3Error> {
        let mut r = FrameReader::open_slice(bytes, &STATE_KIND, "TD3 state")?;
        let head: StateHead = r.structured("head: config, dims, counters, RNG")?;
        let (config, hidden, critics) = config_from_json(&head.config)?;
        let dims = Td3Dims { obs_dim: head.obs_dim, latent_dim: head.latent_dim, k: head.k };
        let mut state = Self::with_critics(config, critics, hidden, dims, head.b, 0, Td3Backend::Fast)?;
        let Nets::Fast(nets) = &mut state.nets else {
            unreachable!("built on the fast backend")
        };
        for (buf, len) in nets.buffers_mut().into_iter().zip(head.buffer_lens) {
            if len != buf.len() as u64 {
                return Err(Td3Error::Checkpoint {
                    what: "buffer length",
                    expected: format!("{} values (from the dims and config)", buf.len()),
                    found: len.to_string(),
                });
            }
            r.f32s_into("network buffer", buf)?;
        }
        r.finish()?;
        nets.set_adam_steps(head.adam_steps.0, head.adam_steps.1);
        state.n_updates = head.n_updates;
        state.rng = ChaCha8Rng::from_seed(head.rng_seed);
        state.rng.set_stream(head.rng_stream);
        state.rng.set_word_pos(head.rng_word_pos);
        Ok(state)
    }
}

/// The state's config as JSON: the `[td3]` fields, the hidden width as `hidden` (the field
/// the TD3 config had until issue 34 moved it to `policy.hidden`, so a state written before
/// reads the same) and the number of critics as `critics` (absent before DDPG: 2).
fn config_json(config: &Td3Config, hidden: usize, critics: usize) -> String {
    let mut value = serde_json::to_value(config).expect("a config always serialises");
    let fields = value.as_object_mut().expect("a config is a JSON object");
    fields.insert("hidden".into(), hidden.into());
    fields.insert("critics".into(), critics.into());
    value.to_string()
}

/// The inverse of [`config_json`]. A state written before issue 34 also has `batch_size` and
/// `buffer_size` there (now `[replay]`'s, which shape no part of the state): they are dropped.
fn config_from_json(text: &str) -> Result<(Td3Config, usize, usize), Td3Error> {
    let bad = |found: String| Td3Error::Checkpoint { what: "config", expected: "a TD3 config as JSON, with `hidden`".into(), found };
    let mut value: serde_json::Value = serde_json::from_str(text).map_err(|e| bad(e.to_string()))?;
    let fields = value.as_object_mut().ok_or_else(|| bad(format!("{text:.80}")))?;
    let hidden = fields.remove("hidden").and_then(|h| h.as_u64()).ok_or_else(|| bad("no `hidden` width".into()))?;
    let critics = match fields.remove("critics") {
        None => 2,
        Some(c) => c.as_u64().ok_or_else(|| bad(format!("`critics` {c}")))? as usize,
    };
    fields.remove("batch_size");
    fields.remove("buffer_size");
    let config = serde_json::from_value(value).map_err(|e| bad(e.to_string()))?;
    Ok((config, hidden as usize, critics))
}

pub(crate) fn check_b(b: f32) -> Result<(), Td3Error> {
    if b.is_finite() && b > 0.0 {
        Ok(())
    } else {
        Err(Td3Error::Range(b))
    }
}

/// One TD3 update (see the module docs for the steps).
pub fn update(state: &mut Td3State, batch: &TransitionBatch) -> Result<Td3Metrics, Td3Error> {
    check_batch(state.dims, batch)?;
    let n = batch.n;
    let Td3Dims {
        obs_dim,
        latent_dim,
        k,
    } = state.dims;
    let b = state.b;
    let cfg = &state.config;

    // Target policy smoothing noise: ε̃ = clip(N(0, (0.2 u)²), −0.5 u, 0.5 u), u = b (docs/acr.md)
    // or 1 (`td3.noise_unit`), or b / k (`td3.smoothing_unit`).  [n, latent_dim]
    state.noise.resize(n * latent_dim, 0.0);
    let unit = cfg.smoothing_unit.scale(b, k, cfg.noise_unit);
    let (std, clip) = (cfg.policy_noise * unit, cfg.noise_clip * unit);
    if std == 0.0 {
        // No smoothing (DDPG): nothing to draw, and the RNG draws nothing else.
        state.noise.fill(0.0);
    } else {
        for e in state.noise.iter_mut() {
            *e = (standard_normal(&mut state.rng) * std).clamp(-clip, clip);
        }
    }

    // Critic input (s_{t+i}, z, i/k).  [n, critic_in]
    let width = state.dims.critic_in();
    state.critic_input.resize(n * width, 0.0);
    for r in 0..n {
        let row = &mut state.critic_input[r * width..(r + 1) * width];
        row[..obs_dim].copy_from_slice(&batch.s_i[r * obs_dim..(r + 1) * obs_dim]);
        row[obs_dim..obs_dim + latent_dim]
            .copy_from_slice(&batch.z[r * latent_dim..(r + 1) * latent_dim]);
        row[width - 1] = batch.step[r] / k as f32;
    }

    state.n_updates += 1;
    let update_actor = state.n_updates.is_multiple_of(cfg.policy_frequency as u64);
    let step = Step {
        n,
        b,
        tau: cfg.tau,
        actor_lr: cfg.actor_lr,
        critic_lr: cfg.critic_lr,
        update_actor,
    };
    let mut metrics = state
        .nets
        .update(&step, &state.critic_input, batch, &state.noise);
    metrics.n_updates = state.n_updates;
    Ok(metrics)
}

/// Adds acting-time exploration noise to a policy output in place:
/// `z ← clip(z + N(0, std²), −b, b)` (ACR stage 2, "Acting"; `std = σ_expl · b` with
/// `td3.noise_unit = "b"`).
pub fn explore<R: Rng + ?Sized>(z: &mut [f32], b: f32, std: f32, rng: &mut R) {
    for v in z.iter_mut() {
        *v = (*v + standard_normal(rng) * std).clamp(-b, b);
    }
}

/// One `N(0, 1)` draw in `f32` (Box–Muller; the shared one in `protocol::draws`).
pub use protocol::draws::standard_normal_f32 as standard_normal;

pub(crate) fn check_batch(dims: Td3Dims, batch: &TransitionBatch) -> Result<(), Td3Error> {
    let bad = |field: &'static str, expected: String, found: String| {
        Err(Td3Error::Batch {
            field,
            expected,
            found,
        })
    };
    if batch.n == 0 {
        return bad("n", "at least one sample".into(), "0".into());
    }
    if batch.obs_dim != dims.obs_dim {
        return bad(
            "obs_dim",
            dims.obs_dim.to_string(),
            batch.obs_dim.to_string(),
        );
    }
    if batch.latent_dim != dims.latent_dim {
        return bad(
            "latent_dim",
            dims.latent_dim.to_string(),
            batch.latent_dim.to_string(),
        );
    }
    if batch.k != dims.k {
        return bad("k", dims.k.to_string(), batch.k.to_string());
    }
    let n = batch.n;
    for (field, len, want) in [
        ("s_i", batch.s_i.len(), n * dims.obs_dim),
        ("z", batch.z.len(), n * dims.latent_dim),
        ("step", batch.step.len(), n),
        ("reward_sum", batch.reward_sum.len(), n),
        ("s_next", batch.s_next.len(), n * dims.obs_dim),
        ("discount", batch.discount.len(), n),
        ("s_t", batch.s_t.len(), n * dims.obs_dim),
    ] {
        if len != want {
            return bad(field, format!("{want} floats"), len.to_string());
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A TD3 state written before issue 34 holds `hidden`, `batch_size` and `buffer_size` in
    /// its config: it reads, its width kept; today's states round-trip theirs.
    #[test]
    fn a_state_config_from_before_the_shared_knobs_moved_reads() {
        let mut old = serde_json::to_value(Td3Config { tau: 0.01, ..Td3Config::default() }).unwrap();
        let fields = old.as_object_mut().unwrap();
        fields.insert("hidden".into(), 48.into());
        fields.insert("batch_size".into(), 100.into());
        fields.insert("buffer_size".into(), 100_000.into());
        let (config, hidden, critics) = config_from_json(&old.to_string()).unwrap();
        assert_eq!((config.tau, hidden, critics), (0.01, 48, 2));
        let again = config_json(&config, hidden, 1);
        assert!(!again.contains("batch_size") && !again.contains("buffer_size"), "{again}");
        assert_eq!(config_from_json(&again).unwrap(), (config, 48, 1));
        let err = config_from_json(&serde_json::to_string(&Td3Config::default()).unwrap()).unwrap_err();
        assert!(err.to_string().contains("no `hidden` width"), "{err}");
    }
}
