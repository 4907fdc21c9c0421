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
//! - [`children`]: the local actor processes.

pub mod children;
pub mod ingest;
pub mod metrics;
pub mod trainer;

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context;
use protocol::{Dims, RunId};

use crate::config::LearnerConfig;
use children::{ActorChild, actor_args, actor_binary, describe, hand_start_hint, spawn_actor, terminate};
use ingest::Ingest;
use metrics::MetricsWriter;
use trainer::{Summary, Trainer, TrainerIo};

/// Runs one training run to its end: creates the run folder and services, starts the actors,
/// trains, evaluates, stops everything and removes the services. Returns the closing summary.
pub fn run(config: LearnerConfig, run_dir: PathBuf) -> anyhow::Result<Summary> {
    let env = actors::envs::spec(&config.run.env).context("unknown task")?;
    std::fs::create_dir_all(&run_dir)
        .with_context(|| format!("cannot create the run folder {}", run_dir.display()))?;
    let metrics_path = run_dir.join("metrics.jsonl");
    if metrics_path.exists() {
        // A new run never writes over an old one's record.
        anyhow::bail!(
            "the run folder {} already holds a run ({} exists): choose another --run-dir or run.name, or remove it",
            run_dir.display(),
            metrics_path.display()
        );
    }
    let config_path = run_dir.join("config.toml");
    std::fs::write(&config_path, config.to_toml())
        .with_context(|| format!("cannot write {}", config_path.display()))?;
    let metrics = MetricsWriter::open(&metrics_path, config.run.total_env_steps)
        .with_context(|| format!("cannot open {}", metrics_path.display()))?;

    let trainer = Trainer::new(config.clone(), env.clone())?;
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
    let ingest = Ingest::start(endpoint_config, limit, event_tx)?;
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
    };
    let actor_args: Vec<Vec<String>> =
        (0..config.actors.processes).map(|i| actor_args(&config, &trainer, i)).collect();
    let (done_tx, done_rx) = tokio::sync::oneshot::channel();
    let training = std::thread::Builder::new().name("train".into()).spawn(move || {
        let result = trainer.run(io);
        let _ = done_tx.send(());
        result
    })?;

    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
    let supervised = runtime.block_on(supervise(&config, actor_args, stop.clone(), done_rx));
    stop.store(true, Ordering::Relaxed);
    let summary = training.join().map_err(|_| anyhow::anyhow!("the training thread panicked"))?;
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
    }
}

/// The control plane: starts the actors, watches them and the signals, and once training is
/// done waits for the actors to exit (stopping those that do not).
async fn supervise(
    config: &LearnerConfig,
    actor_args: Vec<Vec<String>>,
    stop: Arc<AtomicBool>,
    mut training_done: tokio::sync::oneshot::Receiver<()>,
) -> anyhow::Result<()> {
    use tokio::signal::unix::{SignalKind, signal};
    let mut sigterm = signal(SignalKind::terminate())?;
    let mut sigint = signal(SignalKind::interrupt())?;
    let mut children: Vec<ActorChild> = Vec::new();
    if !actor_args.is_empty() {
        let binary = actor_binary(config)?;
        for (idx, args) in actor_args.iter().enumerate() {
            children.push(spawn_actor(&binary, args, idx as u32)?);
        }
        tracing::info!(actors = children.len(), envs_per_actor = config.actors.envs_per_actor, "actors started");
    }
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
                        for child in &mut children {
                            let _ = child.child.start_kill();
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
                let mut idx = 0;
                while idx < children.len() {
                    match children[idx].child.try_wait() {
                        Ok(None) => idx += 1,
                        result => {
                            let child = children.remove(idx);
                            let how = match result {
                                Ok(Some(status)) => describe(&status),
                                Err(e) => e.to_string(),
                                Ok(None) => unreachable!(),
                            };
                            tracing::error!(actor = child.actor_idx, "actor exited during training ({how})");
                            if children.is_empty() {
                                failure = Some(format!(
                                    "every actor process exited before the run ended (the last: actor {}, {how})",
                                    child.actor_idx
                                ));
                                stop.store(true, Ordering::Relaxed);
                            }
                        }
                    }
                }
            }
        }
    }
    // Training is over and the shutdown control is out: give the actors time to exit.
    let deadline = tokio::time::Instant::now() + Duration::from_secs(10);
    for child in &mut children {
        match tokio::time::timeout_at(deadline, child.child.wait()).await {
            Ok(Ok(status)) if status.success() => {}
            Ok(Ok(status)) => tracing::warn!(actor = child.actor_idx, "actor ended with {}", describe(&status)),
            Ok(Err(e)) => tracing::warn!(actor = child.actor_idx, "cannot wait for actor: {e}"),
            Err(_) => {
                tracing::warn!(actor = child.actor_idx, "actor did not exit after shutdown; sending SIGTERM");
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
