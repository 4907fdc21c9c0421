//! `actor --env TASK -n N` as written (issue 18): a hand-started actor joins the run named
//! after its task and takes the run's layout and acting settings from the learner's run
//! description; layout options that contradict the run, an actor of another task, and a run
//! with no learner are refused with a message that says what to do.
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

[schedule]
random_chunks = 200
publish_interval = 20
eval_interval = 100000
eval_episodes = 1
max_lead_steps = 200
metrics_interval_s = 0.5

[acr]
pretrain_encoder_steps = 20
pretrain_decoder_steps = 20
range_batch_size = 200
d_model = 16
d_ff = 32
model_hidden = 32
decoder_hidden = 48
update_interval = 200

[td3]
hidden = 32
batch_size = 32
buffer_size = 10000
"#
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
    assert!(err.contains("differ from run reacher-push's") && err.contains("hidden: [48, 48]"), "{err}");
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
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains(&format!("no learner of run `{other}` answered within 1 s")), "{}", stderr(&out));
    assert!(shm_files_of(&other).is_empty(), "left behind: {:?}", shm_files_of(&other));
}
