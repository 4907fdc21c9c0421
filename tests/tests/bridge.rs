//! Actors on another host, through the Zenoh bridge (issue 17).
//!
//! Two "hosts" on this machine: the learner's host is the default iceoryx2 namespace, the
//! actor host is `ACR_IOX_NAMESPACE=<ns>` (its own services, nodes and /dev/shm files, which
//! the learner's host cannot see), and the two bridges talk Zenoh over loopback TCP, or mutual
//! TLS with certificates `bridge certs` makes for the test's run, over TCP or QUIC (issue 36).
//! Network namespaces would need privileges CI does not have; the iceoryx2 namespaces separate
//! exactly what the bridge must carry.
//!
//! Real processes throughout: `learner` with one local actor it starts itself, `bridge
//! learner-host`, `bridge actor-host`, and a hand-started `actor` on the actor host.

use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use acr_tests::{Scratch, bin, shm_files_in, shm_files_of, unique_name};
use serde_json::Value;

fn config(name: &str, total_env_steps: u64, processes: u32) -> String {
    format!(
        r#"
[run]
name = "{name}"
env = "reacher-push"
seed = 4
total_env_steps = {total_env_steps}
representation = "acr"

[actors]
processes = {processes}
envs_per_actor = 1
{training}"#,
        training = acr_tests::tiny_training(&[("schedule.metrics_interval_s", "0.5"), ("acr.decoder_hidden", "48")])
    )
}

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// A free UDP port (QUIC's).
fn free_udp_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// A child process killed (if still running) when the test ends, however it ends.
struct Proc(Option<Child>, &'static str);

impl Proc {
    fn spawn(what: &'static str, cmd: &mut Command) -> Self {
        Proc(Some(cmd.spawn().unwrap_or_else(|e| panic!("{what} starts: {e}"))), what)
    }
    fn child(&mut self) -> &mut Child {
        self.0.as_mut().unwrap()
    }
    /// Waits up to `limit` for the exit status.
    fn wait(&mut self, limit: Duration) -> std::process::ExitStatus {
        let start = Instant::now();
        loop {
            if let Some(status) = self.child().try_wait().unwrap() {
                return status;
            }
            assert!(start.elapsed() < limit, "{} did not end within {limit:?}", self.1);
            std::thread::sleep(Duration::from_millis(50));
        }
    }
    fn kill9(&mut self) {
        let _ = self.child().kill();
        let _ = self.child().wait();
    }
    fn sigterm(&mut self) {
        // SAFETY: kill(2) on our own child's pid.
        unsafe { libc_kill(self.child().id() as i32, 15) };
    }
}

unsafe extern "C" {
    #[link_name = "kill"]
    fn libc_kill(pid: i32, sig: i32) -> i32;
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Some(mut c) = self.0.take()
            && c.try_wait().ok().flatten().is_none()
        {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

struct Hosts {
    dir: Scratch,
    name: String,
    ns: String,
    port: u16,
    /// Where the actor host connects: `port`, or a cuttable proxy in front of it.
    connect_port: u16,
    /// User/password authentication between the bridges (`acr` / `s3cret`).
    auth: bool,
    /// Mutual TLS between the bridges: `certs/` of the scratch folder, from `bridge certs`
    /// (`localhost` for the learner's host, `hb` for the actor host).
    tls: bool,
    /// The same mutual TLS over QUIC (`quic/…` endpoints, UDP) instead of TCP.
    quic: bool,
}

/// A test that fails still removes its run's iceoryx2 files (its processes, `Proc`s declared
/// after the `Hosts`, are killed before this runs); a test that passes has asserted there are
/// none.
impl Drop for Hosts {
    fn drop(&mut self) {
        for file in shm_files_of(&self.name).into_iter().chain(shm_files_in(&self.name, &self.ns)) {
            let _ = std::fs::remove_file(file);
        }
    }
}

impl Hosts {
    fn new(tag: &str) -> Self {
        let name = unique_name(tag);
        let ns = format!("hb{}", std::process::id() % 100_000);
        let port = free_port();
        Self { dir: Scratch::new(tag), name, ns, port, connect_port: port, auth: false, tls: false, quic: false }
    }

    /// Mutual TLS from now on: the run's CA and both hosts' certificates in `certs/`.
    fn with_tls(mut self) -> Self {
        make_certs(&self.dir.path().join("certs"), "localhost,hb");
        self.tls = true;
        self
    }

    /// Mutual TLS over QUIC: the certificates of [`Hosts::with_tls`], `quic/…` endpoints on a
    /// free UDP port.
    fn with_quic(mut self) -> Self {
        self = self.with_tls();
        self.quic = true;
        self.port = free_udp_port();
        self.connect_port = self.port;
        self
    }

    fn endpoint(&self, port: u16) -> String {
        match (self.quic, self.tls) {
            (true, _) => format!("quic/localhost:{port}"),
            (false, true) => format!("tls/localhost:{port}"),
            (false, false) => format!("tcp/127.0.0.1:{port}"),
        }
    }

    /// `--tls-certificate`/`--tls-private-key` of `host` in `certs` (the CA is found beside them).
    fn tls_args(&self, certs: &Path, host: &str) -> Vec<String> {
        if !self.tls {
            return Vec::new();
        }
        vec![
            "--tls-certificate".into(),
            certs.join(format!("{host}.pem")).display().to_string(),
            "--tls-private-key".into(),
            certs.join(format!("{host}-key.pem")).display().to_string(),
        ]
    }

    fn stats(&self, file: &str) -> PathBuf {
        self.dir.path().join(file)
    }

    /// The learner, with `processes` local actors of its own.
    fn learner(&self, total_env_steps: u64, processes: u32) -> Proc {
        self.learner_with(&config(&self.name, total_env_steps, processes))
    }

    /// The learner that starts its own bridge (`[bridge] listen`): its counters are
    /// `run/bridge-stats.json`, its last line `run/bridge.jsonl`.
    fn learner_with_bridge(&self, total_env_steps: u64) -> Proc {
        let mut extra = format!("\n[bridge]\nlisten = [\"{}\"]\n", self.endpoint(self.port));
        if self.tls {
            let certs = self.dir.path().join("certs");
            extra += &format!(
                "tls_certificate = \"{}\"\ntls_private_key = \"{}\"\n",
                certs.join("localhost.pem").display(),
                certs.join("localhost-key.pem").display()
            );
        }
        self.learner_with(&(config(&self.name, total_env_steps, 0) + &extra))
    }

    fn learner_with(&self, text: &str) -> Proc {
        let cfg = self.dir.write("run.toml", text);
        let run_dir = self.dir.path().join("run");
        Proc::spawn(
            "learner",
            Command::new(bin("learner"))
                .args(["--config", cfg.to_str().unwrap(), "--run-dir", run_dir.to_str().unwrap()])
                .current_dir(self.dir.path())
                .stdout(Stdio::piped())
                .stderr(Stdio::from(std::fs::File::create(self.dir.path().join("learner.log")).unwrap())),
        )
    }

    fn learner_bridge(&self) -> Proc {
        let log = std::fs::File::create(self.dir.path().join("bridge-a.log")).unwrap();
        Proc::spawn(
            "bridge learner-host",
            Command::new(bin("bridge"))
                .args(["learner-host", "--run-id", &self.name, "--listen", &self.endpoint(self.port)])
                .args(self.tls_args(&self.dir.path().join("certs"), "localhost"))
                .args(["--timeout-s", "60", "--stats-file", self.stats("a.json").to_str().unwrap()])
                .args(self.learner_auth())
                .stdout(Stdio::piped())
                .stderr(Stdio::from(log)),
        )
    }

    fn learner_auth(&self) -> Vec<String> {
        if !self.auth {
            return Vec::new();
        }
        let dict = self.dir.write("users.txt", "acr:s3cret\n");
        vec!["--auth-dictionary".into(), dict.display().to_string()]
    }

    fn actor_bridge_command(&self, password: &str) -> Command {
        self.actor_bridge_command_with(password, &self.dir.path().join("certs"))
    }

    /// The actor host's bridge with the certificate of `hb` in `certs` (another CA's, to be
    /// refused).
    fn actor_bridge_command_with(&self, password: &str, certs: &Path) -> Command {
        let mut cmd = Command::new(bin("bridge"));
        cmd.env("ACR_IOX_NAMESPACE", &self.ns)
            .args(["actor-host", "--run-id", &self.name, "--host", "hb", "--connect", &self.endpoint(self.connect_port)])
            .args(self.tls_args(certs, "hb"));
        if self.auth {
            let file = self.dir.write(&format!("password-{password}.txt"), &format!("{password}\n"));
            cmd.args(["--user", "acr", "--password-file", file.to_str().unwrap()]);
        }
        cmd
    }

    fn actor_bridge(&self, log: &str) -> Proc {
        let log = std::fs::File::create(self.dir.path().join(log)).unwrap();
        Proc::spawn(
            "bridge actor-host",
            self.actor_bridge_command("s3cret")
                .args(["--timeout-s", "60", "--stats-file", self.stats("b.json").to_str().unwrap()])
                .stdout(Stdio::piped())
                .stderr(Stdio::from(log)),
        )
    }

    fn remote_actor(&self, log: &str) -> Proc {
        let log = std::fs::File::create(self.dir.path().join(log)).unwrap();
        Proc::spawn(
            "remote actor",
            Command::new(bin("actor"))
                .env("ACR_IOX_NAMESPACE", &self.ns)
                // A short connect timeout: an actor whose host's bridge died lets go of the
                // services within 3 s, so that a restarted bridge can make them again.
                .args(["--env", "reacher-push", "-n", "1", "--run-id", &self.name, "--connect-timeout-s", "3"])
                .stdout(Stdio::null())
                .stderr(Stdio::from(log)),
        )
    }

    /// Waits (60 s at most) until the actor-host bridge reports the run's services up on its
    /// host (`services_up` in `b.json`).
    fn wait_for_services(&self) {
        wait_for(self, "b.json", "the run's services on the actor host", |v| v["services_up"] == true);
    }

    fn logs(&self) -> String {
        let mut out = String::new();
        for entry in std::fs::read_dir(self.dir.path()).unwrap().flatten() {
            let p = entry.path();
            if p.extension().is_some_and(|e| e == "log") {
                out += &format!("--- {}\n{}\n", p.display(), tail(&p));
            }
        }
        out
    }
}

/// A TCP proxy in front of `target` whose connections can be cut (both ends shut down), as a
/// network that drops a link would; new connections go through again.
struct CutProxy {
    port: u16,
    open: std::sync::Arc<std::sync::Mutex<Vec<std::net::TcpStream>>>,
}

impl CutProxy {
    fn start(target: u16) -> Self {
        let listener = TcpListener::bind("127.0.0.1:0").unwrap();
        let port = listener.local_addr().unwrap().port();
        let open = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let conns = open.clone();
        std::thread::spawn(move || {
            for down in listener.incoming().flatten() {
                let Ok(up) = std::net::TcpStream::connect(("127.0.0.1", target)) else { continue };
                let _ = (down.set_nodelay(true), up.set_nodelay(true));
                conns.lock().unwrap().extend([down.try_clone().unwrap(), up.try_clone().unwrap()]);
                for (mut from, mut to) in [(down.try_clone().unwrap(), up.try_clone().unwrap()), (up, down)] {
                    std::thread::spawn(move || {
                        let _ = std::io::copy(&mut from, &mut to);
                        let _ = to.shutdown(std::net::Shutdown::Both);
                    });
                }
            }
        });
        Self { port, open }
    }

    /// Cuts every connection open now; returns how many there were.
    fn cut(&self) -> usize {
        let conns: Vec<_> = self.open.lock().unwrap().drain(..).collect();
        for c in &conns {
            let _ = c.shutdown(std::net::Shutdown::Both);
        }
        conns.len() / 2
    }
}

/// `bridge certs --out dir --hosts hosts`.
fn make_certs(dir: &Path, hosts: &str) {
    let out = Command::new(bin("bridge")).args(["certs", "--out", dir.to_str().unwrap(), "--hosts", hosts]).output().unwrap();
    assert!(out.status.success(), "bridge certs: {}", String::from_utf8_lossy(&out.stderr));
}

fn tail(p: &Path) -> String {
    let text = std::fs::read_to_string(p).unwrap_or_default();
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(25)..].join("\n")
}

/// The text without terminal colour codes (`ESC [ … m`).
fn strip_ansi(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let mut chars = text.chars();
    while let Some(c) = chars.next() {
        if c == '\u{1b}' {
            for c in chars.by_ref() {
                if c == 'm' {
                    break;
                }
            }
        } else {
            out.push(c);
        }
    }
    out
}

fn read_stats(path: &Path) -> Option<Value> {
    serde_json::from_slice(&std::fs::read(path).ok()?).ok()
}

/// Waits up to 60 s for the counters in `path` to satisfy `ok`.
fn wait_for(hosts: &Hosts, file: &str, what: &str, ok: impl Fn(&Value) -> bool) -> Value {
    let start = Instant::now();
    loop {
        if let Some(v) = read_stats(&hosts.stats(file))
            && ok(&v)
        {
            return v;
        }
        assert!(start.elapsed() < Duration::from_secs(60), "waited 60 s for {what}; {file}: {:?}\n{}", read_stats(&hosts.stats(file)), hosts.logs());
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn n(v: &Value, key: &str) -> u64 {
    v[key].as_u64().unwrap_or_else(|| panic!("no counter {key} in {v}"))
}

#[test]
fn a_remote_actor_trains_beside_a_local_one_and_gets_new_weights() {
    let mut hosts = Hosts::new("bridge-run");
    hosts.auth = true;
    // No actor of its own: the learner waits for hand-started ones, the remote one first.
    let mut learner = hosts.learner(40_000, 0);
    let mut bridge_a = hosts.learner_bridge();
    // A wrong password: the learner's host never lets it in.
    // (A failed run, exit 1: to the bridge a refused password is a learner that never answers.)
    let out = hosts.actor_bridge_command("wrong").args(["--timeout-s", "3"]).output().unwrap();
    assert_eq!(out.status.code(), Some(1), "{}", String::from_utf8_lossy(&out.stderr));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("no learner's host of run") && err.contains("answered within 3 s"), "{err}");
    assert_eq!(n(&read_stats(&hosts.stats("a.json")).unwrap(), "hosts_joined"), 0);
    let mut bridge_b = hosts.actor_bridge("bridge-b.log");
    hosts.wait_for_services();
    let mut actor = hosts.remote_actor("actor-b.log");
    wait_for(&hosts, "a.json", "the remote actor", |v| n(v, "remote_actors_joined") >= 1);
    // A local actor takes the next free id: the remote actor's proxy holds 0 here.
    let local_log = std::fs::File::create(hosts.dir.path().join("actor-a.log")).unwrap();
    let mut local = Proc::spawn(
        "local actor",
        Command::new(bin("actor"))
            .args(["--env", "reacher-push", "-n", "1", "--run-id", &hosts.name])
            .stdout(Stdio::null())
            .stderr(Stdio::from(local_log)),
    );
    let learned = learner.wait(Duration::from_secs(300));
    assert!(learned.success(), "learner failed\n{}", hosts.logs());
    let summary: Value = serde_json::from_reader(learner.child().stdout.take().unwrap()).expect("the learner's summary line");
    assert!(summary["env_steps"].as_u64().unwrap() >= 40_000, "{summary}");
    // The learner's shutdown reaches the remote actor, and both bridges end cleanly.
    assert!(local.wait(Duration::from_secs(30)).success(), "local actor\n{}", hosts.logs());
    let (a, b) = bridges_end(&hosts, &mut actor, &mut bridge_a, &mut bridge_b);
    assert_eq!((n(&a, "frames_rejected"), n(&a, "remote_ids_refused")), (0, 0), "{a}");
    assert!(n(&a, "remote_actors_joined") >= 1, "{a}");
    // The remote actor (id 0) acted with weights the learner published after the random phase.
    let versions = a["remote_policy_versions"].as_object().unwrap();
    assert_eq!(versions.keys().collect::<Vec<_>>(), ["0"], "{a}");
    assert!(versions["0"].as_u64().unwrap() >= 1, "the remote actor never acted with new weights: {a}");
    assert!(n(&b, "weights_received") >= 1 && n(&b, "controls_received") >= 1, "{b}");
    assert!(n(&a, "weights_sent") >= n(&b, "weights_received"), "{a} {b}");

    // The learner saw the remote actor as one of its own.
    let log = strip_ansi(&std::fs::read_to_string(hosts.dir.path().join("learner.log")).unwrap());
    assert!(log.contains("actor joined") && log.contains("actor=0") && log.contains("actor=1"), "{log}");
    assert!(shm_files_of(&hosts.name).is_empty(), "left behind: {:?}", shm_files_of(&hosts.name));
    assert!(shm_files_in(&hosts.name, &hosts.ns).is_empty(), "left behind: {:?}", shm_files_in(&hosts.name, &hosts.ns));
}

/// After the learner's end: the remote actor and both bridges end cleanly, and every chunk and
/// report the actor host sent was handed on. Returns both bridges' closing lines.
fn bridges_end(hosts: &Hosts, actor: &mut Proc, bridge_a: &mut Proc, bridge_b: &mut Proc) -> (Value, Value) {
    assert!(actor.wait(Duration::from_secs(30)).success(), "remote actor\n{}", hosts.logs());
    assert!(bridge_b.wait(Duration::from_secs(30)).success(), "actor-host bridge\n{}", hosts.logs());
    assert!(bridge_a.wait(Duration::from_secs(30)).success(), "learner-host bridge\n{}", hosts.logs());
    let a: Value = serde_json::from_reader(bridge_a.child().stdout.take().unwrap()).expect("the learner-host bridge's line");
    let b: Value = serde_json::from_reader(bridge_b.child().stdout.take().unwrap()).expect("the actor-host bridge's line");
    assert!(n(&a, "chunks_forwarded") > 0, "{a}");
    assert_eq!(n(&a, "chunks_forwarded"), n(&b, "chunks_sent"), "every chunk sent arrived: {a} {b}");
    assert_eq!(n(&a, "reports_forwarded"), n(&b, "reports_sent"), "{a} {b}");
    (a, b)
}

#[test]
fn a_link_cut_mid_run_loses_nothing() {
    link_cut_three_times(Hosts::new("bridge-cut"));
}

#[test]
fn a_mutual_tls_link_cut_mid_run_loses_nothing() {
    link_cut_three_times(Hosts::new("bridge-tls-cut").with_tls());
}

/// Three cuts of the link (a TCP proxy between the hosts: under TLS it cuts the TLS
/// connection) while chunks flow, with the learner starting its own bridge.
fn link_cut_three_times(mut hosts: Hosts) {
    let proxy = CutProxy::start(hosts.port);
    hosts.connect_port = proxy.port;
    // This learner starts its bridge itself.
    let mut learner = hosts.learner_with_bridge(40_000);
    let mut bridge_b = hosts.actor_bridge("bridge-b.log");
    // The actor's connect timeout is short (3 s): start it once the run's services are up
    // on its host, not while the bridge is still bringing them up (that race failed this test
    // on a busy machine).
    hosts.wait_for_services();
    let mut actor = hosts.remote_actor("actor-b.log");
    // Three cuts while chunks flow; each time the actor host connects again by itself, sends
    // again what was not acknowledged, and the learner's host hands on frames in order only.
    let mut seen = 0;
    let mut cuts = 0;
    while cuts < 3 {
        let a = wait_for(&hosts, "run/bridge-stats.json", "chunks flowing", |v| n(v, "chunks_forwarded") > seen);
        seen = n(&a, "chunks_forwarded") + 200;
        if learner.child().try_wait().unwrap().is_some() {
            break;
        }
        if proxy.cut() > 0 {
            cuts += 1;
        }
    }
    assert!(cuts >= 1, "the run ended before any cut\n{}", hosts.logs());
    assert!(learner.wait(Duration::from_secs(300)).success(), "learner\n{}", hosts.logs());
    assert!(actor.wait(Duration::from_secs(30)).success(), "remote actor\n{}", hosts.logs());
    assert!(bridge_b.wait(Duration::from_secs(30)).success(), "actor-host bridge\n{}", hosts.logs());
    // The learner's bridge ended with the run, and left its last line in the run folder.
    let lines = std::fs::read_to_string(hosts.dir.path().join("run/bridge.jsonl")).unwrap();
    let a: Value = serde_json::from_str(lines.lines().last().expect("the learner's bridge ended cleanly")).unwrap();
    let b: Value = serde_json::from_reader(bridge_b.child().stdout.take().unwrap()).unwrap();
    // Each cut is seen on both sides; what was outstanding at a cut (often nothing: the
    // acknowledgements keep up) is sent again (`messages_resent`) and handed on once.
    assert!(n(&a, "hosts_lost") >= 1 && n(&b, "learner_host_lost") >= 1, "the cuts were not seen: {a} {b}");
    // How often the link went down is not asserted: on a busy machine a link may also miss its
    // lease once (CI saw 4 losses for 3 cuts over TCP). That a TLS link no longer drops by itself
    // (zenoh-link-tls 1.10.2's race, bridge/vendor/README.md) is the bench's `tls_link_drops`.
    eprintln!("{cuts} cuts; the actor host lost the link {} times", n(&b, "learner_host_lost"));
    assert_eq!(n(&a, "chunks_forwarded"), n(&b, "chunks_sent"), "every chunk arrived once: {a} {b}");
    assert_eq!(n(&a, "reports_forwarded"), n(&b, "reports_sent"), "{a} {b}");
    assert_eq!(n(&a, "frames_rejected"), 0, "{a}");
}

#[test]
fn a_remote_actor_trains_across_a_mutual_tls_link() {
    remote_actor_trains_across(Hosts::new("bridge-tls-run").with_tls());
}

#[test]
fn a_remote_actor_trains_across_a_quic_link() {
    remote_actor_trains_across(Hosts::new("bridge-quic-run").with_quic());
}

/// A remote actor trains to the end across the hosts' link (mutual TLS, over TCP or QUIC).
fn remote_actor_trains_across(hosts: Hosts) {
    let mut learner = hosts.learner(40_000, 0);
    let mut bridge_a = hosts.learner_bridge();
    let mut bridge_b = hosts.actor_bridge("bridge-b.log");
    hosts.wait_for_services();
    let mut actor = hosts.remote_actor("actor-b.log");
    assert!(learner.wait(Duration::from_secs(300)).success(), "learner failed\n{}", hosts.logs());
    let summary: Value = serde_json::from_reader(learner.child().stdout.take().unwrap()).expect("the learner's summary line");
    assert!(summary["env_steps"].as_u64().unwrap() >= 40_000, "{summary}");
    let (a, b) = bridges_end(&hosts, &mut actor, &mut bridge_a, &mut bridge_b);
    // The host joined over the mutual-TLS link. (Whether the link ever dropped is the bench's
    // `tls_link_drops`, `quic_link_drops`: under a busy machine's load a link may miss its
    // lease.)
    assert!(n(&a, "hosts_joined") >= 1, "{a} {b}\n{}", hosts.logs());
    eprintln!("the actor host lost the link {} times", n(&b, "learner_host_lost"));
    assert!(a["remote_policy_versions"]["0"].as_u64().unwrap() >= 1, "the remote actor never acted with new weights: {a}");
    assert!(shm_files_of(&hosts.name).is_empty(), "left behind: {:?}", shm_files_of(&hosts.name));
    assert!(shm_files_in(&hosts.name, &hosts.ns).is_empty(), "left behind: {:?}", shm_files_in(&hosts.name, &hosts.ns));
}

#[test]
fn a_host_with_a_foreign_certificate_is_refused() {
    foreign_certificate_refused(Hosts::new("bridge-tls-foreign").with_tls());
}

#[test]
fn a_host_with_a_foreign_certificate_is_refused_over_quic() {
    foreign_certificate_refused(Hosts::new("bridge-quic-foreign").with_quic());
}

/// A host without a certificate is bad input; one with another CA's is refused in the
/// handshake, said and counted on the learner's host; the run's own is let in.
fn foreign_certificate_refused(hosts: Hosts) {
    let mut learner = hosts.learner(10_000_000, 0);
    let mut bridge_a = hosts.learner_bridge();
    wait_for(&hosts, "a.json", "the learner-host bridge up", |v| v["hosts_joined"] == 0);
    // Without a certificate: bad input, said at once.
    let out = Command::new(bin("bridge"))
        .env("ACR_IOX_NAMESPACE", &hosts.ns)
        .args(["actor-host", "--run-id", &hosts.name, "--host", "hb", "--connect", &hosts.endpoint(hosts.port)])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stderr).contains("mutual TLS"), "{}", String::from_utf8_lossy(&out.stderr));
    // With a certificate of another CA (made for a host of the same name): never let in, a
    // failed run.
    let foreign = hosts.dir.path().join("foreign");
    make_certs(&foreign, "hb");
    let out = hosts.actor_bridge_command_with("s3cret", &foreign).args(["--timeout-s", "5"]).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("no learner's host of run") && err.contains("not signed by the run's CA"), "{err}");
    // The learner's host refused it in the handshake, counted it (its counters are written
    // every second: waited for) and said so in its log.
    let a = wait_for(&hosts, "a.json", "the refused handshake counted", |v| n(v, "tls_handshakes_refused") >= 1);
    assert_eq!(n(&a, "hosts_joined"), 0, "{}", hosts.logs());
    let said = if hosts.quic { "refused a QUIC connection: " } else { "refused a TLS connection from" };
    assert!(hosts.logs().contains(said), "{}", hosts.logs());
    // The run's own certificate is let in.
    let mut bridge_b = hosts.actor_bridge("bridge-b.log");
    wait_for(&hosts, "a.json", "the actor host with the run's certificate", |v| n(v, "hosts_joined") >= 1);
    // A clean stop ends everything and leaves nothing behind.
    learner.sigterm();
    assert!(learner.wait(Duration::from_secs(120)).success(), "learner\n{}", hosts.logs());
    assert!(bridge_b.wait(Duration::from_secs(30)).success(), "actor-host bridge\n{}", hosts.logs());
    assert!(bridge_a.wait(Duration::from_secs(30)).success(), "learner-host bridge\n{}", hosts.logs());
    assert!(shm_files_of(&hosts.name).is_empty(), "left behind: {:?}", shm_files_of(&hosts.name));
    assert!(shm_files_in(&hosts.name, &hosts.ns).is_empty(), "left behind: {:?}", shm_files_in(&hosts.name, &hosts.ns));
}

#[test]
fn killed_remote_actors_and_bridges_are_counted_and_the_host_rejoins() {
    let hosts = Hosts::new("bridge-kill");
    // A budget the test ends by hand (SIGTERM) once it has seen everything.
    let mut learner = hosts.learner(10_000_000, 1);
    let mut bridge_a = hosts.learner_bridge();
    let mut bridge_b = hosts.actor_bridge("bridge-b1.log");
    wait_for(&hosts, "b.json", "the actor host to hold the local actor's id", |v| n(v, "ids_held") >= 1);

    // A remote actor killed: its host's bridge sees it dead, the learner's host counts it.
    let mut actor = hosts.remote_actor("actor-b1.log");
    let a = wait_for(&hosts, "a.json", "chunks from the remote actor", |v| n(v, "chunks_forwarded") > 0);
    assert!(n(&a, "remote_actors_joined") >= 1, "{a}");
    actor.kill9();
    wait_for(&hosts, "a.json", "the remote actor's death", |v| n(v, "remote_actors_died") >= 1);

    // Another one joins; then its host's bridge is killed: the host is lost with its actor,
    // and the run goes on with the local actor.
    let mut actor = hosts.remote_actor("actor-b2.log");
    let before = wait_for(&hosts, "a.json", "the second remote actor", |v| n(v, "remote_actors_joined") >= 2 && n(v, "chunks_forwarded") > 0);
    bridge_b.kill9();
    let a = wait_for(&hosts, "a.json", "the actor host's loss", |v| n(v, "hosts_lost") >= 1);
    assert!(n(&a, "remote_actors_lost_with_host") >= 1, "{a}");
    let forwarded = n(&a, "chunks_forwarded");
    assert!(forwarded >= n(&before, "chunks_forwarded"));

    // The host comes back: a new bridge there, and the actor that waited for it goes on.
    std::fs::remove_file(hosts.stats("b.json")).unwrap();
    let mut bridge_b = hosts.actor_bridge("bridge-b2.log");
    let a = wait_for(&hosts, "a.json", "the host and its actor back", |v| {
        n(v, "hosts_joined") >= 2 && n(v, "remote_actors_joined") >= 3 && n(v, "chunks_forwarded") > forwarded + 10
    });
    assert_eq!(n(&a, "frames_rejected"), 0, "{a}");
    // What the killed bridge had in flight is counted, not silent (often nothing).
    let _ = n(&a, "chunks_lost_with_host");
    let run_dir = hosts.dir.path().join("run");
    assert!(run_dir.join("metrics.jsonl").is_file());

    // A clean stop of the learner ends everything with status 0 and leaves nothing behind.
    learner.sigterm();
    assert!(learner.wait(Duration::from_secs(120)).success(), "learner\n{}", hosts.logs());
    assert!(actor.wait(Duration::from_secs(30)).success(), "remote actor\n{}", hosts.logs());
    assert!(bridge_b.wait(Duration::from_secs(30)).success(), "actor-host bridge\n{}", hosts.logs());
    assert!(bridge_a.wait(Duration::from_secs(30)).success(), "learner-host bridge\n{}", hosts.logs());
    assert!(shm_files_of(&hosts.name).is_empty(), "left behind: {:?}", shm_files_of(&hosts.name));
    assert!(shm_files_in(&hosts.name, &hosts.ns).is_empty(), "left behind: {:?}", shm_files_in(&hosts.name, &hosts.ns));
}

#[test]
fn bad_arguments_are_refused_by_name() {
    let out = Command::new(bin("bridge"))
        .args(["actor-host", "--run-id", "r", "--host", "Bad Name", "--connect", "tcp/127.0.0.1:1"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("host name \"Bad Name\""), "{}", String::from_utf8_lossy(&out.stderr));
    let out = Command::new(bin("bridge"))
        .env("ACR_IOX_NAMESPACE", "Not Valid")
        .args(["actor-host", "--run-id", "r", "--host", "h", "--connect", "tcp/127.0.0.1:1", "--timeout-s", "1"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("ACR_IOX_NAMESPACE") && err.contains("\"Not Valid\""), "{err}");
    let out = Command::new(bin("bridge"))
        .args(["learner-host", "--run-id", &unique_name("nolearner"), "--listen", "tcp/127.0.0.1:0", "--timeout-s", "1"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1), "no learner is a failed run, not bad input");
    assert!(String::from_utf8_lossy(&out.stderr).contains("answered within 1 s"), "{}", String::from_utf8_lossy(&out.stderr));
}
