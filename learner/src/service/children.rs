//! The local actor processes and their supervision: started as children with the run's id and
//! layout, each in its own process group (so a Ctrl-C at the terminal reaches only the learner,
//! which then stops them through the control service), restarted with backoff when they die
//! (up to `actors.max_restarts` each), and reaped when they exit ([`supervise`]).

use std::path::PathBuf;
use std::process::ExitStatus;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use tokio::process::{Child, Command};

use super::shutdown::{Forced, Shutdown};
use super::trainer::Trainer;
use crate::config::LearnerConfig;

/// Where the `actor` binary is: the config's `actors.binary`, else next to this executable. For
/// an external environment (`run.env = "gym:<id>"`), the Python interpreter of `gym.python`,
/// which [`actor_args`] runs as `-m acr_actor`.
pub fn actor_binary(config: &LearnerConfig) -> anyhow::Result<PathBuf> {
    if let Some(gym) = config.gym.as_ref().filter(|_| config.is_gym()) {
        return Ok(gym.python.clone());
    }
    if let Some(path) = &config.actors.binary {
        return Ok(path.clone());
    }
    let exe = std::env::current_exe()?;
    let path = exe.with_file_name("actor");
    if !path.is_file() {
        anyhow::bail!(
            "the actor binary is not next to the learner ({}); build it (`cargo build --bins`) or set actors.binary",
            path.display()
        );
    }
    Ok(path)
}

/// The command line that starts actor `actor_idx` of this run (what a person would type to
/// start it by hand, too: see [`hand_start_hint`]).
pub fn actor_args(config: &LearnerConfig, trainer: &Trainer, actor_idx: u32) -> Vec<String> {
    if config.is_gym() {
        // The Python actor takes the layout and acting settings from the run description.
        return vec![
            "-m".into(),
            "acr_actor".into(),
            "--run-id".into(),
            config.run.name.clone(),
            "--actor-id".into(),
            actor_idx.to_string(),
            "-n".into(),
            config.actors.envs_per_actor.to_string(),
            "--connect-timeout-s".into(),
            config.actors.connect_timeout_s.to_string(),
        ];
    }
    let layout = trainer.layout();
    let (expl_noise, expl_noise_unit) = config.acting_noise();
    let mut args = vec![
        "--env".to_string(),
        config.run.env.clone(),
        "-n".into(),
        config.actors.envs_per_actor.to_string(),
        "--run-id".into(),
        config.run.name.clone(),
        "--actor-id".into(),
        actor_idx.to_string(),
        "--seed".into(),
        config.run.seed.to_string(),
        "--k".into(),
        layout.k.to_string(),
        "--latent-dim".into(),
        layout.latent_dim.to_string(),
        "--policy-hidden".into(),
        join(&layout.policy_hidden),
        "--expl-noise".into(),
        expl_noise.to_string(),
        "--expl-noise-unit".into(),
        expl_noise_unit.name().into(),
        "--random-scale-min".into(),
        config.schedule.random_scale_min.to_string(),
        "--connect-timeout-s".into(),
        config.actors.connect_timeout_s.to_string(),
    ];
    match &layout.decoder {
        protocol::snapshot::DecoderLayout::Identity => {
            args.extend(["--decoder".into(), "identity".into()]);
        }
        protocol::snapshot::DecoderLayout::Mlp { hidden } => {
            args.extend(["--decoder".into(), "mlp".into(), "--decoder-hidden".into(), join(hidden)]);
        }
        protocol::snapshot::DecoderLayout::SeluMlp { hidden } => {
            args.extend(["--decoder".into(), "selu_mlp".into(), "--decoder-hidden".into(), join(hidden)]);
        }
    }
    args
}

/// What to type to start an actor by hand: the task and the number of envs; it joins the run
/// named after its task, or the one `--run-id` names, takes the layout and acting settings
/// from the run description ([`run_description`]) and the lowest free actor id.
pub fn hand_start_hint(config: &LearnerConfig) -> String {
    if config.is_gym() {
        return format!("python -m acr_actor --run-id {} -n {}", config.run.name, config.actors.envs_per_actor);
    }
    let run = if config.run.name == config.run.env { String::new() } else { format!(" --run-id {}", config.run.name) };
    format!("actor --env {} -n {}{run}", config.run.env, config.actors.envs_per_actor)
}

/// What the learner tells hand-started actors (`protocol::describe`): the same layout and
/// acting settings [`actor_args`] passes its own actors.
pub fn run_description(config: &LearnerConfig, trainer: &Trainer) -> protocol::describe::RunDescription {
    let (expl_noise, expl_noise_unit) = config.acting_noise();
    protocol::describe::RunDescription {
        expl_noise,
        expl_noise_unit,
        random_scale_min: config.schedule.random_scale_min as f32,
        seed: config.run.seed,
        connect_timeout_s: config.actors.connect_timeout_s as f64,
        max_episode_steps: config.env_spec().map_or(0, |e| e.max_episode_steps),
        ..protocol::describe::RunDescription::new(&config.run.env, trainer.layout())
    }
}

fn join(widths: &[usize]) -> String {
    widths.iter().map(|w| w.to_string()).collect::<Vec<_>>().join(",")
}

/// One running actor process.
pub struct ActorChild {
    pub actor_idx: u32,
    pub child: Child,
}

/// Starts actor `actor_idx`.
pub fn spawn_actor(binary: &PathBuf, args: &[String], actor_idx: u32) -> anyhow::Result<ActorChild> {
    let child = Command::new(binary)
        .args(args)
        .process_group(0)
        .kill_on_drop(true)
        .spawn()
        .map_err(|e| anyhow::anyhow!("cannot start actor {actor_idx} ({}): {e}", binary.display()))?;
    Ok(ActorChild { actor_idx, child })
}

/// Sends SIGTERM to a child that has not exited yet (tokio's `kill` is SIGKILL only).
pub fn terminate(child: &Child) {
    if let Some(pid) = child.id() {
        // SAFETY: kill(2) with a pid we started and have not reaped; at worst ESRCH.
        unsafe {
            libc_kill(pid as i32, 15);
        }
    }
}

unsafe extern "C" {
    #[link_name = "kill"]
    fn libc_kill(pid: i32, sig: i32) -> i32;
}

/// Human-readable exit status.
pub fn describe(status: &ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (status.code(), status.signal()) {
        (Some(code), _) => format!("exit status {code}"),
        (None, Some(signal)) => format!("killed by signal {signal}"),
        _ => "unknown exit".into(),
    }
}

/// What the supervisor needs to restart actors with fresh seed streams and count restarts.
pub struct Supervision {
    /// Learner processes of this run so far, this one included.
    pub launches: u64,
    /// Actor restarts over the run (shared with the training thread's metrics).
    pub restarts: Arc<AtomicU64>,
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

/// The control plane: starts the actors, watches them and `shutdown`, restarts actors that
/// die (with backoff, up to `actors.max_restarts` each), and once training is done waits for
/// the actors to exit (stopping those that do not).
///
/// A stop asked of `shutdown` raises `stop` (the training thread finishes the run); a forced
/// end kills the actors and returns [`Forced`] at once, in any phase. It installs no signal
/// handler (the learner binary does, and turns signals into `shutdown` requests). An actor
/// that dies after its last restart raises `stop` too, and makes the result an error.
pub async fn supervise(
    config: &LearnerConfig,
    actor_args: Vec<Vec<String>>,
    plan: Supervision,
    shutdown: Shutdown,
    stop: Arc<AtomicBool>,
    mut training_done: tokio::sync::oneshot::Receiver<()>,
) -> anyhow::Result<()> {
    let forced = shutdown.forced();
    tokio::pin!(forced);
    let stopped = shutdown.stopped();
    tokio::pin!(stopped);
    let mut stop_seen = false;
    let mut slots: Vec<Slot> = Vec::new();
    // Asked to stop before the actors were started (during set-up): start none.
    let binary = if actor_args.is_empty() || shutdown.is_set() { None } else { Some(actor_binary(config)?) };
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
            _ = &mut forced => {
                // Forced: the training thread may be deep in a long update; do not wait for
                // it. The run's services are cleaned up as a dead node's by the next learner
                // of the same run.
                kill_all(&mut slots);
                return Err(Forced.into());
            }
            _ = &mut stopped, if !stop_seen => {
                stop_seen = true;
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
    // Training is over and the shutdown control is out: give the actors time to exit (a
    // forced end still ends it at once).
    tokio::select! {
        _ = reap(&mut slots) => {}
        _ = &mut forced => {
            kill_all(&mut slots);
            return Err(Forced.into());
        }
    }
    match failure {
        Some(failure) => anyhow::bail!(failure),
        None => Ok(()),
    }
}

/// Waits for every actor to exit, up to 10 s for all of them; sends SIGTERM (then SIGKILL after
/// 3 s) to one that does not.
async fn reap(slots: &mut [Slot]) {
    let deadline = tokio::time::Instant::now() + Duration::from_secs(10);
    for slot in slots {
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
}

/// Sends SIGKILL to every actor still running, without waiting.
fn kill_all(slots: &mut [Slot]) {
    for slot in slots {
        if let Some(child) = &mut slot.child {
            let _ = child.child.start_kill();
        }
    }
}
