//! The representation's training state (checkpoints): a round trip gives a bit-identical next
//! update, and a damaged, foreign or mismatched state is refused without changing anything.

use burn::tensor::Device;
use learner::batch::ChunkBatch;
use learner::repr::{Acr, AcrConfig, ChunkSampler, EnvDims, Identity, ReprError, Representation};
use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;

const OBS_DIM: usize = 3;
const ACT_DIM: usize = 2;
const K: usize = 4;

fn env() -> EnvDims {
    EnvDims { obs_dim: OBS_DIM, act_dim: ACT_DIM, act_low: vec![-1.0; ACT_DIM], act_high: vec![1.0; ACT_DIM] }
}

fn cfg() -> AcrConfig {
    AcrConfig {
        k: K,
        d_model: 16,
        d_ff: 32,
        model_hidden: 16,
        decoder_hidden: 16,
        batch_size: 16,
        pretrain_encoder_steps: 3,
        pretrain_decoder_steps: 3,
        range_batch_size: 32,
        ..AcrConfig::default()
    }
}

fn batch(n: usize, rng: &mut dyn RngCore) -> ChunkBatch {
    let mut b = ChunkBatch { n, k: K, obs_dim: OBS_DIM, act_dim: ACT_DIM, ..ChunkBatch::default() };
    for _ in 0..n {
        for _ in 0..OBS_DIM {
            b.s_t.push(rng.random_range(-1.0f32..1.0));
            b.s_tk.push(rng.random_range(-1.0f32..1.0));
        }
        for _ in 0..K * ACT_DIM {
            b.chunk.push(rng.random_range(-1.0f32..1.0));
        }
        b.reward_sum.push(rng.random_range(-1.0f32..1.0));
    }
    b
}

fn sampler() -> impl FnMut(usize, &mut dyn RngCore) -> Option<ChunkBatch> {
    |n: usize, rng: &mut dyn RngCore| Some(batch(n, rng))
}

fn probe(r: &dyn Representation) -> (Vec<f32>, Vec<f32>) {
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    let chunks: Vec<f32> = (0..8 * K * ACT_DIM).map(|_| rng.random_range(-1.0f32..1.0)).collect();
    let states: Vec<f32> = (0..8 * r.env().obs_dim).map(|_| rng.random_range(-1.0f32..1.0)).collect();
    let latents = r.encode(&states, &chunks, 8).unwrap();
    let decoded = r.decode(&states, &latents, 8).unwrap();
    (latents, decoded)
}

#[test]
fn acr_round_trip_gives_a_bit_identical_next_update() {
    let device = Device::flex();
    let mut original = Acr::new(cfg(), env(), &device, 1).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut s = sampler();
    let s: &mut ChunkSampler<'_> = &mut s;
    original.pretrain(s, &mut rng).unwrap();
    let bytes = original.state_to_bytes();

    // A fresh representation with another initialisation takes the saved state.
    let mut restored = Acr::new(cfg(), env(), &device, 2).unwrap();
    assert_ne!(probe(&restored), probe(&original));
    restored.load_state(&bytes).unwrap();
    assert_eq!(probe(&restored), probe(&original));
    assert_eq!(restored.range(), original.range());
    assert_eq!(restored.state_to_bytes(), bytes);

    // The next periodic update (Adam moments and step counts matter here) is bit-identical.
    let (mut rng_a, mut rng_b) = (rng.clone(), rng.clone());
    let ma = original.periodic_update(s, &mut rng_a).unwrap();
    let mb = restored.periodic_update(s, &mut rng_b).unwrap();
    assert_eq!(ma, mb);
    assert_eq!(probe(&restored), probe(&original));
    assert_eq!(restored.state_to_bytes(), original.state_to_bytes());
}

#[test]
fn damaged_foreign_and_mismatched_states_are_refused_and_change_nothing() {
    let device = Device::flex();
    let mut acr = Acr::new(cfg(), env(), &device, 1).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut s = sampler();
    acr.pretrain(&mut s, &mut rng).unwrap();
    let good = acr.state_to_bytes();
    let mut target = Acr::new(cfg(), env(), &device, 3).unwrap();
    let before = probe(&target);
    let message = |e: ReprError| e.to_string();

    let mut flipped = good.clone();
    flipped[good.len() / 2] ^= 0x40;
    assert!(message(target.load_state(&flipped).unwrap_err()).contains("damaged: checksum mismatch"));
    assert!(message(target.load_state(&good[..good.len() - 100]).unwrap_err()).contains("damaged: truncated"));
    let identity = Identity::new(env()).unwrap().state_to_bytes();
    assert!(message(target.load_state(&identity).unwrap_err()).contains("magic"));
    assert!(message(target.load_state(b"not a state at all").unwrap_err()).contains("magic"));

    // Another format version (the previous one): refused by its number.
    let mut other_version = good.clone();
    other_version[8..12].copy_from_slice(&2u32.to_le_bytes());
    let e = message(target.load_state(&other_version).unwrap_err());
    assert!(e.contains("format version 2 is no longer read; this build reads version 3"), "{e}");

    // Another config, another env.
    let mut wider = Acr::new(AcrConfig { d_model: 32, ..cfg() }, env(), &device, 1).unwrap();
    assert!(message(wider.load_state(&good).unwrap_err()).contains("config"));
    let other_env = EnvDims { obs_dim: OBS_DIM + 1, ..env() };
    let mut elsewhere = Acr::new(cfg(), other_env, &device, 1).unwrap();
    assert!(message(elsewhere.load_state(&good).unwrap_err()).contains("env"));

    assert_eq!(probe(&target), before, "a refused state changed the representation");
}

#[test]
fn identity_state_checks_the_env() {
    let id = Identity::new(env()).unwrap();
    let bytes = id.state_to_bytes();
    let mut again = Identity::new(env()).unwrap();
    again.load_state(&bytes).unwrap();
    let mut other = Identity::new(EnvDims { act_high: vec![2.0; ACT_DIM], ..env() }).unwrap();
    assert!(other.load_state(&bytes).unwrap_err().to_string().contains("env"));
    // The raw-chunk identity has a kind of its own, and holds its k.
    let chunks = Identity::over_chunks(env(), 4).unwrap().state_to_bytes();
    let e = again.load_state(&chunks).unwrap_err().to_string();
    assert!(e.contains("not an identity representation state"), "{e}");
    Identity::over_chunks(env(), 4).unwrap().load_state(&chunks).unwrap();
    let e = Identity::over_chunks(env(), 2).unwrap().load_state(&chunks).unwrap_err().to_string();
    assert!(e.contains("k: expected 2, found 4"), "{e}");
}
