//! Two users on one machine: each runs a run of the same name at the same time, and neither
//! can read or write the other's iceoryx2 files. The second user is a throwaway uid that no
//! account has (the learner is started with `setuid`; std's `Command::uid` also drops root's
//! supplementary groups), so the test runs only as root and says so otherwise.

use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use acr_tests::{Scratch, TINY_TRAINING, bin, repo_root, unique_name};
use protocol::RunId;
use protocol::names::{file_prefix_of, ipc_root_of, uid};
use serde_json::Value;

fn config(name: &str, total_env_steps: u64) -> String {
    format!(
        r#"
[run]
name = "{name}"
env = "reacher-vertical"
seed = 5
total_env_steps = {total_env_steps}

[actors]
processes = 1
envs_per_actor = 1
connect_timeout_s = 5
{TINY_TRAINING}"#
    )
}

fn lines(path: &Path) -> Vec<Value> {
    std::fs::read_to_string(path).unwrap_or_default().lines().filter_map(|l| serde_json::from_str(l).ok()).collect()
}

/// A learner of `run.toml` in `dir` as user `as_uid` (`None`: this process's user), with
/// `env` added to its environment.
fn learner(dir: &Path, as_uid: Option<u32>, env: &[(&str, String)]) -> Child {
    let mut cmd = Command::new(bin("learner"));
    cmd.args(["--config", "run.toml", "--run-dir", "run"])
        .current_dir(dir)
        .env("HOME", dir)
        .envs(env.iter().map(|(k, v)| (*k, v.as_str())))
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(dir.join("learner.log")).unwrap());
    if let Some(u) = as_uid {
        cmd.uid(u).gid(u);
    }
    cmd.spawn().expect("the learner starts")
}

/// `sh -c script` as user `as_uid`: (succeeded, stderr).
fn shell_as(as_uid: u32, script: &str) -> (bool, String) {
    let out = Command::new("sh").args(["-c", script]).uid(as_uid).gid(as_uid).output().unwrap();
    (out.status.success(), String::from_utf8_lossy(&out.stderr).into_owned())
}

/// The files whose names start with `prefix` in `dirs` and the folders below them.
fn files_with(prefix: &str, dirs: &[&str]) -> Vec<PathBuf> {
    fn walk(dir: &Path, prefix: &str, out: &mut Vec<PathBuf>) {
        for entry in std::fs::read_dir(dir).into_iter().flatten().flatten() {
            let path = entry.path();
            if path.is_dir() {
                walk(&path, prefix, out);
            } else if entry.file_name().to_string_lossy().starts_with(prefix) {
                out.push(path);
            }
        }
    }
    let mut out = Vec::new();
    for dir in dirs {
        walk(Path::new(dir), prefix, &mut out);
    }
    out
}

fn wait(child: &mut Child, limit: Duration, log: &Path) -> std::process::ExitStatus {
    let deadline = Instant::now() + limit;
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            return status;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            panic!("still running after {limit:?}:\n{}", std::fs::read_to_string(log).unwrap_or_default());
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

#[test]
fn two_users_run_runs_of_one_name_at_once_and_neither_reaches_the_others_files() {
    if uid() != 0 {
        eprintln!("skipped: the second user is a throwaway uid, which only root can switch to (this test runs as uid {})", uid());
        return;
    }
    let other = 40_000 + std::process::id() % 20_000;
    let me = uid();
    // The second user must be able to run the binaries: the learner needs only its file; the
    // actor also loads MuJoCo, from the checkout (its RUNPATH), which may lie in a folder
    // closed to other users (e.g. under /root): then from a copy, through LD_LIBRARY_PATH.
    let runs = |path: PathBuf| shell_as(other, &format!("'{}' --help > /dev/null", path.display()));
    if let (false, why) = runs(bin("learner")) {
        eprintln!("skipped: uid {other} cannot run {} ({why}); build into a target folder other users can read", bin("learner").display());
        return;
    }
    let libs = Scratch::new("shared-libs");
    let mut env_b = Vec::new();
    if !runs(bin("actor")).0 {
        for entry in std::fs::read_dir(repo_root().join(".mujoco/lib")).unwrap().flatten() {
            std::fs::copy(entry.path(), libs.path().join(entry.file_name())).unwrap();
        }
        std::fs::set_permissions(libs.path(), std::fs::Permissions::from_mode(0o755)).unwrap();
        env_b.push(("LD_LIBRARY_PATH", libs.path().display().to_string()));
        let (ok, why) = shell_as(other, &format!("LD_LIBRARY_PATH='{}' '{}' --help > /dev/null", libs.path().display(), bin("actor").display()));
        assert!(ok, "uid {other} cannot run the actor even with MuJoCo copied: {why}");
    }
    let name = unique_name("shared");
    let run = RunId::new(name.clone()).unwrap();
    let (dir_a, dir_b) = (Scratch::new("shared-a"), Scratch::new("shared-b"));
    dir_a.write("run.toml", &config(&name, 60_000));
    dir_b.write("run.toml", &config(&name, 4_000));
    std::os::unix::fs::chown(dir_b.path(), Some(other), Some(other)).unwrap();
    std::os::unix::fs::chown(dir_b.path().join("run.toml"), Some(other), Some(other)).unwrap();
    let (root_a, root_b) = (ipc_root_of(me), ipc_root_of(other));
    let _ = std::fs::remove_dir_all(&root_b);

    // User A (this one) first, into stage 2; then user B with a run of the same name.
    let mut a = learner(dir_a.path(), None, &[]);
    let metrics_a = dir_a.path().join("run/metrics.jsonl");
    let deadline = Instant::now() + Duration::from_secs(120);
    while !lines(&metrics_a).iter().any(|l| l["stage"] == "policy") {
        assert!(Instant::now() < deadline, "user A's run reached no stage 2:\n{}", std::fs::read_to_string(dir_a.path().join("learner.log")).unwrap_or_default());
        assert!(a.try_wait().unwrap().is_none(), "user A's learner ended early");
        std::thread::sleep(Duration::from_millis(50));
    }
    let mut b = learner(dir_b.path(), Some(other), &env_b);

    // While A's run is live: its shared memory and its root folder are closed to B.
    let prefix_a = file_prefix_of(me, &run, None);
    let shm_a = files_with(&prefix_a, &["/dev/shm"]);
    assert!(!shm_a.is_empty(), "user A's run has no shared memory under {prefix_a}");
    for file in shm_a.iter().take(3) {
        let meta = std::fs::metadata(file).unwrap();
        assert_eq!((meta.uid(), meta.permissions().mode() & 0o777), (me, 0o600), "{}", file.display());
        let f = file.display();
        let (read, why) = shell_as(other, &format!("cat '{f}' > /dev/null"));
        assert!(!read && why.contains("Permission denied"), "user B read {f}: {why}");
        let (wrote, why) = shell_as(other, &format!("printf x >> '{f}'"));
        assert!(!wrote && why.contains("Permission denied"), "user B wrote {f}: {why}");
    }
    let (listed, why) = shell_as(other, &format!("ls '{root_a}'"));
    assert!(!listed && why.contains("Permission denied"), "user B listed {root_a}: {why}");
    assert!(a.try_wait().unwrap().is_none(), "user A's run ended before the checks were done: they proved nothing");

    // Both runs go to their end.
    let status_b = wait(&mut b, Duration::from_secs(240), &dir_b.path().join("learner.log"));
    let log_b = std::fs::read_to_string(dir_b.path().join("learner.log")).unwrap_or_default();
    assert!(status_b.success(), "user B's run: {status_b:?}\n{log_b}");
    let status_a = wait(&mut a, Duration::from_secs(300), &dir_a.path().join("learner.log"));
    assert!(status_a.success(), "user A's run: {status_a:?}");
    for (who, dir, total) in [("A", &dir_a, 60_000), ("B", &dir_b, 4_000)] {
        let last = lines(&dir.path().join("run/metrics.jsonl")).pop().unwrap();
        assert!(last["env_steps"].as_u64().unwrap() >= total, "user {who}: {last}");
        // Each learner saw its own one actor and nothing foreign.
        assert_eq!(last["rejected_messages"], 0, "user {who}: {last}");
        assert_eq!(last["actor_restarts"], 0, "user {who}: {last}");
    }
    let meta = std::fs::metadata(&root_b).unwrap();
    assert_eq!((meta.uid(), meta.permissions().mode() & 0o777), (other, 0o700), "{root_b}");

    // Nothing of either run is left; B's root folder goes with the throwaway user.
    let prefix_b = file_prefix_of(other, &run, None);
    assert!(files_with(&prefix_a, &["/dev/shm", &root_a]).is_empty());
    assert!(files_with(&prefix_b, &["/dev/shm", &root_b]).is_empty(), "{:?}", files_with(&prefix_b, &["/dev/shm", &root_b]));
    std::fs::remove_dir_all(&root_b).unwrap();
}
