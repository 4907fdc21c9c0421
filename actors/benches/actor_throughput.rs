//! `cargo bench -p actors --bench actor_throughput`: env steps per second of one `actor`
//! process on Pusher with `n` = 1, 2, 4 environments, inference and publishing included, against
//! the bare environment on the same task with the same actions.
//!
//! - **bare** (the baseline): this process steps one `Box<dyn Env>` (what an actor steps) on one
//!   thread, resetting at each truncation, executing the actions the measured actor's policy
//!   makes: before the rounds, an in-process core with one env, seeded as the actor's env 0 and
//!   on the very snapshot the actor gets, records 20 000 executed actions (200 episodes); the
//!   bare env replays them in order, cyclically, from the same first reset. So bare and actor
//!   run the same physics (MuJoCo's cost per step depends on the states the actions lead to:
//!   the policy's states cost more than uniform random actions', about 8 % more instructions),
//!   and the difference is what being an actor costs. The most an actor could reach on one core.
//! - **bare, uniform random actions**: the same with pre-drawn uniform random actions, for
//!   reference (and the baseline of the core's random-phase rows).
//! - **n = 1, 2, 4**: the real `actor` binary (this build's `CARGO_BIN_EXE_actor`, one thread: the
//!   actor runs MuJoCo and its plain-Rust forward on its main thread and starts no pool) in the
//!   policy phase with the contract's default networks (policy 256,256, decoder 256,256, k 4,
//!   latent 7) on a snapshot of random values, so every chunk runs the real batched inference
//!   and noise. This process plays the learner: it creates the services, publishes the snapshot
//!   and the control, and drains the chunks on its own thread, counting the executed env steps
//!   that arrive in a timed window after a warm-up.
//!
//! A round measures bare, 1, bare, 2, bare, 4, bare (uniform); the steps/s columns are medians
//! over the rounds, and an actor row's "vs bare" is the median of its ratios to the bare
//! measurement just before it, so that the shared machine's changing load cancels out pair by
//! pair. Prints a table, then one JSON line (`bare_steps_per_s` is the baseline):
//! `{"bench":"actor_throughput","bare_steps_per_s":…,"n1_steps_per_s":…,"n2_steps_per_s":…,"n4_steps_per_s":…}`.
//! Environment: `ACTOR_BENCH_ROUNDS` (default 5), `ACTOR_BENCH_SECONDS` (window per
//! measurement, default 2.0), `ACTOR_BENCH_BIN` (the `actor` binary to measure, default this
//! build's; for comparing two builds under the same load: only the actor rows measure it, the
//! inference column and the core rows are always this build's).

use std::hint::black_box;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use actors::actor::inference::{BatchedPolicy, explore};
use actors::actor::seeds::{Stream, derive};
use actors::actor::{ActorCore, ActorOptions, ActorPlan, ChunkSink, TrainMode};
use actors::envs::{self, EnvSpec};
use protocol::snapshot::{Activation, DecoderLayout, PolicyLayout, SnapshotLayout};
use protocol::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const ENV: &str = "pusher";
const WARM_UP: Duration = Duration::from_millis(500);

/// CPU seconds of the calling thread.
fn thread_cpu_s() -> f64 {
    let mut t = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: a valid timespec out-pointer.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut t) };
    t.tv_sec as f64 + t.tv_nsec as f64 * 1e-9
}

/// CPU seconds (user + system) of process `pid` so far, from /proc (clock ticks of 10 ms).
fn process_cpu_s(pid: u32) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).expect("read /proc/PID/stat");
    // Fields after the parenthesised command name; utime and stime are fields 14 and 15.
    let rest = &stat[stat.rfind(')').expect("stat has a command name") + 2..];
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = fields[11].parse::<f64>().unwrap() + fields[12].parse::<f64>().unwrap();
    // SAFETY: sysconf has no preconditions.
    ticks / unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64
}

/// A measurement: env steps per wall-clock second and per CPU second of the stepping process.
#[derive(Debug, Clone, Copy)]
struct Rate {
    wall: f64,
    cpu: f64,
}

fn median(values: &mut [f64]) -> f64 {
    values.sort_by(f64::total_cmp);
    values[values.len() / 2]
}

/// The actions of one env as the actor's policy phase makes them: a core with one env, seeded
/// as the measured actor's env 0 (run seed 1, actor 0), on the snapshot the bench publishes,
/// records `steps` executed actions, `[steps, act_dim]`.
fn policy_actions(spec: &EnvSpec, steps: usize) -> Vec<f32> {
    let plan = ActorPlan::new(ActorOptions::new(
        ENV,
        1,
        RunId::new("bench-record").unwrap(),
        ActorId(0),
        1,
    ))
    .unwrap();
    let values = snapshot_values(&plan.layout, spec);
    let mut core = ActorCore::new(&plan).unwrap();
    let mut sink = RecordingSink {
        dims: plan.dims,
        actions: Vec::with_capacity(steps * spec.act_dim),
    };
    let mode = TrainMode::Policy {
        snapshot: &values,
        version: PolicyVersion(1),
    };
    while sink.actions.len() < steps * spec.act_dim {
        core.train_round(mode, &mut sink).unwrap();
    }
    sink.actions.truncate(steps * spec.act_dim);
    sink.actions
}

/// Keeps the executed actions of the chunks it is given.
struct RecordingSink {
    dims: Dims,
    actions: Vec<f32>,
}

impl ChunkSink for RecordingSink {
    fn send_chunk(&mut self, meta: &ChunkMeta, payload: &[f32]) -> Result<(), ProtocolError> {
        let executed = meta.k_executed as usize * self.dims.act_dim as usize;
        self.actions
            .extend_from_slice(&payload[self.dims.actions_range()][..executed]);
        Ok(())
    }
    fn send_report(&mut self, _report: &EpisodeReport) -> Result<(), ProtocolError> {
        Ok(())
    }
}

/// `[4096, act_dim]` uniform random actions in the env's bounds.
fn random_actions(spec: &EnvSpec) -> Vec<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    (0..4096 * spec.act_dim)
        .map(|i| {
            let j = i % spec.act_dim;
            rng.random_range(spec.act_low[j]..=spec.act_high[j])
        })
        .collect()
}

/// Steps per second of the bare env over `seconds`, executing `actions` (`[m, act_dim]`) in
/// order, cyclically, from the first reset of the measured actor's env 0.
fn bare(spec: &EnvSpec, actions: &[f32], seconds: f64) -> Rate {
    let mut env = envs::make(ENV).expect("env builds");
    let m = actions.len() / spec.act_dim;
    env.reset(Some(derive(1, 0, 0, Stream::TrainEnv)));
    // Warm-up, then whole blocks of 1000 steps until the window is over.
    let mut run = |steps: usize, offset: &mut usize| {
        for _ in 0..steps {
            let a = &actions[(*offset % m) * spec.act_dim..(*offset % m + 1) * spec.act_dim];
            *offset += 1;
            let step = env.step(a).expect("step");
            if step.truncated || step.terminated {
                env.reset(None);
            }
        }
    };
    let mut offset = 0;
    run(2000, &mut offset);
    let (start, cpu0) = (Instant::now(), thread_cpu_s());
    let mut steps = 0usize;
    while start.elapsed().as_secs_f64() < seconds {
        run(1000, &mut offset);
        steps += 1000;
    }
    let (wall, cpu) = (start.elapsed().as_secs_f64(), thread_cpu_s() - cpu0);
    black_box(env.obs()[0]);
    Rate {
        wall: steps as f64 / wall,
        cpu: steps as f64 / cpu,
    }
}

/// Microseconds per chunk boundary of the actor's batched inference for `n` envs (policy,
/// noise, range, decoder; default networks), median of many repetitions, in this process.
fn inference_us(spec: &EnvSpec, n: usize) -> f64 {
    let layout = default_layout(spec);
    let values = snapshot_values(&layout, spec);
    let mut policy = BatchedPolicy::new(&layout, n).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for r in 0..n {
        for (i, v) in policy.obs_row_mut(r).iter_mut().enumerate() {
            *v = ((i + r) as f32 * 0.3).sin();
        }
    }
    let mut times = Vec::new();
    for _ in 0..200 {
        let start = Instant::now();
        for _ in 0..10 {
            policy.policy(&values, 1, n).unwrap();
            for r in 0..n {
                explore(policy.z_row_mut(r), 1.5, 0.1 * 1.5, &mut rng);
            }
            policy.decode(&values, 1, n).unwrap();
        }
        times.push(start.elapsed().as_secs_f64() * 1e6 / 10.0);
        black_box(policy.chunk_row(0)[0]);
    }
    median(&mut times)
}

/// A sink that drops what it is given (the core without IPC).
struct NullSink(u64);

impl ChunkSink for NullSink {
    fn send_chunk(&mut self, meta: &ChunkMeta, payload: &[f32]) -> Result<(), ProtocolError> {
        self.0 += meta.k_executed as u64;
        black_box(payload[0]);
        Ok(())
    }
    fn send_report(&mut self, report: &EpisodeReport) -> Result<(), ProtocolError> {
        black_box(report);
        Ok(())
    }
}

/// Steps per CPU second of the actor's core in this process, without IPC: `n` envs in the
/// random phase (`policy` false) or the policy phase (default networks), to split the actor's
/// cost into "n envs and chunk assembly", "inference" and "IPC".
fn core_rate(spec: &EnvSpec, n: usize, policy: bool, seconds: f64) -> f64 {
    let plan = ActorPlan::new(ActorOptions::new(
        ENV,
        n,
        RunId::new("bench-core").unwrap(),
        ActorId(0),
        1,
    ))
    .unwrap();
    let values = snapshot_values(&plan.layout, spec);
    let mut core = ActorCore::new(&plan).unwrap();
    let mut sink = NullSink(0);
    let mode = if policy {
        TrainMode::Policy {
            snapshot: &values,
            version: PolicyVersion(1),
        }
    } else {
        TrainMode::Random
    };
    for _ in 0..50 {
        core.train_round(mode, &mut sink).unwrap();
    }
    let (start, cpu0, steps0) = (Instant::now(), thread_cpu_s(), sink.0);
    while start.elapsed().as_secs_f64() < seconds {
        for _ in 0..50 {
            core.train_round(mode, &mut sink).unwrap();
        }
    }
    (sink.0 - steps0) as f64 / (thread_cpu_s() - cpu0)
}

/// A snapshot of `layout` with random weights and the env's bounds.
fn snapshot_values(layout: &SnapshotLayout, spec: &EnvSpec) -> Vec<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut values: Vec<f32> = (0..layout.len())
        .map(|_| rng.random_range(-0.1..0.1))
        .collect();
    let s = layout.sections();
    values[s.sigma.clone()]
        .iter_mut()
        .for_each(|v| *v = 1.0 + v.abs());
    values[s.b] = 1.5;
    values[s.act_low.clone()].copy_from_slice(&spec.act_low);
    values[s.act_high.clone()].copy_from_slice(&spec.act_high);
    values
}

/// The default snapshot layout of an actor on `spec` (the contract's defaults).
fn default_layout(spec: &EnvSpec) -> SnapshotLayout {
    SnapshotLayout {
        obs_dim: spec.obs_dim,
        act_dim: spec.act_dim,
        k: 4,
        latent_dim: spec.act_dim,
        policy: PolicyLayout::deterministic(&[256, 256]),
        decoder: DecoderLayout::mlp(&[256, 256], Activation::Relu),
    }
}

/// Steps per second of one actor process with `n` envs, counted at the learner.
fn actor(spec: &EnvSpec, n: usize, seconds: f64) -> Rate {
    let layout = default_layout(spec);
    let dims = Dims::new(
        spec.obs_dim as u32,
        spec.act_dim as u32,
        layout.latent_dim as u32,
        layout.k as u32,
    )
    .unwrap();
    let run = RunId::unique("bench-actor");
    let mut learner =
        LearnerEndpoint::create(LearnerConfig::new(run.clone(), dims)).expect("learner endpoint");

    let values = snapshot_values(&layout, spec);
    let meta = WeightsMeta {
        weights_version: WeightsVersion(1),
        representation_version: RepresentationVersion(1),
        layout_id: LayoutId(layout.layout_id()),
        latent_dim: layout.latent_dim as u32,
        b: 1.5,
    };
    learner
        .publish_weights(&meta, &values)
        .expect("publish weights");
    learner
        .publish_control(Phase::Policy, false, false)
        .expect("publish control");

    let bin = std::env::var("ACTOR_BENCH_BIN")
        .unwrap_or_else(|_| env!("CARGO_BIN_EXE_actor").to_string());
    let mut child = Command::new(bin)
        .args([
            "--env",
            ENV,
            "-n",
            &n.to_string(),
            "--run-id",
            run.as_str(),
            "--seed",
            "1",
        ])
        .env("RUST_LOG", "warn")
        .stdout(Stdio::null())
        .spawn()
        .expect("spawn actor");

    // Drain; the window opens WARM_UP after the first chunk.
    let mut first_chunk: Option<Instant> = None;
    let mut window: Option<(Instant, u64, f64)> = None;
    let mut steps: u64 = 0;
    let deadline = Instant::now() + Duration::from_secs(60);
    let rate = loop {
        learner
            .wait(Duration::from_millis(5))
            .expect("learner wait");
        while let Some(chunk) = learner.try_recv_chunk().expect("receive") {
            steps += chunk.view().k_executed() as u64;
        }
        while learner.try_recv_report().expect("receive report").is_some() {}
        let now = Instant::now();
        if first_chunk.is_none() && steps > 0 {
            first_chunk = Some(now);
        }
        match (first_chunk, window) {
            (Some(t), None) if now.duration_since(t) >= WARM_UP => {
                window = Some((now, steps, process_cpu_s(child.id())))
            }
            (_, Some((t0, s0, c0))) if now.duration_since(t0).as_secs_f64() >= seconds => {
                let cpu = process_cpu_s(child.id()) - c0;
                let wall = now.duration_since(t0).as_secs_f64();
                break Rate {
                    wall: (steps - s0) as f64 / wall,
                    cpu: (steps - s0) as f64 / cpu,
                };
            }
            _ => {}
        }
        assert!(now < deadline, "the actor sent no chunks for 60 s");
        if let Some(status) = child.try_wait().unwrap() {
            panic!("the actor exited early with {status}");
        }
    };
    learner
        .publish_control(Phase::Policy, false, true)
        .expect("publish shutdown");
    loop {
        learner
            .wait(Duration::from_millis(5))
            .expect("learner wait");
        while learner.try_recv_chunk().expect("receive").is_some() {}
        while learner.try_recv_report().expect("receive report").is_some() {}
        if let Some(status) = child.try_wait().unwrap() {
            assert!(status.success(), "the actor exited with {status}");
            break;
        }
    }
    assert_eq!(
        learner.rejections().total(),
        0,
        "{:?}",
        learner.rejections().nonzero()
    );
    assert_eq!(learner.stats().seq_gaps, 0);
    rate
}

/// Steps of the policy's action stream recorded for the bare env (200 Pusher episodes).
const RECORDED_STEPS: usize = 20_000;

fn main() {
    let rounds: usize = std::env::var("ACTOR_BENCH_ROUNDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(5);
    let seconds: f64 = std::env::var("ACTOR_BENCH_SECONDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(2.0);
    let spec = envs::spec(ENV).unwrap();
    let policy_stream = policy_actions(&spec, RECORDED_STEPS);
    let random_stream = random_actions(&spec);
    let mut bare_rates: Vec<Rate> = Vec::new();
    let mut bare_random_rates: Vec<Rate> = Vec::new();
    let mut actor_rates: [Vec<Rate>; 3] = Default::default();
    // Each actor measurement right after its own bare one: the ratios are taken pair by pair,
    // so that a change of the machine's load between measurements cancels out.
    let mut ratios: [Vec<Rate>; 3] = Default::default();
    for round in 0..rounds {
        let r = |x: &Rate| format!("{:.0} ({:.0}/cpu-s)", x.wall, x.cpu);
        let mut line = format!("round {round}:");
        for (i, n) in [1, 2, 4].into_iter().enumerate() {
            let b = bare(&spec, &policy_stream, seconds);
            let a = actor(&spec, n, seconds);
            line += &format!(" bare {}, n{n} {};", r(&b), r(&a));
            ratios[i].push(Rate {
                wall: a.wall / b.wall,
                cpu: a.cpu / b.cpu,
            });
            bare_rates.push(b);
            actor_rates[i].push(a);
        }
        bare_random_rates.push(bare(&spec, &random_stream, seconds));
        eprintln!(
            "{line} bare (uniform actions) {} env steps/s",
            r(&bare_random_rates[round])
        );
    }
    let med = |rates: &[Rate]| {
        let mut wall: Vec<f64> = rates.iter().map(|r| r.wall).collect();
        let mut cpu: Vec<f64> = rates.iter().map(|r| r.cpu).collect();
        Rate {
            wall: median(&mut wall),
            cpu: median(&mut cpu),
        }
    };
    let bare_m = med(&bare_rates);
    let bare_random_m = med(&bare_random_rates);
    let medians: Vec<Rate> = actor_rates.iter().map(|r| med(r)).collect();
    println!("Pusher, medians of {rounds} alternating rounds, {seconds} s windows");
    println!(
        "{:<34} {:>12} {:>9} {:>16} {:>9} {:>16}",
        "", "steps/s", "vs bare", "steps/cpu-s", "vs bare", "inference µs"
    );
    println!(
        "{:<34} {:>12.0} {:>9} {:>16.0} {:>9} {:>16}",
        "bare env, the policy's actions", bare_m.wall, "1.000", bare_m.cpu, "1.000", "-"
    );
    println!(
        "{:<34} {:>12.0} {:>9.3} {:>16.0} {:>9.3} {:>16}",
        "bare env, uniform random actions",
        bare_random_m.wall,
        bare_random_m.wall / bare_m.wall,
        bare_random_m.cpu,
        bare_random_m.cpu / bare_m.cpu,
        "-"
    );
    for ((n, rate), ratio) in [1usize, 2, 4].iter().zip(&medians).zip(&ratios) {
        let us = inference_us(&spec, *n);
        let ratio = med(ratio);
        println!(
            "{:<34} {:>12.0} {:>9.3} {:>16.0} {:>9.3} {:>16}",
            format!("actor process, n = {n}"),
            rate.wall,
            ratio.wall,
            rate.cpu,
            ratio.cpu,
            format!("{us:.1} per round")
        );
    }
    let mut core_rows = Vec::new();
    for (n, policy) in [(1, false), (4, false), (1, true), (4, true)] {
        let mut rates: Vec<f64> = (0..rounds.max(3))
            .map(|_| core_rate(&spec, n, policy, seconds / 2.0))
            .collect();
        core_rows.push((n, policy, median(&mut rates)));
    }
    for (n, policy, rate) in core_rows {
        // Each phase against the bare env executing that phase's actions.
        let base = if policy {
            bare_m.cpu
        } else {
            bare_random_m.cpu
        };
        println!(
            "{:<34} {:>12} {:>9} {:>16.0} {:>9.3}",
            format!(
                "core, no IPC, n = {n}, {}",
                if policy { "policy" } else { "random" }
            ),
            "-",
            "-",
            rate,
            rate / base
        );
    }
    println!(
        "(steps/s: wall clock at the learner; steps/cpu-s: per CPU second of the stepping process; \
         actor rows' vs bare: median over the rounds of each measurement over the bare one just before it; \
         inference: policy + noise + decoder for the n envs of one chunk boundary, in-process; \
         core rows: per CPU second, against the bare env with the same phase's actions)"
    );
    println!(
        "{{\"bench\":\"actor_throughput\",\"bare_steps_per_s\":{:.1},\"n1_steps_per_s\":{:.1},\"n2_steps_per_s\":{:.1},\"n4_steps_per_s\":{:.1}}}",
        bare_m.wall, medians[0].wall, medians[1].wall, medians[2].wall
    );
}
