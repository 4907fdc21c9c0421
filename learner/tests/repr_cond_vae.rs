//! The state-conditioned VAE representations, CVAE (HyAR's conditional VAE without its
//! embedding table, docs/cvae.md), PLAS (docs/plas.md) and LASER (`repr/laser.rs`), on a synthetic single-step MDP whose
//! dynamics are known: a point moved by the action. Their losses against the formula at
//! hand-made inputs, what pre-training must give (a decoder that reconstructs the action from
//! the state and its latent; HyAR's percentile range, PLAS's fixed one), the actors'
//! state-reading decoder equal to the learner's, and a state that restores exactly (the next
//! update included). Small widths and step counts keep this to seconds.

mod common;

use burn::tensor::Device;
use learner::batch::ChunkBatch;
use learner::repr::cond_vae::{CondVae, VaeSpec, percentile_bounds};
use learner::repr::{Cvae, CvaeConfig, Dyne, DyneConfig, EnvDims, Laser, LaserConfig, Plas, PlasConfig, Representation};
use protocol::snapshot::{Activation, DecoderInput, DecoderLayout, Hidden, PolicyLayout};
use rand::{RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;

use common::*;

fn cfg() -> CvaeConfig {
    CvaeConfig {
        hidden: 64,
        lr: 1e-3,
        batch_size: 64,
        pretrain_steps: 1500,
        stat_samples: 2000,
        range_samples: 2000,
        ..CvaeConfig::default()
    }
}

fn pretrained(seed: u64) -> (Cvae, ChaCha8Rng) {
    let mut cvae = Cvae::new(cfg(), env(), &Device::flex(), seed).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut sampler = |n: usize, rng: &mut dyn RngCore| Some(sample(n, rng));
    let report = cvae.pretrain(&mut sampler, &mut rng).unwrap();
    assert_eq!(report.encoder_steps, 1500);
    let (first, last) = (report.first.decoder_loss.unwrap(), report.last.decoder_loss.unwrap());
    assert!(last < 0.5 * first, "the action reconstruction did not improve: {first} → {last}");
    (cvae, rng)
}

#[test]
fn the_loss_is_the_formula_at_hand_made_inputs() {
    // Bounds [−2, 2] × [0, 1], so that the squashing into them is part of what is checked.
    let env = hand_env();
    let cfg = CvaeConfig { hidden: 5, latent_dim: Some(3), kl: 0.7, action_weight: 1.5, residual_weight: 0.3, ..CvaeConfig::default() };
    let cvae = Cvae::new(cfg.clone(), env.clone(), &Device::flex(), 4).unwrap();
    let batch = hand_batch();
    let eps = [0.3f32, -1.2, 0.8, 0.0, 2.0, -0.4];
    let (_, total, residual, action, kl) = cvae.loss(cvae.nets(), &batch, &eps);
    let residual = residual.expect("the CVAE has a residual head");

    let nets = cvae.nets();
    let (s, a, s2) = (rows(&batch.s_t, 2), rows(&batch.chunk, 2), rows(&batch.s_tk, 2));
    let h = linear(&linear(&cat(&s, &a), &nets.enc[0], true), &nets.enc[1], true);
    let mean = linear(&h, &nets.mean, false);
    let log_std: Vec<Vec<f64>> = linear(&h, &nets.log_std, false).into_iter().map(|r| r.into_iter().map(|v| v.clamp(-4.0, 15.0)).collect()).collect();
    let z: Vec<Vec<f64>> = (0..2).map(|i| (0..3).map(|d| mean[i][d] + log_std[i][d].exp() * f64::from(eps[i * 3 + d])).collect()).collect();
    let g = linear(&linear(&cat(&s, &z), &nets.dec[0], true), &nets.dec[1], true);
    let raw = linear(&g, &nets.dec[2], false);
    let a_hat = squash(&raw);
    let r_hat = linear(&linear(&g, &nets.residual[0], true), &nets.residual[1], false);
    // Fresh: the residual's whitening is (0, 1), so the target is s' − s.
    let (mut res, mut act, mut klsum) = (0.0, 0.0, 0.0);
    for i in 0..2 {
        for j in 0..2 {
            res += (r_hat[i][j] - (s2[i][j] - s[i][j])).powi(2);
            act += (a_hat[i][j] - a[i][j]).powi(2);
        }
        for d in 0..3 {
            let lv = 2.0 * log_std[i][d];
            klsum += 1.0 + lv - mean[i][d].powi(2) - lv.exp();
        }
    }
    let (res, act, klv) = (res / 4.0, act / 4.0, -0.5 * klsum / 6.0);
    let expected = 0.3 * res + 1.5 * act + 0.7 * klv;
    close("residual", residual, res);
    close("action", action, act);
    close("KL", kl, klv);
    close("total", total, expected);
}

#[test]
fn percentile_bounds_are_the_official_sorted_positions() {
    // HyAR's z_range: border = int(2 · 5000 / 100) = 100, up = sorted[−101], down = sorted[100].
    let sorted: Vec<f32> = (0..5000).map(|i| i as f32).collect();
    assert_eq!(percentile_bounds(&sorted, 2.0), (100.0, 4899.0));
    assert_eq!(percentile_bounds(&sorted, 0.0), (0.0, 4999.0));
    assert_eq!(percentile_bounds(&[3.0, 7.0], 40.0), (3.0, 7.0));
}

#[test]
fn pretraining_reconstructs_the_action_from_the_state_and_its_latent() {
    let (cvae, mut rng) = pretrained(3);
    let n = 1000;
    let batch = sample(n, &mut rng);
    let z = cvae.encode(&batch.s_t, &batch.chunk, n).unwrap();
    let decoded = cvae.decode(&batch.s_t, &z, n).unwrap();
    let other = sample(n, &mut rng).chunk;
    let (kept, baseline) = (rms(&decoded, &batch.chunk), rms(&other, &batch.chunk));
    assert!(kept < 0.35 * baseline, "D(s, E(s, a)) misses a by {kept} (two random actions: {baseline})");

    // The range: b = 1, and the data's encodings mostly inside the per-dimension [P2, P98].
    let range = cvae.range();
    assert_eq!(range.b, 1.0);
    assert!(range.sigma.iter().all(|&s| s > 0.0 && s.is_finite()));
    let inside = z.chunks(ACT_DIM).filter(|row| row.iter().enumerate().all(|(d, v)| (v - range.mu[d]).abs() <= range.sigma[d])).count();
    assert!(inside as f32 >= 0.85 * n as f32, "{inside} of {n} encodings inside the range");
}

#[test]
fn the_actors_decode_with_the_state_as_the_learner_does() {
    let (cvae, mut rng) = pretrained(5);
    let layout = cvae.snapshot_layout(&PolicyLayout::deterministic(&[8, 8]));
    assert_eq!(
        layout.decoder,
        DecoderLayout::Mlp { input: DecoderInput::StateLatent, hidden: vec![Hidden::new(64, Activation::Relu); 2] }
    );
    actors_decode_alike(&cvae, &mut rng, Reads::StateAndLatent);
    let (plas, mut rng) = pretrained_plas(6);
    actors_decode_alike(&plas, &mut rng, Reads::StateAndLatent);
}

#[test]
fn a_saved_state_restores_exactly_and_the_next_update_is_the_same() {
    let (mut cvae, mut rng) = pretrained(7);
    let bytes = cvae.state_to_bytes();
    let mut fresh = Cvae::new(cfg(), env(), &Device::flex(), 99).unwrap();
    let probe = sample(50, &mut rng);
    let enc = |r: &Cvae| r.encode(&probe.s_t, &probe.chunk, 50).unwrap();
    assert_ne!(enc(&fresh), enc(&cvae));
    fresh.load_state(&bytes).unwrap();
    assert_eq!(enc(&fresh), enc(&cvae));
    assert_eq!(fresh.range(), cvae.range());
    assert_eq!(fresh.state_to_bytes(), bytes);

    // The next periodic update (an Adam step with the restored moments, then the range) is
    // bit-identical.
    let mut sampler = |n: usize, rng: &mut dyn RngCore| Some(sample(n, rng));
    let (mut r1, mut r2) = (ChaCha8Rng::seed_from_u64(1), ChaCha8Rng::seed_from_u64(1));
    let m1 = cvae.periodic_update(&mut sampler, &mut r1).unwrap();
    let m2 = fresh.periodic_update(&mut sampler, &mut r2).unwrap();
    assert_eq!(m1, m2);
    assert_eq!(cvae.state_to_bytes(), fresh.state_to_bytes());
    assert_ne!(cvae.state_to_bytes(), bytes, "the update changed the state");

    // Another config, another representation's state, a damaged state: refused, nothing changed.
    let mut other = Cvae::new(CvaeConfig { kl: 0.25, ..cfg() }, env(), &Device::flex(), 1).unwrap();
    let before = other.state_to_bytes();
    let err = other.load_state(&bytes).unwrap_err().to_string();
    assert!(err.contains("config"), "{err}");
    let dyne = Dyne::new(DyneConfig { hidden: 8, ..DyneConfig::default() }, 1, env(), &Device::flex(), 1).unwrap();
    let err = other.load_state(&dyne.state_to_bytes()).unwrap_err().to_string();
    assert!(err.contains("CVAE"), "{err}");
    let mut damaged = bytes.clone();
    let mid = damaged.len() / 2;
    damaged[mid] ^= 0x55;
    assert!(other.load_state(&damaged).is_err());
    assert_eq!(other.state_to_bytes(), before);
}

#[test]
fn bad_configs_and_inputs_are_refused_by_name() {
    let err = Cvae::new(CvaeConfig { hidden: 0, ..cfg() }, env(), &Device::flex(), 0).err().unwrap().to_string();
    assert!(err.contains("cvae.hidden"), "{err}");
    let err = Cvae::new(CvaeConfig { range_percentile: 60.0, ..cfg() }, env(), &Device::flex(), 0).err().unwrap().to_string();
    assert!(err.contains("cvae.range_percentile"), "{err}");
    let cvae = Cvae::new(cfg(), env(), &Device::flex(), 0).unwrap();
    let err = cvae.decode(&[0.0; 2], &[0.0; ACT_DIM], 1).unwrap_err().to_string();
    assert!(err.contains("s_t"), "{err}");
    let err = cvae.encode(&[0.0; OBS_DIM], &[0.0; 3], 1).unwrap_err().to_string();
    assert!(err.contains("chunks to encode"), "{err}");
}

fn plas_cfg() -> PlasConfig {
    PlasConfig { hidden: 64, lr: 1e-3, batch_size: 64, pretrain_steps: 1500, ..PlasConfig::default() }
}

fn pretrained_plas(seed: u64) -> (Plas, ChaCha8Rng) {
    let mut plas = Plas::new(plas_cfg(), env(), &Device::flex(), seed).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut sampler = |n: usize, rng: &mut dyn RngCore| Some(sample(n, rng));
    let report = plas.pretrain(&mut sampler, &mut rng).unwrap();
    let (first, last) = (report.first.decoder_loss.unwrap(), report.last.decoder_loss.unwrap());
    assert!(last < 0.5 * first, "the action reconstruction did not improve: {first} → {last}");
    assert_eq!(report.last.transition_loss, None, "PLAS has no residual head");
    (plas, rng)
}

#[test]
fn plas_loss_is_reconstruction_and_kl_at_hand_made_inputs() {
    let env = EnvDims { obs_dim: 2, act_dim: 1, act_low: vec![-3.0], act_high: vec![1.0] };
    let plas = Plas::new(PlasConfig { hidden: 4, kl: 0.5, ..PlasConfig::default() }, env, &Device::flex(), 8).unwrap();
    assert_eq!(plas.latent_dim(), 2, "2 · act_dim");
    assert!(plas.nets().residual.is_empty());
    let batch = ChunkBatch { n: 2, k: 1, obs_dim: 2, act_dim: 1, s_t: vec![0.1, -0.7, 1.3, 0.4], chunk: vec![-2.5, 0.6], reward_sum: vec![0.0; 2], s_tk: vec![0.0; 4] };
    let eps = [1.1f32, -0.3, -2.0, 0.5];
    let (_, total, residual, action, kl) = plas.loss(plas.nets(), &batch, &eps);
    assert_eq!(residual, None);
    let nets = plas.nets();
    let (s, a) = (rows(&batch.s_t, 2), rows(&batch.chunk, 1));
    let h = linear(&linear(&cat(&s, &a), &nets.enc[0], true), &nets.enc[1], true);
    let mean = linear(&h, &nets.mean, false);
    let log_std: Vec<Vec<f64>> = linear(&h, &nets.log_std, false).into_iter().map(|r| r.into_iter().map(|v| v.clamp(-4.0, 15.0)).collect()).collect();
    let z: Vec<Vec<f64>> = (0..2).map(|i| (0..2).map(|d| mean[i][d] + log_std[i][d].exp() * f64::from(eps[i * 2 + d])).collect()).collect();
    let g = linear(&linear(&cat(&s, &z), &nets.dec[0], true), &nets.dec[1], true);
    let raw = linear(&g, &nets.dec[2], false);
    // Bounds [−3, 1]: mid −1, half 2.
    let act: f64 = (0..2).map(|i| (-1.0 + 2.0 * raw[i][0].tanh() - a[i][0]).powi(2)).sum::<f64>() / 2.0;
    let klv = -0.5 * (0..2).flat_map(|i| (0..2).map(move |d| (i, d))).map(|(i, d)| 1.0 + 2.0 * log_std[i][d] - mean[i][d].powi(2) - (2.0 * log_std[i][d]).exp()).sum::<f64>() / 4.0;
    close("action", action, act);
    close("KL", kl, klv);
    close("total", total, act + 0.5 * klv);
}

#[test]
fn plas_acts_in_its_fixed_range_and_reconstructs() {
    let fresh = Plas::new(plas_cfg(), env(), &Device::flex(), 1).unwrap();
    let fixed = |r: &Plas| {
        let range = r.range();
        assert_eq!((range.b, range.mu.len()), (2.0, 2 * ACT_DIM));
        assert!(range.mu.iter().all(|&m| m == 0.0) && range.sigma.iter().all(|&s| s == 1.0));
    };
    fixed(&fresh);
    let (mut plas, mut rng) = pretrained_plas(3);
    fixed(&plas);
    let mut sampler = |n: usize, rng: &mut dyn RngCore| Some(sample(n, rng));
    plas.periodic_update(&mut sampler, &mut rng).unwrap();
    fixed(&plas);
    assert!(plas.learns_online());

    let n = 1000;
    let batch = sample(n, &mut rng);
    let z = plas.encode(&batch.s_t, &batch.chunk, n).unwrap();
    let decoded = plas.decode(&batch.s_t, &z, n).unwrap();
    let other = sample(n, &mut rng).chunk;
    let (kept, baseline) = (rms(&decoded, &batch.chunk), rms(&other, &batch.chunk));
    assert!(kept < 0.35 * baseline, "D(s, E(s, a)) misses a by {kept} (two random actions: {baseline})");
    // The prior's mass: most encodings lie inside the policy's [−2, 2].
    let inside = z.iter().filter(|v| v.abs() <= 2.0).count();
    assert!(inside as f32 >= 0.9 * z.len() as f32, "{inside} of {}", z.len());
}

#[test]
fn a_plas_state_restores_exactly_and_another_methods_is_refused() {
    let (plas, mut rng) = pretrained_plas(9);
    let bytes = plas.state_to_bytes();
    let mut fresh = Plas::new(plas_cfg(), env(), &Device::flex(), 98).unwrap();
    fresh.load_state(&bytes).unwrap();
    assert_eq!(fresh.state_to_bytes(), bytes);
    let probe = sample(40, &mut rng);
    assert_eq!(fresh.encode(&probe.s_t, &probe.chunk, 40).unwrap(), plas.encode(&probe.s_t, &probe.chunk, 40).unwrap());
    // A CVAE's state is not a PLAS state (and the other way round), whatever its sizes.
    let (cvae, _) = pretrained(10);
    let err = fresh.load_state(&cvae.state_to_bytes()).unwrap_err().to_string();
    assert!(err.contains("PLAS"), "{err}");
    let mut other_cvae = Cvae::new(cfg(), env(), &Device::flex(), 2).unwrap();
    let err = other_cvae.load_state(&bytes).unwrap_err().to_string();
    assert!(err.contains("CVAE"), "{err}");
    assert_eq!(fresh.state_to_bytes(), bytes, "nothing changed");
    let err = Plas::new(PlasConfig { max_latent_action: 0.0, ..plas_cfg() }, env(), &Device::flex(), 0).err().unwrap().to_string();
    assert!(err.contains("plas.max_latent_action"), "{err}");
}

/// Both methods name themselves as the config spells them.
#[test]
fn each_method_is_its_section() {
    fn names<C: VaeSpec>(r: &CondVae<C>) -> (&'static str, &'static str) {
        (r.name(), C::LABEL)
    }
    let env = env();
    assert_eq!(names(&Cvae::new(cfg(), env.clone(), &Device::flex(), 0).unwrap()), ("cvae", "CVAE"));
    assert_eq!(names(&Plas::new(plas_cfg(), env.clone(), &Device::flex(), 0).unwrap()), ("plas", "PLAS"));
    assert_eq!(names(&Laser::new(laser_cfg(), env, &Device::flex(), 0).unwrap()), ("laser", "LASER"));
}

fn laser_cfg() -> LaserConfig {
    LaserConfig { hidden: 64, lr: 1e-3, batch_size: 64, pretrain_steps: 1500, stat_samples: 2000, ..LaserConfig::default() }
}

fn pretrained_laser(seed: u64) -> (Laser, ChaCha8Rng) {
    let mut laser = Laser::new(laser_cfg(), env(), &Device::flex(), seed).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut sampler = |n: usize, rng: &mut dyn RngCore| Some(sample(n, rng));
    let report = laser.pretrain(&mut sampler, &mut rng).unwrap();
    let (first, last) = (report.first.decoder_loss.unwrap(), report.last.decoder_loss.unwrap());
    assert!(last < 0.5 * first, "the action reconstruction did not improve: {first} → {last}");
    let (first, last) = (report.first.transition_loss.unwrap(), report.last.transition_loss.unwrap());
    assert!(last < 0.5 * first, "the transition model did not improve: {first} → {last}");
    (laser, rng)
}

#[test]
fn laser_loss_is_reconstruction_transition_and_kl_at_hand_made_inputs() {
    let env = hand_env();
    let cfg = LaserConfig { hidden: 5, latent_dim: 3, kl: 0.7, transition_weight: 0.4, ..LaserConfig::default() };
    let laser = Laser::new(cfg, env, &Device::flex(), 12).unwrap();
    let nets = laser.nets();
    assert_eq!((nets.enc.len(), nets.dec.len()), (2, 2), "Table 3: two encoder layers, one decoder hidden layer");
    assert!(nets.residual.is_empty() && nets.transition.is_some(), "a transition model, no cascade");
    let batch = hand_batch();
    let eps = [0.3f32, -1.2, 0.8, 0.0, 2.0, -0.4];
    let (_, total, transition, action, kl) = laser.loss(nets, &batch, &eps);
    let transition = transition.expect("LASER predicts the state");

    let (s, a, s2) = (rows(&batch.s_t, 2), rows(&batch.chunk, 2), rows(&batch.s_tk, 2));
    let h = linear(&linear(&cat(&s, &a), &nets.enc[0], true), &nets.enc[1], true);
    let mean = linear(&h, &nets.mean, false);
    let log_std: Vec<Vec<f64>> = linear(&h, &nets.log_std, false).into_iter().map(|r| r.into_iter().map(|v| v.clamp(-4.0, 15.0)).collect()).collect();
    let z: Vec<Vec<f64>> = (0..2).map(|i| (0..3).map(|d| mean[i][d] + log_std[i][d].exp() * f64::from(eps[i * 3 + d])).collect()).collect();
    let raw = linear(&linear(&cat(&s, &z), &nets.dec[0], true), &nets.dec[1], false);
    let a_hat = squash(&raw);
    let t = nets.transition.as_ref().unwrap();
    let normed: Vec<Vec<f64>> = layer_norm(&linear(&cat(&s, &z), &t.fc_in, false), &t.norm).into_iter().map(|r| r.into_iter().map(|v| v.max(0.0)).collect()).collect();
    let s_hat = linear(&normed, &t.fc_out, false);
    let (mut tr, mut act, mut klsum) = (0.0, 0.0, 0.0);
    for i in 0..2 {
        for j in 0..2 {
            tr += (s_hat[i][j] - (s2[i][j] - s[i][j])).powi(2);
            act += (a_hat[i][j] - a[i][j]).powi(2);
        }
        for d in 0..3 {
            let lv = 2.0 * log_std[i][d];
            klsum += 1.0 + lv - mean[i][d].powi(2) - lv.exp();
        }
    }
    let (tr, act, klv) = (tr / 4.0, act / 4.0, -0.5 * klsum / 6.0);
    close("transition", transition, tr);
    close("action", action, act);
    close("KL", kl, klv);
    close("total", total, act + 0.4 * tr + 0.7 * klv);
}

#[test]
fn laser_learns_its_transition_acts_in_plas_range_and_restores_exactly() {
    let (mut laser, mut rng) = pretrained_laser(13);
    assert_eq!(laser.latent_dim(), 4, "Table 3's latent size");
    let range = laser.range();
    assert_eq!(range.b, 2.0);
    assert!(range.mu.iter().all(|&m| m == 0.0) && range.sigma.iter().all(|&s| s == 1.0));
    assert_eq!(
        laser.snapshot_layout(&PolicyLayout::deterministic(&[8, 8])).decoder,
        DecoderLayout::Mlp { input: DecoderInput::StateLatent, hidden: vec![Hidden::new(64, Activation::Relu)] }
    );
    actors_decode_alike(&laser, &mut rng, Reads::StateAndLatent);

    let n = 1000;
    let batch = sample(n, &mut rng);
    let z = laser.encode(&batch.s_t, &batch.chunk, n).unwrap();
    let decoded = laser.decode(&batch.s_t, &z, n).unwrap();
    let other = sample(n, &mut rng).chunk;
    let (kept, baseline) = (rms(&decoded, &batch.chunk), rms(&other, &batch.chunk));
    assert!(kept < 0.35 * baseline, "D(s, E(s, a)) misses a by {kept} (two random actions: {baseline})");

    let bytes = laser.state_to_bytes();
    let mut fresh = Laser::new(laser_cfg(), env(), &Device::flex(), 77).unwrap();
    fresh.load_state(&bytes).unwrap();
    assert_eq!(fresh.state_to_bytes(), bytes);
    let mut sampler = |n: usize, rng: &mut dyn RngCore| Some(sample(n, rng));
    let (mut r1, mut r2) = (ChaCha8Rng::seed_from_u64(2), ChaCha8Rng::seed_from_u64(2));
    assert_eq!(laser.periodic_update(&mut sampler, &mut r1).unwrap(), fresh.periodic_update(&mut sampler, &mut r2).unwrap());
    assert_eq!(laser.state_to_bytes(), fresh.state_to_bytes());
    // A PLAS state is not a LASER state.
    let (plas, _) = pretrained_plas(14);
    let err = fresh.load_state(&plas.state_to_bytes()).unwrap_err().to_string();
    assert!(err.contains("LASER"), "{err}");
    let err = Laser::new(LaserConfig { latent_dim: 0, ..laser_cfg() }, env(), &Device::flex(), 0).err().unwrap().to_string();
    assert!(err.contains("laser.latent_dim"), "{err}");
}
