//! DynE on a synthetic chunk MDP whose effect is known: a point in the plane moved by the sum
//! of the chunk's actions. What its pre-training must give (docs/dyne.md): whitened latents
//! (zero mean, unit spread over the data), `b` the largest of their magnitudes, latents that
//! follow the chunk's effect, a decoder that inverts the encoder where the data lie, the
//! actors' SeLU forward of the exported decoder equal to its own, and a state that restores
//! exactly. Small widths and step counts keep this to seconds.

use burn::tensor::Device;
use learner::batch::ChunkBatch;
use learner::repr::{Dyne, DyneConfig, EnvDims, Representation};
use protocol::snapshot::{Activation, DecoderLayout, ForwardScratch, Snapshot};
use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;

const K: usize = 4;
const ACT_DIM: usize = 2;
const OBS_DIM: usize = 3;

/// `s_t` for `n` chunks: DynE's encoder and decoder read no state, so any will do.
fn states(n: usize) -> Vec<f32> {
    vec![0.0; n * OBS_DIM]
}

fn env() -> EnvDims {
    EnvDims { obs_dim: OBS_DIM, act_dim: ACT_DIM, act_low: vec![-1.0; ACT_DIM], act_high: vec![1.0; ACT_DIM] }
}

fn chunk(rng: &mut dyn RngCore) -> Vec<f32> {
    (0..K * ACT_DIM).map(|_| rng.random_range(-1.0f32..1.0)).collect()
}

/// `s_{t+k} = s_t + 0.25 · (Σ a_x, Σ a_y, 0)`: the third state dimension never moves (a zero
/// spread, whitened with std 1).
fn effect(s: &[f32], c: &[f32]) -> Vec<f32> {
    let (mut x, mut y) = (s[0], s[1]);
    for a in c.chunks(ACT_DIM) {
        x += 0.25 * a[0];
        y += 0.25 * a[1];
    }
    vec![x, y, s[2]]
}

fn sample(n: usize, rng: &mut dyn RngCore) -> ChunkBatch {
    let mut b = ChunkBatch { n, k: K, obs_dim: OBS_DIM, act_dim: ACT_DIM, ..ChunkBatch::default() };
    for _ in 0..n {
        let s = [rng.random_range(-1.0f32..1.0), rng.random_range(-1.0f32..1.0), 0.5];
        let c = chunk(rng);
        b.s_tk.extend(effect(&s, &c));
        b.s_t.extend_from_slice(&s);
        b.chunk.extend(c);
        b.reward_sum.push(0.0);
    }
    b
}

fn cfg() -> DyneConfig {
    DyneConfig {
        hidden: 64,
        vae_steps: 1500,
        vae_lr: 1e-3,
        batch_size: 64,
        stat_samples: 2000,
        marginal_batches: 30,
        decoder_steps: 1500,
        decoder_lr: 1e-3,
        ..DyneConfig::default()
    }
}

fn pretrained(seed: u64) -> (Dyne, ChaCha8Rng) {
    pretrained_with(cfg(), seed)
}

fn pretrained_with(cfg: DyneConfig, seed: u64) -> (Dyne, ChaCha8Rng) {
    let mut dyne = Dyne::new(cfg, K, env(), &Device::flex(), seed).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut sampler = |n: usize, rng: &mut dyn RngCore| Some(sample(n, rng));
    let report = dyne.pretrain(&mut sampler, &mut rng).unwrap();
    assert_eq!((report.encoder_steps, report.decoder_steps), (1500, 1500));
    let (first, last) = (report.first.transition_loss.unwrap(), report.last.transition_loss.unwrap());
    assert!(last < 0.5 * first, "the forward model learnt: prediction loss {first} → {last}");
    let (first, last) = (report.first.decoder_loss.unwrap(), report.last.decoder_loss.unwrap());
    assert!(last < first, "the decoder learnt: {first} → {last}");
    (dyne, rng)
}

#[test]
fn pretraining_whitens_the_latent_bounds_it_and_follows_the_effect() {
    let (dyne, mut rng) = pretrained(3);
    let n = 2000;
    let batch = sample(n, &mut rng);
    let z = dyne.encode(&states(n), &batch.chunk, n).unwrap();
    for d in 0..ACT_DIM {
        let col: Vec<f32> = z.iter().skip(d).step_by(ACT_DIM).copied().collect();
        let mean = col.iter().sum::<f32>() / n as f32;
        let std = (col.iter().map(|v| (v - mean).powi(2)).sum::<f32>() / (n - 1) as f32).sqrt();
        assert!(mean.abs() < 0.15 && (0.8..1.25).contains(&std), "dimension {d}: mean {mean}, std {std}");
    }
    // The range is DynE's: μ = 0, σ = 1, b = max_embedding, around the tail of a unit spread.
    let range = dyne.range();
    assert_eq!((range.mu.clone(), range.sigma.clone()), (vec![0.0; ACT_DIM], vec![1.0; ACT_DIM]));
    assert!((1.5..10.0).contains(&range.b), "b = {}", range.b);

    // Latent distances follow effect distances (the sum of the actions), not the order.
    let (mut dz, mut de) = (Vec::new(), Vec::new());
    for i in 0..300 {
        let (a, b) = (&batch.chunk[i * K * ACT_DIM..][..K * ACT_DIM], &batch.chunk[(i + 1) * K * ACT_DIM..][..K * ACT_DIM]);
        let sum = |c: &[f32], d: usize| c.iter().skip(d).step_by(ACT_DIM).sum::<f32>();
        de.push(((sum(a, 0) - sum(b, 0)).powi(2) + (sum(a, 1) - sum(b, 1)).powi(2)).sqrt());
        let (za, zb) = (&z[i * ACT_DIM..][..ACT_DIM], &z[(i + 1) * ACT_DIM..][..ACT_DIM]);
        dz.push(za.iter().zip(zb).map(|(x, y)| (x - y).powi(2)).sum::<f32>().sqrt());
    }
    let corr = pearson(&dz, &de);
    assert!(corr > 0.7, "latent distance against effect distance: r = {corr}");
}

#[test]
fn the_decoder_inverts_the_encoder_and_the_actors_decode_it_alike() {
    let (dyne, mut rng) = pretrained(5);
    let n = 400;
    let z = dyne.encode(&states(n), &sample(n, &mut rng).chunk, n).unwrap();
    let decoded = dyne.decode(&states(n), &z, n).unwrap();
    assert!(decoded.iter().all(|a| (-1.0..=1.0).contains(a)));
    let again = dyne.encode(&states(n), &decoded, n).unwrap();
    let rms = (z.iter().zip(&again).map(|(a, b)| (a - b).powi(2)).sum::<f32>() / z.len() as f32).sqrt();
    assert!(rms < 0.35, "E(D(z)) misses z by {rms} (the latent's std is 1)");

    // The snapshot's SeLU decoder, as the actors run it, decodes the same chunks.
    let layout = dyne.snapshot_layout(&protocol::snapshot::PolicyLayout::deterministic(&[8, 8]));
    assert_eq!(layout.decoder, DecoderLayout::mlp(&[64, 64], Activation::Selu));
    assert!(layout.decoder_mlp().unwrap().hidden.iter().all(|h| h.activation == Activation::Selu));
    let mut values = vec![0.0f32; layout.len()];
    dyne.export_into(&layout, &mut values).unwrap();
    let snap = Snapshot::new(&layout, &values).unwrap();
    assert_eq!(snap.b(), dyne.range().b);
    let mut scratch = ForwardScratch::new(&layout, n);
    let mut latent = z.clone();
    snap.latent_from_z(&mut latent); // μ = 0, σ = 1: unchanged
    assert_eq!(latent, z);
    let mut chunks = vec![0.0f32; n * K * ACT_DIM];
    snap.decode(&[], &latent, n, &mut scratch, &mut chunks).unwrap();
    let worst = chunks.iter().zip(&decoded).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
    assert!(worst < 1e-5, "the actors' forward differs from the learner's by {worst}");
}

#[test]
fn a_saved_state_restores_exactly_and_a_foreign_one_is_refused() {
    let (dyne, mut rng) = pretrained(7);
    let bytes = dyne.state_to_bytes();
    let mut fresh = Dyne::new(cfg(), K, env(), &Device::flex(), 99).unwrap();
    let probe = sample(50, &mut rng).chunk;
    assert_ne!(fresh.encode(&states(50), &probe, 50).unwrap(), dyne.encode(&states(50), &probe, 50).unwrap());
    fresh.load_state(&bytes).unwrap();
    assert_eq!(fresh.encode(&states(50), &probe, 50).unwrap(), dyne.encode(&states(50), &probe, 50).unwrap());
    let z = dyne.encode(&states(50), &probe, 50).unwrap();
    assert_eq!(fresh.decode(&states(50), &z, 50).unwrap(), dyne.decode(&states(50), &z, 50).unwrap());
    assert_eq!(fresh.range(), dyne.range());

    // Another config, a damaged state: refused, and nothing changed.
    let mut other = Dyne::new(DyneConfig { kl: 1e-3, ..cfg() }, K, env(), &Device::flex(), 1).unwrap();
    let before = other.encode(&states(50), &probe, 50).unwrap();
    let err = other.load_state(&bytes).unwrap_err().to_string();
    assert!(err.contains("config"), "{err}");
    let mut damaged = bytes.clone();
    let mid = damaged.len() / 2;
    damaged[mid] ^= 0x55;
    assert!(other.load_state(&damaged).is_err());
    assert_eq!(other.encode(&states(50), &probe, 50).unwrap(), before);
}

/// With `model_state` the forward model reads `s_t` as well; it learns as the latent-only one
/// does here (the effect does not depend on the state), and its state restores exactly.
#[test]
fn the_forward_model_may_read_the_state() {
    let with_state = DyneConfig { model_state: true, ..cfg() };
    let (dyne, mut rng) = pretrained_with(with_state.clone(), 11);
    let mut fresh = Dyne::new(with_state, K, env(), &Device::flex(), 12).unwrap();
    fresh.load_state(&dyne.state_to_bytes()).unwrap();
    let probe = sample(40, &mut rng).chunk;
    assert_eq!(fresh.encode(&states(40), &probe, 40).unwrap(), dyne.encode(&states(40), &probe, 40).unwrap());
    // A latent-only state does not fit a model that reads the state.
    let (plain, _) = pretrained(13);
    assert!(fresh.load_state(&plain.state_to_bytes()).is_err());
}

#[test]
fn bad_configs_are_refused_by_field() {
    let err = Dyne::new(DyneConfig { hidden: 0, ..cfg() }, K, env(), &Device::flex(), 0).err().unwrap().to_string();
    assert!(err.contains("dyne.hidden"), "{err}");
    let err = Dyne::new(cfg(), 0, env(), &Device::flex(), 0).err().unwrap().to_string();
    assert!(err.contains("acr.k"), "{err}");
}

fn pearson(x: &[f32], y: &[f32]) -> f32 {
    let n = x.len() as f32;
    let (mx, my) = (x.iter().sum::<f32>() / n, y.iter().sum::<f32>() / n);
    let cov: f32 = x.iter().zip(y).map(|(a, b)| (a - mx) * (b - my)).sum();
    let vx: f32 = x.iter().map(|a| (a - mx).powi(2)).sum();
    let vy: f32 = y.iter().map(|b| (b - my).powi(2)).sum();
    cov / (vx * vy).sqrt()
}
