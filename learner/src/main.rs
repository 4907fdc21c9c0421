//! `learner --config FILE`: the ACR learner process.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::Context;
use clap::Parser;
use learner::config::LearnerConfig;
use learner::service::{Forced, Shutdown};
use protocol::exit::BadInput;

/// The ACR learner: keeps the replay buffers, learns the action-chunk representation, runs TD3
/// in the latent space, publishes weights to its actors, and writes the run folder.
///
/// Logging goes to stderr through tracing; set RUST_LOG (e.g. RUST_LOG=debug) for more.
/// Exit status: 0 on success (or a clean stop), 1 on a failed run, 2 on bad input (arguments,
/// config, or a run folder or checkpoint that cannot be used as given: nothing is changed), 130
/// on a forced stop.
///
/// Ctrl-C (SIGINT) or SIGTERM finishes the run cleanly (final checkpoint, summary marked
/// stopped_early); a second Ctrl-C stops it at once, without a clean shutdown (exit status 130).
#[derive(Debug, Parser)]
#[command(name = "learner", version, about, long_about, args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
struct Args {
    /// After a run: `export` its policy, or `eval` it. Without one, the learner trains.
    #[command(subcommand)]
    command: Option<Command>,

    /// The run configuration (TOML). Every field is documented in deploy/configs/README.md
    /// and range-checked; unknown fields are errors. With --resume, default: the run
    /// folder's config.toml.
    #[arg(long, value_name = "FILE", required_unless_present = "resume")]
    config: Option<PathBuf>,

    /// The run folder (resolved config, metrics.jsonl, checkpoints). Default: runs/<run.name>.
    #[arg(long, value_name = "DIR", conflicts_with = "resume")]
    run_dir: Option<PathBuf>,

    /// Continue the killed or stopped run in DIR (e.g. runs/<name>) from its newest usable
    /// checkpoint: counters, replay buffers, networks and optimisers as they were;
    /// metrics.jsonl is appended to. The config must match the checkpoint's except for
    /// [actors], [checkpoint], run.total_env_steps and schedule.metrics_interval_s.
    #[arg(long, value_name = "DIR")]
    resume: Option<PathBuf>,

    /// Override one config field, e.g. `--set replay.batch_size=256` or
    /// `--set run.env=thrower`. May be given many times; applied in order, after the file.
    #[arg(long = "set", value_name = "SECTION.FIELD=VALUE")]
    overrides: Vec<String>,

    /// Only read and validate the config, print it resolved (every default written out) on
    /// stdout, and exit.
    #[arg(long)]
    check: bool,
}

#[derive(Debug, clap::Subcommand)]
enum Command {
    /// Writes the policy of a run's checkpoint as a safetensors file: the latent policy, the
    /// decoder, μ, σ, b and the action bounds (everything an actor acts with), the encoder,
    /// and with --critics both critics; the layout, task and counters in its metadata
    /// (protocol::policy_file documents it; python/acr_actor/acr_policy.py loads it). Prints one JSON
    /// line (output, bytes, checkpoint, task, env_steps, tensors).
    Export {
        /// The run folder (e.g. runs/<run.name>).
        run_dir: PathBuf,
        /// The checkpoint to export. Default: the run's newest one that reads back whole.
        #[arg(long, value_name = "FILE")]
        checkpoint: Option<PathBuf>,
        /// Where to write the file (replaced whole if it exists).
        #[arg(short, long, value_name = "FILE")]
        output: PathBuf,
        /// Also export both critics (`critic1.{i}.weight`, …; input `(s, z, i/k)`).
        #[arg(long)]
        critics: bool,
    },
    /// Runs the deterministic policy of a run's checkpoint (no exploration noise) for
    /// --episodes episodes on its task, in an `actor` process, and prints one JSON line:
    /// mean_return, std_return, returns, lengths, with the checkpoint and its env steps.
    Eval {
        /// The run folder (e.g. runs/<run.name>).
        run_dir: PathBuf,
        /// The checkpoint to evaluate. Default: the run's newest one that reads back whole.
        #[arg(long, value_name = "FILE")]
        checkpoint: Option<PathBuf>,
        #[arg(long, value_name = "N", default_value_t = 10, value_parser = clap::value_parser!(u32).range(1..))]
        episodes: u32,
        /// The first reset's seed (later resets continue the env's RNG, as gymnasium does).
        #[arg(long, value_name = "S", default_value_t = 0)]
        seed: u64,
        /// The actor binary. Default: $ACR_ACTOR, else `actor` next to this program.
        #[arg(long, value_name = "PATH")]
        actor: Option<PathBuf>,
        /// Also draw the evaluation episodes, headless with MuJoCo's renderer, to OUT: a .gif,
        /// a .png (the first frame) or an .mp4 (needs ffmpeg). Through `python -m acr_actor
        /// render` (Python packages mujoco, numpy, pillow and acr_actor; OSMesa or EGL).
        #[arg(long, value_name = "OUT")]
        video: Option<PathBuf>,
        /// The Python that draws the video of a built-in task. Default: $ACR_PYTHON, else
        /// `python3`. (A gymnasium run uses its `[gym] python`.)
        #[arg(long, value_name = "PATH")]
        python: Option<PathBuf>,
    },
}

fn main() -> ExitCode {
    init_tracing();
    // burn-flex allocates per tensor operation; keeping freed memory in the process saves the
    // page faults of re-mapping it on every training step (see `service::alloc`).
    learner::service::alloc::retain_freed_memory();
    let args = match Args::try_parse() {
        Ok(args) => args,
        Err(e) => {
            // Help and version are not errors; everything else exits 2, as clap does.
            let code = if e.use_stderr() { 2 } else { 0 };
            let _ = e.print();
            return ExitCode::from(code);
        }
    };
    match run(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) if e.is::<Forced>() => {
            report_forced();
            ExitCode::from(130)
        }
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(protocol::exit::status(e.downcast_ref::<BadInput>().is_some() || e.chain().any(protocol::exit::is_bad_input)))
        }
    }
}

/// How long a forced stop (a second Ctrl-C) waits for the run to return [`Forced`] before the
/// process exits by itself: the run watches for it while its actors run, not while it sets up
/// (e.g. waits for a predecessor's services) or writes its last checkpoint.
const FORCE_GRACE: Duration = Duration::from_secs(1);

/// Set by whoever prints the forced stop's message first (the main thread or the signal
/// thread), so that it is printed once.
static FORCED_REPORTED: AtomicBool = AtomicBool::new(false);

fn report_forced() {
    if !FORCED_REPORTED.swap(true, Ordering::SeqCst) {
        eprintln!("error: {Forced}");
    }
}

/// SIGINT and SIGTERM as requests on `shutdown`, from a thread of their own: the first Ctrl-C
/// or any SIGTERM asks the run to finish cleanly; a second Ctrl-C forces it (the run kills its
/// actors and returns at once; after [`FORCE_GRACE`] the process exits 130 regardless).
fn handle_signals(shutdown: Shutdown) -> anyhow::Result<()> {
    use tokio::signal::unix::{SignalKind, signal};
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
    // Installed here, before the run starts, so that none is missed.
    let (mut sigint, mut sigterm) = runtime.block_on(async {
        Ok::<_, std::io::Error>((signal(SignalKind::interrupt())?, signal(SignalKind::terminate())?))
    })?;
    std::thread::Builder::new().name("signals".into()).spawn(move || {
        runtime.block_on(async move {
            let mut interrupts = 0u32;
            loop {
                tokio::select! {
                    Some(()) = sigint.recv() => {
                        interrupts += 1;
                        if interrupts == 1 {
                            tracing::warn!("interrupted: finishing the run (Ctrl-C again to force)");
                            shutdown.stop();
                        } else {
                            shutdown.force();
                            tokio::time::sleep(FORCE_GRACE).await;
                            report_forced();
                            std::process::exit(130);
                        }
                    }
                    Some(()) = sigterm.recv() => {
                        tracing::warn!("terminated: finishing the run");
                        shutdown.stop();
                    }
                    else => break,
                }
            }
        })
    })?;
    Ok(())
}

fn init_tracing() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        // Below the progress bar, when one is drawn on the terminal.
        .with_writer(learner::service::metrics::StderrBelowBar)
        .with_ansi(protocol::terminal::log_in_colour())
        .init();
}

fn run(args: Args) -> anyhow::Result<()> {
    match args.command {
        Some(Command::Export { run_dir, checkpoint, output, critics }) => return export(&run_dir, checkpoint.as_deref(), &output, critics),
        Some(Command::Eval { run_dir, checkpoint, episodes, seed, actor, video, python }) => {
            return eval(&run_dir, checkpoint.as_deref(), episodes, seed, actor, video.as_deref(), python);
        }
        None => {}
    }
    if let Some(dir) = &args.resume {
        if !dir.is_dir() {
            anyhow::bail!(BadInput::new(format!(
                "--resume {}: no such folder (pass the run folder, runs/<run.name> by default)",
                dir.display()
            )));
        }
        if args.config.is_none() && !dir.join("config.toml").is_file() {
            anyhow::bail!(BadInput::new(format!(
                "--resume {}: not a run folder (no config.toml in it): nothing to resume; start a new run with --config FILE",
                dir.display()
            )));
        }
    }
    let config_path = match (&args.config, &args.resume) {
        (Some(path), _) => path.clone(),
        (None, Some(dir)) => dir.join("config.toml"),
        (None, None) => unreachable!("clap requires --config without --resume"),
    };
    let config = LearnerConfig::load(&config_path, &args.overrides).context(BadInput::new("bad config"))?;
    if args.check {
        // The replay buffers against this machine's memory, before a run would allocate them.
        let env = config.env_spec().context(BadInput::new("unknown task"))?;
        let dims = learner::service::trainer::replay_dims(&config, &env)?;
        let memory = learner::service::memory::ReplayMemory::of(&config, dims);
        let available = learner::service::memory::available_bytes();
        memory.check_fits(&config, available).context(BadInput::new("bad config"))?;
        print!("{}", config.to_toml());
        // On stderr: stdout stays the resolved TOML alone.
        eprintln!("{}", memory.describe(available));
        return Ok(());
    }
    let resume = args.resume.is_some();
    let run_dir = args
        .resume
        .or(args.run_dir)
        .unwrap_or_else(|| PathBuf::from("runs").join(&config.run.name));
    let shutdown = Shutdown::new();
    handle_signals(shutdown.clone()).context("cannot install the SIGINT/SIGTERM handlers")?;
    let summary = learner::service::run(config, run_dir, resume, shutdown)?;
    println!("{}", serde_json::to_string(&summary)?);
    Ok(())
}

fn export(run_dir: &Path, checkpoint: Option<&Path>, output: &Path, critics: bool) -> anyhow::Result<()> {
    use learner::service::export;
    let (path, ck) = export::find_checkpoint(run_dir, checkpoint)?;
    let policy = export::policy_of(&path, &ck, critics)?;
    let bytes = export::write_policy(&policy, output)?;
    let line = serde_json::json!({
        "output": output.display().to_string(),
        "bytes": bytes,
        "checkpoint": path.display().to_string(),
        "task": ck.meta.env,
        "env_steps": ck.meta.env_steps,
        "tensors": policy.tensor_count(),
    });
    println!("{line}");
    Ok(())
}

/// `python -m acr_actor render RECORDING -o VIDEO`: its JSON line, or what went wrong.
fn draw_recording(recording: &Path, video: &Path, python: Option<PathBuf>) -> anyhow::Result<serde_json::Value> {
    let python = python
        .or_else(|| std::env::var_os("ACR_PYTHON").map(PathBuf::from))
        .unwrap_or_else(|| PathBuf::from("python3"));
    let out = std::process::Command::new(&python)
        .args(["-m", "acr_actor", "render"])
        .arg(recording)
        .arg("-o")
        .arg(video)
        .stderr(std::process::Stdio::piped())
        .output()
        .with_context(|| format!("cannot start {} to draw the video (--python, or $ACR_PYTHON)", python.display()))?;
    let err = String::from_utf8_lossy(&out.stderr);
    if !out.status.success() {
        let hint = if err.contains("No module named") {
            format!(
                "; {} needs the packages mujoco, numpy and pillow (deploy/python-env.sh installs them) and acr_actor (`pip install -e python/acr_actor`, or PYTHONPATH=python/acr_actor)",
                python.display()
            )
        } else {
            String::new()
        };
        anyhow::bail!("drawing the video failed ({}): {}{hint}", out.status, err.trim());
    }
    let text = String::from_utf8_lossy(&out.stdout);
    serde_json::from_str(text.trim()).with_context(|| format!("the renderer printed no JSON line: {text:?}"))
}

fn eval(
    run_dir: &Path,
    checkpoint: Option<&Path>,
    episodes: u32,
    seed: u64,
    actor: Option<PathBuf>,
    video: Option<&Path>,
    python: Option<PathBuf>,
) -> anyhow::Result<()> {
    use learner::service::export;
    if let Some(v) = video {
        let ext = v.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
        if !matches!(ext.as_deref(), Some("gif" | "png" | "mp4")) {
            anyhow::bail!(BadInput::new(format!("--video {}: expected a .gif, .png or .mp4 file", v.display())));
        }
    }
    let (path, ck) = export::find_checkpoint(run_dir, checkpoint)?;
    let policy = export::policy_of(&path, &ck, false)?;
    let cfg = learner::config::LearnerConfig::from_toml(&ck.config, &[], &path)
        .with_context(|| format!("the config stored in {}", path.display()))?;
    // An external environment is evaluated by the Python actor package, through gymnasium.
    let gym = cfg.gym.as_ref().filter(|_| cfg.is_gym());
    let actor = match actor.or_else(|| std::env::var_os("ACR_ACTOR").map(PathBuf::from)) {
        Some(a) => a,
        None => std::env::current_exe().context("cannot find this program's path")?.with_file_name("actor"),
    };
    if gym.is_none() && !actor.is_file() {
        anyhow::bail!(BadInput::new(format!(
            "the actor binary is not at {}; build it (`cargo build --bins`) or pass --actor",
            actor.display()
        )));
    }
    // The policy goes to the actor as a file of its own, removed afterwards.
    let tmp = std::env::temp_dir().join(format!("acr-eval-{}-{}.safetensors", std::process::id(), ck.meta.seq));
    export::write_policy(&policy, &tmp)?;
    // A built-in task's episodes are recorded by the actor and drawn by Python afterwards; a
    // gymnasium env draws its own frames.
    let recording = video.filter(|_| gym.is_none()).map(|_| tmp.with_extension("record.json"));
    let (program, mut command) = match gym {
        Some(gym) => {
            let mut c = std::process::Command::new(&gym.python);
            c.args(["-m", "acr_actor", "eval", "--env", &ck.meta.env, "--policy"]);
            (gym.python.clone(), c)
        }
        None => {
            let mut c = std::process::Command::new(&actor);
            c.args(["--env", &ck.meta.env, "--policy"]);
            (actor.clone(), c)
        }
    };
    command.arg(&tmp).args(["--episodes", &episodes.to_string(), "--seed", &seed.to_string()]);
    match (gym, &recording) {
        (Some(_), _) => {
            if let Some(v) = video {
                command.arg("--video").arg(v);
            }
        }
        (None, Some(r)) => {
            command.arg("--record").arg(r);
        }
        (None, None) => {}
    }
    let out = command.stderr(std::process::Stdio::inherit()).output();
    let _ = std::fs::remove_file(&tmp);
    let out = out.with_context(|| format!("cannot start {}", program.display()))?;
    if !out.status.success() {
        if let Some(r) = &recording {
            let _ = std::fs::remove_file(r);
        }
        anyhow::bail!("the evaluation actor failed ({})", out.status);
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let mut line: serde_json::Value = serde_json::from_str(text.trim())
        .with_context(|| format!("the actor printed no JSON line: {text:?}"))?;
    if let (Some(r), Some(v)) = (&recording, video) {
        let drawn = draw_recording(r, v, python);
        let _ = std::fs::remove_file(r);
        line["video"] = drawn?;
    }
    line["checkpoint"] = path.display().to_string().into();
    line["env_steps"] = ck.meta.env_steps.into();
    line["representation"] = ck.meta.representation.clone().into();
    println!("{line}");
    Ok(())
}
