//! `cargo bench -p acr-tests --bench python_actor`: env steps per second of one Python actor
//! (`python -m acr_actor`) on gymnasium's Pusher-v5 with `n` = 1, 2 and 4 environments, inference
//! and publishing included, against the bare gymnasium environment stepping the same actions in
//! a Python process of its own (issue 20: being an actor may cost at most 15 %).
//!
//! - **n = 1, 2, 4**: this process plays the learner: it creates the run's services with a run
//!   description (`gym:Pusher-v5`, the contract's default networks: policy 256,256, decoder
//!   256,256, k 4, latent 7), publishes one snapshot of fixed pseudo-random values and the policy
//!   phase, and drains the chunks, counting the executed env steps that arrive in a timed window
//!   after a warm-up. The actor runs its real loop: batched numpy forward, noise, decoding,
//!   stepping, writing each chunk into shared memory.
//! - **bare** (the baseline): `gymnasium.make("Pusher-v5")` in a Python process, reset with the
//!   seed the actor's env 0 gets, replaying (cyclically) the actions the measured n = 1 actor's
//!   env 0 executed, resetting at each truncation: the same physics as the actor's, and nothing
//!   else, so the difference is what being an actor costs.
//!
//! A round measures bare, n = 1, bare, n = 2, bare, n = 4; the columns are medians over the
//! rounds and an actor row's "vs bare" is the median of its ratios to the bare measurement just
//! before it (the shared machine's load cancels pair by pair), by wall time and by the stepping
//! process's CPU time (steps per CPU second, from /proc for the actor and `process_time` for the
//! bare env): the second is what being an actor costs when the core is shared. Prints a table, then one JSON line:
//! `{"bench":"python_actor","bare_steps_per_s":…,"n1_steps_per_s":…,"n1_vs_bare":…,…,"n4_vs_bare":…}`.
//! Environment: `PY_ACTOR_BENCH_ROUNDS` (default 3), `PY_ACTOR_BENCH_SECONDS` (window, default
//! 4), `PY_ACTOR_BENCH_NS` (the env counts, default `1,2,4`), `ACR_PY_VENV` (the Python environment, default `deploy/python-env.sh`'s).

use std::path::{Path, PathBuf};

use acr_tests::repo_root;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use protocol::describe::RunDescription;
use protocol::snapshot::{DecoderLayout, SnapshotLayout};
use protocol::*;

fn python() -> PathBuf {
    acr_tests::python().expect("the benchmark needs the Python environment of deploy/python-env.sh")
}

/// CPU seconds (user + system) of process `pid` so far, from /proc (clock ticks of 10 ms).
fn process_cpu_s(pid: u32) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    // Fields after the command name (which is in parentheses): utime is the 12th, stime the 13th.
    let rest = stat.rsplit_once(')').map_or("", |(_, r)| r);
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    (ticks(11) + ticks(12)) / 100.0
}

/// Env steps per wall second and per CPU second of the stepping process.
#[derive(Clone, Copy)]
struct Rate {
    wall: f64,
    cpu: f64,
}

fn env_f64(name: &str, default: f64) -> f64 {
    std::env::var(name).ok().and_then(|v| v.parse().ok()).unwrap_or(default)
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
        policy_hidden: vec![256, 256],
        decoder: DecoderLayout::Mlp { hidden: vec![256, 256] },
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

/// One Python actor with `n` envs for `seconds` after a warm-up: steps/s, and (when `record`)
/// env 0's executed actions in order.
fn actor(python: &Path, n: usize, seconds: f64, record: bool) -> (Rate, Vec<f32>) {
    let run = RunId::unique("pybench");
    let layout = layout();
    let dims = Dims::new(23, 7, 7, 4).unwrap();
    let mut config = LearnerConfig::new(run.clone(), dims);
    config.max_weights_len = layout.len();
    let description = RunDescription { max_episode_steps: 100, ..RunDescription::new("gym:Pusher-v5", &layout) };
    config.description = Some(description.to_bytes());
    let mut learner = LearnerEndpoint::create(config).unwrap();
    let values = snapshot_values(&layout);
    let meta = WeightsMeta {
        weights_version: WeightsVersion(1),
        representation_version: RepresentationVersion(0),
        layout_id: LayoutId(layout.layout_id()),
        latent_dim: 7,
        b: 1.0,
    };
    learner.publish_weights(&meta, &values).unwrap();
    learner.publish_control(Phase::Policy, false, false).unwrap();
    let mut child = Command::new(python)
        .env("PYTHONPATH", repo_root().join("python/acr_actor"))
        .args(["-m", "acr_actor", "--run-id", run.as_str(), "-n", &n.to_string(), "--actor-id", "0", "--log", "warning"])
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    let mut actions = Vec::new();
    let (mut counting_since, mut steps, mut first) = (None::<Instant>, 0u64, None::<Instant>);
    let mut cpu_start = 0.0;
    let warm_up = Duration::from_millis(1500);
    loop {
        learner.wait(Duration::from_millis(20)).unwrap();
        learner.check_liveness().unwrap();
        while let Some(chunk) = learner.try_recv_chunk().unwrap() {
            let view = chunk.view();
            let h = view.header();
            first.get_or_insert_with(Instant::now);
            if record && h.env_idx == 0 && actions.len() < 40_000 * 7 {
                actions.extend_from_slice(&view.actions()[..h.k_executed as usize * 7]);
            }
            if counting_since.is_some() {
                steps += h.k_executed as u64;
            }
        }
        while learner.try_recv_report().unwrap().is_some() {}
        if counting_since.is_none() && first.is_some_and(|t| t.elapsed() >= warm_up) {
            counting_since = Some(Instant::now());
            cpu_start = process_cpu_s(child.id());
        }
        if counting_since.is_some_and(|t| t.elapsed().as_secs_f64() >= seconds) {
            break;
        }
        assert!(child.try_wait().unwrap().is_none(), "the Python actor ended early");
    }
    let cpu = process_cpu_s(child.id()) - cpu_start;
    let rate = Rate { wall: steps as f64 / counting_since.unwrap().elapsed().as_secs_f64(), cpu: steps as f64 / cpu.max(0.01) };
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
    (rate, actions)
}

const BARE: &str = r#"
import sys, time
import numpy as np
from acr_actor.actor import Core, make_env
actions = np.fromfile(sys.argv[1], dtype="<f4").reshape(-1, 7)
seconds = float(sys.argv[2])
# The seed the actor's env 0 got (actor 0, run seed 0, incarnation 0).
seed = int(np.random.SeedSequence((0, 0, 0, 0, 0)).generate_state(1, np.uint32)[0])
env = make_env("gym:Pusher-v5", 100)
env.reset(seed=seed)
i, steps = 0, 0
end = None
t0 = time.perf_counter()
c0 = time.process_time()
while True:
    _, _, term, trunc, _ = env.step(actions[i])
    i = (i + 1) % len(actions)
    steps += 1
    if term or trunc:
        env.reset()
    if steps % 200 == 0:
        now = time.perf_counter()
        if end is None and now - t0 >= 1.0:
            t0, c0, steps, end = now, time.process_time(), 0, now + seconds
        elif end is not None and now >= end:
            break
print(steps / (time.perf_counter() - t0), steps / (time.process_time() - c0))
"#;

fn bare(python: &Path, actions_file: &Path, seconds: f64) -> Rate {
    let out = Command::new(python)
        .env("PYTHONPATH", repo_root().join("python/acr_actor"))
        .args(["-c", BARE])
        .arg(actions_file)
        .arg(seconds.to_string())
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout);
    let v: Vec<f64> = text.split_whitespace().map(|x| x.parse().unwrap()).collect();
    Rate { wall: v[0], cpu: v[1] }
}

fn main() {
    let rounds = env_f64("PY_ACTOR_BENCH_ROUNDS", 3.0) as usize;
    let seconds = env_f64("PY_ACTOR_BENCH_SECONDS", 4.0);
    let python = python();
    // The actions the n = 1 actor's env 0 executes, recorded once (the seed and the snapshot are
    // fixed, so every n = 1 run executes the same ones).
    let (_, actions) = actor(&python, 1, seconds, true);
    assert!(actions.len() >= 7 * 400, "recorded {} actions", actions.len() / 7);
    let dir = std::env::temp_dir().join(format!("py-actor-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let actions_file = dir.join("actions.f32");
    std::fs::write(&actions_file, actions.iter().flat_map(|v| v.to_le_bytes()).collect::<Vec<u8>>()).unwrap();
    let ns: Vec<usize> = std::env::var("PY_ACTOR_BENCH_NS")
        .map(|v| v.split(',').map(|x| x.trim().parse().expect("PY_ACTOR_BENCH_NS: comma-separated env counts")).collect())
        .unwrap_or_else(|_| vec![1, 2, 4]);
    
    let (mut bares, mut bares_cpu) = (Vec::new(), Vec::new());
    let mut rates: Vec<Vec<f64>> = vec![Vec::new(); ns.len()];
    let mut ratios: Vec<Vec<f64>> = vec![Vec::new(); ns.len()];
    let mut cpu_ratios: Vec<Vec<f64>> = vec![Vec::new(); ns.len()];
    for round in 0..rounds {
        let mut line = format!("round {round}:");
        for (j, &n) in ns.iter().enumerate() {
            let b = bare(&python, &actions_file, seconds);
            let (a, _) = actor(&python, n, seconds, false);
            line.push_str(&format!(" bare {:.0}, n={n} {:.0} (wall {:.3}, cpu {:.3});", b.wall, a.wall, a.wall / b.wall, a.cpu / b.cpu));
            bares.push(b.wall);
            bares_cpu.push(b.cpu);
            rates[j].push(a.wall);
            ratios[j].push(a.wall / b.wall);
            cpu_ratios[j].push(a.cpu / b.cpu);
        }
        eprintln!("{line}");
    }
    let _ = std::fs::remove_dir_all(&dir);
    let (bare_m, bare_cpu_m) = (median(&mut bares), median(&mut bares_cpu));
    println!("Python actor on gymnasium Pusher-v5 ({rounds} rounds of {seconds} s, {} recorded actions)", actions.len() / 7);
    println!("| what | env steps/s | vs bare (wall) | vs bare (per CPU second) |");
    println!("|---|---|---|---|");
    println!("| bare gymnasium env, same actions | {bare_m:.0} ({bare_cpu_m:.0} per CPU s) | 1 | 1 |");
    let mut json = format!("{{\"bench\":\"python_actor\",\"bare_steps_per_s\":{bare_m:.1},\"bare_steps_per_cpu_s\":{bare_cpu_m:.1}");
    for (j, &n) in ns.iter().enumerate() {
        let (rate, ratio, cpu_ratio) = (median(&mut rates[j]), median(&mut ratios[j]), median(&mut cpu_ratios[j]));
        println!("| Python actor, n = {n} | {rate:.0} | {ratio:.3} | {cpu_ratio:.3} |");
        json.push_str(&format!(",\"n{n}_steps_per_s\":{rate:.1},\"n{n}_vs_bare\":{ratio:.4},\"n{n}_cpu_vs_bare\":{cpu_ratio:.4}"));
    }
    println!("{json}}}");
}
