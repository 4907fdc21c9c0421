//! The Zenoh side: one session per bridge, its configuration, and the key expressions of a run.
//!
//! # Deviations and decisions
//! - Peer mode with multicast scouting off: a bridge talks only to the endpoints it is given,
//!   and listens only where it is told (Zenoh's own default, `tcp/[::]:0`, is every
//!   interface).
//! - Congestion control `Block` on every publisher: Zenoh's default, `Drop`, loses messages
//!   silently. `Block` alone is not enough (a message not queued within `wait_before_close`
//!   closes the link, and `put` still says `Ok`), so the actor host also keeps what the
//!   learner's host has not acknowledged and sends it again when the link is back
//!   (`wire::Kind::Ack`); `wait_before_close` is raised to 10 minutes so a slow learner is
//!   backpressure, not a broken link.
//! - Zenoh's lease, 10 s by default (`--lease-ms`): a host that vanishes without closing its
//!   sockets is seen gone within it. A killed process is seen at once (its sockets close).
//!   Shorter leases dropped links on this loaded 2-core machine.
//! - Three links: `tcp/…` (clear text, for a trusted network), `tls/…` (TLS over TCP) and
//!   `quic/…` (QUIC over UDP: TLS 1.3 inside). Zenoh's QUIC link reads the same
//!   `transport/link/tls/…` settings as its TLS link, so both are mutual TLS with the run's CA
//!   and the same files from `bridge certs`; Zenoh's `unsecure_quic` (QUIC without
//!   certificates) is not built.

use std::path::PathBuf;

use anyhow::Context;
use protocol::RunId;
use zenoh::{Config, Session, Wait};

/// How a bridge reaches the other hosts.
#[derive(Debug, Clone, Default)]
pub struct NetOptions {
    /// Endpoints to listen on, e.g. `tcp/10.0.0.5:7447` (the learner's host).
    pub listen: Vec<String>,
    /// Endpoints to connect to, e.g. `tcp/10.0.0.5:7447` (an actor host).
    pub connect: Vec<String>,
    /// Zenoh's lease in ms: how long a silent peer is waited for.
    pub lease_ms: u64,
    /// A Zenoh JSON5 configuration file to start from; the options above are set on top.
    pub zenoh_config: Option<PathBuf>,
    /// User/password authentication, connecting side: the user and a file holding the password.
    pub user: Option<String>,
    pub password_file: Option<PathBuf>,
    /// User/password authentication, listening side: a file of `user:password` lines.
    pub auth_dictionary: Option<PathBuf>,
    /// Mutual TLS (endpoints `tls/…` and `quic/…`): this host's certificate and private key (PEM, signed by
    /// the run's CA: `bridge certs`), and the run's CA, the only one trusted. Without
    /// `tls_root_ca`, `ca.pem` beside the certificate ([`crate::certs::CA_FILE`]).
    pub tls_certificate: Option<PathBuf>,
    pub tls_private_key: Option<PathBuf>,
    pub tls_root_ca: Option<PathBuf>,
}

impl NetOptions {
    pub fn config(&self) -> anyhow::Result<Config> {
        let mut config = match &self.zenoh_config {
            Some(path) => Config::from_file(path)
                .map_err(|e| anyhow::anyhow!("{}: not a Zenoh configuration: {e}", path.display()))?,
            None => Config::default(),
        };
        let json = |v: &[String]| serde_json::to_string(v).expect("strings serialise");
        let quote = |p: &PathBuf| serde_json::to_string(&p.display().to_string()).expect("strings serialise");
        let mut set = |key: &str, value: String| {
            config.insert_json5(key, &value).map_err(|e| anyhow::anyhow!("zenoh config {key} = {value}: {e}"))
        };
        set("mode", "\"peer\"".into())?;
        set("listen/endpoints", json(&self.listen))?;
        set("connect/endpoints", json(&self.connect))?;
        set("scouting/multicast/enabled", "false".into())?;
        set("transport/link/tx/lease", self.lease_ms.to_string())?;
        set("transport/link/tx/keep_alive", "4".into())?;
        // µs: 10 minutes (see the module docs).
        set("transport/link/tx/queue/congestion_control/block/wait_before_close", "600000000".into())?;
        if let Some(user) = &self.user {
            let path = self.password_file.as_ref().context("--user needs --password-file")?;
            let password = std::fs::read_to_string(path)
                .with_context(|| format!("{}: cannot read the password file", path.display()))?;
            set("transport/auth/usrpwd/user", serde_json::to_string(user)?)?;
            set("transport/auth/usrpwd/password", serde_json::to_string(password.trim_end())?)?;
        }
        if let Some(dictionary) = &self.auth_dictionary {
            anyhow::ensure!(dictionary.is_file(), "{}: no such auth dictionary file", dictionary.display());
            set("transport/auth/usrpwd/dictionary_file", quote(dictionary))?;
        }
        if let Some(tls) = self.tls()? {
            // Mutual TLS both ways: the learner's host asks every actor host for a certificate
            // signed by the run's CA, and an actor host accepts only a learner's host whose
            // certificate that CA signed and that names the host of the endpoint. The QUIC link
            // reads the same keys (zenoh-link-commons's `quic::TlsConfigurator`).
            set("transport/link/tls/root_ca_certificate", quote(&tls.root_ca))?;
            set("transport/link/tls/enable_mtls", "true".into())?;
            if !self.listen.is_empty() {
                set("transport/link/tls/listen_certificate", quote(&tls.certificate))?;
                set("transport/link/tls/listen_private_key", quote(&tls.private_key))?;
            }
            if !self.connect.is_empty() {
                set("transport/link/tls/connect_certificate", quote(&tls.certificate))?;
                set("transport/link/tls/connect_private_key", quote(&tls.private_key))?;
            }
        }
        Ok(config)
    }

    /// Whether any endpoint is a TLS one: `tls/…`, or `quic/…` (TLS 1.3 inside QUIC).
    pub fn uses_tls(&self) -> bool {
        self.listen.iter().chain(&self.connect).any(|e| e.starts_with("tls/") || e.starts_with("quic/"))
    }

    /// The mutual-TLS files, checked (bad input if one is missing or unusable); `None` when no
    /// endpoint is `tls/…` or `quic/…`.
    pub fn tls(&self) -> anyhow::Result<Option<TlsFiles>> {
        if !self.uses_tls() {
            return Ok(None);
        }
        let need = "tls/… and quic/… endpoints are mutual TLS: give --tls-certificate and --tls-private-key (this host's, \
                    from `bridge certs`) and the run's CA (--tls-root-ca, or ca.pem beside the certificate)";
        let (Some(certificate), Some(private_key)) = (&self.tls_certificate, &self.tls_private_key) else {
            anyhow::bail!(protocol::exit::BadInput::new(need));
        };
        let root_ca = match &self.tls_root_ca {
            Some(ca) => ca.clone(),
            None => {
                let beside = certificate.with_file_name(crate::certs::CA_FILE);
                anyhow::ensure!(
                    beside.is_file(),
                    protocol::exit::BadInput::new(format!("{need}; no {} either", beside.display()))
                );
                beside
            }
        };
        crate::certs::check_certificate_file(&root_ca, "--tls-root-ca")?;
        crate::certs::check_certificate_file(certificate, "--tls-certificate")?;
        crate::certs::check_private_key_file(private_key, "--tls-private-key")?;
        Ok(Some(TlsFiles { certificate: certificate.clone(), private_key: private_key.clone(), root_ca }))
    }

    pub fn open(&self) -> anyhow::Result<Session> {
        anyhow::ensure!(
            !self.listen.is_empty() || !self.connect.is_empty(),
            protocol::exit::BadInput::new("no endpoint: give --listen (the learner's host) or --connect (an actor host)")
        );
        // Every error of the configuration is the input's: files named, options given.
        let config = self.config().map_err(|e| anyhow::Error::new(protocol::exit::BadInput::of(e)))?;
        zenoh::open(config).wait().map_err(|e| anyhow::anyhow!("cannot open the Zenoh session: {e}"))
    }
}

/// A host's mutual-TLS files ([`NetOptions::tls`]).
#[derive(Debug, Clone)]
pub struct TlsFiles {
    pub certificate: PathBuf,
    pub private_key: PathBuf,
    pub root_ca: PathBuf,
}

/// The key expressions of one run (`acr/<run>/bridge/…`).
#[derive(Debug, Clone)]
pub struct Keys {
    base: String,
}

impl Keys {
    pub fn new(run_id: &RunId) -> Self {
        Self { base: format!("acr/{}/bridge", run_id.as_str()) }
    }

    /// Learner's host → every actor host: weights, control, description, members.
    pub fn down(&self) -> String {
        format!("{}/down", self.base)
    }

    /// Actor host `host` → learner's host: chunks, reports, membership changes.
    pub fn up(&self, host: &str) -> String {
        format!("{}/up/{host}", self.base)
    }

    pub fn up_all(&self) -> String {
        format!("{}/up/*", self.base)
    }

    /// The host name in a key made by [`Keys::up`] or [`Keys::alive_host`].
    pub fn host_of<'a>(&self, key: &'a str) -> Option<&'a str> {
        key.rsplit('/').next()
    }

    /// Learner's host → actor host `host`: acknowledgements.
    pub fn ack(&self, host: &str) -> String {
        format!("{}/ack/{host}", self.base)
    }

    /// Liveliness token of the learner's bridge.
    pub fn alive_learner(&self) -> String {
        format!("{}/alive/learner", self.base)
    }

    /// Liveliness token of actor host `host`'s bridge.
    pub fn alive_host(&self, host: &str) -> String {
        format!("{}/alive/host/{host}", self.base)
    }

    pub fn alive_hosts(&self) -> String {
        format!("{}/alive/host/*", self.base)
    }
}

/// Checks a host name: 1–32 characters of `a-z 0-9 - _` (it is a key expression chunk).
pub fn check_host_name(host: &str) -> anyhow::Result<()> {
    let ok = !host.is_empty()
        && host.len() <= 32
        && host.bytes().all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'-' || b == b'_');
    anyhow::ensure!(ok, protocol::exit::BadInput::new(format!("host name {host:?}: expected 1-32 characters of a-z, 0-9, - and _")));
    anyhow::ensure!(host != "learner", protocol::exit::BadInput::new("host name `learner` is the learner's own"));
    Ok(())
}

/// A random non-zero id for this bridge process (frames' `incarnation`).
pub fn incarnation() -> u32 {
    let t = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap_or_default();
    let mut bytes = t.as_nanos().to_le_bytes().to_vec();
    bytes.extend_from_slice(&std::process::id().to_le_bytes());
    (protocol::ids::fnv1a64(&bytes) as u32).max(1)
}

/// QUIC handshakes this process's listeners refused so far ([`QuicRefusals`]).
static QUIC_REFUSED_HANDSHAKES: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

/// The handshakes this process's listeners refused under mutual TLS, over `tls/…` (the
/// patched zenoh-link-tls counts them, `bridge/vendor/README.md`) and `quic/…`
/// ([`QuicRefusals`]).
pub fn tls_handshakes_refused() -> u64 {
    zenoh_link_tls::refused_handshakes() + QUIC_REFUSED_HANDSHAKES.load(std::sync::atomic::Ordering::Relaxed)
}

/// A `tracing` layer that counts the QUIC handshakes the listener refused and says why in
/// plain words. zenoh-link-commons 1.10.2 (the QUIC link's accept loop) counts nothing and
/// logs a refused certificate as `QUIC acceptor failed: ConnectionClosed(… Code::crypto(…),
/// reason: b"invalid peer certificate: UnknownIssuer" …). Hint: increase the system open file
/// limit.`; a TLS alert in a QUIC close is a `crypto` code, so an accept error that carries one
/// is a refused handshake. Installed beside the log's own layer by `bridge`'s `main`, under
/// its own filter (it sees these warnings whatever `RUST_LOG` says).
pub struct QuicRefusals;

/// The target of zenoh-link-commons's QUIC accept-loop warnings.
pub const QUIC_ACCEPT_TARGET: &str = "zenoh_link_commons::quic::unicast";

impl<S: tracing::Subscriber> tracing_subscriber::Layer<S> for QuicRefusals {
    fn on_event(&self, event: &tracing::Event<'_>, _ctx: tracing_subscriber::layer::Context<'_, S>) {
        struct Message(String);
        impl tracing::field::Visit for Message {
            fn record_debug(&mut self, field: &tracing::field::Field, value: &dyn std::fmt::Debug) {
                if field.name() == "message" {
                    self.0 = format!("{value:?}");
                }
            }
        }
        if event.metadata().target() != QUIC_ACCEPT_TARGET {
            return;
        }
        let mut message = Message(String::new());
        event.record(&mut message);
        if message.0.starts_with("QUIC acceptor failed") && message.0.contains("crypto") {
            QUIC_REFUSED_HANDSHAKES.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            let reason = message.0.split("reason: b\"").nth(1).and_then(|r| r.split('"').next()).unwrap_or("a TLS alert");
            tracing::warn!(
                "refused a QUIC connection: {reason} (mutual TLS: a host whose certificate is not signed by this run's CA, \
                 or that has none, or that does not trust this host's)"
            );
        }
    }
}
