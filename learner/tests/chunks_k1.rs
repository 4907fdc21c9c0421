//! The chunk pathway's sanity test (issue 33): `run.representation = "chunks"` with `acr.k = 1`
//! is plain TD3 (`identity`). With one seed, the two runs' parts are the same: the sizes, the
//! weights layout the actors decode with, the latents their random start-up steps are given,
//! the initial networks, and every TD3 update over identically filled buffers, down to the
//! bits of the published snapshot. Anything on the chunk path that branched on the kind, or
//! on `k`, where it should not, shows here.

use learner::batch::TransitionBatch;
use learner::config::LearnerConfig;
use learner::replay::{ChunkRecord, ChunkReplay, ReplayDims};
use learner::repr::{self, AcrConfig, EnvDims, RepresentationKind};
use learner::service::trainer::{Trainer, replay_dims, snapshot_values};
use learner::td3::{Td3Config, Td3Dims, Td3State, update};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::Path;

fn config(representation: &str) -> LearnerConfig {
    let text = format!(
        "[run]\nname = \"k1\"\nenv = \"reacher-vertical\"\nseed = 7\nrepresentation = \"{representation}\"\n[acr]\nk = 1\n[policy]\nhidden = 32\n[replay]\nbatch_size = 16\n"
    );
    LearnerConfig::from_toml(&text, &[], Path::new("k1.toml")).expect("a valid config")
}

#[test]
fn chunks_of_one_action_resolve_to_the_identity_runs_sizes_and_layout() {
    let (identity, chunks) = (config("identity"), config("chunks"));
    let env = identity.env_spec().unwrap();
    assert_eq!(replay_dims(&identity, &env).unwrap(), replay_dims(&chunks, &env).unwrap());
    let (a, b) = (Trainer::new(identity, env.clone()).unwrap(), Trainer::new(chunks, env).unwrap());
    assert_eq!((a.k(), a.latent_dim()), (1, 2));
    assert_eq!((b.k(), b.latent_dim()), (a.k(), a.latent_dim()));
    assert_eq!(a.layout(), b.layout());
    assert_eq!(a.layout().layout_id(), b.layout().layout_id(), "the actors would decode differently");
}

#[test]
fn chunks_of_one_action_train_exactly_as_plain_td3() {
    let env = config("identity").env_spec().unwrap();
    let dims = EnvDims { obs_dim: env.obs_dim, act_dim: env.act_dim, act_low: env.act_low.clone(), act_high: env.act_high.clone() };
    let acr = AcrConfig { k: 1, ..AcrConfig::default() };
    let sections = repr::Sections { acr, ..Default::default() };
    let identity = repr::build(RepresentationKind::Identity, &sections, dims.clone(), 11).unwrap();
    let chunks = repr::build(RepresentationKind::Chunks, &sections, dims.clone(), 11).unwrap();
    assert_eq!((chunks.k(), chunks.latent_dim()), (identity.k(), identity.latent_dim()));
    assert_eq!(chunks.range(), identity.range());
    assert_eq!(chunks.decoder_layout(), identity.decoder_layout());
    assert_eq!(chunks.learns_online(), identity.learns_online());

    let (obs_dim, act_dim) = (env.obs_dim, env.act_dim);
    let replay = ReplayDims { k: 1, obs_dim, act_dim, latent_dim: act_dim };
    let mut buffers = [ChunkReplay::new(replay, 500).unwrap(), ChunkReplay::new(replay, 500).unwrap()];
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for step in 0..400 {
        let states: Vec<f32> = (0..2 * obs_dim).map(|_| rng.random_range(-1.0..1.0)).collect();
        let action: Vec<f32> = (0..act_dim).map(|d| rng.random_range(env.act_low[d]..env.act_high[d])).collect();
        let rewards = [rng.random_range(-1.0f32..0.0)];
        // Random start-up steps first (their latent from the representation), then "policy"
        // steps whose z is the standardised action.
        let (mut za, mut zb) = (vec![0.0; act_dim], vec![0.0; act_dim]);
        assert!(identity.random_chunk_latent(&action, &mut za));
        assert!(chunks.random_chunk_latent(&action, &mut zb));
        assert_eq!(za, zb, "a random step's latent at step {step}");
        let decoded = [identity.decode(&states[..obs_dim], &za, 1).unwrap(), chunks.decode(&states[..obs_dim], &zb, 1).unwrap()];
        assert_eq!(decoded[0], decoded[1], "decoding at step {step}");
        assert_eq!(identity.encode(&states[..obs_dim], &action, 1).unwrap(), chunks.encode(&states[..obs_dim], &action, 1).unwrap());
        for (buffer, z) in buffers.iter_mut().zip([&za, &zb]) {
            buffer
                .push(ChunkRecord {
                    states: &states,
                    z,
                    chunk: &action,
                    rewards: &rewards,
                    terminated: false,
                    truncated: step % 50 == 49,
                    policy_version: 0,
                })
                .unwrap();
        }
    }

    let td3 = Td3Config::default();
    let td3_dims = Td3Dims { obs_dim, latent_dim: act_dim, k: 1 };
    let mut states = [
        Td3State::new(td3.clone(), 32, td3_dims, identity.range().b, 5).unwrap(),
        Td3State::new(td3.clone(), 32, td3_dims, chunks.range().b, 5).unwrap(),
    ];
    let layout = identity.snapshot_layout(&protocol::snapshot::PolicyLayout::deterministic(&[32, 32]));
    assert_eq!(layout, chunks.snapshot_layout(&protocol::snapshot::PolicyLayout::deterministic(&[32, 32])));
    let mut rngs = [ChaCha8Rng::seed_from_u64(9), ChaCha8Rng::seed_from_u64(9)];
    let mut batches = [TransitionBatch::default(), TransitionBatch::default()];
    for u in 0..60 {
        let mut metrics = Vec::new();
        for i in 0..2 {
            buffers[i].sample_transitions(16, td3.gamma, &mut rngs[i], &mut batches[i]).unwrap();
            metrics.push(update(&mut states[i], &batches[i]).unwrap());
        }
        assert_eq!(batches[0], batches[1], "the sampled batch of update {u}");
        assert_eq!(metrics[0], metrics[1], "update {u}");
    }
    let published = [
        snapshot_values(identity.as_ref(), &states[0], &layout).unwrap(),
        snapshot_values(chunks.as_ref(), &states[1], &layout).unwrap(),
    ];
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&published[0]), bits(&published[1]), "the published weights after 60 updates");
    for m in 0..2 {
        assert_eq!(bits(&states[0].critic_flat(m).params), bits(&states[1].critic_flat(m).params), "critic {m}");
    }
}
