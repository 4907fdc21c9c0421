//! Python actors (issue 20): `python/acr_actor` speaks the learner's protocol over the same
//! iceoryx2 services as the Rust actor.
//!
//! - Two Python actors started by the learner train a gymnasium MuJoCo task (`gym:Pusher-v5`)
//!   to the end: transitions flow, weights versions reach the actors, evaluation returns appear.
//! - The Python forward computes the Rust forward's chunks from the same snapshot to 1e-5, its
//!   layout id is the Rust one, and its message structures have the Rust sizes and alignments.
//! - A Python actor's bad chunks (wrong dims, a NaN, another run's tag) are rejected and counted
//!   by the learner's endpoint, and the Python side refuses a snapshot of another layout.
//! - Of Python actors that ask for one id in the same instant, exactly one keeps it.
//! - Hand-started Python actors join by run id (the second with the next free id), SIGTERM ends
//!   one cleanly (status 0), and the other exits (status 1, a failed run) once its learner is
//!   gone.
//! - The Python actor's exit statuses are the system's: bad input (bad arguments, an unknown env
//!   id) exits 2 with one line and no traceback, no learner to join exits 1.
//! - A run whose `gym.python` cannot import `acr_actor`, or does not exist, is refused within
//!   seconds, before any actor starts, naming the interpreter, the module and the fix (issue 35).
//! - An actor child that crashes the same way on every start (a fake `acr_actor` package, and a
//!   fake Rust actor binary) stops the run early with its stderr quoted; one that crashes in
//!   different ways is restarted up to `actors.max_restarts`, and the error quotes its last
//!   lines.
//!
//! They need the shared Python environment of `deploy/python-env.sh` (iceoryx2 0.10.0, numpy,
//! gymnasium with MuJoCo); where it cannot be made they are skipped with a message, unless
//! `ACR_REQUIRE_PYTHON=1` (as `.ci/run` sets it).

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use acr_tests::{Scratch, bin, python, repo_root, shm_files_of, stderr, unique_name};
use protocol::snapshot::{
    Activation, DecoderInput, DecoderLayout, ForwardScratch, Hidden, PolicyHead, PolicyLayout, Snapshot, SnapshotLayout,
};
use protocol::*;
use serde_json::Value;

/// `python` with the checkout's `python/acr_actor` importable.
fn py(python: &Path) -> Command {
    let mut c = Command::new(python);
    c.env("PYTHONPATH", repo_root().join("python/acr_actor"));
    c
}

const PUSHER_GYM: &str = r#"
[gym]
obs_dim = 23
act_low = [-2.0, -2.0, -2.0, -2.0, -2.0, -2.0, -2.0]
act_high = [2.0, 2.0, 2.0, 2.0, 2.0, 2.0, 2.0]
max_episode_steps = 100
dt = 0.05
"#;

fn config(name: &str, python: &Path, processes: u32, total: u64, connect_timeout_s: u64) -> String {
    format!(
        r#"
[run]
name = "{name}"
env = "gym:Pusher-v5"
seed = 5
total_env_steps = {total}
representation = "acr"
{PUSHER_GYM}python = "{python}"

[actors]
processes = {processes}
envs_per_actor = 2
max_restarts = 0
connect_timeout_s = {connect_timeout_s}

{training}"#,
        python = python.display(),
        training = acr_tests::tiny_training(&[
            ("schedule.eval_interval", "1000"),
            ("schedule.eval_episodes", "2"),
            ("schedule.metrics_interval_s", "0.5"),
            ("acr.decoder_hidden", "48"),
        ])
    )
}

fn learner(dir: &Scratch, cfg: &Path, run_dir: &Path) -> Command {
    let mut c = Command::new(bin("learner"));
    c.args(["--config", cfg.to_str().unwrap(), "--run-dir", run_dir.to_str().unwrap()])
        .env("PYTHONPATH", repo_root().join("python/acr_actor"))
        .current_dir(dir.path());
    c
}

fn metrics(run_dir: &Path) -> Vec<Value> {
    std::fs::read_to_string(run_dir.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

#[test]
fn two_python_actors_train_a_gymnasium_task_to_the_end() {
    let Some(python) = python() else { return };
    let dir = Scratch::new("py-actors");
    let name = unique_name("pyact");
    let cfg = dir.write("run.toml", &config(&name, &python, 2, 3000, 30));
    let run_dir = dir.path().join("run");
    let out = learner(&dir, &cfg, &run_dir).output().unwrap();
    let err = stderr(&out);
    assert!(out.status.success(), "the learner failed:\n{err}");
    assert!(err.matches("actor endpoint connected").count() >= 2, "two Python actors connect:\n{err}");

    let summary: Value = serde_json::from_slice(&std::fs::read(run_dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["env"], "gym:Pusher-v5");
    assert!(summary["env_steps"].as_u64().unwrap() >= 3000, "{summary}");
    assert!(summary["updates"].as_u64().unwrap() > 1000, "{summary}");
    let evals = summary["eval_returns"].as_array().unwrap();
    assert!(!evals.is_empty(), "evaluation returns appear: {summary}");
    // Pusher's returns are negative distances and control costs, well away from zero.
    assert!(evals.iter().all(|r| r.as_f64().unwrap() < -1.0 && r.as_f64().unwrap() > -1000.0), "{summary}");

    let lines = metrics(&run_dir);
    let last = lines.last().unwrap();
    assert_eq!(last["rejected_messages"], 0, "nothing the Python actors sent was rejected: {last}");
    // The actors acted with weights the learner published (the policy version in their chunks).
    let acted = lines.iter().filter_map(|l| l["actor_policy_version"].as_u64()).max().unwrap_or(0);
    assert!(acted >= 5, "weights versions reach the Python actors (highest acted with: {acted})");
    assert!(err.contains("shutdown requested by the learner"), "{err}");
    assert!(shm_files_of(&name).is_empty(), "left behind: {:?}", shm_files_of(&name));

    // `learner eval` runs the trained policy through `<python> -m acr_actor eval`.
    let out = Command::new(bin("learner"))
        .args(["eval", run_dir.to_str().unwrap(), "--episodes", "2", "--seed", "3"])
        .env("PYTHONPATH", repo_root().join("python/acr_actor"))
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    let line: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(line["env"], "gym:Pusher-v5");
    assert_eq!(line["lengths"], serde_json::json!([100, 100]), "{line}");
    assert!(line["mean_return"].as_f64().unwrap() < -1.0, "{line}");
}

fn layouts() -> Vec<SnapshotLayout> {
    vec![
        SnapshotLayout {
            obs_dim: 23,
            act_dim: 7,
            k: 4,
            latent_dim: 14,
            policy: PolicyLayout::deterministic(&[64, 32]),
            decoder: DecoderLayout::mlp(&[48, 40], Activation::Relu),
        },
        SnapshotLayout { obs_dim: 11, act_dim: 2, k: 1, latent_dim: 2, policy: PolicyLayout::deterministic(&[16]), decoder: DecoderLayout::Identity },
        // DynE's decoder (SeLU), and every other kind of head, layer and decoder input.
        SnapshotLayout { obs_dim: 11, act_dim: 2, k: 4, latent_dim: 2, policy: PolicyLayout::deterministic(&[16]), decoder: DecoderLayout::mlp(&[24, 20], Activation::Selu) },
        SnapshotLayout {
            obs_dim: 11,
            act_dim: 2,
            k: 3,
            latent_dim: 3,
            policy: PolicyLayout { head: PolicyHead::SquashedGaussian, hidden: vec![Hidden::new(32, Activation::Relu).normed(), Hidden::new(16, Activation::Tanh)] },
            decoder: DecoderLayout::Mlp { input: DecoderInput::StateLatent, hidden: vec![Hidden::new(24, Activation::Elu).normed(), Hidden::new(20, Activation::Relu)] },
        },
    ]
}

fn write_f32(path: &Path, values: &[f32]) {
    std::fs::write(path, values.iter().flat_map(|v| v.to_le_bytes()).collect::<Vec<u8>>()).unwrap();
}

fn read_f32(path: &Path) -> Vec<f32> {
    std::fs::read(path).unwrap().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect()
}

/// Values spread over `[-scale, scale]`, deterministic; `b` positive and the bounds ordered.
fn snapshot_values(layout: &SnapshotLayout) -> Vec<f32> {
    let s = layout.sections();
    let mut v: Vec<f32> = (0..s.len).map(|i| 0.3 * ((i as f32 * 0.754_877_7).fract() * 2.0 - 1.0)).collect();
    v[s.b] = 1.7;
    for j in 0..layout.act_dim {
        v[s.act_low.start + j] = -1.0 - 0.5 * j as f32;
        v[s.act_high.start + j] = 1.0 + 0.25 * j as f32;
    }
    for x in &mut v[s.sigma] {
        *x = x.abs() + 0.5;
    }
    v
}

#[test]
fn the_python_forward_layout_id_and_message_sizes_are_the_rust_ones() {
    let Some(python) = python() else { return };
    let dir = Scratch::new("py-forward");
    let script = r#"
import json, sys
import numpy as np
from acr_actor import wire
from acr_actor.snapshot import Layout, Snapshot
lay = Layout.from_description(json.loads(sys.argv[1]))
values = np.fromfile(sys.argv[2], dtype="<f4")
obs = np.fromfile(sys.argv[3], dtype="<f4").reshape(-1, lay.obs_dim)
eps = np.fromfile(sys.argv[5], dtype="<f4").reshape(-1, lay.latent_dim)
snap = Snapshot(lay, values, 1)
# Every batch size the forward treats apart (one row; the stacked rows below 4; a matrix
# product from 4 on), each over the first rows of the observations; then a stochastic head's
# draws of the given standard normals (the mode again for a deterministic one).
chunks = [snap.decode(snap.policy_z(obs[:m]), obs[:m]).reshape(-1) for m in (1, 2, 3, len(obs))]
chunks.append(snap.decode(snap.policy_z(obs, eps), obs).reshape(-1))
np.concatenate(chunks).astype("<f4").tofile(sys.argv[4])
print(json.dumps({"layout_id": lay.layout_id(), "len": len(lay), "sizes": wire.SIZES,
                  "run_tag": wire.run_tag("pusher-py_7")}))
"#;
    let n = 9;
    for layout in layouts() {
        let values = snapshot_values(&layout);
        let obs: Vec<f32> = (0..n * layout.obs_dim).map(|i| 3.0 * ((i as f32 * 0.618_034).fract() * 2.0 - 1.0)).collect();
        let eps: Vec<f32> = (0..n * layout.latent_dim).map(|i| 2.0 * ((i as f32 * 0.414_213_56).fract() * 2.0 - 1.0)).collect();
        let (vp, op, cp, ep) =
            (dir.path().join("values.f32"), dir.path().join("obs.f32"), dir.path().join("chunks.f32"), dir.path().join("eps.f32"));
        write_f32(&vp, &values);
        write_f32(&op, &obs);
        write_f32(&ep, &eps);
        // The layout as the Python actor reads it: from the run description.
        let spec = String::from_utf8(protocol::describe::RunDescription::new("reacher-vertical", &layout).to_bytes()).unwrap();
        let out = py(&python).args(["-c", script, &spec]).args([&vp, &op, &cp, &ep]).output().unwrap();
        assert!(out.status.success(), "{}", stderr(&out));
        let line: Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(line["layout_id"].as_u64(), Some(layout.layout_id()), "{:?}", layout.decoder);
        assert_eq!(line["len"].as_u64(), Some(layout.len() as u64));
        assert_eq!(line["run_tag"].as_u64(), Some(RunId::new("pusher-py_7").unwrap().tag()));
        for (name, size, align) in [
            ("Dims", size_of::<Dims>(), align_of::<Dims>()),
            ("ChunkHeader", size_of::<ChunkHeader>(), align_of::<ChunkHeader>()),
            ("WeightsHeader", size_of::<WeightsHeader>(), align_of::<WeightsHeader>()),
            ("ControlMessage", size_of::<ControlMessage>(), align_of::<ControlMessage>()),
            ("EpisodeReportMessage", size_of::<EpisodeReportMessage>(), align_of::<EpisodeReportMessage>()),
        ] {
            assert_eq!(line["sizes"][name], serde_json::json!([size, align]), "{name}");
        }

        let snap = Snapshot::new(&layout, &values).unwrap();
        let mut scratch = ForwardScratch::new(&layout, n);
        let mut z = vec![0.0; n * layout.latent_dim];
        snap.policy(&obs, n, &mut scratch, &mut z).unwrap();
        snap.latent_from_z(&mut z);
        let mut rust = vec![0.0; n * layout.k * layout.act_dim];
        snap.decode(&obs, &z, n, &mut scratch, &mut rust).unwrap();
        // The draws of the same standard normals (the mode for a deterministic head).
        let mut drawn = vec![0.0; n * layout.latent_dim];
        snap.policy_sample(&obs, Some(&eps), n, &mut scratch, &mut drawn).unwrap();
        snap.latent_from_z(&mut drawn);
        let mut rust_drawn = vec![0.0; n * layout.k * layout.act_dim];
        snap.decode(&obs, &drawn, n, &mut scratch, &mut rust_drawn).unwrap();
        let python_chunks = read_f32(&cp);
        let per_row = layout.k * layout.act_dim;
        assert_eq!(python_chunks.len(), (1 + 2 + 3 + n + n) * per_row);
        let mut at = 0;
        for (m, rust) in [(1, &rust), (2, &rust), (3, &rust), (n, &rust), (n, &rust_drawn)] {
            let (py_m, rust_m) = (&python_chunks[at..at + m * per_row], &rust[..m * per_row]);
            at += m * per_row;
            let worst = py_m.iter().zip(rust_m).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
            assert!(worst <= 1e-5, "{layout:?}, {m} rows: the Python chunks differ from the Rust ones by up to {worst}");
        }
        // Not trivially equal: the chunks vary, and a stochastic head's draws are not its mode.
        assert!(rust.iter().any(|&x| (x - rust[0]).abs() > 1e-3));
        assert_eq!(rust_drawn != rust, layout.policy.head.is_stochastic(), "{layout:?}");
    }
}

/// Lines of a child's stdout, read on a thread of their own.
fn lines_of(child: &mut Child) -> std::sync::mpsc::Receiver<String> {
    let stdout = child.stdout.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    rx
}

#[test]
fn bad_messages_from_python_are_rejected_and_counted_and_python_refuses_a_foreign_layout() {
    let Some(python) = python() else { return };
    let run = RunId::unique("pyraw");
    let layout = layouts().remove(0);
    let dims = Dims::new(23, 7, 14, 4).unwrap();
    let mut config = LearnerConfig::new(run.clone(), dims);
    config.max_weights_len = layout.len();
    let mut learner = LearnerEndpoint::create(config).unwrap();
    let mut child = py(&python)
        .arg(repo_root().join("tests/python/raw_actor.py"))
        .args([run.as_str(), "23", "7", "14", "4", &layout.layout_id().to_string(), &layout.len().to_string()])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let lines = lines_of(&mut child);
    let expect_line = |prefix: &str| -> String {
        let line = lines.recv_timeout(Duration::from_secs(30)).unwrap_or_else(|_| panic!("no `{prefix}` line from raw_actor.py"));
        assert!(line.starts_with(prefix), "expected `{prefix}…`, found {line:?}");
        line
    };
    expect_line("sent");

    // The learner takes the good chunk and rejects the other three, each for its reason.
    let mut accepted = 0;
    let deadline = Instant::now() + Duration::from_secs(10);
    while (accepted < 1 || learner.rejections().of_kind(MessageKind::Chunk) < 3) && Instant::now() < deadline {
        learner.wait(Duration::from_millis(50)).unwrap();
        learner.check_liveness().unwrap();
        while let Some(chunk) = learner.try_recv_chunk().unwrap() {
            assert_eq!(chunk.view().header().actor_id, 0);
            accepted += 1;
        }
    }
    assert_eq!(accepted, 1);
    let r = learner.rejections();
    assert_eq!(r.get(MessageKind::Chunk, RejectReason::Dims), 1);
    assert_eq!(r.get(MessageKind::Chunk, RejectReason::NonFinite), 1);
    assert_eq!(r.get(MessageKind::Chunk, RejectReason::RunId), 1);

    // A snapshot of another layout is refused by the Python side; the right one is taken.
    let values = snapshot_values(&layout);
    let meta = |version: u64, layout_id: u64| WeightsMeta {
        weights_version: WeightsVersion(version),
        representation_version: RepresentationVersion(0),
        layout_id: LayoutId(layout_id),
        latent_dim: 14,
        b: 1.7,
    };
    learner.publish_weights(&meta(1, layout.layout_id() ^ 0xff), &values).unwrap();
    let line = expect_line("rejected");
    assert_eq!(line, "rejected weights layout");
    learner.publish_weights(&meta(2, layout.layout_id()), &values).unwrap();
    let last = loop {
        learner.check_liveness().unwrap();
        if let Ok(line) = lines.recv_timeout(Duration::from_millis(100)) {
            break line;
        }
    };
    let report: Value = serde_json::from_str(&last).unwrap();
    assert_eq!(report["held_weights"], 2, "{report}");
    assert_eq!(report["rejections"]["weights/layout"], 1, "{report}");
    let status = child.wait().unwrap();
    let mut err = String::new();
    std::io::Read::read_to_string(child.stderr.as_mut().unwrap(), &mut err).unwrap();
    assert!(status.success(), "{err}");
    drop(learner);
    assert!(shm_files_of(run.as_str()).is_empty(), "left behind: {:?}", shm_files_of(run.as_str()));
}

#[test]
fn a_hand_started_python_actor_joins_by_run_id_and_exits_when_its_learner_is_gone() {
    let Some(python) = python() else { return };
    let dir = Scratch::new("py-hand");
    let name = unique_name("pyhand");
    let cfg = dir.write("run.toml", &config(&name, &python, 0, 1_000_000, 2));
    let run_dir = dir.path().join("run");
    let mut learner_child = learner(&dir, &cfg, &run_dir).stdout(Stdio::null()).stderr(Stdio::piped()).spawn().unwrap();
    // No waiting for a resumed learner (the default waits 600 s, as the Rust actor): this one
    // is to exit with status 1 (a failed run) once its learner is gone.
    let mut actor = py(&python)
        .args(["-m", "acr_actor", "--run-id", &name, "-n", "1", "--reconnect-timeout-s", "0"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Training goes on with the hand-started actor: wait for metrics with updates.
    let deadline = Instant::now() + Duration::from_secs(90);
    let trained = loop {
        let updates = std::fs::read_to_string(run_dir.join("metrics.jsonl"))
            .ok()
            .and_then(|t| t.lines().last().map(str::to_string))
            .and_then(|l| serde_json::from_str::<Value>(&l).ok())
            .and_then(|v| v["updates"].as_u64())
            .unwrap_or(0);
        if updates > 100 || Instant::now() > deadline {
            break updates;
        }
        assert!(actor.try_wait().unwrap().is_none(), "the actor ended early");
        std::thread::sleep(Duration::from_millis(200));
    };
    assert!(trained > 100, "the run trains with a hand-started Python actor (updates {trained})");
    // A second one joins with the next free id, and SIGTERM ends it cleanly (status 0) while the
    // run goes on.
    let mut second = py(&python)
        .args(["-m", "acr_actor", "--run-id", &name, "-n", "1"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let joined = Instant::now();
    std::thread::sleep(Duration::from_secs(3));
    assert!(second.try_wait().unwrap().is_none(), "the second actor ended early");
    // SAFETY: kill(2) on a child we started and have not reaped.
    assert_eq!(unsafe { libc_kill(second.id() as i32, 15) }, 0);
    let status = loop {
        if let Some(s) = second.try_wait().unwrap() {
            break s;
        }
        assert!(joined.elapsed() < Duration::from_secs(20), "SIGTERM did not end the second actor");
        std::thread::sleep(Duration::from_millis(50));
    };
    let mut err2 = String::new();
    std::io::Read::read_to_string(second.stderr.as_mut().unwrap(), &mut err2).unwrap();
    assert!(status.success(), "{err2}");
    assert!(err2.contains("actor 1 connected") && err2.contains("signal received"), "{err2}");
    assert!(actor.try_wait().unwrap().is_none(), "the first actor goes on");
    learner_child.kill().unwrap();
    learner_child.wait().unwrap();
    let gone = Instant::now();
    let status = loop {
        if let Some(s) = actor.try_wait().unwrap() {
            break s;
        }
        assert!(gone.elapsed() < Duration::from_secs(30), "the actor outlived its learner by 30 s");
        std::thread::sleep(Duration::from_millis(100));
    };
    let mut err = String::new();
    std::io::Read::read_to_string(actor.stderr.as_mut().unwrap(), &mut err).unwrap();
    assert_eq!(status.code(), Some(1), "a lost learner is a failed run: {err}");
    assert!(err.contains("has been gone for"), "{err}");
    // The learner was killed: clean up what it left, as its successor would.
    LearnerEndpoint::clean_dead_nodes(&RunId::new(name.clone()).unwrap()).unwrap();
    assert!(shm_files_of(&name).is_empty(), "left behind: {:?}", shm_files_of(&name));
}

unsafe extern "C" {
    #[link_name = "kill"]
    fn libc_kill(pid: i32, sig: i32) -> i32;
}

#[test]
fn of_python_actors_that_ask_for_one_id_in_the_same_instant_exactly_one_keeps_it() {
    let Some(python) = python() else { return };
    let run = RunId::unique("pyrace");
    let dims = Dims::new(3, 2, 2, 2).unwrap();
    let _learner = LearnerEndpoint::create(LearnerConfig::new(run.clone(), dims)).unwrap();
    let dir = Scratch::new("pyrace");
    let (go, release) = (dir.path().join("go"), dir.path().join("release"));
    // Each process makes its endpoint once `go` exists, says how it went, and keeps it until
    // `release` exists (so every endpoint is up while the others try).
    let script = r#"
import os, sys, time
from acr_actor import endpoint, wire
run, go, release = sys.argv[1:4]
while not os.path.exists(go):
    time.sleep(0.001)
try:
    e = endpoint.Endpoint(run, 7, wire.Dims(3, 2, 2, 2), 1, 16, connect_timeout_s=5.0)
    print("kept", flush=True)
except endpoint.ActorIdTaken as err:
    e = None
    print("taken", err, flush=True)
while not os.path.exists(release):
    time.sleep(0.01)
if e is not None:
    e.close()
"#;
    let n = 4;
    let children: Vec<Child> = (0..n)
        .map(|_| {
            py(&python)
                .args(["-c", script, run.as_str()])
                .arg(&go)
                .arg(&release)
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap()
        })
        .collect();
    std::thread::sleep(Duration::from_millis(1500)); // the interpreters start
    std::fs::write(&go, b"").unwrap();
    let mut outcomes = Vec::new();
    let mut children: Vec<Child> = children;
    for child in &mut children {
        let mut line = String::new();
        BufReader::new(child.stdout.as_mut().unwrap()).read_line(&mut line).unwrap();
        outcomes.push(line.trim().to_string());
    }
    std::fs::write(&release, b"").unwrap();
    for mut child in children {
        let out = child.wait().unwrap();
        let mut err = String::new();
        std::io::Read::read_to_string(child.stderr.as_mut().unwrap(), &mut err).unwrap();
        assert!(out.success(), "{out:?}: {err}");
    }
    assert_eq!(outcomes.iter().filter(|o| *o == "kept").count(), 1, "{outcomes:?}");
    assert!(outcomes.iter().filter(|o| *o != "kept").all(|o| o.contains("actor id 7 is taken")), "{outcomes:?}");
}

/// A run description the Python actor cannot act with (an activation it does not know, a
/// decoder kind of a newer build) is refused with a message that names what, not decoded wrongly.
#[test]
fn the_python_side_refuses_a_layout_it_does_not_know_by_name() {
    let Some(python) = python() else { return };
    let layout = SnapshotLayout {
        obs_dim: 11,
        act_dim: 2,
        k: 4,
        latent_dim: 2,
        policy: PolicyLayout::deterministic(&[16]),
        decoder: DecoderLayout::mlp(&[8], Activation::Selu),
    };
    let description = String::from_utf8(protocol::describe::RunDescription::new("reacher-vertical", &layout).to_bytes()).unwrap();
    assert!(description.contains(r#""activation":"selu""#), "{description}");
    let script = r#"
import json, sys
from acr_actor.snapshot import Layout
try:
    Layout.from_description(json.loads(sys.argv[1]))
except ValueError as e:
    print(e)
    sys.exit(3)
"#;
    for (from, to, needle) in [(r#""activation":"selu""#, r#""activation":"swish""#, "swish"), (r#""kind":"mlp""#, r#""kind":"flow""#, "flow")] {
        let out = py(&python).args(["-c", script, &description.replace(from, to)]).output().unwrap();
        assert_eq!(out.status.code(), Some(3), "{}", stderr(&out));
        let said = String::from_utf8_lossy(&out.stdout);
        assert!(said.contains(needle) && said.contains("expected"), "{said}");
    }
}

/// The Python actor's front door (issue 35): `--help` lists the other commands, and the wait for
/// a resumed learner defaults to the Rust actor's 600 s.
#[test]
fn the_python_actors_help_lists_its_commands_and_the_rust_reconnect_default() {
    let Some(python) = python() else { return };
    let out = py(&python).args(["-m", "acr_actor", "--help"]).output().unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    let help = String::from_utf8_lossy(&out.stdout);
    for command in ["acr_actor spec", "acr_actor eval", "acr_actor render", "default 600"] {
        assert!(help.contains(command), "--help does not say {command:?}:\n{help}");
    }
}

/// A learner (or other) command run with its stderr in a file, killed if it runs past `limit`:
/// its status, its stderr and how long it took.
fn run_limited(mut command: Command, dir: &Scratch, limit: Duration) -> (std::process::ExitStatus, String, Duration) {
    let log = dir.path().join(format!("stderr-{}.log", unique_name("cmd")));
    let started = Instant::now();
    let mut child = command
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .expect("the command starts");
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        if started.elapsed() > limit {
            let _ = child.kill();
            let _ = child.wait();
            panic!("still running after {limit:?}:\n{}", std::fs::read_to_string(&log).unwrap_or_default());
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    (status, std::fs::read_to_string(&log).unwrap_or_default(), started.elapsed())
}

/// The learner's own error, its last line that starts with `error: ` (and the lines quoted
/// under it).
fn error_of(stderr: &str) -> String {
    let at = if stderr.starts_with("error: ") { Some(0) } else { stderr.rfind("\nerror: ").map(|at| at + 1) };
    at.map(|at| stderr[at..].to_string()).unwrap_or_default()
}

/// Issue 35: a `gym.python` that cannot run the Python actors is diagnosed before the first
/// start, not after ten restarts: the run is refused within seconds (bad input), in one line
/// naming the interpreter, `acr_actor` and the fix, and the run folder is not made.
#[test]
fn a_gym_python_without_acr_actor_or_missing_is_refused_at_once_naming_it() {
    let dir = Scratch::new("py-nomodule");
    // An interpreter that does not exist.
    let missing = Path::new("/nonexistent/acr-test/bin/python3");
    let name = unique_name("pymissing");
    let cfg = dir.write("missing.toml", &config(&name, missing, 2, 3000, 30));
    let run_dir = dir.path().join("run-missing");
    let (status, err, took) = run_limited(learner(&dir, &cfg, &run_dir), &dir, Duration::from_secs(30));
    assert_eq!(status.code(), Some(2), "bad input: {err}");
    let line = error_of(&err);
    assert!(line.contains(&format!("gym.python = \"{}\": cannot run it", missing.display())), "{err}");
    assert!(line.contains("acr_actor") && line.contains("--set gym.python="), "the fix is named: {err}");
    assert_eq!(line.trim_end().lines().count(), 1, "one line: {line}");
    assert!(!err.contains("actor started"), "no actor was started: {err}");
    assert!(!run_dir.exists(), "the refused run made its folder");
    eprintln!("missing interpreter refused in {took:?}");

    // A real interpreter that has no acr_actor: the tests' one, without python/acr_actor on
    // PYTHONPATH.
    let Some(python) = python() else { return };
    let name = unique_name("pynomod");
    let cfg = dir.write("nomodule.toml", &config(&name, &python, 2, 3000, 30));
    let run_dir = dir.path().join("run-nomodule");
    let mut command = learner(&dir, &cfg, &run_dir);
    command.env_remove("PYTHONPATH");
    let (status, err, took) = run_limited(command, &dir, Duration::from_secs(30));
    assert_eq!(status.code(), Some(2), "bad input: {err}");
    let line = error_of(&err);
    assert!(
        line.contains(&format!("gym.python = \"{}\" cannot import acr_actor (ModuleNotFoundError: No module named 'acr_actor')", python.display())),
        "{err}"
    );
    assert!(line.contains("pip install -e 'python/acr_actor[mujoco]'") && line.contains("python/README.md"), "{err}");
    assert!(line.contains(r#"--set gym.python='".venv-gym/bin/python"'"#), "{err}");
    assert_eq!(line.trim_end().lines().count(), 1, "one line: {line}");
    assert!(!err.contains("actor started") && !err.contains("restarting"), "no actor was started: {err}");
    assert!(!run_dir.exists(), "the refused run made its folder");
    assert!(took < Duration::from_secs(30), "{took:?}");
    eprintln!("interpreter without acr_actor refused in {took:?}");
}

/// The Python actor's exit statuses (issue 35): 2 for bad input, in one line without a
/// traceback; 1 for a failed run (here: no learner of the run to join).
#[test]
fn the_python_actor_exits_2_on_bad_input_in_one_line_and_1_without_a_learner() {
    let Some(python) = python() else { return };
    let one_line_bad_input = |args: &[&str], says: &str| {
        let out = py(&python).args(["-m", "acr_actor"]).args(args).output().unwrap();
        let err = stderr(&out);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(!err.contains("Traceback"), "{args:?}: {err}");
        assert!(err.contains(says), "{args:?} does not say {says:?}: {err}");
        err
    };
    let err = one_line_bad_input(&["spec", "NoSuchEnv-v0"], "cannot make the gymnasium env `NoSuchEnv-v0`: Environment `NoSuchEnv` doesn't exist");
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    let err = one_line_bad_input(&["spec", "gym:Pusher-v99"], "cannot make the gymnasium env `Pusher-v99`");
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    one_line_bad_input(&["--run-id", "x", "-n", "0"], "-n: expected 1..=1024 environments, found 0");
    one_line_bad_input(&["--run-id", "x", "--bogus"], "unrecognized arguments: --bogus");
    one_line_bad_input(&["eval", "--env", "gym:NoSuchEnv-v0", "--policy", "/nonexistent/policy.safetensors"], "acr_actor: ");

    let run = unique_name("pynolearner");
    let out = py(&python).args(["-m", "acr_actor", "--run-id", &run, "--connect-timeout-s", "0.5"]).output().unwrap();
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(1), "no learner to join is a failed run: {err}");
    assert!(err.contains("answered within 0.5 s") && !err.contains("Traceback"), "{err}");
    // Its waiting node is gone with it (it left `…_node…global_mgmt` in /dev/shm before).
    assert!(shm_files_of(&run).is_empty(), "left behind: {:?}", shm_files_of(&run));
}

/// A config of a built-in task whose one actor is `binary` (a fake one), restarted after 0.1 s
/// up to `max_restarts` times.
fn fake_actor_config(name: &str, binary: &Path, max_restarts: u32) -> String {
    format!(
        r#"
[run]
name = "{name}"
env = "reacher-vertical"
seed = 3
total_env_steps = 100000

[actors]
processes = 1
envs_per_actor = 1
binary = "{binary}"
max_restarts = {max_restarts}
restart_backoff_s = 0.1
connect_timeout_s = 2
{training}"#,
        binary = binary.display(),
        training = acr_tests::TINY_TRAINING
    )
}

fn executable(dir: &Scratch, name: &str, text: &str) -> std::path::PathBuf {
    use std::os::unix::fs::PermissionsExt;
    let path = dir.write(name, text);
    std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o755)).unwrap();
    path
}

/// Issue 35: the same crash on every start stops the run at its third failed start, quoting
/// the child's stderr, instead of after every restart `actors.max_restarts` allows; the child's
/// lines still reach the learner's stderr as they were written. A fake actor binary that says
/// something before it fails (its pid in the line: digits do not make two crashes different).
#[test]
fn an_actor_that_crashes_the_same_way_on_every_start_stops_the_run_early_quoting_it() {
    let dir = Scratch::new("same-crash");
    let fake = executable(
        &dir,
        "fake-actor",
        "#!/bin/sh\necho \"fake-actor: starting\" >&2\necho \"fake-actor: cannot open the frobnicator (pid $$)\" >&2\nexit 3\n",
    );
    let name = unique_name("samecrash");
    let cfg = dir.write("run.toml", &fake_actor_config(&name, &fake, 10));
    let run_dir = dir.path().join("run");
    let (status, err, took) = run_limited(learner(&dir, &cfg, &run_dir), &dir, Duration::from_secs(60));
    assert_eq!(status.code(), Some(1), "a failed run: {err}");
    assert!(shm_files_of(&name).is_empty(), "left behind: {:?}", shm_files_of(&name));
    let error = error_of(&err);
    assert!(
        error.contains("actor 0 failed the same way on its last 3 starts, each ending (exit status 3) before it delivered a chunk"),
        "{err}"
    );
    assert!(error.contains("actors.max_restarts = 10"), "{err}");
    assert!(error.contains("its last stderr lines:\n    | fake-actor: starting\n    | fake-actor: cannot open the frobnicator (pid "), "{err}");
    assert!(err.contains("restart 2 of at most 10") && !err.contains("restart 3 of at most 10"), "three starts, no more: {err}");
    assert!(err.contains("the same crash 2 starts in a row, 3 stop the run"), "{err}");
    // Passed through as they were written, once per start.
    assert_eq!(err.lines().filter(|l| l.starts_with("fake-actor: cannot open the frobnicator (pid ")).count(), 3, "{err}");
    assert!(took < Duration::from_secs(30), "{took:?}");
    eprintln!("the same crash stopped the run in {took:?}");
}

/// An actor that crashes differently each time is restarted as before, up to
/// `actors.max_restarts`, and the error that gives up on it quotes its last stderr lines.
#[test]
fn an_actor_that_dies_past_its_restarts_is_quoted_in_the_error() {
    let dir = Scratch::new("past-restarts");
    let count = dir.path().join("starts");
    let fake = executable(
        &dir,
        "fake-actor",
        &format!(
            "#!/bin/sh\nn=$(cat '{count}' 2>/dev/null || echo 0)\necho $((n + 1)) > '{count}'\ncase $n in 0) w=alpha;; 1) w=beta;; *) w=gamma;; esac\necho \"\\033[31mfake-actor: the $w part broke\\033[0m\" >&2\nexit 1\n",
            count = count.display()
        ),
    );
    let cfg = dir.write("run.toml", &fake_actor_config(&unique_name("pastrestarts"), &fake, 2));
    let run_dir = dir.path().join("run");
    let (status, err, took) = run_limited(learner(&dir, &cfg, &run_dir), &dir, Duration::from_secs(60));
    assert_eq!(status.code(), Some(1), "a failed run: {err}");
    let error = error_of(&err);
    assert!(error.contains("actor 0 died and had been restarted 2 times already (actors.max_restarts = 2)"), "{err}");
    assert!(error.contains("the last death: exit status 1"), "{err}");
    // The quote is plain text (no colour codes), oldest line first.
    assert!(error.contains("its last stderr lines:\n    | fake-actor: the gamma part broke"), "{err}");
    assert!(!error.contains("failed the same way"), "{err}");
    assert!(err.contains("its last stderr line: fake-actor: the beta part broke"), "the restart warning says it: {err}");
    assert_eq!(std::fs::read_to_string(&count).unwrap().trim(), "3");
    eprintln!("gave up after the restarts in {took:?}");
}

/// The same for a Python actor: a `gym.python` whose `acr_actor` imports (so the check passes)
/// but whose actor fails with a traceback on every start; the error quotes the traceback's
/// last lines, the exception's own line last.
#[test]
fn a_python_actor_that_crashes_the_same_way_stops_the_run_early_quoting_its_traceback() {
    let Some(python) = python() else { return };
    let dir = Scratch::new("py-same-crash");
    let package = dir.path().join("fake/acr_actor");
    std::fs::create_dir_all(&package).unwrap();
    std::fs::write(package.join("__init__.py"), "").unwrap();
    std::fs::write(package.join("actor.py"), "").unwrap();
    std::fs::write(
        package.join("__main__.py"),
        "import os\n\ndef start():\n    raise RuntimeError(f'the frobnicator of pid {os.getpid()} is gone')\n\nstart()\n",
    )
    .unwrap();
    let name = unique_name("pysame");
    let text = config(&name, &python, 1, 3000, 30).replace("max_restarts = 0", "max_restarts = 10\nrestart_backoff_s = 0.1");
    let cfg = dir.write("run.toml", &text);
    let run_dir = dir.path().join("run");
    let mut command = learner(&dir, &cfg, &run_dir);
    command.env("PYTHONPATH", dir.path().join("fake"));
    let (status, err, took) = run_limited(command, &dir, Duration::from_secs(60));
    assert_eq!(status.code(), Some(1), "a failed run: {err}");
    let error = error_of(&err);
    assert!(error.contains("actor 0 failed the same way on its last 3 starts, each ending (exit status 1)"), "{err}");
    let quoted: Vec<&str> = error.lines().filter_map(|l| l.strip_prefix("    | ")).collect();
    assert!(quoted.len() >= 2, "{error}");
    assert!(quoted.last().unwrap().starts_with("RuntimeError: the frobnicator of pid "), "{error}");
    assert!(quoted.iter().any(|l| l.contains("in start")), "the traceback's frames are quoted: {error}");
    assert!(err.matches("Traceback (most recent call last)").count() == 3, "each start's traceback passed through: {err}");
    assert!(took < Duration::from_secs(45), "{took:?}");
    eprintln!("the same Python crash stopped the run in {took:?}");
}
