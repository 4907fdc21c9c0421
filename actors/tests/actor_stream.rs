//! The real `actor` binary against a small learner-side harness built on
//! `protocol::LearnerEndpoint` (this test process plays the learner).
//!
//! Every chunk and report the actor sends is checked against a local replay of the same seeds:
//! the env is rebuilt and reseeded from `(S, a, e)`, random chunks and exploration noise are drawn
//! from the env's own noise stream, and policy chunks are recomputed with
//! `protocol::snapshot::Snapshot` (not the actor's batched code) from the snapshot whose version
//! the chunk carries. Each test uses its own run id and checks that nothing of its run is left in
//! /dev/shm or this user's iceoryx2 root folder (`protocol::names::ipc_root`).

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use actors::actor::inference::{explore, random_chunk};
use actors::actor::seeds::{Stream, derive};
use actors::envs::{self, EnvSpec};
use protocol::snapshot::{Activation, DecoderLayout, ForwardScratch, PolicyLayout, Snapshot, SnapshotLayout};
use protocol::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

// ---------------------------------------------------------------------------------------------
// The learner-side harness.

/// A chunk as received, copied out of shared memory.
#[derive(Debug, Clone)]
struct Received {
    header: ChunkHeader,
    payload: Vec<f32>,
}

impl Received {
    fn view(&self) -> ChunkRef<'_> {
        ChunkRef::new(&self.header, &self.payload)
    }
}

struct Harness {
    learner: LearnerEndpoint,
    run: RunId,
    chunks: Vec<Received>,
    reports: Vec<EpisodeReport>,
    next_version: u64,
}

impl Harness {
    /// A learner endpoint that publishes, as the learner does, the run description of a run on
    /// `env` with snapshots of `layout` (the actor takes what its options leave out from it, and
    /// checks what they give against it).
    fn new(tag: &str, dims: Dims, env: &str, layout: &SnapshotLayout) -> Harness {
        let run = RunId::unique(tag);
        let mut config = LearnerConfig::new(run.clone(), dims);
        config.description = Some(protocol::describe::RunDescription::new(env, layout).to_bytes());
        let learner = LearnerEndpoint::create(config).expect("learner endpoint");
        Harness {
            learner,
            run,
            chunks: Vec::new(),
            reports: Vec::new(),
            next_version: 1,
        }
    }

    /// One wait and a full drain: reports first, then chunks, so that a chunk published before a
    /// report is never counted after it.
    fn pump_once(&mut self) {
        self.learner.wait(Duration::from_millis(10)).expect("learner wait");
        while let Some(report) = self.learner.try_recv_report().expect("receive report") {
            self.reports.push(report);
        }
        while let Some(chunk) = self.learner.try_recv_chunk().expect("receive chunk") {
            let view = chunk.view();
            self.chunks.push(Received {
                header: *view.header(),
                payload: view.payload().to_vec(),
            });
        }
    }

    fn pump_for(&mut self, duration: Duration) {
        let end = Instant::now() + duration;
        while Instant::now() < end {
            self.pump_once();
        }
    }

    fn pump_until(&mut self, what: &str, timeout: Duration, actor: &ActorProc, done: impl Fn(&Harness) -> bool) {
        let end = Instant::now() + timeout;
        while !done(self) {
            assert!(
                Instant::now() < end,
                "timed out after {timeout:?} waiting for {what}; {} chunks, {} reports so far; actor stderr:\n{}",
                self.chunks.len(),
                self.reports.len(),
                actor.stderr()
            );
            self.pump_once();
        }
    }

    fn chunks_of(&self, env_idx: u32, pred: impl Fn(&ChunkRef<'_>) -> bool) -> usize {
        self.chunks
            .iter()
            .filter(|c| c.header.env_idx == env_idx && pred(&c.view()))
            .count()
    }

    fn control(&mut self, phase: Phase, paused: bool, shutdown: bool) {
        self.learner.publish_control(phase, paused, shutdown).expect("publish control");
    }

    /// Publishes `values` as the next version and returns that version.
    fn publish(&mut self, layout: &SnapshotLayout, values: &[f32]) -> u64 {
        let version = self.next_version;
        self.next_version += 1;
        let meta = WeightsMeta {
            weights_version: WeightsVersion(version),
            representation_version: RepresentationVersion(1),
            layout_id: LayoutId(layout.layout_id()),
            latent_dim: layout.latent_dim as u32,
            b: values[layout.sections().b],
        };
        self.learner.publish_weights(&meta, values).expect("publish weights");
        version
    }
}

/// The `actor` binary, with its stderr collected by a thread.
struct ActorProc {
    child: Child,
    stderr: Arc<Mutex<String>>,
}

impl ActorProc {
    fn spawn(run: &RunId, args: &[&str]) -> ActorProc {
        let mut child = Command::new(env!("CARGO_BIN_EXE_actor"))
            .args(args)
            .args(["--run-id", run.as_str()])
            .env("RUST_LOG", "info")
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn actor");
        let stderr = Arc::new(Mutex::new(String::new()));
        let pipe = child.stderr.take().unwrap();
        let sink = stderr.clone();
        std::thread::spawn(move || {
            for line in BufReader::new(pipe).lines().map_while(Result::ok) {
                let mut text = sink.lock().unwrap();
                text.push_str(&line);
                text.push('\n');
            }
        });
        ActorProc { child, stderr }
    }

    fn stderr(&self) -> String {
        self.stderr.lock().unwrap().clone()
    }

    /// Waits for the exit while `harness` (if any) keeps draining; panics after `timeout`.
    fn wait_exit(&mut self, timeout: Duration, mut harness: Option<&mut Harness>) -> ExitStatus {
        let end = Instant::now() + timeout;
        loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                // Let the stderr thread finish reading.
                std::thread::sleep(Duration::from_millis(50));
                return status;
            }
            assert!(Instant::now() < end, "actor still running after {timeout:?}; stderr:\n{}", self.stderr());
            match harness.as_deref_mut() {
                Some(h) => h.pump_once(),
                None => std::thread::sleep(Duration::from_millis(10)),
            }
        }
    }

    fn signal(&self, signal: libc::c_int) {
        // SAFETY: sending a signal to our own child process by pid.
        let rc = unsafe { libc::kill(self.child.id() as libc::pid_t, signal) };
        assert_eq!(rc, 0, "kill failed");
    }
}

impl Drop for ActorProc {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// No file of `run` in /dev/shm or this user's iceoryx2 root folder (checked after every endpoint is gone).
fn assert_nothing_left(run: &RunId) {
    let prefix = names::file_prefix(run);
    let mut left = Vec::new();
    for dir in names::ipc_dirs() {
        let mut stack = vec![std::path::PathBuf::from(dir)];
        while let Some(path) = stack.pop() {
            let Ok(entries) = std::fs::read_dir(&path) else { continue };
            for entry in entries.flatten() {
                let name = entry.file_name().to_string_lossy().to_string();
                if entry.path().is_dir() {
                    stack.push(entry.path());
                } else if name.contains(&prefix) {
                    left.push(entry.path());
                }
            }
        }
    }
    assert!(left.is_empty(), "files of run {run} left behind: {left:?}");
}

// ---------------------------------------------------------------------------------------------
// Snapshots and the local replay.

fn layout_for(spec: &EnvSpec, k: usize, latent_dim: usize, policy: &[usize], decoder: &[usize]) -> SnapshotLayout {
    SnapshotLayout {
        obs_dim: spec.obs_dim,
        act_dim: spec.act_dim,
        k,
        latent_dim,
        policy: PolicyLayout::deterministic(policy),
        decoder: DecoderLayout::mlp(decoder, Activation::Relu),
    }
}

/// Random weights of `layout`, scaled by the fan-in so the networks do not saturate, with the
/// env's action bounds, a positive `σ` and the given `b`.
fn random_snapshot(layout: &SnapshotLayout, spec: &EnvSpec, seed: u64, b: f32) -> Vec<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut values: Vec<f32> = (0..layout.len()).map(|_| rng.random_range(-0.15..0.15)).collect();
    let s = layout.sections();
    for v in &mut values[s.sigma.clone()] {
        *v = 0.5 + v.abs() * 4.0;
    }
    values[s.b] = b;
    values[s.act_low.clone()].copy_from_slice(&spec.act_low);
    values[s.act_high.clone()].copy_from_slice(&spec.act_high);
    values
}

struct ReplaySetup<'a> {
    env: &'a str,
    n_envs: u32,
    actor_id: u32,
    seed: u64,
    layout: &'a SnapshotLayout,
    expl_noise: f32,
    snapshots: &'a BTreeMap<u64, Vec<f32>>,
}

/// `z` and `c` of one policy chunk, recomputed with `Snapshot` row by row.
fn policy_chunk(setup: &ReplaySetup<'_>, version: u64, obs: &[f32], rng: Option<&mut ChaCha8Rng>) -> (Vec<f32>, Vec<f32>) {
    let layout = setup.layout;
    let data = setup.snapshots.get(&version).unwrap_or_else(|| panic!("no snapshot of version {version}"));
    let snap = Snapshot::with_id(layout, layout.layout_id(), data).unwrap();
    let mut scratch = ForwardScratch::new(layout, 1);
    let mut z = vec![0.0; layout.latent_dim];
    snap.policy(obs, 1, &mut scratch, &mut z).unwrap();
    if let Some(rng) = rng {
        explore(&mut z, snap.b(), setup.expl_noise * snap.b(), rng);
    }
    let mut latent = z.clone();
    snap.latent_from_z(&mut latent);
    let mut actions = vec![0.0; layout.k * layout.act_dim];
    snap.decode(obs, &latent, 1, &mut scratch, &mut actions).unwrap();
    (z, actions)
}

/// Replays every training env from its seeds and checks each received chunk (in sequence order)
/// and each training report bit for bit. Returns the number of chunks checked per env.
fn replay_training(setup: &ReplaySetup<'_>, chunks: &[Received], reports: &[EpisodeReport]) -> Vec<usize> {
    let layout = setup.layout;
    let (k, act_dim, obs_dim) = (layout.k, layout.act_dim, layout.obs_dim);
    let mut checked = Vec::new();
    for e in 0..setup.n_envs {
        let mut mine: Vec<&Received> = chunks.iter().filter(|c| c.header.env_idx == e).collect();
        mine.sort_by_key(|c| c.header.seq);
        let mut env = envs::make(setup.env).unwrap();
        env.reset(Some(derive(setup.seed, setup.actor_id, e, Stream::TrainEnv)));
        let mut rng = ChaCha8Rng::seed_from_u64(derive(setup.seed, setup.actor_id, e, Stream::TrainNoise));
        let (mut episode, mut chunk_idx, mut ret, mut length) = (0u64, 0u32, 0.0f64, 0u64);
        let mut last_version = 0u64;
        for (i, chunk) in mine.iter().enumerate() {
            let view = chunk.view();
            let at = format!("env {e} chunk {i} (episode {episode}, chunk_idx {chunk_idx})");
            assert_eq!(view.actor_id(), ActorId(setup.actor_id), "{at}");
            assert_eq!(view.episode_id(), EpisodeId(episode * setup.n_envs as u64 + e as u64), "{at}");
            assert_eq!(view.chunk_idx(), chunk_idx, "{at}");
            assert_eq!(view.state(0), env.obs(), "{at}: s_t");
            let version = view.policy_version().0;
            let (z, actions) = if view.flags().contains(ChunkFlags::RANDOM_PHASE) {
                assert_eq!(version, 0, "{at}: random chunks carry version 0");
                let mut actions = vec![0.0; k * act_dim];
                let spec = env.spec();
                random_chunk(&mut actions, &spec.act_low, &spec.act_high, 1.0, &mut rng);
                (vec![0.0; layout.latent_dim], actions)
            } else {
                assert!(version >= 1, "{at}: a policy chunk with version 0");
                let before = rng.clone();
                let (z, actions) = policy_chunk(setup, version, env.obs(), Some(&mut rng));
                if version != last_version && setup.snapshots.contains_key(&last_version) {
                    // A new snapshot changes the actions: the previous one, from the same state
                    // and the same noise, would have chosen another chunk.
                    let (_, old) = policy_chunk(setup, last_version, env.obs(), Some(&mut before.clone()));
                    assert_ne!(old, actions, "{at}: snapshot {version} gives the same actions as {last_version}");
                }
                (z, actions)
            };
            assert!(!view.flags().contains(ChunkFlags::EVALUATION), "{at}: an evaluation chunk");
            last_version = version;
            assert_eq!(view.latent(), &z[..], "{at}: z");
            assert_eq!(view.actions(), &actions[..], "{at}: actions");
            let mut ended = None;
            for j in 0..k {
                let step = env.step(&actions[j * act_dim..(j + 1) * act_dim]).unwrap();
                assert_eq!(view.state(j + 1), step.obs, "{at}: s_(t+{})", j + 1);
                assert_eq!(view.rewards()[j], step.reward, "{at}: r_(t+{j})");
                ret += step.reward as f64;
                length += 1;
                if step.terminated || step.truncated {
                    ended = Some((j + 1, step.terminated, step.truncated));
                    break;
                }
            }
            match ended {
                None => {
                    assert_eq!(view.k_executed() as usize, k, "{at}");
                    assert!(!view.flags().episode_ended(), "{at}");
                    chunk_idx += 1;
                }
                Some((kx, terminated, truncated)) => {
                    assert_eq!(view.k_executed() as usize, kx, "{at}: k_executed");
                    assert_eq!(view.flags().contains(ChunkFlags::TERMINATED), terminated, "{at}");
                    assert_eq!(view.flags().contains(ChunkFlags::TRUNCATED), truncated, "{at}");
                    assert!(view.states()[(kx + 1) * obs_dim..].iter().all(|v| *v == 0.0), "{at}: padding");
                    let id = EpisodeId(episode * setup.n_envs as u64 + e as u64);
                    let report = reports
                        .iter()
                        .find(|r| !r.evaluation && r.env_idx == e && r.episode_id == id)
                        .unwrap_or_else(|| panic!("{at}: no report for episode {id}"));
                    assert_eq!(report.actor_id, ActorId(setup.actor_id));
                    assert_eq!(report.episode_return, ret, "{at}: episode return");
                    assert_eq!(report.length, length, "{at}: episode length");
                    assert_eq!(report.policy_version, PolicyVersion(version), "{at}: report version");
                    env.reset(None);
                    episode += 1;
                    chunk_idx = 0;
                    ret = 0.0;
                    length = 0;
                }
            }
        }
        checked.push(mine.len());
    }
    checked
}

/// Replays the evaluation envs from `(S, a, e, eval)` and checks every evaluation report.
fn replay_evaluation(setup: &ReplaySetup<'_>, reports: &[EpisodeReport]) -> usize {
    let layout = setup.layout;
    let mut checked = 0;
    for e in 0..setup.n_envs {
        let mut mine: Vec<&EpisodeReport> = reports.iter().filter(|r| r.evaluation && r.env_idx == e).collect();
        mine.sort_by_key(|r| r.episode_id);
        let mut env = envs::make(setup.env).unwrap();
        let mut resets = 0u64;
        for report in mine {
            // Episode `j` of env `e` is id `j·n + e`; every started episode (finished or dropped)
            // took one reset of the evaluation env.
            let j = report.episode_id.0 / setup.n_envs as u64;
            assert_eq!(report.episode_id.0 % setup.n_envs as u64, e as u64);
            while resets <= j {
                let seed = (resets == 0).then(|| derive(setup.seed, setup.actor_id, e, Stream::EvalEnv));
                env.reset(seed);
                resets += 1;
            }
            let (mut ret, mut length) = (0.0f64, 0u64);
            'episode: loop {
                let (_, actions) = policy_chunk(setup, report.policy_version.0, env.obs(), None);
                for action in actions.chunks(layout.act_dim) {
                    let step = env.step(action).unwrap();
                    ret += step.reward as f64;
                    length += 1;
                    if step.terminated || step.truncated {
                        break 'episode;
                    }
                }
            }
            assert_eq!(report.length, length, "evaluation env {e} episode {j}: length");
            assert_eq!(report.episode_return, ret, "evaluation env {e} episode {j}: return");
            checked += 1;
        }
    }
    checked
}

const LONG: Duration = Duration::from_secs(30);

// ---------------------------------------------------------------------------------------------
// The tests.

/// Random phase, policy phase with two snapshots, evaluation, pause and the learner's shutdown,
/// on Pusher with k = 8 (so every episode ends with a short chunk: 100 = 12·8 + 4).
#[test]
fn phases_stream_exactly_what_a_local_replay_computes() {
    let spec = envs::spec("pusher").unwrap();
    let (n, k, latent) = (2u32, 8usize, 5usize);
    let layout = layout_for(&spec, k, latent, &[48, 32], &[40]);
    let dims = Dims::new(spec.obs_dim as u32, spec.act_dim as u32, latent as u32, k as u32).unwrap();
    let mut h = Harness::new("actor-phases", dims, "pusher", &layout);
    h.control(Phase::Random, false, false);
    let mut actor = ActorProc::spawn(
        &h.run,
        &[
            "--env", "pusher", "-n", "2", "--actor-id", "3", "--seed", "42", "--k", "8", "--latent-dim", "5",
            "--policy-hidden", "48,32", "--decoder-hidden", "40", "--expl-noise", "0.3",
        ],
    );
    let random = |c: &ChunkRef<'_>| c.flags().contains(ChunkFlags::RANDOM_PHASE);
    h.pump_until("30 random chunks per env", LONG, &actor, |h| (0..n).all(|e| h.chunks_of(e, random) >= 30));

    let mut snapshots = BTreeMap::new();
    let v1 = h.publish(&layout, &random_snapshot(&layout, &spec, 1, 1.3));
    snapshots.insert(v1, random_snapshot(&layout, &spec, 1, 1.3));
    h.control(Phase::Policy, false, false);
    h.pump_until("20 chunks of version 1 per env", LONG, &actor, |h| {
        (0..n).all(|e| h.chunks_of(e, |c| c.policy_version().0 == v1) >= 20)
    });
    let v2 = h.publish(&layout, &random_snapshot(&layout, &spec, 2, 0.8));
    snapshots.insert(v2, random_snapshot(&layout, &spec, 2, 0.8));
    h.pump_until("15 chunks of version 2 per env", LONG, &actor, |h| {
        (0..n).all(|e| h.chunks_of(e, |c| c.policy_version().0 == v2) >= 15)
    });

    // Evaluate: reports flagged evaluation, and no chunk at all once the first one came.
    h.control(Phase::Evaluate, false, false);
    h.pump_until("an evaluation report", LONG, &actor, |h| h.reports.iter().any(|r| r.evaluation));
    let chunks_in_evaluate = h.chunks.len();
    h.pump_until("2 evaluation reports per env", LONG, &actor, |h| {
        (0..n).all(|e| h.reports.iter().filter(|r| r.evaluation && r.env_idx == e).count() >= 2)
    });
    h.pump_for(Duration::from_millis(50));
    assert_eq!(h.chunks.len(), chunks_in_evaluate, "chunks were sent during Evaluate");

    // Back to Policy: the training envs resume where they were (the replay checks continuity).
    let at_switch: Vec<usize> = (0..n).map(|e| h.chunks_of(e, |_| true)).collect();
    h.control(Phase::Policy, false, false);
    h.pump_until("10 more chunks per env", LONG, &actor, |h| {
        (0..n).all(|e| h.chunks_of(e, |_| true) >= at_switch[e as usize] + 10)
    });

    // Paused: stepping stops at the next chunk boundary.
    h.control(Phase::Policy, true, false);
    h.pump_for(Duration::from_millis(300));
    let while_paused = h.chunks.len();
    h.pump_for(Duration::from_millis(300));
    assert_eq!(h.chunks.len(), while_paused, "chunks arrived while paused");

    h.control(Phase::Policy, false, true);
    let status = actor.wait_exit(LONG, Some(&mut h));
    assert!(status.success(), "actor exited with {status}; stderr:\n{}", actor.stderr());
    h.pump_for(Duration::from_millis(100));

    let setup = ReplaySetup {
        env: "pusher",
        n_envs: n,
        actor_id: 3,
        seed: 42,
        layout: &layout,
        expl_noise: 0.3,
        snapshots: &snapshots,
    };
    let checked = replay_training(&setup, &h.chunks, &h.reports);
    assert!(checked.iter().all(|&c| c >= 70), "checked {checked:?}");
    let short = h.chunks.iter().filter(|c| c.header.k_executed == 4).count();
    assert!(short >= 2 * n as usize, "expected short final chunks, found {short}");
    let training_reports = h.reports.iter().filter(|r| !r.evaluation).count();
    assert!(training_reports >= 10, "{training_reports} training reports");
    assert!(h.reports.iter().filter(|r| r.evaluation).all(|r| r.policy_version == PolicyVersion(v2)));
    assert!(replay_evaluation(&setup, &h.reports) >= 4);
    assert_eq!(h.learner.stats().seq_gaps, 0);
    assert_eq!(h.learner.rejections().total(), 0, "{:?}", h.learner.rejections().nonzero());
    let run = h.run.clone();
    drop(h);
    assert_nothing_left(&run);
}

/// Default options on reacher-vertical: no stepping before a snapshot in the policy phase, a
/// snapshot with the wrong layout (and one with wrong action bounds) refused with a clear error
/// while the previous one stays in use, a good one picked up, then SIGTERM: exit 0 and every
/// chunk whole.
#[test]
fn wrong_snapshots_are_refused_and_sigterm_stops_cleanly() {
    let spec = envs::spec("reacher-vertical").unwrap();
    // The contract's defaults: k 4, latent_dim = act_dim, 256,256 policy and decoder.
    let layout = layout_for(&spec, 4, spec.act_dim, &[256, 256], &[256, 256]);
    let dims = Dims::new(spec.obs_dim as u32, spec.act_dim as u32, spec.act_dim as u32, 4).unwrap();
    let mut h = Harness::new("actor-refuse", dims, "reacher-vertical", &layout);
    h.control(Phase::Policy, false, false);
    let mut actor = ActorProc::spawn(&h.run, &["--env", "reacher-vertical", "--seed", "7"]);
    h.pump_until("the actor to wait for weights", LONG, &actor, |_| {
        actor.stderr().contains("waiting for a weights snapshot")
    });
    h.pump_for(Duration::from_millis(200));
    assert!(h.chunks.is_empty(), "stepped in the policy phase without weights");

    let mut snapshots = BTreeMap::new();
    let good = random_snapshot(&layout, &spec, 11, 1.0);
    let v1 = h.publish(&layout, &good);
    snapshots.insert(v1, good);
    h.pump_until("10 chunks of version 1", LONG, &actor, |h| h.chunks.len() >= 10);

    // The wrong architecture: refused by layout id.
    let wrong = layout_for(&spec, 4, spec.act_dim, &[64], &[256, 256]);
    h.publish(&wrong, &random_snapshot(&wrong, &spec, 12, 1.0));
    h.pump_until("the layout refusal", LONG, &actor, |_| actor.stderr().contains("keeping version 1"));
    let err = actor.stderr();
    assert!(err.contains("layout"), "the refusal does not name the layout:\n{err}");
    // Wrong action bounds in an otherwise right snapshot: refused too.
    let mut bad_bounds = random_snapshot(&layout, &spec, 13, 1.0);
    bad_bounds[layout.sections().act_high.start] = 5.0;
    h.publish(&layout, &bad_bounds);
    h.pump_until("the bounds refusal", LONG, &actor, |_| actor.stderr().contains("action bounds"));
    let before = h.chunks.len();
    h.pump_until("10 more chunks", LONG, &actor, |h| h.chunks.len() >= before + 10);
    assert!(h.chunks.iter().all(|c| c.header.policy_version == v1), "a refused snapshot was used");

    let good = random_snapshot(&layout, &spec, 14, 1.5);
    let v4 = h.publish(&layout, &good);
    snapshots.insert(v4, good);
    h.pump_until("10 chunks of version 4", LONG, &actor, |h| {
        h.chunks.iter().filter(|c| c.header.policy_version == v4).count() >= 10
    });

    actor.signal(libc::SIGTERM);
    let status = actor.wait_exit(LONG, Some(&mut h));
    assert!(status.success(), "actor exited with {status} on SIGTERM; stderr:\n{}", actor.stderr());
    h.pump_for(Duration::from_millis(100));
    assert!(actor.stderr().contains("signal received"), "{}", actor.stderr());

    let setup = ReplaySetup {
        env: "reacher-vertical",
        n_envs: 1,
        actor_id: 0,
        seed: 7,
        layout: &layout,
        expl_noise: 0.1,
        snapshots: &snapshots,
    };
    let checked = replay_training(&setup, &h.chunks, &h.reports);
    assert!(checked[0] >= 30, "checked {checked:?}");
    assert_eq!(h.learner.stats().seq_gaps, 0);
    assert_eq!(h.learner.rejections().total(), 0, "half-written or invalid chunks: {:?}", h.learner.rejections().nonzero());
    let run = h.run.clone();
    drop(h);
    assert_nothing_left(&run);
}

/// The learner disappears: the actor waits --connect-timeout-s, then exits non-zero with one line
/// that says so.
#[test]
fn actor_exits_with_a_clear_error_when_the_learner_dies() {
    let spec = envs::spec("reacher-turn").unwrap();
    let dims = Dims::new(spec.obs_dim as u32, spec.act_dim as u32, spec.act_dim as u32, 4).unwrap();
    let layout = layout_for(&spec, 4, spec.act_dim, &[256, 256], &[256, 256]);
    let mut h = Harness::new("actor-orphan", dims, "reacher-turn", &layout);
    h.control(Phase::Random, false, false);
    let mut actor = ActorProc::spawn(&h.run, &["--env", "reacher-turn", "-n", "2", "--connect-timeout-s", "1", "--reconnect-timeout-s", "0"]);
    h.pump_until("5 chunks", LONG, &actor, |h| h.chunks.len() >= 5);
    let run = h.run.clone();
    drop(h);
    let gone = Instant::now();
    let status = actor.wait_exit(LONG, None);
    let err = actor.stderr();
    assert_eq!(status.code(), Some(1), "a failed run, not bad input; stderr:\n{err}");
    let last = err.lines().last().unwrap_or_default();
    assert!(last.starts_with("error: ") && last.contains("learner") && last.contains("gone"), "{last}");
    assert!(gone.elapsed() >= Duration::from_millis(900), "gave up after {:?}", gone.elapsed());
    assert_nothing_left(&run);
}

/// No learner at all: a bounded wait and a message that names the run.
#[test]
fn actor_without_a_learner_says_so_and_exits_1() {
    let run = RunId::unique("actor-nolearner");
    let mut actor = ActorProc::spawn(&run, &["--env", "maze-medium", "--connect-timeout-s", "0.3"]);
    let status = actor.wait_exit(LONG, None);
    let err = actor.stderr();
    assert_eq!(status.code(), Some(1), "a failed run, not bad input; stderr:\n{err}");
    let last = err.lines().last().unwrap_or_default();
    assert!(last.contains(&format!("no learner of run `{run}` answered within")), "{last}");
    assert_nothing_left(&run);
}
