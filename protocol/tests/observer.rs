//! The bridge's two helpers over real iceoryx2 services: a `RunObserver` reads what the learner
//! publishes (each snapshot and control once, newest first, refusing another layout) without
//! being an actor, and an `ActorIdHold` keeps a hand-started actor off its id.

use std::time::{Duration, Instant};

use protocol::observer::{ActorIdHold, RunObserver};
use protocol::*;

const DIMS: Dims = Dims { obs_dim: 3, act_dim: 2, latent_dim: 2, k: 2 };

fn meta(version: u64, layout: u64) -> WeightsMeta {
    WeightsMeta {
        weights_version: WeightsVersion(version),
        representation_version: RepresentationVersion(1),
        layout_id: LayoutId(layout),
        latent_dim: DIMS.latent_dim,
        b: 1.0,
    }
}

#[test]
fn an_observer_sees_the_learners_weights_and_control_and_is_no_actor() {
    let run = RunId::unique("observer");
    let mut learner = LearnerEndpoint::create(LearnerConfig::new(run.clone(), DIMS)).unwrap();
    let spec = WeightsSpec { layout_id: LayoutId(7), len: 5 };
    let mut observer = RunObserver::open(run.clone(), spec, DIMS.latent_dim).unwrap();

    learner.publish_weights(&meta(1, 7), &[1.0, 2.0, 3.0, 4.0, 5.0]).unwrap();
    learner.publish_control(Phase::Policy, false, false).unwrap();
    let deadline = Instant::now() + Duration::from_secs(5);
    let (mut weights, mut control) = (None, None);
    while (weights.is_none() || control.is_none()) && Instant::now() < deadline {
        learner.wait(Duration::from_millis(10)).unwrap(); // hands history to new subscribers
        observer.wait(Duration::from_millis(10)).unwrap();
        if let Some(w) = observer.try_recv_weights().unwrap() {
            weights = Some((*w.header(), w.values().to_vec()));
        }
        if let Some(c) = observer.try_recv_control().unwrap() {
            control = Some(c);
        }
    }
    let (header, values) = weights.expect("the snapshot reached the observer");
    assert_eq!((header.weights_version, values), (1, vec![1.0, 2.0, 3.0, 4.0, 5.0]));
    let control = control.expect("the control reached the observer");
    assert_eq!((control.phase, control.seq), (1, 1));
    // Nothing twice.
    assert!(observer.try_recv_weights().unwrap().is_none());
    assert!(observer.try_recv_control().unwrap().is_none());

    // A snapshot of another layout is refused and counted; the next good one comes through.
    learner.publish_weights(&meta(2, 99), &[0.0; 5]).unwrap();
    learner.publish_weights(&meta(3, 7), &[9.0; 5]).unwrap();
    let mut got = None;
    let deadline = Instant::now() + Duration::from_secs(5);
    while got.is_none() && Instant::now() < deadline {
        observer.wait(Duration::from_millis(10)).unwrap();
        got = observer.try_recv_weights().unwrap().map(|w| w.header().weights_version);
    }
    assert_eq!(got, Some(3));

    // The learner never counts the observer as an actor.
    learner.check_liveness().unwrap();
    assert!(learner.alive_actors().is_empty());
    let (actors, learner_alive) = observer.scan().unwrap();
    assert!(actors.is_empty() && learner_alive);
}

#[test]
fn a_held_id_is_not_handed_to_a_hand_started_actor() {
    let run = RunId::unique("idhold");
    let _learner = LearnerEndpoint::create(LearnerConfig::new(run.clone(), DIMS)).unwrap();
    let hold0 = ActorIdHold::new(&run, ActorId(0)).unwrap();
    let _hold1 = ActorIdHold::new(&run, ActorId(1)).unwrap();
    assert_eq!(actor::free_actor_id(&run).unwrap(), ActorId(2));
    let spec = WeightsSpec { layout_id: LayoutId(1), len: 4 };
    let err = ActorEndpoint::connect(ActorConfig::new(run.clone(), ActorId(1), DIMS, spec)).err().unwrap();
    assert!(err.to_string().contains("actor id 1 is taken"), "{err}");
    drop(hold0);
    assert_eq!(actor::free_actor_id(&run).unwrap(), ActorId(0));
}
