//! Two real processes over real iceoryx2 services: this test process plays the learner (or
//! kills one), `protocol-peer` plays the actor (or the learner). Every test uses its own run id,
//! so they run in parallel, and each checks that no file of its run is left in /dev/shm or
//! this user's iceoryx2 root folder (`protocol::names::ipc_root`).

use std::collections::BTreeSet;
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc::{Receiver, channel};
use std::time::{Duration, Instant};

use protocol::*;

const DIMS: Dims = Dims {
    obs_dim: 23,
    act_dim: 7,
    latent_dim: 7,
    k: 4,
};
const LAYOUT: LayoutId = LayoutId(0x5eed);
const WEIGHTS_LEN: usize = 1000;
const N_CHUNKS: u64 = 500;

/// The same formula as `protocol-peer`'s `chunk_value`.
fn chunk_value(seq: u64, i: usize) -> f32 {
    ((seq as f32) * 0.5 + i as f32 * 0.001).sin()
}

struct Peer {
    child: Child,
    lines: Receiver<String>,
    seen: Vec<String>,
    stderr: Option<std::thread::JoinHandle<String>>,
}

impl Peer {
    fn spawn(role: &str, run: &RunId, actor_id: u32) -> Peer {
        let mut child = Command::new(env!("CARGO_BIN_EXE_protocol-peer"))
            .args([role, run.as_str(), &actor_id.to_string()])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn protocol-peer");
        let stdout = child.stdout.take().unwrap();
        let stderr = child.stderr.take().unwrap();
        let (tx, rx) = channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        let stderr = std::thread::spawn(move || {
            let mut text = String::new();
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                text.push_str(&line);
                text.push('\n');
            }
            text
        });
        Peer {
            child,
            lines: rx,
            seen: Vec::new(),
            stderr: Some(stderr),
        }
    }

    /// Blocks until the peer prints `line` (panics after `timeout`).
    fn expect_line(&mut self, line: &str, timeout: Duration) {
        let deadline = Instant::now() + timeout;
        if self.seen.iter().any(|l| l == line) {
            return;
        }
        while let Ok(next) = self
            .lines
            .recv_timeout(deadline.saturating_duration_since(Instant::now()))
        {
            let found = next == line;
            self.seen.push(next);
            if found {
                return;
            }
        }
        self.child.kill().ok();
        panic!(
            "peer did not print {line:?} within {timeout:?}; printed {:?}",
            self.seen
        );
    }

    /// Waits for the exit (kills and panics after `timeout`); returns status, stdout, stderr.
    fn finish(mut self, timeout: Duration) -> (ExitStatus, Vec<String>, String) {
        let deadline = Instant::now() + timeout;
        let status = loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                break status;
            }
            if Instant::now() > deadline {
                self.child.kill().ok();
                self.child.wait().ok();
                let stderr = self.stderr.take().unwrap().join().unwrap();
                panic!(
                    "peer still running after {timeout:?}; stdout {:?}, stderr {stderr}",
                    self.seen
                );
            }
            std::thread::sleep(Duration::from_millis(10));
        };
        while let Ok(line) = self.lines.recv_timeout(Duration::from_millis(200)) {
            self.seen.push(line);
        }
        let stderr = self.stderr.take().unwrap().join().unwrap();
        (status, std::mem::take(&mut self.seen), stderr)
    }

    fn sigkill(&mut self) {
        // `Child::kill` sends SIGKILL.
        self.child.kill().expect("kill peer");
        self.child.wait().expect("reap peer");
    }
}

impl Drop for Peer {
    fn drop(&mut self) {
        // Never leave a peer behind when a test fails.
        if let Ok(None) = self.child.try_wait() {
            self.child.kill().ok();
            self.child.wait().ok();
        }
    }
}

/// The files of `run` in /dev/shm and anywhere under this user's iceoryx2 root folder.
fn run_files(run: &RunId) -> BTreeSet<String> {
    let prefix = protocol::names::file_prefix(run);
    let mut found = BTreeSet::new();
    fn walk(dir: &Path, prefix: &str, found: &mut BTreeSet<String>) {
        let Ok(entries) = std::fs::read_dir(dir) else {
            return;
        };
        for entry in entries.flatten() {
            let path = entry.path();
            if entry.file_name().to_string_lossy().starts_with(prefix) {
                found.insert(path.display().to_string());
            }
            if path.is_dir() {
                walk(&path, prefix, found);
            }
        }
    }
    walk(Path::new("/dev/shm"), &prefix, &mut found);
    walk(Path::new(&protocol::names::ipc_root()), &prefix, &mut found);
    found
}

fn assert_no_files_left(run: &RunId) {
    // Removal by the last port's drop is synchronous; allow a moment for a peer's exit.
    let deadline = Instant::now() + Duration::from_secs(5);
    loop {
        let left = run_files(run);
        if left.is_empty() {
            return;
        }
        if Instant::now() > deadline {
            panic!("files of run {run} left behind: {left:?}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn weights_meta(version: u64, layout: LayoutId, b: f32) -> WeightsMeta {
    WeightsMeta {
        weights_version: WeightsVersion(version),
        representation_version: RepresentationVersion(1),
        layout_id: layout,
        latent_dim: DIMS.latent_dim,
        b,
    }
}

fn learner(run: &RunId) -> LearnerEndpoint {
    let mut config = LearnerConfig::new(run.clone(), DIMS);
    config.liveness_interval = Duration::from_millis(50);
    config.max_weights_len = 4096;
    LearnerEndpoint::create(config).expect("create learner endpoint")
}

/// Waits until `membership` is seen (draining and discarding messages meanwhile).
fn await_membership(learner: &mut LearnerEndpoint, membership: Membership, timeout: Duration) {
    let deadline = Instant::now() + timeout;
    let mut seen = Vec::new();
    while Instant::now() < deadline {
        let wake = learner.wait(Duration::from_millis(100)).unwrap();
        if wake.membership.contains(&membership) {
            return;
        }
        seen.extend(wake.membership);
    }
    panic!("no {membership:?} within {timeout:?}; saw {seen:?}");
}

/// Receives the round-trip peer's chunks and report, checking every float.
fn receive_roundtrip(learner: &mut LearnerEndpoint, timeout: Duration) -> EpisodeReport {
    let deadline = Instant::now() + timeout;
    let mut next_seq = 0;
    let mut report = None;
    while next_seq < N_CHUNKS || report.is_none() {
        assert!(
            Instant::now() < deadline,
            "only {next_seq} chunks and report {report:?} within {timeout:?}"
        );
        learner.wait(Duration::from_millis(100)).unwrap();
        while let Some(chunk) = learner.try_recv_chunk().unwrap() {
            let view = chunk.view();
            assert_eq!(view.seq(), next_seq, "chunks out of order or missing");
            assert_eq!(view.actor_id(), ActorId(0));
            assert_eq!(view.env_idx(), (next_seq % 3) as u32);
            assert_eq!(view.episode_id(), EpisodeId(next_seq / 10));
            assert_eq!(view.chunk_idx(), (next_seq % 10) as u32);
            assert_eq!(view.policy_version(), PolicyVersion(1));
            let short = next_seq == N_CHUNKS - 1;
            let kx = if short { 2 } else { 4 };
            assert_eq!(view.k_executed(), kx);
            assert_eq!(
                view.flags(),
                if short {
                    ChunkFlags::TERMINATED
                } else {
                    ChunkFlags::NONE
                }
            );
            for (i, v) in view.payload().iter().enumerate() {
                let padding = (i >= (kx as usize + 1) * 23 && i < DIMS.states_range().end)
                    || i >= DIMS.rewards_range().start + kx as usize;
                let expected = if padding {
                    0.0
                } else {
                    chunk_value(next_seq, i)
                };
                assert_eq!(*v, expected, "chunk {next_seq} entry {i}");
            }
            assert_eq!(view.executed_rewards().len(), kx as usize);
            next_seq += 1;
        }
        if let Some(r) = learner.try_recv_report().unwrap() {
            report = Some(r);
        }
    }
    report.unwrap()
}

fn pattern_weights(seed: f32) -> Vec<f32> {
    (0..WEIGHTS_LEN).map(|i| (i as f32 * seed).cos()).collect()
}

#[test]
fn two_processes_exchange_all_four_kinds() {
    let run = RunId::unique("roundtrip");
    let mut learner = learner(&run);
    let mut peer = Peer::spawn("actor-roundtrip", &run, 0);
    await_membership(
        &mut learner,
        Membership::Joined(ActorId(0)),
        Duration::from_secs(20),
    );

    learner
        .publish_control(Phase::Policy, false, false)
        .unwrap();
    let values = pattern_weights(0.37);
    learner
        .publish_weights(&weights_meta(1, LAYOUT, 1.5), &values)
        .unwrap();

    let report = receive_roundtrip(&mut learner, Duration::from_secs(30));
    let expected_sum: f64 = values.iter().map(|v| *v as f64).sum();
    assert_eq!(
        report.episode_return, expected_sum,
        "weights arrived changed"
    );
    assert_eq!(report.length, WEIGHTS_LEN as u64);
    assert_eq!(report.actor_id, ActorId(0));
    assert_eq!(report.episode_id, EpisodeId(77));
    assert_eq!(report.policy_version, PolicyVersion(1));
    assert!(!report.evaluation);

    let shutdown = learner.publish_control(Phase::Policy, false, true).unwrap();
    peer.expect_line(
        &format!("shutdown_seq={}", shutdown.seq),
        Duration::from_secs(20),
    );
    let (status, stdout, stderr) = peer.finish(Duration::from_secs(20));
    assert!(status.success(), "peer failed: {status} {stderr}");
    for line in [
        "control_phase=Policy",
        "weights_version=1",
        "weights_b=1.5",
        "rejections=0",
    ] {
        assert!(
            stdout.iter().any(|l| l == line),
            "missing {line} in {stdout:?}"
        );
    }
    await_membership(
        &mut learner,
        Membership::Left(ActorId(0)),
        Duration::from_secs(10),
    );
    assert_eq!(learner.stats().chunks, N_CHUNKS);
    assert_eq!(learner.stats().reports, 1);
    assert_eq!(learner.stats().seq_gaps, 0);
    assert_eq!(
        learner.rejections().total(),
        0,
        "{:?}",
        learner.rejections().nonzero()
    );
    drop(learner);
    assert_no_files_left(&run);
}

#[test]
fn sigkilled_actor_is_noticed_and_cleaned_up() {
    let run = RunId::unique("sigkill");
    let mut learner = learner(&run);
    let files_before = run_files(&run);
    let mut peer = Peer::spawn("actor-idle", &run, 5);
    peer.expect_line("ready=1", Duration::from_secs(20));
    await_membership(
        &mut learner,
        Membership::Joined(ActorId(5)),
        Duration::from_secs(10),
    );
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        learner.wait(Duration::from_millis(50)).unwrap();
        if learner.try_recv_chunk().unwrap().is_some() {
            break;
        }
        assert!(Instant::now() < deadline, "no chunk from the actor");
    }
    let files_with_actor = run_files(&run);
    assert!(
        files_with_actor.len() > files_before.len(),
        "the actor's node and ports should have files: {files_with_actor:?}"
    );

    peer.sigkill();
    await_membership(
        &mut learner,
        Membership::Died(ActorId(5)),
        Duration::from_secs(10),
    );
    assert!(learner.stats().dead_nodes_cleaned >= 1);
    assert!(!learner.alive_actors().contains(&ActorId(5)));
    assert_eq!(
        run_files(&run),
        files_before,
        "the dead actor's files were not all removed"
    );
    drop(learner);
    assert_no_files_left(&run);
}

#[test]
fn wrong_version_dims_run_nan_and_layout_are_rejected() {
    let run = RunId::unique("reject");
    let mut learner = learner(&run);
    let peer = Peer::spawn("actor-bad", &run, 1);
    // The peer sends four bad chunks and one good one before it waits for weights.
    let deadline = Instant::now() + Duration::from_secs(20);
    let mut valid = Vec::new();
    while valid.is_empty() || learner.rejections().of_kind(MessageKind::Chunk) < 4 {
        assert!(
            Instant::now() < deadline,
            "got {valid:?}, rejections {:?}",
            learner.rejections().nonzero()
        );
        learner.wait(Duration::from_millis(100)).unwrap();
        while let Some(chunk) = learner.try_recv_chunk().unwrap() {
            valid.push((chunk.view().actor_id(), chunk.view().seq()));
        }
    }
    assert_eq!(
        valid,
        vec![(ActorId(1), 0)],
        "only the valid chunk may pass"
    );
    let r = learner.rejections();
    assert_eq!(r.get(MessageKind::Chunk, RejectReason::ProtocolVersion), 1);
    assert_eq!(r.get(MessageKind::Chunk, RejectReason::NonFinite), 1);
    assert_eq!(r.get(MessageKind::Chunk, RejectReason::RunId), 1);
    assert_eq!(r.get(MessageKind::Chunk, RejectReason::Dims), 1);
    assert_eq!(r.total(), 4);

    // The actor side: a snapshot of the wrong layout is rejected, then a good one accepted.
    learner
        .publish_control(Phase::Policy, false, false)
        .unwrap();
    learner
        .publish_weights(
            &weights_meta(1, LayoutId(0xbad), 1.0),
            &pattern_weights(0.1),
        )
        .unwrap();
    // The actor reports (episode 999) once it has rejected it; only then the good one.
    let mut peer = peer;
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        assert!(
            Instant::now() < deadline,
            "the actor did not report the rejected snapshot"
        );
        learner.wait(Duration::from_millis(100)).unwrap();
        if let Some(report) = learner.try_recv_report().unwrap() {
            assert_eq!(report.episode_id, EpisodeId(999));
            break;
        }
    }
    learner
        .publish_weights(&weights_meta(2, LAYOUT, 1.0), &pattern_weights(0.1))
        .unwrap();
    peer.expect_line("weights_version=2", Duration::from_secs(20));
    learner.publish_control(Phase::Policy, false, true).unwrap();
    let (status, stdout, stderr) = peer.finish(Duration::from_secs(20));
    assert!(status.success(), "peer failed: {status} {stderr}");
    assert!(
        stdout.iter().any(|l| l == "weights_rejected_layout=1"),
        "{stdout:?}"
    );
    assert_eq!(learner.stats().seq_gaps, 0);
    drop(learner);
    assert_no_files_left(&run);
}

#[test]
fn two_runs_in_parallel_do_not_collide() {
    let runs = [RunId::unique("par-a"), RunId::unique("par-b")];
    let mut learners: Vec<LearnerEndpoint> = runs.iter().map(learner).collect();
    let weights = [pattern_weights(0.11), pattern_weights(0.29)];
    // Published before the actors exist: they get the newest as history (late joiners), and
    // never the older snapshot (history 1).
    for (i, learner) in learners.iter_mut().enumerate() {
        learner
            .publish_control(Phase::Policy, false, false)
            .unwrap();
        learner
            .publish_weights(&weights_meta(1, LAYOUT, 9.0), &pattern_weights(0.5))
            .unwrap();
        learner
            .publish_weights(&weights_meta(2, LAYOUT, 1.0 + i as f32), &weights[i])
            .unwrap();
    }
    // The same actor id in both runs.
    let peers: Vec<Peer> = runs
        .iter()
        .map(|run| Peer::spawn("actor-roundtrip", run, 0))
        .collect();
    let reports: Vec<EpisodeReport> = learners
        .iter_mut()
        .map(|learner| receive_roundtrip(learner, Duration::from_secs(40)))
        .collect();
    for (i, report) in reports.iter().enumerate() {
        let expected: f64 = weights[i].iter().map(|v| *v as f64).sum();
        assert_eq!(
            report.episode_return, expected,
            "run {i} got another run's weights"
        );
    }
    for learner in &mut learners {
        learner.publish_control(Phase::Policy, false, true).unwrap();
    }
    for (i, peer) in peers.into_iter().enumerate() {
        let (status, stdout, stderr) = peer.finish(Duration::from_secs(20));
        assert!(status.success(), "peer {i} failed: {status} {stderr}");
        let b = format!("weights_b={}", 1.0 + i as f32);
        assert!(stdout.contains(&b), "peer {i}: {stdout:?}");
        assert!(
            stdout.contains(&"weights_version=2".to_string()),
            "peer {i}: {stdout:?}"
        );
    }
    for learner in &learners {
        assert_eq!(
            learner.stats().chunks,
            N_CHUNKS,
            "a run saw chunks of the other"
        );
        assert_eq!(learner.rejections().total(), 0);
    }
    drop(learners);
    for run in &runs {
        assert_no_files_left(run);
    }
}

/// The learner process is killed; the actor notices within its grace (1 s in the peer) and
/// exits with a clear message, having cleaned up the dead learner's files.
fn actor_exits_after_learner_dies(
    learner_role: &str,
    actor_role: &str,
    actor_marker: &str,
) -> Vec<String> {
    let run = RunId::unique(actor_role);
    let mut learner = Peer::spawn(learner_role, &run, 0);
    learner.expect_line("ready=1", Duration::from_secs(20));
    let mut actor = Peer::spawn(actor_role, &run, 3);
    actor.expect_line(actor_marker, Duration::from_secs(20));
    // Let a flooding actor block on the full buffer.
    std::thread::sleep(Duration::from_millis(300));
    learner.sigkill();
    let killed_at = Instant::now();
    let (status, stdout, stderr) = actor.finish(Duration::from_secs(15));
    let took = killed_at.elapsed();
    assert_eq!(
        status.code(),
        Some(3),
        "expected exit code 3; stdout {stdout:?} stderr {stderr}"
    );
    assert!(
        stdout.iter().any(|l| l == "error=learner_gone"),
        "{stdout:?}"
    );
    assert!(
        stderr.contains(&format!("the learner of run {run} is gone")),
        "unclear message: {stderr}"
    );
    // Grace 1 s plus checks every 50 ms; generous for a loaded 2-core machine.
    assert!(took < Duration::from_secs(10), "took {took:?}");
    assert_no_files_left(&run);
    stdout
}

#[test]
fn waiting_actor_exits_when_the_learner_dies() {
    actor_exits_after_learner_dies("learner-idle", "actor-orphan", "ready=1");
}

#[test]
fn actor_blocked_by_backpressure_exits_when_the_learner_dies() {
    let stdout = actor_exits_after_learner_dies("learner-idle-small", "actor-flood", "sent=1");
    // The learner's buffer holds 8 chunks and it never reads: the actor got no further.
    assert!(stdout.iter().any(|l| l == "sent=8"), "{stdout:?}");
    assert!(
        !stdout.iter().any(|l| l == "sent=16"),
        "not blocked by backpressure: {stdout:?}"
    );
}

#[test]
fn actor_without_learner_fails_with_a_clear_error() {
    let run = RunId::unique("nolearner");
    let mut config = ActorConfig::new(
        run.clone(),
        ActorId(0),
        DIMS,
        WeightsSpec {
            layout_id: LAYOUT,
            len: WEIGHTS_LEN,
        },
    );
    config.connect_timeout = Duration::from_millis(200);
    let err = match ActorEndpoint::connect(config) {
        Ok(_) => panic!("connected without a learner"),
        Err(e) => e.to_string(),
    };
    assert!(
        err.contains(&format!("acr/{run}/to_learner does not exist")),
        "{err}"
    );
    assert!(err.contains("is the learner of run"), "{err}");
    assert_no_files_left(&run);
}
