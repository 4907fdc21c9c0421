//! Budgets that hold, on the real binaries: a task config run with a short
//! `--set run.total_env_steps` derives its stage 1, pre-training, range batch and evaluation
//! period from that budget and stops at it; a schedule that cannot fit its budget is refused
//! before anything runs, naming the fields.
//!
//! The guarantee tested: chunks are counted and stored while the run's environment steps are
//! below the budget `T`, the chunk that reaches `T` is kept whole and every later one dropped,
//! so a finished run has `T ≤ env_steps ≤ T + k − 1` however many actors and envs send
//! (here two actors of two envs each, stepped in lockstep).

use acr_tests::{Scratch, repo_root, run_in, stderr, stdout, unique_name};
use serde_json::Value;

fn thrower() -> String {
    repo_root().join("deploy/configs/thrower.toml").to_string_lossy().into_owned()
}

fn args<'a>(config: &'a str, sets: &'a [String]) -> Vec<&'a str> {
    let mut args = vec!["--config", config];
    for set in sets {
        args.extend(["--set", set.as_str()]);
    }
    args
}

#[test]
fn a_short_run_of_a_task_config_derives_its_schedule_and_stops_at_its_budget() {
    const T: u64 = 3000;
    const K: u64 = 8; // thrower's acr.k
    let dir = Scratch::new("budget-short");
    let name = unique_name("budget-short");
    let config = thrower();
    let run_dir = dir.path().join("run");
    let sets: Vec<String> = [
        format!("run.total_env_steps={T}"),
        format!("run.name=\"{name}\""),
        // Two actors of two envs each; narrow networks so that it trains in seconds (none of
        // these is a field of the schedule).
        "actors.envs_per_actor=2".into(),
        "acr.d_model=32".into(),
        "acr.d_ff=64".into(),
        "acr.model_hidden=64".into(),
        "acr.decoder_hidden=64".into(),
        "policy.hidden=64".into(),
        "schedule.eval_episodes=2".into(),
    ]
    .into();

    // --check writes the derived values out.
    let mut check = args(&config, &sets);
    check.push("--check");
    let out = run_in(dir.path(), "learner", &check);
    assert!(out.status.success(), "{}", stderr(&out));
    let resolved: toml_like::Table = toml_like::parse(&stdout(&out));
    // min(T/3, 80000) = 1000 random steps as chunks of 8; the floors of the rest.
    for (key, value) in [
        ("schedule.from_budget", "true"),
        ("schedule.random_chunks", "125"),
        ("schedule.eval_interval", "1000"),
        ("acr.pretrain_encoder_steps", "500"),
        ("acr.pretrain_decoder_steps", "500"),
        ("acr.range_batch_size", "1000"),
    ] {
        assert_eq!(resolved.get(key).map(String::as_str), Some(value), "{key} in\n{}", stdout(&out));
    }

    let mut start = args(&config, &sets);
    let run_dir_arg = run_dir.to_str().unwrap().to_string();
    start.extend(["--run-dir", &run_dir_arg]);
    let started = std::time::Instant::now();
    let out = run_in(dir.path(), "learner", &start);
    let log = stderr(&out);
    assert!(out.status.success(), "learner failed:\n{log}");
    eprintln!("the run took {:.1} s", started.elapsed().as_secs_f64());
    let summary: Value = serde_json::from_str(stdout(&out).trim()).expect("the summary line is JSON");
    let env_steps = summary["env_steps"].as_u64().unwrap();
    assert!((T..T + K).contains(&env_steps), "env_steps {env_steps} not in [{T}, {}]: {summary}", T + K - 1);
    assert_eq!(summary["stopped_early"], false, "{summary}");
    assert!(summary["chunks_past_budget"].is_u64(), "{summary}");

    // The run folder's config has the derived values, and the run used them.
    let folder = toml_like::parse(&std::fs::read_to_string(run_dir.join("config.toml")).unwrap());
    assert_eq!(folder.get("schedule.random_chunks").map(String::as_str), Some("125"));
    assert!(log.contains("chunks=125") && log.contains("encoder_steps=500 decoder_steps=500"), "{log}");
    let lines: Vec<Value> = std::fs::read_to_string(run_dir.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert!(lines.iter().all(|l| l["env_steps"].as_u64().unwrap() < T + K), "a metrics line past the budget");
    assert_eq!(lines.iter().filter_map(|l| l["random_replay_size"].as_u64()).max(), Some(125));
    // The first evaluation waited for the updates its steps are owed (replay ratio 1, E = 1000
    // stage-2 steps): never after a single update.
    let evals: Vec<&Value> = lines.iter().filter(|l| l["eval_return"].is_f64()).collect();
    assert!(!evals.is_empty(), "no evaluation");
    let first = evals[0];
    assert!(first["updates"].as_u64().unwrap() >= 1000, "the first evaluation after {} updates: {first}", first["updates"]);
}

#[test]
fn a_schedule_that_cannot_fit_its_budget_is_refused_naming_the_fields() {
    let dir = Scratch::new("budget-refused");
    let config = thrower();
    let run_dir = dir.path().join("run");
    // thrower's paper-scale stage 1 set by hand: 10^4 chunks of 8 in a 3000-step budget.
    let sets = ["run.total_env_steps=3000".to_string(), "schedule.random_chunks=10000".to_string()];
    for extra in [vec!["--check"], vec!["--run-dir", run_dir.to_str().unwrap()]] {
        let mut a = args(&config, &sets);
        a.extend(extra.iter().copied());
        let out = run_in(dir.path(), "learner", &a);
        assert!(!out.status.success(), "{a:?} accepted:\n{}", stdout(&out));
        let err = stderr(&out);
        for part in [
            "the schedule does not fit run.total_env_steps = 3000",
            "schedule.random_chunks = 10000 × acr.k = 8 = 80000",
            "replay.batch_size = 100",
            "need 80100 environment steps, 77100 more than run.total_env_steps",
            "derives it from the budget: 125",
        ] {
            assert!(err.contains(part), "{a:?}: no `{part}` in\n{err}");
        }
        assert_eq!(err.trim_end().lines().filter(|l| l.starts_with("error:")).count(), 1, "{err}");
    }
    assert!(!run_dir.exists(), "a refused run left its folder");
    // Left to the derivation, the same budget fits.
    let out = run_in(dir.path(), "learner", &["--config", &config, "--check", "--set", "run.total_env_steps=3000"]);
    assert!(out.status.success(), "{}", stderr(&out));
}

/// Just enough TOML for the resolved config `--check` prints: `[section]` headers and
/// `key = value` lines, read as dotted keys and the value's text.
mod toml_like {
    pub type Table = std::collections::BTreeMap<String, String>;

    pub fn parse(text: &str) -> Table {
        let mut section = String::new();
        let mut out = Table::new();
        for line in text.lines().map(str::trim) {
            if let Some(name) = line.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
                section = name.to_string();
            } else if let Some((key, value)) = line.split_once(" = ") {
                out.insert(format!("{section}.{key}"), value.trim().to_string());
            }
        }
        out
    }
}
