//! The ingest thread: the one owner of the run's iceoryx2 endpoint.
//!
//! It waits on the endpoint (wait-set, bounded timeout), copies each valid chunk out of shared
//! memory into an [`OwnedChunk`] for the training thread, forwards episode reports and actor
//! membership changes, and publishes what the training thread asks for (weights, control).
//!
//! It also holds the replay ratio on the actors' side: it counts the policy-phase environment
//! steps as they arrive and pauses the actors as soon as they are more than
//! `max_lead_steps` ahead of `updates / replay_ratio` (the training thread publishes its update
//! count in [`IngestCounters::updates`]), letting them go again once the learner has caught up
//! half-way. Here, and not in the training thread, because this thread sees every chunk the
//! moment it arrives, even while the training thread is busy with a long representation update.
//! Validation and rejection counting happen inside the endpoint; rejected messages never reach
//! this thread's output.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{self, TryRecvError};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// How often an unchanged control state is published again.
const CONTROL_REPEAT: Duration = Duration::from_millis(500);

use protocol::{
    ChunkFlags, EpisodeReport, LearnerConfig, LearnerEndpoint, Membership, Phase, WeightsMeta,
};

/// A chunk transition copied out of shared memory: only the executed part.
#[derive(Debug, Clone)]
pub struct OwnedChunk {
    pub actor_id: u32,
    pub policy_version: u64,
    pub flags: ChunkFlags,
    /// `s_t … s_{t+k_exec}`. `[k_exec + 1, obs_dim]`
    pub states: Vec<f32>,
    /// `[latent_dim]`
    pub z: Vec<f32>,
    /// All `k` actions of the chunk. `[k, act_dim]`
    pub chunk: Vec<f32>,
    /// `r_t … r_{t+k_exec-1}`. `[k_exec]`
    pub rewards: Vec<f32>,
}

impl OwnedChunk {
    pub fn k_executed(&self) -> usize {
        self.rewards.len()
    }
}

/// What the ingest thread hands to the training thread.
#[derive(Debug)]
pub enum Event {
    Chunk(OwnedChunk),
    Report(EpisodeReport),
    Membership(Membership),
    /// The endpoint failed; the run cannot go on.
    Failed(String),
}

/// What the training thread (and the supervisor) ask the ingest thread to publish.
#[derive(Debug)]
pub enum Command {
    Weights { meta: WeightsMeta, values: Vec<f32> },
    Control { phase: Phase, paused: bool, shutdown: bool },
    /// Close the endpoint and end the thread.
    Stop,
}

/// Counters the ingest thread shares with the others.
#[derive(Debug, Default)]
pub struct IngestCounters {
    pub rejected: AtomicU64,
    pub actors_alive: AtomicU64,
    /// TD3 updates done, written by the training thread.
    pub updates: AtomicU64,
    /// Chunks taken from each actor id below the endpoint's `max_actors` (what the supervisor
    /// asks of a dead actor: did it deliver anything since its start?).
    pub chunks_by_actor: Box<[AtomicU64]>,
}

impl IngestCounters {
    /// Chunks taken so far from actor `actor` (0 for an id beyond the counted ones).
    pub fn chunks_from(&self, actor: u32) -> u64 {
        self.chunks_by_actor.get(actor as usize).map_or(0, |c| c.load(Ordering::Relaxed))
    }
}

/// The replay ratio the ingest thread holds the actors to.
#[derive(Debug, Clone, Copy)]
pub struct FlowLimit {
    /// Updates per policy-phase environment step.
    pub replay_ratio: f64,
    /// Steps the actors may run ahead of `updates / replay_ratio`.
    pub max_lead_steps: u64,
}

/// A running ingest thread.
pub struct Ingest {
    pub commands: mpsc::Sender<Command>,
    pub counters: Arc<IngestCounters>,
    thread: JoinHandle<()>,
}

impl Ingest {
    /// Creates the endpoint on a new thread and returns once its services exist.
    /// `policy_steps`: policy-phase environment steps already taken (a resumed run's), for the
    /// flow limit. While the run's services still exist (held by the actors of a learner that
    /// died), creating them is retried for up to `create_wait`.
    pub fn start(
        config: LearnerConfig,
        limit: FlowLimit,
        policy_steps: u64,
        create_wait: Duration,
        events: mpsc::Sender<Event>,
    ) -> anyhow::Result<Self> {
        let (command_tx, command_rx) = mpsc::channel();
        let (ready_tx, ready_rx) = mpsc::channel::<Result<(), String>>();
        let counters = Arc::new(IngestCounters {
            chunks_by_actor: (0..config.max_actors).map(|_| AtomicU64::new(0)).collect(),
            ..IngestCounters::default()
        });
        let shared = counters.clone();
        let run_id = config.run_id.clone();
        let thread = std::thread::Builder::new().name("ingest".into()).spawn(move || {
            let started = Instant::now();
            let endpoint = loop {
                if !create_wait.is_zero() {
                    // A resumed run: what the killed learner (and its actors) left behind.
                    if let Err(e) = LearnerEndpoint::clean_dead_nodes(&config.run_id) {
                        tracing::warn!("cannot clean up the dead nodes of run `{}`: {e}", config.run_id);
                    }
                }
                match LearnerEndpoint::create(config.clone()) {
                    Ok(endpoint) => {
                        let _ = ready_tx.send(Ok(()));
                        break endpoint;
                    }
                    Err(e) if started.elapsed() < create_wait => {
                        tracing::warn!(
                            "cannot create the run's services yet ({e}); the actors of the previous learner may still hold them: retrying for up to {:.0}s",
                            (create_wait - started.elapsed()).as_secs_f64()
                        );
                        std::thread::sleep(Duration::from_secs(1));
                    }
                    Err(e) => {
                        let _ = ready_tx.send(Err(format!("{e}")));
                        return;
                    }
                }
            };
            if let Err(e) = ingest_loop(endpoint, limit, policy_steps, command_rx, &events, &shared) {
                tracing::error!("ingest failed: {e}");
                let _ = events.send(Event::Failed(e));
            }
        })?;
        match ready_rx.recv() {
            Ok(Ok(())) => Ok(Self { commands: command_tx, counters, thread }),
            Ok(Err(e)) => anyhow::bail!("cannot create the services of run `{run_id}`: {e}"),
            Err(_) => anyhow::bail!("the ingest thread of run `{run_id}` ended before its services existed"),
        }
    }

    /// Asks the thread to close the endpoint, and waits for it.
    pub fn stop(self) {
        let _ = self.commands.send(Command::Stop);
        let _ = self.thread.join();
    }
}

/// The control state the actors see: the training thread's wish, plus the flow pause.
struct ControlState {
    phase: Phase,
    /// Paused by the training thread (pre-training, the end of the run).
    held: bool,
    shutdown: bool,
    /// Paused by the replay ratio: the actors are too far ahead.
    flow_paused: bool,
    /// Policy-phase environment steps received.
    policy_steps: u64,
    /// What was last published, and when.
    published: Option<(Phase, bool, bool)>,
    published_at: Instant,
}

impl ControlState {
    fn publish(&mut self, endpoint: &mut LearnerEndpoint) -> Result<(), String> {
        // Evaluation makes no chunks: the replay ratio never holds it back.
        let paused = self.held || (self.flow_paused && self.phase == Phase::Policy);
        let wanted = (self.phase, paused, self.shutdown);
        // A change goes out at once; an unchanged state is repeated now and then, so that an
        // actor that missed a message (or joined late) is set right within a second.
        if self.published != Some(wanted) || self.published_at.elapsed() >= CONTROL_REPEAT {
            endpoint.publish_control(self.phase, paused, self.shutdown).map_err(|e| e.to_string())?;
            self.published = Some(wanted);
            self.published_at = Instant::now();
        }
        Ok(())
    }

    /// Pauses or releases the actors after new steps or new updates.
    fn hold_ratio(&mut self, limit: FlowLimit, updates: u64, endpoint: &mut LearnerEndpoint) -> Result<(), String> {
        let covered = (updates as f64 / limit.replay_ratio) as u64;
        let lead = self.policy_steps.saturating_sub(covered);
        if !self.flow_paused && lead > limit.max_lead_steps {
            self.flow_paused = true;
        } else if self.flow_paused && lead <= limit.max_lead_steps / 2 {
            self.flow_paused = false;
        }
        self.publish(endpoint)
    }
}

fn ingest_loop(
    mut endpoint: LearnerEndpoint,
    limit: FlowLimit,
    policy_steps: u64,
    commands: mpsc::Receiver<Command>,
    events: &mpsc::Sender<Event>,
    counters: &IngestCounters,
) -> Result<(), String> {
    // Short enough that a weights snapshot or a control message the training thread asks for
    // goes out within a few milliseconds; the wait itself sleeps on the wait-set.
    const WAIT: Duration = Duration::from_millis(5);
    let mut control = ControlState {
        phase: Phase::Random,
        held: true,
        shutdown: false,
        flow_paused: false,
        policy_steps,
        published: None,
        published_at: Instant::now(),
    };
    loop {
        loop {
            match commands.try_recv() {
                Ok(Command::Weights { meta, values }) => {
                    endpoint.publish_weights(&meta, &values).map_err(|e| e.to_string())?
                }
                Ok(Command::Control { phase, paused, shutdown }) => {
                    control.phase = phase;
                    control.held = paused;
                    control.shutdown = shutdown;
                    control.publish(&mut endpoint)?;
                }
                Ok(Command::Stop) | Err(TryRecvError::Disconnected) => {
                    if control.shutdown {
                        linger(&mut endpoint)?;
                    }
                    return Ok(());
                }
                Err(TryRecvError::Empty) => break,
            }
        }
        let wake = endpoint.wait(WAIT).map_err(|e| e.to_string())?;
        for change in wake.membership {
            match change {
                Membership::Joined(id) => tracing::info!(actor = id.0, "actor joined"),
                Membership::Left(id) => tracing::info!(actor = id.0, "actor left"),
                Membership::Died(id) => tracing::warn!(actor = id.0, "actor died; its resources were cleaned up"),
            }
            let _ = events.send(Event::Membership(change));
        }
        while let Some(received) = endpoint.try_recv_chunk().map_err(|e| e.to_string())? {
            let view = received.view();
            let dims = view.dims();
            let k_exec = view.k_executed() as usize;
            let obs_dim = dims.obs_dim as usize;
            let flags = view.flags();
            if !flags.contains(ChunkFlags::RANDOM_PHASE) && !flags.contains(ChunkFlags::EVALUATION) {
                control.policy_steps += k_exec as u64;
            }
            if let Some(count) = counters.chunks_by_actor.get(view.actor_id().0 as usize) {
                count.fetch_add(1, Ordering::Relaxed);
            }
            let chunk = OwnedChunk {
                actor_id: view.actor_id().0,
                policy_version: view.policy_version().0,
                flags: view.flags(),
                states: view.states()[..(k_exec + 1) * obs_dim].to_vec(),
                z: view.latent().to_vec(),
                chunk: view.actions().to_vec(),
                rewards: view.executed_rewards().to_vec(),
            };
            drop(received);
            // A training thread that is gone is not an error here: the run is ending.
            let _ = events.send(Event::Chunk(chunk));
        }
        while let Some(report) = endpoint.try_recv_report().map_err(|e| e.to_string())? {
            let _ = events.send(Event::Report(report));
        }
        control.hold_ratio(limit, counters.updates.load(Ordering::Relaxed), &mut endpoint)?;
        counters.rejected.store(endpoint.rejections().total(), Ordering::Relaxed);
        counters.actors_alive.store(endpoint.alive_actors().len() as u64, Ordering::Relaxed);
    }
}

/// How long the endpoint stays up after the shutdown control for the actors to read it and
/// leave: an actor busy in an evaluation round reads its control only between rounds, and a
/// control sample does not outlive its publisher, so a learner that exits at once can leave a
/// hand-started actor waiting for a learner that is not coming back.
const SHUTDOWN_LINGER: Duration = Duration::from_secs(2);

/// Keeps the services up (chunks and reports drained and dropped) until no actor is left or
/// [`SHUTDOWN_LINGER`] has passed.
fn linger(endpoint: &mut LearnerEndpoint) -> Result<(), String> {
    let deadline = Instant::now() + SHUTDOWN_LINGER;
    while Instant::now() < deadline {
        endpoint.wait(Duration::from_millis(20)).map_err(|e| e.to_string())?;
        while endpoint.try_recv_chunk().map_err(|e| e.to_string())?.is_some() {}
        while endpoint.try_recv_report().map_err(|e| e.to_string())?.is_some() {}
        if endpoint.alive_actors().is_empty() {
            break;
        }
    }
    Ok(())
}

