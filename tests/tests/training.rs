//! End to end: the real `learner` starts two real `actor` processes on a tiny budget, and the
//! run goes through both stages of ACR-TD3. Checked from the outside, as a user would: the
//! run folder, `metrics.jsonl`, the summary line, and /dev/shm afterwards.

use std::collections::BTreeSet;

use acr_tests::{Scratch, run_in, shm_files_of, stderr, stdout, unique_name};
use serde_json::Value;

/// A run small enough for CI: a few thousand environment steps of reacher-vertical, narrow
/// networks, short pre-training.
fn tiny_config(name: &str, representation: &str) -> String {
    format!(
        r#"
[run]
name = "{name}"
env = "reacher-vertical"
seed = 7
total_env_steps = 3600
representation = "{representation}"

[actors]
processes = 2
envs_per_actor = 1

[schedule]
random_chunks = 200
replay_ratio = 1.0
publish_interval = 20
eval_interval = 1200
eval_episodes = 2
max_lead_steps = 200
metrics_interval_s = 0.5

[acr]
relabel = true
pretrain_encoder_steps = 40
pretrain_decoder_steps = 40
range_batch_size = 200
d_model = 32
d_ff = 64
model_hidden = 64
decoder_hidden = 64
update_interval = 100

[dyne]

[cvae]

[plas]

[laser]

[pgra]

[merlion]

[policy]
hidden = 64

[replay]
batch_size = 32
buffer_size = 10000
"#
    )
}

fn read_metrics(dir: &std::path::Path) -> Vec<Value> {
    let text = std::fs::read_to_string(dir.join("metrics.jsonl")).expect("metrics.jsonl exists");
    text.lines().map(|l| serde_json::from_str(l).expect("every line is JSON")).collect()
}

fn max_u64(lines: &[Value], field: &str) -> u64 {
    lines.iter().filter_map(|l| l[field].as_u64()).max().unwrap_or(0)
}

fn run_training(tag: &str, representation: &str) -> (Vec<Value>, Value, String) {
    run_training_with(tag, representation, &[])
}

/// [`run_training`] with settings added to the tiny config: `("section", "key = value")`, the
/// section appended when the tiny config has none.
fn run_training_with(tag: &str, representation: &str, settings: &[(&str, &str)]) -> (Vec<Value>, Value, String) {
    let dir = Scratch::new(tag);
    let name = unique_name(tag);
    let mut text = tiny_config(&name, representation);
    for (section, line) in settings {
        let header = format!("[{section}]\n");
        if text.contains(&header) {
            text = text.replacen(&header, &format!("{header}{line}\n"), 1);
        } else {
            // A section the tiny config leaves at its defaults (`[td3]` since issue 34).
            text.push_str(&format!("\n{header}{line}\n"));
        }
    }
    let config = dir.write("run.toml", &text);
    let run_dir = dir.path().join("run");
    let out = run_in(
        dir.path(),
        "learner",
        &["--config", config.to_str().unwrap(), "--run-dir", run_dir.to_str().unwrap()],
    );
    let log = stderr(&out);
    assert!(out.status.success(), "learner failed:\n{log}");
    assert!(!log.contains('\u{1b}'), "colour codes in a redirected log");
    assert!(run_dir.join("config.toml").is_file());
    let summary: Value = serde_json::from_str(stdout(&out).trim()).expect("the summary line is JSON");
    let lines = read_metrics(&run_dir);
    assert!(shm_files_of(&name).is_empty(), "left behind: {:?}", shm_files_of(&name));
    (lines, summary, log)
}

#[test]
fn acr_td3_runs_both_stages_with_two_actors() {
    let (lines, summary, log) = run_training("e2e-acr", "acr");

    // The actors log a control message at INFO only when it changes the phase (or shuts them
    // down): per actor, random → policy, then evaluate → policy around each evaluation, then the
    // shutdown; the replay-ratio hold's pauses stay at debug.
    let evaluations = lines.iter().filter(|l| l["eval_return"].is_f64()).count();
    let control_lines = log.lines().filter(|l| l.contains("INFO") && l.contains(" control seq=")).count();
    assert!(control_lines <= 2 * (2 + 2 * evaluations + 1), "{control_lines} control lines at INFO for {evaluations} evaluations");

    // Transitions flowed, and stage 1 gave way to stage 2.
    let stages: BTreeSet<&str> = lines.iter().filter_map(|l| l["stage"].as_str()).collect();
    for stage in ["random", "pretrain", "policy", "evaluate"] {
        assert!(stages.contains(stage), "stage {stage} never appeared: {stages:?}\n{log}");
    }
    let last = lines.last().unwrap();
    assert!(last["env_steps"].as_u64().unwrap() >= 3600, "{last}");
    assert!(last["random_replay_size"].as_u64().unwrap() >= 200, "{last}");
    assert!(last["replay_size"].as_u64().unwrap() > 1000, "{last}");

    // The weights version rose and reached the actors.
    assert!(max_u64(&lines, "policy_version") >= 10, "{last}");
    assert!(max_u64(&lines, "actor_policy_version") >= 5, "{last}");
    assert!(max_u64(&lines, "representation_version") >= 10, "periodic updates ran: {last}");

    // Evaluations appeared, and the run ended with one.
    let evals: Vec<f64> = lines.iter().filter_map(|l| l["eval_return"].as_f64()).collect();
    assert!(evals.len() >= 2, "evaluations: {evals:?}");
    assert_eq!(summary["eval_returns"].as_array().unwrap().len(), evals.len());
    assert!(lines.iter().any(|l| l["episodic_return"].is_f64()), "no training episode reported");

    // The replay ratio held: updates never ran ahead of the steps, nor fell far behind.
    for line in &lines {
        let ratio = line["replay_ratio"].as_f64().unwrap();
        assert!(ratio <= 1.0 + 1e-9, "{line}");
    }
    let ratio = last["replay_ratio"].as_f64().unwrap();
    assert!(ratio >= 0.85, "replay ratio at the end: {ratio}\n{last}");
    assert_eq!(last["rejected_messages"].as_u64(), Some(0), "{last}");

    // The critic trained on relabelled latents (acr.relabel, set above): stored chunks were
    // re-encoded as the representation changed, and the time it took is reported.
    let relabelled: u64 = lines.iter().filter_map(|l| l["relabel_chunks"].as_u64()).sum();
    assert!(relabelled > 0, "no chunk was relabelled: {last}");
    assert!(lines.iter().any(|l| l["relabel_ms"].as_f64().is_some_and(|ms| ms > 0.0)), "{last}");
}

#[test]
fn td3_over_raw_chunks_runs_end_to_end() {
    // The control of issue 14: the policy outputs whole raw chunks of acr.k = 4 actions.
    let (lines, summary, log) = run_training("e2e-chunks", "chunks");
    let last = lines.last().unwrap();
    assert!(last["env_steps"].as_u64().unwrap() >= 3600, "{last}\n{log}");
    assert_eq!(summary["representation"], "chunks");
    assert_eq!(last["replay_size"], last["env_steps"], "{last}");
    assert!(max_u64(&lines, "actor_policy_version") >= 5, "{last}");
    let evals = summary["eval_returns"].as_array().unwrap();
    assert!(evals.len() >= 2 && evals.iter().all(|r| r.as_f64().unwrap().is_finite()), "{summary}");
    let relabelled: u64 = lines.iter().filter_map(|l| l["relabel_chunks"].as_u64()).sum();
    assert_eq!(relabelled, 0, "nothing to relabel without a representation: {last}");
}

#[test]
fn plain_td3_on_raw_actions_runs_end_to_end() {
    let (lines, summary, log) = run_training("e2e-td3", "identity");
    let last = lines.last().unwrap();
    assert!(last["env_steps"].as_u64().unwrap() >= 3600, "{last}\n{log}");
    // The random start-up chunks are TD3 experience too: D holds every step.
    assert_eq!(last["replay_size"], last["env_steps"], "{last}");
    assert!(max_u64(&lines, "actor_policy_version") >= 5, "{last}");
    assert_eq!(summary["representation"], "identity");
    let ratio = last["replay_ratio"].as_f64().unwrap();
    assert!((0.85..=1.0).contains(&ratio), "replay ratio at the end: {ratio}");
}

#[test]
fn ctrl_c_during_pretraining_stops_the_run_cleanly() {
    let dir = Scratch::new("e2e-sigint");
    let name = unique_name("e2e-int");
    // Pre-training long enough that only an interruption ends it within the test.
    let config = tiny_config(&name, "acr").replace("pretrain_encoder_steps = 40", "pretrain_encoder_steps = 1000000");
    let config = dir.write("run.toml", &config);
    let run_dir = dir.path().join("run");
    let child = std::process::Command::new(acr_tests::bin("learner"))
        .args(["--config", config.to_str().unwrap(), "--run-dir", run_dir.to_str().unwrap()])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("the learner starts");
    // Wait for the end of stage 1's collection (the "random" line), then interrupt.
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
    loop {
        let text = std::fs::read_to_string(run_dir.join("metrics.jsonl")).unwrap_or_default();
        if text.contains("\"stage\":\"random\"") {
            break;
        }
        assert!(std::time::Instant::now() < deadline, "stage 1 never finished");
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    std::thread::sleep(std::time::Duration::from_millis(300));
    let interrupted = std::time::Instant::now();
    // SAFETY: kill(2) on the child we started and have not reaped.
    unsafe { kill(child.id() as i32, 2) };
    let out = child.wait_with_output().unwrap();
    let waited = interrupted.elapsed();
    let log = stderr(&out);
    assert!(out.status.success(), "{:?}\n{log}", out.status);
    assert!(waited < std::time::Duration::from_secs(20), "took {waited:?} to stop\n{log}");
    let summary: Value = serde_json::from_str(stdout(&out).trim()).expect("the summary line is JSON");
    assert_eq!(summary["stopped_early"], true, "{summary}");
    assert!(shm_files_of(&name).is_empty(), "left behind: {:?}", shm_files_of(&name));
}

#[test]
fn a_second_ctrl_c_ends_the_run_at_once_with_status_130_and_kills_its_actors() {
    let dir = Scratch::new("e2e-sigint2");
    let name = unique_name("e2e-int2");
    let config = dir.write("run.toml", &tiny_config(&name, "acr"));
    let run_dir = dir.path().join("run");
    let child = std::process::Command::new(acr_tests::bin("learner"))
        .args(["--config", config.to_str().unwrap(), "--run-dir", run_dir.to_str().unwrap()])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("the learner starts");
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
    let actors = loop {
        let actors = actors_of(&name);
        if actors.len() == 2 {
            break actors;
        }
        assert!(std::time::Instant::now() < deadline, "the actors never started");
        std::thread::sleep(std::time::Duration::from_millis(20));
    };
    // Stopped actors never exit when told to, so the clean stop the first Ctrl-C asks for
    // waits for them (up to 10 s): the second Ctrl-C comes while it does.
    for &pid in &actors {
        // SAFETY: kill(2) with SIGSTOP on an actor of the learner this test started.
        unsafe { kill(pid as i32, 19) };
    }
    // SAFETY: kill(2) on the child we started and have not reaped.
    unsafe { kill(child.id() as i32, 2) };
    std::thread::sleep(std::time::Duration::from_millis(300));
    let forced = std::time::Instant::now();
    // SAFETY: as above.
    unsafe { kill(child.id() as i32, 2) };
    let out = child.wait_with_output().unwrap();
    let waited = forced.elapsed();
    let log = stderr(&out);
    assert_eq!(out.status.code(), Some(130), "{:?}\n{log}", out.status);
    assert!(waited < std::time::Duration::from_secs(5), "took {waited:?} to exit\n{log}");
    assert_eq!(log.matches("error: interrupted twice: stopped without a clean shutdown").count(), 1, "{log}");
    assert!(log.contains("interrupted: finishing the run (Ctrl-C again to force)"), "{log}");
    assert!(stdout(&out).trim().is_empty(), "a summary after a forced stop: {}", stdout(&out));
    assert!(!run_dir.join("summary.json").exists());
    // The actors were killed with it (they run in their own process group: the terminal's
    // Ctrl-C never reaches them).
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(5);
    while !actors_of(&name).is_empty() {
        assert!(std::time::Instant::now() < deadline, "actors outlived a forced stop: {:?}", actors_of(&name));
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    // A forced stop leaves the run's services to the next learner of the run, which cleans
    // them up as dead nodes'; this test has none, so it does what that learner would.
    // The dead nodes first (their folders), then what no node owns any more (as the grid
    // runner does before it starts a cell again).
    let run_id = protocol::RunId::new(name.clone()).unwrap();
    let _ = protocol::LearnerEndpoint::clean_dead_nodes(&run_id);
    let ipc_dirs = protocol::names::ipc_dirs();
    let dirs: Vec<&std::path::Path> = ipc_dirs.iter().map(std::path::Path::new).collect();
    learner::grid::cell::remove_stale_ipc_files(&name, &dirs);
    assert!(shm_files_of(&name).is_empty(), "left behind: {:?}", shm_files_of(&name));
}

/// The live processes started with `--run-id <run>` (the run's actors; zombies excluded).
fn actors_of(run: &str) -> Vec<u32> {
    let needle = format!("\0--run-id\0{run}\0");
    let mut pids = Vec::new();
    for entry in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<u32>() else { continue };
        let Ok(cmdline) = std::fs::read(entry.path().join("cmdline")) else { continue };
        if String::from_utf8_lossy(&cmdline).contains(&needle) {
            pids.push(pid);
        }
    }
    pids
}

unsafe extern "C" {
    fn kill(pid: i32, sig: i32) -> i32;
}

/// Issue 33's settings end to end: ACR with stage 1's random chunks put into `D`
/// (`schedule.random_in_policy_buffer = "all"`) and its range frozen after stage 1
/// (`acr.range_update = "frozen"`) while the representation keeps its periodic update.
#[test]
fn acr_with_its_random_chunks_in_d_and_a_frozen_range_runs_end_to_end() {
    let (lines, _, log) = run_training_with(
        "e2e-acr-parity",
        "acr",
        &[("schedule", "random_in_policy_buffer = \"all\""), ("acr", "range_update = \"frozen\""), ("acr", "remap_stored_z = true")],
    );
    let last = lines.last().unwrap();
    assert!(last["env_steps"].as_u64().unwrap() >= 3600, "{last}\n{log}");
    // D holds stage 2's steps and D_r's random chunks (200 of k = 4 steps, fewer where an
    // episode ended inside one), and no more than every random step.
    let (steps, stage2, in_d) = (last["env_steps"].as_u64().unwrap(), last["stage2_env_steps"].as_u64().unwrap(), last["replay_size"].as_u64().unwrap());
    let random_chunks = last["random_replay_size"].as_u64().unwrap();
    assert!(in_d >= stage2 + 4 * random_chunks * 9 / 10 && in_d <= steps, "D holds {in_d} of {steps} steps, {stage2} of stage 2: {last}");
    assert!(log.contains("D_r's chunks put into D"), "{log}");
    assert!(max_u64(&lines, "representation_version") >= 10, "periodic updates ran: {last}");
    let bs: BTreeSet<u32> = lines
        .iter()
        .filter(|l| l["stage"] == "policy" || l["stage"] == "evaluate")
        .filter_map(|l| l["b"].as_f64())
        .map(|b| (b as f32).to_bits())
        .collect();
    assert_eq!(bs.len(), 1, "the range moved in stage 2: {bs:?}");
}

/// The opposite check: plain TD3 with its random start-up steps kept out of `D`.
#[test]
fn plain_td3_with_its_random_steps_kept_out_of_d_runs_end_to_end() {
    let (lines, _, log) =
        run_training_with("e2e-td3-no-random", "identity", &[("schedule", "random_in_policy_buffer = \"none\"")]);
    let last = lines.last().unwrap();
    let (steps, stage2) = (last["env_steps"].as_u64().unwrap(), last["stage2_env_steps"].as_u64().unwrap());
    assert!(steps >= 3600 && stage2 < steps && last["random_replay_size"].as_u64().unwrap() >= 200, "{last}\n{log}");
    assert_eq!(last["replay_size"].as_u64().unwrap(), stage2, "D holds stage 2's steps only: {last}");
    assert!(max_u64(&lines, "actor_policy_version") >= 5, "{last}");
}

/// DynE end to end (issue 33): its VAE and SeLU action decoder pre-trained on `D_r`, TD3 in its
/// whitened latent with the actors decoding through the SeLU decoder of the snapshot.
#[test]
fn dyne_td3_runs_both_stages_with_two_actors() {
    let dyne = [
        ("dyne", "hidden = 32"),
        ("dyne", "vae_steps = 60"),
        ("dyne", "decoder_steps = 60"),
        ("dyne", "batch_size = 32"),
        ("dyne", "stat_samples = 200"),
        ("dyne", "marginal_batches = 4"),
        // DynE's actor update, at every sampled state.
        ("td3", "actor_states = \"every_step\""),
    ];
    let (lines, summary, log) = run_training_with("e2e-dyne", "dyne", &dyne);
    let stages: BTreeSet<&str> = lines.iter().filter_map(|l| l["stage"].as_str()).collect();
    for stage in ["random", "pretrain", "policy", "evaluate"] {
        assert!(stages.contains(stage), "stage {stage} never appeared: {stages:?}\n{log}");
    }
    assert_eq!(summary["representation"], "dyne");
    let last = lines.last().unwrap();
    assert!(last["env_steps"].as_u64().unwrap() >= 3600, "{last}");
    assert!(max_u64(&lines, "actor_policy_version") >= 5, "the actors acted with published weights: {last}");
    // Fixed after stage 1: no periodic update, one b for the whole of stage 2.
    assert_eq!(max_u64(&lines, "representation_version"), 1, "{last}");
    let bs: BTreeSet<u32> = lines.iter().filter(|l| l["stage"] == "policy").filter_map(|l| l["b"].as_f64()).map(|b| (b as f32).to_bits()).collect();
    assert_eq!(bs.len(), 1, "{bs:?}");
    let evals = summary["eval_returns"].as_array().unwrap();
    assert!(evals.len() >= 2 && evals.iter().all(|r| r.as_f64().unwrap().is_finite()), "{summary}");
}

/// A learner whose actors have not joined says so (issue 35: silence looked like a hang), and
/// how to start one when it starts none itself.
#[test]
fn a_learner_waiting_for_its_actors_says_so() {
    let dir = Scratch::new("e2e-waiting");
    let name = unique_name("e2e-wait");
    let config = dir.write("run.toml", &tiny_config(&name, "acr").replace("processes = 2", "processes = 0"));
    let run_dir = dir.path().join("run");
    let log_path = dir.path().join("learner.log");
    let child = std::process::Command::new(acr_tests::bin("learner"))
        .args(["--config", config.to_str().unwrap(), "--run-dir", run_dir.to_str().unwrap()])
        .stdout(std::process::Stdio::null())
        .stderr(std::fs::File::create(&log_path).unwrap())
        .spawn()
        .expect("the learner starts");
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(90);
    let log = loop {
        let log = std::fs::read_to_string(&log_path).unwrap_or_default();
        if log.contains("waiting for actors (0 joined") || std::time::Instant::now() > deadline {
            break log;
        }
        std::thread::sleep(std::time::Duration::from_millis(100));
    };
    // SAFETY: kill(2) on the child we started and have not reaped.
    unsafe { kill(child.id() as i32, 2) };
    let mut child = child;
    let status = child.wait().unwrap();
    assert!(log.contains("waiting for actors (0 joined"), "no waiting notice within 90 s:\n{log}");
    assert!(log.contains(&format!("--run-id {name}")) && log.contains("actors.processes = 0"), "{log}");
    assert!(status.success(), "{status:?}\n{}", std::fs::read_to_string(&log_path).unwrap_or_default());
    assert!(shm_files_of(&name).is_empty(), "left behind: {:?}", shm_files_of(&name));
}

/// Trains the tiny config with `settings` to its end, then resumes the finished run with a
/// larger budget (`--resume … --set run.total_env_steps=…`): returns both runs' metrics lines
/// and summaries.
fn train_then_resume(tag: &str, representation: &str, settings: &[(&str, &str)], more_steps: u64) -> [(Vec<Value>, Value, String); 2] {
    let dir = Scratch::new(tag);
    let name = unique_name(tag);
    let mut text = tiny_config(&name, representation);
    for (section, line) in settings {
        let header = format!("[{section}]\n");
        text = text.replacen(&header, &format!("{header}{line}\n"), 1);
    }
    let config = dir.write("run.toml", &text);
    let run_dir = dir.path().join("run");
    let first = run_in(dir.path(), "learner", &["--config", config.to_str().unwrap(), "--run-dir", run_dir.to_str().unwrap()]);
    let first_log = stderr(&first);
    assert!(first.status.success(), "learner failed:\n{first_log}");
    let first_lines = read_metrics(&run_dir);
    let total = format!("run.total_env_steps={}", 3600 + more_steps);
    let second = run_in(dir.path(), "learner", &["--resume", run_dir.to_str().unwrap(), "--set", &total]);
    let second_log = stderr(&second);
    assert!(second.status.success(), "the resumed learner failed:\n{second_log}");
    let all = read_metrics(&run_dir);
    assert!(all.len() > first_lines.len() && all[..first_lines.len()] == first_lines[..], "metrics.jsonl was appended to");
    let resumed = all[first_lines.len()..].to_vec();
    assert!(shm_files_of(&name).is_empty(), "left behind: {:?}", shm_files_of(&name));
    let summary = |out: &std::process::Output| -> Value { serde_json::from_str(stdout(out).trim()).expect("the summary line is JSON") };
    [(first_lines, summary(&first), first_log), (resumed, summary(&second), second_log)]
}

/// What a DDPG or SAC run and its resumption must show: the algorithm trained (its critic's
/// loss reported, the policy published and taken up by the actors), and the resumed run went
/// on from the checkpoint's counters to the larger budget.
fn check_run_and_resume(runs: &[(Vec<Value>, Value, String); 2], algorithm: &str, representation: &str) {
    let [(lines, summary, log), (resumed, summary2, log2)] = runs;
    assert_eq!(summary["algorithm"], algorithm, "{summary}");
    assert_eq!(summary["representation"], representation, "{summary}");
    let last = lines.last().unwrap();
    assert!(last["env_steps"].as_u64().unwrap() >= 3600, "{last}\n{log}");
    assert!(lines.iter().any(|l| l["losses/qf_loss"].is_f64()) && lines.iter().any(|l| l["losses/actor_loss"].is_f64()), "{last}");
    assert!(max_u64(lines, "actor_policy_version") >= 5, "{last}");
    assert!(summary["eval_returns"].as_array().unwrap().iter().all(|r| r.as_f64().unwrap().is_finite()), "{summary}");

    let first = &resumed[0];
    assert_eq!(first["stage"], "resume", "{first}\n{log2}");
    // The run's last checkpoint is its end: the resumed run starts from its counters and buffers.
    for field in ["env_steps", "updates", "replay_size", "random_replay_size", "policy_version"] {
        assert_eq!(first[field], last[field], "{field}: {first} after {last}");
    }
    let end = resumed.last().unwrap();
    assert!(end["env_steps"].as_u64().unwrap() >= 4800, "{end}\n{log2}");
    assert!(end["updates"].as_u64().unwrap() > last["updates"].as_u64().unwrap(), "{algorithm} kept training: {end}");
    assert!(resumed.iter().all(|l| l["replay_ratio"].as_f64().unwrap() <= 1.0 + 1e-9), "no burst of updates");
    assert_eq!(summary2["algorithm"], algorithm);
}

#[test]
fn plain_ddpg_on_raw_actions_trains_with_two_actors_and_resumes() {
    let runs = train_then_resume("e2e-ddpg", "identity", &[("run", "algorithm = \"ddpg\"")], 1200);
    check_run_and_resume(&runs, "ddpg", "identity");
}

#[test]
fn acr_ddpg_runs_both_stages_with_two_actors_and_resumes() {
    let runs = train_then_resume("e2e-acr-ddpg", "acr", &[("run", "algorithm = \"ddpg\"")], 1200);
    check_run_and_resume(&runs, "ddpg", "acr");
    let stages: BTreeSet<&str> = runs[0].0.iter().filter_map(|l| l["stage"].as_str()).collect();
    for stage in ["random", "pretrain", "policy", "evaluate"] {
        assert!(stages.contains(stage), "stage {stage} never appeared: {stages:?}");
    }
    assert!(max_u64(&runs[0].0, "representation_version") >= 10, "periodic updates ran");
}

/// SAC's own values: the temperature it used (moving from 1 with `sac.autotune`), the
/// policy's entropy, both finite on every line that has them.
fn check_sac_values(lines: &[Value]) {
    let alphas: Vec<f64> = lines.iter().filter_map(|l| l["losses/alpha"].as_f64()).collect();
    assert!(!alphas.is_empty() && alphas.iter().all(|a| a.is_finite() && *a > 0.0), "{alphas:?}");
    assert!(alphas.iter().any(|a| (a - 1.0).abs() > 1e-4), "α moved: {alphas:?}");
    let entropies: Vec<f64> = lines.iter().filter_map(|l| l["losses/entropy"].as_f64()).collect();
    assert!(!entropies.is_empty() && entropies.iter().all(|e| e.is_finite()), "{entropies:?}");
}

#[test]
fn plain_sac_on_raw_actions_trains_with_two_actors_and_resumes() {
    let runs = train_then_resume("e2e-sac", "identity", &[("run", "algorithm = \"sac\"")], 1200);
    check_run_and_resume(&runs, "sac", "identity");
    check_sac_values(&runs[0].0);
    check_sac_values(&runs[1].0);
}

#[test]
fn acr_sac_runs_both_stages_with_two_actors_and_resumes() {
    let runs = train_then_resume("e2e-acr-sac", "acr", &[("run", "algorithm = \"sac\"")], 1200);
    check_run_and_resume(&runs, "sac", "acr");
    check_sac_values(&runs[0].0);
    let stages: BTreeSet<&str> = runs[0].0.iter().filter_map(|l| l["stage"].as_str()).collect();
    for stage in ["random", "pretrain", "policy", "evaluate"] {
        assert!(stages.contains(stage), "stage {stage} never appeared: {stages:?}");
    }
}

/// The CVAE (issue 38): single-step latent actions from HyAR's conditional VAE, pre-trained on
/// `D_r`, updated periodically in stage 2 with its percentile range recomputed, the actors
/// decoding each action from the state and the latent through the snapshot's state-reading
/// decoder; resumed from its checkpoint.
#[test]
fn cvae_td3_runs_both_stages_with_two_actors_and_resumes() {
    let cvae = [
        ("cvae", "hidden = 32"),
        ("cvae", "pretrain_steps = 60"),
        ("cvae", "stat_samples = 200"),
        ("cvae", "range_samples = 200"),
        ("cvae", "batch_size = 32"),
    ];
    let runs = train_then_resume("e2e-cvae", "cvae", &cvae, 1200);
    check_run_and_resume(&runs, "td3", "cvae");
    let lines = &runs[0].0;
    let stages: BTreeSet<&str> = lines.iter().filter_map(|l| l["stage"].as_str()).collect();
    for stage in ["random", "pretrain", "policy", "evaluate"] {
        assert!(stages.contains(stage), "stage {stage} never appeared: {stages:?}");
    }
    // One environment step per chunk; periodic updates every acr.update_interval steps.
    assert!(max_u64(lines, "representation_version") >= 10, "periodic updates ran: {:?}", lines.last());
    assert!(lines.iter().filter(|l| l["stage"] == "policy").all(|l| l["b"].as_f64() == Some(1.0)), "HyAR's range has b = 1");
    assert!(lines.iter().any(|l| l["losses/repr_decoder"].is_f64()), "the VAE's losses are reported");
}

/// PLAS (issue 38): single-step latent actions from its state-conditioned VAE, the policy in
/// PLAS's fixed `2 · tanh`, the actors decoding from the state and the latent; resumed.
#[test]
fn plas_td3_runs_both_stages_with_two_actors_and_resumes() {
    let plas = [("plas", "hidden = 32"), ("plas", "pretrain_steps = 60"), ("plas", "batch_size = 32")];
    let runs = train_then_resume("e2e-plas", "plas", &plas, 1200);
    check_run_and_resume(&runs, "td3", "plas");
    let lines = &runs[0].0;
    assert!(max_u64(lines, "representation_version") >= 10, "periodic updates ran: {:?}", lines.last());
    assert!(lines.iter().filter(|l| l["stage"] == "policy").all(|l| l["b"].as_f64() == Some(2.0)), "PLAS's fixed range");
}

/// LASER (issue 38): PLAS's VAE with a transition model `(s, z) → s'`, its fixed `2 · tanh`;
/// resumed.
#[test]
fn laser_td3_runs_both_stages_with_two_actors_and_resumes() {
    let laser = [("laser", "hidden = 32"), ("laser", "pretrain_steps = 60"), ("laser", "stat_samples = 200"), ("laser", "batch_size = 32")];
    let runs = train_then_resume("e2e-laser", "laser", &laser, 1200);
    check_run_and_resume(&runs, "td3", "laser");
    let lines = &runs[0].0;
    assert!(max_u64(lines, "representation_version") >= 10, "periodic updates ran: {:?}", lines.last());
    assert!(lines.iter().filter(|l| l["stage"] == "policy").all(|l| l["b"].as_f64() == Some(2.0)), "PLAS's fixed range");
    assert!(lines.iter().any(|l| l["losses/repr_transition"].is_f64()), "the transition model's loss is reported");
}

/// PGRA (issue 38): the inverse-dynamics encoder `(s_t, s_{t+1}) → z`, whose latents the
/// trainer's relabelling (on in this config) computes from each stored chunk's next state, and
/// the actors' latent-only decoder; resumed.
#[test]
fn pgra_td3_runs_both_stages_with_two_actors_and_resumes() {
    let pgra = [("pgra", "hidden = 32"), ("pgra", "pretrain_steps = 60"), ("pgra", "range_samples = 200"), ("pgra", "batch_size = 32")];
    let runs = train_then_resume("e2e-pgra", "pgra", &pgra, 1200);
    check_run_and_resume(&runs, "td3", "pgra");
    let lines = &runs[0].0;
    assert!(max_u64(lines, "representation_version") >= 10, "periodic updates ran: {:?}", lines.last());
    assert!(lines.iter().filter(|l| l["stage"] == "policy").all(|l| l["b"].as_f64() == Some(1.0)), "HyAR's range has b = 1");
}

/// MERLION (issue 38): the single-step bisimulation encoder with its models and state-reading
/// decoder, updated periodically; resumed.
#[test]
fn merlion_td3_runs_both_stages_with_two_actors_and_resumes() {
    let merlion = [
        ("merlion", "hidden = 32"),
        ("merlion", "pretrain_encoder_steps = 40"),
        ("merlion", "pretrain_decoder_steps = 40"),
        ("merlion", "range_samples = 200"),
        ("merlion", "batch_size = 32"),
    ];
    let runs = train_then_resume("e2e-merlion", "merlion", &merlion, 1200);
    check_run_and_resume(&runs, "td3", "merlion");
    let lines = &runs[0].0;
    assert!(max_u64(lines, "representation_version") >= 10, "periodic updates ran: {:?}", lines.last());
    assert!(lines.iter().any(|l| l["losses/repr_encoder"].is_f64() && l["losses/repr_reward"].is_f64()), "the metric's losses are reported");
}
