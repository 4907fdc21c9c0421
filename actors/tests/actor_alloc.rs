//! The actor's hot loop does not allocate per step: a counting global allocator watches the
//! stepping core (random, policy and evaluation rounds, episode ends and resets included: zero
//! allocations) and the per-round endpoint calls of the process loop (polling control and
//! weights: zero; sending: at most one per message, which iceoryx2 0.10 makes itself, an `Arc`
//! for the shared state of every loaned sample, `ChunkMutSharedState::new`).

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::time::Duration;

use actors::actor::{ActorCore, ActorOptions, ActorPlan, ChunkSink, TrainMode};
use protocol::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

struct Counting;

thread_local! {
    // Per thread: the test harness runs the tests on parallel threads.
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

fn count_one() {
    if COUNTING.with(|c| c.get()) {
        ALLOCATIONS.with(|n| n.set(n.get() + 1));
    }
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count_one();
        // SAFETY: forwarded unchanged.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: forwarded unchanged.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count_one();
        // SAFETY: forwarded unchanged.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Allocations made by `f` on this thread.
fn allocations_in(f: impl FnOnce()) -> u64 {
    let before = ALLOCATIONS.with(|n| n.get());
    COUNTING.with(|c| c.set(true));
    f();
    COUNTING.with(|c| c.set(false));
    ALLOCATIONS.with(|n| n.get()) - before
}

/// Counts what it is sent, without keeping it.
#[derive(Default)]
struct CountingSink {
    steps: u64,
    reports: u64,
}

impl ChunkSink for CountingSink {
    fn send_chunk(&mut self, meta: &ChunkMeta, payload: &[f32]) -> Result<(), ProtocolError> {
        self.steps += meta.k_executed as u64;
        assert!(payload.iter().all(|v| v.is_finite()));
        Ok(())
    }
    fn send_report(&mut self, _report: &EpisodeReport) -> Result<(), ProtocolError> {
        self.reports += 1;
        Ok(())
    }
}

fn snapshot_for(plan: &ActorPlan) -> Vec<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let layout = &plan.layout;
    let mut values: Vec<f32> = (0..layout.len()).map(|_| rng.random_range(-0.1..0.1)).collect();
    let s = layout.sections();
    values[s.sigma.clone()].iter_mut().for_each(|v| *v = 1.0 + v.abs());
    values[s.b] = 1.2;
    values[s.act_low.clone()].copy_from_slice(&plan.spec.act_low);
    values[s.act_high.clone()].copy_from_slice(&plan.spec.act_high);
    values
}

#[test]
fn the_stepping_core_does_not_allocate_per_step() {
    let run = RunId::new("alloc-core").unwrap();
    for env in ["pusher", "reacher-push", "maze-medium"] {
        let plan = ActorPlan::new(ActorOptions::new(env, 4, run.clone(), ActorId(1), 5)).unwrap();
        let values = snapshot_for(&plan);
        let policy = TrainMode::Policy {
            snapshot: &values,
            version: PolicyVersion(1),
        };
        let mut core = ActorCore::new(&plan).unwrap();
        let mut sink = CountingSink::default();
        // Warm-up: the evaluation envs are built on the first evaluation round.
        core.train_round(TrainMode::Random, &mut sink).unwrap();
        core.eval_round(&values, PolicyVersion(1), &mut sink).unwrap();
        let rounds = 3 * plan.spec.max_episode_steps as usize / plan.k;
        let allocations = allocations_in(|| {
            for _ in 0..rounds {
                core.train_round(TrainMode::Random, &mut sink).unwrap();
            }
            for _ in 0..rounds {
                core.train_round(policy, &mut sink).unwrap();
            }
            for _ in 0..rounds {
                core.eval_round(&values, PolicyVersion(1), &mut sink).unwrap();
            }
            core.drop_eval_episodes();
            core.eval_round(&values, PolicyVersion(2), &mut sink).unwrap();
        });
        let stats = core.stats();
        assert!(stats.train_episodes >= 2 * 4 && stats.eval_episodes >= 2 * 4, "{env}: {stats:?}");
        assert_eq!(sink.reports, stats.train_episodes + stats.eval_episodes);
        assert_eq!(allocations, 0, "{env}: {allocations} allocations in {rounds} rounds of each kind");
    }
}

/// The endpoint calls the process loop makes every round, over real iceoryx2 services (learner
/// and actor endpoints in this one process).
#[test]
fn endpoint_calls_allocate_only_in_iceoryx2_loans() {
    let run = RunId::unique("alloc-ipc");
    let plan = ActorPlan::new(ActorOptions::new("pusher", 2, run.clone(), ActorId(0), 5)).unwrap();
    let values = snapshot_for(&plan);
    let mut learner = LearnerEndpoint::create(LearnerConfig::new(run.clone(), plan.dims)).unwrap();
    let mut actor = ActorEndpoint::connect(ActorConfig::new(run.clone(), ActorId(0), plan.dims, plan.weights)).unwrap();
    let meta = WeightsMeta {
        weights_version: WeightsVersion(1),
        representation_version: RepresentationVersion(1),
        layout_id: plan.weights.layout_id,
        latent_dim: plan.latent_dim as u32,
        b: 1.2,
    };
    learner.publish_weights(&meta, &values).unwrap();
    learner.publish_control(Phase::Policy, false, false).unwrap();
    learner.check_liveness().unwrap();
    let mut weights = None;
    for _ in 0..100 {
        actor.wait(Duration::from_millis(10)).unwrap();
        actor.try_recv_control().unwrap();
        if let Some(w) = actor.try_recv_weights().unwrap() {
            weights = Some(w);
            break;
        }
    }
    let weights = weights.expect("the snapshot arrives");
    let mut core = ActorCore::new(&plan).unwrap();
    let mode = TrainMode::Policy {
        snapshot: weights.values(),
        version: weights.version().into(),
    };
    // Warm-up: the first sends set up the connection.
    core.train_round(mode, &mut actor).unwrap();
    let drain = |learner: &mut LearnerEndpoint| {
        while learner.try_recv_chunk().unwrap().is_some() {}
        while learner.try_recv_report().unwrap().is_some() {}
    };
    drain(&mut learner);
    let (mut polling, mut sending) = (0, 0);
    let sent_before = actor.stats().chunks_sent + actor.stats().reports_sent;
    for _ in 0..10 {
        for _ in 0..20 {
            polling += allocations_in(|| {
                assert!(actor.try_recv_control().unwrap().is_none());
                assert!(actor.try_recv_weights().unwrap().is_none());
            });
            sending += allocations_in(|| core.train_round(mode, &mut actor).unwrap());
        }
        // The learner drains outside the counted part (it is another process in a run).
        drain(&mut learner);
    }
    let sent = actor.stats().chunks_sent + actor.stats().reports_sent - sent_before;
    let steps = 200 * 2 * plan.k as u64;
    assert!(core.stats().train_episodes >= 2, "{:?}", core.stats());
    assert_eq!(polling, 0, "{polling} allocations in 200 polls of control and weights");
    assert!(
        sending <= sent,
        "{sending} allocations for {sent} messages ({steps} env steps): more than iceoryx2's one per loan"
    );
    assert_eq!(learner.rejections().total(), 0);
    drop(weights);
    drop(actor);
    drop(learner);
    let prefix = names::file_prefix(&run);
    let left: Vec<String> = std::fs::read_dir("/dev/shm")
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().to_string())
        .filter(|name| name.contains(&prefix))
        .collect();
    assert!(left.is_empty(), "left in /dev/shm: {left:?}");
}
