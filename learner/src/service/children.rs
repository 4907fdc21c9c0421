//! The local actor processes: started as children with the run's id and layout, each in its
//! own process group (so a Ctrl-C at the terminal reaches only the learner, which then stops
//! them through the control service), and reaped when they exit.

use std::path::PathBuf;
use std::process::ExitStatus;

use tokio::process::{Child, Command};

use super::trainer::Trainer;
use crate::config::{LearnerConfig, RepresentationKind};

/// Where the `actor` binary is: the config's `actors.binary`, else next to this executable.
pub fn actor_binary(config: &LearnerConfig) -> anyhow::Result<PathBuf> {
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
    let layout = trainer.layout();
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
        config.td3.exploration_noise.to_string(),
        "--random-scale-min".into(),
        config.schedule.random_scale_min.to_string(),
        "--connect-timeout-s".into(),
        config.actors.connect_timeout_s.to_string(),
    ];
    match (&config.run.representation, &layout.decoder) {
        (RepresentationKind::Identity, _) | (_, protocol::snapshot::DecoderLayout::Identity) => {
            args.extend(["--decoder".into(), "identity".into()]);
        }
        (_, protocol::snapshot::DecoderLayout::Mlp { hidden }) => {
            args.extend(["--decoder".into(), "mlp".into(), "--decoder-hidden".into(), join(hidden)]);
        }
    }
    args
}

/// What to type to start actor `actor_idx` by hand.
pub fn hand_start_hint(config: &LearnerConfig, trainer: &Trainer, actor_idx: u32) -> String {
    format!("actor {}", actor_args(config, trainer, actor_idx).join(" "))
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
