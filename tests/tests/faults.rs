//! Runs that survive faults, on real processes: a SIGKILLed actor is restarted and the run
//! finishes; a SIGKILLed learner is resumed from its newest usable checkpoint (a truncated
//! newest one is refused and the one before it is used), with an actor started by hand that
//! waits for the resumed learner and carries on; a run that diverges (a NaN injected into a
//! critic) stops with an error naming it, and its newest checkpoint, the last good state,
//! resumes to the end.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use acr_tests::{Scratch, TINY_TRAINING, bin, shm_files_of, unique_name};
use serde_json::Value;

fn config(name: &str, extra_actors: &str, total_env_steps: u64) -> String {
    format!(
        r#"
[run]
name = "{name}"
env = "reacher-vertical"
seed = 11
total_env_steps = {total_env_steps}

[actors]
envs_per_actor = 1
connect_timeout_s = 2
{extra_actors}
{TINY_TRAINING}
[checkpoint]
interval_updates = 300
keep = 5
"#
    )
}
fn read_lines(path: &Path) -> Vec<Value> {
    std::fs::read_to_string(path)
        .unwrap_or_default()
        .lines()
        .map(|l| serde_json::from_str(l).expect("every metrics line is JSON"))
        .collect()
}

/// A process whose stderr goes to a file, killed on drop if still running.
struct Proc {
    child: Child,
    log: PathBuf,
}

impl Proc {
    fn start(name: &str, args: &[String], cwd: &Path, log: PathBuf) -> Self {
        Self::start_with_env(name, args, &[], cwd, log)
    }
    fn start_with_env(name: &str, args: &[String], env: &[(&str, &str)], cwd: &Path, log: PathBuf) -> Self {
        let child = Command::new(bin(name))
            .args(args)
            .envs(env.iter().copied())
            .current_dir(cwd)
            .stdout(Stdio::null())
            .stderr(File::create(&log).unwrap())
            .spawn()
            .expect("the binary starts");
        Self { child, log }
    }
    /// The log so far, without the colour codes tracing writes.
    fn log(&self) -> String {
        strip_ansi(&std::fs::read_to_string(&self.log).unwrap_or_default())
    }
    fn wait(&mut self, limit: Duration) -> std::process::ExitStatus {
        let deadline = Instant::now() + limit;
        loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                return status;
            }
            assert!(Instant::now() < deadline, "still running after {limit:?}:\n{}", self.log());
            std::thread::sleep(Duration::from_millis(100));
        }
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if self.child.try_wait().ok().flatten().is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

fn strip_ansi(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let mut chars = text.chars();
    while let Some(c) = chars.next() {
        if c == '\u{1b}' {
            // CSI: ESC [ parameters, ended by a letter.
            for d in chars.by_ref() {
                if d.is_ascii_alphabetic() {
                    break;
                }
            }
        } else {
            out.push(c);
        }
    }
    out
}

fn wait_until(what: &str, limit: Duration, mut ok: impl FnMut() -> bool, log: impl Fn() -> String) {
    let deadline = Instant::now() + limit;
    while !ok() {
        assert!(Instant::now() < deadline, "{what}: not within {limit:?}\n{}", log());
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn sigkill(pid: u32) {
    // SAFETY: kill(2) on a process this test started (or its child) that has not been reaped.
    assert_eq!(unsafe { kill(pid as i32, 9) }, 0, "kill -9 {pid}");
}

unsafe extern "C" {
    fn kill(pid: i32, sig: i32) -> i32;
}

/// The counters of a checkpoint file, as JSON (read and verified whole by the learner's own
/// reader, `learner::service::checkpoint`).
fn checkpoint_meta(path: &Path) -> Value {
    let checkpoint = learner::service::checkpoint::Checkpoint::read(path).unwrap();
    serde_json::to_value(&checkpoint.meta).unwrap()
}

fn checkpoint_files(run_dir: &Path) -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(run_dir.join("checkpoints"))
        .map(|entries| entries.flatten().map(|e| e.path()).filter(|p| p.extension().is_some_and(|x| x == "acrck")).collect())
        .unwrap_or_default();
    files.sort();
    files
}

#[test]
fn a_killed_actor_is_restarted_and_the_run_finishes() {
    let dir = Scratch::new("fault-actor");
    let name = unique_name("f-actor");
    let extra = "processes = 2\nmax_restarts = 3\nrestart_backoff_s = 0.2";
    let config = dir.write("run.toml", &config(&name, extra, 30_000));
    let run_dir = dir.path().join("run");
    let args = vec!["--config".into(), config.display().to_string(), "--run-dir".into(), run_dir.display().to_string()];
    let mut learner = Proc::start("learner", &args, dir.path(), dir.path().join("learner.log"));
    let metrics = run_dir.join("metrics.jsonl");

    // Mid-run (stage 2 under way), SIGKILL one actor.
    wait_until(
        "stage 2",
        Duration::from_secs(120),
        || read_lines(&metrics).iter().any(|l| l["stage"] == "policy" && l["updates"].as_u64() > Some(100)),
        || learner.log(),
    );
    let log = learner.log();
    let pid: u32 = log
        .lines()
        .find(|l| l.contains("actor started") && l.contains("actor=1"))
        .and_then(|l| l.split("pid=").nth(1))
        .and_then(|p| p.split_whitespace().next())
        .and_then(|p| p.parse().ok())
        .unwrap_or_else(|| panic!("no pid of actor 1 in the log:\n{log}"));
    sigkill(pid);

    let status = learner.wait(Duration::from_secs(240));
    let log = learner.log();
    assert!(status.success(), "{status:?}\n{log}");
    assert!(log.contains("restarting it"), "{log}");
    assert!(log.lines().any(|l| l.contains("actor started") && l.contains("actor=1") && l.contains("incarnation=1")), "{log}");
    let lines = read_lines(&metrics);
    let last = lines.last().unwrap();
    assert!(last["actor_restarts"].as_u64().unwrap() >= 1, "{last}");
    assert!(last["env_steps"].as_u64().unwrap() >= 30_000, "{last}");
    assert_eq!(last["rejected_messages"].as_u64(), Some(0), "{last}");
    assert!(last["replay_ratio"].as_f64().unwrap() <= 1.0 + 1e-9, "{last}");
    assert!(shm_files_of(&name).is_empty(), "left behind: {:?}", shm_files_of(&name));
}

#[test]
fn a_killed_learner_resumes_past_a_truncated_checkpoint_and_a_hand_started_actor_rejoins() {
    let dir = Scratch::new("fault-learner");
    let name = unique_name("f-learner");
    let total = 20_000;
    let config = dir.write("run.toml", &config(&name, "processes = 0", total));
    let run_dir = dir.path().join("run");
    let args = vec!["--config".into(), config.display().to_string(), "--run-dir".into(), run_dir.display().to_string()];
    let mut learner = Proc::start("learner", &args, dir.path(), dir.path().join("learner-1.log"));

    // Start the actor by hand, as the learner says to.
    wait_until("the hand-start hint", Duration::from_secs(60), || learner.log().contains("one per terminal: actor "), || learner.log());
    let log = learner.log();
    let hint = log.lines().find_map(|l| l.split("one per terminal: actor ").nth(1)).unwrap().trim().to_string();
    let mut actor_args: Vec<String> = hint.split_whitespace().map(String::from).collect();
    actor_args.extend(["--reconnect-timeout-s".into(), "120".into()]);
    let mut actor = Proc::start("actor", &actor_args, dir.path(), dir.path().join("actor.log"));

    // Once stage 2 has written two checkpoints of its own (after collection, after
    // pre-training, then every 300 updates), SIGKILL the learner.
    wait_until(
        "four checkpoints",
        Duration::from_secs(180),
        || checkpoint_files(&run_dir).len() >= 4,
        || learner.log(),
    );
    sigkill(learner.child.id());
    learner.wait(Duration::from_secs(10));
    let before = std::fs::read_to_string(run_dir.join("metrics.jsonl")).unwrap();

    // Truncate the newest checkpoint: the resumed learner must refuse it and use the one before.
    let files = checkpoint_files(&run_dir);
    let (newest, previous) = (&files[files.len() - 1], &files[files.len() - 2]);
    let expected = checkpoint_meta(previous);
    assert_eq!(expected["stage1_done"], true, "{expected}");
    let bytes = std::fs::read(newest).unwrap();
    std::fs::write(newest, &bytes[..bytes.len() / 2]).unwrap();

    let resume = vec!["--resume".into(), run_dir.display().to_string()];
    let mut resumed = Proc::start("learner", &resume, dir.path(), dir.path().join("learner-2.log"));
    let status = resumed.wait(Duration::from_secs(240));
    let log = resumed.log();
    assert!(status.success(), "{status:?}\n{log}");
    let newest_name = newest.file_name().unwrap().to_string_lossy().into_owned();
    assert!(log.lines().any(|l| l.contains(&newest_name) && l.contains("damaged")), "{log}");
    assert!(log.contains("trying the checkpoint before it"), "{log}");

    // The metrics were appended: the old lines are there as they were, then the resumed run's
    // first line has the counters and the replay size of the checkpoint it resumed from.
    let after = std::fs::read_to_string(run_dir.join("metrics.jsonl")).unwrap();
    assert!(after.starts_with(&before), "metrics.jsonl was not appended to");
    let new_lines: Vec<Value> = after[before.len()..].lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    let first = &new_lines[0];
    assert_eq!(first["stage"], "resume", "{first}");
    for field in ["env_steps", "updates", "replay_size", "random_replay_size"] {
        assert_eq!(first[field], expected[field], "{field}: {first} vs {expected}");
    }
    let last = new_lines.last().unwrap();
    assert!(last["env_steps"].as_u64().unwrap() >= total, "{last}");
    // No burst of updates: the replay ratio never ran above 1 after the resume.
    for line in &new_lines {
        assert!(line["replay_ratio"].as_f64().unwrap() <= 1.0 + 1e-9, "{line}");
    }
    assert!(new_lines.iter().any(|l| l["eval_return"].is_f64()), "the resumed run ended with an evaluation");

    // The hand-started actor waited for the resumed learner, carried on, and stopped with it.
    let status = actor.wait(Duration::from_secs(30));
    let actor_log = actor.log();
    assert!(status.success(), "{status:?}\n{actor_log}");
    assert!(actor_log.contains("--reconnect-timeout-s"), "{actor_log}");
    assert!(shm_files_of(&name).is_empty(), "left behind: {:?}", shm_files_of(&name));
}

#[test]
fn a_diverged_run_stops_naming_it_and_resumes_from_its_last_good_checkpoint() {
    let dir = Scratch::new("fault-nan");
    let name = unique_name("f-nan");
    let total = 4_000;
    let config = dir.write("run.toml", &config(&name, "processes = 1", total).replace("[schedule]", "[schedule]\nmax_refused_in_a_row = 25"));
    let run_dir = dir.path().join("run");
    let args = vec!["--config".into(), config.display().to_string(), "--run-dir".into(), run_dir.display().to_string()];
    // After TD3 update 1000 a critic holds a NaN: every later update has a NaN loss.
    let poison = [("ACR_FAULT_POISON", "critic@1000")];
    let mut learner = Proc::start_with_env("learner", &args, &poison, dir.path(), dir.path().join("learner-1.log"));
    let status = learner.wait(Duration::from_secs(240));
    let log = learner.log();
    assert!(!status.success(), "a diverged run must fail: {status:?}\n{log}");
    assert!(
        log.contains("training diverged: 25 critic steps in a row were refused for a non-finite critic loss"),
        "{log}"
    );
    assert!(log.contains("--resume"), "{log}");

    // Counted in metrics.jsonl, and nothing was trained or published after the NaN.
    let lines = read_lines(&run_dir.join("metrics.jsonl"));
    let last = lines.last().unwrap();
    assert_eq!(last["nonfinite_refused"], 25, "{last}");
    assert_eq!(last["updates"], 1000, "{last}");
    let at_1000: Vec<&Value> = lines.iter().filter(|l| l["updates"] == 1000).collect();
    assert!(at_1000.iter().all(|l| l["policy_version"] == last["policy_version"]), "a version was published after the NaN");
    assert!(lines.iter().all(|l| l["nonfinite_refused"] == 0 || l["updates"] == 1000));

    // The newest checkpoint is from before the NaN (every 300 updates: 900), and whole.
    let files = checkpoint_files(&run_dir);
    let newest = checkpoint_meta(files.last().unwrap());
    assert_eq!(newest["updates"], 900, "{newest}");
    assert_eq!(newest["complete"], false, "{newest}");

    // Resumed without the fault, the run goes on from it to the end.
    let resume = vec!["--resume".into(), run_dir.display().to_string()];
    let mut resumed = Proc::start("learner", &resume, dir.path(), dir.path().join("learner-2.log"));
    let status = resumed.wait(Duration::from_secs(240));
    let log = resumed.log();
    assert!(status.success(), "{status:?}\n{log}");
    let lines = read_lines(&run_dir.join("metrics.jsonl"));
    let first = lines.iter().find(|l| l["stage"] == "resume").unwrap();
    assert_eq!(first["updates"], 900, "{first}");
    let last = lines.last().unwrap();
    assert!(last["env_steps"].as_u64().unwrap() >= total, "{last}");
    assert_eq!(last["nonfinite_refused"], 0, "{last}");
    assert!(shm_files_of(&name).is_empty(), "left behind: {:?}", shm_files_of(&name));
}
