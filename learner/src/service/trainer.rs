//! The training thread: ACR-TD3's two stages (Algorithm 1 of the paper) driven by the chunks
//! the actors stream in.
//!
//! It owns the replay buffers, the representation and the algorithm (TD3), and never waits on IO:
//! chunks arrive through a channel from the ingest thread, weights and control go out through
//! another, metric lines through a third. The only blocking it does is waiting for data when
//! the replay ratio says there is nothing to train on.
//!
//! 1. **Stage 1.** Actors in the random phase fill `D_r` (`schedule.random_chunks` chunks);
//!    they are paused; the representation is pre-trained (`T_E`, `T_D`) and its range
//!    computed; weights version 1 is published and the actors switch to the policy phase.
//! 2. **Stage 2.** Chunks go into `D`. TD3 updates run at `schedule.replay_ratio` updates per
//!    stage-2 environment step: when the learner is ahead it waits for data; when the actors are
//!    more than `schedule.max_lead_steps` ahead the ingest thread pauses them. Every `acr.update_interval`
//!    stage-2 environment steps the representation gets its periodic update on a `β`-mixed
//!    batch and its range is recomputed; every `schedule.publish_interval` updates (and after
//!    each representation update) a new snapshot is published; every
//!    `schedule.eval_interval` environment steps the actors run an evaluation, once the
//!    updates the replay ratio owes for the steps up to it are done.
//! 3. **The budget.** Chunks are counted and stored while the run's environment steps are
//!    below `run.total_env_steps` (`T`); the chunk that reaches `T` is kept whole (a chunk
//!    cannot be split without ending its episode), and every chunk after it is dropped: not
//!    stored, not trained on, not counted. So a run that ends at its budget has
//!    `T ≤ env_steps ≤ T + k − 1` (`k` the chunk length), however many actors and envs send.
//!    The actors are then stopped, the owed updates done, and a final evaluation run.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, Sender};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use protocol::snapshot::SnapshotLayout;
use protocol::tasks::EnvSpec;

use super::memory::{self, ReplayMemory};
use protocol::{ChunkFlags, LayoutId, RepresentationVersion, WeightsMeta, WeightsVersion};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::checkpoint::{Checkpoint, CheckpointMeta, CheckpointSender};
use super::guard::{DivergenceGuard, Part};
use super::ingest::{Command, Event, IngestCounters, OwnedChunk};
use super::metrics::{Losses, MetricsLine};
pub use super::stage::Stage;
use crate::batch::{ChunkBatch, TransitionBatch};
use crate::config::{LearnerConfig, RandomInPolicyBuffer};
use crate::replay::{ChunkRecord, ChunkReplay, ReplayDims, sample_mixed_chunks};
use crate::repr::{self, EnvDims, ReprError, ReprMetrics, Representation};
use crate::algo::{self, Algorithm, PolicyDims, UpdateReport};
use crate::scalars::{Mean, Means};

/// How the run ended, for the closing summary line.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Summary {
    pub env: String,
    pub representation: &'static str,
    pub algorithm: &'static str,
    pub env_steps: u64,
    pub updates: u64,
    pub policy_version: u64,
    pub replay_ratio: f64,
    /// Mean return of each evaluation, in order.
    pub eval_returns: Vec<f64>,
    /// `true` when the run was stopped (signal) before `run.total_env_steps`.
    pub stopped_early: bool,
    /// Chunks that arrived once `env_steps` had reached `run.total_env_steps`, dropped unstored
    /// (by this learner process).
    pub chunks_past_budget: u64,
    pub wall_s: f64,
}

/// The parts of the run the training thread owns.
pub struct Trainer {
    cfg: LearnerConfig,
    env: EnvSpec,
    repr: Box<dyn Representation + Send>,
    algo: Box<dyn Algorithm + Send>,
    d_r: ChunkReplay,
    d: ChunkReplay,
    layout: SnapshotLayout,
    layout_id: LayoutId,
    rng: ChaCha8Rng,
    k: usize,
    latent_dim: usize,
}

/// Seeds for the learner's own random streams, derived from the run seed.
fn derive_seed(run_seed: u64, stream: u64) -> u64 {
    // SplitMix64 of the pair: different streams are far apart even for adjacent run seeds.
    let mut x = run_seed ^ stream.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

/// The flat weights snapshot of `layout` (see [`protocol::snapshot`]): the representation's
/// decoder, range and bounds, and the algorithm's policy. What the trainer publishes and what
/// `learner export` writes.
pub fn snapshot_values(repr: &dyn Representation, algo: &dyn Algorithm, layout: &SnapshotLayout) -> anyhow::Result<Vec<f32>> {
    let mut values = vec![0.0f32; layout.len()];
    repr.export_into(layout, &mut values).context("cannot export the representation")?;
    algo.export_policy(&mut values[layout.sections().policy])
        .map_err(|e| anyhow::anyhow!("cannot export the {} policy: {e}", algo.name()))?;
    Ok(values)
}

/// Builds the algorithm `cfg.run.algorithm` names for a representation of `latent_dim` and
/// `k` over `env`, with the range `b` and the run seed's algorithm stream.
pub(crate) fn build_algorithm(cfg: &LearnerConfig, env: &EnvSpec, latent_dim: usize, k: usize, b: f32) -> anyhow::Result<Box<dyn Algorithm + Send>> {
    let kind = cfg.run.algorithm;
    algo::build(cfg.algorithm_section(), cfg.policy.hidden, PolicyDims { obs_dim: env.obs_dim, latent_dim, k }, b, derive_seed(cfg.run.seed, 2))
        .map_err(|e| anyhow::anyhow!("cannot build {}: {e}", kind.label()))
}

/// The representation's view of a task: its sizes and action box.
pub(crate) fn env_dims(env: &EnvSpec) -> EnvDims {
    EnvDims {
        obs_dim: env.obs_dim,
        act_dim: env.act_dim,
        act_low: env.act_low.clone(),
        act_high: env.act_high.clone(),
    }
}

/// The sizes of a run's replay records (what [`Trainer::new`] allocates with), without
/// allocating the buffers: `--check` reports their memory from these.
pub fn replay_dims(cfg: &LearnerConfig, env: &EnvSpec) -> anyhow::Result<ReplayDims> {
    let env_dims = env_dims(env);
    let kind = cfg.run.representation;
    let repr = repr::build(kind, &cfg.repr_sections(), env_dims, 0)
        .with_context(|| format!("cannot build the {} representation", kind.label()))?;
    Ok(ReplayDims { k: repr.k(), obs_dim: env.obs_dim, act_dim: env.act_dim, latent_dim: repr.latent_dim() })
}

impl Trainer {
    /// Builds the representation, the algorithm and both buffers for `env`.
    pub fn new(cfg: LearnerConfig, env: EnvSpec) -> anyhow::Result<Self> {
        let env_dims = env_dims(&env);
        let seed = cfg.run.seed;
        let kind = cfg.run.representation;
        let repr = repr::build(kind, &cfg.repr_sections(), env_dims, derive_seed(seed, 1))
            .with_context(|| format!("cannot build the {} representation", kind.label()))?;
        let k = repr.k();
        let latent_dim = repr.latent_dim();
        let algo = build_algorithm(&cfg, &env, latent_dim, k, repr.range().b)?;
        let replay_dims = ReplayDims { k, obs_dim: env.obs_dim, act_dim: env.act_dim, latent_dim };
        let memory = ReplayMemory::of(&cfg, replay_dims);
        let available = memory::available_bytes();
        memory.check_fits(&cfg, available)?;
        tracing::info!("{}", memory.describe(available));
        let d_r = ChunkReplay::new(replay_dims, cfg.schedule.random_chunks as usize)
            .context("cannot allocate the random buffer D_r")?;
        let d = ChunkReplay::new(replay_dims, cfg.replay.buffer_chunks(k))
            .context("cannot allocate the policy buffer D")?;
        let layout = repr.snapshot_layout(&algo.policy_layout());
        let layout_id = LayoutId(layout.layout_id());
        Ok(Self {
            rng: ChaCha8Rng::seed_from_u64(derive_seed(seed, 3)),
            cfg,
            env,
            repr,
            algo,
            d_r,
            d,
            layout,
            layout_id,
            k,
            latent_dim,
        })
    }

    /// Chunk length `k` of the representation (1 for plain TD3).
    pub fn k(&self) -> usize {
        self.k
    }

    pub fn latent_dim(&self) -> usize {
        self.latent_dim
    }

    /// The weights snapshot layout the actors must expect.
    pub fn layout(&self) -> &SnapshotLayout {
        &self.layout
    }

    /// Runs both stages to the end of the run (or until `stop` is raised). With `resume`, the
    /// run continues from that checkpoint (see [`Trainer::restore`]).
    pub fn run(self, io: TrainerIo, resume: Option<Resumed>) -> anyhow::Result<Summary> {
        let poison = Poison::from_env()?;
        if let Some(p) = poison {
            tracing::warn!("{}: fault injection, a NaN goes into the {} after update {}", Poison::VAR, if p.actor { "policy" } else { "critics" }, p.at_update);
        }
        let mut l = Loop::new(self, io, poison);
        if let Some(resumed) = resume {
            l.resume_from(resumed);
        }
        l.run()
    }

    /// Takes the state of `checkpoint` (written by a run of the same config: the caller checks
    /// [`LearnerConfig::resume_mismatch`]): the buffers, the representation, the algorithm and
    /// the RNG.
    /// Checks everything before changing anything; an error leaves the trainer as it was.
    /// Returns the counters for [`Trainer::run`].
    pub fn restore(&mut self, checkpoint: Checkpoint) -> anyhow::Result<Resumed> {
        let m = &checkpoint.meta;
        let ours = (self.env.name.as_str(), self.repr.name(), self.env.obs_dim, self.env.act_dim, self.k, self.latent_dim);
        let theirs = (m.env.as_str(), m.representation.as_str(), m.obs_dim, m.act_dim, m.k, m.latent_dim);
        if ours != theirs {
            bail!(
                "the checkpoint is of another run: (task, representation, obs_dim, act_dim, k, latent_dim) is {theirs:?} in the checkpoint, {ours:?} in the config"
            );
        }
        for (name, ours, theirs) in [("D_r", &self.d_r, &checkpoint.d_r), ("D", &self.d, &checkpoint.d)] {
            if (ours.dims(), ours.capacity()) != (theirs.dims(), theirs.capacity()) {
                bail!(
                    "the checkpoint's {name} has dims {:?} and capacity {}, the config's {:?} and {}",
                    theirs.dims(),
                    theirs.capacity(),
                    ours.dims(),
                    ours.capacity()
                );
            }
        }
        let algo = match (&checkpoint.algorithm, m.stage1_done) {
            (Some(bytes), true) => {
                // Into a fresh one, so that a refused state leaves ours as it was.
                let mut algo = build_algorithm(&self.cfg, &self.env, self.latent_dim, self.k, self.repr.range().b)?;
                algo.load_state(bytes)
                    .map_err(|e| anyhow::anyhow!("the checkpoint's {} state: {e}", self.cfg.run.algorithm.label()))?;
                Some(algo)
            }
            (None, false) => None,
            _ => bail!(
                "the checkpoint is inconsistent: stage 1 done = {}, algorithm state present = {}",
                m.stage1_done,
                checkpoint.algorithm.is_some()
            ),
        };
        if m.stage1_done {
            let bytes = checkpoint.repr.as_deref().context("the checkpoint has no representation state after stage 1")?;
            // The last check: it changes the representation only when it succeeds.
            self.repr.load_state(bytes).context("the checkpoint's representation state")?;
        }
        if let Some(algo) = algo {
            self.algo = algo;
        }
        self.d_r = checkpoint.d_r;
        self.d = checkpoint.d;
        self.rng = ChaCha8Rng::from_seed(m.rng_seed);
        self.rng.set_stream(m.rng_stream);
        self.rng.set_word_pos(m.rng_word_pos[0] as u128 | (m.rng_word_pos[1] as u128) << 64);
        Ok(Resumed { meta: checkpoint.meta })
    }
}

/// The counters of the checkpoint a run resumes from.
pub struct Resumed {
    pub meta: CheckpointMeta,
}

/// The channels and flags the training thread works through.
pub struct TrainerIo {
    pub events: Receiver<Event>,
    pub commands: Sender<Command>,
    pub metrics: Sender<MetricsLine>,
    pub counters: Arc<IngestCounters>,
    /// Raised by the supervisor on a signal or when no actor is left.
    pub stop: Arc<AtomicBool>,
    /// The checkpoint writer; `None` writes no checkpoints.
    pub checkpoints: Option<CheckpointSender>,
    /// Actor restarts over the run, counted by the supervisor.
    pub actor_restarts: Arc<std::sync::atomic::AtomicU64>,
    /// Learner processes of this run so far, this one included (1 for a fresh run).
    pub launches: u64,
}

/// Sums over the interval since the last metrics line.
#[derive(Default)]
struct Interval {
    /// The algorithm's named scalars, averaged over the updates that reported each.
    losses: Means,
    lag_sum: f64,
    lag_n: u64,
    lag_max: u64,
    return_sum: f64,
    episodes: u64,
    relabel_chunks: u64,
    relabel_s: f64,
    /// Where the training thread's time went (issue 33's cost of a cell): periodic
    /// representation updates (their range pass included), policy updates (sampling and any
    /// relabelling included), and waiting for chunks, while an evaluation runs or not.
    repr_update_s: f64,
    policy_update_s: f64,
    eval_wait_s: f64,
    idle_s: f64,
}

/// An evaluation in progress: the version it evaluates and the returns reported so far.
struct EvalRound {
    version: u64,
    returns: Vec<f64>,
}

/// The state of the training loop.
struct Loop {
    t: Trainer,
    io: TrainerIo,
    start: Instant,
    /// Where the run is: what decides whether stage 1 is over ([`Stage::stage1_done`]) and,
    /// with `finishing`, what the actors are told ([`Stage::control`]).
    stage: Stage,
    env_steps: u64,
    stage2_env_steps: u64,
    /// Environment steps that stage 2 has in the run: `T_max` minus what stage 1 used.
    stage2_budget: u64,
    updates: u64,
    weights_version: u64,
    actor_policy_version: u64,
    representation_version: u64,
    /// `(weights version, updates when it was published)`, oldest first, for the policy lag.
    published: VecDeque<(u64, u64)>,
    next_eval_at: u64,
    next_repr_update_at: u64,
    eval: Option<EvalRound>,
    /// The budget is spent: the actors are stopped and the run is finishing.
    finishing: bool,
    eval_returns: Vec<f64>,
    interval: Interval,
    last_line: (Instant, u64, u64),
    last_repr: ReprMetrics,
    transitions: TransitionBatch,
    /// What the newest update did (kept: its buffers are reused).
    report: UpdateReport,
    /// Scratch for the `z` of a random chunk ([`Representation::random_chunk_latent`]).
    /// `[latent_dim]`
    random_z: Vec<f32>,
    /// Chunks that came in flagged as evaluation (the contract says actors send none).
    stray_eval_chunks: u64,
    /// Chunks (and their environment steps) that arrived past the budget and were dropped.
    past_budget: (u64, u64),
    /// Environment steps when stage 1's collection ended.
    stage1_env_steps: u64,
    /// Sequence number of the newest checkpoint taken.
    checkpoint_seq: u64,
    /// Training seconds of earlier learner processes of this run.
    wall_offset: f64,
    /// The run was resumed with an evaluation in progress: start it again.
    eval_pending: bool,
    /// The run reached its end (budget spent, final evaluation done).
    complete: bool,
    /// Non-finite losses, gradients and parameters refused, and the streaks that stop the run.
    guard: DivergenceGuard,
    /// `ACR_FAULT_POISON`: the fault the divergence guard's test injects.
    poison: Option<Poison>,
}

/// `ACR_FAULT_POISON=critic@N` (or `actor@N`): after TD3 update `N`, one parameter of the
/// critics (or of the policy) is overwritten with NaN. Fault injection for the divergence
/// guard's end-to-end test; nothing else sets it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Poison {
    actor: bool,
    at_update: u64,
}

impl Poison {
    const VAR: &'static str = "ACR_FAULT_POISON";

    fn from_env() -> anyhow::Result<Option<Self>> {
        match std::env::var(Self::VAR) {
            Ok(v) => Self::parse(&v).map(Some),
            Err(std::env::VarError::NotPresent) => Ok(None),
            Err(e) => bail!("{}: {e}", Self::VAR),
        }
    }

    fn parse(v: &str) -> anyhow::Result<Self> {
        let bad = || anyhow::anyhow!("{}: expected `critic@N` or `actor@N` (N ≥ 1 a TD3 update), found {v:?}", Self::VAR);
        let (part, at) = v.split_once('@').ok_or_else(bad)?;
        let actor = match part {
            "critic" => false,
            "actor" => true,
            _ => return Err(bad()),
        };
        let at_update = at.parse::<u64>().ok().filter(|&n| n >= 1).ok_or_else(bad)?;
        Ok(Self { actor, at_update })
    }
}

impl Loop {
    fn new(t: Trainer, io: TrainerIo, poison: Option<Poison>) -> Self {
        let now = Instant::now();
        let latent_dim = t.latent_dim;
        Self {
            guard: DivergenceGuard::new(t.cfg.schedule.max_refused_in_a_row),
            poison,
            next_eval_at: t.cfg.schedule.eval_interval,
            next_repr_update_at: t.cfg.acr.update_interval as u64,
            stage2_budget: t.cfg.run.total_env_steps,
            t,
            io,
            start: now,
            stage: Stage::Random,
            env_steps: 0,
            stage2_env_steps: 0,
            updates: 0,
            weights_version: 0,
            actor_policy_version: 0,
            representation_version: 0,
            published: VecDeque::new(),
            eval: None,
            finishing: false,
            eval_returns: Vec::new(),
            interval: Interval::default(),
            last_line: (now, 0, 0),
            last_repr: ReprMetrics::default(),
            transitions: TransitionBatch::default(),
            report: UpdateReport::default(),
            random_z: vec![0.0; latent_dim],
            stray_eval_chunks: 0,
            past_budget: (0, 0),
            stage1_env_steps: 0,
            checkpoint_seq: 0,
            wall_offset: 0.0,
            eval_pending: false,
            complete: false,
        }
    }

    /// Takes the counters and schedule of the checkpoint the trainer was restored from.
    fn resume_from(&mut self, resumed: Resumed) {
        let m = resumed.meta;
        self.env_steps = m.env_steps;
        self.stage1_env_steps = m.stage1_env_steps;
        self.stage2_env_steps = m.stage2_env_steps;
        self.updates = m.updates;
        self.io.counters.updates.store(m.updates, Ordering::Relaxed);
        self.weights_version = m.weights_version;
        self.actor_policy_version = m.actor_policy_version;
        self.representation_version = m.representation_version;
        self.published = m.published.into_iter().collect();
        self.next_eval_at = m.next_eval_at;
        self.next_repr_update_at = m.next_repr_update_at;
        self.eval_pending = m.eval_pending;
        self.eval_returns = m.eval_returns;
        self.stage = Stage::restored(m.stage1_done);
        self.checkpoint_seq = m.seq;
        self.wall_offset = m.wall_s;
        if self.stage1_done() {
            self.stage2_budget = self.t.cfg.run.total_env_steps.saturating_sub(self.stage1_env_steps).max(1);
        }
        self.last_line = (Instant::now(), self.env_steps, self.updates);
        // The first line of the resumed run: the state as restored.
        self.emit_line_as(Stage::Resume, None);
    }

    /// Hands a checkpoint of the whole state to the writer thread. The training thread only
    /// copies (the buffers, the networks' bytes); the writer does the file IO. A periodic
    /// checkpoint (`wait = false`) is skipped while the one before is still being written.
    fn checkpoint(&mut self, wait: bool) {
        let Some(sender) = self.io.checkpoints.clone() else { return };
        if !wait && !sender.idle() {
            sender.stats.skipped.fetch_add(1, Ordering::Relaxed);
            tracing::warn!(updates = self.updates, "the previous checkpoint is still being written; this one is skipped");
            return;
        }
        let started = Instant::now();
        if self.stage1_done() {
            if let Some(part) = self.t.algo.non_finite_part() {
                // The last good checkpoint stays the newest (and is not pruned for this one).
                sender.stats.failed.fetch_add(1, Ordering::Relaxed);
                tracing::error!(updates = self.updates, "checkpoint not written: {part} holds a non-finite parameter");
                return;
            }
        }
        let algorithm = if self.stage1_done() {
            match self.t.algo.state_to_bytes() {
                Ok(bytes) => Some(bytes),
                Err(e) => {
                    sender.stats.failed.fetch_add(1, Ordering::Relaxed);
                    tracing::error!("cannot checkpoint the {} state: {e}", self.t.algo.name());
                    return;
                }
            }
        } else {
            None
        };
        self.checkpoint_seq += 1;
        let word_pos = self.t.rng.get_word_pos();
        let meta = CheckpointMeta {
            seq: self.checkpoint_seq,
            env: self.t.env.name.clone(),
            representation: self.t.repr.name().to_string(),
            obs_dim: self.t.env.obs_dim,
            act_dim: self.t.env.act_dim,
            k: self.t.k,
            latent_dim: self.t.latent_dim,
            stage1_done: self.stage1_done(),
            env_steps: self.env_steps,
            stage1_env_steps: self.stage1_env_steps,
            stage2_env_steps: self.stage2_env_steps,
            updates: self.updates,
            weights_version: self.weights_version,
            actor_policy_version: self.actor_policy_version,
            representation_version: self.representation_version,
            next_eval_at: self.next_eval_at,
            next_repr_update_at: self.next_repr_update_at,
            eval_pending: self.eval.is_some() || self.eval_pending,
            eval_returns: self.eval_returns.clone(),
            published: self.published.iter().copied().collect(),
            rng_seed: self.t.rng.get_seed(),
            rng_stream: self.t.rng.get_stream(),
            rng_word_pos: [word_pos as u64, (word_pos >> 64) as u64],
            replay_size: self.t.d.n_transitions() as u64,
            random_replay_size: self.t.d_r.len() as u64,
            launches: self.io.launches,
            actor_restarts: self.io.actor_restarts.load(Ordering::Relaxed),
            wall_s: self.wall_s(),
            complete: self.complete,
        };
        let checkpoint = Checkpoint {
            meta,
            config: self.t.cfg.to_toml(),
            repr: self.stage1_done().then(|| self.t.repr.state_to_bytes()),
            algorithm,
            d_r: self.t.d_r.clone(),
            d: self.t.d.clone(),
        };
        sender.stats.last_build_ms.store(started.elapsed().as_millis() as u64, Ordering::Relaxed);
        sender.submit(checkpoint);
    }

    fn wall_s(&self) -> f64 {
        self.wall_offset + self.start.elapsed().as_secs_f64()
    }

    /// Stage 1 (collection, pre-training, weights version 1) is over.
    fn stage1_done(&self) -> bool {
        self.stage.stage1_done()
    }

    fn stopped(&self) -> bool {
        self.io.stop.load(Ordering::Relaxed)
    }

    fn run(mut self) -> anyhow::Result<Summary> {
        let result = self.stages();
        // Whatever happened, tell the actors to finish.
        self.control(true);
        let stopped_early = match result {
            Ok(stopped_early) => stopped_early,
            Err(e) => {
                // The counters as they were when it failed (the divergence guard's count among
                // them); no checkpoint: the newest one is the last good state.
                self.emit_line(None);
                return Err(e);
            }
        };
        // The last checkpoint: what `--resume` continues from (a finished run is marked so).
        self.complete = !stopped_early;
        self.checkpoint(true);
        self.emit_line(None);
        if self.stray_eval_chunks > 0 {
            tracing::warn!(chunks = self.stray_eval_chunks, "evaluation chunks were received and ignored");
        }
        if self.past_budget.0 > 0 {
            tracing::info!(
                chunks = self.past_budget.0, env_steps = self.past_budget.1, total_env_steps = self.t.cfg.run.total_env_steps,
                "chunks that arrived past the budget were dropped (not stored, not trained on)"
            );
        }
        Ok(Summary {
            env: self.t.env.name.clone(),
            representation: self.t.repr.name(),
            algorithm: self.t.algo.name(),
            env_steps: self.env_steps,
            updates: self.updates,
            policy_version: self.weights_version,
            replay_ratio: self.replay_ratio(),
            eval_returns: self.eval_returns.clone(),
            stopped_early,
            chunks_past_budget: self.past_budget.0,
            wall_s: self.start.elapsed().as_secs_f64(),
        })
    }

    /// Both stages; `Ok(true)` when stopped early.
    fn stages(&mut self) -> anyhow::Result<bool> {
        if self.stage1_done() {
            // Resumed in stage 2: the actors get the restored policy as a new version, and an
            // interrupted evaluation starts again.
            tracing::info!(
                env_steps = self.env_steps, updates = self.updates, replay_size = self.t.d.n_transitions(),
                "resumed in stage 2"
            );
            self.publish_weights()?;
            self.enter(Stage::Policy);
            if std::mem::take(&mut self.eval_pending) {
                self.start_evaluation()?;
            }
        } else if !self.stage1()? {
            return Ok(true);
        }

        // Stage 2.
        loop {
            self.drain_events()?;
            if self.stopped() {
                return Ok(true);
            }
            if let Some(done) = self.step_evaluation()? {
                if done && self.finishing {
                    return Ok(false);
                }
                continue;
            }
            if self.env_steps >= self.t.cfg.run.total_env_steps {
                // The budget is spent: stop the actors, do the updates the replay ratio still
                // owes (so the run ends at its ratio), then a final evaluation.
                if !self.finishing {
                    self.finishing = true;
                    self.control(false);
                }
                if !self.maybe_update_policy()? {
                    self.start_evaluation()?;
                }
                continue;
            }
            if self.env_steps >= self.next_eval_at && self.updates >= self.updates_owed_at(self.next_eval_at) {
                self.next_eval_at += self.t.cfg.schedule.eval_interval;
                self.start_evaluation()?;
                continue;
            }
            self.maybe_update_representation()?;
            let trained = self.maybe_update_policy()?;
            if !trained {
                self.wait_for_event(Duration::from_millis(20))?;
            }
            self.maybe_emit_line();
        }
    }

    /// Stage 1: random chunks into `D_r` (continuing a resumed collection), pre-training, the
    /// range, weights version 1, the switch to the policy phase. `Ok(false)` when stopped.
    fn stage1(&mut self) -> anyhow::Result<bool> {
        self.enter(Stage::Random);
        let wanted = self.t.cfg.schedule.random_chunks as usize;
        tracing::info!(chunks = wanted, have = self.t.d_r.len(), "stage 1: collecting random chunks into D_r");
        let mut waiting = WaitingNotice::new();
        while self.t.d_r.len() < wanted {
            if self.stopped() {
                return Ok(false);
            }
            self.wait_for_event(Duration::from_millis(100))?;
            if self.env_steps == 0 {
                waiting.maybe_say(self.io.counters.actors_alive.load(Ordering::Relaxed), self.t.cfg.actors.processes, &self.t.cfg.run.name);
            }
            self.maybe_emit_line();
        }
        // Collection is over: the actors pause while the representation pre-trains.
        self.enter(Stage::Pretrain);
        if self.stage1_env_steps == 0 {
            self.stage1_env_steps = self.env_steps;
        }
        self.stage2_budget = self.t.cfg.run.total_env_steps.saturating_sub(self.stage1_env_steps).max(1);
        self.next_eval_at = self.stage1_env_steps + self.t.cfg.schedule.eval_interval;

        // The state at the end of collection (checkpointed: pre-training takes minutes), then
        // stage 1, continued: pre-train the representation and compute its range (the
        // "pretrain" line carries its losses). The first line is the collection's last.
        self.emit_line_as(Stage::Random, None);
        self.checkpoint(false);
        if !self.pretrain()? {
            return Ok(false);
        }
        self.random_chunks_into_d()?;
        self.emit_line(None);
        self.publish_weights()?;
        // Stage 1 is over from here on (the checkpoint records it).
        self.stage = Stage::Policy;
        self.checkpoint(false);
        self.control(false);
        Ok(true)
    }

    /// Stage 1's pre-training; `Ok(false)` when a stop interrupted it.
    fn pretrain(&mut self) -> anyhow::Result<bool> {
        if self.t.d_r.n_full_chunks() == 0 {
            bail!(
                "stage 1: none of the {} random chunks ran its full k = {} steps; the representation cannot be trained",
                self.t.d_r.len(),
                self.t.k
            );
        }
        let started = Instant::now();
        let gamma = self.t.cfg.acr.gamma;
        let d_r = &self.t.d_r;
        let stop = &self.io.stop;
        let mut progress = PretrainProgress::new(started);
        // Pre-training runs for minutes; asking the sampler is how a Ctrl-C reaches it, and how
        // its progress is told (a line every few seconds: batches drawn so far and their rate).
        let mut sampler = |n: usize, rng: &mut dyn rand::RngCore| {
            if stop.load(Ordering::Relaxed) {
                return None;
            }
            progress.drawn();
            let mut batch = ChunkBatch::default();
            d_r.sample_chunks(n, gamma, rng, &mut batch)
                .expect("D_r holds full chunks (checked above)");
            Some(batch)
        };
        let report = match self.t.repr.pretrain(&mut sampler, &mut self.t.rng) {
            Ok(report) => report,
            Err(ReprError::Interrupted) => return Ok(false),
            Err(e) => return Err(anyhow::Error::new(e).context("stage 1 pre-training failed")),
        };
        if let Some(why) = repr_non_finite(&report.last, self.t.repr.range().b) {
            bail!("stage 1 pre-training diverged: it ended with {why}; nothing was published (lower acr's learning rates)");
        }
        self.last_repr = report.last.clone();
        self.representation_version = 1;
        self.t.algo.set_range(self.t.repr.range().b).map_err(|e| anyhow::anyhow!("the new range: {e}"))?;
        tracing::info!(
            encoder_steps = report.encoder_steps,
            decoder_steps = report.decoder_steps,
            first = ?report.first.scalars(),
            last = ?report.last.scalars(),
            b = self.t.repr.range().b,
            seconds = started.elapsed().as_secs_f64(),
            "stage 1: representation pre-trained"
        );
        Ok(true)
    }

    /// `schedule.random_in_policy_buffer = "all"` for a representation that gives random chunks
    /// no latent of their own: `D_r`'s chunks go into `D` (oldest first), each with its latent
    /// under the pre-trained encoder, standardised with stage 1's range, as if the policy had
    /// chosen it. Done once, after pre-training; a no-op when `D` already holds them.
    fn random_chunks_into_d(&mut self) -> anyhow::Result<()> {
        if self.t.cfg.schedule.random_in_policy_buffer != RandomInPolicyBuffer::All || !self.t.d.is_empty() {
            return Ok(());
        }
        let (k, obs_dim, act_dim, latent_dim) = (self.t.k, self.t.env.obs_dim, self.t.env.act_dim, self.t.latent_dim);
        let n = self.t.d_r.len();
        const BATCH: usize = 1024;
        let mut chunks = Vec::with_capacity(BATCH * k * act_dim);
        let mut states = Vec::with_capacity(BATCH * obs_dim);
        let mut next_states = Vec::with_capacity(BATCH * obs_dim);
        for start in (0..n).step_by(BATCH) {
            let end = (start + BATCH).min(n);
            chunks.clear();
            states.clear();
            next_states.clear();
            for idx in start..end {
                let record = self.t.d_r.record(idx).expect("idx < len");
                chunks.extend_from_slice(record.chunk);
                states.extend_from_slice(&record.states[..obs_dim]);
                next_states.extend_from_slice(&record.states[record.states.len() - obs_dim..]);
            }
            let mut z = self.t.repr.encode_transitions(&states, &chunks, &next_states, end - start).context("encoding D_r's chunks for D")?;
            self.t.repr.range().standardise(&mut z);
            for (idx, z) in (start..end).zip(z.chunks_exact(latent_dim)) {
                let record = self.t.d_r.record(idx).expect("idx < len");
                self.t.d.push(ChunkRecord { z, ..record })?;
            }
        }
        tracing::info!(chunks = n, transitions = self.t.d.n_transitions(), "stage 1: D_r's chunks put into D with their latents");
        Ok(())
    }

    /// The periodic update (appendix A.1): one per `acr.update_interval` stage-2 environment
    /// steps, however the steps arrived (chunks come in bursts from several actors).
    fn maybe_update_representation(&mut self) -> anyhow::Result<()> {
        let interval = self.t.cfg.acr.update_interval as u64;
        let periodic = self.t.cfg.acr.periodic_update && self.t.repr.learns_online();
        while self.next_repr_update_at <= self.stage2_env_steps {
            self.next_repr_update_at += interval;
            if !periodic {
                continue;
            }
            let beta = if self.t.d.n_full_chunks() == 0 { 1.0 } else { self.beta() as f32 };
            let gamma = self.t.cfg.acr.gamma;
            let (d_r, d) = (&self.t.d_r, &self.t.d);
            let mut sampler = |n: usize, rng: &mut dyn rand::RngCore| {
                let mut batch = ChunkBatch::default();
                sample_mixed_chunks(d_r, d, beta, n, gamma, rng, &mut batch)
                    .expect("both buffers hold full chunks (checked above)");
                Some(batch)
            };
            let started = Instant::now();
            // Kept to undo an update that diverges (the divergence guard).
            let before = self.t.repr.state_to_bytes();
            let range_before = self.t.cfg.acr.remap_stored_z.then(|| self.t.repr.range().clone());
            let metrics = self
                .t
                .repr
                .periodic_update(&mut sampler, &mut self.t.rng)
                .context("periodic representation update failed")?;
            self.interval.repr_update_s += started.elapsed().as_secs_f64();
            if let Some(why) = repr_non_finite(&metrics, self.t.repr.range().b) {
                self.t.repr.load_state(&before).context("undoing a diverged representation update")?;
                self.guard.refused(Part::Representation, format_args!("a representation update ending with {why}"), self.updates)?;
                continue;
            }
            self.guard.accepted(Part::Representation);
            if let Some(from) = range_before.filter(|r| r != self.t.repr.range()) {
                self.t.repr.range().rebase_from(&from, self.t.d.stored_z_mut());
            }
            self.last_repr = metrics;
            self.representation_version += 1;
            self.t.algo.set_range(self.t.repr.range().b).map_err(|e| anyhow::anyhow!("the new range: {e}"))?;
            self.publish_weights()?;
        }
        Ok(())
    }

    /// One update of the algorithm if the replay ratio allows one; `true` if it ran.
    fn maybe_update_policy(&mut self) -> anyhow::Result<bool> {
        let allowed = (self.t.cfg.schedule.replay_ratio * self.stage2_env_steps as f64).floor() as u64;
        let batch_size = self.t.cfg.replay.batch_size;
        if self.updates >= allowed || self.t.d.n_transitions() < batch_size {
            return Ok(false);
        }
        let started = Instant::now();
        self.t.d.sample_transitions(batch_size, self.t.algo.discount(), &mut self.t.rng, &mut self.transitions)?;
        self.relabel()?;
        self.t
            .algo
            .update(&mut self.transitions, &mut self.report)
            .map_err(|e| anyhow::anyhow!("{} update: {e}", self.t.algo.name()))?;
        self.interval.policy_update_s += started.elapsed().as_secs_f64();
        for &part in &self.report.applied {
            self.guard.accepted(Part::Algorithm(part));
        }
        if let Some(refused) = &self.report.refused {
            self.guard.refused(Part::Algorithm(refused.part), &refused.why, self.updates)?;
        }
        if !self.report.counts() {
            // Nothing of this update was applied: it does not count.
            return Ok(true);
        }
        self.updates += 1;
        if let Some(p) = self.poison.filter(|p| p.at_update == self.updates) {
            self.t.algo.poison(if p.actor { "actor" } else { "critic" }).map_err(|e| anyhow::anyhow!("{e}"))?;
        }
        // The ingest thread lets the actors go on as the updates catch up.
        self.io.counters.updates.store(self.updates, Ordering::Relaxed);
        for &s in &self.report.scalars {
            self.interval.losses.add(s);
        }
        if self.updates % self.t.cfg.schedule.publish_interval == 0 {
            self.publish_weights()?;
        }
        if self.updates % self.t.cfg.checkpoint.interval_updates == 0 {
            self.checkpoint(false);
        }
        Ok(true)
    }

    /// `acr.relabel` (off by default): the sampled chunks' `z` become their latents under the
    /// current representation (re-encoded when their cached encoding is too old), standardised
    /// with the current range, instead of the `z` the actors chose. Consistent with the policy
    /// only where `E(D(z)) ≈ z`; ARCHITECTURE.md ("Relabelling") has why that fails over most
    /// of the box and why the default is off.
    fn relabel(&mut self) -> anyhow::Result<()> {
        let acr = &self.t.cfg.acr;
        if !acr.relabel || !self.t.repr.learns_online() || self.representation_version == 0 {
            return Ok(());
        }
        let started = Instant::now();
        let repr = &self.t.repr;
        let mut encode = |states: &[f32], chunks: &[f32], next: &[f32], n: usize| repr.encode_transitions(states, chunks, next, n);
        let encoded = self
            .t
            .d
            .relabel(&mut self.transitions, self.representation_version, acr.relabel_max_age, &mut encode)
            .context("relabelling the sampled chunks")?;
        repr.range().standardise(&mut self.transitions.z);
        self.interval.relabel_chunks += encoded as u64;
        self.interval.relabel_s += started.elapsed().as_secs_f64();
        Ok(())
    }

    fn start_evaluation(&mut self) -> anyhow::Result<()> {
        // Evaluate the newest policy: publish it first, unless nothing changed since.
        let newest = self.published.back().map(|&(_, updates)| updates);
        if newest != Some(self.updates) {
            self.publish_weights()?;
        }
        self.eval = Some(EvalRound { version: self.weights_version, returns: Vec::new() });
        self.enter(Stage::Evaluate);
        Ok(())
    }

    /// Advances a running evaluation: `None` when none runs, `Some(done)` otherwise.
    fn step_evaluation(&mut self) -> anyhow::Result<Option<bool>> {
        let Some(round) = &self.eval else { return Ok(None) };
        let wanted = self.t.cfg.schedule.eval_episodes as usize;
        if round.returns.len() < wanted {
            self.wait_for_event(Duration::from_millis(50))?;
            return Ok(Some(false));
        }
        let returns = &round.returns[..wanted];
        let mean = returns.iter().sum::<f64>() / wanted as f64;
        let std = (returns.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / wanted as f64).sqrt();
        self.eval = None;
        self.eval_returns.push(mean);
        tracing::info!(env_steps = self.env_steps, eval_return = mean, std, "evaluation");
        self.emit_line(Some((mean, std)));
        self.enter(Stage::Policy);
        Ok(Some(true))
    }

    /// Publishes the current policy, decoder and range as the next weights version, unless a
    /// value is not finite (then the divergence guard counts it and the actors keep theirs).
    fn publish_weights(&mut self) -> anyhow::Result<()> {
        let values = snapshot_values(self.t.repr.as_ref(), self.t.algo.as_ref(), &self.t.layout)?;
        if !crate::nn::all_finite(&values) {
            let at = values.iter().position(|v| !v.is_finite()).unwrap_or(0);
            let why = format!("a non-finite value in the weights snapshot's {}", snapshot_section(&self.t.layout, at));
            self.guard.refused(Part::Snapshot, why, self.updates)?;
            return Ok(());
        }
        self.guard.accepted(Part::Snapshot);
        self.weights_version += 1;
        let meta = WeightsMeta {
            weights_version: WeightsVersion(self.weights_version),
            representation_version: RepresentationVersion(self.representation_version),
            layout_id: self.t.layout_id,
            latent_dim: self.t.latent_dim as u32,
            b: self.t.repr.range().b,
        };
        self.published.push_back((self.weights_version, self.updates));
        if self.published.len() > 4096 {
            self.published.pop_front();
        }
        self.send(Command::Weights { meta, values });
        Ok(())
    }

    /// Moves the loop to `stage` and tells the actors what it means.
    fn enter(&mut self, stage: Stage) {
        self.stage = stage;
        self.control(false);
    }

    /// Tells the actors what the current stage means ([`Stage::control`]), or, with
    /// `shutdown`, to finish (in the stage's phase, unpaused).
    fn control(&self, shutdown: bool) {
        let (phase, paused) = self.stage.control(self.finishing);
        self.send(Command::Control { phase, paused: paused && !shutdown, shutdown });
    }

    fn send(&self, command: Command) {
        // The ingest thread outlives this one (the supervisor stops it last).
        let _ = self.io.commands.send(command);
    }

    fn drain_events(&mut self) -> anyhow::Result<()> {
        while let Ok(event) = self.io.events.try_recv() {
            self.handle(event)?;
        }
        Ok(())
    }

    fn wait_for_event(&mut self, timeout: Duration) -> anyhow::Result<()> {
        let started = Instant::now();
        let received = self.io.events.recv_timeout(timeout);
        let waited = started.elapsed().as_secs_f64();
        if self.eval.is_some() {
            self.interval.eval_wait_s += waited;
        } else {
            self.interval.idle_s += waited;
        }
        match received {
            Ok(event) => {
                self.handle(event)?;
                self.drain_events()
            }
            Err(RecvTimeoutError::Timeout) => Ok(()),
            Err(RecvTimeoutError::Disconnected) => bail!("the ingest thread ended while training"),
        }
    }

    fn handle(&mut self, event: Event) -> anyhow::Result<()> {
        match event {
            Event::Chunk(chunk) => self.ingest_chunk(chunk),
            Event::Report(report) => {
                if report.evaluation {
                    if let Some(round) = &mut self.eval {
                        if report.policy_version.0 == round.version {
                            round.returns.push(report.episode_return);
                        }
                    }
                } else {
                    self.interval.return_sum += report.episode_return;
                    self.interval.episodes += 1;
                }
                Ok(())
            }
            Event::Membership(_) => Ok(()),
            Event::Failed(e) => bail!("the run's services failed: {e}"),
        }
    }

    fn ingest_chunk(&mut self, chunk: OwnedChunk) -> anyhow::Result<()> {
        if chunk.flags.contains(ChunkFlags::EVALUATION) {
            self.stray_eval_chunks += 1;
            return Ok(());
        }
        let k_exec = chunk.k_executed() as u64;
        if self.env_steps >= self.t.cfg.run.total_env_steps {
            // Past the budget (see the module docs): dropped whole.
            self.past_budget.0 += 1;
            self.past_budget.1 += k_exec;
            return Ok(());
        }
        self.env_steps += k_exec;
        let record = ChunkRecord {
            states: &chunk.states,
            z: &chunk.z,
            chunk: &chunk.chunk,
            rewards: &chunk.rewards,
            terminated: chunk.flags.contains(ChunkFlags::TERMINATED),
            truncated: chunk.flags.contains(ChunkFlags::TRUNCATED),
            policy_version: chunk.policy_version,
        };
        if chunk.flags.contains(ChunkFlags::RANDOM_PHASE) {
            // Late random chunks (sent before an actor saw the switch) still belong in D_r.
            self.t.d_r.push(record)?;
            // Plain TD3 learns from its random start-up steps too (the official implementation
            // fills its buffer with them): its representation gives such a chunk a `z`.
            // `schedule.random_in_policy_buffer` may keep them out, or put a learned
            // representation's in too once it is pre-trained (a chunk that comes late).
            match self.t.cfg.schedule.random_in_policy_buffer {
                RandomInPolicyBuffer::None => {}
                policy => {
                    if self.t.repr.random_chunk_latent(&chunk.chunk, &mut self.random_z) {
                        self.t.d.push(ChunkRecord { z: &self.random_z, ..record })?;
                    } else if policy == RandomInPolicyBuffer::All && self.representation_version > 0 {
                        let obs_dim = self.t.env.obs_dim;
                        let (s_t, last) = (&chunk.states[..obs_dim], &chunk.states[chunk.states.len() - obs_dim..]);
                        let mut z = self.t.repr.encode_transitions(s_t, &chunk.chunk, last, 1).context("encoding a late random chunk for D")?;
                        self.t.repr.range().standardise(&mut z);
                        self.t.d.push(ChunkRecord { z: &z, ..record })?;
                    }
                }
            }
        } else {
            self.t.d.push(record)?;
            self.stage2_env_steps += k_exec;
            self.actor_policy_version = self.actor_policy_version.max(chunk.policy_version);
            let lag = self.policy_lag(chunk.policy_version);
            self.interval.lag_sum += lag as f64;
            self.interval.lag_n += 1;
            self.interval.lag_max = self.interval.lag_max.max(lag);
        }
        Ok(())
    }

    /// Updates done since the weights an actor acted with were published.
    fn policy_lag(&self, version: u64) -> u64 {
        let at = match self.published.binary_search_by_key(&version, |&(v, _)| v) {
            Ok(i) => self.published[i].1,
            Err(0) => self.published.front().map_or(0, |&(_, u)| u),
            Err(i) => self.published[i - 1].1,
        };
        self.updates.saturating_sub(at)
    }

    fn beta(&self) -> f64 {
        self.t.cfg.acr.beta(self.stage2_env_steps, self.stage2_budget)
    }

    /// The updates the replay ratio owes for the stage-2 steps up to the run's environment
    /// step `at` (what an evaluation due at `at` waits for).
    fn updates_owed_at(&self, at: u64) -> u64 {
        (self.t.cfg.schedule.replay_ratio * at.saturating_sub(self.stage1_env_steps) as f64).floor() as u64
    }

    fn replay_ratio(&self) -> f64 {
        if self.stage2_env_steps == 0 { 0.0 } else { self.updates as f64 / self.stage2_env_steps as f64 }
    }

    fn maybe_emit_line(&mut self) {
        let interval = Duration::from_secs_f64(self.t.cfg.schedule.metrics_interval_s);
        if self.last_line.0.elapsed() >= interval || self.interval.episodes > 0 && self.last_line.0.elapsed() >= interval / 4 {
            self.emit_line(None);
        }
    }

    fn emit_line(&mut self, eval: Option<(f64, f64)>) {
        self.emit_line_as(self.stage, eval);
    }

    /// A metrics line labelled `stage` (the loop's own stage but for the resume line).
    fn emit_line_as(&mut self, stage: Stage, eval: Option<(f64, f64)>) {
        let now = Instant::now();
        let (then, steps_then, updates_then) = self.last_line;
        let dt = now.duration_since(then).as_secs_f64().max(1e-9);
        let mut i = std::mem::take(&mut self.interval);
        let mut losses = i.losses.take();
        losses.extend(self.last_repr.losses().into_iter().map(|s| Mean { key: s.key, value: s.value as f64 }));
        let mean = |sum: f64, n: u64| if n > 0 { Some(sum / n as f64) } else { None };
        let line = MetricsLine {
            wall_s: self.wall_s(),
            stage,
            env_steps: self.env_steps,
            stage2_env_steps: self.stage2_env_steps,
            updates: self.updates,
            policy_version: self.weights_version,
            actor_policy_version: self.actor_policy_version,
            representation_version: self.representation_version,
            replay_size: self.t.d.n_transitions() as u64,
            random_replay_size: self.t.d_r.len() as u64,
            replay_ratio: self.replay_ratio(),
            policy_lag: mean(i.lag_sum, i.lag_n),
            policy_lag_max: (i.lag_n > 0).then_some(i.lag_max),
            env_steps_per_s: (self.env_steps - steps_then) as f64 / dt,
            updates_per_s: (self.updates - updates_then) as f64 / dt,
            relabel_chunks: i.relabel_chunks,
            relabel_ms: i.relabel_s * 1e3,
            repr_update_ms: i.repr_update_s * 1e3,
            policy_update_ms: i.policy_update_s * 1e3,
            eval_wait_ms: i.eval_wait_s * 1e3,
            idle_ms: i.idle_s * 1e3,
            losses: Losses(losses),
            b: self.t.repr.range().b as f64,
            beta: if self.stage1_done() { self.beta() } else { 1.0 },
            episodic_return: mean(i.return_sum, i.episodes),
            episodes: i.episodes,
            eval_return: eval.map(|(m, _)| m),
            eval_return_std: eval.map(|(_, s)| s),
            rejected_messages: self.io.counters.rejected.load(Ordering::Relaxed),
            actors_alive: self.io.counters.actors_alive.load(Ordering::Relaxed),
            actor_restarts: self.io.actor_restarts.load(Ordering::Relaxed),
            checkpoints_written: self.io.checkpoints.as_ref().map_or(0, |c| c.stats.written.load(Ordering::Relaxed)),
            checkpoint_failures: self.io.checkpoints.as_ref().map_or(0, |c| c.stats.failed.load(Ordering::Relaxed)),
            metrics_write_failures: 0, // set by the metrics thread as it writes the line
            nonfinite_refused: self.guard.total(),
        };
        self.last_line = (now, self.env_steps, self.updates);
        let _ = self.io.metrics.send(line);
    }
}

/// Says, every [`WaitingNotice::EVERY`], that the run waits for its actors while none has sent
/// a chunk: how many of the expected ones joined, or how to start one by hand.
struct WaitingNotice {
    since: Instant,
    last: Instant,
}

impl WaitingNotice {
    const EVERY: Duration = Duration::from_secs(5);

    fn new() -> Self {
        let now = Instant::now();
        Self { since: now, last: now }
    }

    fn maybe_say(&mut self, alive: u64, expected: u32, run: &str) {
        if self.last.elapsed() < Self::EVERY {
            return;
        }
        self.last = Instant::now();
        let waited = self.since.elapsed().as_secs();
        if expected == 0 {
            tracing::info!("waiting for actors ({alive} joined, {waited} s): this run starts none (actors.processes = 0); start them by hand, e.g. `actor --env <task> -n 1 --run-id {run}`");
        } else {
            tracing::info!("waiting for actors ({alive}/{expected} joined, {waited} s)");
        }
    }
}

/// Pre-training's progress, told from the batches it draws (the representation is pure and
/// reports nothing while it trains): a line every [`PretrainProgress::EVERY`].
struct PretrainProgress {
    started: Instant,
    last: Instant,
    batches: u64,
}

impl PretrainProgress {
    const EVERY: Duration = Duration::from_secs(5);

    fn new(started: Instant) -> Self {
        Self { started, last: started, batches: 0 }
    }

    fn drawn(&mut self) {
        self.batches += 1;
        if self.last.elapsed() >= Self::EVERY {
            self.last = Instant::now();
            let s = self.started.elapsed().as_secs_f64();
            tracing::info!("stage 1: pre-training the representation: {} batches in {s:.0} s ({:.0}/s)", self.batches, self.batches as f64 / s);
        }
    }
}

/// Which section of a snapshot of `layout` value `at` is in.
fn snapshot_section(layout: &SnapshotLayout, at: usize) -> &'static str {
    let s = layout.sections();
    if s.policy.contains(&at) {
        "policy"
    } else if s.decoder.contains(&at) {
        "decoder"
    } else if s.mu.contains(&at) || s.sigma.contains(&at) {
        "standardisation (μ, σ)"
    } else if at == s.b {
        "range b"
    } else {
        "action bounds"
    }
}

/// Why a representation update's result is unusable (a non-finite loss or range), if it is.
fn repr_non_finite(m: &ReprMetrics, b: f32) -> Option<String> {
    if let Some((name, v)) = m.scalars().into_iter().find(|(_, v)| !v.is_finite()) {
        return Some(format!("{name} = {v}"));
    }
    (!(b.is_finite() && b > 0.0)).then(|| format!("a range b = {b}"))
}

#[cfg(test)]
mod tests {
    use super::{Poison, ReprMetrics, Stage, repr_non_finite};

    #[test]
    fn stages_serialise_to_the_names_metrics_readers_expect() {
        for (stage, name) in [
            (Stage::Random, "random"),
            (Stage::Pretrain, "pretrain"),
            (Stage::Policy, "policy"),
            (Stage::Evaluate, "evaluate"),
            (Stage::Resume, "resume"),
        ] {
            assert_eq!(serde_json::to_value(stage).unwrap(), name);
            assert_eq!(stage.to_string(), name);
        }
        assert!(!Stage::restored(false).stage1_done() && Stage::restored(true).stage1_done());
        assert!(Stage::Evaluate.stage1_done() && !Stage::Pretrain.stage1_done());
    }

    #[test]
    fn the_fault_variable_is_parsed_or_refused_by_name() {
        assert_eq!(Poison::parse("critic@1000").unwrap(), Poison { actor: false, at_update: 1000 });
        assert_eq!(Poison::parse("actor@3").unwrap(), Poison { actor: true, at_update: 3 });
        for bad in ["critic", "critic@0", "critic@x", "decoder@5", ""] {
            let e = Poison::parse(bad).unwrap_err().to_string();
            assert!(e.contains("ACR_FAULT_POISON") && e.contains("critic@N"), "{bad}: {e}");
        }
    }

    #[test]
    fn a_representation_update_is_unusable_with_a_non_finite_loss_or_range() {
        let fine = ReprMetrics { encoder_loss: Some(0.5), decoder_loss: Some(0.1), ..ReprMetrics::default() };
        assert_eq!(repr_non_finite(&fine, 2.0), None);
        assert_eq!(repr_non_finite(&ReprMetrics::default(), 2.0), None);
        let nan = ReprMetrics { transition_loss: Some(f32::NAN), ..fine.clone() };
        assert_eq!(repr_non_finite(&nan, 2.0).unwrap(), "losses/repr_transition = NaN");
        for b in [f32::INFINITY, f32::NAN, 0.0] {
            assert!(repr_non_finite(&fine, b).unwrap().starts_with("a range b"), "{b}");
        }
    }
}
