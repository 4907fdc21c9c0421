//! ACR on a synthetic chunk MDP where many chunks have the same effect: a point in the plane
//! whose position after the chunk depends only on the *sum* of the chunk's actions, with the
//! reward on the final position. Any reordering of a chunk's actions has exactly the same
//! effect, so the bisimulation metric puts it at distance 0; an independent chunk usually has
//! a different effect.
//!
//! Small widths and step counts (the issue allows it) keep this file to seconds.

use burn::tensor::Device;
use learner::batch::ChunkBatch;
use learner::repr::{
    Acr, AcrConfig, ChunkSampler, EncoderKind, EnvDims, LatentRange, RangeSource, RangeUpdate,
    Representation,
};
use rand::seq::SliceRandom;
use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;

const K: usize = 4;
const ACT_DIM: usize = 2;
const OBS_DIM: usize = 2;
/// `s_{t+k} = s_t + STEP · Σ_i a_{t+i}`.
const STEP: f32 = 0.25;
const GAMMA: f32 = 0.99;
/// States averaged over for the true metric.
const STATES: usize = 64;

fn env() -> EnvDims {
    EnvDims {
        obs_dim: OBS_DIM,
        act_dim: ACT_DIM,
        act_low: vec![-1.0; ACT_DIM],
        act_high: vec![1.0; ACT_DIM],
    }
}

/// The effect of `chunk` from `s`: `(s_{t+k}, R)`, with `R = −‖s_{t+k}‖` (reward on the final
/// position only).
fn effect(s: &[f32], chunk: &[f32]) -> ([f32; 2], f32) {
    let mut next = [s[0], s[1]];
    for a in chunk.chunks(ACT_DIM) {
        next[0] += STEP * a[0];
        next[1] += STEP * a[1];
    }
    let r = -(next[0] * next[0] + next[1] * next[1]).sqrt();
    (next, r)
}

fn random_chunk(rng: &mut dyn RngCore) -> Vec<f32> {
    (0..K * ACT_DIM).map(|_| rng.random_range(-1.0f32..1.0)).collect()
}

/// A uniform random policy's chunks in the sum MDP (what `D_r` holds).
fn sample(n: usize, rng: &mut dyn RngCore) -> ChunkBatch {
    let mut b = ChunkBatch {
        n,
        k: K,
        obs_dim: OBS_DIM,
        act_dim: ACT_DIM,
        ..ChunkBatch::default()
    };
    for _ in 0..n {
        let s = [rng.random_range(-1.0f32..1.0), rng.random_range(-1.0f32..1.0)];
        let c = random_chunk(rng);
        let (next, r) = effect(&s, &c);
        b.s_t.extend_from_slice(&s);
        b.chunk.extend_from_slice(&c);
        b.reward_sum.push(r);
        b.s_tk.extend_from_slice(&next);
    }
    b
}

/// The same actions in another order: the same sum, hence the same effect.
fn reordered(chunk: &[f32], rng: &mut dyn RngCore) -> Vec<f32> {
    let mut order: Vec<usize> = (0..K).collect();
    while order.iter().enumerate().all(|(i, &o)| i == o) {
        order.shuffle(rng);
    }
    order
        .iter()
        .flat_map(|&i| chunk[i * ACT_DIM..(i + 1) * ACT_DIM].iter().copied())
        .collect()
}

fn test_cfg() -> AcrConfig {
    AcrConfig {
        k: K,
        d_model: 32,
        d_ff: 64,
        model_hidden: 64,
        decoder_hidden: 64,
        encoder_lr: 1e-3,
        model_lr: 1e-3,
        decoder_lr: 1e-3,
        pretrain_encoder_steps: 2000,
        pretrain_decoder_steps: 1500,
        range_batch_size: 2000,
        ..AcrConfig::default()
    }
}

fn l1(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).sum()
}

fn pearson(x: &[f32], y: &[f32]) -> f32 {
    let n = x.len() as f32;
    let (mx, my) = (x.iter().sum::<f32>() / n, y.iter().sum::<f32>() / n);
    let cov: f32 = x.iter().zip(y).map(|(a, b)| (a - mx) * (b - my)).sum();
    let vx: f32 = x.iter().map(|a| (a - mx).powi(2)).sum();
    let vy: f32 = y.iter().map(|b| (b - my).powi(2)).sum();
    cov / (vx.sqrt() * vy.sqrt())
}

fn encode_one(acr: &Acr, chunk: &[f32]) -> Vec<f32> {
    acr.encode_chunks(chunk, 1).unwrap()
}

#[test]
fn pretrained_acr_groups_equal_effect_chunks_and_inverts_on_held_out_latents() {
    let mut acr = Acr::new(test_cfg(), env(), &Device::flex(), 11).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    let mut sampler = |n: usize, rng: &mut dyn RngCore| Some(sample(n, rng));
    let report = acr.pretrain(&mut sampler, &mut rng).unwrap();
    let (first, last) = (report.first.encoder_loss.unwrap(), report.last.encoder_loss.unwrap());
    let (tf, tl) = (report.first.transition_loss.unwrap(), report.last.transition_loss.unwrap());
    println!("encoder loss {first:.4} → {last:.4}; transition loss {tf:.4} → {tl:.4}");
    // Predicting s_(t+k) = s_t leaves the chunk's effect, E‖0.25·Σa‖² = 2 · 0.0625 · 4/3 = 0.167.
    assert!(tl < 0.6 * 0.167, "P̂ must learn most of the chunk's effect: {tf} → {tl}");
    assert!(last < first, "encoder loss must fall: {first} → {last}");

    // Held-out chunks (a fresh rng stream): equal-effect pairs against independent pairs.
    let mut held = ChaCha8Rng::seed_from_u64(7);
    let n_pairs = 300;
    let (mut same, mut diff, mut latent_d, mut true_d) = (0.0, 0.0, Vec::new(), Vec::new());
    let mut pairs_i = sample(n_pairs, &mut held);
    let mut pairs_j = Vec::new();
    for row in 0..n_pairs {
        let c = pairs_i.chunk[row * K * ACT_DIM..(row + 1) * K * ACT_DIM].to_vec();
        let c_same = reordered(&c, &mut held);
        let c_other = random_chunk(&mut held);
        let (z, z_same, z_other) = (
            encode_one(&acr, &c),
            encode_one(&acr, &c_same),
            encode_one(&acr, &c_other),
        );
        same += l1(&z, &z_same);
        let d_other = l1(&z, &z_other);
        diff += d_other;
        pairs_j.extend_from_slice(&c_other);
        // The true metric of Eq. 1 (deterministic P: W2 = Euclidean), averaged over states: a
        // latent distance that does not see s_t can at best match E_s[d(c_i, c_j | s)].
        let mut d = 0.0;
        for _ in 0..STATES {
            let s = [held.random_range(-1.0f32..1.0), held.random_range(-1.0f32..1.0)];
            let ((p_i, r_i), (p_j, r_j)) = (effect(&s, &c), effect(&s, &c_other));
            let w2 = ((p_i[0] - p_j[0]).powi(2) + (p_i[1] - p_j[1]).powi(2)).sqrt();
            d += ((r_i - r_j).abs() + GAMMA * w2) / STATES as f32;
        }
        latent_d.push(d_other);
        true_d.push(d);
    }
    let (same, diff) = (same / n_pairs as f32, diff / n_pairs as f32);
    // d̂ of Eq. 3 from the learned models on the same pairs: the encoder's training target.
    pairs_i.reward_sum = (0..n_pairs)
        .map(|row| effect(&pairs_i.s_t[2 * row..2 * row + 2], &pairs_i.chunk[row * K * ACT_DIM..(row + 1) * K * ACT_DIM]).1)
        .collect();
    let d_hat = acr.d_hat(&pairs_i, &pairs_j).unwrap();
    let r_hat = pearson(&latent_d, &d_hat);
    let r = pearson(&latent_d, &true_d);
    println!(
        "mean L1: equal effect {same:.4}, different effect {diff:.4}; pearson(L1, d̂) = {r_hat:.3}, pearson(L1, E_s d) = {r:.3}"
    );
    assert!(same < 0.2 * diff, "equal-effect chunks must be far closer: {same} vs {diff}");
    assert!(r_hat > 0.75, "latent L1 must track d̂, pearson {r_hat}");
    assert!(r > 0.6, "latent L1 must track the true bisimulation distance, pearson {r}");
    // Scale: Eq. 2 regresses the latent L1 onto d̂, so that is the scale it must reach. The true
    // metric is not the target: d̂ inherits P̂'s shrinkage towards the mean effect (measured on
    // this MDP: mean d̂ 0.54 against mean d 0.84), which the Pearson check above does not see and
    // a scale check against d would charge to the encoder.
    let mean_d_hat: f32 = d_hat.iter().sum::<f32>() / d_hat.len() as f32;
    let mean_d: f32 = true_d.iter().sum::<f32>() / true_d.len() as f32;
    println!("mean d̂ {mean_d_hat:.4}, mean E_s d {mean_d:.4}");
    assert!(
        (diff / mean_d_hat - 1.0).abs() < 0.35,
        "latent L1 on the scale of its target d̂: mean L1 {diff}, mean d̂ {mean_d_hat}"
    );

    // One-sided inverse on held-out latents: E(D(c̄)) ≈ c̄.
    let n = 500;
    let chunks: Vec<f32> = (0..n).flat_map(|_| random_chunk(&mut held)).collect();
    let latents = acr.encode_chunks(&chunks, n).unwrap();
    let decoded = acr.decode_latents(&latents, n).unwrap();
    let re_encoded = acr.encode_chunks(&decoded, n).unwrap();
    let range = acr.range().clone();
    let spread: f32 = latents
        .chunks(ACT_DIM)
        .map(|z| l1(z, &range.mu))
        .sum::<f32>()
        / n as f32;
    let err: f32 = latents
        .chunks(ACT_DIM)
        .zip(re_encoded.chunks(ACT_DIM))
        .map(|(a, b)| l1(a, b))
        .sum::<f32>()
        / n as f32;
    println!("‖E(D(c̄)) − c̄‖₁ = {err:.4} against a spread ‖c̄ − μ‖₁ of {spread:.4}");
    assert!(err < 0.1 * spread, "decoder is a one-sided inverse: {err} vs spread {spread}");

    // Every decoded chunk is inside the bounds: the policy's whole box and far outside it.
    let mut z = Vec::new();
    for _ in 0..400 {
        for _ in 0..ACT_DIM {
            z.push(held.random_range(-range.b..=range.b));
        }
    }
    z.extend_from_slice(&[range.b, -range.b, -range.b, range.b, 1e4, -1e4, -1e4, 1e4]);
    let rows = z.len() / ACT_DIM;
    let c = acr.decode_latents(&range.latent_from_z(&z), rows).unwrap();
    assert!(c.iter().all(|a| (-1.0..=1.0).contains(a) && a.is_finite()));
}

#[test]
fn adaptive_range_matches_a_direct_computation() {
    let mut acr = Acr::new(test_cfg(), env(), &Device::flex(), 3).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let n = 777;
    let chunks: Vec<f32> = (0..n).flat_map(|_| random_chunk(&mut rng)).collect();
    let range = acr.update_range(&chunks, n).unwrap().clone();
    let latents = acr.encode_chunks(&chunks, n).unwrap();
    let d = acr.latent_dim();
    for dim in 0..d {
        let col: Vec<f64> = latents.chunks(d).map(|z| f64::from(z[dim])).collect();
        let mean = col.iter().sum::<f64>() / n as f64;
        let std = (col.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt();
        assert!((f64::from(range.mu[dim]) - mean).abs() < 1e-5 * (1.0 + mean.abs()));
        assert!((f64::from(range.sigma[dim]) - std).abs() < 1e-5 * std);
    }
    let mut b = 0.0f32;
    for z in latents.chunks(d) {
        for ((v, m), s) in z.iter().zip(&range.mu).zip(&range.sigma) {
            b = b.max(((v - m) / s).abs());
        }
    }
    assert!((range.b - b).abs() < 1e-4 * b, "b {} vs direct {b}", range.b);
    assert!(range.b > 1.0, "some latent lies beyond one standard deviation");
}

#[test]
fn periodic_update_recomputes_the_range_and_ablations_switch_it_off() {
    let cfg = AcrConfig {
        pretrain_encoder_steps: 5,
        pretrain_decoder_steps: 5,
        range_batch_size: 300,
        ..test_cfg()
    };
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let mut sampler = |n: usize, rng: &mut dyn RngCore| Some(sample(n, rng));
    let sampler: &mut ChunkSampler<'_> = &mut sampler;

    let mut acr = Acr::new(cfg.clone(), env(), &Device::flex(), 1).unwrap();
    acr.pretrain(sampler, &mut rng).unwrap();
    let before = acr.range().clone();
    let m = acr.periodic_update(sampler, &mut rng).unwrap();
    assert!(m.encoder_loss.is_some() && m.decoder_loss.is_some() && m.mean_d_hat.is_some());
    assert_ne!(&before, acr.range(), "the encoder moved, so the range is recomputed");

    // w/o periodic update: nothing moves.
    let frozen_cfg = AcrConfig { periodic_update: false, ..cfg.clone() };
    let mut frozen = Acr::new(frozen_cfg, env(), &Device::flex(), 1).unwrap();
    frozen.pretrain(sampler, &mut rng).unwrap();
    let probe = random_chunk(&mut rng);
    let (z0, r0) = (frozen.encode_chunks(&probe, 1).unwrap(), frozen.range().clone());
    assert_eq!(frozen.periodic_update(sampler, &mut rng).unwrap(), Default::default());
    assert_eq!((frozen.encode_chunks(&probe, 1).unwrap(), frozen.range().clone()), (z0, r0));

    // w/o adaptive constraint: μ = 0, σ = 1, b fixed.
    let fixed_cfg = AcrConfig { adaptive_range: false, fixed_b: 2.0, ..cfg.clone() };
    let mut fixed = Acr::new(fixed_cfg, env(), &Device::flex(), 1).unwrap();
    fixed.pretrain(sampler, &mut rng).unwrap();
    fixed.periodic_update(sampler, &mut rng).unwrap();
    assert_eq!(fixed.range(), &LatentRange::fixed(ACT_DIM, 2.0));

    // w/o ACB metric: the encoder learns by forward prediction only; no d̂.
    let no_acb = AcrConfig { acb_loss: false, ..cfg };
    let mut no_acb = Acr::new(no_acb, env(), &Device::flex(), 1).unwrap();
    let m = no_acb.periodic_update(sampler, &mut rng).unwrap();
    assert!(m.encoder_loss.is_none() && m.transition_loss.is_some());
}

/// `range_update` (issue 33): `frozen` holds stage 1's range while the encoder and decoder
/// keep learning; `tracked` moves it `range_tracking_rate` of the way to what `every_update`
/// computes from the same encoder.
#[test]
fn a_frozen_range_holds_still_and_a_tracked_one_follows_slowly() {
    let cfg = AcrConfig { pretrain_encoder_steps: 5, pretrain_decoder_steps: 5, range_batch_size: 300, ..test_cfg() };
    let mut sampler = |n: usize, rng: &mut dyn RngCore| Some(sample(n, rng));
    let sampler: &mut ChunkSampler<'_> = &mut sampler;
    let build = |range_update, seed| {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut acr = Acr::new(AcrConfig { range_update, range_tracking_rate: 0.25, ..cfg.clone() }, env(), &Device::flex(), 1).unwrap();
        let mut s = |n: usize, rng: &mut dyn RngCore| Some(sample(n, rng));
        acr.pretrain(&mut s, &mut rng).unwrap();
        (acr, rng)
    };

    let (mut frozen, mut rng) = build(RangeUpdate::Frozen, 4);
    let (stage1, probe) = (frozen.range().clone(), random_chunk(&mut rng));
    let z0 = frozen.encode_chunks(&probe, 1).unwrap();
    for _ in 0..3 {
        let m = frozen.periodic_update(sampler, &mut rng).unwrap();
        assert!(m.encoder_loss.is_some() && m.decoder_loss.is_some(), "E and D still learn");
    }
    assert_ne!(frozen.encode_chunks(&probe, 1).unwrap(), z0, "the encoder moved");
    assert_eq!(frozen.range(), &stage1, "the range did not");

    // Same seeds, so the same encoder after one update: tracked = held + rate · (fresh − held).
    let (mut every, mut rng_e) = build(RangeUpdate::EveryUpdate, 5);
    let (mut tracked, mut rng_t) = build(RangeUpdate::Tracked, 5);
    assert_eq!(every.range(), tracked.range());
    let held = tracked.range().clone();
    every.periodic_update(sampler, &mut rng_e).unwrap();
    tracked.periodic_update(sampler, &mut rng_t).unwrap();
    assert_ne!(every.range(), &held);
    let expected = held.tracked_towards(every.range(), 0.25);
    assert_eq!(tracked.range(), &expected);
    for d in 0..ACT_DIM {
        let (h, f, t) = (held.mu[d], every.range().mu[d], tracked.range().mu[d]);
        assert!((t - (h + 0.25 * (f - h))).abs() <= 1e-6 * (1.0 + h.abs() + f.abs()), "μ_{d}: {t} from {h} towards {f}");
    }
}

#[test]
fn a_stored_z_rebased_onto_a_new_range_names_the_same_latent() {
    let old = LatentRange { mu: vec![0.5, -1.0], sigma: vec![2.0, 0.5], b: 3.0 };
    let new = LatentRange { mu: vec![1.0, -0.5], sigma: vec![1.0, 0.25], b: 2.5 };
    let mut z = vec![0.25, 1.0, -2.0, 2.0];
    let latents = old.latent_from_z(&z);
    new.rebase_from(&old, &mut z);
    // Row 0: c̄ = (1.0, -0.5) → z' = (0, 0); row 1: c̄ = (-3.5, 0.0) → (-4.5, 2.0), clipped to b'.
    assert_eq!(z, vec![0.0, 0.0, -2.5, 2.0]);
    assert_eq!(&new.latent_from_z(&z)[..2], &latents[..2]);
    // Into the same range: nothing moves.
    let mut same = vec![0.25, 1.0];
    old.rebase_from(&old, &mut same);
    assert_eq!(same, vec![0.25, 1.0]);
}

/// `range_source = "reference"` (default): the range after a periodic update is computed on the
/// chunks drawn for it at the end of pre-training, whatever the update's sampler returns now;
/// `sampled` follows the sampler.
#[test]
fn the_reference_range_is_recomputed_on_the_chunks_of_stage_1() {
    let cfg = AcrConfig {
        pretrain_encoder_steps: 5,
        pretrain_decoder_steps: 5,
        range_batch_size: 300,
        ..test_cfg()
    };
    assert_eq!(cfg.range_source, RangeSource::Reference);
    // Pre-training draws its range batch last: record every chunk batch of that size.
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let mut last_big: Option<Vec<f32>> = None;
    let mut acr = Acr::new(cfg.clone(), env(), &Device::flex(), 1).unwrap();
    {
        let mut recording = |n: usize, rng: &mut dyn RngCore| {
            let b = sample(n, rng);
            if n == 300 {
                last_big = Some(b.chunk.clone());
            }
            Some(b)
        };
        acr.pretrain(&mut recording, &mut rng).unwrap();
    }
    let reference = last_big.expect("pre-training drew a range batch");
    // Stage 2's batches: every action pushed to one corner (a policy that has converged).
    let mut corner = |n: usize, rng: &mut dyn RngCore| {
        let mut b = sample(n, rng);
        b.chunk.iter_mut().for_each(|a| *a = 0.9 + 0.1 * *a);
        Some(b)
    };
    acr.periodic_update(&mut corner, &mut rng).unwrap();
    let direct = LatentRange::from_latents(
        &acr.encode_chunks(&reference, 300).unwrap(),
        ACT_DIM,
        cfg.sigma_floor,
    );
    assert_eq!(acr.range(), &direct, "recomputed on the stage-1 reference chunks");

    let sampled_cfg = AcrConfig { range_source: RangeSource::Sampled, ..cfg };
    let mut sampled = Acr::new(sampled_cfg, env(), &Device::flex(), 1).unwrap();
    let mut plain = |n: usize, rng: &mut dyn RngCore| Some(sample(n, rng));
    sampled.pretrain(&mut plain, &mut rng).unwrap();
    let wide = sampled.range().sigma.clone();
    sampled.periodic_update(&mut corner, &mut rng).unwrap();
    let narrow = &sampled.range().sigma;
    assert!(
        narrow.iter().zip(&wide).all(|(n, w)| n < w),
        "a sampled range follows the corner batches: σ {narrow:?} vs {wide:?} before"
    );
}

#[test]
fn mlp_encoder_ablation_learns_the_metric_too() {
    let cfg = AcrConfig {
        encoder: EncoderKind::Mlp,
        pretrain_encoder_steps: 800,
        pretrain_decoder_steps: 0,
        range_batch_size: 500,
        ..test_cfg()
    };
    let mut acr = Acr::new(cfg, env(), &Device::flex(), 2).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let mut sampler = |n: usize, rng: &mut dyn RngCore| Some(sample(n, rng));
    let report = acr.pretrain(&mut sampler, &mut rng).unwrap();
    let (first, last) = (report.first.encoder_loss.unwrap(), report.last.encoder_loss.unwrap());
    assert!(last < first, "encoder loss {first} → {last}");
    let mut held = ChaCha8Rng::seed_from_u64(8);
    let (mut same, mut diff) = (0.0, 0.0);
    for _ in 0..200 {
        let c = random_chunk(&mut held);
        let z = encode_one(&acr, &c);
        same += l1(&z, &encode_one(&acr, &reordered(&c, &mut held)));
        diff += l1(&z, &encode_one(&acr, &random_chunk(&mut held)));
    }
    println!("mlp encoder: mean L1 equal effect {:.4}, different {:.4}", same / 200.0, diff / 200.0);
    assert!(same < 0.3 * diff, "equal-effect chunks closer: {same} vs {diff}");
}

#[test]
fn bad_batches_are_refused_with_the_field_named() {
    let mut acr = Acr::new(test_cfg(), env(), &Device::flex(), 1).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut b = sample(10, &mut rng);
    b.chunk.pop();
    let err = acr.encoder_model_step(&b, None, &mut rng).unwrap_err().to_string();
    assert!(err.contains("chunk batch chunk length") && err.contains("80"), "{err}");
    let err = acr.encode_chunks(&[0.0; 7], 1).unwrap_err().to_string();
    assert!(err.contains("chunks to encode"), "{err}");
    // Through the trait, each chunk comes with its state: a wrong number of them is named.
    let chunk = vec![0.0; test_cfg().k * env().act_dim];
    let err = Representation::encode(&acr, &[0.0; 3], &chunk, 1).unwrap_err().to_string();
    assert!(err.contains("each chunk's s_t") && err.contains('3'), "{err}");
    let err = Representation::decode(&acr, &[0.0; 3], &vec![0.0; acr.latent_dim()], 1).unwrap_err().to_string();
    assert!(err.contains("each chunk's s_t"), "{err}");
    let bad_env = EnvDims { act_low: vec![1.0, -1.0], ..env() };
    assert!(Acr::new(test_cfg(), bad_env, &Device::flex(), 1).is_err());
}
