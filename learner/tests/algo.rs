//! The algorithm seam (`learner::algo`): TD3 through `Algorithm` is TD3's own update, reported
//! as named scalars and applied/refused parts; its state goes through bytes and a mismatched
//! one is refused without a change.

use learner::algo::{self, PolicyDims, Refusal, UpdateReport};
use learner::batch::TransitionBatch;
use learner::td3::{Td3Config, Td3State, update};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const DIMS: PolicyDims = PolicyDims { obs_dim: 3, latent_dim: 2, k: 4 };

/// The networks' hidden width (`policy.hidden`).
const HIDDEN: usize = 32;

fn config() -> Td3Config {
    Td3Config::default()
}

/// A batch of `n` random `(chunk, i)` samples with the sizes of [`DIMS`].
fn batch(n: usize, seed: u64) -> TransitionBatch {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut v = |len: usize| (0..len).map(|_| rng.random_range(-1.0f32..1.0)).collect::<Vec<_>>();
    TransitionBatch {
        n,
        obs_dim: 3,
        latent_dim: 2,
        k: 4,
        s_i: v(n * 3),
        z: v(n * 2),
        step: (0..n).map(|r| (r % 4) as f32).collect(),
        reward_sum: v(n),
        s_next: v(n * 3),
        discount: vec![0.97; n],
        s_t: v(n * 3),
        slot: Vec::new(),
    }
}

fn scalar(report: &UpdateReport, key: &str) -> Option<f32> {
    report.scalars.iter().find(|s| s.key == key).map(|s| s.value)
}

#[test]
fn td3_through_the_seam_is_td3s_own_update_with_its_values_named() {
    let mut direct = Td3State::new(config(), HIDDEN, DIMS, 1.5, 9).unwrap();
    let mut seam = algo::build(&config(), HIDDEN, DIMS, 1.5, 9).unwrap();
    assert_eq!(seam.name(), "td3");
    let mut report = UpdateReport::default();
    for u in 1..=4u64 {
        let b = batch(16, u);
        let m = update(&mut direct, &b).unwrap();
        seam.update(&mut b.clone(), &mut report).unwrap();
        assert_eq!(scalar(&report, "losses/qf_loss"), Some(m.critic_loss));
        assert_eq!(scalar(&report, "losses/qf1_values"), Some(m.q1_mean));
        assert_eq!(scalar(&report, "losses/actor_loss"), m.actor_loss);
        // The delayed actor: updates 2 and 4 move it.
        let actor = u % 2 == 0;
        assert_eq!(report.applied, if actor { vec!["critic steps", "actor steps"] } else { vec!["critic steps"] });
        assert!(report.counts() && report.refused.is_none());
        let names: Vec<_> = report.scalars.iter().map(|s| s.key).collect();
        assert!(names.contains(&"losses/qf_loss") && names.contains(&"losses/qf1_values"), "{names:?}");
    }
    assert_eq!(seam.n_updates(), 4);
    let len = direct.policy_flat().params.len();
    let mut exported = vec![0.0; len];
    seam.export_policy(&mut exported).unwrap();
    assert_eq!(exported, direct.policy_flat().params, "the seam's policy is the direct run's, bit for bit");
    assert!(seam.export_policy(&mut vec![0.0; len + 1]).is_err());
}

#[test]
fn every_step_actor_states_take_the_sampled_step_s_state() {
    let every = Td3Config { actor_states: learner::td3::ActorStates::EveryStep, ..config() };
    let mut seam = algo::build(&every, HIDDEN, DIMS, 1.0, 3).unwrap();
    let mut direct = Td3State::new(every, HIDDEN, DIMS, 1.0, 3).unwrap();
    let mut report = UpdateReport::default();
    for u in 1..=2 {
        let mut b = batch(16, 40 + u);
        let mut copied = b.clone();
        copied.s_t = copied.s_i.clone();
        let m = update(&mut direct, &copied).unwrap();
        seam.update(&mut b, &mut report).unwrap();
        assert_eq!(b.s_t, b.s_i);
        assert_eq!(scalar(&report, "losses/actor_loss"), m.actor_loss);
    }
}

#[test]
fn a_refused_critic_step_applies_nothing_and_names_its_part() {
    let mut seam = algo::build(&config(), HIDDEN, DIMS, 1.0, 1).unwrap();
    let mut report = UpdateReport::default();
    seam.update(&mut batch(16, 1), &mut report).unwrap();
    let mut bad = batch(16, 2);
    bad.reward_sum[3] = f32::NAN;
    seam.update(&mut bad, &mut report).unwrap();
    assert!(!report.counts(), "{report:?}");
    assert!(report.scalars.is_empty());
    assert_eq!(
        report.refused,
        Some(Refusal { part: "critic steps", why: "a non-finite critic loss".into() })
    );
    assert!(seam.poison("decoder").unwrap_err().to_string().contains("critic, actor"));
}

#[test]
fn the_state_goes_through_bytes_and_a_mismatched_one_changes_nothing() {
    let mut a = algo::build(&config(), HIDDEN, DIMS, 1.0, 5).unwrap();
    let mut report = UpdateReport::default();
    for u in 0..3 {
        a.update(&mut batch(16, u), &mut report).unwrap();
    }
    let bytes = a.state_to_bytes().unwrap();
    let mut b = algo::build(&config(), HIDDEN, DIMS, 1.0, 77).unwrap();
    b.load_state(&bytes).unwrap();
    assert_eq!(b.n_updates(), 3);
    let (mut ra, mut rb) = (UpdateReport::default(), UpdateReport::default());
    a.update(&mut batch(16, 9), &mut ra).unwrap();
    b.update(&mut batch(16, 9), &mut rb).unwrap();
    assert_eq!(ra, rb, "the restored state's next update is the original's");

    // Another config's state (wider networks) is refused by what differs, and changes nothing.
    let other = algo::build(&config(), 48, DIMS, 1.0, 5).unwrap().state_to_bytes().unwrap();
    let before = b.state_to_bytes().unwrap();
    let err = b.load_state(&other).unwrap_err().to_string();
    assert!(err.contains("config differs"), "{err}");
    assert_eq!(b.state_to_bytes().unwrap(), before);
    // So are damaged bytes.
    let mut damaged = bytes.clone();
    let at = damaged.len() / 2;
    damaged[at] ^= 0x40;
    assert!(b.load_state(&damaged).is_err());
    assert_eq!(b.state_to_bytes().unwrap(), before);
    // The critics go to the export with their input.
    let (tensors, input) = b.extra_tensors();
    assert_eq!(input, "obs,z,i/k");
    assert_eq!(tensors.len(), 12);
    assert_eq!(tensors[0].name, "critic1.0.weight");
    assert_eq!(tensors[0].shape, [DIMS.critic_in(), 32]);
}

/// DDPG through the seam: its own update, named as TD3's values are, the actor every update;
/// its state round-trips, and a TD3 state is refused by a DDPG run (and the other way) with
/// what differs, changing nothing.
#[test]
fn ddpg_through_the_seam_updates_every_step_and_refuses_a_td3_state() {
    use learner::algo::ddpg::{DdpgConfig, DdpgState};
    let ddpg = DdpgConfig::default();
    let mut direct = DdpgState::new(&ddpg, HIDDEN, DIMS, 1.5, 9).unwrap();
    let mut seam = algo::build(&ddpg, HIDDEN, DIMS, 1.5, 9).unwrap();
    assert_eq!(seam.name(), "ddpg");
    let mut report = UpdateReport::default();
    for u in 1..=3u64 {
        let b = batch(16, u);
        let m = direct.step(&b).unwrap();
        seam.update(&mut b.clone(), &mut report).unwrap();
        assert_eq!(scalar(&report, "losses/qf_loss"), Some(m.critic_loss));
        assert_eq!(scalar(&report, "losses/actor_loss"), m.actor_loss);
        assert_eq!(report.applied, vec!["critic steps", "actor steps"], "update {u}");
    }
    let bytes = seam.state_to_bytes().unwrap();
    let mut again = algo::build(&ddpg, HIDDEN, DIMS, 1.5, 1).unwrap();
    again.load_state(&bytes).unwrap();
    assert_eq!(again.state_to_bytes().unwrap(), bytes);
    let (tensors, _) = again.extra_tensors();
    assert_eq!(tensors.len(), 6, "one critic: three layers");

    let td3 = algo::build(&config(), HIDDEN, DIMS, 1.5, 9).unwrap().state_to_bytes().unwrap();
    let err = again.load_state(&td3).unwrap_err().to_string();
    assert!(err.contains("the DDPG state has 2 critics, this run's DDPG has 1"), "{err}");
    assert_eq!(again.state_to_bytes().unwrap(), bytes, "nothing changed");
    let mut td3_run = algo::build(&config(), HIDDEN, DIMS, 1.5, 9).unwrap();
    let err = td3_run.load_state(&bytes).unwrap_err().to_string();
    assert!(err.contains("the TD3 state has 1 critics, this run's TD3 has 2"), "{err}");
    // The divergence guard's part names hold for DDPG: a poisoned actor is refused at its
    // next step and named, the critic's step standing.
    again.poison("actor").unwrap();
    assert_eq!(again.non_finite_part(), Some("the policy"));
    again.update(&mut batch(16, 8), &mut report).unwrap();
    assert_eq!(report.applied, vec!["critic steps"]);
    assert_eq!(report.refused.as_ref().map(|r| r.part), Some("actor steps"), "{report:?}");
}
