//! SAC (Haarnoja et al., 2018) in the representation's latent space, `run.algorithm = "sac"`.
//!
//! Which SAC: the version with a learned temperature of "Soft Actor-Critic Algorithms and
//! Applications" (Haarnoja et al., 2018b; the official `softlearning` code, and what CleanRL's
//! and Stable-Baselines3's SAC implement), not the first paper's with a state-value network and
//! a fixed temperature (the first official repository, `haarnoja/sac`). Its hyperparameters are
//! the paper's table: twin critics and their soft targets (`τ = 0.005`, every update), a
//! tanh-Gaussian policy, Adam 3e-4 for the actor, the critics and the temperature, `γ = 0.99`,
//! two hidden layers of 256 (`policy.hidden`), the temperature `α` learned towards the target
//! entropy `−dim(A)` from `α = 1`, one gradient step per update, batch 256 (the shared
//! `replay.batch_size`: set it to 256 for the paper's SAC; our TD3's default is 100).
//!
//! The policy is the snapshot's squashed Gaussian head ([`protocol::snapshot::PolicyHead`]):
//! the actor's last layer gives a mean `m` and a raw log-std `l` per latent dimension,
//! `σ = exp(clamp(l, −20, 2))`, and `z = b · tanh(m + σ ε)`, `ε ~ N(0, I)`. Over a latent its
//! log-probability has the squashing term and the range's:
//! `log π(z|s) = Σ_j [log N(ε_j) − log σ_j − log(1 − tanh²(u_j)) − log b]`, `u = m + σε` (the
//! density of `z` itself, so that the target entropy is in the latent's units whatever `b` is;
//! on raw actions `b = 1` and the term is 0). The actors draw from the head while training
//! with their own seed streams and act with its mode `b · tanh(m)` in evaluation.
//!
//! One update (the order of CleanRL's SAC and of the PyTorch peer's `sac` mode):
//! 1. Target: `z' ~ π(s_{t+k})` and
//!    `y = Σ_{j<k−i} γ^j r_{t+i+j} + γ^{k−i}·notdone·(min_m Q̄_m(s_{t+k}, z', 0) − α log π(z'|s_{t+k}))`
//!    (the replay has already reduced the first term and the bootstrap factor per sample);
//! 2. critic loss `Σ_m mean (Q_m(s_{t+i}, z, i) − y)²` (as TD3's), one Adam step, and the
//!    critics' soft target update;
//! 3. actor loss `mean (α log π(z̃|s_t) − min_m Q_m(s_t, z̃, 0))`, `z̃ ~ π(s_t)` reparameterised,
//!    through the updated critics with their weights held constant, one Adam step;
//! 4. temperature loss `−mean α (log π(z̃|s_t) + H̄)` (`log π` held constant; CleanRL's form,
//!    the gradient taken with respect to `log α`), one Adam step.
//!
//! `α` in steps 1 and 3 is the value before step 4. All randomness (initialisation, both
//! updates' `ε`) comes from the state's `ChaCha8Rng`, drawn here, so that both backends see the
//! same draws; the actors draw their own.
//!
//! # Layout
//! - this file: [`SacConfig`], [`SacState`], [`update`], the state as bytes;
//! - `fast`: the update in plain Rust with hand-written backward passes (the default backend),
//!   on the shared networks' passes ([`crate::algo::nets`]);
//! - `reference`: the same update on burn-flex tensors (autodiff, burn's Adam), the reference;
//! - `seam`: SAC as a [`crate::algo::Algorithm`].
//!
//! # Deviations and decisions
//! - The in-chunk step enters the critics as `i / k`, as TD3's; the target's and the actor's
//!   step is 0 (a chunk boundary), and the actor is trained at the chunk's start state `s_t`.
//! - The squashing correction is the stable `2(log 2 − u − softplus(−2u))` (the kit's
//!   [`crate::nn::gaussian::tanh_log_det`]), not `log(1 − tanh² + 1e-6)`.
//! - `log σ` is clamped to `[−20, 2]` (the official SAC's caps; the snapshot's head clamps the
//!   same), and no gradient passes the clamp where it binds.
//! - The critics' target moves in the critics' Adam pass (after their step, before the actor's):
//!   the same numbers as after the actor's step, which changes no critic.
//! - `sac.autotune = false` keeps `α` at `sac.initial_alpha` (the fixed temperature of the first
//!   paper, without its value network).

mod fast;
mod reference;
pub mod seam;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::algo::nets::FlatMlp;
use crate::algo::td3::{Refused, Td3Error, check_b};
use crate::algo::PolicyDims;
use crate::batch::TransitionBatch;
use crate::checks::{RangeError, check_range};
use crate::frame::{self, FrameReader, Kind};

/// Which implementation runs [`update`] (TD3's two: the fast one by default, burn's as the
/// reference).
pub use crate::algo::td3::Td3Backend as SacBackend;

/// SAC's hyperparameters (`[sac]`); the defaults are the paper's (2018b). The knobs every
/// algorithm shares are `[policy]`'s and `[replay]`'s.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SacConfig {
    /// Adam learning rate of the actor (3e-4).
    pub actor_lr: f64,
    /// Adam learning rate of the critics (3e-4).
    pub critic_lr: f64,
    /// Adam learning rate of the temperature's `log α` (3e-4).
    pub alpha_lr: f64,
    /// Adam's ε (PyTorch's default 1e-8).
    pub adam_epsilon: f32,
    /// Discount factor `γ` (0.99).
    pub gamma: f32,
    /// Soft target update rate `τ` of the critics, every update (0.005).
    pub tau: f32,
    /// The temperature `α` the run starts from (1).
    pub initial_alpha: f32,
    /// Whether `α` is learned towards the target entropy (true) or stays at `initial_alpha`.
    pub autotune: bool,
    /// The target entropy per latent dimension: `H̄ = target_entropy_per_dim · latent_dim`
    /// (the paper's `−dim(A)`: −1).
    pub target_entropy_per_dim: f32,
}

impl Default for SacConfig {
    fn default() -> Self {
        Self {
            actor_lr: 3e-4,
            critic_lr: 3e-4,
            alpha_lr: 3e-4,
            adam_epsilon: 1e-8,
            gamma: 0.99,
            tau: 0.005,
            initial_alpha: 1.0,
            autotune: true,
            target_entropy_per_dim: -1.0,
        }
    }
}

impl SacConfig {
    /// Checks every field's range; errors name the field as `sac.<field>`.
    pub fn validate(&self) -> Result<(), RangeError> {
        check_range("sac.actor_lr", self.actor_lr, 1e-9..=1.0)?;
        check_range("sac.critic_lr", self.critic_lr, 1e-9..=1.0)?;
        check_range("sac.alpha_lr", self.alpha_lr, 1e-9..=1.0)?;
        check_range("sac.adam_epsilon", self.adam_epsilon, 1e-12..=1.0)?;
        check_range("sac.gamma", self.gamma, 0.0..=1.0)?;
        check_range("sac.tau", self.tau, 1e-6..=1.0)?;
        check_range("sac.initial_alpha", self.initial_alpha, 1e-8..=1e4)?;
        check_range("sac.target_entropy_per_dim", self.target_entropy_per_dim, -100.0..=100.0)?;
        Ok(())
    }
}

/// The squashed Gaussian head's log-std caps (the snapshot's, which the actors clamp with).
pub const LOG_STD_MIN: f32 = protocol::snapshot::PolicyHead::LOG_STD_MIN;
pub const LOG_STD_MAX: f32 = protocol::snapshot::PolicyHead::LOG_STD_MAX;

/// What one update did, for logging.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SacMetrics {
    /// `mean (Q_1 − y)² + mean (Q_2 − y)²`.
    pub critic_loss: f32,
    /// `mean (α log π − min Q)`, when the critics' step went through.
    pub actor_loss: Option<f32>,
    /// `−α mean (log π + H̄)` (`None` without `autotune` or when the actor's step was refused).
    pub alpha_loss: Option<f32>,
    /// The temperature the update used (before its own step).
    pub alpha: f32,
    /// `−mean log π(z̃|s_t)` over the actor's batch, in the latent's units.
    pub entropy: Option<f32>,
    /// Mean of `Q_1(s_{t+i}, z, i)` over the batch.
    pub q1_mean: f32,
    /// Mean of `Q_2(s_{t+i}, z, i)` over the batch.
    pub q2_mean: f32,
    /// Mean of the target `y`.
    pub target_mean: f32,
    /// Updates done so far, this one included.
    pub n_updates: u64,
    /// The step the divergence guard refused, if any (as TD3's: a refused critic step changes
    /// nothing; a refused actor step leaves the actor and `α` as they were).
    pub refused: Option<Refused>,
}

/// What one update needs from the state besides the networks.
struct Step {
    n: usize,
    b: f32,
    tau: f32,
    actor_lr: f64,
    critic_lr: f64,
    alpha_lr: f64,
    /// `α = exp(log α)` before this update's temperature step.
    alpha: f32,
    /// `H̄`, when the temperature is learned.
    target_entropy: Option<f32>,
    /// `latent_dim · log b`, the range's term of every `log π`.
    log_b_sum: f32,
}

enum Nets {
    Fast(Box<fast::FastNets>),
    Burn(Box<reference::BurnNets>),
}

/// All of SAC's training state: the actor, both critics and their targets, `log α`, the three
/// optimisers, the update counter and the RNG.
pub struct SacState {
    config: SacConfig,
    hidden: usize,
    dims: PolicyDims,
    b: f32,
    n_updates: u64,
    rng: ChaCha8Rng,
    backend: SacBackend,
    nets: Nets,
    /// `ε` of the target's draw and of the actor's, one update's.  [batch, latent_dim] each
    eps_next: Vec<f32>,
    eps: Vec<f32>,
    /// Critic input `(s_{t+i}, z, i/k)`.  [batch, critic_in]
    critic_input: Vec<f32>,
}

/// SAC's state frame ([`crate::frame`]).
pub const STATE_KIND: Kind = Kind {
    magic: *b"ACRSAC\0\0",
    version: 1,
    name: "a SAC state",
    old_version_hint: " (it was written by another build: start a new run)",
};

/// The state's first section; ten float buffers follow in the order of `FastNets::buffers`.
#[derive(Serialize, Deserialize)]
struct StateHead {
    /// The `[sac]` config as JSON with the hidden width as `hidden`.
    config: String,
    obs_dim: usize,
    latent_dim: usize,
    k: usize,
    b: f32,
    n_updates: u64,
    rng_seed: [u8; 32],
    rng_stream: u64,
    rng_word_pos: u128,
    /// Adam's step counters of the actor, the critics and the temperature.
    adam_steps: (i32, i32, i32),
    buffer_lens: [u64; 10],
}

impl SacState {
    /// Fresh networks drawn from `seed` (PyTorch's `nn.Linear` init, as TD3's), both hidden
    /// layers `hidden` wide, range `b`; on the fast backend.
    pub fn new(config: SacConfig, hidden: usize, dims: PolicyDims, b: f32, seed: u64) -> Result<Self, Td3Error> {
        Self::with_backend(config, hidden, dims, b, seed, SacBackend::default())
    }

    /// As [`SacState::new`], on the given backend; one seed gives the same networks on both.
    pub fn with_backend(
        config: SacConfig,
        hidden: usize,
        dims: PolicyDims,
        b: f32,
        seed: u64,
        backend: SacBackend,
    ) -> Result<Self, Td3Error> {
        config.validate()?;
        check_range("policy.hidden", hidden, 1..=8192)?;
        if dims.obs_dim == 0 || dims.latent_dim == 0 || dims.k == 0 {
            return Err(Td3Error::Dims(dims));
        }
        check_b(b)?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let h = hidden;
        // The actor's last layer: the mean's columns, then the raw log-std's.
        let actor = FlatMlp::init(&[dims.obs_dim, h, h, 2 * dims.latent_dim], &mut rng);
        let critic_dims = [dims.critic_in(), h, h, 1];
        let critics = [FlatMlp::init(&critic_dims, &mut rng), FlatMlp::init(&critic_dims, &mut rng)];
        let log_alpha = config.initial_alpha.ln();
        let nets = match backend {
            SacBackend::Fast => Nets::Fast(Box::new(fast::FastNets::new(config.adam_epsilon, &actor, &critics, log_alpha))),
            SacBackend::Burn => Nets::Burn(Box::new(reference::BurnNets::new(config.adam_epsilon, &actor, &critics, log_alpha))),
        };
        Ok(Self {
            config,
            hidden,
            dims,
            b,
            n_updates: 0,
            rng,
            backend,
            nets,
            eps_next: Vec::new(),
            eps: Vec::new(),
            critic_input: Vec::new(),
        })
    }

    pub fn config(&self) -> &SacConfig {
        &self.config
    }

    pub fn hidden(&self) -> usize {
        self.hidden
    }

    pub fn dims(&self) -> PolicyDims {
        self.dims
    }

    pub fn backend(&self) -> SacBackend {
        self.backend
    }

    pub fn range(&self) -> f32 {
        self.b
    }

    /// Sets a new range `b` after the adaptive constraint moved it.
    pub fn set_range(&mut self, b: f32) -> Result<(), Td3Error> {
        check_b(b)?;
        self.b = b;
        Ok(())
    }

    pub fn n_updates(&self) -> u64 {
        self.n_updates
    }

    /// The temperature `α = exp(log α)`.
    pub fn alpha(&self) -> f32 {
        self.log_alpha().exp()
    }

    /// `log α`, the parameter the temperature's Adam moves.
    pub fn log_alpha(&self) -> f32 {
        match &self.nets {
            Nets::Fast(n) => n.log_alpha(),
            Nets::Burn(n) => n.log_alpha(),
        }
    }

    /// The last update's draws of `ε`: the target's and the actor's (`[batch, latent_dim]`
    /// each), for inspection and tests.
    pub fn last_draws(&self) -> (&[f32], &[f32]) {
        (&self.eps_next, &self.eps)
    }

    /// The target entropy `H̄ = sac.target_entropy_per_dim · latent_dim`.
    pub fn target_entropy(&self) -> f32 {
        self.config.target_entropy_per_dim * self.dims.latent_dim as f32
    }

    /// The actor in the flat snapshot convention: its last layer `[hidden, 2·latent_dim]`, the
    /// mean's columns then the raw log-std's.
    pub fn policy_flat(&self) -> FlatMlp {
        match &self.nets {
            Nets::Fast(n) => n.actor_flat(),
            Nets::Burn(n) => n.actor_flat(),
        }
    }

    /// Critic `m < 2`, flat, input `(s, z, i/k)`.
    pub fn critic_flat(&self, m: usize) -> FlatMlp {
        match &self.nets {
            Nets::Fast(n) => n.critic_flat(m, false),
            Nets::Burn(n) => n.critic_flat(m, false),
        }
    }

    /// Target critic `m`, flat.
    pub fn critic_target_flat(&self, m: usize) -> FlatMlp {
        match &self.nets {
            Nets::Fast(n) => n.critic_flat(m, true),
            Nets::Burn(n) => n.critic_flat(m, true),
        }
    }

    /// The policy's mode `b · tanh(m(s))` for `rows` states (what evaluation acts with).
    pub fn policy_mode(&self, states: &[f32], rows: usize) -> Vec<f32> {
        let out = crate::algo::nets::mlp_relu(&self.policy_flat(), states, rows);
        let l = self.dims.latent_dim;
        let mut z = Vec::with_capacity(rows * l);
        for r in 0..rows {
            z.extend(out[r * 2 * l..r * 2 * l + l].iter().map(|m| self.b * m.tanh()));
        }
        z
    }

    /// The first network holding a NaN or an infinity, by name; `None` when all are finite.
    pub fn non_finite_part(&self) -> Option<&'static str> {
        let finite = |m: FlatMlp| crate::nn::all_finite(&m.params);
        if !finite(self.policy_flat()) {
            Some("the policy")
        } else if !(0..2).all(|m| finite(self.critic_flat(m))) {
            Some("a critic")
        } else if !(0..2).all(|m| finite(self.critic_target_flat(m))) {
            Some("a target critic")
        } else if !self.log_alpha().is_finite() {
            Some("the temperature")
        } else {
            None
        }
    }

    /// Fault injection for the divergence guard's tests: one parameter of the actor or of the
    /// critics becomes NaN. The fast backend only.
    pub fn poison(&mut self, actor: bool) -> Result<(), Td3Error> {
        match &mut self.nets {
            Nets::Fast(n) => {
                n.poison(actor);
                Ok(())
            }
            Nets::Burn(_) => Err(Td3Error::Unsupported("poisoning the reference backend")),
        }
    }

    /// The whole state as bytes (a [`crate::frame`] of kind [`STATE_KIND`]); the fast backend
    /// only, as TD3's.
    pub fn to_bytes(&self) -> Result<Vec<u8>, Td3Error> {
        let Nets::Fast(nets) = &self.nets else {
            return Err(Td3Error::Checkpoint { what: "backend", expected: "the fast backend".into(), found: format!("{:?}", self.backend) });
        };
        let buffers = nets.buffers();
        let head = StateHead {
            config: config_json(&self.config, self.hidden),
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

    /// Restores a state written by [`SacState::to_bytes`]; continuing from it gives exactly the
    /// updates the original would have made. A damaged or foreign state is an error.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, Td3Error> {
        let mut r = FrameReader::open_slice(bytes, &STATE_KIND, "SAC state")?;
        let head: StateHead = r.structured("head: config, dims, counters, RNG")?;
        let (config, hidden) = config_from_json(&head.config)?;
        let dims = PolicyDims { obs_dim: head.obs_dim, latent_dim: head.latent_dim, k: head.k };
        let mut state = Self::with_backend(config, hidden, dims, head.b, 0, SacBackend::Fast)?;
        let Nets::Fast(nets) = &mut state.nets else { unreachable!("built on the fast backend") };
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
        nets.set_adam_steps(head.adam_steps);
        state.n_updates = head.n_updates;
        state.rng = ChaCha8Rng::from_seed(head.rng_seed);
        state.rng.set_stream(head.rng_stream);
        state.rng.set_word_pos(head.rng_word_pos);
        Ok(state)
    }
}

fn config_json(config: &SacConfig, hidden: usize) -> String {
    let mut value = serde_json::to_value(config).expect("a config always serialises");
    value.as_object_mut().expect("a config is a JSON object").insert("hidden".into(), hidden.into());
    value.to_string()
}

fn config_from_json(text: &str) -> Result<(SacConfig, usize), Td3Error> {
    let bad = |found: String| Td3Error::Checkpoint { what: "config", expected: "a SAC config as JSON, with `hidden`".into(), found };
    let mut value: serde_json::Value = serde_json::from_str(text).map_err(|e| bad(e.to_string()))?;
    let fields = value.as_object_mut().ok_or_else(|| bad(format!("{text:.80}")))?;
    let hidden = fields.remove("hidden").and_then(|h| h.as_u64()).ok_or_else(|| bad("no `hidden` width".into()))?;
    let config = serde_json::from_value(value).map_err(|e| bad(e.to_string()))?;
    Ok((config, hidden as usize))
}

/// One SAC update (see the module docs for the steps).
pub fn update(state: &mut SacState, batch: &TransitionBatch) -> Result<SacMetrics, Td3Error> {
    crate::algo::td3::check_batch(state.dims, batch)?;
    let n = batch.n;
    let PolicyDims { obs_dim, latent_dim, k } = state.dims;

    // The two draws of ε: the target's, then the actor's.  [n, latent_dim] each
    for eps in [&mut state.eps_next, &mut state.eps] {
        eps.resize(n * latent_dim, 0.0);
        for e in eps.iter_mut() {
            *e = crate::algo::td3::standard_normal(&mut state.rng);
        }
    }
    // Critic input (s_{t+i}, z, i/k).  [n, critic_in]
    let width = state.dims.critic_in();
    state.critic_input.resize(n * width, 0.0);
    for r in 0..n {
        let row = &mut state.critic_input[r * width..(r + 1) * width];
        row[..obs_dim].copy_from_slice(&batch.s_i[r * obs_dim..(r + 1) * obs_dim]);
        row[obs_dim..obs_dim + latent_dim].copy_from_slice(&batch.z[r * latent_dim..(r + 1) * latent_dim]);
        row[width - 1] = batch.step[r] / k as f32;
    }

    state.n_updates += 1;
    let cfg = &state.config;
    let step = Step {
        n,
        b: state.b,
        tau: cfg.tau,
        actor_lr: cfg.actor_lr,
        critic_lr: cfg.critic_lr,
        alpha_lr: cfg.alpha_lr,
        alpha: state.log_alpha().exp(),
        target_entropy: cfg.autotune.then(|| state.target_entropy()),
        log_b_sum: latent_dim as f32 * state.b.ln(),
    };
    let mut metrics = match &mut state.nets {
        Nets::Fast(nets) => nets.update(&step, &state.critic_input, batch, &state.eps_next, &state.eps),
        Nets::Burn(nets) => nets.update(&step, &state.critic_input, batch, &state.eps_next, &state.eps),
    };
    metrics.n_updates = state.n_updates;
    Ok(metrics)
}
