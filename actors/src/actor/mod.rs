//! The actor process (issue 6): `n` environments stepped under the learner's direction, with
//! batched latent-policy inference, streaming one chunk transition per executed action chunk.
//!
//! # Layout
//! - [`seeds`]: the SplitMix64 derivation of every random stream from `(S, a, e[, eval])`.
//! - [`inference`]: [`inference::BatchedPolicy`] (`z = π(s)`, `c = D(μ + σ ⊙ z)` over the `n`
//!   envs, no allocation), [`inference::explore`] and [`inference::random_chunk`].
//! - This module: the options ([`ActorOptions`] → [`ActorPlan`]), the pure stepping core
//!   ([`ActorCore`]: envs, episodes, chunk assembly; no IPC, no clocks) and the process loop
//!   ([`run_actor`]: control, weights, phases, shutdown).
//!
//! # Behaviour (the actor ↔ learner contract)
//! - Nothing is stepped before the first control message. `paused` stops stepping at the next
//!   chunk boundary; `shutdown` (or SIGINT/SIGTERM) ends the loop at the next chunk boundary and
//!   the process exits 0.
//! - **Random**: each env draws `k` independent uniform actions from its own noise stream;
//!   `z = 0`; flag `RANDOM_PHASE`; policy version [`PolicyVersion::RANDOM`].
//! - **Policy**: at every chunk boundary, batched over the `n` envs, `z = π(s) + ε` clipped to
//!   `[−b, b]` with `ε ~ N(0, (σ_expl b)²)` from each env's own stream, `c = D(μ + σ ⊙ z)`; the
//!   `k` actions run open-loop; the chunk carries `z`, `c` and the weights version used.
//! - **Evaluate**: the training envs stay where they are and send nothing; separate evaluation
//!   envs (own seed stream) run noise-free episodes one after another and each finished one is
//!   reported with `evaluation = true`. Leaving Evaluate drops unfinished evaluation episodes.
//! - Every finished training episode is reported (sum of rewards in `f64`, length in env
//!   steps, the version of its last chunk). A chunk cut short by the episode's end is sent with
//!   its real `k_executed` and the truncated/terminated flag; the env is then reset.
//! - The learner's death: the endpoint's waits and blocked sends notice it; after
//!   `--connect-timeout-s` without it the actor lets go of the run's services and waits up to
//!   `--reconnect-timeout-s` for a learner of the same run (a resumed one) to connect to, then
//!   carries on with fresh envs (seeded from a stream of their own); without one (or with 0,
//!   as the learner's own children run) it fails with a one-line error (exit 1, a failed run). A chunk whose
//!   send the loss interrupted is dropped.
//!
//! # Deviations and decisions
//! - **Lockstep rounds.** All `n` envs reach a chunk boundary together (a chunk ends after `k`
//!   steps or at the episode's end, and the reset starts the next one), so one round = one
//!   batched forward + one chunk per env. Control and weights are read between rounds only:
//!   new weights never apply inside a chunk, and a signal never splits one.
//! - **One wake-up of the learner per round.** The round's chunks and reports are published as
//!   they are made and the learner is notified once, when the round is over
//!   ([`ChunkSink::end_round`]): at `n` = 4 that is a quarter of the events (`sendto` calls) and
//!   of the learner's wake-ups of one notification per chunk.
//! - **Staging copy.** The endpoint fixes a chunk's header (`k_executed`, flags) when the chunk is
//!   loaned, which is known only after stepping; each chunk is therefore assembled in a
//!   preallocated staging buffer and copied into the loan (about 150 floats on Pusher).
//! - **Evaluation episodes use one weights version each.** If a newer snapshot arrives during
//!   Evaluate, unfinished evaluation episodes are dropped and restarted with it, so that every
//!   evaluation report's version is the only one its episode was acted with (the learner counts
//!   reports by version).
//! - **Episode ids** are per actor: training episode `j` of env `e` is `j · n + e`; evaluation
//!   episodes are numbered the same way in their own sequence (reports carry the flag).
//! - **Evaluation envs** are built on the first Evaluate (one per training env), not at start.
//! - **Snapshot checks beyond the endpoint's**: the body's `b` must equal the header's `b`, and the
//!   action bounds in the snapshot must equal the env's; otherwise the snapshot is refused (logged
//!   as an error) and the previous one stays in use.
//! - `--decoder identity` without `--k` means `k = 1` (the only value it allows).

pub mod inference;
pub mod seeds;

use std::str::FromStr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use protocol::snapshot::{
    Activation, DecoderLayout, Hidden, NoiseUnit, PolicyLayout, SnapshotError, SnapshotLayout, parse_hidden_list,
};
use protocol::{
    ActorConfig, ActorEndpoint, ActorId, ChunkFlags, ChunkMeta, ChunkMut, Dims, EpisodeId,
    EpisodeReport, LayoutId, MessageKind, Phase, PolicyVersion, ProtocolError, RunId, Weights,
    WeightsSpec,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::envs::{self, Env, EnvError, EnvSpec};
use inference::{BatchedPolicy, explore, random_chunk};
use seeds::{Stream, derive};

/// What can go wrong in an actor.
#[derive(Debug, thiserror::Error)]
pub enum ActorError {
    #[error(transparent)]
    Env(#[from] EnvError),
    #[error(transparent)]
    Protocol(#[from] ProtocolError),
    #[error(transparent)]
    Snapshot(#[from] SnapshotError),
    /// A command-line option out of its range.
    #[error("invalid {field}: expected {expected}, found {found}")]
    InvalidOption {
        field: &'static str,
        expected: String,
        found: String,
    },
}

impl ActorError {
    /// Whether the error is the input's (an option out of range, a taken actor id, …): the
    /// binary's exit status 2 (`protocol::exit`).
    pub fn is_bad_input(&self) -> bool {
        match self {
            ActorError::Protocol(e) => e.is_bad_input(),
            ActorError::InvalidOption { .. } => true,
            ActorError::Env(_) | ActorError::Snapshot(_) => false,
        }
    }
}

/// The decoder kind of `--decoder`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DecoderKind {
    /// `D_ψ`, an MLP (ACR and the other chunk representations).
    Mlp,
    /// The same with SeLU hidden activations (DynE's action decoder).
    SeluMlp,
    /// No decoder: plain TD3 on raw actions (`k = 1`, `latent_dim = act_dim`).
    Identity,
}

impl FromStr for DecoderKind {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "mlp" => Ok(DecoderKind::Mlp),
            "selu_mlp" => Ok(DecoderKind::SeluMlp),
            "identity" => Ok(DecoderKind::Identity),
            other => Err(format!("unknown decoder '{other}': expected mlp, selu_mlp or identity")),
        }
    }
}

/// Parses hidden layers such as `256,256`, `400:selu,300:selu` or `64:ln+relu` (at least one,
/// each 1..=65536 wide; a bare width is ReLU, see [`protocol::snapshot::Hidden`]).
pub fn parse_widths(text: &str) -> Result<Vec<Hidden>, String> {
    match parse_hidden_list(text) {
        Ok(h) if !h.is_empty() && h.iter().all(|h| (1..=1 << 16).contains(&h.width)) => Ok(h),
        Ok(_) => Err(format!("expected comma-separated layer widths in 1..=65536 such as 256,256, found '{text}'")),
        Err(e) => Err(format!("{e}; expected comma-separated layers such as 256,256 or 400:selu,300:selu, found '{text}'")),
    }
}

/// The chunk length `k` the learner uses by default for a task (docs/acr.md: 4, 8 on Thrower).
pub fn default_k(env: &str) -> usize {
    if env == "thrower" { 8 } else { 4 }
}

/// The actor's options as given on the command line (see the contract).
#[derive(Debug, Clone, PartialEq)]
pub struct ActorOptions {
    pub env: String,
    pub n_envs: usize,
    pub run_id: RunId,
    pub actor_id: ActorId,
    pub seed: u64,
    /// `None`: [`default_k`] (1 with the identity decoder).
    pub k: Option<usize>,
    /// `None`: `act_dim`.
    pub latent_dim: Option<usize>,
    /// The latent policy's head and hidden layers.
    pub policy: PolicyLayout,
    /// The decoder: identity, or an MLP with its input and hidden layers.
    pub decoder: DecoderLayout,
    /// `σ_expl`, in units of `expl_noise_unit`.
    pub expl_noise: f32,
    /// What `σ_expl` is relative to: `b` (docs/acr.md) or one.
    pub expl_noise_unit: NoiseUnit,
    /// Stage 1's random chunks are shrunk towards the action box's centre by a per-chunk factor
    /// log-uniform in `[random_scale_min, 1]`; 1 (the default): the uniform random policy.
    pub random_scale_min: f32,
    /// How long to wait for the learner when connecting, and for a missing learner to return.
    pub connect_timeout: Duration,
    /// After the learner was lost for `connect_timeout`: how long to wait for a learner of the
    /// same run (a resumed one) to come back and reconnect to it. Zero: exit with an error.
    pub reconnect_timeout: Duration,
}

impl ActorOptions {
    /// The contract's defaults for everything but the required options.
    pub fn new(env: &str, n_envs: usize, run_id: RunId, actor_id: ActorId, seed: u64) -> Self {
        Self {
            env: env.to_string(),
            n_envs,
            run_id,
            actor_id,
            seed,
            k: None,
            latent_dim: None,
            policy: PolicyLayout::deterministic(&[256, 256]),
            decoder: DecoderLayout::mlp(&[256, 256], Activation::Relu),
            expl_noise: 0.1,
            expl_noise_unit: NoiseUnit::B,
            random_scale_min: 1.0,
            connect_timeout: Duration::from_secs(30),
            reconnect_timeout: Duration::ZERO,
        }
    }
}

/// Resolved options: the env spec, the chunk dims and the snapshot layout the actor expects.
#[derive(Debug, Clone, PartialEq)]
pub struct ActorPlan {
    pub options: ActorOptions,
    pub spec: EnvSpec,
    pub k: usize,
    pub latent_dim: usize,
    pub dims: Dims,
    pub layout: SnapshotLayout,
    pub weights: WeightsSpec,
}

impl ActorPlan {
    pub fn new(options: ActorOptions) -> Result<Self, ActorError> {
        let spec = envs::spec(&options.env)?;
        let invalid = |field: &'static str, expected: &str, found: String| ActorError::InvalidOption {
            field,
            expected: expected.to_string(),
            found,
        };
        if options.n_envs == 0 || options.n_envs > 1024 {
            return Err(invalid("-n", "1..=1024 environments", options.n_envs.to_string()));
        }
        if !(options.expl_noise.is_finite() && options.expl_noise >= 0.0) {
            return Err(invalid("--expl-noise", "a finite value ≥ 0", options.expl_noise.to_string()));
        }
        if !(options.random_scale_min > 0.0 && options.random_scale_min <= 1.0) {
            return Err(invalid("--random-scale-min", "a value in (0, 1]", options.random_scale_min.to_string()));
        }
        if options.connect_timeout.is_zero() {
            return Err(invalid("--connect-timeout-s", "more than 0 seconds", "0".into()));
        }
        let (k, latent_dim) = match options.decoder {
            DecoderLayout::Identity => {
                let k = options.k.unwrap_or(1);
                let latent_dim = options.latent_dim.unwrap_or(k * spec.act_dim);
                if latent_dim != k * spec.act_dim {
                    return Err(invalid(
                        "--decoder identity",
                        &format!("--latent-dim = k · {} (k times the act_dim of {})", spec.act_dim, spec.name),
                        format!("--k {k} and --latent-dim {latent_dim}"),
                    ));
                }
                (k, latent_dim)
            }
            DecoderLayout::Mlp { .. } => (
                options.k.unwrap_or_else(|| default_k(&spec.name)),
                options.latent_dim.unwrap_or(spec.act_dim),
            ),
        };
        if k == 0 || k > Dims::MAX_K as usize {
            return Err(invalid("--k", &format!("1..={}", Dims::MAX_K), k.to_string()));
        }
        if latent_dim == 0 || latent_dim > Dims::MAX_LATENT_DIM as usize {
            return Err(invalid(
                "--latent-dim",
                &format!("1..={}", Dims::MAX_LATENT_DIM),
                latent_dim.to_string(),
            ));
        }
        let dims = Dims::new(spec.obs_dim as u32, spec.act_dim as u32, latent_dim as u32, k as u32)?;
        let layout = SnapshotLayout {
            obs_dim: spec.obs_dim,
            act_dim: spec.act_dim,
            k,
            latent_dim,
            policy: options.policy.clone(),
            decoder: options.decoder.clone(),
        };
        layout.validate()?;
        let weights = WeightsSpec {
            layout_id: LayoutId(layout.layout_id()),
            len: layout.len(),
        };
        Ok(Self {
            options,
            spec,
            k,
            latent_dim,
            dims,
            layout,
            weights,
        })
    }
}

/// Where the core sends what it produces: the endpoint in the process, a recorder in tests.
pub trait ChunkSink {
    /// Sends one whole chunk: `payload` is laid out by the dims ([`protocol::chunk`]).
    fn send_chunk(&mut self, meta: &ChunkMeta, payload: &[f32]) -> Result<(), ProtocolError>;
    fn send_report(&mut self, report: &EpisodeReport) -> Result<(), ProtocolError>;
    /// The end of a round: everything of the round has been sent. The endpoint wakes the
    /// learner here, once per round.
    fn end_round(&mut self) -> Result<(), ProtocolError> {
        Ok(())
    }
}

/// Publishes without waking the learner per message, and wakes it once at the end of the round
/// (`protocol::actor`, "Waking the learner once per batch").
impl ChunkSink for ActorEndpoint {
    fn send_chunk(&mut self, meta: &ChunkMeta, payload: &[f32]) -> Result<(), ProtocolError> {
        let mut loan = self.loan_chunk(*meta)?;
        loan.writer().payload_mut().copy_from_slice(payload);
        loan.send_batched()
    }

    fn send_report(&mut self, report: &EpisodeReport) -> Result<(), ProtocolError> {
        self.send_report_batched(report)
    }

    fn end_round(&mut self) -> Result<(), ProtocolError> {
        self.wake_learner()
    }
}

/// How the training envs act in one round.
#[derive(Debug, Clone, Copy)]
pub enum TrainMode<'a> {
    /// Uniform random chunks (stage 1).
    Random,
    /// The latent policy of `snapshot` (laid out by the plan's layout) with exploration noise.
    /// `version` must name one set of values (the core caches a repacked copy per version).
    Policy {
        snapshot: &'a [f32],
        version: PolicyVersion,
    },
}

/// Counters of the core.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CoreStats {
    /// Training env steps (chunks sent).
    pub train_steps: u64,
    /// Evaluation env steps (nothing sent).
    pub eval_steps: u64,
    pub chunks: u64,
    pub train_episodes: u64,
    pub eval_episodes: u64,
}

/// The running episode of one env.
#[derive(Debug, Clone, Copy)]
struct Episode {
    id: EpisodeId,
    chunk_idx: u32,
    ret: f64,
    length: u64,
    version: PolicyVersion,
}

impl Episode {
    fn new(id: EpisodeId, version: PolicyVersion) -> Self {
        Self {
            id,
            chunk_idx: 0,
            ret: 0.0,
            length: 0,
            version,
        }
    }
}

struct TrainEnv {
    env: Box<dyn Env>,
    /// Exploration noise and random chunks ([`Stream::TrainNoise`]).
    rng: ChaCha8Rng,
    episode: Episode,
    episodes_started: u64,
}

struct EvalEnv {
    env: Box<dyn Env>,
    seed: u64,
    seeded: bool,
    episode: Option<Episode>,
    episodes_started: u64,
}

/// The stepping core of an actor: its envs, their episodes and the chunk assembly. No IPC and
/// no clock: given the same plan and the same sequence of calls it produces the same chunks.
pub struct ActorCore {
    spec: EnvSpec,
    dims: Dims,
    actor_id: ActorId,
    n_envs: usize,
    run_seed: u64,
    expl_noise: f32,
    expl_noise_unit: NoiseUnit,
    random_scale_min: f32,
    train: Vec<TrainEnv>,
    eval: Vec<EvalEnv>,
    policy: BatchedPolicy,
    /// One chunk being assembled. // [chunk_payload_len]
    staging: Vec<f32>,
    /// The random phase's chunks. // [n, k, act_dim]
    random_actions: Vec<f32>,
    /// `z` of a random chunk. // [latent_dim]
    zero_z: Vec<f32>,
    stats: CoreStats,
}

/// What stepping one chunk gave.
struct ChunkOutcome {
    k_executed: usize,
    terminated: bool,
    truncated: bool,
}

/// Executes `actions` (`[k, act_dim]`) open-loop on `env` from its current state, writing
/// `s_t … s_{t+k_executed}`, `z`, `c` and the rewards into `staging` (zeroed first, so the padding
/// of a short chunk is zero). Stops early when the episode ends.
fn step_chunk(
    env: &mut dyn Env,
    dims: Dims,
    z: &[f32],
    actions: &[f32],
    staging: &mut [f32],
) -> Result<ChunkOutcome, ActorError> {
    staging.fill(0.0);
    let mut chunk = ChunkMut::new(dims, staging)?;
    let (k, act_dim) = (dims.k as usize, dims.act_dim as usize);
    chunk.state_mut(0).copy_from_slice(env.obs());
    chunk.latent_mut().copy_from_slice(z);
    chunk.actions_mut().copy_from_slice(actions);
    let mut outcome = ChunkOutcome {
        k_executed: 0,
        terminated: false,
        truncated: false,
    };
    for (i, action) in actions.chunks_exact(act_dim).take(k).enumerate() {
        let step = env.step(action)?;
        let (reward, terminated, truncated) = (step.reward, step.terminated, step.truncated);
        chunk.state_mut(i + 1).copy_from_slice(step.obs);
        chunk.rewards_mut()[i] = reward;
        outcome.k_executed = i + 1;
        if terminated || truncated {
            outcome.terminated = terminated;
            outcome.truncated = truncated && !terminated;
            break;
        }
    }
    Ok(outcome)
}

impl ActorCore {
    /// Builds and resets the `n` training envs, seeded from `(S, a, e)`.
    pub fn new(plan: &ActorPlan) -> Result<Self, ActorError> {
        let n = plan.options.n_envs;
        let (seed, actor) = (plan.options.seed, plan.options.actor_id.0);
        let mut train = Vec::with_capacity(n);
        for (e, mut env) in envs::make_many(&plan.spec.name, n)?.into_iter().enumerate() {
            env.reset(Some(derive(seed, actor, e as u32, Stream::TrainEnv)));
            train.push(TrainEnv {
                env,
                rng: ChaCha8Rng::seed_from_u64(derive(seed, actor, e as u32, Stream::TrainNoise)),
                episode: Episode::new(EpisodeId(e as u64), PolicyVersion::RANDOM),
                episodes_started: 1,
            });
        }
        Ok(Self {
            spec: plan.spec.clone(),
            dims: plan.dims,
            actor_id: plan.options.actor_id,
            n_envs: n,
            run_seed: seed,
            expl_noise: plan.options.expl_noise,
            expl_noise_unit: plan.options.expl_noise_unit,
            random_scale_min: plan.options.random_scale_min,
            train,
            eval: Vec::new(),
            policy: BatchedPolicy::new(&plan.layout, n)?,
            staging: vec![0.0; plan.dims.chunk_payload_len()],
            random_actions: vec![0.0; n * plan.k * plan.spec.act_dim],
            zero_z: vec![0.0; plan.latent_dim],
            stats: CoreStats::default(),
        })
    }

    pub fn stats(&self) -> CoreStats {
        self.stats
    }

    pub fn n_envs(&self) -> usize {
        self.n_envs
    }

    /// One chunk per training env: choose the chunks (batched), execute them, send them, report
    /// and reset the envs whose episodes ended.
    pub fn train_round(&mut self, mode: TrainMode<'_>, sink: &mut impl ChunkSink) -> Result<(), ActorError> {
        let n = self.n_envs;
        let row_len = self.dims.k as usize * self.dims.act_dim as usize;
        let (flags, version) = match mode {
            TrainMode::Random => {
                for (t, row) in self.train.iter_mut().zip(self.random_actions.chunks_exact_mut(row_len)) {
                    random_chunk(row, &self.spec.act_low, &self.spec.act_high, self.random_scale_min, &mut t.rng);
                }
                (ChunkFlags::RANDOM_PHASE, PolicyVersion::RANDOM)
            }
            TrainMode::Policy { snapshot, version } => {
                for (e, t) in self.train.iter().enumerate() {
                    self.policy.obs_row_mut(e).copy_from_slice(t.env.obs());
                }
                self.policy.policy(snapshot, version.0, n)?;
                let b = self.policy.b(snapshot);
                let std = self.expl_noise * self.expl_noise_unit.scale(b);
                let stochastic = self.policy.stochastic();
                for (e, t) in self.train.iter_mut().enumerate() {
                    // A stochastic head explores by its own draw; a deterministic one with noise.
                    if stochastic {
                        self.policy.sample_row(snapshot, e, &mut t.rng);
                    } else {
                        explore(self.policy.z_row_mut(e), b, std, &mut t.rng);
                    }
                }
                self.policy.decode(snapshot, version.0, n)?;
                (ChunkFlags::NONE, version)
            }
        };
        for e in 0..n {
            let (z, actions) = match mode {
                TrainMode::Random => (&self.zero_z[..], &self.random_actions[e * row_len..(e + 1) * row_len]),
                TrainMode::Policy { .. } => (self.policy.z_row(e), self.policy.chunk_row(e)),
            };
            let t = &mut self.train[e];
            let outcome = step_chunk(t.env.as_mut(), self.dims, z, actions, &mut self.staging)?;
            let mut chunk_flags = flags;
            if outcome.terminated {
                chunk_flags |= ChunkFlags::TERMINATED;
            }
            if outcome.truncated {
                chunk_flags |= ChunkFlags::TRUNCATED;
            }
            let meta = ChunkMeta {
                env_idx: e as u32,
                episode_id: t.episode.id,
                chunk_idx: t.episode.chunk_idx,
                policy_version: version,
                k_executed: outcome.k_executed as u32,
                flags: chunk_flags,
            };
            sink.send_chunk(&meta, &self.staging)?;
            let rewards = &self.staging[self.dims.rewards_range()];
            for &r in &rewards[..outcome.k_executed] {
                t.episode.ret += r as f64;
            }
            t.episode.length += outcome.k_executed as u64;
            t.episode.chunk_idx += 1;
            t.episode.version = version;
            self.stats.chunks += 1;
            self.stats.train_steps += outcome.k_executed as u64;
            if chunk_flags.episode_ended() {
                sink.send_report(&EpisodeReport {
                    actor_id: self.actor_id,
                    env_idx: e as u32,
                    episode_id: t.episode.id,
                    policy_version: t.episode.version,
                    episode_return: t.episode.ret,
                    length: t.episode.length,
                    evaluation: false,
                })?;
                self.stats.train_episodes += 1;
                t.env.reset(None);
                let id = EpisodeId(t.episodes_started * n as u64 + e as u64);
                t.episodes_started += 1;
                t.episode = Episode::new(id, version);
            }
        }
        sink.end_round()?;
        Ok(())
    }

    /// Builds the evaluation envs on first use, seeded from `(S, a, e, eval)`.
    fn ensure_eval_envs(&mut self) -> Result<(), ActorError> {
        if self.eval.is_empty() {
            for (e, env) in envs::make_many(&self.spec.name, self.n_envs)?.into_iter().enumerate() {
                self.eval.push(EvalEnv {
                    env,
                    seed: derive(self.run_seed, self.actor_id.0, e as u32, Stream::EvalEnv),
                    seeded: false,
                    episode: None,
                    episodes_started: 0,
                });
            }
        }
        Ok(())
    }

    /// Drops unfinished evaluation episodes (leaving Evaluate); the next Evaluate starts new
    /// ones, continuing each evaluation env's own RNG.
    pub fn drop_eval_episodes(&mut self) {
        for ev in &mut self.eval {
            ev.episode = None;
        }
    }

    /// One noise-free chunk per evaluation env with `snapshot` (version `version`); sends no
    /// chunk, only a report (flagged evaluation) for each episode that ends.
    pub fn eval_round(
        &mut self,
        snapshot: &[f32],
        version: PolicyVersion,
        sink: &mut impl ChunkSink,
    ) -> Result<(), ActorError> {
        self.ensure_eval_envs()?;
        let n = self.n_envs as u64;
        for (e, ev) in self.eval.iter_mut().enumerate() {
            // A newer snapshot restarts the episode (module docs).
            if ev.episode.is_some_and(|ep| ep.version != version) {
                ev.episode = None;
            }
            if ev.episode.is_none() {
                let seed = if ev.seeded { None } else { Some(ev.seed) };
                ev.seeded = true;
                ev.env.reset(seed);
                ev.episode = Some(Episode::new(EpisodeId(ev.episodes_started * n + e as u64), version));
                ev.episodes_started += 1;
            }
            self.policy.obs_row_mut(e).copy_from_slice(ev.env.obs());
        }
        self.policy.policy(snapshot, version.0, self.n_envs)?;
        self.policy.decode(snapshot, version.0, self.n_envs)?;
        let act_dim = self.dims.act_dim as usize;
        for (e, ev) in self.eval.iter_mut().enumerate() {
            let Some(episode) = ev.episode.as_mut() else { continue };
            let mut ended = false;
            for action in self.policy.chunk_row(e).chunks_exact(act_dim) {
                let step = ev.env.step(action)?;
                episode.ret += step.reward as f64;
                episode.length += 1;
                self.stats.eval_steps += 1;
                if step.terminated || step.truncated {
                    ended = true;
                    break;
                }
            }
            episode.chunk_idx += 1;
            if ended {
                sink.send_report(&EpisodeReport {
                    actor_id: self.actor_id,
                    env_idx: e as u32,
                    episode_id: episode.id,
                    policy_version: episode.version,
                    episode_return: episode.ret,
                    length: episode.length,
                    evaluation: true,
                })?;
                self.stats.eval_episodes += 1;
                ev.episode = None;
            }
        }
        sink.end_round()?;
        Ok(())
    }
}

/// Why [`run_actor`] returned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stopped {
    /// The learner's control said shutdown.
    Learner,
    /// SIGINT or SIGTERM.
    Signal,
}

/// The longest a wait blocks before the loop looks at the signal flag again.
const WAIT_SLICE: Duration = Duration::from_millis(100);
/// How often the learner's node is checked while stepping (waits check it on their own).
const LIVENESS_EVERY: Duration = Duration::from_millis(500);

/// Checks what the endpoint cannot: the body's `b` against the header's, and the snapshot's
/// action bounds against the env's.
fn check_snapshot(plan: &ActorPlan, weights: &Weights) -> Result<(), String> {
    let s = plan.layout.sections();
    let values = weights.values();
    let (header_b, body_b) = (weights.header().b, values[s.b]);
    if header_b != body_b {
        return Err(format!("expected b in the snapshot body equal to the header's {header_b}, found {body_b}"));
    }
    let (low, high) = (&values[s.act_low], &values[s.act_high]);
    if low != &plan.spec.act_low[..] || high != &plan.spec.act_high[..] {
        return Err(format!(
            "expected the action bounds of {} (low {:?}, high {:?}), found low {low:?}, high {high:?}",
            plan.spec.name, plan.spec.act_low, plan.spec.act_high
        ));
    }
    Ok(())
}

/// The process loop: connects, then acts as the learner's control says until shutdown, a
/// signal (`stop`), or an error (the learner gone for good, an env or IPC failure). A learner
/// lost for `connect_timeout` is waited for again, up to `reconnect_timeout`.
pub fn run_actor(plan: &ActorPlan, stop: &AtomicBool) -> Result<Stopped, ActorError> {
    let opts = &plan.options;
    // Build the envs before connecting: compiling models is the slow part of starting.
    let mut core = ActorCore::new(plan)?;
    let mut connect_timeout = opts.connect_timeout;
    let mut reconnects = 0u64;
    loop {
        match serve(plan, &mut core, stop, connect_timeout) {
            Err(ActorError::Protocol(e @ ProtocolError::LearnerGone { .. })) if !opts.reconnect_timeout.is_zero() => {
                tracing::warn!(
                    "{e}; waiting up to {:.0}s (--reconnect-timeout-s) for a learner of run {} to come back (e.g. `learner --resume`)",
                    opts.reconnect_timeout.as_secs_f64(),
                    opts.run_id
                );
                // The loss may have cut a round short (an episode's end not yet reset): start
                // over with fresh envs, on seed streams of their own.
                reconnects += 1;
                let mut fresh = plan.clone();
                fresh.options.seed = seeds::incarnation_seed(opts.seed, (1 << 63) | reconnects);
                core = ActorCore::new(&fresh)?;
                connect_timeout = opts.reconnect_timeout;
            }
            other => return other,
        }
    }
}

/// One connection to the learner: connect within `connect_timeout`, then the loop.
fn serve(plan: &ActorPlan, core: &mut ActorCore, stop: &AtomicBool, connect_timeout: Duration) -> Result<Stopped, ActorError> {
    let opts = &plan.options;
    let mut config = ActorConfig::new(opts.run_id.clone(), opts.actor_id, plan.dims, plan.weights);
    config.connect_timeout = connect_timeout;
    config.learner_grace = opts.connect_timeout;
    tracing::info!(
        run_id = %opts.run_id, actor_id = %opts.actor_id,
        timeout_s = connect_timeout.as_secs_f64(), "waiting for the learner's services"
    );
    let mut endpoint = ActorEndpoint::connect(config)?;
    tracing::info!(
        run_id = %opts.run_id, actor_id = %opts.actor_id, env = %plan.spec.name, n_envs = opts.n_envs,
        dims = %plan.dims, layout_id = format_args!("{:#018x}", plan.weights.layout_id.0),
        weights_len = plan.weights.len, "actor connected; waiting for control"
    );
    let start = Instant::now();
    let mut control: Option<protocol::Control> = None;
    let mut weights: Option<Weights> = None;
    let mut weight_rejections = 0;
    let mut waiting_for_weights_logged = false;
    let mut last_liveness = Instant::now();
    let stopped = loop {
        if stop.load(Ordering::Relaxed) {
            tracing::info!("signal received; stopping at a chunk boundary");
            break Stopped::Signal;
        }
        if let Some(c) = endpoint.try_recv_control()? {
            // A new stage of the run (or the shutdown) is what a person reads a log for; the
            // pauses and resumptions of the learner's replay-ratio hold come many times a
            // minute, and every evaluation goes to `Evaluate` and back (the learner logs its
            // result).
            let evaluation = |p: Phase| p == Phase::Evaluate;
            let news = control.is_none_or(|old| {
                old.shutdown != c.shutdown || (old.phase != c.phase && !evaluation(old.phase) && !evaluation(c.phase))
            });
            if news {
                tracing::info!(seq = c.seq, phase = ?c.phase, paused = c.paused, shutdown = c.shutdown, "control");
            } else if control.is_some_and(|old| old.paused != c.paused || old.phase != c.phase) {
                tracing::debug!(seq = c.seq, phase = ?c.phase, paused = c.paused, "control");
            }
            control = Some(c);
        }
        if let Some(w) = endpoint.try_recv_weights()? {
            match check_snapshot(plan, &w) {
                Ok(()) => {
                    tracing::debug!(version = %w.version(), "weights snapshot picked up");
                    waiting_for_weights_logged = false;
                    weights = Some(w);
                }
                Err(detail) => tracing::error!(
                    "refused weights snapshot version {}: {detail}; keeping version {}",
                    w.version(),
                    weights.as_ref().map_or(0, |w| w.version().0)
                ),
            }
        }
        let rejected = endpoint.rejections().of_kind(MessageKind::Weights);
        if rejected > weight_rejections {
            weight_rejections = rejected;
            tracing::error!(
                "refused a weights snapshot (reason in the warning above); keeping version {}",
                weights.as_ref().map_or(0, |w| w.version().0)
            );
        }
        let Some(c) = control else {
            endpoint.wait(WAIT_SLICE)?;
            continue;
        };
        if c.shutdown {
            tracing::info!("shutdown requested by the learner");
            break Stopped::Learner;
        }
        if c.phase != Phase::Evaluate {
            core.drop_eval_episodes();
        }
        if c.paused {
            endpoint.wait(WAIT_SLICE)?;
            continue;
        }
        match (c.phase, &weights) {
            (Phase::Random, _) => core.train_round(TrainMode::Random, &mut endpoint)?,
            (Phase::Policy | Phase::Evaluate, None) => {
                if !waiting_for_weights_logged {
                    tracing::info!(phase = ?c.phase, "waiting for a weights snapshot");
                    waiting_for_weights_logged = true;
                }
                endpoint.wait(WAIT_SLICE)?;
                continue;
            }
            (Phase::Policy, Some(w)) => {
                let mode = TrainMode::Policy {
                    snapshot: w.values(),
                    version: w.version().into(),
                };
                core.train_round(mode, &mut endpoint)?
            }
            (Phase::Evaluate, Some(w)) => core.eval_round(w.values(), w.version().into(), &mut endpoint)?,
        }
        if last_liveness.elapsed() >= LIVENESS_EVERY {
            last_liveness = Instant::now();
            endpoint.check_learner()?;
        }
    };
    let stats = core.stats();
    let secs = start.elapsed().as_secs_f64();
    tracing::info!(
        chunks = stats.chunks, train_steps = stats.train_steps, eval_steps = stats.eval_steps,
        train_episodes = stats.train_episodes, eval_episodes = stats.eval_episodes,
        seconds = format_args!("{secs:.2}"),
        train_steps_per_s = format_args!("{:.0}", stats.train_steps as f64 / secs.max(1e-9)),
        "actor stopped"
    );
    Ok(stopped)
}
