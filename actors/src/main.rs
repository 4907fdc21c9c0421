//! `actor`: runs MuJoCo environments for the ACR learner.
//!
//! Two modes:
//! - `actor --env NAME --rollout zero|random --episodes N --seed S`: the learner-free check mode.
//!   Runs N episodes of the all-zero or uniform-random policy and prints one JSON line with
//!   `env`, `policy`, `episodes`, `mean_return`, `std_return`, `mean_episode_length` and
//!   `env_steps_per_second` (plus `seed` and every episode's `returns`).
//! - `actor --env NAME -n N --run-id ID --actor-id K`: the learner-connected streaming mode
//!   (issue 6). Not built yet: the binary says so and exits 2.
//!
//! Exit status: 0 on success, 2 on bad arguments or a failed run, with one line
//! `error: a: b: c` on stderr. Logs go to stderr, filtered by `RUST_LOG` (default `info`).

use std::io::IsTerminal;
use std::process::ExitCode;

use actors::envs::{self, TASK_NAMES};
use actors::rollout::{RolloutPolicy, run_rollout};
use anyhow::{Context, bail};
use clap::Parser;
use tracing_subscriber::EnvFilter;

/// Runs MuJoCo environments for the ACR learner, or checks them without one (--rollout).
///
/// Check mode: `actor --env NAME --rollout zero|random --episodes N --seed S` prints one JSON
/// line (env, policy, episodes, seed, mean_return, std_return, mean_episode_length,
/// env_steps_per_second, returns). Streaming mode (`-n`, `--run-id`, `--actor-id`) is not built
/// yet. Exit status 2 on bad arguments or a failed run. Logs go to stderr (RUST_LOG).
#[derive(Debug, Parser)]
#[command(name = "actor", version)]
struct Cli {
    /// The task to run: reacher-vertical, reacher-turn, reacher-push, pusher, striker, thrower,
    /// maze-medium, maze-large or maze-ultra.
    #[arg(long, value_name = "NAME", value_parser = parse_env_name)]
    env: String,

    /// Check mode, no learner needed: run --episodes episodes of the all-zero (`zero`) or
    /// uniform-random (`random`) policy and print one JSON line of statistics. Without this
    /// option the actor streams to a learner (not built yet).
    #[arg(long, value_name = "POLICY")]
    rollout: Option<RolloutPolicy>,

    /// Episodes to run in check mode.
    #[arg(long, value_name = "N", default_value_t = 10, value_parser = clap::value_parser!(u32).range(1..))]
    episodes: u32,

    /// Seed of the run: the first reset of every env and the random policy derive from it, so
    /// the same seed gives the same trajectories bit for bit.
    #[arg(long, value_name = "S", default_value_t = 0)]
    seed: u64,

    /// Environments this actor process steps side by side (streaming mode). Check mode always
    /// uses one.
    #[arg(short = 'n', long = "num-envs", value_name = "N", default_value_t = 1,
          value_parser = clap::value_parser!(u32).range(1..))]
    num_envs: u32,

    /// Identifier of the training run; the learner's services are named after it (streaming
    /// mode).
    #[arg(long, value_name = "ID")]
    run_id: Option<String>,

    /// Index of this actor among the run's actors; it offsets the env seeds (streaming mode).
    #[arg(long, value_name = "N", default_value_t = 0)]
    actor_id: u32,
}

fn parse_env_name(name: &str) -> Result<String, String> {
    envs::spec(name).map(|spec| spec.name).map_err(|e| e.to_string())
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info")))
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .init();
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) if !e.use_stderr() => {
            // --help and --version: print them and succeed.
            let _ = e.print();
            return ExitCode::SUCCESS;
        }
        Err(e) => {
            eprintln!("{}", one_line_clap_error(&e));
            return ExitCode::from(2);
        }
    };
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}

/// Clap's own message on one line, without its usage block: the lines before the first blank
/// one (the first starts with `error:`), joined.
fn one_line_clap_error(e: &clap::Error) -> String {
    let rendered = e.to_string();
    let message: Vec<&str> = rendered
        .lines()
        .map(str::trim)
        .take_while(|l| !l.is_empty() && !l.starts_with("Usage:"))
        .collect();
    let message = if message.is_empty() { "error: bad arguments".to_string() } else { message.join(" ") };
    format!("{message} (see actor --help)")
}

fn run(cli: Cli) -> anyhow::Result<()> {
    let Some(policy) = cli.rollout else {
        bail!(
            "the learner-connected streaming mode (issue 6) is not built yet: use --rollout zero|random \
             to check an env without a learner (envs: {})",
            TASK_NAMES.join(", ")
        );
    };
    tracing::info!(env = %cli.env, policy = policy.name(), episodes = cli.episodes, seed = cli.seed, "rollout");
    let report = run_rollout(&cli.env, policy, cli.episodes, cli.seed)
        .with_context(|| format!("rollout of {} with the {} policy", cli.env, policy.name()))?;
    let line = serde_json::to_string(&report).context("serialising the rollout report")?;
    println!("{line}");
    Ok(())
}
