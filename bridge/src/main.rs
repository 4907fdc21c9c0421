//! `bridge`: carries a run's iceoryx2 services between hosts over Zenoh.
//!
//! ```sh
//! # on the learner's host, beside `learner --config …`:
//! bridge certs --out certs --hosts learner.lan,b1      # the run's CA and host certificates
//! bridge learner-host --run-id pusher --listen tls/learner.lan:7447 \
//!   --tls-certificate certs/learner.lan.pem --tls-private-key certs/learner.lan-key.pem
//! # on each actor host, then `actor --env pusher -n 4` there as usual:
//! bridge actor-host --run-id pusher --host b1 --connect tls/learner.lan:7447 \
//!   --tls-certificate certs/b1.pem --tls-private-key certs/b1-key.pem
//! ```
//!
//! `tls/…` (TLS over TCP) and `quic/…` (QUIC over UDP) endpoints are mutual TLS with the same
//! certificates (`bridge::certs`, `bridge::net`); `tcp/…` is clear text, for a trusted network
//! only.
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
use tracing_subscriber::prelude::*;

/// Carries an ACR run's messages between hosts over Zenoh.
///
/// Exit status: 0 when the run ends or on SIGINT/SIGTERM, 1 on a failed run (no learner's
/// host or learner answered, the other side gone too long), 2 on bad input (arguments, a
/// Zenoh configuration, key or certificate file that cannot be used).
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
        /// Where the actor hosts connect, e.g. tcp/10.0.0.5:7447, tls/learner.lan:7447 or
        /// quic/learner.lan:7447. Nothing listens anywhere else.
        #[arg(long, value_name = "ENDPOINT", required = true)]
        listen: Vec<String>,
        /// User/password authentication: a file of `user:password` lines the actor hosts must
        /// match.
        #[arg(long, value_name = "FILE")]
        auth_dictionary: Option<PathBuf>,
    },
    /// On an actor host: creates the run's services there, so `actor --env … --run-id …` runs
    /// unchanged, and carries their messages to and from the learner's host.
    ActorHost {
        #[command(flatten)]
        common: Common,
        /// This host's name in the run: 1-32 characters of a-z, 0-9, - and _ (unique per run).
        #[arg(long, value_name = "NAME")]
        host: String,
        /// The learner's host bridge, e.g. tcp/10.0.0.5:7447, tls/learner.lan:7447 or
        /// quic/learner.lan:7447 (the learner's host listening on the same kind).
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
    },
    /// Makes a run's CA and a certificate for each host, for mutual TLS (`tls/…` and `quic/…`
    /// endpoints): DIR/ca.pem, DIR/ca-key.pem, DIR/<host>.pem and DIR/<host>-key.pem, every
    /// file 0600. A DIR that holds a CA already keeps it and signs the new hosts with it.
    Certs {
        /// The folder for the files (created if missing).
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
        /// The hosts, comma-separated: the learner's host as the actor hosts reach it (a DNS
        /// name or IP address, e.g. learner.lan), and each actor host (e.g. b1).
        #[arg(long, value_name = "HOST,…", value_delimiter = ',', required = true)]
        hosts: Vec<String>,
        /// How long the certificates are valid, in days.
        #[arg(long, value_name = "N", default_value_t = 365)]
        days: u32,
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
    /// Mutual TLS (tls/… and quic/… endpoints, both sides): this host's certificate, PEM, signed by the
    /// run's CA (`bridge certs`).
    #[arg(long, value_name = "FILE", requires = "tls_private_key")]
    tls_certificate: Option<PathBuf>,
    /// Mutual TLS: this host's private key, PEM.
    #[arg(long, value_name = "FILE", requires = "tls_certificate")]
    tls_private_key: Option<PathBuf>,
    /// Mutual TLS: the run's CA, PEM, the only one trusted (default: ca.pem beside
    /// --tls-certificate).
    #[arg(long, value_name = "FILE")]
    tls_root_ca: Option<PathBuf>,
    /// Keep the counters in this JSON file, rewritten every second.
    #[arg(long, value_name = "FILE")]
    stats_file: Option<PathBuf>,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    // The log, filtered by RUST_LOG; beside it, under its own filter, the count of refused QUIC
    // handshakes (`bridge::net::QuicRefusals`).
    let log = tracing_subscriber::fmt::layer()
        .with_writer(std::io::stderr)
        .with_ansi(protocol::terminal::log_in_colour())
        .with_filter(EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info")));
    let quic_refusals = bridge::net::QuicRefusals.with_filter(tracing_subscriber::filter::filter_fn(|m| {
        m.target() == bridge::net::QUIC_ACCEPT_TARGET && *m.level() == tracing::Level::WARN
    }));
    tracing_subscriber::registry().with(log).with(quic_refusals).init();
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
    if let Side::Certs { out, hosts, days } = &cli.side {
        let made = bridge::certs::make(out, hosts, *days)?;
        eprintln!(
            "{} {}; certificates for {} in {} (every file 0600; keep ca-key.pem off the hosts)",
            if made.ca_new { "made the run's CA" } else { "signed with the CA in" },
            made.ca.display(),
            hosts.join(", "),
            out.display()
        );
        println!("{}", serde_json::to_string(&made)?);
        return Ok(());
    }
    let run_id = |s: &str| RunId::new(s).map_err(|e| anyhow::Error::new(BadInput::new(format!("--run-id: {e}"))));
    match cli.side {
        Side::LearnerHost { common, listen, auth_dictionary } => {
            let net = NetOptions {
                listen,
                lease_ms: common.lease_ms,
                zenoh_config: common.zenoh_config,
                auth_dictionary,
                tls_certificate: common.tls_certificate,
                tls_private_key: common.tls_private_key,
                tls_root_ca: common.tls_root_ca,
                ..Default::default()
            };
            // The TLS files are checked before anything waits (bad input, said at once).
            net.tls()?;
            let opts = LearnerHostOptions {
                run_id: run_id(&common.run_id)?,
                net,
                learner_timeout: timeout(common.timeout_s)?,
                stats_file: common.stats_file,
            };
            let stats = learner_host::run(&opts, stop)?;
            println!("{}", serde_json::to_string(&stats)?);
        }
        Side::ActorHost { common, host, connect, window, user, password_file } => {
            let net = NetOptions {
                connect,
                lease_ms: common.lease_ms,
                zenoh_config: common.zenoh_config,
                user,
                password_file,
                tls_certificate: common.tls_certificate,
                tls_private_key: common.tls_private_key,
                tls_root_ca: common.tls_root_ca,
                ..Default::default()
            };
            net.tls()?;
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
        Side::Certs { .. } => unreachable!("handled above"),
    }
    Ok(())
}
