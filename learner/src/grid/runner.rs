//! Runs cells: each one a real `learner` process, at most `jobs` at a time, with the
//! resume-or-skip rule, so that a grid stopped at any moment goes on where it left off.
//!
//! For each cell, in the grid's order: take its lock (a cell held by another process, another
//! runner or a learner still shutting down, waits until it is free); look at its folder
//! ([`super::cell::state`]): **done** is skipped, **not started** is started with `learner
//! --config F --run-dir DIR --set …`, **interrupted** is continued with `learner --resume DIR
//! --config F --set …` (the same overrides: the learner refuses a config that differs from its
//! checkpoint's) — unless its final checkpoint says it had finished, then its `summary.json` is
//! written from it ([`super::cell::finish_from_checkpoint`]). Before anything runs, every
//! cell's config is resolved by the learner, and a cell folder run with other settings than
//! the grid now gives it is an error naming the cell and the field.
//!
//! The learner's stdout and stderr are appended to `<cell>/learner.log`; each launch is
//! recorded in `<cell>/cell.json` ([`super::cell::CellRecord`]). Before each launch, iceoryx2
//! files a dead process of the cell's run left behind are removed
//! ([`super::cell::remove_stale_ipc_files`]; the lock says none of its processes lives). A learner that fails is
//! resumed up to `retries` more times, then the cell counts as failed and the others go on.
//!
//! # Stopping
//! SIGINT or SIGTERM (Ctrl-C): no new learner starts; each running one gets SIGINT, writes a
//! checkpoint and its summary (`stopped_early`) and exits; then the runner exits (130). A
//! second signal forwards a second SIGINT (the learner then exits at once). Each learner runs
//! in a process group of its own (a terminal's Ctrl-C reaches the runner only) with SIGTERM as
//! its parent-death signal, so a runner killed with SIGKILL stops its learners the same way. A
//! learner killed with SIGKILL loses what it did since its newest checkpoint; `run` resumes it
//! from there.

use std::collections::VecDeque;
use std::io::Write;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use anyhow::Context;

use super::cell::{self, CellLock, CellRecord, CellState, Launch};
use super::plan::{self, Cell, Learner, ResolvedCell};
use super::spec::Grid;

/// What the runner needs from outside.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Learners at once.
    pub jobs: usize,
    /// Resumes of a failed learner within this invocation before its cell counts as failed.
    pub retries: u32,
    /// A progress line at least this often while cells run.
    pub progress_every: Duration,
}

/// How a run of the runner ended.
#[derive(Debug, Clone, Default)]
pub struct RunSummary {
    pub total: usize,
    /// Done at the end (already done before included).
    pub done: usize,
    /// Cells whose learner failed more than `retries` times, with the last reason.
    pub failed: Vec<(String, String)>,
    /// A signal stopped the runner.
    pub stopped: bool,
}

static SIGNALS: AtomicUsize = AtomicUsize::new(0);

extern "C" fn on_signal(_signal: libc::c_int) {
    SIGNALS.fetch_add(1, Ordering::SeqCst);
}

/// Counts SIGINT and SIGTERM instead of dying of them.
fn install_signal_handlers() -> anyhow::Result<()> {
    for signal in [libc::SIGINT, libc::SIGTERM] {
        // SAFETY: a zeroed `sigaction` is a valid starting value; the handler only touches an
        // atomic, which is async-signal-safe.
        let rc = unsafe {
            let mut action: libc::sigaction = std::mem::zeroed();
            action.sa_sigaction = on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t;
            action.sa_flags = libc::SA_RESTART;
            libc::sigemptyset(&mut action.sa_mask);
            libc::sigaction(signal, &action, std::ptr::null_mut())
        };
        if rc != 0 {
            return Err(std::io::Error::last_os_error()).context("cannot install the signal handlers");
        }
    }
    Ok(())
}

/// `--jobs` by default: the cores this process may use divided by the cores one cell needs
/// ([`cores_per_cell`]), at least one.
pub fn default_jobs(cells: &[ResolvedCell]) -> usize {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    (cores as f64 / cores_per_cell(cells)).floor().max(1.0) as usize
}

/// The cores one cell needs: its learner's training thread takes a whole core, and a quarter
/// of a core per actor process is kept free beside it for the actors, the learner's other
/// threads and evaluation bursts (`1 + processes / 4`: 1.5 with the default two actors, so one
/// cell on 2 cores, two on 4, ten on 16). Measured here (release build, replay ratio 1, the
/// task configs' networks, 20k-step runs on ReacherVertical and Pusher): the learner process
/// used 0.88–0.94 of a core over 40–80 s, each actor process under 0.02 (they wait for the learner
/// most of the time).
pub fn cores_per_cell(cells: &[ResolvedCell]) -> f64 {
    let actors = cells
        .iter()
        .filter_map(|c| c.resolved.get("actors")?.get("processes")?.as_integer())
        .max()
        .unwrap_or(2);
    1.0 + 0.25 * actors as f64
}

/// Resolves `selected` and refuses cell folders that were run with other settings.
pub fn prepare(grid: &Grid, learner: &Learner, selected: &[Cell]) -> anyhow::Result<Vec<ResolvedCell>> {
    let resolved = plan::resolve(grid, learner, selected, |c| cell::folder_run_name(&c.dir))?;
    let mut stale = Vec::new();
    for rc in &resolved {
        if let Some(folder) = cell::folder_config(&rc.cell.dir)?
            && let Some((field, ours, theirs)) = cell::config_mismatch(&rc.resolved, &folder)
        {
            stale.push(format!(
                "cell {}: `{field}` is {ours} in the grid but {theirs} in {}",
                rc.cell.id(),
                rc.cell.dir.join("config.toml").display()
            ));
        }
    }
    if !stale.is_empty() {
        anyhow::bail!(
            "grid {}: {} cell folder(s) were run with other settings than the grid gives them now; \
             restore the grid file, or remove those folders to run them again:\n  {}",
            grid.path.display(),
            stale.len(),
            stale.join("\n  ")
        );
    }
    Ok(resolved)
}

/// A cell whose learner is running.
struct Running {
    idx: usize,
    child: Child,
    /// Held until the learner is reaped (the learner holds it too).
    _lock: CellLock,
    record: CellRecord,
    started: Instant,
}

/// How `learner` is started for a cell.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Mode {
    Fresh,
    Resume,
}

fn hostname() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname").map(|h| h.trim().to_string()).unwrap_or_else(|_| "unknown".into())
}

fn slurm_job() -> Option<String> {
    let job = std::env::var("SLURM_JOB_ID").ok()?;
    Some(match std::env::var("SLURM_ARRAY_TASK_ID") {
        Ok(task) => format!("{job} (array task {task})"),
        Err(_) => job,
    })
}

/// Starts the learner of `rc` (see the module docs for the process set-up).
fn launch(rc: &ResolvedCell, lock: &CellLock, mode: Mode, learner: &Path, attempt: u32) -> anyhow::Result<Child> {
    let dir = &rc.cell.dir;
    let log_path = dir.join("learner.log");
    let mut log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&log_path)
        .with_context(|| format!("cannot open {}", log_path.display()))?;
    let mut cmd = Command::new(learner);
    match mode {
        Mode::Fresh => cmd.arg("--config").arg(&rc.cell.config).arg("--run-dir").arg(dir),
        Mode::Resume => cmd.arg("--resume").arg(dir).arg("--config").arg(&rc.cell.config),
    };
    for set in &rc.overrides {
        cmd.arg("--set").arg(set);
    }
    writeln!(
        log,
        "=== acr-grid: cell {}, {} (attempt {attempt}) at unix time {:.0}: {:?}",
        rc.cell.id(),
        if mode == Mode::Fresh { "fresh start" } else { "resume" },
        cell::now_unix(),
        cmd
    )?;
    // With the cell's lock held no process of its run lives (unless actors are started by
    // hand), so any iceoryx2 file of the run is a dead process's leftover.
    let local_actors = rc.resolved.get("actors").and_then(|a| a.get("processes")).and_then(|p| p.as_integer()) != Some(0);
    if local_actors {
        // Where iceoryx2 keeps the run's files: shared memory, and this user's root folder.
        let ipc_dirs = protocol::names::ipc_dirs();
        let dirs: Vec<&Path> = ipc_dirs.iter().map(Path::new).collect();
        let removed = cell::remove_stale_ipc_files(&rc.run_name, &dirs);
        if removed > 0 {
            writeln!(log, "=== acr-grid: removed {removed} iceoryx2 file(s) of run {} left by a process that died", rc.run_name)?;
        }
    }
    let parent = std::process::id() as libc::pid_t;
    let lock_fd = lock.raw_fd();
    // SAFETY: only async-signal-safe calls between fork and exec (setpgid, prctl, getppid,
    // fcntl), no allocation.
    unsafe {
        cmd.pre_exec(move || {
            // Its own process group: a terminal's Ctrl-C goes to the runner, which forwards it.
            if libc::setpgid(0, 0) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            // SIGTERM when the runner dies (even of SIGKILL): the learner stops cleanly.
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM as libc::c_ulong, 0, 0, 0) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            if libc::getppid() != parent {
                // The runner died before the prctl took effect.
                return Err(std::io::Error::from_raw_os_error(libc::ESRCH));
            }
            // The cell's lock stays held while the learner (and its actors) live.
            if libc::fcntl(lock_fd, libc::F_SETFD, 0) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    let child = cmd
        .stdin(Stdio::null())
        .stdout(log.try_clone()?)
        .stderr(log)
        // Plain text in the log file.
        .env("NO_COLOR", "1")
        .spawn()
        .with_context(|| format!("cannot start the learner {}", learner.display()))?;
    Ok(child)
}

/// The last `error:` line of a learner log (what the learner said when it failed).
fn last_error(dir: &Path) -> Option<String> {
    let text = std::fs::read_to_string(dir.join("learner.log")).ok()?;
    text.lines().rev().take(200).find(|l| l.starts_with("error: ")).map(|l| l.trim_start_matches("error: ").to_string())
}

fn describe(status: &std::process::ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (status.code(), status.signal()) {
        (Some(code), _) => format!("exit status {code}"),
        (None, Some(signal)) => format!("killed by signal {signal}"),
        _ => "ended".into(),
    }
}

fn fmt_duration(s: f64) -> String {
    let s = s.max(0.0).round() as u64;
    if s >= 3600 {
        format!("{}h{:02}m", s / 3600, (s % 3600) / 60)
    } else if s >= 60 {
        format!("{}m{:02}s", s / 60, s % 60)
    } else {
        format!("{s}s")
    }
}

/// The progress of the grid: done / running / left, and the time left, estimated from the
/// finished cells' wall time per environment step.
struct Progress {
    name: String,
    /// Per cell: its budget, and for finished cells their wall seconds (from `cell.json`).
    budgets: Vec<u64>,
    finished_wall: Vec<Option<f64>>,
    done: Vec<bool>,
    jobs: usize,
    last_print: Instant,
}

impl Progress {
    fn eta(&self, running: &[(usize, u64)]) -> Option<f64> {
        let (wall, steps) = self
            .finished_wall
            .iter()
            .zip(&self.budgets)
            .filter_map(|(w, b)| w.map(|w| (w, *b as f64)))
            .fold((0.0, 0.0), |(a, b), (w, s)| (a + w, b + s));
        if wall <= 0.0 || steps <= 0.0 {
            return None;
        }
        let per_step = wall / steps;
        let left: f64 = (0..self.budgets.len())
            .filter(|&i| !self.done[i])
            .map(|i| {
                let got = running.iter().find(|r| r.0 == i).map_or(0, |r| r.1);
                self.budgets[i].saturating_sub(got) as f64
            })
            .sum();
        let cells_left = self.done.iter().filter(|d| !**d).count().max(1);
        Some(left * per_step / self.jobs.min(cells_left) as f64)
    }

    fn line(&self, running: &[(usize, u64)], cells: &[ResolvedCell], event: &str) -> String {
        let n_done = self.done.iter().filter(|d| **d).count();
        let total = self.done.len();
        let left = total - n_done - running.len();
        let eta = match self.eta(running) {
            Some(s) => format!("ETA {}", fmt_duration(s)),
            None if n_done == total => "finished".into(),
            None => "ETA after the first finished cell".into(),
        };
        let mut text = format!("[{}] {n_done}/{total} done · {} running · {left} to start · {eta}", self.name, running.len());
        if event.is_empty() {
            for (i, steps) in running {
                text.push_str(&format!(" · {} {}/{}", cells[*i].cell.id(), steps, self.budgets[*i]));
            }
        } else {
            text.push_str(" · ");
            text.push_str(event);
        }
        text
    }
}

/// Runs `cells` (already [`prepare`]d) to the end, or until a signal stops the runner.
pub fn run_cells(grid: &Grid, learner: &Learner, cells: &[ResolvedCell], opts: &RunOptions) -> anyhow::Result<RunSummary> {
    install_signal_handlers()?;
    let jobs = opts.jobs.max(1);
    let mut progress = Progress {
        name: grid.file.name.clone(),
        budgets: cells.iter().map(|c| c.cell.budget).collect(),
        finished_wall: Vec::new(),
        done: Vec::new(),
        jobs,
        last_print: Instant::now(),
    };
    let mut queue: VecDeque<usize> = VecDeque::new();
    for (i, rc) in cells.iter().enumerate() {
        let done = cell::state(&rc.cell.dir, rc.cell.budget) == CellState::Done;
        progress.done.push(done);
        let mut record = CellRecord::read(&rc.cell.dir)?;
        if let Some(record) = &mut record {
            // A launch a killed runner could not see end (done cells only: the others are
            // settled when their lock is taken).
            if done && !CellLock::is_held(&rc.cell.dir) && record.settle(&rc.cell.dir, true) {
                record.write(&rc.cell.dir)?;
            }
        }
        let wall = if done { record.map(|r| r.wall_s()).filter(|w| *w > 0.0) } else { None };
        progress.finished_wall.push(wall);
        if !done {
            queue.push_back(i);
        }
    }
    let mut summary = RunSummary { total: cells.len(), ..Default::default() };
    let mut running: Vec<Running> = Vec::new();
    let mut deferred: Vec<usize> = Vec::new();
    let mut attempts = vec![0u32; cells.len()];
    let mut last_failure: Vec<Option<String>> = vec![None; cells.len()];
    let mut signals_seen = 0;
    let mut told_waiting = false;
    let mut last_deferred_check = Instant::now();
    let steps_of = |r: &Running| -> (usize, u64) {
        let dir = &cells[r.idx].cell.dir;
        let steps = cell::read_metrics(&dir.join("metrics.jsonl"))
            .ok()
            .and_then(|l| l.last().and_then(|v| v["env_steps"].as_u64()))
            .unwrap_or(0);
        (r.idx, steps)
    };
    eprintln!("{}", progress.line(&[], cells, &format!("{jobs} at a time")));

    loop {
        // Signals: stop starting, forward SIGINT to the learners.
        let signals = SIGNALS.load(Ordering::SeqCst);
        if signals > signals_seen {
            signals_seen = signals;
            summary.stopped = true;
            for r in &running {
                // SAFETY: kill(2) on a child this process started and has not reaped.
                unsafe { libc::kill(r.child.id() as libc::pid_t, libc::SIGINT) };
            }
            if signals == 1 {
                eprintln!(
                    "[{}] stopping: {} running learner(s) checkpoint and stop; `acr-grid run` continues the grid (signal again to force)",
                    grid.file.name,
                    running.len()
                );
            } else {
                eprintln!("[{}] forced: the learners exit at once", grid.file.name);
            }
        }

        // Reap learners that ended.
        let mut i = 0;
        while i < running.len() {
            let Some(status) = running[i].child.try_wait()? else {
                i += 1;
                continue;
            };
            let mut r = running.swap_remove(i);
            let rc = &cells[r.idx];
            let state = cell::state(&rc.cell.dir, rc.cell.budget);
            let outcome = if state == CellState::Done {
                "done".to_string()
            } else if summary.stopped {
                "stopped".to_string()
            } else {
                let why = last_error(&rc.cell.dir).unwrap_or_else(|| format!("the learner ended with {}", describe(&status)));
                format!("failed: {} ({why})", describe(&status))
            };
            if let Some(launch) = r.record.launches.last_mut() {
                launch.ended_at = Some(cell::now_unix());
                launch.outcome = Some(outcome.clone());
            }
            r.record.write(&rc.cell.dir)?;
            let wall = r.started.elapsed().as_secs_f64();
            let event = if state == CellState::Done {
                progress.done[r.idx] = true;
                progress.finished_wall[r.idx] = Some(r.record.wall_s());
                format!("finished {} in {}", rc.cell.id(), fmt_duration(wall))
            } else if summary.stopped {
                format!("stopped {} ({})", rc.cell.id(), describe(&status))
            } else if attempts[r.idx] <= opts.retries && status.code() != Some(i32::from(protocol::exit::BAD_INPUT)) {
                // (A learner that refused its input, exit 2, would refuse it again: no retry.)
                queue.push_front(r.idx);
                format!("{} {outcome}; resuming it (retry {} of {})", rc.cell.id(), attempts[r.idx], opts.retries)
            } else {
                last_failure[r.idx] = Some(outcome.clone());
                format!("{} {outcome}; giving up on it (log: {})", rc.cell.id(), rc.cell.dir.join("learner.log").display())
            };
            let now: Vec<(usize, u64)> = running.iter().map(steps_of).collect();
            eprintln!("{}", progress.line(&now, cells, &event));
            progress.last_print = Instant::now();
        }

        // Cells held by other processes: back in the queue once free.
        if last_deferred_check.elapsed() >= Duration::from_secs(1) {
            last_deferred_check = Instant::now();
            deferred.retain(|&idx| {
                if CellLock::is_held(&cells[idx].cell.dir) {
                    true
                } else {
                    queue.push_front(idx);
                    false
                }
            });
        }

        // Start cells while there is room.
        while !summary.stopped && running.len() < jobs {
            let Some(idx) = queue.pop_front() else { break };
            let rc = &cells[idx];
            let Some(lock) = CellLock::try_acquire(&rc.cell.dir)? else {
                eprintln!(
                    "[{}] {} is held by another process (a runner, or a learner still stopping); waiting for it",
                    grid.file.name,
                    rc.cell.id()
                );
                deferred.push(idx);
                continue;
            };
            let state = cell::state(&rc.cell.dir, rc.cell.budget);
            if let Some(mut record) = CellRecord::read(&rc.cell.dir)?
                && record.settle(&rc.cell.dir, state == CellState::Done)
            {
                record.write(&rc.cell.dir)?;
            }
            let mode = match state {
                CellState::Done => {
                    progress.done[idx] = true;
                    eprintln!("[{}] {} was finished by another process", grid.file.name, rc.cell.id());
                    continue;
                }
                CellState::NotStarted => Mode::Fresh,
                CellState::Interrupted { .. } => {
                    if let Some(checkpoint) = cell::finish_from_checkpoint(&rc.cell.dir, rc.cell.budget)? {
                        let mut record = CellRecord::read(&rc.cell.dir)?.unwrap_or_default();
                        record.cell = rc.cell.id();
                        record.run_name = rc.run_name.clone();
                        record.finished_from_checkpoint = Some(checkpoint.display().to_string());
                        record.write(&rc.cell.dir)?;
                        progress.done[idx] = true;
                        eprintln!(
                            "[{}] {} had finished (final checkpoint {}) without writing summary.json; wrote it from the checkpoint",
                            grid.file.name,
                            rc.cell.id(),
                            checkpoint.display()
                        );
                        continue;
                    }
                    Mode::Resume
                }
            };
            attempts[idx] += 1;
            let mut record = CellRecord::read(&rc.cell.dir)?.unwrap_or_default();
            record.cell = rc.cell.id();
            record.run_name = rc.run_name.clone();
            // The launch is on record before the learner starts: a runner killed between the two
            // leaves an open launch (closed by the next runner), never a learner's files with
            // no launch of their own, which the next runner would count as a resume.
            record.launches.push(Launch {
                mode: if mode == Mode::Fresh { "fresh".into() } else { "resume".into() },
                started_at: cell::now_unix(),
                ended_at: None,
                outcome: None,
                host: hostname(),
                slurm_job: slurm_job(),
                pid: None,
            });
            record.write(&rc.cell.dir)?;
            let child = match launch(rc, &lock, mode, &learner.path, attempts[idx]) {
                Ok(child) => child,
                Err(e) => {
                    if let Some(last) = record.launches.last_mut() {
                        last.ended_at = Some(cell::now_unix());
                        last.outcome = Some(format!("failed: the learner did not start ({e:#})"));
                    }
                    record.write(&rc.cell.dir)?;
                    return Err(e);
                }
            };
            if let Some(last) = record.launches.last_mut() {
                last.pid = Some(child.id());
            }
            record.write(&rc.cell.dir)?;
            let event = format!(
                "started {} ({})",
                rc.cell.id(),
                if mode == Mode::Fresh { "fresh".to_string() } else { "resuming".to_string() }
            );
            running.push(Running { idx, child, _lock: lock, record, started: Instant::now() });
            let now: Vec<(usize, u64)> = running.iter().map(|r| (r.idx, 0)).collect();
            eprintln!("{}", progress.line(&now, cells, &event));
            progress.last_print = Instant::now();
        }

        let waiting_only = running.is_empty() && queue.is_empty() && !deferred.is_empty();
        if running.is_empty() && (summary.stopped || (queue.is_empty() && deferred.is_empty())) {
            break;
        }
        if waiting_only && !told_waiting {
            told_waiting = true;
            eprintln!("[{}] waiting for {} cell(s) held by other processes", grid.file.name, deferred.len());
        }
        if progress.last_print.elapsed() >= opts.progress_every && !running.is_empty() {
            progress.last_print = Instant::now();
            let now: Vec<(usize, u64)> = running.iter().map(steps_of).collect();
            eprintln!("{}", progress.line(&now, cells, ""));
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    summary.done = cells.iter().filter(|c| cell::state(&c.cell.dir, c.cell.budget) == CellState::Done).count();
    summary.failed = cells
        .iter()
        .zip(&last_failure)
        .filter(|(c, _)| cell::state(&c.cell.dir, c.cell.budget) != CellState::Done)
        .filter_map(|(c, f)| f.clone().map(|f| (c.cell.id(), f)))
        .collect();
    Ok(summary)
}

/// Absolute form of `path` (for scripts run elsewhere).
pub fn absolute(path: &Path) -> PathBuf {
    std::path::absolute(path).unwrap_or_else(|_| path.to_path_buf())
}
