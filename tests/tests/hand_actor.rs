//! `actor --env TASK -n N` as written (issue 18): a hand-started actor joins the run named
//! after its task and takes the run's layout and acting settings from the learner's run
//! description; layout options that contradict the run, an actor of another task, and a run
//! with no learner are refused with a message that says what to do; so is a second actor with
//! the id of a live one (issue 19), while the run goes on.
//!
//! The run here is named `reacher-push`, as `deploy/configs/reacher-push.toml` names its run:
//! that is what the actor's default joins. (A real reacher-push run on this machine at the same
//! time would clash with it.)

use std::process::{Command, Stdio};

use acr_tests::{Scratch, bin, run_in, shm_files_of, stderr, unique_name};
use serde_json::Value;

fn config(name: &str) -> String {
    format!(
        r#"
[run]
name = "{name}"
env = "reacher-push"
seed = 9
total_env_steps = 2400
representation = "acr"

[actors]
processes = 0
envs_per_actor = 1
{training}"#,
        training = acr_tests::tiny_training(&[("schedule.metrics_interval_s", "0.5"), ("acr.decoder_hidden", "48")])
    )
}

#[test]
fn a_hand_started_actor_joins_with_its_task_alone() {
    let dir = Scratch::new("hand-actor");
    let name = "reacher-push";
    let cfg = dir.write("run.toml", &config(name));
    let run_dir = dir.path().join("run");
    let learner = Command::new(bin("learner"))
        .args(["--config", cfg.to_str().unwrap(), "--run-dir", run_dir.to_str().unwrap()])
        .current_dir(dir.path())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();

    // Refused while the learner runs: a layout option that differs from the run's, and an actor
    // of another task. Neither disturbs the run.
    let out = run_in(dir.path(), "actor", &["--env", "reacher-push", "-n", "1", "--decoder-hidden", "32,32"]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    let err = stderr(&out);
    assert!(
        err.contains("differ from run reacher-push's (decoder: MLP 48x48 (ReLU) in the run, MLP 32x32 (ReLU) in these options)"),
        "the difference in words: {err}"
    );
    let out = run_in(dir.path(), "actor", &["--env", "reacher-turn", "-n", "1", "--run-id", name]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("run reacher-push trains on reacher-push, not reacher-turn"), "{}", stderr(&out));

    // As written: the task and the number of envs; everything else comes from the learner.
    let out = run_in(dir.path(), "actor", &["--env", "reacher-push", "-n", "2"]);
    assert!(out.status.success(), "the hand-started actor failed:\n{}", stderr(&out));
    let learned = learner.wait_with_output().unwrap();
    assert!(learned.status.success(), "learner failed:\n{}", String::from_utf8_lossy(&learned.stderr));
    let summary: Value = serde_json::from_slice(&learned.stdout).expect("the summary line");
    assert!(summary["env_steps"].as_u64().unwrap() >= 2400, "{summary}");
    assert_eq!(summary["eval_returns"].as_array().unwrap().len(), 1, "{summary}");
    let hint = String::from_utf8_lossy(&learned.stderr).into_owned();
    assert!(hint.contains("start them by hand, one per terminal: actor --env reacher-push -n 1"), "{hint}");
    assert!(shm_files_of(name).is_empty(), "left behind: {:?}", shm_files_of(name));

    // No learner: said within the connect timeout, and nothing left behind.
    let other = unique_name("nolearner");
    let out = run_in(dir.path(), "actor", &["--env", "pusher", "-n", "1", "--run-id", &other, "--connect-timeout-s", "1"]);
    assert_eq!(out.status.code(), Some(1), "no learner is a failed run (1), not bad input (2)");
    assert!(stderr(&out).contains(&format!("no learner of run `{other}` answered within 1 s")), "{}", stderr(&out));
    assert!(shm_files_of(&other).is_empty(), "left behind: {:?}", shm_files_of(&other));
    // A longer wait is said while it lasts (every 5 s), so that it does not read as a hang.
    let out = run_in(dir.path(), "actor", &["--env", "pusher", "-n", "1", "--run-id", &other, "--connect-timeout-s", "7"]);
    assert_eq!(out.status.code(), Some(1));
    let err = stderr(&out);
    assert!(err.lines().any(|l| l.contains(&format!("waiting for the learner of run {other} (")) && l.contains(" s of 7 s)")), "{err}");
    assert!(shm_files_of(&other).is_empty(), "left behind: {:?}", shm_files_of(&other));
}

#[test]
fn a_second_actor_with_a_live_actors_id_is_refused_naming_it_and_the_run_goes_on() {
    let dir = Scratch::new("hand-actor-dup");
    let name = unique_name("dup-id");
    let cfg = dir.write("run.toml", &config(&name).replace("total_env_steps = 2400", "total_env_steps = 30000"));
    let run_dir = dir.path().join("run");
    let mut learner = Command::new(bin("learner"))
        .args(["--config", cfg.to_str().unwrap(), "--run-dir", run_dir.to_str().unwrap()])
        .current_dir(dir.path())
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(dir.path().join("learner.log")).unwrap())
        .spawn()
        .unwrap();
    let mut first = Command::new(bin("actor"))
        .args(["--env", "reacher-push", "-n", "1", "--run-id", &name, "--actor-id", "0"])
        .current_dir(dir.path())
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(dir.path().join("actor.log")).unwrap())
        .spawn()
        .unwrap();
    // Once the first actor streams, a second one with its id is refused at once.
    let metrics = run_dir.join("metrics.jsonl");
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(120);
    loop {
        let text = std::fs::read_to_string(&metrics).unwrap_or_default();
        if text.lines().filter_map(|l| serde_json::from_str::<Value>(l).ok()).any(|l| l["env_steps"].as_u64() > Some(0)) {
            break;
        }
        assert!(std::time::Instant::now() < deadline, "the first actor never streamed");
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    let out = run_in(dir.path(), "actor", &["--env", "reacher-push", "-n", "1", "--run-id", &name, "--actor-id", "0"]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(stderr(&out).contains(&format!("actor id 0 is taken in run {name}")), "{}", stderr(&out));

    let log = |f: &str| std::fs::read_to_string(dir.path().join(f)).unwrap_or_default();
    let learned = learner.wait().unwrap();
    assert!(learned.success(), "{learned:?}: {}", log("learner.log"));
    let first = first.wait().unwrap();
    assert!(first.success(), "{first:?}: {}", log("actor.log"));
    let last: Value = serde_json::from_str(std::fs::read_to_string(&metrics).unwrap().lines().last().unwrap()).unwrap();
    assert!(last["env_steps"].as_u64().unwrap() >= 30000, "{last}");
    // The refused actor sent nothing: no message was rejected, no sequence restarted.
    assert_eq!(last["rejected_messages"], 0, "{last}");
    assert!(shm_files_of(&name).is_empty(), "left behind: {:?}", shm_files_of(&name));
}
