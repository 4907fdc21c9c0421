//! The grid runner on real processes: `acr-grid run` drives real `learner` runs (each with its
//! two actor processes), two at a time; killed mid-way (SIGKILL of a running learner, then of
//! the runner itself) and run again, every cell finishes exactly once, the killed one continues
//! from its checkpoint, and the report lists every cell. Then the smaller promises: a run that
//! died between its final checkpoint and its summary is not run again, a grid whose settings
//! changed under a finished cell is refused naming the field, a bad override is refused naming
//! the cell before anything runs, and `plot` draws a run.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use acr_tests::{Scratch, bin};
use serde_json::Value;

/// A tiny ACR / TD3 run on reacher-vertical (the fault tests' sizes): 200 random chunks,
/// 20 pre-training steps, small networks, an evaluation every 4000 steps of one episode.
fn task() -> String {
    format!(
        r#"
[run]
env = "reacher-vertical"

[actors]
processes = 2
envs_per_actor = 1
connect_timeout_s = 2
{training}
[checkpoint]
interval_updates = 1000
keep = 3
"#,
        training = acr_tests::tiny_training(&[("schedule.eval_interval", "4000")])
    )
}

/// About 10 s per cell on two cores with these sizes (tiny networks train at thousands of
/// updates per second): long enough to be killed mid-way.
const BUDGET: u64 = 40_000;

fn grid_text(name: &str, td3_extra: &str) -> String {
    format!(
        r#"
name = "{name}"
seeds = [0, 1]
schedule_from_budget = false
baseline_episodes = 5

[[tasks]]
name = "reacher-vertical"
config = "task.toml"
budget = {BUDGET}

[[methods]]
name = "acr-td3"
overrides = ['run.representation="acr"']

[[methods]]
name = "td3"
overrides = ['run.representation="identity"'{td3_extra}]
"#
    )
}

/// The iceoryx2 files of run `run` still present, in /dev/shm and anywhere under this user's
/// iceoryx2 root folder (its services/ and nodes/ folders too).
fn ipc_files_of(run: &str) -> Vec<String> {
    fn walk(dir: &Path, prefix: &str, out: &mut Vec<String>) {
        for entry in std::fs::read_dir(dir).into_iter().flatten().flatten() {
            let path = entry.path();
            if path.is_dir() {
                walk(&path, prefix, out);
            } else if entry.file_name().to_string_lossy().starts_with(prefix) {
                out.push(path.display().to_string());
            }
        }
    }
    let mut out = Vec::new();
    let prefix = protocol::names::file_prefix(&protocol::RunId::new(run).unwrap());
    for dir in protocol::names::ipc_dirs() {
        walk(Path::new(&dir), &prefix, &mut out);
    }
    out
}

unsafe extern "C" {
    fn kill(pid: i32, sig: i32) -> i32;
}

fn sigkill(pid: u32) {
    // SAFETY: kill(2) on a process this test started, or on a learner whose pid its runner
    // recorded and that the test has just seen alive.
    unsafe { kill(pid as i32, 9) };
}

fn alive(pid: u32) -> bool {
    // SAFETY: signal 0 only checks that the process exists.
    unsafe { kill(pid as i32, 0) == 0 }
}

fn read_json(path: &Path) -> Option<Value> {
    serde_json::from_str(&std::fs::read_to_string(path).ok()?).ok()
}

fn read_lines(path: &Path) -> Vec<Value> {
    std::fs::read_to_string(path)
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect()
}

/// The four cells of the test grid.
fn cell_dirs(runs: &Path, grid: &str) -> Vec<PathBuf> {
    let mut dirs = Vec::new();
    for method in ["acr-td3", "td3"] {
        for seed in [0, 1] {
            dirs.push(runs.join(grid).join("reacher-vertical").join(method).join(format!("seed-{seed}")));
        }
    }
    dirs
}

fn is_done(dir: &Path) -> bool {
    read_json(&dir.join("summary.json")).is_some_and(|s| s["stopped_early"] == false)
}

/// The pid of the cell's learner if the runner's record says one is running and it is alive.
fn running_pid(dir: &Path) -> Option<u32> {
    let record = read_json(&dir.join("cell.json"))?;
    let last = record["launches"].as_array()?.last()?.clone();
    if !last["ended_at"].is_null() {
        return None;
    }
    let pid = last["pid"].as_u64()? as u32;
    alive(pid).then_some(pid)
}

/// The cell has a checkpoint from stage 2 (after pre-training) and has trained a while since.
fn in_stage_two_with_checkpoint(dir: &Path) -> bool {
    let lines = read_lines(&dir.join("metrics.jsonl"));
    let checkpoints = std::fs::read_dir(dir.join("checkpoints")).map(|d| d.count()).unwrap_or(0);
    // A checkpoint after collection, one after pre-training, one every 1000 updates.
    checkpoints >= 3 && lines.iter().any(|l| l["stage"] == "policy" && l["updates"].as_u64() > Some(1500))
}

fn wait_until(what: &str, limit: Duration, log: &Path, mut ok: impl FnMut() -> bool) {
    let deadline = Instant::now() + limit;
    while !ok() {
        assert!(
            Instant::now() < deadline,
            "{what}: not within {limit:?}; runner log:\n{}",
            std::fs::read_to_string(log).unwrap_or_default()
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

struct Runner {
    child: Child,
    log: PathBuf,
}

impl Runner {
    fn start(cwd: &Path, args: &[&str], log: PathBuf) -> Self {
        let child = Command::new(bin("acr-grid"))
            .args(args)
            .current_dir(cwd)
            .stdout(Stdio::null())
            .stderr(File::create(&log).unwrap())
            .spawn()
            .expect("acr-grid starts");
        Self { child, log }
    }
    fn wait(&mut self, limit: Duration) -> std::process::ExitStatus {
        let deadline = Instant::now() + limit;
        loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                return status;
            }
            assert!(Instant::now() < deadline, "acr-grid still running after {limit:?}:\n{}", self.log());
            std::thread::sleep(Duration::from_millis(200));
        }
    }
    fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }
}

impl Drop for Runner {
    fn drop(&mut self) {
        if self.child.try_wait().ok().flatten().is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

fn acr_grid(cwd: &Path, args: &[&str]) -> std::process::Output {
    Command::new(bin("acr-grid")).args(args).current_dir(cwd).output().expect("acr-grid starts")
}

#[test]
fn a_grid_killed_mid_way_runs_again_and_every_cell_finishes_exactly_once() {
    let scratch = Scratch::new("grid-kill");
    let dir = scratch.path();
    scratch.write("task.toml", &task());
    let grid = "kill";
    scratch.write("grid.toml", &grid_text(grid, ""));
    let runs = dir.join("runs");
    let cells = cell_dirs(&runs, grid);
    let args = ["run", "grid.toml", "--runs-dir", "runs", "--jobs", "2", "--retries", "0", "--progress-interval-s", "1"];

    // First run: SIGKILL the learner of the first cell to be well into stage 2 ...
    let mut first = Runner::start(dir, &args, dir.join("runner-1.log"));
    let mut victim = None;
    wait_until("a cell in stage 2 with a checkpoint", Duration::from_secs(240), &first.log, || {
        victim = cells.iter().position(|c| running_pid(c).is_some() && in_stage_two_with_checkpoint(c));
        victim.is_some()
    });
    let victim = victim.unwrap();
    let victim_pid = running_pid(&cells[victim]).unwrap();
    sigkill(victim_pid);
    // ... then, once another cell is done and one is running, SIGKILL the runner.
    wait_until("a done cell and a running one", Duration::from_secs(240), &first.log, || {
        cells.iter().enumerate().any(|(i, c)| i != victim && is_done(c))
            && cells.iter().enumerate().any(|(i, c)| i != victim && running_pid(c).is_some() && !is_done(c))
    });
    let cut_short: Vec<usize> = (0..cells.len()).filter(|&i| running_pid(&cells[i]).is_some() && !is_done(&cells[i])).collect();
    sigkill(first.child.id());
    first.wait(Duration::from_secs(10));
    let first_log = first.log();
    assert!(first_log.contains("giving up on it"), "the killed learner's cell was reported failed:\n{first_log}");

    // What the first run left: done cells, the SIGKILLed learner's cell, the cells whose
    // learners got SIGTERM when their runner died (they may still be stopping now).
    let done_before: Vec<usize> = (0..cells.len()).filter(|&i| is_done(&cells[i]) && !cut_short.contains(&i)).collect();
    assert!(!done_before.is_empty());
    assert!(!is_done(&cells[victim]));
    let snapshot = |i: usize| {
        (
            std::fs::read(cells[i].join("metrics.jsonl")).unwrap(),
            std::fs::read(cells[i].join("summary.json")).unwrap(),
            read_json(&cells[i].join("cell.json")).unwrap()["launches"].as_array().unwrap().len(),
        )
    };
    let done_files: Vec<_> = done_before.iter().map(|&i| snapshot(i)).collect();
    let victim_metrics = std::fs::read_to_string(cells[victim].join("metrics.jsonl")).unwrap();

    // Second run, at once (a learner of the killed runner may still be stopping: its cell's
    // lock makes the new runner wait for it).
    let mut second = Runner::start(dir, &args, dir.join("runner-2.log"));
    let status = second.wait(Duration::from_secs(600));
    let log = second.log();
    assert!(status.success(), "{status:?}\n{log}");

    // Nothing done twice: the cells done before are as they were, with no new launch.
    for (&i, (metrics, summary, launches)) in done_before.iter().zip(&done_files) {
        assert_eq!(&std::fs::read(cells[i].join("metrics.jsonl")).unwrap(), metrics, "cell {i} ran again");
        assert_eq!(&std::fs::read(cells[i].join("summary.json")).unwrap(), summary, "cell {i} ran again");
        // (A launch whose end the killed runner did not see is closed by the second one.)
        let record = read_json(&cells[i].join("cell.json")).unwrap();
        assert_eq!(record["launches"].as_array().unwrap().len(), *launches, "cell {i} was launched again: {record}");
    }

    // The killed cell continued from its checkpoint: its metrics were appended to, the new part
    // starts with a "resume" line in stage 2 (updates done, steps past stage 1), and never goes
    // back below it; it ran once from 0 only.
    let after = std::fs::read_to_string(cells[victim].join("metrics.jsonl")).unwrap();
    assert!(after.starts_with(&victim_metrics), "metrics.jsonl of the killed cell was not appended to");
    let new_lines: Vec<Value> = after[victim_metrics.len()..].lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    let resume = &new_lines[0];
    assert_eq!(resume["stage"], "resume", "{resume}");
    let resumed_at = resume["env_steps"].as_u64().unwrap();
    assert!(resumed_at > 800 && resume["updates"].as_u64().unwrap() > 0, "resumed from a stage-2 checkpoint: {resume}");
    for line in &new_lines {
        assert!(line["env_steps"].as_u64().unwrap() >= resumed_at, "went back below the checkpoint: {line}");
    }
    let all: Vec<Value> = after.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    let from_zero = all.windows(2).filter(|w| w[1]["env_steps"].as_u64() < w[0]["env_steps"].as_u64() && w[1]["stage"] != "resume").count();
    assert_eq!(from_zero, 0, "the killed cell started over instead of resuming");

    // Every cell: finished once, at its budget, with every launch accounted for.
    let mut run_names = Vec::new();
    let mut intervals = Vec::new();
    for (i, cell) in cells.iter().enumerate() {
        let summary = read_json(&cell.join("summary.json")).unwrap();
        assert_eq!(summary["stopped_early"], false, "cell {i}: {summary}");
        assert!(summary["env_steps"].as_u64().unwrap() >= BUDGET, "cell {i}: {summary}");
        let record = read_json(&cell.join("cell.json")).unwrap();
        let launches = record["launches"].as_array().unwrap();
        let done: Vec<usize> = (0..launches.len()).filter(|&j| launches[j]["outcome"] == "done").collect();
        assert_eq!(done, vec![launches.len() - 1], "cell {i}: exactly one launch finished it, the last: {record}");
        for l in launches {
            if let (Some(s), Some(e)) = (l["started_at"].as_f64(), l["ended_at"].as_f64()) {
                intervals.push((s, e));
            }
        }
        // Each later launch resumed, or (a cell stopped before its first checkpoint) started
        // over in its folder from step 0: never more learner starts than launches.
        let lines = read_lines(&cell.join("metrics.jsonl"));
        let resumes = lines.iter().filter(|l| l["stage"] == "resume").count();
        let restarts = lines.windows(2).filter(|w| w[1]["env_steps"].as_u64() < w[0]["env_steps"].as_u64() && w[1]["stage"] != "resume").count();
        assert_eq!(launches[0]["mode"], "fresh", "cell {i}: {record}");
        assert!(resumes + restarts < launches.len(), "cell {i}: more learner starts in metrics.jsonl than launches: {record}");
        assert!(lines.iter().all(|l| l["rejected_messages"].as_u64() == Some(0)), "cell {i}: rejected messages");
        run_names.push(record["run_name"].as_str().unwrap().to_string());
    }
    let victim_record = read_json(&cells[victim].join("cell.json")).unwrap();
    let victim_launches = victim_record["launches"].as_array().unwrap();
    assert!(victim_launches[0]["outcome"].as_str().unwrap().starts_with("failed: killed by signal 9"), "{victim_record}");
    assert_eq!(victim_launches.len(), 2, "killed once, resumed once: {victim_record}");
    assert_eq!(victim_launches[1]["mode"], "resume", "{victim_record}");
    // Two learners ran at once (--jobs 2), under different run names, and left no services.
    let overlap = intervals.iter().enumerate().any(|(a, x)| intervals[a + 1..].iter().any(|y| x.0 < y.1 && y.0 < x.1));
    assert!(overlap, "no two learners ran at the same time: {intervals:?}");
    let mut unique = run_names.clone();
    unique.sort();
    unique.dedup();
    assert_eq!(unique.len(), cells.len(), "{run_names:?}");
    for name in &run_names {
        assert!(ipc_files_of(name).is_empty(), "left behind: {:?}", ipc_files_of(name));
    }

    // The report lists every cell.
    let table = read_json(&runs.join(grid).join("table.json")).unwrap();
    let rows = table.as_array().unwrap();
    assert_eq!(rows.len(), 2, "{table}");
    for row in rows {
        assert_eq!(row["seeds"], 2, "{row}");
        assert_eq!(row["seeds_expected"], 2, "{row}");
        for field in ["final_mean", "final_std", "auc_mean", "zero_mean", "random_mean", "best_mean"] {
            assert!(row[field].is_f64(), "{field}: {row}");
        }
        assert!(row["curve"].as_array().unwrap().len() >= 2, "{row}");
    }
    let report = std::fs::read_to_string(runs.join(grid).join("report.md")).unwrap();
    assert!(report.contains("None: every cell is done"), "{report}");
    for (method, seed) in [("acr-td3", 0), ("acr-td3", 1), ("td3", 0), ("td3", 1)] {
        assert!(report.contains(&format!("`reacher-vertical/{method}/seed-{seed}` | done")), "{report}");
    }
    for png in ["curves.png", "final.png"] {
        let bytes = std::fs::read(runs.join(grid).join(png)).unwrap();
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{png}");
    }

    // A learner that died after its final checkpoint, before summary.json: the cell is not run
    // again; its summary is written from the checkpoint with the same evaluations.
    let target = &cells[done_before[0]];
    let original = read_json(&target.join("summary.json")).unwrap();
    std::fs::remove_file(target.join("summary.json")).unwrap();
    let launches_before = read_json(&target.join("cell.json")).unwrap()["launches"].clone();
    let out = acr_grid(dir, &["run", "grid.toml", "--runs-dir", "runs", "--no-report"]);
    let err = acr_tests::stderr(&out);
    assert!(out.status.success(), "{err}");
    assert!(err.contains("without writing summary.json"), "{err}");
    let rebuilt = read_json(&target.join("summary.json")).unwrap();
    assert_eq!(rebuilt["eval_returns"], original["eval_returns"], "{rebuilt}");
    assert_eq!(rebuilt["env_steps"], original["env_steps"], "{rebuilt}");
    assert!(rebuilt["written_by"].as_str().unwrap().contains("final checkpoint"), "{rebuilt}");
    let record = read_json(&target.join("cell.json")).unwrap();
    assert_eq!(record["launches"], launches_before, "the cell was launched again");
    assert!(record["finished_from_checkpoint"].is_string(), "{record}");

    // The grid changed under finished cells: refused, naming the cell and the field.
    scratch.write("grid.toml", &grid_text(grid, ", \"policy.hidden=48\""));
    let out = acr_grid(dir, &["run", "grid.toml", "--runs-dir", "runs"]);
    let err = acr_tests::stderr(&out);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("cell reacher-vertical/td3/seed-0: `policy.hidden` is 48 in the grid but 32"), "{err}");

    // plot: the curves of one run.
    let out = acr_grid(dir, &["plot", &cells[victim].display().to_string(), "-o", "victim.png"]);
    assert!(out.status.success(), "{}", acr_tests::stderr(&out));
    assert_eq!(&std::fs::read(dir.join("victim.png")).unwrap()[..4], b"\x89PNG");
    // Another field by its metrics.jsonl name; a name no line has is refused with the names there are.
    let out = acr_grid(dir, &["plot", &cells[victim].display().to_string(), "-o", "critic.png", "--metric", "losses/qf_loss"]);
    assert!(out.status.success(), "{}", acr_tests::stderr(&out));
    // (The name it had before the one vocabulary is read as today's.)
    let out = acr_grid(dir, &["plot", &cells[victim].display().to_string(), "-o", "critic-old.png", "--metric", "losses/critic"]);
    assert!(out.status.success(), "{}", acr_tests::stderr(&out));
    let out = acr_grid(dir, &["plot", &cells[victim].display().to_string(), "-o", "typo.png", "--metric", "losses/qf_lsos"]);
    let err = acr_tests::stderr(&out);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("--metric losses/qf_lsos") && err.contains("losses/qf_loss") && err.contains("SPS"), "{err}");
    assert!(!dir.join("typo.png").exists(), "an empty figure was written");
}

#[test]
fn a_bad_override_is_refused_naming_the_cell_before_anything_runs() {
    let scratch = Scratch::new("grid-bad");
    let dir = scratch.path();
    scratch.write("task.toml", &task());
    scratch.write("grid.toml", &grid_text("bad", ", \"policy.hiden=48\""));
    let out = acr_grid(dir, &["run", "grid.toml", "--runs-dir", "runs"]);
    let err = acr_tests::stderr(&out);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("cell reacher-vertical/td3/seed-0"), "{err}");
    assert!(err.contains("hiden"), "the learner's message names the field: {err}");
    assert!(!dir.join("runs/bad/reacher-vertical").exists(), "a cell folder was created");

    // A grid file error names the field, without asking the learner.
    scratch.write("grid.toml", &grid_text("bad", "").replace(&format!("budget = {BUDGET}"), "budget = 0"));
    let out = acr_grid(dir, &["run", "grid.toml", "--runs-dir", "runs"]);
    let err = acr_tests::stderr(&out);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("field `tasks[0].budget`"), "{err}");
}

#[test]
fn a_runner_stopped_with_sigterm_stops_its_learners_cleanly_and_the_grid_continues() {
    let scratch = Scratch::new("grid-term");
    let dir = scratch.path();
    scratch.write("task.toml", &task());
    let grid = "term";
    scratch.write("grid.toml", &grid_text(grid, "").replace("name = \"acr-td3\"\noverrides = ['run.representation=\"acr\"']\n\n[[methods]]\n", ""));
    let runs = dir.join("runs");
    let cells: Vec<PathBuf> = cell_dirs(&runs, grid).into_iter().filter(|c| c.to_string_lossy().contains("/td3/")).collect();
    let args = ["run", "grid.toml", "--runs-dir", "runs", "--jobs", "2"];
    let mut runner = Runner::start(dir, &args, dir.join("runner-1.log"));
    wait_until("both cells in stage 2", Duration::from_secs(240), &runner.log, || {
        cells.iter().all(|c| running_pid(c).is_some() && in_stage_two_with_checkpoint(c))
    });
    let pids: Vec<u32> = cells.iter().map(|c| running_pid(c).unwrap()).collect();
    // SAFETY: kill(2) on the runner this test started.
    unsafe { kill(runner.child.id() as i32, 15) };
    let status = runner.wait(Duration::from_secs(60));
    assert_eq!(status.code(), Some(130), "{}", runner.log());
    for (cell, pid) in cells.iter().zip(&pids) {
        assert!(!alive(*pid), "the learner of {} outlived its runner", cell.display());
        let summary = read_json(&cell.join("summary.json")).unwrap();
        assert_eq!(summary["stopped_early"], true, "{summary}");
        let record = read_json(&cell.join("cell.json")).unwrap();
        assert_eq!(record["launches"][0]["outcome"], "stopped", "{record}");
    }

    let mut again = Runner::start(dir, &args, dir.join("runner-2.log"));
    let status = again.wait(Duration::from_secs(300));
    assert!(status.success(), "{status:?}\n{}", again.log());
    for cell in &cells {
        let summary = read_json(&cell.join("summary.json")).unwrap();
        assert_eq!(summary["stopped_early"], false, "{summary}");
        let lines = read_lines(&cell.join("metrics.jsonl"));
        let resume = lines.iter().find(|l| l["stage"] == "resume").expect("a resume line");
        assert!(resume["updates"].as_u64().unwrap() > 1000, "resumed from where it stopped: {resume}");
        let record = read_json(&cell.join("cell.json")).unwrap();
        assert_eq!(record["launches"].as_array().unwrap().len(), 2, "{record}");
        let name = record["run_name"].as_str().unwrap();
        assert!(ipc_files_of(name).is_empty(), "left behind: {:?}", ipc_files_of(name));
    }
}

#[test]
fn a_cell_held_by_another_process_is_waited_for_and_run_once() {
    let scratch = Scratch::new("grid-held");
    let dir = scratch.path();
    scratch.write("task.toml", &task());
    let text = grid_text("held", "")
        .replace("seeds = [0, 1]", "seeds = [0]")
        .replace("name = \"acr-td3\"\noverrides = ['run.representation=\"acr\"']\n\n[[methods]]\n", "")
        .replace(&format!("budget = {BUDGET}"), "budget = 3000");
    scratch.write("grid.toml", &text);
    let cell = dir.join("runs/held/reacher-vertical/td3/seed-0");
    std::fs::create_dir_all(&cell).unwrap();
    // Another process (here flock(1), as a runner or a stopping learner would) holds the lock.
    let mut holder = Command::new("flock")
        .args(["-x", &cell.join(".lock").display().to_string(), "sleep", "4"])
        .spawn()
        .expect("flock(1) starts");
    std::thread::sleep(Duration::from_millis(300));
    let started = Instant::now();
    let out = acr_grid(dir, &["run", "grid.toml", "--runs-dir", "runs", "--no-report"]);
    let waited = started.elapsed();
    let err = acr_tests::stderr(&out);
    let _ = holder.wait();
    assert!(out.status.success(), "{err}");
    assert!(err.contains("reacher-vertical/td3/seed-0 is held by another process"), "{err}");
    assert!(waited >= Duration::from_secs(3), "it did not wait for the lock: {waited:?}\n{err}");
    let record = read_json(&cell.join("cell.json")).unwrap();
    assert_eq!(record["launches"].as_array().unwrap().len(), 1, "{record}");

    // status: one JSON object per cell.
    let out = acr_grid(dir, &["status", "grid.toml", "--runs-dir", "runs", "--json"]);
    assert!(out.status.success(), "{}", acr_tests::stderr(&out));
    let line: Value = serde_json::from_str(acr_tests::stdout(&out).trim()).unwrap();
    assert_eq!(line["state"], "done", "{line}");
    assert_eq!(line["cell"], "reacher-vertical/td3/seed-0", "{line}");
    assert!(line["env_steps"].as_u64().unwrap() >= 3000, "{line}");
}

#[test]
fn status_into_a_closed_pipe_ends_quietly() {
    // `acr-grid status | head -1`: the reader goes away before the table is written.
    let scratch = Scratch::new("grid-pipe");
    let dir = scratch.path();
    scratch.write("task.toml", &task());
    scratch.write("grid.toml", &grid_text("pipe", ""));
    let mut child = Command::new(bin("acr-grid"))
        .args(["status", "grid.toml", "--runs-dir", "runs"])
        .current_dir(dir)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("acr-grid starts");
    drop(child.stdout.take()); // the read end closes before the first line
    let out = child.wait_with_output().expect("acr-grid ends");
    let err = acr_tests::stderr(&out);
    assert!(!err.contains("panicked") && !err.contains("Broken pipe"), "{err}");
    use std::os::unix::process::ExitStatusExt;
    assert!(out.status.success() || out.status.signal() == Some(13 /* SIGPIPE */), "{:?}: {err}", out.status);
}

/// `keep-done.sh carry`: a done cell of one grid counts as done in another grid that has the
/// same cell with the same config (it is not run again), and is refused, naming the field, by
/// a grid that gives that cell other settings.
#[test]
fn a_cell_carried_into_another_grid_counts_there_only_with_the_same_config() {
    let scratch = Scratch::new("grid-carry");
    let dir = scratch.path();
    scratch.write("task.toml", &task());
    let grid = |name: &str, extra: &str| {
        format!(
            r#"
name = "{name}"
seeds = [0]
schedule_from_budget = false
baseline_episodes = 2

[[tasks]]
name = "reacher-vertical"
config = "task.toml"
budget = 8000

[[methods]]
name = "td3"
overrides = ['run.representation="identity"'{extra}]
"#
        )
    };
    scratch.write("from.toml", &grid("carry-from", ""));
    scratch.write("same.toml", &grid("carry-same", ""));
    scratch.write("other.toml", &grid("carry-other", ", \"policy.hidden=48\""));
    let out = acr_grid(dir, &["run", "from.toml", "--runs-dir", "runs", "--no-report"]);
    assert!(out.status.success(), "{}", acr_tests::stderr(&out));
    let cell = "reacher-vertical/td3/seed-0";
    let from_summary = std::fs::read(dir.join("runs/carry-from").join(cell).join("summary.json")).unwrap();

    let keep_done = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/experiments/keep-done.sh");
    let carry = |to: &str| {
        let out = Command::new("bash")
            .arg(&keep_done)
            .args(["carry", "from.toml", "runs", to, "td3"])
            .env("ACR_GRID", bin("acr-grid"))
            .current_dir(dir)
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", acr_tests::stderr(&out));
        acr_tests::stdout(&out)
    };
    assert!(carry("same.toml").contains("carried 1 done cells"));
    assert!(carry("same.toml").contains("carried 0 done cells"), "a cell already there is left alone");
    let carried = dir.join("runs/carry-same").join(cell);
    assert_eq!(std::fs::read_to_string(carried.join("carried_from")).unwrap().trim(), "carry-from");
    assert!(!carried.join("checkpoints").exists(), "checkpoints are not carried");
    let out = acr_grid(dir, &["run", "same.toml", "--runs-dir", "runs", "--no-report"]);
    assert!(out.status.success(), "{}", acr_tests::stderr(&out));
    assert_eq!(std::fs::read(carried.join("summary.json")).unwrap(), from_summary, "the carried cell was run again");

    assert!(carry("other.toml").contains("carried 1 done cells"));
    let out = acr_grid(dir, &["run", "other.toml", "--runs-dir", "runs", "--no-report"]);
    let err = acr_tests::stderr(&out);
    assert!(!out.status.success(), "a cell run with other settings was counted: {err}");
    assert!(err.contains(&format!("cell {cell}")) && err.contains("policy.hidden"), "{err}");
}
