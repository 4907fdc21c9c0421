//! The local actor processes and their supervision: started as children with the run's id and
//! layout, each in its own process group (so a Ctrl-C at the terminal reaches only the learner,
//! which then stops them through the control service), restarted with backoff when they die
//! (up to `actors.max_restarts` each), and reaped when they exit ([`supervise`]).
//!
//! Before any is started, [`check_actors_can_start`] refuses a run whose actors cannot start
//! at all (a `gym.python` that cannot import `acr_actor`, a missing interpreter or binary) as
//! bad input, before the run folder is touched. Each child's stderr goes through the learner
//! (passed on line by line, as it was written) and its last [`TAIL_LINES`] lines are kept: the
//! error of a run that gives up on an actor quotes them, and the same crash repeated
//! ([`SAME_CRASH_STARTS`] failed starts in a row, see [`Crashes`]) stops the run at once rather
//! than after every restart `actors.max_restarts` allows.

use std::collections::VecDeque;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{ExitStatus, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use protocol::exit::BadInput;
use tokio::process::{Child, Command};

use super::ingest::IngestCounters;
use super::shutdown::{Forced, Shutdown};
use super::trainer::Trainer;
use crate::config::LearnerConfig;

/// How long the interpreter check of [`check_actors_can_start`] may take (an import of numpy,
/// iceoryx2 and gymnasium: about half a second on a quiet machine).
const PYTHON_CHECK_TIMEOUT: Duration = Duration::from_secs(60);

/// What `<gym.python>` runs to show it can run `python -m acr_actor`: the package, then what
/// its actor imports (numpy, iceoryx2) and gymnasium. Exit 3 with `missing MODULE` and the
/// error on two lines of stdout where one cannot be imported; `ok PATH` otherwise.
const PYTHON_CHECK: &str = r#"import sys
def missing(module, e):
    print("missing " + str(module))
    print(type(e).__name__ + ": " + " ".join(str(e).split()))
    sys.exit(3)
try:
    import acr_actor
except Exception as e:
    missing("acr_actor", e)
try:
    import acr_actor.actor, gymnasium
except Exception as e:
    missing(getattr(e, "name", None) or "acr_actor.actor", e)
print("ok " + str(getattr(acr_actor, "__file__", "")))
"#;

/// The way out named by every refusal of the Python interpreter.
fn python_fix() -> &'static str {
    "install the package into an interpreter (python/README.md: `python3 -m venv .venv-gym && .venv-gym/bin/pip install -e 'python/acr_actor[mujoco]'`) and give that one with `--set gym.python='\".venv-gym/bin/python\"'` (or put python/acr_actor on PYTHONPATH)"
}

/// Refuses, as bad input, a run whose local actors could not start at all, before anything is
/// started or written: for a gymnasium run, `gym.python` must run and import `acr_actor` (and
/// what it needs: numpy, iceoryx2, gymnasium), checked by a short subprocess of that
/// interpreter, with this process's environment and folder (as the actors get them), within
/// [`PYTHON_CHECK_TIMEOUT`]; for a built-in task, the `actor` binary must be found (and
/// `actors.binary`, when it is a path, must be a file). Nothing is checked without local actors
/// (`actors.processes = 0`).
pub fn check_actors_can_start(config: &LearnerConfig) -> anyhow::Result<()> {
    if config.actors.processes == 0 {
        return Ok(());
    }
    if let Some(gym) = config.gym.as_ref().filter(|_| config.is_gym()) {
        return check_python(&gym.python);
    }
    let binary = actor_binary(config).map_err(BadInput::of)?;
    if binary.components().count() > 1 && !binary.is_file() {
        anyhow::bail!(BadInput::new(format!(
            "actors.binary = {:?}: no such file; build the actor (`cargo build --bins`) and give its path, or leave actors.binary out to use the one next to the learner",
            binary.display().to_string()
        )));
    }
    Ok(())
}

/// The interpreter check of [`check_actors_can_start`].
fn check_python(python: &Path) -> anyhow::Result<()> {
    let shown = format!("gym.python = {:?}", python.display().to_string());
    let mut child = match std::process::Command::new(python)
        .args(["-c", PYTHON_CHECK])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
    {
        Ok(child) => child,
        Err(e) => anyhow::bail!(BadInput::new(format!(
            "{shown}: cannot run it ({e}), so no actor of this run could start: {}",
            python_fix()
        ))),
    };
    let started = std::time::Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait()? {
            break status;
        }
        if started.elapsed() >= PYTHON_CHECK_TIMEOUT {
            let _ = child.kill();
            let _ = child.wait();
            anyhow::bail!(BadInput::new(format!(
                "{shown}: `import acr_actor` did not finish within {} s, so its actors would not start either: check that interpreter by hand (`{} -c \"import acr_actor\"`)",
                PYTHON_CHECK_TIMEOUT.as_secs(),
                python.display()
            )));
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let (mut out, mut err) = (String::new(), String::new());
    if let Some(mut s) = child.stdout.take() {
        let _ = s.read_to_string(&mut out);
    }
    if let Some(mut s) = child.stderr.take() {
        let _ = s.read_to_string(&mut err);
    }
    let mut lines = out.lines();
    match (status.code(), lines.next()) {
        (Some(0), Some(line)) if line.starts_with("ok ") => Ok(()),
        (Some(3), Some(line)) if line.starts_with("missing ") => {
            let module = &line["missing ".len()..];
            let why = lines.next().unwrap_or("").trim();
            if module == "acr_actor" {
                anyhow::bail!(BadInput::new(format!(
                    "{shown} cannot import acr_actor ({why}), so no actor of this run could start: {}",
                    python_fix()
                )));
            }
            anyhow::bail!(BadInput::new(format!(
                "{shown} imports acr_actor but not {module}, which its actors need ({why}): install acr_actor with its dependencies into that interpreter (`{} -m pip install -e 'python/acr_actor[mujoco]'`), or {}",
                python.display(),
                python_fix()
            )));
        }
        _ => {
            let said = err.lines().rev().map(plain).find(|l| !l.is_empty()).unwrap_or_default();
            let said = if said.is_empty() { String::new() } else { format!(": {said}") };
            anyhow::bail!(BadInput::new(format!(
                "{shown} did not run the check `import acr_actor` ({}{said}): is it a Python 3 interpreter? {}",
                describe(&status),
                python_fix()
            )));
        }
    }
}

/// Where the `actor` binary is: the config's `actors.binary`, else next to this executable. For
/// an external environment (`run.env = "gym:<id>"`), the Python interpreter of `gym.python`,
/// which [`actor_args`] runs as `-m acr_actor`.
pub fn actor_binary(config: &LearnerConfig) -> anyhow::Result<PathBuf> {
    if let Some(gym) = config.gym.as_ref().filter(|_| config.is_gym()) {
        return Ok(gym.python.clone());
    }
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
pub fn actor_args(config: &LearnerConfig, actor_idx: u32) -> Vec<String> {
    if config.is_gym() {
        return vec![
            "-m".into(),
            "acr_actor".into(),
            "--run-id".into(),
            config.run.name.clone(),
            "--actor-id".into(),
            actor_idx.to_string(),
            "-n".into(),
            config.actors.envs_per_actor.to_string(),
            "--connect-timeout-s".into(),
            config.actors.connect_timeout_s.to_string(),
        ];
    }
    // The layout and the acting settings come from the run description, as for a
    // hand-started actor: nothing here names an algorithm or a representation.
    vec![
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
        "--connect-timeout-s".into(),
        config.actors.connect_timeout_s.to_string(),
    ]
}

/// What to type to start an actor by hand: the task and the number of envs; it joins the run
/// named after its task, or the one `--run-id` names, takes the layout and acting settings
/// from the run description ([`run_description`]) and the lowest free actor id.
pub fn hand_start_hint(config: &LearnerConfig) -> String {
    if config.is_gym() {
        // The interpreter the run's config names (`gym.python`), as its own actors are started.
        let python = config.gym.as_ref().map_or_else(|| "python3".to_string(), |g| g.python.display().to_string());
        return format!("{python} -m acr_actor --run-id {} -n {}", config.run.name, config.actors.envs_per_actor);
    }
    let run = if config.run.name == config.run.env { String::new() } else { format!(" --run-id {}", config.run.name) };
    format!("actor --env {} -n {}{run}", config.run.env, config.actors.envs_per_actor)
}

/// What the learner tells hand-started actors (`protocol::describe`): the same layout and
/// acting settings its own actors ([`actor_args`]) take from it too.
pub fn run_description(config: &LearnerConfig, trainer: &Trainer) -> protocol::describe::RunDescription {
    let (expl_noise, expl_noise_unit) = config.acting_noise();
    protocol::describe::RunDescription {
        expl_noise,
        expl_noise_unit,
        random_scale_min: config.schedule.random_scale_min as f32,
        seed: config.run.seed,
        connect_timeout_s: config.actors.connect_timeout_s as f64,
        max_episode_steps: config.env_spec().map_or(0, |e| e.max_episode_steps),
        ..protocol::describe::RunDescription::new(&config.run.env, trainer.layout())
    }
}

/// How many of an actor child's last stderr lines the learner keeps (blank lines left out).
pub const TAIL_LINES: usize = 5;
/// The longest stderr line kept, in characters; a longer one is cut, ending in `…`.
const TAIL_LINE_CHARS: usize = 400;
/// How long the learner waits, after an actor exited, for the rest of its stderr.
const TAIL_DRAIN: Duration = Duration::from_secs(2);

/// One running actor process, its stderr passed through by a thread of its own.
pub struct ActorChild {
    pub actor_idx: u32,
    pub child: Child,
    /// The last [`TAIL_LINES`] lines it wrote to stderr, without colour codes.
    tail: Arc<Mutex<VecDeque<String>>>,
    stderr: Option<std::thread::JoinHandle<()>>,
}

impl ActorChild {
    /// The last lines it wrote to stderr, oldest first. After the child exited, waits up to
    /// [`TAIL_DRAIN`] for what it wrote last to be read.
    pub async fn last_stderr_lines(&mut self) -> Vec<String> {
        if self.child.try_wait().ok().flatten().is_some() {
            let deadline = tokio::time::Instant::now() + TAIL_DRAIN;
            while self.stderr.as_ref().is_some_and(|t| !t.is_finished()) && tokio::time::Instant::now() < deadline {
                tokio::time::sleep(Duration::from_millis(10)).await;
            }
        }
        self.tail.lock().map(|t| t.iter().cloned().collect()).unwrap_or_default()
    }
}

/// Starts actor `actor_idx`, its stderr through a pipe that a thread reads: each line goes on
/// to the learner's stderr as it was written, and the last [`TAIL_LINES`] are kept for
/// [`ActorChild::last_stderr_lines`].
pub fn spawn_actor(binary: &PathBuf, args: &[String], actor_idx: u32) -> anyhow::Result<ActorChild> {
    let cannot = |e: std::io::Error| anyhow::anyhow!("cannot start actor {actor_idx} ({}): {e}", binary.display());
    let (reader, writer) = std::io::pipe().map_err(cannot)?;
    // The command (and its copy of the pipe's write end) is gone when this returns, so the
    // reader sees the end of the pipe once the child (and whatever it started) exits.
    let child = Command::new(binary)
        .args(args)
        .stderr(writer)
        .process_group(0)
        .kill_on_drop(true)
        .spawn()
        .map_err(cannot)?;
    let tail = Arc::new(Mutex::new(VecDeque::with_capacity(TAIL_LINES)));
    let kept = tail.clone();
    let stderr = std::thread::Builder::new()
        .name(format!("actor-{actor_idx}-stderr"))
        .spawn(move || pass_through(reader, &kept))
        .map_err(cannot)?;
    Ok(ActorChild { actor_idx, child, tail, stderr: Some(stderr) })
}

/// Copies `from` to this process's stderr line by line (a line in one write, so the children's
/// lines do not interleave mid-line), keeping the last [`TAIL_LINES`] non-blank ones in `tail`.
fn pass_through(from: impl Read, tail: &Mutex<VecDeque<String>>) {
    let mut from = std::io::BufReader::new(from);
    let mut line = Vec::new();
    loop {
        line.clear();
        match std::io::BufRead::read_until(&mut from, b'\n', &mut line) {
            Ok(0) | Err(_) => break,
            Ok(_) => {}
        }
        if !line.ends_with(b"\n") {
            line.push(b'\n');
        }
        // Below the progress bar, when one is drawn.
        let _ = super::metrics::write_stderr(&line);
        let text = plain(&String::from_utf8_lossy(&line));
        if text.is_empty() {
            continue;
        }
        if let Ok(mut tail) = tail.lock() {
            if tail.len() == TAIL_LINES {
                tail.pop_front();
            }
            tail.push_back(text);
        }
    }
}

/// A log line as a person reads it: colour codes (`ESC [ … letter`) and other control
/// characters out, trailing blanks trimmed (a traceback's indentation stays), cut at
/// [`TAIL_LINE_CHARS`]; empty for a blank line.
fn plain(line: &str) -> String {
    let mut out = String::with_capacity(line.len());
    let mut chars = line.chars();
    while let Some(c) = chars.next() {
        if c == '\u{1b}' {
            // A CSI sequence ends at its first byte in '@'..='~' after the '['.
            if chars.clone().next() == Some('[') {
                chars.next();
                for c in chars.by_ref() {
                    if ('@'..='~').contains(&c) {
                        break;
                    }
                }
            }
        } else if !c.is_control() || c == '\t' {
            out.push(c);
        }
    }
    let out = if out.trim().is_empty() { "" } else { out.trim_end() };
    if out.chars().count() > TAIL_LINE_CHARS {
        let mut cut: String = out.chars().take(TAIL_LINE_CHARS).collect();
        cut.push('…');
        cut
    } else {
        out.to_string()
    }
}

/// `lines` quoted for an error message, one per line under the message.
fn quote(lines: &[String]) -> String {
    if lines.is_empty() {
        return " (it wrote nothing to stderr)".into();
    }
    let mut out = String::from("; its last stderr lines:");
    for line in lines {
        out.push_str("\n    | ");
        out.push_str(line);
    }
    out
}

/// Failed starts of one actor in a row that end the same way (see [`Crashes`]) and stop the
/// run.
pub const SAME_CRASH_STARTS: u32 = 3;

/// The run of the same crash an actor is in. A death counts as a **failed start** when the
/// actor exited by itself (an exit status, not a signal: a kill from outside is no verdict on
/// the actor) without the learner having taken a chunk from it since it was started; two
/// failed starts are **the same crash** when they have the same exit status and the same last
/// non-blank stderr line, compared with every run of digits as one (timestamps, pids and
/// durations differ from start to start). Any other death, or a chunk delivered, ends the run
/// of crashes. [`SAME_CRASH_STARTS`] of the same crash in a row stop the run.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct Crashes {
    /// What the crashes of the current run look like: the exit status and the masked line.
    key: Option<(String, String)>,
    /// How many in a row.
    pub count: u32,
}

impl Crashes {
    /// Counts one death: `exited` is its exit status (None for a signal), `delivered` whether
    /// a chunk arrived since its start, `last_line` its last stderr line. Returns the count of
    /// the same crash in a row, this one included (0 when it was not a failed start).
    pub fn record(&mut self, exited: Option<i32>, delivered: bool, last_line: Option<&str>) -> u32 {
        let key = match (exited, delivered, last_line) {
            (Some(code), false, Some(line)) if !line.is_empty() => Some((code.to_string(), mask_digits(line))),
            _ => None,
        };
        match key {
            Some(key) if self.key.as_ref() == Some(&key) => self.count += 1,
            Some(key) => {
                self.key = Some(key);
                self.count = 1;
            }
            None => {
                self.key = None;
                self.count = 0;
            }
        }
        self.count
    }
}

/// `line` with every run of ASCII digits as one `#`.
fn mask_digits(line: &str) -> String {
    let mut out = String::with_capacity(line.len());
    for c in line.chars() {
        if c.is_ascii_digit() {
            if !out.ends_with('#') {
                out.push('#');
            }
        } else {
            out.push(c);
        }
    }
    out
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

/// What the supervisor needs to restart actors with fresh seed streams and count restarts.
pub struct Supervision {
    /// Learner processes of this run so far, this one included.
    pub launches: u64,
    /// Actor restarts over the run (shared with the training thread's metrics).
    pub restarts: Arc<AtomicU64>,
    /// The ingest thread's counters: the chunks taken from each actor (whether a dead actor
    /// delivered any since its start, for [`Crashes`]).
    pub counters: Arc<IngestCounters>,
}

/// The longest backoff before an actor is restarted.
const MAX_BACKOFF: Duration = Duration::from_secs(30);
/// An actor that ran this long before dying restarts after the base backoff again.
const HEALTHY_AFTER: Duration = Duration::from_secs(60);

/// One local actor: its process (none while it waits to be restarted) and its deaths.
struct Slot {
    idx: u32,
    child: Option<ActorChild>,
    started: tokio::time::Instant,
    /// When to start it again, after a death.
    restart_at: Option<tokio::time::Instant>,
    /// Restarts of this actor by this learner process.
    restarts: u32,
    /// Deaths in a row, each within [`HEALTHY_AFTER`] of its start (drives the backoff).
    quick_deaths: u32,
    /// Chunks the learner had taken from this actor id when it was last started.
    chunks_at_start: u64,
    /// The same crash in a row, if any.
    crashes: Crashes,
}

/// The seed-stream incarnation of actor starts: 0 for the first start of a fresh run (the
/// seeds of `--seed` as they are), another value for every restart and every resumed launch.
fn incarnation(launches: u64, restarts: u32) -> u64 {
    ((launches - 1) << 32) | restarts as u64
}

/// Starts actor `idx` with the supervised-only options: a fresh seed stream per incarnation,
/// and no waiting for a lost learner (a learner that dies takes its own actors with it).
fn start_slot(binary: &PathBuf, args: &[String], idx: u32, incarnation: u64) -> anyhow::Result<ActorChild> {
    let mut args = args.to_vec();
    args.extend(["--incarnation".to_string(), incarnation.to_string(), "--reconnect-timeout-s".into(), "0".into()]);
    let child = spawn_actor(binary, &args, idx)?;
    tracing::info!(actor = idx, pid = child.child.id().unwrap_or(0), incarnation, "actor started");
    Ok(child)
}

/// The control plane: starts the actors, watches them and `shutdown`, restarts actors that
/// die (with backoff, up to `actors.max_restarts` each), and once training is done waits for
/// the actors to exit (stopping those that do not).
///
/// A stop asked of `shutdown` raises `stop` (the training thread finishes the run); a forced
/// end kills the actors and returns [`Forced`] at once, in any phase. It installs no signal
/// handler (the learner binary does, and turns signals into `shutdown` requests). An actor
/// that dies after its last restart raises `stop` too, and makes the result an error.
pub async fn supervise(
    config: &LearnerConfig,
    actor_args: Vec<Vec<String>>,
    plan: Supervision,
    shutdown: Shutdown,
    stop: Arc<AtomicBool>,
    mut training_done: tokio::sync::oneshot::Receiver<()>,
) -> anyhow::Result<()> {
    let forced = shutdown.forced();
    tokio::pin!(forced);
    let stopped = shutdown.stopped();
    tokio::pin!(stopped);
    let mut stop_seen = false;
    let mut slots: Vec<Slot> = Vec::new();
    // Asked to stop before the actors were started (during set-up): start none.
    let binary = if actor_args.is_empty() || shutdown.is_set() { None } else { Some(actor_binary(config)?) };
    if let Some(binary) = &binary {
        for (idx, args) in actor_args.iter().enumerate() {
            let idx = idx as u32;
            let chunks_at_start = plan.counters.chunks_from(idx);
            let child = start_slot(binary, args, idx, incarnation(plan.launches, 0))?;
            let started = tokio::time::Instant::now();
            slots.push(Slot {
                idx,
                child: Some(child),
                started,
                restart_at: None,
                restarts: 0,
                quick_deaths: 0,
                chunks_at_start,
                crashes: Crashes::default(),
            });
        }
        tracing::info!(actors = slots.len(), envs_per_actor = config.actors.envs_per_actor, "actors started");
    }
    let max_restarts = config.actors.max_restarts;
    let base_backoff = Duration::from_secs_f64(config.actors.restart_backoff_s);
    let mut failure: Option<String> = None;
    // Children are polled rather than awaited: cheap at this rate, and it keeps them in one
    // plain Vec that the loop can change.
    let mut poll = tokio::time::interval(Duration::from_millis(200));
    loop {
        tokio::select! {
            _ = &mut training_done => break,
            _ = &mut forced => {
                // Forced: the training thread may be deep in a long update; do not wait for
                // it. The run's services are cleaned up as a dead node's by the next learner
                // of the same run.
                kill_all(&mut slots);
                return Err(Forced.into());
            }
            _ = &mut stopped, if !stop_seen => {
                stop_seen = true;
                stop.store(true, Ordering::Relaxed);
            }
            _ = poll.tick() => {
                let now = tokio::time::Instant::now();
                let stopping = stop.load(Ordering::Relaxed);
                for slot in &mut slots {
                    if let Some(child) = &mut slot.child {
                        let (how, code) = match child.child.try_wait() {
                            Ok(None) => continue,
                            Ok(Some(status)) => (describe(&status), status.code()),
                            Err(e) => (e.to_string(), None),
                        };
                        let said = child.last_stderr_lines().await;
                        slot.child = None;
                        if stopping {
                            tracing::info!(actor = slot.idx, "actor exited while the run stops ({how})");
                            continue;
                        }
                        // Whatever it was sending when it died never arrived whole: a chunk
                        // reaches the learner only once it is completely written.
                        let delivered = plan.counters.chunks_from(slot.idx) > slot.chunks_at_start;
                        let same = slot.crashes.record(code, delivered, said.last().map(String::as_str));
                        if same >= SAME_CRASH_STARTS {
                            failure = Some(format!(
                                "actor {} failed the same way on its last {same} starts, each ending ({how}) before it delivered a chunk, with the same last stderr line: stopping the run rather than restarting it again (actors.max_restarts = {max_restarts}){}",
                                slot.idx,
                                quote(&said)
                            ));
                            tracing::error!("{}", failure.as_deref().unwrap_or_default());
                            stop.store(true, Ordering::Relaxed);
                            continue;
                        }
                        if slot.restarts >= max_restarts {
                            failure = Some(format!(
                                "actor {} died and had been restarted {} times already (actors.max_restarts = {max_restarts}); the last death: {how}: stopping the run{}",
                                slot.idx,
                                slot.restarts,
                                quote(&said)
                            ));
                            tracing::error!("{}", failure.as_deref().unwrap_or_default());
                            stop.store(true, Ordering::Relaxed);
                            continue;
                        }
                        let lived = now.duration_since(slot.started);
                        slot.quick_deaths = if lived < HEALTHY_AFTER { slot.quick_deaths + 1 } else { 1 };
                        let backoff = base_backoff.saturating_mul(1 << (slot.quick_deaths - 1).min(16)).min(MAX_BACKOFF);
                        let mut last = said.last().map_or(String::new(), |l| format!("; its last stderr line: {l}"));
                        if same >= 2 {
                            last.push_str(&format!("; the same crash {same} starts in a row, {SAME_CRASH_STARTS} stop the run"));
                        }
                        tracing::warn!(
                            actor = slot.idx,
                            "actor died after {:.1}s ({how}{last}); restarting it in {:.1}s (restart {} of at most {max_restarts})",
                            lived.as_secs_f64(),
                            backoff.as_secs_f64(),
                            slot.restarts + 1
                        );
                        slot.restart_at = Some(now + backoff);
                    } else if let Some(at) = slot.restart_at {
                        if stopping {
                            slot.restart_at = None;
                        } else if now >= at {
                            slot.restart_at = None;
                            slot.restarts += 1;
                            plan.restarts.fetch_add(1, Ordering::Relaxed);
                            let binary = binary.as_ref().expect("slots exist only with a binary");
                            slot.chunks_at_start = plan.counters.chunks_from(slot.idx);
                            match start_slot(binary, &actor_args[slot.idx as usize], slot.idx, incarnation(plan.launches, slot.restarts)) {
                                Ok(child) => {
                                    slot.child = Some(child);
                                    slot.started = now;
                                }
                                Err(e) => {
                                    failure = Some(format!("cannot restart actor {}: {e:#}", slot.idx));
                                    stop.store(true, Ordering::Relaxed);
                                }
                            }
                        }
                    }
                }
            }
        }
    }
    // Training is over and the shutdown control is out: give the actors time to exit (a
    // forced end still ends it at once).
    tokio::select! {
        _ = reap(&mut slots) => {}
        _ = &mut forced => {
            kill_all(&mut slots);
            return Err(Forced.into());
        }
    }
    match failure {
        Some(failure) => anyhow::bail!(failure),
        None => Ok(()),
    }
}

/// Waits for every actor to exit, up to 10 s for all of them; sends SIGTERM (then SIGKILL after
/// 3 s) to one that does not.
async fn reap(slots: &mut [Slot]) {
    let deadline = tokio::time::Instant::now() + Duration::from_secs(10);
    for slot in slots {
        let Some(child) = &mut slot.child else { continue };
        match tokio::time::timeout_at(deadline, child.child.wait()).await {
            Ok(Ok(status)) if status.success() => {}
            Ok(Ok(status)) => tracing::warn!(actor = slot.idx, "actor ended with {}", describe(&status)),
            Ok(Err(e)) => tracing::warn!(actor = slot.idx, "cannot wait for actor: {e}"),
            Err(_) => {
                tracing::warn!(actor = slot.idx, "actor did not exit after shutdown; sending SIGTERM");
                terminate(&child.child);
                if tokio::time::timeout(Duration::from_secs(3), child.child.wait()).await.is_err() {
                    let _ = child.child.kill().await;
                }
            }
        }
    }
}

/// Sends SIGKILL to every actor still running, without waiting.
fn kill_all(slots: &mut [Slot]) {
    for slot in slots {
        if let Some(child) = &mut slot.child {
            let _ = child.child.start_kill();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_same_crash_is_the_same_exit_and_last_line_up_to_digits_with_nothing_delivered() {
        let mut c = Crashes::default();
        let line = |pid: u32| format!("2026-12-24T18:00:0{pid}Z ERROR actor: cannot open the env (pid {pid}0{pid})");
        assert_eq!(c.record(Some(1), false, Some(&line(1))), 1);
        assert_eq!(c.record(Some(1), false, Some(&line(2))), 2, "timestamps and pids differ");
        assert_eq!(c.record(Some(1), false, Some(&line(3))), 3);
        // Another line, another status, a chunk delivered, a signal or silence starts over.
        assert_eq!(c.record(Some(1), false, Some("error: something else")), 1);
        assert_eq!(c.record(Some(2), false, Some("error: something else")), 1);
        assert_eq!(c.record(Some(2), true, Some("error: something else")), 0);
        assert_eq!(c.record(Some(2), false, Some("error: something else")), 1);
        assert_eq!(c.record(None, false, Some("error: something else")), 0);
        assert_eq!(c.record(Some(2), false, None), 0);
        assert_eq!(c.record(Some(2), false, Some("")), 0);
    }

    #[test]
    fn kept_lines_lose_their_colour_codes_and_are_cut_when_long() {
        assert_eq!(plain("\u{1b}[2m2026\u{1b}[0m \u{1b}[31mERROR\u{1b}[0m actor: gone\r\n"), "2026 ERROR actor: gone");
        assert_eq!(plain("   \n"), "");
        assert_eq!(plain("    raise ValueError(x)\n"), "    raise ValueError(x)");
        let long = plain(&"x".repeat(1000));
        assert_eq!(long.chars().count(), TAIL_LINE_CHARS + 1);
        assert!(long.ends_with('…'));
        assert_eq!(mask_digits("actor 12 after 0.35 s"), "actor # after #.# s");
        assert_eq!(quote(&[]), " (it wrote nothing to stderr)");
        assert_eq!(quote(&["a".into(), "b".into()]), "; its last stderr lines:\n    | a\n    | b");
    }

    #[test]
    fn the_hand_start_hint_names_the_configured_interpreter() {
        let configs = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/configs");
        let set = ["gym.python=\"/opt/acr/bin/python\"".to_string(), "run.name=\"gp\"".to_string()];
        let gym = LearnerConfig::load(&configs.join("gym-pusher.toml"), &set).unwrap();
        assert_eq!(hand_start_hint(&gym), format!("/opt/acr/bin/python -m acr_actor --run-id gp -n {}", gym.actors.envs_per_actor));
        let task = LearnerConfig::load(&configs.join("pusher.toml"), &[]).unwrap();
        assert!(hand_start_hint(&task).starts_with("actor --env pusher -n "), "{}", hand_start_hint(&task));
    }

    #[test]
    fn a_missing_interpreter_is_refused_as_bad_input_naming_it() {
        let e = check_python(Path::new("/nonexistent/acr-test/python3")).unwrap_err();
        assert!(e.downcast_ref::<BadInput>().is_some(), "{e:#}");
        let text = format!("{e:#}");
        assert!(text.contains("gym.python = \"/nonexistent/acr-test/python3\": cannot run it"), "{text}");
        assert!(text.contains("pip install -e 'python/acr_actor[mujoco]'") && text.contains("--set gym.python="), "{text}");
    }

    #[test]
    fn an_interpreter_that_is_no_python_is_refused_as_bad_input() {
        // `/bin/sh -c SCRIPT` runs the check as a shell script: it fails, and says so.
        let e = check_python(Path::new("/bin/sh")).unwrap_err();
        assert!(e.downcast_ref::<BadInput>().is_some(), "{e:#}");
        assert!(format!("{e:#}").contains("did not run the check `import acr_actor`"), "{e:#}");
    }
}
