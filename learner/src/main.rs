//! `learner --config FILE`: the ACR learner process.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::Parser;
use learner::config::LearnerConfig;

/// The ACR learner: keeps the replay buffers, learns the action-chunk representation, runs TD3
/// in the latent space, publishes weights to its actors, and writes the run folder.
///
/// Logging goes to stderr through tracing; set RUST_LOG (e.g. RUST_LOG=debug) for more.
/// Exit status: 0 on success, 2 on bad arguments, a bad config or a failed run.
#[derive(Debug, Parser)]
#[command(name = "learner", version, about, long_about)]
struct Args {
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

    /// Override one config field, e.g. `--set td3.batch_size=256` or
    /// `--set run.env=thrower`. May be given many times; applied in order, after the file.
    #[arg(long = "set", value_name = "SECTION.FIELD=VALUE")]
    overrides: Vec<String>,

    /// Only read and validate the config, print it resolved (every default written out) on
    /// stdout, and exit.
    #[arg(long)]
    check: bool,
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
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn init_tracing() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).init();
}

fn run(args: Args) -> anyhow::Result<()> {
    let config_path = match (&args.config, &args.resume) {
        (Some(path), _) => path.clone(),
        (None, Some(dir)) => dir.join("config.toml"),
        (None, None) => unreachable!("clap requires --config without --resume"),
    };
    let config = LearnerConfig::load(&config_path, &args.overrides).context("bad config")?;
    if args.check {
        print!("{}", config.to_toml());
        return Ok(());
    }
    let resume = args.resume.is_some();
    let run_dir = args
        .resume
        .or(args.run_dir)
        .unwrap_or_else(|| PathBuf::from("runs").join(&config.run.name));
    let summary = learner::service::run(config, run_dir, resume)?;
    println!("{}", serde_json::to_string(&summary)?);
    Ok(())
}
