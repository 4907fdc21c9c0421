//! The learner's own Zenoh bridge (`[bridge] listen = […]`): `bridge learner-host` started
//! beside the learner once the run's services exist, restarted when it dies (up to
//! [`MAX_RESTARTS`] times, a second apart), and let end after the services close (it ends by
//! itself once it has handed the learner's shutdown on; after [`END_GRACE`] it is stopped).
//!
//! A thread of its own polls the child: the bridge is a plain process that needs no more
//! than that, and the actors' supervision (`children.rs`) stays about actors.

use std::fs::OpenOptions;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::Context;

use crate::config::LearnerConfig;

pub const MAX_RESTARTS: u32 = 10;
/// How long the bridge may take to end by itself after the run's services closed.
pub const END_GRACE: Duration = Duration::from_secs(10);

/// The running bridge and its watcher.
pub struct BridgeChild {
    thread: Option<JoinHandle<()>>,
    finish: Arc<AtomicBool>,
}

/// Where the `bridge` binary is: `bridge.binary`, else next to this executable.
pub fn bridge_binary(config: &LearnerConfig) -> anyhow::Result<PathBuf> {
    if let Some(path) = &config.bridge.binary {
        return Ok(path.clone());
    }
    let path = std::env::current_exe()?.with_file_name("bridge");
    anyhow::ensure!(
        path.is_file(),
        "[bridge] listen is set but the bridge binary is not next to the learner ({}): build it (`cargo build --bins`) or set bridge.binary",
        path.display()
    );
    Ok(path)
}

/// The command line of the learner's bridge.
pub fn bridge_args(config: &LearnerConfig, run_dir: &Path) -> Vec<String> {
    let b = &config.bridge;
    let mut args = vec!["learner-host".to_string(), "--run-id".into(), config.run.name.clone()];
    for endpoint in &b.listen {
        args.extend(["--listen".into(), endpoint.clone()]);
    }
    // The actor hosts may be missing for as long as the learner's actors may miss it.
    args.extend(["--timeout-s".into(), (config.actors.connect_timeout_s + 30).to_string()]);
    args.extend(["--stats-file".into(), run_dir.join("bridge-stats.json").display().to_string()]);
    let path = |flag: &str, p: &Option<PathBuf>| p.as_ref().map(|p| [flag.to_string(), p.display().to_string()]);
    for pair in [
        path("--auth-dictionary", &b.auth_dictionary),
        path("--tls-certificate", &b.tls_certificate),
        path("--tls-private-key", &b.tls_private_key),
    ]
    .into_iter()
    .flatten()
    {
        args.extend(pair);
    }
    args
}

fn spawn(binary: &Path, args: &[String], run_dir: &Path) -> anyhow::Result<Child> {
    let open = |name: &str| {
        OpenOptions::new()
            .create(true)
            .append(true)
            .open(run_dir.join(name))
            .with_context(|| format!("cannot open {}", run_dir.join(name).display()))
    };
    use std::os::unix::process::CommandExt;
    let child = Command::new(binary)
        .args(args)
        .stdin(Stdio::null())
        .stdout(open("bridge.jsonl")?)
        .stderr(open("bridge.log")?)
        // Its own process group: a Ctrl-C at the terminal reaches the learner only.
        .process_group(0)
        .spawn()
        .with_context(|| format!("cannot start the bridge ({})", binary.display()))?;
    tracing::info!(pid = child.id(), listen = ?args, "bridge started");
    Ok(child)
}

fn signal(child: &Child, sig: i32) {
    // SAFETY: kill(2) on a child we started and have not reaped; at worst ESRCH.
    unsafe { libc_kill(child.id() as i32, sig) };
}

unsafe extern "C" {
    #[link_name = "kill"]
    fn libc_kill(pid: i32, sig: i32) -> i32;
}

/// Starts the bridge if `[bridge] listen` is set. `stop` is the run's stop flag: a bridge that
/// dies while it is raised is not restarted.
pub fn start(config: &LearnerConfig, run_dir: &Path, stop: Arc<AtomicBool>) -> anyhow::Result<Option<BridgeChild>> {
    if config.bridge.listen.is_empty() {
        return Ok(None);
    }
    let binary = bridge_binary(config)?;
    let args = bridge_args(config, run_dir);
    let run_dir = run_dir.to_path_buf();
    let mut child = spawn(&binary, &args, &run_dir)?;
    let finish = Arc::new(AtomicBool::new(false));
    let done = finish.clone();
    let thread = std::thread::Builder::new().name("bridge".into()).spawn(move || {
        let mut restarts = 0;
        let mut alive = true;
        while !done.load(Ordering::SeqCst) {
            std::thread::sleep(Duration::from_millis(200));
            if !alive || stop.load(Ordering::SeqCst) {
                continue;
            }
            let Ok(Some(status)) = child.try_wait() else { continue };
            if restarts >= MAX_RESTARTS {
                tracing::error!(%status, "the bridge died and was restarted {MAX_RESTARTS} times already; remote actors are cut off");
                alive = false;
                continue;
            }
            restarts += 1;
            tracing::warn!(%status, restart = restarts, "the bridge died; restarting it in 1 s");
            std::thread::sleep(Duration::from_secs(1));
            match spawn(&binary, &args, &run_dir) {
                Ok(c) => child = c,
                Err(e) => {
                    tracing::error!("{e:#}");
                    alive = false;
                }
            }
        }
        if !alive {
            return;
        }
        // The services are closed: it ends by itself, or it is stopped.
        let deadline = Instant::now() + END_GRACE;
        while Instant::now() < deadline {
            if let Ok(Some(_)) = child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        tracing::warn!("the bridge did not end within {END_GRACE:?}; stopping it");
        signal(&child, 15);
        std::thread::sleep(Duration::from_secs(2));
        let _ = child.kill();
        let _ = child.wait();
    })?;
    Ok(Some(BridgeChild { thread: Some(thread), finish }))
}

impl BridgeChild {
    /// After the run's services closed: waits for the bridge to end (or stops it).
    pub fn finish(mut self) {
        self.finish.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for BridgeChild {
    fn drop(&mut self) {
        // An early return (an error, a forced stop): let the watcher end it as well.
        self.finish.store(true, Ordering::SeqCst);
    }
}
