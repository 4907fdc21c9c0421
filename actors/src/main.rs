//! `actor`: runs MuJoCo environments for the ACR learner.
//!
//! Two modes:
//! - `actor --env NAME --rollout zero|random --episodes N --seed S`: the learner-free check mode.
//!   Runs N episodes of the all-zero or uniform-random policy and prints one JSON line with
//!   `env`, `policy`, `episodes`, `mean_return`, `std_return`, `mean_episode_length` and
//!   `env_steps_per_second` (plus `seed`, every episode's `returns` and `lengths`).
//!   `actor --env NAME --policy FILE --episodes N --seed S` does the same with the deterministic
//!   policy of a `learner export` file (`policy` = `file`); `--record OUT` also writes the
//!   episodes' states for `python -m acr_actor render`.
//! - `actor --env NAME -n N [--run-id ID] [--actor-id K] [--seed S] [--k K] [--latent-dim L]
//!   [--policy-hidden 256,256] [--decoder mlp|selu_mlp|identity] [--decoder-hidden 256,256]
//!   [--expl-noise 0.1] [--expl-noise-unit b|one] [--connect-timeout-s 30] [--reconnect-timeout-s 600] [--incarnation 0]`:
//!   the learner-connected streaming mode (issue 6, [`actors::actor`]). The run defaults to
//!   the one named after the task; the layout and acting options default to the run's, from
//!   the learner's run description (`protocol::describe`), and given ones are checked
//!   against it. Exits 0 on the
//!   learner's shutdown or on SIGINT/SIGTERM; waits for a lost learner to come back.
//!
//! Exit status (`protocol::exit`): 0 on success or a clean stop; 2 on bad input (arguments, a
//! policy file that is not one, options that do not fit the run); 1 on a failed run (in
//! streaming mode also: no learner answered, or the learner gone past --reconnect-timeout-s),
//! with one line `error: a: b: c` on stderr. Logs go to stderr, filtered by `RUST_LOG` (default `info`).

use std::process::ExitCode;

use actors::actor::{self, ActorOptions, ActorPlan, DecoderKind, parse_widths};
use actors::envs;
use actors::rollout::{RolloutPolicy, record_policy_file, run_rollout};
use anyhow::{Context, bail};
use clap::Parser;
use tracing_subscriber::EnvFilter;
use protocol::exit::BadInput;
use protocol::snapshot::{Activation, DecoderInput, DecoderLayout, Hidden, PolicyLayout, hidden_layers};

/// Runs MuJoCo environments for the ACR learner, or checks them without one (--rollout).
///
/// Check mode: `actor --env NAME --rollout zero|random --episodes N --seed S` prints one JSON
/// line (env, policy, episodes, seed, mean_return, std_return, mean_episode_length,
/// env_steps_per_second, returns). Streaming mode (without --rollout; --run-id defaults to the task) connects to
/// the learner of the run and acts as its control says until shutdown or SIGINT/SIGTERM. Exit
/// status 2 on bad input (arguments, files, options the run refuses), 1 on a failed run (no
/// learner answered, the learner gone). Logs go to stderr (RUST_LOG).
#[derive(Debug, Parser)]
#[command(name = "actor", version)]
struct Cli {
    /// The task to run: reacher-vertical, reacher-turn, reacher-push, pusher, striker, thrower,
    /// maze-medium, maze-large or maze-ultra.
    #[arg(long, value_name = "NAME", value_parser = parse_env_name)]
    env: String,

    /// Check mode, no learner needed: run --episodes episodes of the all-zero (`zero`) or
    /// uniform-random (`random`) policy and print one JSON line of statistics. Without this
    /// option the actor streams to the learner of --run-id.
    #[arg(long, value_name = "POLICY", conflicts_with = "policy")]
    rollout: Option<RolloutPolicy>,

    /// Check mode with a trained policy: run --episodes episodes of the deterministic policy in
    /// FILE (a `learner export` safetensors file; no exploration noise, chunks run open-loop)
    /// and print the same JSON line as --rollout, with `policy` = `file`. `learner eval` runs
    /// this.
    #[arg(long, value_name = "FILE")]
    policy: Option<std::path::PathBuf>,

    /// With --policy: also write the episodes' states (the model and qpos per env step) to
    /// OUT as JSON, for `python -m acr_actor render OUT -o video.gif` (`learner eval --video`).
    #[arg(long, value_name = "OUT", requires = "policy")]
    record: Option<std::path::PathBuf>,

    /// Episodes to run in check mode.
    #[arg(long, value_name = "N", default_value_t = 10, value_parser = clap::value_parser!(u32).range(1..))]
    episodes: u32,

    /// Seed of the run: the first reset of every env and the random policy derive from it, so
    /// the same seed gives the same trajectories bit for bit.
    /// Default: 0 in check mode; in streaming mode the run's seed (from the learner).
    #[arg(long, value_name = "S")]
    seed: Option<u64>,

    /// Environments this actor process steps side by side (streaming mode). Check mode always
    /// uses one.
    #[arg(short = 'n', long = "num-envs", value_name = "N", default_value_t = 1,
          value_parser = clap::value_parser!(u32).range(1..))]
    num_envs: u32,

    /// Identifier of the training run; the learner's services are named after it (streaming
    /// mode). Default: the task's name, which is what deploy/configs/<task>.toml names its run.
    #[arg(long, value_name = "ID")]
    run_id: Option<String>,

    /// Index of this actor among the run's actors; it offsets the env seeds (streaming mode).
    /// Default: the lowest one no running actor of the run has. One that a running actor has
    /// is refused.
    #[arg(long, value_name = "N")]
    actor_id: Option<u32>,

    /// Chunk length k (streaming mode). Default: the run's (from the learner's run description;
    /// given, it is checked against it), as for every layout option below.
    #[arg(long, value_name = "K", value_parser = clap::value_parser!(u32).range(1..))]
    k: Option<u32>,

    /// Dimension of the latent action z (streaming mode).
    #[arg(long, value_name = "L", value_parser = clap::value_parser!(u32).range(1..))]
    latent_dim: Option<u32>,

    /// Hidden layers of the latent policy, as in the learner's snapshot: widths, each ReLU
    /// unless written `400:selu` (or `elu`, `tanh`), `64:ln+relu` with a layer norm
    /// (streaming mode).
    #[arg(long, value_name = "W,W", value_parser = parse_widths)]
    policy_hidden: Option<Widths>,

    /// The chunk decoder: `mlp` (ACR), `selu_mlp` (DynE) or `identity` (plain TD3 on raw
    /// actions: k 1, latent_dim = act_dim) (streaming mode).
    #[arg(long, value_name = "KIND")]
    decoder: Option<DecoderKind>,

    /// Hidden layers of the decoder MLP, spelt as --policy-hidden's (streaming mode).
    #[arg(long, value_name = "W,W", value_parser = parse_widths)]
    decoder_hidden: Option<Widths>,

    /// Exploration noise σ_expl, in units of --expl-noise-unit (streaming mode). Default: the
    /// run's, as for the two options below.
    #[arg(long, value_name = "SIGMA")]
    expl_noise: Option<f32>,

    /// What σ_expl is relative to: `b`, the latent bound (docs/acr.md), or `one`, absolute in the
    /// policy's (standardised) coordinates (streaming mode).
    #[arg(long, value_name = "UNIT")]
    expl_noise_unit: Option<protocol::snapshot::NoiseUnit>,

    /// Stage 1's random chunks: each shrunk towards the action box's centre by a factor
    /// log-uniform in [MIN, 1]. 1: the uniform random policy (the paper's).
    #[arg(long, value_name = "MIN")]
    random_scale_min: Option<f32>,

    /// Seconds to wait for the learner's services, and for a vanished learner to come back,
    /// before exiting with an error (streaming mode). Default: the run's
    /// (`actors.connect_timeout_s`, from the learner's run description), and 30 while waiting
    /// for that description.
    #[arg(long, value_name = "SECONDS")]
    connect_timeout_s: Option<f64>,

    /// Once the learner has been gone for --connect-timeout-s: seconds to wait for a learner
    /// of the same run to come back (`learner --resume`) and carry on with it. 0 exits with
    /// an error at once (the learner's own child actors run so).
    #[arg(long, value_name = "SECONDS", default_value_t = 600.0)]
    reconnect_timeout_s: f64,

    /// Which life of this actor this is: 0 for the first start; the learner counts restarts and
    /// resumed launches here so that each gets fresh seed streams (see actors::actor::seeds).
    #[arg(long, value_name = "N", default_value_t = 0)]
    incarnation: u64,
}

/// Hidden layers, one option value (`256,256`, `400:selu,300:selu`): an alias so that clap
/// does not read a `Vec` as a repeated option.
type Widths = Vec<Hidden>;

/// The decoder `--decoder` and `--decoder-hidden` name, over the run's: the run's when neither
/// is given; `selu_mlp` makes every hidden layer SeLU (DynE's decoder, the first spelling).
fn decoder_option(kind: Option<DecoderKind>, hidden: Option<Widths>, run: &DecoderLayout) -> DecoderLayout {
    let (run_input, run_hidden) = match run {
        DecoderLayout::Identity => (DecoderInput::Latent, None),
        DecoderLayout::Mlp { input, hidden } => (*input, Some(hidden.clone())),
    };
    match kind {
        None if hidden.is_none() => run.clone(),
        Some(DecoderKind::Identity) => DecoderLayout::Identity,
        _ => {
            let mut hidden = hidden.or(run_hidden).unwrap_or_else(|| hidden_layers(&[256, 256], Activation::Relu));
            if kind == Some(DecoderKind::SeluMlp) {
                hidden.iter_mut().for_each(|h| h.activation = Activation::Selu);
            }
            DecoderLayout::Mlp { input: run_input, hidden }
        }
    }
}

fn parse_env_name(name: &str) -> Result<String, String> {
    envs::spec(name).map(|spec| spec.name).map_err(|e| e.to_string())
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info")))
        .with_writer(std::io::stderr)
        .with_ansi(protocol::terminal::log_in_colour())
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
            {
            let bad_input = e.downcast_ref::<BadInput>().is_some()
                || e.downcast_ref::<actor::ActorError>().is_some_and(actor::ActorError::is_bad_input)
                || e.chain().any(protocol::exit::is_bad_input);
            ExitCode::from(protocol::exit::status(bad_input))
        }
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
    if let Some(path) = &cli.policy {
        let what = path.display().to_string();
        let bytes = std::fs::read(path).with_context(|| format!("cannot read the policy file {what}")).context(BadInput::new("--policy"))?;
        let file = protocol::policy_file::PolicyFile::from_bytes(&bytes, &what).context(BadInput::new("--policy"))?;
        if let Some(task) = file.meta.get("task").filter(|t| **t != cli.env) {
            bail!(BadInput::new(format!("the policy file {what} was exported from a run on {task}, not {}", cli.env)));
        }
        let seed = cli.seed.unwrap_or(0);
        tracing::info!(env = %cli.env, policy = %what, episodes = cli.episodes, seed, "evaluation");
        let (report, recording) = record_policy_file(&cli.env, &file, cli.episodes, seed, cli.record.is_some())
            .with_context(|| format!("evaluation of {what} on {}", cli.env))?;
        if let (Some(out), Some(recording)) = (&cli.record, recording) {
            let text = serde_json::to_vec(&recording).context("serialising the recording")?;
            std::fs::write(out, text).with_context(|| format!("cannot write the recording {}", out.display()))?;
        }
        println!("{}", serde_json::to_string(&report).context("serialising the evaluation report")?);
        return Ok(());
    }
    let Some(policy) = cli.rollout else {
        return run_streaming(cli);
    };
    let seed = cli.seed.unwrap_or(0);
    tracing::info!(env = %cli.env, policy = policy.name(), episodes = cli.episodes, seed, "rollout");
    let report = run_rollout(&cli.env, policy, cli.episodes, seed)
        .with_context(|| format!("rollout of {} with the {} policy", cli.env, policy.name()))?;
    let line = serde_json::to_string(&report).context("serialising the rollout report")?;
    println!("{line}");
    Ok(())
}

/// The learner-connected mode: resolve the options, install the signal flag, run the loop.
fn run_streaming(cli: Cli) -> anyhow::Result<()> {
    // Without --run-id: the run named after the task (deploy/configs/<task>.toml's run.name).
    let run_id = protocol::RunId::new(cli.run_id.as_deref().unwrap_or(&cli.env)).context(BadInput::new("--run-id"))?;
    if let Some(t) = cli.connect_timeout_s
        && !(t.is_finite() && t > 0.0 && t <= 86_400.0)
    {
        bail!(BadInput::new(format!("invalid --connect-timeout-s: expected seconds in (0, 86400], found {t}")));
    }
    if !(cli.reconnect_timeout_s.is_finite() && (0.0..=86_400.0).contains(&cli.reconnect_timeout_s)) {
        bail!(BadInput::new(format!(
            "invalid --reconnect-timeout-s: expected seconds in [0, 86400], found {}",
            cli.reconnect_timeout_s
        )));
    }
    let connect_timeout = std::time::Duration::from_secs_f64(cli.connect_timeout_s.unwrap_or(30.0));
    // The layout and acting settings come from the learner; given ones are checked.
    let desc = protocol::describe::read_run_description(&run_id, connect_timeout)
        .map_err(|e| anyhow::anyhow!("{e}"))
        .with_context(|| format!("joining run {run_id}"))?;
    if desc.env != cli.env {
        bail!(BadInput::new(format!(
            "run {run_id} trains on {}, not {}: pass --env {} (or the --run-id of a run on {})",
            desc.env, cli.env, desc.env, cli.env
        )));
    }
    let seed = cli.seed.unwrap_or(desc.seed);
    let actor_id = match cli.actor_id {
        Some(id) => protocol::ActorId(id),
        None => {
            let id = protocol::actor::free_actor_id(&run_id).context("finding a free actor id")?;
            tracing::info!(actor_id = id.0, "no --actor-id: taking the lowest free one");
            id
        }
    };
    let mut options = ActorOptions::new(
        &cli.env,
        cli.num_envs as usize,
        run_id.clone(),
        actor_id,
        actor::seeds::incarnation_seed(seed, cli.incarnation),
    );
    options.reconnect_timeout = std::time::Duration::from_secs_f64(cli.reconnect_timeout_s);
    options.k = Some(cli.k.map_or(desc.k, |k| k as usize));
    options.latent_dim = Some(cli.latent_dim.map_or(desc.latent_dim, |l| l as usize));
    // The run's policy head and decoder input are taken as they are; widths and activations
    // given on the command line are checked against the run's (below).
    options.policy = match cli.policy_hidden {
        Some(hidden) => PolicyLayout { head: desc.policy.head, hidden },
        None => desc.policy.clone(),
    };
    options.decoder = decoder_option(cli.decoder, cli.decoder_hidden, &desc.decoder);
    options.expl_noise = cli.expl_noise.unwrap_or(desc.expl_noise);
    options.expl_noise_unit = cli.expl_noise_unit.unwrap_or(desc.expl_noise_unit);
    options.random_scale_min = cli.random_scale_min.unwrap_or(desc.random_scale_min);
    options.connect_timeout = match cli.connect_timeout_s {
        Some(_) => connect_timeout,
        None => std::time::Duration::from_secs_f64(desc.connect_timeout_s),
    };
    let plan = ActorPlan::new(options).context(BadInput::new(format!("actor options for {}", cli.env)))?;
    if plan.layout.layout_id() != desc.layout_id {
        bail!(BadInput::new(format!(
            "the layout options given differ from run {run_id}'s ({}): leave them out to take the run's",
            desc.layout().differences(&plan.layout, "in the run", "in these options")
        )));
    }
    let stop = protocol::signals::install().context("installing the SIGINT/SIGTERM handler")?;
    actor::run_actor(&plan, stop)
        .with_context(|| format!("actor {} of run {run_id} on {}", actor_id.0, cli.env))?;
    Ok(())
}
