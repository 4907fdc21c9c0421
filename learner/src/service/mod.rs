//! The learner service: the edge where processes, threads, files, signals and clocks live.
//!
//! ```text
//!   actor processes ──chunks, reports──▶ ingest thread ──Event──▶ training thread
//!        ▲                               (owns the         ◀─Command─ (replay, ACR, TD3)
//!        └──────weights, control──────── iceoryx2 endpoint)             │ MetricsLine
//!                                                                     metrics thread ─▶ metrics.jsonl
//!   main thread: tokio control plane (signals, child actors, shutdown)
//! ```
//!
//! - [`ingest`]: the one owner of the iceoryx2 endpoint.
//! - [`trainer`]: the two stages of ACR-TD3, on its own thread, never waiting on IO.
//! - [`metrics`]: `metrics.jsonl` and the progress line, written by their own thread.
//! - [`children`]: the local actor processes, restarted when they die.
//! - [`checkpoint`]: the run's state in one file, written by its own thread; `--resume`.
//! - [`alloc`]: the process-wide allocator setting a training binary makes at start-up.

pub mod alloc;
pub mod checkpoint;
pub mod children;
pub mod ingest;
pub mod metrics;
pub mod trainer;

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc;
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context;
use protocol::{Dims, RunId};

use crate::config::LearnerConfig;
use checkpoint::{CheckpointDir, CheckpointWriter};
use children::{ActorChild, actor_args, actor_binary, describe, hand_start_hint, spawn_actor, terminate};
use ingest::Ingest;
use metrics::MetricsWriter;
use trainer::{Summary, Trainer, TrainerIo};

/// Runs one training run to its end: creates the run folder and services, starts the actors,
/// trains, evaluates, stops everything and removes the services. Returns the closing summary.
/// With `resume`, continues the run in `run_dir` from its newest usable checkpoint (a run
/// with no checkpoint yet starts over, appending to its metrics).
pub fn run(config: LearnerConfig, run_dir: PathBuf, resume: bool) -> anyhow::Result<Summary> {
    let env = protocol::tasks::spec(&config.run.env).context("unknown task")?;
    let metrics_path = run_dir.join("metrics.jsonl");
    let checkpoints = CheckpointDir::new(&run_dir, config.checkpoint.keep as usize);
    let mut trainer = Trainer::new(config.clone(), env.clone())?;
    let resumed = if resume {
        if !metrics_path.is_file() {
            anyhow::bail!(
                "nothing to resume in {}: it holds no run ({} is missing); start a new run without --resume",
                run_dir.display(),
                metrics_path.display()
            );
        }
        let outcome = checkpoints
            .load_latest()
            .with_context(|| format!("cannot list the checkpoints in {}", checkpoints.path().display()))?;
        match outcome.found {
            Some((path, checkpoint)) => {
                let theirs = LearnerConfig::from_toml(&checkpoint.config, &[], &path)
                    .with_context(|| format!("the config stored in checkpoint {}", path.display()))?;
                if let Some((field, in_checkpoint, in_config)) = theirs.resume_mismatch(&config) {
                    anyhow::bail!(
                        "cannot resume from {}: `{field}` is {in_checkpoint} in the checkpoint but {in_config} in the config \
                         (a resumed run keeps its task, sizes and hyperparameters; only [actors], [checkpoint], \
                         run.total_env_steps and schedule.metrics_interval_s may change)",
                        path.display()
                    );
                }
                let m = &checkpoint.meta;
                if m.complete && m.env_steps >= config.run.total_env_steps {
                    anyhow::bail!(
                        "the run in {} is already complete ({} of run.total_env_steps = {} environment steps); \
                         raise run.total_env_steps (e.g. --set run.total_env_steps=…) to continue it",
                        run_dir.display(),
                        m.env_steps,
                        config.run.total_env_steps
                    );
                }
                tracing::info!(
                    checkpoint = %path.display(), env_steps = m.env_steps, updates = m.updates,
                    replay_size = m.replay_size, random_replay_size = m.random_replay_size,
                    stage1_done = m.stage1_done, refused_newer = outcome.refused.len(), "resuming"
                );
                Some(trainer.restore(checkpoint).with_context(|| format!("cannot resume from {}", path.display()))?)
            }
            None if !outcome.refused.is_empty() => {
                let reasons: Vec<String> = outcome.refused.iter().map(|e| e.to_string()).collect();
                anyhow::bail!(
                    "no usable checkpoint in {} ({} refused: {}); nothing was changed",
                    checkpoints.path().display(),
                    reasons.len(),
                    reasons.join("; ")
                );
            }
            None => {
                tracing::warn!(
                    "no checkpoint in {} (the run was stopped before the end of stage 1's collection): the run starts over, appending to {}",
                    checkpoints.path().display(),
                    metrics_path.display()
                );
                None
            }
        }
    } else {
        std::fs::create_dir_all(&run_dir)
            .with_context(|| format!("cannot create the run folder {}", run_dir.display()))?;
        if metrics_path.exists() {
            // A new run never writes over an old one's record.
            anyhow::bail!(
                "the run folder {} already holds a run ({} exists): continue it with --resume {}, or choose another --run-dir or run.name, or remove it",
                run_dir.display(),
                metrics_path.display(),
                run_dir.display()
            );
        }
        None
    };
    let config_path = run_dir.join("config.toml");
    std::fs::write(&config_path, config.to_toml())
        .with_context(|| format!("cannot write {}", config_path.display()))?;
    let metrics = MetricsWriter::open(&metrics_path, config.run.total_env_steps)
        .with_context(|| format!("cannot open {}", metrics_path.display()))?;
    let writer = CheckpointWriter::start(checkpoints.clone()).context("cannot start the checkpoint writer")?;
    let launches = resumed.as_ref().map_or(1, |r| r.meta.launches + 1);
    let actor_restarts = Arc::new(AtomicU64::new(resumed.as_ref().map_or(0, |r| r.meta.actor_restarts)));
    let policy_steps = resumed.as_ref().map_or(0, |r| r.meta.stage2_env_steps);

    let run_id = RunId::new(config.run.name.clone()).context("run.name is not a valid run id")?;
    let dims = Dims::new(
        env.obs_dim as u32,
        env.act_dim as u32,
        trainer.latent_dim() as u32,
        trainer.k() as u32,
    )?;
    let mut endpoint_config = protocol::LearnerConfig::new(run_id.clone(), dims);
    endpoint_config.max_weights_len = trainer.layout().len();
    endpoint_config.max_actors = (config.actors.processes as usize).max(16);
    let (event_tx, event_rx) = mpsc::channel();
    let limit = ingest::FlowLimit {
        replay_ratio: config.schedule.replay_ratio,
        max_lead_steps: config.schedule.max_lead_steps,
    };
    // A resumed run's services may still be held by the actors of the learner it replaces,
    // until they notice it is gone (actors.connect_timeout_s).
    let create_wait = if resume { Duration::from_secs(config.actors.connect_timeout_s + 10) } else { Duration::ZERO };
    let ingest = Ingest::start(endpoint_config, limit, policy_steps, create_wait, event_tx)?;
    tracing::info!(
        run_id = %run_id,
        env = %env.name,
        representation = trainer_name(&config),
        k = trainer.k(),
        latent_dim = trainer.latent_dim(),
        run_dir = %run_dir.display(),
        "learner ready"
    );
    if config.actors.processes == 0 {
        tracing::info!("no local actors (actors.processes = 0); start them by hand, e.g.: {}", hand_start_hint(&config, &trainer, 0));
    }

    let stop = Arc::new(AtomicBool::new(false));
    let io = TrainerIo {
        events: event_rx,
        commands: ingest.commands.clone(),
        metrics: metrics.sender(),
        counters: ingest.counters.clone(),
        stop: stop.clone(),
        checkpoints: Some(writer.sender()),
        actor_restarts: actor_restarts.clone(),
        launches,
    };
    let actor_args: Vec<Vec<String>> =
        (0..config.actors.processes).map(|i| actor_args(&config, &trainer, i)).collect();
    let (done_tx, done_rx) = tokio::sync::oneshot::channel();
    let training = std::thread::Builder::new().name("train".into()).spawn(move || {
        let result = trainer.run(io, resumed);
        let _ = done_tx.send(());
        result
    })?;

    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
    let plan = Supervision { launches, restarts: actor_restarts };
    let supervised = runtime.block_on(supervise(&config, actor_args, plan, stop.clone(), done_rx));
    stop.store(true, Ordering::Relaxed);
    let summary = training.join().map_err(|_| anyhow::anyhow!("the training thread panicked"))?;
    // The final checkpoint is written before the services go.
    writer.close();
    // The actors have been told to shut down by the training thread (or were stopped by
    // `supervise`); only now close the services, so none of them sees a vanished learner.
    ingest.stop();
    metrics.close().with_context(|| format!("cannot finish {}", metrics_path.display()))?;
    supervised?;
    let summary = summary?;
    std::fs::write(run_dir.join("summary.json"), serde_json::to_string_pretty(&summary)?)?;
    Ok(summary)
}

fn trainer_name(config: &LearnerConfig) -> &'static str {
    match config.run.representation {
        crate::config::RepresentationKind::Acr => "acr",
        crate::config::RepresentationKind::Identity => "identity",
        crate::config::RepresentationKind::Chunks => "chunks",
    }
}

/// What the supervisor needs to restart actors with fresh seed streams and count restarts.
struct Supervision {
    /// Learner processes of this run so far, this one included.
    launches: u64,
    /// Actor restarts over the run (shared with the training thread's metrics).
    restarts: Arc<AtomicU64>,
}

/// The longest backoff before an actor is restarted.
const MAX_BACKOFF: Duration = Duration::from_secs(30);
/// An actor that ran this long before dying restarts after the base backoff again.
const HEALTHY_AFTER: Duration = Duration::from_secs(60);

/// One local actor: its process (none while it waits to be restarted) and its deaths.
struct Slot {
    idx: u32,
    child: Option<ActorChild>,
    started: tokio::time::Instant,
    /// When to start it again, after a death.
    restart_at: Option<tokio::time::Instant>,
    /// Restarts of this actor by this learner process.
    restarts: u32,
    /// Deaths in a row, each within [`HEALTHY_AFTER`] of its start (drives the backoff).
    quick_deaths: u32,
}

/// The seed-stream incarnation of actor starts: 0 for the first start of a fresh run (the
/// seeds of `--seed` as they are), another value for every restart and every resumed launch.
fn incarnation(launches: u64, restarts: u32) -> u64 {
    ((launches - 1) << 32) | restarts as u64
}

/// Starts actor `idx` with the supervised-only options: a fresh seed stream per incarnation,
/// and no waiting for a lost learner (a learner that dies takes its own actors with it).
fn start_slot(binary: &PathBuf, args: &[String], idx: u32, incarnation: u64) -> anyhow::Result<ActorChild> {
    let mut args = args.to_vec();
    args.extend(["--incarnation".to_string(), incarnation.to_string(), "--reconnect-timeout-s".into(), "0".into()]);
    let child = spawn_actor(binary, &args, idx)?;
    tracing::info!(actor = idx, pid = child.child.id().unwrap_or(0), incarnation, "actor started");
    Ok(child)
}

/// The control plane: starts the actors, watches them and the signals, restarts actors that
/// die (with backoff, up to `actors.max_restarts` each), and once training is done waits for
/// the actors to exit (stopping those that do not).
async fn supervise(
    config: &LearnerConfig,
    actor_args: Vec<Vec<String>>,
    plan: Supervision,
    stop: Arc<AtomicBool>,
    mut training_done: tokio::sync::oneshot::Receiver<()>,
) -> anyhow::Result<()> {
    use tokio::signal::unix::{SignalKind, signal};
    let mut sigterm = signal(SignalKind::terminate())?;
    let mut sigint = signal(SignalKind::interrupt())?;
    let mut slots: Vec<Slot> = Vec::new();
    let binary = if actor_args.is_empty() { None } else { Some(actor_binary(config)?) };
    if let Some(binary) = &binary {
        for (idx, args) in actor_args.iter().enumerate() {
            let idx = idx as u32;
            let child = start_slot(binary, args, idx, incarnation(plan.launches, 0))?;
            let started = tokio::time::Instant::now();
            slots.push(Slot { idx, child: Some(child), started, restart_at: None, restarts: 0, quick_deaths: 0 });
        }
        tracing::info!(actors = slots.len(), envs_per_actor = config.actors.envs_per_actor, "actors started");
    }
    let max_restarts = config.actors.max_restarts;
    let base_backoff = Duration::from_secs_f64(config.actors.restart_backoff_s);
    let mut failure: Option<String> = None;
    // Children are polled rather than awaited: cheap at this rate, and it keeps them in one
    // plain Vec that the loop can change.
    let mut poll = tokio::time::interval(Duration::from_millis(200));
    loop {
        tokio::select! {
            _ = &mut training_done => break,
            _ = sigint.recv() => {
                tracing::warn!("interrupted: finishing the run (Ctrl-C again to force)");
                stop.store(true, Ordering::Relaxed);
                tokio::select! {
                    _ = &mut training_done => break,
                    _ = sigint.recv() => {
                        // Forced: the training thread may be deep in a long update; do not
                        // wait for it. The run's services are cleaned up as a dead node's by
                        // the next learner of the same run.
                        for slot in &mut slots {
                            if let Some(child) = &mut slot.child {
                                let _ = child.child.start_kill();
                            }
                        }
                        eprintln!("error: interrupted twice: stopped without a clean shutdown");
                        std::process::exit(130);
                    }
                }
            }
            _ = sigterm.recv() => {
                tracing::warn!("terminated: finishing the run");
                stop.store(true, Ordering::Relaxed);
            }
            _ = poll.tick() => {
                let now = tokio::time::Instant::now();
                let stopping = stop.load(Ordering::Relaxed);
                for slot in &mut slots {
                    if let Some(child) = &mut slot.child {
                        let how = match child.child.try_wait() {
                            Ok(None) => continue,
                            Ok(Some(status)) => describe(&status),
                            Err(e) => e.to_string(),
                        };
                        slot.child = None;
                        if stopping {
                            tracing::info!(actor = slot.idx, "actor exited while the run stops ({how})");
                            continue;
                        }
                        // Whatever it was sending when it died never arrived whole: a chunk
                        // reaches the learner only once it is completely written.
                        if slot.restarts >= max_restarts {
                            failure = Some(format!(
                                "actor {} died and had been restarted {} times already (actors.max_restarts = {max_restarts}); the last death: {how}: stopping the run",
                                slot.idx,
                                slot.restarts
                            ));
                            tracing::error!("{}", failure.as_deref().unwrap_or_default());
                            stop.store(true, Ordering::Relaxed);
                            continue;
                        }
                        let lived = now.duration_since(slot.started);
                        slot.quick_deaths = if lived < HEALTHY_AFTER { slot.quick_deaths + 1 } else { 1 };
                        let backoff = base_backoff.saturating_mul(1 << (slot.quick_deaths - 1).min(16)).min(MAX_BACKOFF);
                        tracing::warn!(
                            actor = slot.idx,
                            "actor died after {:.1}s ({how}); restarting it in {:.1}s (restart {} of at most {max_restarts})",
                            lived.as_secs_f64(),
                            backoff.as_secs_f64(),
                            slot.restarts + 1
                        );
                        slot.restart_at = Some(now + backoff);
                    } else if let Some(at) = slot.restart_at {
                        if stopping {
                            slot.restart_at = None;
                        } else if now >= at {
                            slot.restart_at = None;
                            slot.restarts += 1;
                            plan.restarts.fetch_add(1, Ordering::Relaxed);
                            let binary = binary.as_ref().expect("slots exist only with a binary");
                            match start_slot(binary, &actor_args[slot.idx as usize], slot.idx, incarnation(plan.launches, slot.restarts)) {
                                Ok(child) => {
                                    slot.child = Some(child);
                                    slot.started = now;
                                }
                                Err(e) => {
                                    failure = Some(format!("cannot restart actor {}: {e:#}", slot.idx));
                                    stop.store(true, Ordering::Relaxed);
                                }
                            }
                        }
                    }
                }
            }
        }
    }
    // Training is over and the shutdown control is out: give the actors time to exit.
    let deadline = tokio::time::Instant::now() + Duration::from_secs(10);
    for slot in &mut slots {
        let Some(child) = &mut slot.child else { continue };
        match tokio::time::timeout_at(deadline, child.child.wait()).await {
            Ok(Ok(status)) if status.success() => {}
            Ok(Ok(status)) => tracing::warn!(actor = slot.idx, "actor ended with {}", describe(&status)),
            Ok(Err(e)) => tracing::warn!(actor = slot.idx, "cannot wait for actor: {e}"),
            Err(_) => {
                tracing::warn!(actor = slot.idx, "actor did not exit after shutdown; sending SIGTERM");
                terminate(&child.child);
                if tokio::time::timeout(Duration::from_secs(3), child.child.wait()).await.is_err() {
                    let _ = child.child.kill().await;
                }
            }
        }
    }
    match failure {
        Some(failure) => anyhow::bail!(failure),
        None => Ok(()),
    }
}
