//! The learner service: the edge where processes, threads, files, signals and clocks live.
//!
//! ```text
//!   actor processes ──chunks, reports──▶ ingest thread ──Event──▶ training thread
//!        ▲                               (owns the         ◀─Command─ (replay, ACR, TD3)
//!        └──────weights, control──────── iceoryx2 endpoint)             │ MetricsLine
//!                                                                     metrics thread ─▶ metrics.jsonl
//!   calling thread: tokio control plane (child actors, the Shutdown request)
//! ```
//!
//! [`run`] is the library's entry point. It installs no signal handler and never exits the
//! process: whoever calls it asks it to stop through a [`Shutdown`] handle (the `learner`
//! binary turns SIGINT and SIGTERM into one) and gets a `Result` back.
//!
//! - [`ingest`]: the one owner of the iceoryx2 endpoint.
//! - [`trainer`]: the two stages of ACR-TD3, on its own thread, never waiting on IO; the
//!   run's [`Stage`](stage::Stage).
//! - [`guard`]: the divergence guard (non-finite losses, gradients and parameters refused,
//!   counted, and the run stopped after `schedule.max_refused_in_a_row` in a row).
//! - [`metrics`]: `metrics.jsonl` and the progress line, written by their own thread.
//! - [`children`]: the local actor processes and their supervision (restarts with backoff,
//!   `actors.max_restarts`).
//! - [`checkpoint`]: the run's state in one file, written by its own thread; which checkpoint
//!   `--resume` continues from ([`checkpoint::resume_point`]).
//! - [`shutdown`]: the [`Shutdown`] request (stop cleanly, or force) and the [`Forced`] error.
//! - [`alloc`]: the process-wide allocator setting a training binary makes at start-up.
//! - [`bridge`]: the learner's own Zenoh bridge (`[bridge] listen`), for actors on other hosts.

pub mod alloc;
pub mod bridge;
pub mod checkpoint;
pub mod children;
pub mod export;
pub mod guard;
pub mod ingest;
pub mod memory;
pub mod metrics;
pub mod shutdown;
pub mod stage;
pub mod tensorboard;
pub mod trainer;

pub use shutdown::{Forced, Shutdown};

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc;
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context;
use protocol::exit::BadInput;
use protocol::{Dims, RunId};

use crate::config::LearnerConfig;
use checkpoint::{CheckpointDir, CheckpointWriter};
use children::{Supervision, actor_args, hand_start_hint, supervise};
use ingest::Ingest;
use metrics::MetricsWriter;
use trainer::{Summary, Trainer, TrainerIo};

/// Runs one training run to its end: creates the run folder and services, starts the actors,
/// trains, evaluates, stops everything and removes the services. Returns the closing summary
/// (also written to `summary.json`). With `resume`, continues the run in `run_dir` from its
/// newest usable checkpoint (a run with no checkpoint yet starts over, appending to its
/// metrics; see [`checkpoint::resume_point`]).
///
/// `shutdown` ends the run early: [`Shutdown::stop`] finishes it cleanly (final checkpoint,
/// the summary marked `stopped_early`); [`Shutdown::force`] kills the actors and returns
/// [`Forced`] without waiting for the training thread. A stop asked before the actors start
/// starts none. Blocks the calling thread (it runs the control plane on a tokio runtime of its
/// own), installs no signal handler and never exits the process.
pub fn run(config: LearnerConfig, run_dir: PathBuf, resume: bool, shutdown: Shutdown) -> anyhow::Result<Summary> {
    let env = config.env_spec().context("unknown task").map_err(|e| anyhow::Error::new(BadInput::of(e)))?;
    // Actors that could not start at all (an interpreter without `acr_actor`, a missing
    // binary) are bad input, refused before the run folder is touched.
    children::check_actors_can_start(&config)?;
    // One learner per run folder: taken before anything in it is read or written, so a second
    // learner (or a resume of a live run) is refused at once and touches nothing.
    let _run_lock = if resume && !run_dir.join("metrics.jsonl").is_file() && !run_dir.join("learner.lock").exists() {
        None // resume_point says there is no run, and the refusal leaves nothing behind
    } else {
        std::fs::create_dir_all(&run_dir)
            .with_context(|| format!("cannot create the run folder {}", run_dir.display()))?;
        Some(lock_run_dir(&run_dir)?)
    };
    let metrics_path = run_dir.join("metrics.jsonl");
    let checkpoints = CheckpointDir::new(&run_dir, config.checkpoint.keep as usize);
    let mut trainer = Trainer::new(config.clone(), env.clone())?;
    let resumed = if resume {
        match checkpoint::resume_point(&run_dir, &checkpoints, &config)? {
            Some((path, checkpoint)) => {
                Some(trainer.restore(checkpoint).with_context(|| format!("cannot resume from {}", path.display()))?)
            }
            None => None,
        }
    } else {
        // The folder exists: the lock above made it.
        if metrics_path.exists() {
            // A new run never writes over an old one's record.
            anyhow::bail!(BadInput::new(format!(
                "the run folder {} already holds a run ({} exists): continue it with --resume {}, or choose another --run-dir or run.name, or remove it",
                run_dir.display(),
                metrics_path.display(),
                run_dir.display()
            )));
        }
        None
    };
    let config_path = run_dir.join("config.toml");
    crate::files::write_atomically(&config_path, config.to_toml().as_bytes())?;
    let metrics = MetricsWriter::open(&metrics_path, config.run.total_env_steps, Some(&run_dir.join("tb")))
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
    endpoint_config.description = Some(children::run_description(&config, &trainer).to_bytes());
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
        representation = config.run.representation.as_str(),
        k = trainer.k(),
        latent_dim = trainer.latent_dim(),
        run_dir = %run_dir.display(),
        "learner ready"
    );
    if config.actors.processes == 0 {
        tracing::info!("no local actors (actors.processes = 0); start them by hand, one per terminal: {}", hand_start_hint(&config));
    }

    let stop = Arc::new(AtomicBool::new(shutdown.is_set()));
    // Actors on other hosts: the Zenoh bridge, now that the services exist.
    let bridge = bridge::start(&config, &run_dir, stop.clone())?;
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
        (0..config.actors.processes).map(|i| actor_args(&config, i)).collect();
    let (done_tx, done_rx) = tokio::sync::oneshot::channel();
    let training = std::thread::Builder::new().name("train".into()).spawn(move || {
        let result = trainer.run(io, resumed);
        let _ = done_tx.send(());
        result
    })?;

    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
    let plan = Supervision { launches, restarts: actor_restarts, counters: ingest.counters.clone() };
    let mut supervised = runtime.block_on(supervise(&config, actor_args, plan, shutdown, stop.clone(), done_rx));
    if let Err(e) = supervised {
        if e.is::<Forced>() {
            // At once: the training thread, the checkpoint writer and the services are left as
            // they are (the caller is about to end the process).
            return Err(e);
        }
        supervised = Err(e);
    }
    stop.store(true, Ordering::Relaxed);
    let summary = training.join().map_err(|_| anyhow::anyhow!("the training thread panicked"))?;
    // The final checkpoint is written before the services go.
    writer.close();
    // The actors have been told to shut down by the training thread (or were stopped by
    // `supervise`); only now close the services, so none of them sees a vanished learner.
    ingest.stop();
    if let Some(bridge) = bridge {
        bridge.finish();
    }
    let lost = metrics.close().with_context(|| format!("cannot finish {}", metrics_path.display()))?;
    if lost > 0 {
        tracing::error!(failed_writes = lost, path = %metrics_path.display(), "metrics.jsonl writes of this run failed (lines, or the final sync)");
    }
    supervised?;
    let summary = summary?;
    crate::files::write_atomically(&run_dir.join("summary.json"), serde_json::to_string_pretty(&summary)?.as_bytes())?;
    Ok(summary)
}

/// The exclusive lock of a run folder (`learner.lock`, holding the learner's pid).
fn lock_run_dir(run_dir: &std::path::Path) -> anyhow::Result<crate::files::ExclusiveLock> {
    match crate::files::ExclusiveLock::try_acquire(&run_dir.join("learner.lock"))? {
        Ok(lock) => Ok(lock),
        Err(pid) => anyhow::bail!(BadInput::new(format!(
            "the run folder {} is in use by another learner (pid {pid}, from {}): wait for it to end or stop it; nothing was changed",
            run_dir.display(),
            run_dir.join("learner.lock").display()
        ))),
    }
}
