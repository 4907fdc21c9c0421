//! Actor ids are unique in a run: with both endpoints in this process over real iceoryx2
//! services, a second actor that asks for a live actor's id is refused naming it, the free id
//! is the lowest one no live actor has, of actors asking for one id in the same instant exactly
//! one keeps it, and the description a learner publishes reaches an
//! actor that comes later.

use std::time::Duration;

use protocol::describe::{RunDescription, read_run_description};
use protocol::snapshot::NoiseUnit;
use protocol::*;

const DIMS: Dims = Dims { obs_dim: 3, act_dim: 2, latent_dim: 2, k: 2 };

fn description() -> RunDescription {
    let layout = protocol::snapshot::SnapshotLayout {
        obs_dim: 3,
        act_dim: 2,
        k: 2,
        latent_dim: 2,
        policy: protocol::snapshot::PolicyLayout::deterministic(&[8, 8]),
        decoder: protocol::snapshot::DecoderLayout::mlp(&[6], protocol::snapshot::Activation::Relu),
    };
    RunDescription {
        expl_noise: 0.2,
        expl_noise_unit: NoiseUnit::One,
        random_scale_min: 0.5,
        seed: 4,
        connect_timeout_s: 3.0,
        ..RunDescription::new("reacher-vertical", &layout)
    }
}

#[test]
fn a_taken_actor_id_is_refused_and_the_free_one_is_the_lowest() {
    let run = RunId::unique("actorids");
    let mut config = LearnerConfig::new(run.clone(), DIMS);
    config.description = Some(description().to_bytes());
    let mut learner = LearnerEndpoint::create(config).unwrap();
    let spec = WeightsSpec { layout_id: LayoutId(1), len: 16 };
    let connect = |id: u32| {
        let mut c = ActorConfig::new(run.clone(), ActorId(id), DIMS, spec);
        c.connect_timeout = Duration::from_secs(5);
        ActorEndpoint::connect(c)
    };

    assert_eq!(actor::free_actor_id(&run).unwrap(), ActorId(0));
    let _zero = connect(0).unwrap();
    let _two = connect(2).unwrap();
    assert_eq!(actor::free_actor_id(&run).unwrap(), ActorId(1));
    let err = connect(0).err().expect("a second actor 0 is refused").to_string();
    assert!(err.contains("actor id 0 is taken in run"), "{err}");
    let _one = connect(1).unwrap();
    assert_eq!(actor::free_actor_id(&run).unwrap(), ActorId(3));

    // The description, published when the learner was created, reaches a later reader whole
    // (the learner hands it to new subscribers while it waits, as its ingest thread does).
    let reader = {
        let run = run.clone();
        std::thread::spawn(move || read_run_description(&run, Duration::from_secs(10)))
    };
    while !reader.is_finished() {
        learner.wait(Duration::from_millis(20)).unwrap();
    }
    assert_eq!(reader.join().unwrap().unwrap(), description());
}

#[test]
fn a_damaged_or_foreign_description_is_refused() {
    let mut d = description();
    d.layout_id ^= 1;
    assert!(RunDescription::from_bytes(&d.to_bytes()).unwrap_err().contains("does not match its layout"));
    let mut d = description();
    d.protocol_version += 1;
    assert!(RunDescription::from_bytes(&d.to_bytes()).unwrap_err().contains("build both from one checkout"));
    assert!(RunDescription::from_bytes(b"{").unwrap_err().contains("unreadable run description"));
}

#[test]
fn of_actors_that_ask_for_one_id_in_the_same_instant_exactly_one_keeps_it() {
    let run = RunId::unique("actorrace");
    let mut config = LearnerConfig::new(run.clone(), DIMS);
    config.description = Some(description().to_bytes());
    let _learner = LearnerEndpoint::create(config).unwrap();
    let spec = WeightsSpec { layout_id: LayoutId(1), len: 16 };
    for round in 0..5 {
        let n = 6;
        let start = std::sync::Arc::new(std::sync::Barrier::new(n));
        let done = std::sync::Arc::new(std::sync::Barrier::new(n));
        let threads: Vec<_> = (0..n)
            .map(|_| {
                let (run, start, done) = (run.clone(), start.clone(), done.clone());
                std::thread::spawn(move || {
                    let mut c = ActorConfig::new(run, ActorId(7), DIMS, spec);
                    c.connect_timeout = Duration::from_secs(5);
                    start.wait();
                    let endpoint = ActorEndpoint::connect(c);
                    let outcome = match &endpoint {
                        Ok(_) => Ok(()),
                        Err(e) => Err(e.to_string()),
                    };
                    // Every endpoint stays up until all have tried.
                    done.wait();
                    drop(endpoint);
                    outcome
                })
            })
            .collect();
        let outcomes: Vec<Result<(), String>> = threads.into_iter().map(|t| t.join().unwrap()).collect();
        let kept = outcomes.iter().filter(|o| o.is_ok()).count();
        assert_eq!(kept, 1, "round {round}: {outcomes:?}");
        for e in outcomes.iter().filter_map(|o| o.as_ref().err()) {
            assert!(e.contains("actor id 7 is taken in run"), "round {round}: {e}");
        }
    }
}
