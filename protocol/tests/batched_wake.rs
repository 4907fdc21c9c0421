//! Batched sends (`protocol::actor`, "Waking the learner once per batch"), with both endpoints
//! in this process over real iceoryx2 services: a batch of chunks and reports is announced by
//! one notification, a batch never grows past the learner's buffer unannounced, and everything
//! published arrives whole and in order.

use std::time::{Duration, Instant};

use protocol::*;

const DIMS: Dims = Dims {
    obs_dim: 3,
    act_dim: 2,
    latent_dim: 2,
    k: 2,
};

fn meta(env_idx: u32) -> ChunkMeta {
    ChunkMeta {
        env_idx,
        episode_id: EpisodeId(0),
        chunk_idx: 0,
        policy_version: PolicyVersion(1),
        k_executed: 2,
        flags: ChunkFlags::NONE,
    }
}

fn report(env_idx: u32) -> EpisodeReport {
    EpisodeReport {
        actor_id: ActorId(0),
        env_idx,
        episode_id: EpisodeId(env_idx as u64),
        policy_version: PolicyVersion(1),
        episode_return: 1.5,
        length: 100,
        evaluation: false,
    }
}

fn send_batched(actor: &mut ActorEndpoint, env_idx: u32) {
    let mut loan = actor.loan_chunk(meta(env_idx)).unwrap();
    loan.writer().payload_mut().fill(env_idx as f32);
    loan.send_batched().unwrap();
}

/// Receives chunks and reports until `chunks` and `reports` have arrived, returning the chunks'
/// env indices in order.
fn receive(learner: &mut LearnerEndpoint, chunks: usize, reports: usize) -> Vec<u32> {
    let deadline = Instant::now() + Duration::from_secs(10);
    let (mut envs, mut got_reports) = (Vec::new(), 0);
    while envs.len() < chunks || got_reports < reports {
        assert!(
            Instant::now() < deadline,
            "got {envs:?} and {got_reports} reports"
        );
        learner.wait(Duration::from_millis(20)).unwrap();
        while let Some(chunk) = learner.try_recv_chunk().unwrap() {
            let view = chunk.view();
            assert!(view.payload().iter().all(|&v| v == view.env_idx() as f32));
            envs.push(view.env_idx());
        }
        while learner.try_recv_report().unwrap().is_some() {
            got_reports += 1;
        }
    }
    envs
}

#[test]
fn a_batch_is_announced_once_and_never_outgrows_the_buffer_unannounced() {
    let run = RunId::unique("batched");
    let mut config = LearnerConfig::new(run.clone(), DIMS);
    config.chunk_buffer = 3;
    config.report_buffer = 2;
    let mut learner = LearnerEndpoint::create(config).unwrap();
    let spec = WeightsSpec {
        layout_id: LayoutId(1),
        len: 16,
    };
    let mut actor =
        ActorEndpoint::connect(ActorConfig::new(run.clone(), ActorId(0), DIMS, spec)).unwrap();
    // The learner's side opens its connection to the new publishers on a receive.
    assert!(learner.try_recv_chunk().unwrap().is_none());
    assert!(learner.try_recv_report().unwrap().is_none());

    // Two chunks and one report, then one notification for all three.
    let n0 = actor.stats().notifications;
    send_batched(&mut actor, 0);
    send_batched(&mut actor, 1);
    actor.send_report_batched(&report(0)).unwrap();
    assert_eq!(actor.stats().notifications, n0, "a batched send notified");
    actor.wake_learner().unwrap();
    assert_eq!(actor.stats().notifications, n0 + 1);
    actor.wake_learner().unwrap();
    assert_eq!(
        actor.stats().notifications,
        n0 + 1,
        "nothing left to announce"
    );
    assert_eq!(receive(&mut learner, 2, 1), [0, 1]);

    // Without wake_learner, the third unannounced chunk (the buffer's size) notifies, and so
    // does the second unannounced report.
    send_batched(&mut actor, 0);
    send_batched(&mut actor, 1);
    assert_eq!(actor.stats().notifications, n0 + 1);
    send_batched(&mut actor, 2);
    assert_eq!(actor.stats().notifications, n0 + 2);
    actor.send_report_batched(&report(1)).unwrap();
    assert_eq!(actor.stats().notifications, n0 + 2);
    actor.send_report_batched(&report(2)).unwrap();
    assert_eq!(actor.stats().notifications, n0 + 3);
    assert_eq!(receive(&mut learner, 3, 2), [0, 1, 2]);

    // Unbatched sends notify each time.
    let mut loan = actor.loan_chunk(meta(2)).unwrap();
    loan.writer().payload_mut().fill(2.0);
    loan.send().unwrap();
    actor.send_report(&report(3)).unwrap();
    assert_eq!(actor.stats().notifications, n0 + 5);
    assert_eq!(receive(&mut learner, 1, 1), [2]);
    assert_eq!(learner.rejections().total(), 0);
    assert_eq!(learner.stats().seq_gaps, 0);
}
