//! `cargo bench -p acr-tests --bench python_actor`: what being an actor costs a Python process
//! on gymnasium's Pusher-v5 (issue 20: at most 15 %), for `n` = 1, 2 and 4 environments.
//!
//! This process plays the learner: it creates the run's services with a run description
//! (`gym:Pusher-v5`, the contract's default networks: policy 256,256, decoder 256,256, k 4,
//! latent 7), publishes one snapshot of fixed pseudo-random values and the policy phase, and
//! drains the chunks.
//! - First it records the actions a real `python -m acr_actor -n 1`'s env 0 executes (received
//!   over the chunk channel).
//! - Then, per `n`, `python -m acr_actor.bench` (python/acr_actor/acr_actor/bench.py) takes turns
//!   in one process between **actor slices** (the actor's own loop, `Session.tick`: control and
//!   weights reads, batched numpy forward, noise, decoding, stepping, each chunk written into
//!   shared memory) and **bare slices** (one more `gymnasium.make("Pusher-v5")`, reset with the
//!   seed the actor's env 0 got, replaying the recorded actions cyclically, resetting at each
//!   truncation: the same physics and nothing else). Taking turns in one process (ABBA, slices
//!   of `PY_ACTOR_BENCH_SLICE_S`) gives both the same machine at the same moment: this host's
//!   speed drifts by up to 2x over seconds, which separate processes minutes apart did not cancel.
//!
//! A row's "vs bare" is the median over slice pairs of actor steps per second over bare steps
//! per second, by wall time and by the process's CPU time (`process_time`). Prints a table, then
//! one JSON line: `{"bench":"python_actor","bare_steps_per_s":…,"n1_steps_per_s":…,"n1_vs_bare":…,
//! "n1_cpu_vs_bare":…,…}`. Environment: `PY_ACTOR_BENCH_ROUNDS` (processes per `n`, default 2),
//! `PY_ACTOR_BENCH_PAIRS` (slice pairs per process, default 16), `PY_ACTOR_BENCH_SLICE_S`
//! (default 0.25), `PY_ACTOR_BENCH_NS` (the env counts, default `1,2,4`), `ACR_PY_VENV` (the
//! Python environment, default `deploy/python-env.sh`'s), `PY_ACTOR_BENCH_PROFILE=1` (each
//! process also prints where its actor's time went per round, `bench.py --profile`; the timers
//! slow the actor, so such a run's ratios are not the benchmark's figures).

use std::path::{Path, PathBuf};

use acr_tests::repo_root;
use std::io::BufRead;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use protocol::describe::RunDescription;
use protocol::snapshot::{Activation, DecoderLayout, PolicyLayout, SnapshotLayout};
use protocol::*;

fn python() -> PathBuf {
    acr_tests::python().expect("the benchmark needs the Python environment of deploy/python-env.sh")
}

fn env_f64(name: &str, default: f64) -> f64 {
    std::env::var(name).ok().and_then(|v| v.parse().ok()).unwrap_or(default)
}

fn profile() -> bool {
    std::env::var("PY_ACTOR_BENCH_PROFILE").is_ok_and(|v| v == "1")
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    let n = v.len();
    if n % 2 == 1 { v[n / 2] } else { 0.5 * (v[n / 2 - 1] + v[n / 2]) }
}

fn layout() -> SnapshotLayout {
    SnapshotLayout {
        obs_dim: 23,
        act_dim: 7,
        k: 4,
        latent_dim: 7,
        policy: PolicyLayout::deterministic(&[256, 256]),
        decoder: DecoderLayout::mlp(&[256, 256], Activation::Relu),
    }
}

/// Fixed pseudo-random weights of the right scale (so that actions vary and stay inside the box).
fn snapshot_values(layout: &SnapshotLayout) -> Vec<f32> {
    let s = layout.sections();
    let mut v: Vec<f32> = (0..s.len).map(|i| 0.08 * ((i as f32 * 0.754_877_7).fract() * 2.0 - 1.0)).collect();
    v[s.mu].fill(0.0);
    v[s.sigma].fill(1.0);
    v[s.b] = 1.0;
    v[s.act_low].fill(-2.0);
    v[s.act_high].fill(2.0);
    v
}

/// The run's learner side: services, one snapshot, the policy phase.
fn learner() -> (RunId, LearnerEndpoint) {
    let run = RunId::unique("pybench");
    let layout = layout();
    let dims = Dims::new(23, 7, 7, 4).unwrap();
    let mut config = LearnerConfig::new(run.clone(), dims);
    config.max_weights_len = layout.len();
    let description = RunDescription { max_episode_steps: 100, ..RunDescription::new("gym:Pusher-v5", &layout) };
    config.description = Some(description.to_bytes());
    let mut learner = LearnerEndpoint::create(config).unwrap();
    let meta = WeightsMeta {
        weights_version: WeightsVersion(1),
        representation_version: RepresentationVersion(0),
        layout_id: LayoutId(layout.layout_id()),
        latent_dim: 7,
        b: 1.0,
    };
    learner.publish_weights(&meta, &snapshot_values(&layout)).unwrap();
    learner.publish_control(Phase::Policy, false, false).unwrap();
    (run, learner)
}

/// Drains chunks and reports until `child` exits or `done` says so (given env 0's executed
/// actions as they arrive); then asks for shutdown and reaps the child.
fn drain(learner: &mut LearnerEndpoint, child: &mut Child, mut on_actions: impl FnMut(&[f32]) -> bool) {
    let mut stop = false;
    while !stop {
        learner.wait(Duration::from_millis(20)).unwrap();
        learner.check_liveness().unwrap();
        while let Some(chunk) = learner.try_recv_chunk().unwrap() {
            let view = chunk.view();
            let h = view.header();
            if h.env_idx == 0 && on_actions(&view.actions()[..h.k_executed as usize * 7]) {
                stop = true;
            }
        }
        while learner.try_recv_report().unwrap().is_some() {}
        if child.try_wait().unwrap().is_some() {
            break;
        }
    }
    learner.publish_control(Phase::Policy, false, true).unwrap();
    let deadline = Instant::now() + Duration::from_secs(10);
    while child.try_wait().unwrap().is_none() && Instant::now() < deadline {
        learner.wait(Duration::from_millis(20)).unwrap();
        learner.check_liveness().unwrap();
        while learner.try_recv_chunk().unwrap().is_some() {}
        while learner.try_recv_report().unwrap().is_some() {}
    }
    let _ = child.kill();
    let _ = child.wait();
}

fn python_command(python: &Path) -> Command {
    let mut c = Command::new(python);
    c.env("PYTHONPATH", repo_root().join("python/acr_actor"));
    c
}

/// The first `steps` actions a real `python -m acr_actor -n 1`'s env 0 executes.
fn record_actions(python: &Path, steps: usize) -> Vec<f32> {
    let (run, mut learner) = learner();
    let mut child = python_command(python)
        .args(["-m", "acr_actor", "--run-id", run.as_str(), "-n", "1", "--actor-id", "0", "--log", "warning", "--reconnect-timeout-s", "0"])
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    let mut actions = Vec::new();
    drain(&mut learner, &mut child, |a| {
        actions.extend_from_slice(a);
        actions.len() >= steps * 7
    });
    assert!(actions.len() >= steps * 7, "the actor ended after {} actions", actions.len() / 7);
    actions
}

/// One slice: env steps, wall seconds, CPU seconds.
type Slice = [f64; 3];

/// One `python -m acr_actor.bench` process with `n` envs: its actor and bare slices.
fn measure(python: &Path, n: usize, actions_file: &Path, pairs: usize, slice_s: f64) -> (Vec<Slice>, Vec<Slice>) {
    let (run, mut learner) = learner();
    let mut child = python_command(python)
        .args(["-m", "acr_actor.bench", "--run-id", run.as_str(), "-n", &n.to_string()])
        .arg("--actions")
        .arg(actions_file)
        .args(["--pairs", &pairs.to_string(), "--slice-s", &slice_s.to_string()])
        .args(profile().then_some("--profile"))
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    // The result line comes while the child still acts (it waits for the shutdown).
    let stdout = child.stdout.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let mut line = String::new();
        let _ = std::io::BufReader::new(stdout).read_line(&mut line);
        let _ = tx.send(line);
    });
    let mut line = None;
    drain(&mut learner, &mut child, |_| {
        if let Ok(l) = rx.try_recv() {
            line = Some(l);
        }
        line.is_some()
    });
    let line = line.or_else(|| rx.recv_timeout(Duration::from_secs(1)).ok()).expect("no result from acr_actor.bench");
    let v: serde_json::Value = serde_json::from_str(line.trim()).unwrap_or_else(|e| panic!("acr_actor.bench printed {line:?}: {e}"));
    let slices = |key: &str| -> Vec<Slice> {
        v[key]
            .as_array()
            .unwrap()
            .iter()
            .map(|s| {
                let s = s.as_array().unwrap();
                [s[0].as_f64().unwrap(), s[1].as_f64().unwrap(), s[2].as_f64().unwrap()]
            })
            .collect()
    };
    (slices("actor"), slices("bare"))
}

fn main() {
    let rounds = env_f64("PY_ACTOR_BENCH_ROUNDS", 2.0) as usize;
    let pairs = env_f64("PY_ACTOR_BENCH_PAIRS", 16.0) as usize;
    let slice_s = env_f64("PY_ACTOR_BENCH_SLICE_S", 0.25);
    let python = python();
    // The seed and the snapshot are fixed, so every n = 1 actor executes the same actions.
    let actions = record_actions(&python, 20_000);
    let dir = std::env::temp_dir().join(format!("py-actor-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let actions_file = dir.join("actions.f32");
    std::fs::write(&actions_file, actions.iter().flat_map(|v| v.to_le_bytes()).collect::<Vec<u8>>()).unwrap();
    let ns: Vec<usize> = std::env::var("PY_ACTOR_BENCH_NS")
        .map(|v| v.split(',').map(|x| x.trim().parse().expect("PY_ACTOR_BENCH_NS: comma-separated env counts")).collect())
        .unwrap_or_else(|_| vec![1, 2, 4]);
    let mut bare_rates = Vec::new();
    let mut rows = Vec::new();
    for &n in &ns {
        let (mut rates, mut wall, mut cpu) = (Vec::new(), Vec::new(), Vec::new());
        for round in 0..rounds {
            let (actor, bare) = measure(&python, n, &actions_file, pairs, slice_s);
            let (mut rw, mut rc) = (Vec::new(), Vec::new());
            for (a, b) in actor.iter().zip(&bare) {
                let (aw, bw) = (a[0] / a[1], b[0] / b[1]);
                let (ac, bc) = (a[0] / a[2].max(1e-6), b[0] / b[2].max(1e-6));
                rates.push(aw);
                bare_rates.push(bw);
                rw.push(aw / bw);
                rc.push(ac / bc);
            }
            eprintln!(
                "n={n} round {round}: {} pairs, vs bare median {:.3} (wall) {:.3} (cpu), pair range {:.2}-{:.2}",
                rw.len(),
                median(&mut rw.clone()),
                median(&mut rc.clone()),
                rw.iter().cloned().fold(f64::INFINITY, f64::min),
                rw.iter().cloned().fold(0.0, f64::max)
            );
            wall.extend(rw);
            cpu.extend(rc);
        }
        rows.push((n, median(&mut rates), median(&mut wall), median(&mut cpu)));
    }
    let _ = std::fs::remove_dir_all(&dir);
    let bare_m = median(&mut bare_rates);
    if profile() {
        println!("PROFILED RUN (PY_ACTOR_BENCH_PROFILE=1): the timers slow the actor; these ratios are not the benchmark's");
    }
    println!(
        "Python actor on gymnasium Pusher-v5 ({rounds} processes per n, {pairs} pairs of {slice_s} s slices each, {} recorded actions)",
        actions.len() / 7
    );
    println!("| what | env steps/s | vs bare (wall) | vs bare (per CPU second) |");
    println!("|---|---|---|---|");
    println!("| bare gymnasium env, same actions, same process | {bare_m:.0} | 1 | 1 |");
    let mut json = format!("{{\"bench\":\"python_actor\",\"bare_steps_per_s\":{bare_m:.1}");
    for (n, rate, ratio, cpu_ratio) in rows {
        println!("| Python actor, n = {n} | {rate:.0} | {ratio:.3} | {cpu_ratio:.3} |");
        json.push_str(&format!(",\"n{n}_steps_per_s\":{rate:.1},\"n{n}_vs_bare\":{ratio:.4},\"n{n}_cpu_vs_bare\":{cpu_ratio:.4}"));
    }
    println!("{json}}}");
}
