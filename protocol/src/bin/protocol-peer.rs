//! The second process of the protocol crate's two-process tests: a scripted actor (or learner)
//! that the tests start, talk to over real iceoryx2 services, and kill.
//!
//! Usage: `protocol-peer ROLE RUN_ID ACTOR_ID`. It prints `key=value` lines on stdout for the
//! test to check, errors on stderr, and exits 0 on success, 3 when the learner is gone, 1 on
//! any other error. See `tests/ipc.rs` for what each role is checked for.

use std::process::ExitCode;
use std::time::{Duration, Instant};

use protocol::*;

/// The dims and weights layout the tests use (Pusher sizes).
const DIMS: Dims = Dims {
    obs_dim: 23,
    act_dim: 7,
    latent_dim: 7,
    k: 4,
};
const WEIGHTS: WeightsSpec = WeightsSpec {
    layout_id: LayoutId(0x5eed),
    len: 1000,
};
/// Chunks the round-trip role sends.
const N_CHUNKS: u64 = 500;

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().collect();
    if args.len() != 4 {
        eprintln!(
            "usage: protocol-peer ROLE RUN_ID ACTOR_ID (found {} arguments)",
            args.len() - 1
        );
        return ExitCode::from(2);
    }
    let result = (|| -> Result<(), ProtocolError> {
        let run = RunId::new(args[2].clone())?;
        let actor_id = ActorId(args[3].parse().map_err(|_| ProtocolError::InvalidConfig {
            field: "ACTOR_ID",
            expected: "an unsigned integer".into(),
            found: args[3].clone(),
        })?);
        match args[1].as_str() {
            "actor-roundtrip" => actor_roundtrip(run, actor_id),
            "actor-stream" => actor_stream(run, actor_id),
            "actor-idle" => actor_idle(run, actor_id),
            "actor-bad" => actor_bad(run, actor_id),
            "actor-orphan" => actor_orphan(run, actor_id),
            "actor-flood" => actor_flood(run, actor_id),
            "learner-idle" => learner_idle(run, 4096),
            "learner-idle-small" => learner_idle(run, 8),
            other => Err(ProtocolError::InvalidConfig {
                field: "ROLE",
                expected: "a role listed in protocol-peer.rs".into(),
                found: other.to_string(),
            }),
        }
    })();
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e @ ProtocolError::LearnerGone { .. }) => {
            println!("error=learner_gone");
            eprintln!("protocol-peer: {e}");
            ExitCode::from(3)
        }
        Err(e) => {
            eprintln!("protocol-peer: {e}");
            ExitCode::from(1)
        }
    }
}

fn connect(run: RunId, actor_id: ActorId, dims: Dims) -> Result<ActorEndpoint, ProtocolError> {
    let mut config = ActorConfig::new(run, actor_id, dims, WEIGHTS);
    config.learner_grace = Duration::from_millis(1000);
    config.liveness_interval = Duration::from_millis(50);
    ActorEndpoint::connect(config)
}

/// A deterministic value for entry `i` of chunk `seq`, so the learner can check every float.
pub fn chunk_value(seq: u64, i: usize) -> f32 {
    ((seq as f32) * 0.5 + i as f32 * 0.001).sin()
}

/// Waits (blocking) until control with `phase` and weights both arrived; returns the weights.
fn await_control_and_weights(
    actor: &mut ActorEndpoint,
    want_shutdown: bool,
) -> Result<(Control, Option<Weights>), ProtocolError> {
    let deadline = Instant::now() + Duration::from_secs(20);
    let mut control = None;
    let mut weights = None;
    while Instant::now() < deadline {
        actor.wait(Duration::from_millis(200))?;
        if let Some(c) = actor.try_recv_control()? {
            control = Some(c);
        }
        if let Some(w) = actor.try_recv_weights()? {
            weights = Some(w);
        }
        match control {
            Some(c) if want_shutdown && c.shutdown => return Ok((c, weights)),
            Some(c) if !want_shutdown && weights.is_some() => return Ok((c, weights)),
            _ => {}
        }
    }
    Err(ProtocolError::InvalidConfig {
        field: "peer script",
        expected: "control and weights within 20 s".into(),
        found: format!("control {control:?}, weights {}", weights.is_some()),
    })
}

fn send_pattern_chunk(
    actor: &mut ActorEndpoint,
    seq: u64,
    k_executed: u32,
    flags: ChunkFlags,
) -> Result<(), ProtocolError> {
    let mut loan = actor.loan_chunk(ChunkMeta {
        env_idx: (seq % 3) as u32,
        episode_id: EpisodeId(seq / 10),
        chunk_idx: (seq % 10) as u32,
        policy_version: PolicyVersion(1),
        k_executed,
        flags,
    })?;
    let mut w = loan.writer();
    let dims = DIMS;
    let obs = dims.obs_dim as usize;
    let payload = w.payload_mut();
    for (i, v) in payload.iter_mut().enumerate() {
        *v = chunk_value(seq, i);
    }
    // Zero what a short chunk must leave zero (chunk module docs).
    let kx = k_executed as usize;
    payload[dims.states_range()][(kx + 1) * obs..].fill(0.0);
    payload[dims.rewards_range()][kx..].fill(0.0);
    loan.send()
}

/// Receives control + weights, checks the weights, sends N_CHUNKS chunks (the last one short)
/// and a report whose return is the sum of the weights, then waits for shutdown.
fn actor_roundtrip(run: RunId, actor_id: ActorId) -> Result<(), ProtocolError> {
    let mut actor = connect(run, actor_id, DIMS)?;
    let (control, weights) = await_control_and_weights(&mut actor, false)?;
    let weights = weights.expect("awaited");
    let sum: f64 = weights.values().iter().map(|v| *v as f64).sum();
    println!("control_phase={:?}", control.phase);
    println!("weights_version={}", weights.version());
    println!("weights_b={}", weights.meta().b);
    for seq in 0..N_CHUNKS {
        if seq == N_CHUNKS - 1 {
            send_pattern_chunk(&mut actor, seq, 2, ChunkFlags::TERMINATED)?;
        } else {
            send_pattern_chunk(&mut actor, seq, DIMS.k, ChunkFlags::NONE)?;
        }
    }
    actor.send_report(&EpisodeReport {
        actor_id,
        env_idx: 1,
        episode_id: EpisodeId(77),
        policy_version: PolicyVersion::from(weights.version()),
        episode_return: sum,
        length: weights.values().len() as u64,
        evaluation: control.phase == Phase::Evaluate,
    })?;
    let (control, _) = await_control_and_weights(&mut actor, true)?;
    println!("shutdown_seq={}", control.seq);
    println!("rejections={}", actor.rejections().total());
    Ok(())
}

/// Sends N_CHUNKS full chunks as soon as it is connected, then waits for shutdown.
fn actor_stream(run: RunId, actor_id: ActorId) -> Result<(), ProtocolError> {
    let mut actor = connect(run, actor_id, DIMS)?;
    for seq in 0..N_CHUNKS {
        send_pattern_chunk(&mut actor, seq, DIMS.k, ChunkFlags::NONE)?;
    }
    await_control_and_weights(&mut actor, true)?;
    Ok(())
}

/// Sends one chunk, then waits (blocking, no spin) until it is killed.
fn actor_idle(run: RunId, actor_id: ActorId) -> Result<(), ProtocolError> {
    let mut actor = connect(run, actor_id, DIMS)?;
    send_pattern_chunk(&mut actor, 0, DIMS.k, ChunkFlags::NONE)?;
    println!("ready=1");
    loop {
        actor.wait(Duration::from_secs(1))?;
    }
}

/// Sends what the learner must reject: a wrong protocol version, a NaN, wrong dims (from a
/// second endpoint), then one valid chunk. Then checks that it rejects weights of the wrong
/// layout and accepts the right one.
fn actor_bad(run: RunId, actor_id: ActorId) -> Result<(), ProtocolError> {
    let mut actor = connect(run.clone(), actor_id, DIMS)?;
    let template = {
        let mut loan = actor.loan_chunk(ChunkMeta {
            env_idx: 0,
            episode_id: EpisodeId(0),
            chunk_idx: 0,
            policy_version: PolicyVersion::RANDOM,
            k_executed: DIMS.k,
            flags: ChunkFlags::RANDOM_PHASE,
        })?;
        let header = *loan.header();
        loan.writer().payload_mut().fill(0.25);
        drop(loan); // returned unsent
        header
    };
    let payload = vec![0.25f32; DIMS.chunk_payload_len()];

    let mut wrong_version = template;
    wrong_version.protocol_version = PROTOCOL_VERSION + 1;
    actor.send_raw_chunk(wrong_version, &payload)?;

    let mut nan = payload.clone();
    nan[DIMS.latent_range().start + 2] = f32::NAN;
    actor.send_raw_chunk(template, &nan)?;

    let mut foreign = template;
    foreign.run_tag ^= 0xff;
    actor.send_raw_chunk(foreign, &payload)?;

    let other_dims = Dims::new(17, 7, 7, 4)?;
    let mut other = connect(run, ActorId(actor_id.0 + 1), other_dims)?;
    let mut loan = other.loan_chunk(ChunkMeta {
        env_idx: 0,
        episode_id: EpisodeId(0),
        chunk_idx: 0,
        policy_version: PolicyVersion::RANDOM,
        k_executed: 4,
        flags: ChunkFlags::NONE,
    })?;
    loan.writer().payload_mut().fill(0.5);
    loan.send()?;

    let mut valid = template;
    valid.seq = 0;
    actor.send_raw_chunk(valid, &payload)?;

    // Tell the learner (with a report) once the wrong layout was rejected, so that it sends
    // the right one only then; then wait for the right one.
    let deadline = Instant::now() + Duration::from_secs(20);
    let mut told = false;
    let weights = loop {
        if Instant::now() > deadline {
            return Err(ProtocolError::InvalidConfig {
                field: "peer script",
                expected: "a rejected and then an accepted snapshot within 20 s".into(),
                found: format!("rejections {:?}", actor.rejections().nonzero()),
            });
        }
        actor.wait(Duration::from_millis(200))?;
        actor.try_recv_control()?;
        if let Some(w) = actor.try_recv_weights()? {
            break w;
        }
        if !told
            && actor
                .rejections()
                .get(MessageKind::Weights, RejectReason::Layout)
                > 0
        {
            actor.send_report(&EpisodeReport {
                actor_id,
                env_idx: 0,
                episode_id: EpisodeId(999),
                policy_version: PolicyVersion::RANDOM,
                episode_return: 0.0,
                length: 1,
                evaluation: false,
            })?;
            told = true;
        }
    };
    println!("weights_version={}", weights.version());
    let r = actor.rejections();
    println!(
        "weights_rejected_layout={}",
        r.get(MessageKind::Weights, RejectReason::Layout)
    );
    println!(
        "weights_rejected_non_finite={}",
        r.get(MessageKind::Weights, RejectReason::NonFinite)
    );
    await_control_and_weights(&mut actor, true)?;
    Ok(())
}

/// Waits until the learner is gone (exit code 3 with a clear message).
fn actor_orphan(run: RunId, actor_id: ActorId) -> Result<(), ProtocolError> {
    let mut actor = connect(run, actor_id, DIMS)?;
    println!("ready=1");
    loop {
        actor.wait(Duration::from_secs(1))?;
    }
}

/// Sends chunks until blocked by backpressure, and on until the learner is gone.
fn actor_flood(run: RunId, actor_id: ActorId) -> Result<(), ProtocolError> {
    let mut actor = connect(run, actor_id, DIMS)?;
    println!("ready=1");
    let mut seq: u64 = 0;
    loop {
        send_pattern_chunk(&mut actor, seq, DIMS.k, ChunkFlags::NONE)?;
        seq += 1;
        if seq.is_power_of_two() {
            // The test checks that the sends stopped at the learner's buffer (8 chunks).
            println!("sent={seq}");
        }
    }
}

/// A learner that creates the services, receives nothing, and waits to be killed.
fn learner_idle(run: RunId, chunk_buffer: usize) -> Result<(), ProtocolError> {
    let mut config = LearnerConfig::new(run, DIMS);
    config.chunk_buffer = chunk_buffer;
    let mut learner = LearnerEndpoint::create(config)?;
    println!("ready=1");
    loop {
        // Only liveness: never drains chunks, so actors meet backpressure.
        std::thread::sleep(Duration::from_millis(50));
        learner.check_liveness()?;
    }
}
