//! `cargo bench -p protocol --bench ipc`: the protocol between two processes, through the real
//! endpoints (validation, wake-ups and all).
//!
//! This process is the learner; it starts itself again as the actor (`ACR_IPC_BENCH_ROLE=actor`).
//! The learner drives the actor with control messages, one phase per measurement:
//! - **throughput** (`Phase::Random`): the actor writes `N` Pusher-sized chunk transitions
//!   (obs 23, act 7, latent 7, k 4: 154 floats) in place and sends them as fast as it can;
//!   the learner receives, validates and copies each into a replay-like ring. Timed from the
//!   control publish to the `N`-th chunk received. Each side also measures the CPU time it
//!   spent (/proc/self/schedstat), per chunk: on a loaded machine the wall-clock rate falls
//!   with the share of the cores the two processes get, the CPU time per chunk much less.
//! - **round trip** (`Phase::Evaluate`): the learner publishes a control message, the actor
//!   answers with one chunk; both sides block in their wait-sets (no spinning). The CPU time
//!   each side spends per round trip is printed too (the `paused` flag of the first measured
//!   control, a bench-only convention, marks where the actor starts counting).
//! - **weights** (`Phase::Policy`): the learner publishes a 300,000-float snapshot; the actor
//!   receives and validates it (every float checked finite, zero-copy) and answers with an
//!   episode report. Timed from the start of the publish to the answer: it includes one small
//!   message back, so it is an upper bound of publish + receive.
//!
//! - **baseline**: a bare iceoryx2 event ping-pong between the same two processes, the floor
//!   the round trip is compared with (not in the JSON line).
//!
//! Prints a table of every repetition and the medians, then one JSON line.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use protocol::*;

const DIMS: Dims = Dims {
    obs_dim: 23,
    act_dim: 7,
    latent_dim: 7,
    k: 4,
};
const WEIGHTS_LEN: usize = 300_000;
const LAYOUT: LayoutId = LayoutId(0xbe7c);
const CHUNKS_PER_REP: u64 = 1_000_000;
const THROUGHPUT_REPS: usize = 5;
const RTT_WARMUP: usize = 2_000;
const RTT_SAMPLES: usize = 20_000;
const WEIGHTS_WARMUP: usize = 10;
const WEIGHTS_SAMPLES: usize = 200;
const ROLE_ENV: &str = "ACR_IPC_BENCH_ROLE";
const RUN_ENV: &str = "ACR_IPC_BENCH_RUN";

type BenchResult<T> = Result<T, Box<dyn std::error::Error>>;

fn main() -> BenchResult<()> {
    match std::env::var(ROLE_ENV).as_deref() {
        Ok("actor") => actor(RunId::new(std::env::var(RUN_ENV)?)?),
        Ok("raw-echo") => raw_echo(RunId::new(std::env::var(RUN_ENV)?)?),
        _ => learner(),
    }
}

/// CPU time this process has run for, from /proc/self/schedstat (ns resolution, Linux).
fn cpu_seconds() -> f64 {
    std::fs::read_to_string("/proc/self/schedstat")
        .ok()
        .and_then(|s| {
            s.split_whitespace()
                .next()
                .and_then(|v| v.parse::<u64>().ok())
        })
        .map_or(f64::NAN, |ns| ns as f64 * 1e-9)
}

fn median(values: &mut [f64]) -> f64 {
    values.sort_by(|a, b| a.partial_cmp(b).unwrap());
    values[values.len() / 2]
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    let idx = ((sorted.len() as f64 - 1.0) * p).round() as usize;
    sorted[idx]
}

fn learner() -> BenchResult<()> {
    let run = RunId::unique("bench-ipc");
    let mut config = LearnerConfig::new(run.clone(), DIMS);
    config.max_weights_len = WEIGHTS_LEN;
    config.max_actors = 2;
    if let Ok(buffer) = std::env::var("ACR_IPC_BENCH_BUFFER") {
        config.chunk_buffer = buffer.parse()?;
    }
    let mut learner = LearnerEndpoint::create(config)?;
    let mut child = Command::new(std::env::current_exe()?)
        .env(ROLE_ENV, "actor")
        .env(RUN_ENV, run.as_str())
        .stdin(Stdio::null())
        .spawn()?;

    let deadline = Instant::now() + Duration::from_secs(30);
    while !learner.alive_actors().contains(&ActorId(0)) {
        if Instant::now() > deadline {
            child.kill().ok();
            return Err("the actor process did not join within 30 s".into());
        }
        learner.wait(Duration::from_millis(100))?;
    }

    let cpus = std::thread::available_parallelism().map_or(0, |n| n.get());
    println!(
        "protocol ipc bench: run {run}, two processes, {cpus} cpus, Pusher dims ({DIMS}), {} floats per chunk",
        DIMS.chunk_payload_len()
    );

    // Throughput.
    let mut ring = vec![0.0f32; 4096 * DIMS.chunk_payload_len()];
    let mut ring_slot = 0usize;
    let mut rates = Vec::new();
    println!(
        "\n{:<28} {:>12} {:>9} {:>16} {:>16}",
        "throughput repetition", "chunks/s", "seconds", "learner cpu µs/c", "actor cpu µs/c"
    );
    for rep in 0..THROUGHPUT_REPS {
        let start = Instant::now();
        let cpu_start = cpu_seconds();
        learner.publish_control(Phase::Random, false, false)?;
        let mut received = 0u64;
        while received < CHUNKS_PER_REP {
            learner.wait(Duration::from_secs(5))?;
            while let Some(chunk) = learner.try_recv_chunk()? {
                // What the replay buffer does: copy the payload into its own storage.
                let payload = chunk.view().payload();
                let len = payload.len();
                ring[ring_slot * len..(ring_slot + 1) * len].copy_from_slice(payload);
                ring_slot = (ring_slot + 1) % 4096;
                received += 1;
            }
        }
        let secs = start.elapsed().as_secs_f64();
        let learner_cpu = cpu_seconds() - cpu_start;
        // The actor reports the CPU time it spent on the repetition.
        let actor_cpu = loop {
            learner.wait(Duration::from_secs(5))?;
            if let Some(report) = learner.try_recv_report()? {
                break report.episode_return;
            }
        };
        let rate = received as f64 / secs;
        println!(
            "{:<28} {:>12.0} {:>9.3} {:>16.3} {:>16.3}",
            format!("#{rep} ({received} chunks)"),
            rate,
            secs,
            learner_cpu * 1e6 / received as f64,
            actor_cpu * 1e6 / received as f64
        );
        rates.push(rate);
    }
    let chunks_per_s = median(&mut rates);
    std::hint::black_box(&ring);

    // Round trip.
    let mut rtts = Vec::with_capacity(RTT_SAMPLES);
    let mut rtt_cpu_start = 0.0;
    for i in 0..RTT_WARMUP + RTT_SAMPLES {
        if i == RTT_WARMUP {
            rtt_cpu_start = cpu_seconds();
        }
        let start = Instant::now();
        let control = learner.publish_control(Phase::Evaluate, i == RTT_WARMUP, false)?;
        let answered = loop {
            learner.wait(Duration::from_secs(5))?;
            if let Some(chunk) = learner.try_recv_chunk()? {
                break chunk.view().episode_id().0;
            }
        };
        let rtt = start.elapsed();
        if answered != control.seq {
            return Err(format!(
                "round trip {i}: expected the answer to control {}, found {answered}",
                control.seq
            )
            .into());
        }
        if i >= RTT_WARMUP {
            rtts.push(rtt.as_secs_f64() * 1e6);
        }
    }
    let learner_rtt_cpu_us = (cpu_seconds() - rtt_cpu_start) * 1e6 / RTT_SAMPLES as f64;
    // The actor reports the CPU time it spent since the first measured round trip.
    learner.publish_control(Phase::Policy, false, false)?;
    let actor_rtt_cpu_us = loop {
        learner.wait(Duration::from_secs(5))?;
        if let Some(report) = learner.try_recv_report()? {
            break report.episode_return * 1e6 / RTT_SAMPLES as f64;
        }
    };
    rtts.sort_by(|a, b| a.partial_cmp(b).unwrap());
    let (rtt_p50, rtt_p99) = (percentile(&rtts, 0.5), percentile(&rtts, 0.99));
    println!(
        "\n{:<28} {:>10} {:>10} {:>10} {:>10}",
        "round trip (µs)", "p50", "p90", "p99", "max"
    );
    println!(
        "{:<28} {:>10.2} {:>10.2} {:>10.2} {:>10.2}",
        format!("control → chunk, n={RTT_SAMPLES}"),
        rtt_p50,
        percentile(&rtts, 0.9),
        rtt_p99,
        rtts[rtts.len() - 1]
    );
    println!(
        "cpu per round trip: learner {learner_rtt_cpu_us:.2} µs, actor {actor_rtt_cpu_us:.2} µs (schedstat)"
    );

    // Weights.
    let values: Vec<f32> = (0..WEIGHTS_LEN)
        .map(|i| ((i % 1000) as f32) * 1e-3)
        .collect();
    let mut times_ms = Vec::with_capacity(WEIGHTS_SAMPLES);
    for i in 0..WEIGHTS_WARMUP + WEIGHTS_SAMPLES {
        let version = WeightsVersion(i as u64 + 1);
        let meta = WeightsMeta {
            weights_version: version,
            representation_version: RepresentationVersion(1),
            layout_id: LAYOUT,
            latent_dim: DIMS.latent_dim,
            b: 1.0,
        };
        let start = Instant::now();
        learner.publish_weights(&meta, &values)?;
        let acked = loop {
            learner.wait(Duration::from_secs(5))?;
            if let Some(report) = learner.try_recv_report()? {
                break report.policy_version;
            }
        };
        let took = start.elapsed();
        if acked != PolicyVersion::from(version) {
            return Err(format!(
                "weights {i}: expected the ack of version {version}, found {acked}"
            )
            .into());
        }
        if i >= WEIGHTS_WARMUP {
            times_ms.push(took.as_secs_f64() * 1e3);
        }
    }
    times_ms.sort_by(|a, b| a.partial_cmp(b).unwrap());
    let weights_ms = percentile(&times_ms, 0.5);
    println!(
        "\n{:<28} {:>10} {:>10} {:>10}",
        "weights 300k floats (ms)", "p50", "p90", "max"
    );
    println!(
        "{:<28} {:>10.3} {:>10.3} {:>10.3}",
        format!("publish → ack, n={WEIGHTS_SAMPLES}"),
        weights_ms,
        percentile(&times_ms, 0.9),
        times_ms[times_ms.len() - 1]
    );

    learner.publish_control(Phase::Random, false, true)?;
    let status = child.wait()?;
    let raw = raw_round_trip(&run)?;
    println!(
        "\n{:<28} {:>10} {:>10} {:>10} {:>10}",
        "baseline round trip (µs)", "p50", "p90", "p99", "max"
    );
    println!(
        "{:<28} {:>10.2} {:>10.2} {:>10.2} {:>10.2}",
        format!("bare event ping, n={RTT_SAMPLES}"),
        percentile(&raw, 0.5),
        percentile(&raw, 0.9),
        percentile(&raw, 0.99),
        raw[raw.len() - 1]
    );
    println!(
        "(two bare iceoryx2 event services between two processes, Listener::timed_wait and notify:"
    );
    println!(" no payload, no validation; what the protocol's round trip adds to is this floor)");
    if !status.success() {
        return Err(format!("the actor process failed: {status}").into());
    }
    let stats = learner.stats().clone();
    if stats.seq_gaps != 0 || learner.rejections().total() != 0 {
        return Err(format!(
            "lost or rejected chunks: {stats:?} {:?}",
            learner.rejections().nonzero()
        )
        .into());
    }
    println!(
        "\nchecked: {} chunks received, 0 sequence gaps, 0 rejections",
        stats.chunks
    );
    println!(
        "{{\"bench\":\"ipc\",\"chunks_per_s\":{:.0},\"rtt_p50_us\":{:.2},\"rtt_p99_us\":{:.2},\"weights_300k_ms\":{:.4}}}",
        chunks_per_s, rtt_p50, rtt_p99, weights_ms
    );
    Ok(())
}

fn actor(run: RunId) -> BenchResult<()> {
    let spec = WeightsSpec {
        layout_id: LAYOUT,
        len: WEIGHTS_LEN,
    };
    let mut actor = ActorEndpoint::connect(ActorConfig::new(run, ActorId(0), DIMS, spec))?;
    // An actor copies its observations, latent and rewards into the loan: one template here.
    let template: Vec<f32> = (0..DIMS.chunk_payload_len())
        .map(|i| (i as f32) * 0.01)
        .collect();
    let mut held: Option<Weights> = None;
    let mut episode = 0u64;
    // Set by the control that starts the measured round trips (its `paused` flag marks it).
    let mut rtt_cpu_start: Option<f64> = None;
    loop {
        actor.wait(Duration::from_secs(1))?;
        // Control first: it is what the round trip waits for.
        if let Some(control) = actor.try_recv_control()? {
            if control.shutdown {
                return Ok(());
            }
            if control.phase == Phase::Evaluate && control.paused {
                rtt_cpu_start = Some(cpu_seconds());
            }
            if control.phase == Phase::Policy
                && let Some(start) = rtt_cpu_start.take()
            {
                actor.send_report(&EpisodeReport {
                    actor_id: ActorId(0),
                    env_idx: 0,
                    episode_id: EpisodeId(episode),
                    policy_version: PolicyVersion::RANDOM,
                    episode_return: cpu_seconds() - start,
                    length: 1,
                    evaluation: false,
                })?;
            }
            let count = match control.phase {
                Phase::Random => CHUNKS_PER_REP,
                Phase::Evaluate => 1,
                Phase::Policy => 0,
            };
            // Only for the throughput: reading /proc costs microseconds, which a round trip
            // would measure.
            let cpu_start = if control.phase == Phase::Random {
                cpu_seconds()
            } else {
                0.0
            };
            for _ in 0..count {
                // In the round trip the episode id carries the control's sequence number back.
                let episode_id = if control.phase == Phase::Evaluate {
                    control.seq
                } else {
                    episode
                };
                let mut loan = actor.loan_chunk(ChunkMeta {
                    env_idx: 0,
                    episode_id: EpisodeId(episode_id),
                    chunk_idx: 0,
                    policy_version: PolicyVersion::RANDOM,
                    k_executed: DIMS.k,
                    flags: ChunkFlags::RANDOM_PHASE,
                })?;
                loan.writer().payload_mut().copy_from_slice(&template);
                loan.send()?;
                episode += 1;
            }
            if control.phase == Phase::Random {
                actor.send_report(&EpisodeReport {
                    actor_id: ActorId(0),
                    env_idx: 0,
                    episode_id: EpisodeId(episode),
                    policy_version: PolicyVersion::RANDOM,
                    episode_return: cpu_seconds() - cpu_start,
                    length: count,
                    evaluation: false,
                })?;
            }
        }
        if let Some(weights) = actor.try_recv_weights()? {
            let version = weights.version();
            let last = weights.values()[WEIGHTS_LEN - 1] as f64;
            // Held like a policy would hold it, until the next one replaces it.
            held = Some(weights);
            actor.send_report(&EpisodeReport {
                actor_id: ActorId(0),
                env_idx: 0,
                episode_id: EpisodeId(version.0),
                policy_version: PolicyVersion::from(version),
                episode_return: last,
                length: 1,
                evaluation: false,
            })?;
        }
        std::hint::black_box(&held);
    }
}

/// The floor the round trip is measured against: two bare iceoryx2 event services between the
/// same two kinds of process, one notification each way, blocking `timed_wait` on both sides.
fn raw_round_trip(run: &RunId) -> BenchResult<Vec<f64>> {
    use iceoryx2::prelude::*;
    let mut config = protocol::names::base_config()?;
    config.global.prefix = FileName::new(protocol::names::file_prefix(run).as_bytes())?;
    let node = NodeBuilder::new()
        .config(&config)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()?;
    let ping = node
        .service_builder(&format!("acr/{run}/raw_ping").as_str().try_into()?)
        .event()
        .create()?;
    let pong = node
        .service_builder(&format!("acr/{run}/raw_pong").as_str().try_into()?)
        .event()
        .create()?;
    let notifier = ping.notifier_builder().create()?;
    let listener = pong.listener_builder().create()?;
    let mut child = Command::new(std::env::current_exe()?)
        .env(ROLE_ENV, "raw-echo")
        .env(RUN_ENV, run.as_str())
        .stdin(Stdio::null())
        .spawn()?;
    // The echo says hello once it listens.
    let mut hello = false;
    let deadline = Instant::now() + Duration::from_secs(30);
    while !hello && Instant::now() < deadline {
        listener.timed_wait(|_| hello = true, Duration::from_millis(100))?;
    }
    let mut rtts = Vec::with_capacity(RTT_SAMPLES);
    for i in 0..RTT_WARMUP + RTT_SAMPLES {
        let start = Instant::now();
        notifier.notify_with_custom_event_id(EventId::new(1))?;
        let mut answered = false;
        while !answered {
            listener.timed_wait(|_| answered = true, Duration::from_secs(5))?;
        }
        if i >= RTT_WARMUP {
            rtts.push(start.elapsed().as_secs_f64() * 1e6);
        }
    }
    notifier.notify_with_custom_event_id(EventId::new(2))?;
    child.wait()?;
    rtts.sort_by(|a, b| a.partial_cmp(b).unwrap());
    Ok(rtts)
}

fn raw_echo(run: RunId) -> BenchResult<()> {
    use iceoryx2::prelude::*;
    let mut config = protocol::names::base_config()?;
    config.global.prefix = FileName::new(protocol::names::file_prefix(&run).as_bytes())?;
    let node = NodeBuilder::new()
        .config(&config)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()?;
    let ping = node
        .service_builder(&format!("acr/{run}/raw_ping").as_str().try_into()?)
        .event()
        .open()?;
    let pong = node
        .service_builder(&format!("acr/{run}/raw_pong").as_str().try_into()?)
        .event()
        .open()?;
    let listener = ping.listener_builder().create()?;
    let notifier = pong.notifier_builder().create()?;
    notifier.notify_with_custom_event_id(EventId::new(9))?;
    loop {
        let mut stop = false;
        let mut pinged = false;
        listener.timed_wait(
            |event| match event.id.as_value() {
                1 => pinged = true,
                _ => stop = true,
            },
            Duration::from_secs(5),
        )?;
        if pinged {
            notifier.notify_with_custom_event_id(EventId::new(1))?;
        }
        if stop {
            return Ok(());
        }
    }
}
