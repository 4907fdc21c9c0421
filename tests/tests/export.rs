//! A trained policy leaves the system (issue 18): `learner export` writes a run's checkpoint as
//! a safetensors file, `learner eval` runs it on its task (and `--video` draws the episode), and
//! the Python module `python/acr_actor/acr_policy.py` computes the same actions from the file
//! as the Rust forward.
//!
//! One tiny real run (learner + two actors) makes the checkpoint. The Python part needs numpy
//! and safetensors in the shared environment of `deploy/python-env.sh`; where that cannot be
//! made it is skipped with a message, unless `ACR_REQUIRE_PYTHON=1` (CI sets it) makes that
//! a failure.

use std::path::{Path, PathBuf};
use std::process::Command;

use acr_tests::{Scratch, python, repo_root, run_in, stderr, stdout, unique_name};
use protocol::policy_file::PolicyFile;
use protocol::snapshot::{Activation, DecoderLayout, ForwardScratch, PolicyLayout, Snapshot, SnapshotLayout};
use serde_json::Value;

fn tiny_config(name: &str) -> String {
    format!(
        r#"
[run]
name = "{name}"
env = "reacher-vertical"
seed = 5
total_env_steps = 2400
representation = "acr"

[actors]
processes = 2
envs_per_actor = 1

{training}
[checkpoint]
interval_updates = 200
keep = 3
"#,
        training = acr_tests::tiny_training(&[("schedule.metrics_interval_s", "0.5")])
    )
}

/// Deterministic states spread over `[-3, 3]`.
fn states(n: usize, obs_dim: usize) -> Vec<f32> {
    (0..n * obs_dim).map(|i| 3.0 * ((i as f32 * 0.618_034).fract() * 2.0 - 1.0)).collect()
}

/// The Rust actor's chunks for `obs` (`protocol::snapshot`'s forward, which the actor's
/// batched forward is held to bit for bit): `[n, k, act_dim]`.
fn rust_chunks(file: &PolicyFile, obs: &[f32], n: usize) -> Vec<f32> {
    let l = &file.layout;
    let snap = Snapshot::new(l, &file.values).unwrap();
    let mut scratch = ForwardScratch::new(l, n);
    let mut z = vec![0.0; n * l.latent_dim];
    snap.policy(obs, n, &mut scratch, &mut z).unwrap();
    snap.latent_from_z(&mut z);
    let mut chunks = vec![0.0; n * l.k * l.act_dim];
    snap.decode(obs, &z, n, &mut scratch, &mut chunks).unwrap();
    chunks
}

fn write_f32(path: &Path, values: &[f32]) {
    std::fs::write(path, values.iter().flat_map(|v| v.to_le_bytes()).collect::<Vec<u8>>()).unwrap();
}

fn read_f32(path: &Path) -> Vec<f32> {
    std::fs::read(path).unwrap().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect()
}

/// Python's chunks for `obs` from the file at `policy`, through `python/acr_actor/acr_policy.py`.
fn python_chunks(python: &Path, policy: &Path, obs: &[f32], dir: &Path) -> Vec<f32> {
    let (obs_path, out_path) = (dir.join("obs.f32"), dir.join("chunks.f32"));
    write_f32(&obs_path, obs);
    let out = Command::new(python)
        .arg(repo_root().join("python/acr_actor/acr_policy.py"))
        .args([policy, &obs_path, &out_path])
        .output()
        .expect("python starts");
    assert!(out.status.success(), "acr_policy.py failed:\n{}", stderr(&out));
    read_f32(&out_path)
}

fn assert_close(python: &[f32], rust: &[f32], what: &str) {
    assert_eq!(python.len(), rust.len(), "{what}: lengths");
    let worst = python.iter().zip(rust).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
    assert!(worst <= 1e-5, "{what}: Python and Rust actions differ by up to {worst}");
}

#[test]
fn python_computes_the_rust_actions_for_both_decoders() {
    let Some(python) = python() else { return };
    let dir = Scratch::new("export-py");
    for (decoder, k, latent_dim) in [(DecoderLayout::mlp(&[24, 16], Activation::Relu), 4, 3), (DecoderLayout::Identity, 2, 6)] {
        let layout = SnapshotLayout { obs_dim: 11, act_dim: 3, k, latent_dim, policy: PolicyLayout::deterministic(&[32, 20]), decoder };
        let s = layout.sections();
        let mut values: Vec<f32> = (0..layout.len()).map(|i| 0.4 * ((i as f32 * 1.37).sin())).collect();
        values[s.sigma.clone()].iter_mut().for_each(|v| *v = v.abs() + 0.5);
        values[s.b] = 1.7;
        values[s.act_low.clone()].copy_from_slice(&[-1.0, -2.0, -0.5]);
        values[s.act_high.clone()].copy_from_slice(&[1.0, 2.0, 0.25]);
        let file = PolicyFile { layout, values, meta: Default::default(), extra: Vec::new() };
        let path = dir.path().join("synthetic.safetensors");
        std::fs::write(&path, file.to_bytes("synthetic").unwrap()).unwrap();
        let obs = states(64, 11);
        let rust = rust_chunks(&file, &obs, 64);
        assert_close(&python_chunks(&python, &path, &obs, dir.path()), &rust, &format!("{:?}", file.layout.decoder));
    }
}

#[test]
fn a_trained_run_exports_evaluates_and_loads_in_python() {
    let dir = Scratch::new("export");
    let name = unique_name("export");
    let config = dir.write("run.toml", &tiny_config(&name));
    let run_dir = dir.path().join("run");
    let (cfg, rd) = (config.to_str().unwrap(), run_dir.to_str().unwrap());

    // Before the run: the folder does not exist, nothing to export.
    let out = run_in(dir.path(), "learner", &["export", rd, "-o", "x.safetensors"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("no run folder at"), "{}", stderr(&out));

    let out = run_in(dir.path(), "learner", &["--config", cfg, "--run-dir", rd]);
    assert!(out.status.success(), "learner failed:\n{}", stderr(&out));

    // Export, critics included.
    let policy_path = dir.path().join("policy.safetensors");
    let pp = policy_path.to_str().unwrap();
    let out = run_in(dir.path(), "learner", &["export", rd, "-o", pp, "--critics"]);
    assert!(out.status.success(), "export failed:\n{}", stderr(&out));
    let line: Value = serde_json::from_str(stdout(&out).trim()).expect("one JSON line");
    assert_eq!(line["task"], "reacher-vertical");
    assert_eq!(line["bytes"].as_u64(), Some(std::fs::metadata(&policy_path).unwrap().len()));
    let checkpoint = PathBuf::from(line["checkpoint"].as_str().unwrap());
    assert!(checkpoint.starts_with(run_dir.join("checkpoints")), "{checkpoint:?}");

    let file = PolicyFile::from_bytes(&std::fs::read(&policy_path).unwrap(), pp).unwrap();
    let l = &file.layout;
    let spec = protocol::tasks::spec("reacher-vertical").unwrap();
    assert_eq!((l.obs_dim, l.act_dim, l.k, l.latent_dim), (spec.obs_dim, spec.act_dim, 4, spec.act_dim), "k 4, latent = act_dim");
    assert_eq!(l.policy, PolicyLayout::deterministic(&[32, 32]));
    assert_eq!(l.decoder, DecoderLayout::mlp(&[32, 32], Activation::Relu));
    assert_eq!(file.meta["task"], "reacher-vertical");
    assert_eq!(file.meta["representation"], "acr");
    assert!(file.meta["config"].contains(&name), "the resolved config goes along");
    let names: Vec<&str> = file.extra.iter().map(|t| t.name.as_str()).collect();
    assert!(names.iter().any(|n| n.starts_with("encoder.")), "{names:?}");
    for c in ["critic1", "critic2"] {
        assert!(names.contains(&format!("{c}.0.weight").as_str()) && names.contains(&format!("{c}.2.bias").as_str()), "{names:?}");
    }
    // The exported weights are the checkpoint's trained ones, not a fresh initialisation: the
    // range was recomputed from data (σ is not the initial 1).
    assert!(file.values[l.sections().sigma].iter().any(|&s| s != 1.0), "σ is still the initial range");

    // Eval: one JSON line, deterministic for a seed, the same as the actor's check mode on
    // the exported file.
    let eval = |seed: &str| {
        let out = run_in(dir.path(), "learner", &["eval", rd, "--episodes", "2", "--seed", seed]);
        assert!(out.status.success(), "eval failed:\n{}", stderr(&out));
        serde_json::from_str::<Value>(stdout(&out).trim()).expect("one JSON line")
    };
    let (first, again, other) = (eval("3"), eval("3"), eval("4"));
    assert_eq!(first["policy"], "file");
    assert_eq!(first["episodes"], 2);
    assert_eq!(first["returns"].as_array().unwrap().len(), 2);
    let t = spec.max_episode_steps;
    assert_eq!(first["lengths"], serde_json::json!([t, t]), "reacher-vertical episodes run to the time limit");
    assert_eq!(first["returns"], again["returns"]);
    assert_ne!(first["returns"], other["returns"]);
    assert_eq!(first["checkpoint"].as_str(), Some(checkpoint.to_str().unwrap()));
    let out = run_in(dir.path(), "actor", &["--env", "reacher-vertical", "--policy", pp, "--episodes", "2", "--seed", "3"]);
    assert!(out.status.success(), "actor --policy failed:\n{}", stderr(&out));
    let direct: Value = serde_json::from_str(stdout(&out).trim()).unwrap();
    assert_eq!(direct["returns"], first["returns"]);
    // The wrong task for the file, and a checkpoint that is not one.
    let out = run_in(dir.path(), "actor", &["--env", "pusher", "--policy", pp, "--episodes", "1"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("was exported from a run on reacher-vertical, not pusher"), "{}", stderr(&out));
    let bogus = dir.write("bogus.acrck", "not a checkpoint");
    let out = run_in(dir.path(), "learner", &["eval", rd, "--checkpoint", bogus.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("cannot read the checkpoint"), "{}", stderr(&out));

    // Python computes the same actions from the file.
    let Some(python) = python() else { return };
    let obs = states(32, l.obs_dim);
    assert_close(&python_chunks(&python, &policy_path, &obs, dir.path()), &rust_chunks(&file, &obs, 32), "trained policy");

    // TensorBoard reads the run's event files (runs/<name>/tb/) with the metrics.jsonl values.
    let script = r#"
import json, sys
from tensorboard.backend.event_processing import event_accumulator
ea = event_accumulator.EventAccumulator(sys.argv[1], size_guidance={"scalars": 0})
ea.Reload()
print(json.dumps({t: [[e.step, e.value] for e in ea.Scalars(t)] for t in ea.Tags()["scalars"]}))
"#;
    let out = Command::new(&python).args(["-c", script]).arg(run_dir.join("tb")).output().unwrap();
    assert!(out.status.success(), "tensorboard could not read the events:\n{}", stderr(&out));
    let tb: Value = serde_json::from_str(stdout(&out).trim()).unwrap();
    let metrics: Vec<Value> = std::fs::read_to_string(run_dir.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let points = |tag: &str| -> Vec<(u64, f64)> {
        tb[tag].as_array().unwrap_or_else(|| panic!("no {tag} in {tb}")).iter().map(|p| (p[0].as_u64().unwrap(), p[1].as_f64().unwrap())).collect()
    };
    for tag in ["charts/episodic_return", "losses/qf_loss", "losses/actor_loss", "losses/repr_decoder", "charts/replay_ratio"] {
        assert!(!points(tag).is_empty(), "{tag} has no points");
    }
    // TensorBoard keeps one value per tag and step: of the lines with equal env steps (a stage
    // change) it shows one.
    let mut steps: Vec<u64> = metrics.iter().map(|m| m["env_steps"].as_u64().unwrap()).collect();
    steps.dedup();
    let sps = points("charts/SPS");
    assert_eq!(sps.iter().map(|p| p.0).collect::<Vec<_>>(), steps, "one event per metrics line, step = env steps");
    for (step, v) in &sps {
        let matches = metrics.iter().any(|m| {
            let want = m["SPS"].as_f64().unwrap();
            m["env_steps"] == *step && (v - want).abs() <= 1e-3 * want.abs().max(1.0)
        });
        assert!(matches, "SPS {v} at step {step} is no metrics line's");
    }
    let evals: Vec<(u64, f64)> = metrics.iter().filter_map(|m| Some((m["env_steps"].as_u64()?, m["eval_return"].as_f64()?))).collect();
    let tb_evals = points("charts/eval_return");
    assert_eq!(tb_evals.len(), evals.len());
    for (a, b) in tb_evals.iter().zip(&evals) {
        assert!(a.0 == b.0 && (a.1 - b.1).abs() < 1e-4 * b.1.abs().max(1.0), "{a:?} vs {b:?}");
    }

    // A video of an evaluation episode, drawn headless with MuJoCo's renderer (OSMesa, from
    // Debian's libosmesa6, which deploy/render-deps.sh installs): the episode is the evaluation's
    // own, and its frames are not blank and change over the episode.
    let deps = Command::new("bash").arg(repo_root().join("deploy/render-deps.sh")).output().unwrap();
    if !deps.status.success() {
        let why = format!("deploy/render-deps.sh failed: {}", stderr(&deps));
        assert!(!std::env::var("ACR_REQUIRE_PYTHON").is_ok_and(|v| v == "1"), "{why}");
        eprintln!("SKIPPED the video part of this test: {why}");
        return;
    }
    let gif = dir.path().join("episode.gif");
    let out = Command::new(acr_tests::bin("learner"))
        .args(["eval", rd, "--episodes", "1", "--seed", "3", "--video"])
        .arg(&gif)
        .arg("--python")
        .arg(&python)
        .env("PYTHONPATH", repo_root().join("python/acr_actor"))
        .current_dir(dir.path())
        .output()
        .unwrap();
    assert!(out.status.success(), "eval --video failed:\n{}", stderr(&out));
    let line: Value = serde_json::from_str(stdout(&out).trim()).expect("one JSON line");
    assert_eq!(line["returns"][0], first["returns"][0], "the video's episode is the evaluation's");
    let video = &line["video"];
    let frames = video["frames"].as_u64().unwrap();
    assert!(frames >= spec.max_episode_steps as u64 / 4, "{video}");
    assert_eq!(video["nonblank_frames"], frames, "{video}");
    // Read back independently: the GIF's frames, their spread, and how far they move from the first.
    let script = r#"
import json, sys
import numpy as np
from PIL import Image, ImageSequence
im = Image.open(sys.argv[1])
frames = [np.asarray(f.convert("RGB"), dtype=np.int16) for f in ImageSequence.Iterator(im)]
moved = [int((np.abs(f - frames[0]).sum(axis=2) > 30).sum()) for f in frames]
print(json.dumps({"n": len(frames), "size": [im.width, im.height], "min_std": min(float(f.std()) for f in frames), "max_moved_pixels": max(moved)}))
"#;
    let out = Command::new(&python).args(["-c", script]).arg(&gif).output().unwrap();
    assert!(out.status.success(), "the GIF does not read back:\n{}", stderr(&out));
    let back: Value = serde_json::from_str(stdout(&out).trim()).unwrap();
    assert_eq!(back["n"], frames, "{back}");
    assert_eq!(back["size"], serde_json::json!([video["width"], video["height"]]), "{back}");
    assert!(back["min_std"].as_f64().unwrap() > 10.0, "a blank frame: {back}");
    assert!(back["max_moved_pixels"].as_u64().unwrap() > 200, "the arm did not move in the video: {back}");
    // A format it cannot write is refused by name.
    let out = run_in(dir.path(), "learner", &["eval", rd, "--episodes", "1", "--video", "x.avi", "--python", python.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("expected a .gif, .png or .mp4 file"), "{}", stderr(&out));
}
