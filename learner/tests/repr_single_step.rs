//! PGRA (inverse dynamics, `repr/pgra.rs`) and MERLION (a single-step bisimulation encoder,
//! `repr/merlion.rs`) on a synthetic single-step MDP whose dynamics are known: a point moved by
//! the action, rewarded by its distance to the origin. Their losses against the formula at
//! hand-made inputs, what pre-training must give, the actors' decoder equal to the learner's,
//! and a state that restores exactly (the next update included). Small widths keep this to
//! seconds.

mod common;

use burn::tensor::Device;
use learner::repr::merlion::derangement;
use learner::repr::{Merlion, MerlionConfig, Pgra, PgraConfig, Plas, PlasConfig, Representation};
use protocol::snapshot::{Activation, DecoderInput, DecoderLayout, Hidden, PolicyLayout};
use rand::{RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;

use common::*;

// ---------------------------------------------------------------------------------------- PGRA

fn pgra_cfg() -> PgraConfig {
    PgraConfig { hidden: 64, lr: 1e-3, batch_size: 64, pretrain_steps: 1500, range_samples: 2000, ..PgraConfig::default() }
}

fn pretrained_pgra(seed: u64) -> (Pgra, ChaCha8Rng) {
    let mut pgra = Pgra::new(pgra_cfg(), env(), &Device::flex(), seed).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut sampler = |n: usize, rng: &mut dyn RngCore| Some(sample(n, rng));
    let report = pgra.pretrain(&mut sampler, &mut rng).unwrap();
    let (first, last) = (report.first.decoder_loss.unwrap(), report.last.decoder_loss.unwrap());
    assert!(last < 0.2 * first, "the action's MSE did not improve: {first} → {last}");
    (pgra, rng)
}

#[test]
fn pgra_loss_is_the_actions_mse_through_the_inverse_model_at_hand_made_inputs() {
    let pgra = Pgra::new(PgraConfig { hidden: 5, latent_dim: Some(3), ..PgraConfig::default() }, hand_env(), &Device::flex(), 3).unwrap();
    let nets = pgra.nets();
    assert_eq!((nets.enc.len(), nets.dec.len()), (4, 3), "Table 5: 3 encoder and 2 decoder hidden layers");
    let batch = hand_batch();
    let loss = pgra.loss(nets, &batch).into_scalar::<f32>();
    let (s, a, s2) = (rows(&batch.s_t, 2), rows(&batch.chunk, 2), rows(&batch.s_tk, 2));
    let z = mlp(&cat(&s, &s2), &nets.enc);
    let a_hat = squash(&mlp(&z, &nets.dec));
    let want: f64 = (0..2).flat_map(|i| (0..2).map(move |j| (i, j))).map(|(i, j)| (a_hat[i][j] - a[i][j]).powi(2)).sum::<f64>() / 4.0;
    close("MSE", loss, want);
}

#[test]
fn pgra_infers_the_action_from_the_change_of_state_and_decodes_it() {
    let (pgra, mut rng) = pretrained_pgra(4);
    let n = 1000;
    let batch = sample(n, &mut rng);
    let z = pgra.encode_transitions(&batch.s_t, &batch.chunk, &batch.s_tk, n).unwrap();
    let decoded = pgra.decode(&batch.s_t, &z, n).unwrap();
    let other = sample(n, &mut rng).chunk;
    let (kept, baseline) = (rms(&decoded, &batch.chunk), rms(&other, &batch.chunk));
    assert!(kept < 0.25 * baseline, "f(g(s, s')) misses a by {kept} (two random actions: {baseline})");
    // The encoder reads the change of state, not the chunk: another chunk, the same latent.
    assert_eq!(pgra.encode_transitions(&batch.s_t, &other, &batch.s_tk, n).unwrap(), z);
    // Without the next state there is nothing to encode: refused by name.
    let err = pgra.encode(&batch.s_t, &batch.chunk, n).unwrap_err().to_string();
    assert!(err.contains("PGRA") && err.contains("next states"), "{err}");

    // HyAR's range: b = 1, the encodings mostly inside the per-dimension [P2, P98].
    let range = pgra.range();
    assert_eq!(range.b, 1.0);
    let inside = z.chunks(ACT_DIM).filter(|row| row.iter().enumerate().all(|(d, v)| (v - range.mu[d]).abs() <= range.sigma[d])).count();
    assert!(inside as f32 >= 0.85 * n as f32, "{inside} of {n} encodings inside the range");

    // The decoder reads the latent only, and the actors decode as the learner does.
    assert_eq!(
        pgra.snapshot_layout(&PolicyLayout::deterministic(&[8, 8])).decoder,
        DecoderLayout::Mlp { input: DecoderInput::Latent, hidden: vec![Hidden::new(64, Activation::Relu); 2] }
    );
    actors_decode_alike(&pgra, &mut rng, Reads::LatentOnly);
    let one = pgra.decode(&batch.s_t[..OBS_DIM], &z[..ACT_DIM], 1).unwrap();
    let two = pgra.decode(&batch.s_t[OBS_DIM..2 * OBS_DIM], &z[..ACT_DIM], 1).unwrap();
    assert_eq!(one, two);
}

#[test]
fn a_pgra_state_restores_exactly_and_the_next_update_is_the_same() {
    let (mut pgra, mut rng) = pretrained_pgra(5);
    let bytes = pgra.state_to_bytes();
    let mut fresh = Pgra::new(pgra_cfg(), env(), &Device::flex(), 50).unwrap();
    let probe = sample(40, &mut rng);
    let enc = |r: &Pgra| r.encode_transitions(&probe.s_t, &probe.chunk, &probe.s_tk, 40).unwrap();
    assert_ne!(enc(&fresh), enc(&pgra));
    fresh.load_state(&bytes).unwrap();
    assert_eq!(enc(&fresh), enc(&pgra));
    assert_eq!(fresh.range(), pgra.range());
    assert_eq!(fresh.state_to_bytes(), bytes);
    let mut sampler = |n: usize, rng: &mut dyn RngCore| Some(sample(n, rng));
    let (mut r1, mut r2) = (ChaCha8Rng::seed_from_u64(1), ChaCha8Rng::seed_from_u64(1));
    assert_eq!(pgra.periodic_update(&mut sampler, &mut r1).unwrap(), fresh.periodic_update(&mut sampler, &mut r2).unwrap());
    assert_eq!(pgra.state_to_bytes(), fresh.state_to_bytes());
    assert_ne!(pgra.state_to_bytes(), bytes, "the update changed the state");

    // Another config, another method's state, a damaged state: refused, nothing changed.
    let mut other = Pgra::new(PgraConfig { lr: 2e-3, ..pgra_cfg() }, env(), &Device::flex(), 1).unwrap();
    let before = other.state_to_bytes();
    let err = other.load_state(&bytes).unwrap_err().to_string();
    assert!(err.contains("config"), "{err}");
    let plas = Plas::new(PlasConfig { hidden: 8, ..PlasConfig::default() }, env(), &Device::flex(), 1).unwrap();
    let err = other.load_state(&plas.state_to_bytes()).unwrap_err().to_string();
    assert!(err.contains("PGRA"), "{err}");
    let mut damaged = bytes.clone();
    let mid = damaged.len() / 2;
    damaged[mid] ^= 0x55;
    assert!(other.load_state(&damaged).is_err());
    assert_eq!(other.state_to_bytes(), before);
    let err = Pgra::new(PgraConfig { encoder_layers: 0, ..pgra_cfg() }, env(), &Device::flex(), 0).err().unwrap().to_string();
    assert!(err.contains("pgra.encoder_layers"), "{err}");
}

// ------------------------------------------------------------------------------------- MERLION

fn merlion_cfg() -> MerlionConfig {
    MerlionConfig {
        hidden: 64,
        lr: 1e-3,
        batch_size: 64,
        pretrain_encoder_steps: 1500,
        pretrain_decoder_steps: 1500,
        range_samples: 2000,
        ..MerlionConfig::default()
    }
}

fn pretrained_merlion(seed: u64) -> (Merlion, ChaCha8Rng) {
    let mut merlion = Merlion::new(merlion_cfg(), env(), &Device::flex(), seed).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut sampler = |n: usize, rng: &mut dyn RngCore| Some(sample(n, rng));
    let report = merlion.pretrain(&mut sampler, &mut rng).unwrap();
    assert_eq!((report.encoder_steps, report.decoder_steps), (1500, 1500));
    for (what, first, last) in [
        ("transition", report.first.transition_loss, report.last.transition_loss),
        ("reward", report.first.reward_loss, report.last.reward_loss),
        ("decoder", report.first.decoder_loss, report.last.decoder_loss),
    ] {
        let (first, last) = (first.unwrap(), last.unwrap());
        assert!(last < 0.5 * first, "the {what} loss did not improve: {first} → {last}");
    }
    (merlion, rng)
}

#[test]
fn derangements_pair_every_row_with_another() {
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    for n in [2, 3, 10, 100] {
        let pair = derangement(n, &mut rng);
        let mut seen = pair.clone();
        seen.sort_unstable();
        assert_eq!(seen, (0..n).collect::<Vec<_>>(), "a permutation");
        assert!(pair.iter().enumerate().all(|(i, &j)| i != j), "no row paired with itself: {pair:?}");
    }
}

#[test]
fn merlion_losses_are_the_metric_and_the_models_at_hand_made_inputs() {
    let cfg = MerlionConfig { hidden: 5, latent_dim: Some(3), gamma: 0.9, lambda: 0.01, ..MerlionConfig::default() };
    let merlion = Merlion::new(cfg, hand_env(), &Device::flex(), 6).unwrap();
    let nets = merlion.nets();
    let batch = hand_batch();
    let (loss, terms) = merlion.encoder_loss(nets, &batch, &[1, 0]);
    let loss = loss.into_scalar::<f32>();

    let (s, a, s2) = (rows(&batch.s_t, 2), rows(&batch.chunk, 2), rows(&batch.s_tk, 2));
    let a_j = vec![a[1].clone(), a[0].clone()];
    let z_i = mlp(&cat(&s, &a), &nets.enc);
    let z_j = mlp(&cat(&s, &a_j), &nets.enc);
    let t = &nets.models.transition;
    let p = |z: &[Vec<f64>]| {
        let h: Vec<Vec<f64>> = layer_norm(&linear(&cat(&s, z), &t.fc_in, false), &t.norm).into_iter().map(|r| r.into_iter().map(|v| v.max(0.0)).collect()).collect();
        linear(&h, &t.fc_out, false)
    };
    let r = |z: &[Vec<f64>]| {
        let m = &nets.models.reward;
        linear(&linear(&linear(&cat(&s, z), &m.fc_1, true), &m.fc_2, true), &m.fc_3, false)
    };
    let (p_i, p_j, r_i, r_j) = (p(&z_i), p(&z_j), r(&z_i), r(&z_j));
    let (mut enc, mut tr, mut rw, mut dsum) = (0.0, 0.0, 0.0, 0.0);
    for i in 0..2 {
        let reward = f64::from(batch.reward_sum[i]);
        let w2 = (0..2).map(|d| (p_i[i][d] - p_j[i][d]).powi(2)).sum::<f64>().sqrt();
        let d_hat = (reward - r_j[i][0]).abs() + 0.9 * w2;
        let l1: f64 = (0..3).map(|d| (z_i[i][d] - z_j[i][d]).abs()).sum();
        enc += (l1 - d_hat).powi(2);
        dsum += d_hat;
        tr += (0..2).map(|d| (p_i[i][d] - s2[i][d]).powi(2)).sum::<f64>();
        rw += (r_i[i][0] - reward).powi(2);
    }
    let (enc, tr, rw) = (enc / 2.0, tr / 2.0, rw / 2.0);
    close("encoder (Eq. 2)", terms.encoder, enc);
    close("mean d̂ (Eq. 3)", terms.mean_d_hat, dsum / 2.0);
    close("transition", terms.transition, tr);
    close("reward", terms.reward, rw);
    close("total", loss, enc + tr + rw);

    // The decoder's (Eq. 4 with the state): ‖E(s, D(s, c̄)) − c̄‖² + λ‖D(s, c̄)‖², c̄ = E(s, a).
    let got = merlion.decoder_loss(nets, &batch.s_t, &batch.chunk, 2).into_scalar::<f32>();
    let decoded = squash(&mlp(&cat(&s, &z_i), &nets.dec));
    let again = mlp(&cat(&s, &decoded), &nets.enc);
    let inverse: f64 = (0..2).map(|i| (0..3).map(|d| (again[i][d] - z_i[i][d]).powi(2)).sum::<f64>()).sum::<f64>() / 2.0;
    let norm: f64 = (0..2).map(|i| (0..2).map(|d| decoded[i][d].powi(2)).sum::<f64>()).sum::<f64>() / 2.0;
    close("decoder (Eq. 4)", got, inverse + 0.01 * norm);
}

#[test]
fn merlion_pretraining_gives_a_metric_encoder_and_an_inverse_decoder() {
    let (merlion, mut rng) = pretrained_merlion(7);
    let n = 1000;
    let batch = sample(n, &mut rng);
    let z = merlion.encode(&batch.s_t, &batch.chunk, n).unwrap();
    // The decoder is a one-sided inverse: E(s, D(s, c̄)) ≈ c̄ against two random latents' spread.
    let decoded = merlion.decode(&batch.s_t, &z, n).unwrap();
    let again = merlion.encode(&batch.s_t, &decoded, n).unwrap();
    let shuffled: Vec<f32> = z.chunks(ACT_DIM).cycle().skip(1).take(n).flatten().copied().collect();
    let (miss, spread) = (rms(&again, &z), rms(&shuffled, &z));
    assert!(miss < 0.25 * spread, "E(s, D(s, c̄)) misses c̄ by {miss} (two latents: {spread})");
    // The metric: actions of alike effect (here the effect is the action itself) lie closer than
    // actions far apart.
    let mut near = batch.clone();
    near.chunk.iter_mut().for_each(|a| *a = (*a + 0.05).clamp(-1.0, 1.0));
    let z_near = merlion.encode(&near.s_t, &near.chunk, n).unwrap();
    let z_far = merlion.encode(&batch.s_t, &sample(n, &mut rng).chunk, n).unwrap();
    let l1 = |x: &[f32], y: &[f32]| x.iter().zip(y).map(|(a, b)| (a - b).abs()).sum::<f32>() / n as f32;
    let (d_near, d_far) = (l1(&z, &z_near), l1(&z, &z_far));
    assert!(d_near < 0.3 * d_far, "close actions {d_near} apart, random ones {d_far}");

    let range = merlion.range();
    assert_eq!(range.b, 1.0);
    assert_eq!(
        merlion.snapshot_layout(&PolicyLayout::deterministic(&[8, 8])).decoder,
        DecoderLayout::Mlp { input: DecoderInput::StateLatent, hidden: vec![Hidden::new(64, Activation::Relu); 2] }
    );
    actors_decode_alike(&merlion, &mut rng, Reads::StateAndLatent);
}

#[test]
fn a_merlion_state_restores_exactly_and_the_next_update_is_the_same() {
    let (mut merlion, mut rng) = pretrained_merlion(8);
    let bytes = merlion.state_to_bytes();
    let mut fresh = Merlion::new(merlion_cfg(), env(), &Device::flex(), 80).unwrap();
    fresh.load_state(&bytes).unwrap();
    assert_eq!(fresh.state_to_bytes(), bytes);
    let probe = sample(40, &mut rng);
    assert_eq!(fresh.encode(&probe.s_t, &probe.chunk, 40).unwrap(), merlion.encode(&probe.s_t, &probe.chunk, 40).unwrap());
    let mut sampler = |n: usize, rng: &mut dyn RngCore| Some(sample(n, rng));
    let (mut r1, mut r2) = (ChaCha8Rng::seed_from_u64(3), ChaCha8Rng::seed_from_u64(3));
    let (m1, m2) = (merlion.periodic_update(&mut sampler, &mut r1).unwrap(), fresh.periodic_update(&mut sampler, &mut r2).unwrap());
    assert_eq!(m1, m2);
    assert!(m1.encoder_loss.is_some() && m1.decoder_loss.is_some() && m1.mean_d_hat.is_some());
    assert_eq!(merlion.state_to_bytes(), fresh.state_to_bytes());
    let (pgra, _) = pretrained_pgra(9);
    let err = fresh.load_state(&pgra.state_to_bytes()).unwrap_err().to_string();
    assert!(err.contains("MERLION"), "{err}");
    let err = Merlion::new(MerlionConfig { gamma: 1.5, ..merlion_cfg() }, env(), &Device::flex(), 0).err().unwrap().to_string();
    assert!(err.contains("merlion.gamma"), "{err}");
}
