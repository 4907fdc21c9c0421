//! `bridge`: carries a run's iceoryx2 services between hosts over Zenoh.
//!
//! ```sh
//! # on the learner's host, beside `learner --config …`:
//! bridge learner-host --run-id pusher --listen tcp/10.0.0.5:7447
//! # on each actor host, then `actor --env pusher -n 4` there as usual:
//! bridge actor-host --run-id pusher --host b1 --connect tcp/10.0.0.5:7447
//! ```
//!
//! Exits 0 when the run ends (the learner's shutdown) or on SIGINT/SIGTERM, 2 on bad input
//! (arguments, a Zenoh configuration or key file that cannot be used), 1 on a failed run (no
//! learner, the other side gone too long), with one line `error: …` on stderr
//! (`protocol::exit`). Prints its counters as one JSON line on stdout when it ends. Logs go
//! to stderr, filtered by `RUST_LOG` (default `info`).

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use bridge::actor_host::{self, ActorHostOptions};
use bridge::learner_host::{self, LearnerHostOptions};
use bridge::net::NetOptions;
use clap::{Args, Parser, Subcommand};
use protocol::RunId;
use protocol::exit::BadInput;
use tracing_subscriber::EnvFilter;

/// Carries an ACR run's messages between hosts over Zenoh.
#[derive(Debug, Parser)]
#[command(name = "bridge", version)]
struct Cli {
    #[command(subcommand)]
    side: Side,
}

#[derive(Debug, Subcommand)]
enum Side {
    /// On the learner's host: hands the learner's weights and control to the actor hosts and
    /// their actors' chunks and reports to the learner.
    LearnerHost {
        #[command(flatten)]
        common: Common,
        /// Where the actor hosts connect, e.g. tcp/10.0.0.5:7447 or tls/learner.lan:7447.
        /// Nothing listens anywhere else.
        #[arg(long, value_name = "ENDPOINT", required = true)]
        listen: Vec<String>,
        /// User/password authentication: a file of `user:password` lines the actor hosts must
        /// match.
        #[arg(long, value_name = "FILE")]
        auth_dictionary: Option<PathBuf>,
        /// TLS (tls/… endpoints): this host's certificate and private key, PEM.
        #[arg(long, value_name = "FILE", requires = "tls_private_key")]
        tls_certificate: Option<PathBuf>,
        #[arg(long, value_name = "FILE")]
        tls_private_key: Option<PathBuf>,
    },
    /// On an actor host: creates the run's services there, so `actor --env … --run-id …` runs
    /// unchanged, and carries their messages to and from the learner's host.
    ActorHost {
        #[command(flatten)]
        common: Common,
        /// This host's name in the run: 1-32 characters of a-z, 0-9, - and _ (unique per run).
        #[arg(long, value_name = "NAME")]
        host: String,
        /// The learner's host bridge, e.g. tcp/10.0.0.5:7447.
        #[arg(long, value_name = "ENDPOINT", required = true)]
        connect: Vec<String>,
        /// Most frames (chunks, reports) sent and not yet acknowledged; when it is reached the
        /// actors here wait (backpressure).
        #[arg(long, value_name = "N", default_value_t = 8192)]
        window: usize,
        /// User/password authentication: the user, and a file holding the password.
        #[arg(long, value_name = "USER", requires = "password_file")]
        user: Option<String>,
        #[arg(long, value_name = "FILE")]
        password_file: Option<PathBuf>,
        /// TLS (tls/… endpoints): the CA that signed the learner host's certificate, PEM.
        #[arg(long, value_name = "FILE")]
        tls_root_ca: Option<PathBuf>,
    },
}

#[derive(Debug, Args)]
struct Common {
    /// The run (the learner's run.name).
    #[arg(long, value_name = "ID")]
    run_id: String,
    /// How long the other side may be missing (at start and later), in seconds.
    #[arg(long, value_name = "S", default_value_t = 60.0)]
    timeout_s: f64,
    /// Zenoh's lease in ms: a host silent for this long is taken as gone (a killed bridge is
    /// seen at once: its sockets close).
    #[arg(long, value_name = "MS", default_value_t = 10000)]
    lease_ms: u64,
    /// A Zenoh JSON5 configuration to start from (the options here are set on top).
    #[arg(long, value_name = "FILE")]
    zenoh_config: Option<PathBuf>,
    /// Keep the counters in this JSON file, rewritten every second.
    #[arg(long, value_name = "FILE")]
    stats_file: Option<PathBuf>,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    tracing_subscriber::fmt()
        .with_env_filter(EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info")))
        .with_writer(std::io::stderr)
        .with_ansi(protocol::terminal::log_in_colour())
        .init();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(protocol::exit::status(e.downcast_ref::<BadInput>().is_some() || e.chain().any(protocol::exit::is_bad_input)))
        }
    }
}

fn run(cli: Cli) -> anyhow::Result<()> {
    let stop = protocol::signals::install().map_err(|e| anyhow::anyhow!("installing the SIGINT/SIGTERM handlers: {e}"))?;
    let timeout = |s: f64| -> anyhow::Result<Duration> {
        anyhow::ensure!(
            s.is_finite() && s > 0.0,
            BadInput::new(format!("--timeout-s must be a positive number of seconds, found {s}"))
        );
        Ok(Duration::from_secs_f64(s))
    };
    let run_id = |s: &str| RunId::new(s).map_err(|e| anyhow::Error::new(BadInput::new(format!("--run-id: {e}"))));
    match cli.side {
        Side::LearnerHost { common, listen, auth_dictionary, tls_certificate, tls_private_key } => {
            let net = NetOptions {
                listen,
                lease_ms: common.lease_ms,
                zenoh_config: common.zenoh_config,
                auth_dictionary,
                tls_certificate,
                tls_private_key,
                ..Default::default()
            };
            let opts = LearnerHostOptions {
                run_id: run_id(&common.run_id)?,
                net,
                learner_timeout: timeout(common.timeout_s)?,
                stats_file: common.stats_file,
            };
            let stats = learner_host::run(&opts, stop)?;
            println!("{}", serde_json::to_string(&stats)?);
        }
        Side::ActorHost { common, host, connect, window, user, password_file, tls_root_ca } => {
            let net = NetOptions {
                connect,
                lease_ms: common.lease_ms,
                zenoh_config: common.zenoh_config,
                user,
                password_file,
                tls_root_ca,
                ..Default::default()
            };
            let opts = ActorHostOptions {
                run_id: run_id(&common.run_id)?,
                host,
                net,
                window,
                learner_timeout: timeout(common.timeout_s)?,
                stats_file: common.stats_file,
            };
            let stats = actor_host::run(&opts, stop)?;
            println!("{}", serde_json::to_string(&stats)?);
        }
    }
    Ok(())
}
