//! Diagnostic: pre-trains ACR in-process (no actors) on random chunks of a real task and
//! measures what the representation keeps of a chunk's effect, and what chunks the policy's box
//! decodes to.
//!
//! `cargo run --release -p learner --example probe_repr`, with environment variables:
//! - `TASK` (reacher-vertical), `SEED` (0: the chunks, the networks and the probes),
//! - `CHUNKS` (random chunks in `D_r`, 5000), `STEPS` (`T_E` = `T_D`, 3000), `SCALE_MIN` (1:
//!   `D_r`'s chunks as `schedule.random_scale_min` draws them),
//! - `SET`: `[acr]` overrides separated by `;`, e.g.
//!   `SET='latent_dim=4;encoder_prediction_loss=true;state_scale="standardised"'`
//!   (`range_batch_size` defaults to 2000 here).
//!
//! It prints a few readable lines and one final JSON line (`{"probe":"repr",...}`) with:
//! - `fidelity`: from the same simulator state, `‖s_{t+k}(c) − s_{t+k}(D(E(c)))‖` over
//!   `‖s_{t+k}(c) − s_{t+k}(c')‖` for random chunks `c`, `c'` (mean over 300 states; 0: the
//!   decoded chunk has its original's effect, about 1: nothing of it is left), and
//!   `reward_fidelity` the same for the chunk's return;
//! - `box_a2`: mean `a²` of chunks decoded from `z` uniform over the policy's box `[−b, b]`,
//!   `zero_a2`: mean `a²` of `D(E(0))`, `random_a2`: of uniform random chunks (for scale), and
//!   `box_min_a2`: the gentlest decoded chunk of the box sample;
//! - `small_fidelity`, `small_reward_fidelity`: the same two fidelities for small chunks (every
//!   action shrunk to 0.1 of its offset from the box's centre: the fine control a high-gear arm
//!   needs), and `recon_rel` / `small_recon_rel`: `‖D(E(c)) − c‖ / ‖c‖` at both scales;
//! - `b` and the quantiles of `|z|` over random chunks;
//! - `box_inverse_rms`: the RMS of `E(D(μ + σz)) − z` in standardised coordinates over the box
//!   sample (`box_rms` of `z` and `box_again_rms` of the re-encodings for scale): how well the
//!   decoder's one-sided inverse holds where the policy acts. Relabelling re-encodes the
//!   policy's own chunks, so where it does not hold, the critic's data land elsewhere than the
//!   policy's choices.
use learner::batch::ChunkBatch;
use learner::replay::{ChunkRecord, ChunkReplay, ReplayDims};
use learner::repr::{Acr, AcrConfig, EnvDims, Representation};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn var(name: &str, default: &str) -> String {
    std::env::var(name).unwrap_or_else(|_| default.to_string())
}

fn main() {
    let task = var("TASK", "reacher-vertical");
    let seed: u64 = var("SEED", "0").parse().expect("SEED: an integer");
    let n_chunks: usize = var("CHUNKS", "5000").parse().expect("CHUNKS: an integer");
    let steps: usize = var("STEPS", "3000").parse().expect("STEPS: an integer");
    let overrides = var("SET", "");
    // `D_r`'s chunks as `schedule.random_scale_min` makes the actors draw them: uniform over the
    // action box (1, the paper's random policy), or each chunk shrunk towards the box's centre
    // by a factor log-uniform in [SCALE_MIN, 1].
    let scale_min: f32 = var("SCALE_MIN", "1").parse().expect("SCALE_MIN: a number in (0, 1]");
    let mut table = format!("pretrain_encoder_steps = {steps}\npretrain_decoder_steps = {steps}\nrange_batch_size = 2000\n");
    for item in overrides.split(';').map(str::trim).filter(|s| !s.is_empty()) {
        table.push_str(item);
        table.push('\n');
    }
    let cfg: AcrConfig = toml::from_str(&table).unwrap_or_else(|e| panic!("SET: not valid [acr] fields: {e}"));

    let mut env = actors::envs::make(&task).unwrap();
    let spec = env.spec().clone();
    let (k, obs_dim, act_dim) = (cfg.k, spec.obs_dim, spec.act_dim);
    let kd = k * act_dim;
    let ld = cfg.latent_dim_for(act_dim);
    let dims = ReplayDims { k, obs_dim, act_dim, latent_dim: ld };
    let mut d_r = ChunkReplay::new(dims, n_chunks).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let random_chunk = |rng: &mut ChaCha8Rng| -> Vec<f32> {
        (0..kd).map(|j| rng.random_range(spec.act_low[j % act_dim]..spec.act_high[j % act_dim])).collect()
    };
    env.reset(Some(seed + 1));
    let z = vec![0.0f32; ld];
    while d_r.len() < n_chunks {
        let mut states = env.obs().to_vec();
        let mut chunk = random_chunk(&mut rng);
        if scale_min < 1.0 {
            let f = rng.random_range(scale_min.ln()..=0.0).exp();
            for (j, v) in chunk.iter_mut().enumerate() {
                let mid = 0.5 * (spec.act_low[j % act_dim] + spec.act_high[j % act_dim]);
                *v = mid + f * (*v - mid);
            }
        }
        let mut rewards = vec![];
        let mut truncated = false;
        for i in 0..k {
            let s = env.step(&chunk[i * act_dim..(i + 1) * act_dim]).unwrap();
            states.extend_from_slice(s.obs);
            rewards.push(s.reward);
            if s.truncated {
                truncated = true;
                break;
            }
        }
        d_r.push(ChunkRecord { states: &states, z: &z, chunk: &chunk, rewards: &rewards, terminated: false, truncated, policy_version: 0 })
            .unwrap();
        if truncated {
            env.reset(None);
        }
    }
    let env_dims = EnvDims { obs_dim, act_dim, act_low: spec.act_low.clone(), act_high: spec.act_high.clone() };
    let mut acr = Acr::new(cfg.clone(), env_dims, &burn::tensor::Device::flex(), 7 + seed).unwrap();
    let mut sampler = |n: usize, rng: &mut dyn rand::RngCore| {
        let mut b = ChunkBatch::default();
        d_r.sample_chunks(n, cfg.gamma, rng, &mut b).unwrap();
        Some(b)
    };
    let t = std::time::Instant::now();
    let rep = acr.pretrain(&mut sampler, &mut rng).unwrap();
    eprintln!("pretrain {:.1}s first {:?} last {:?}", t.elapsed().as_secs_f64(), rep.first.scalars(), rep.last.scalars());
    let r = acr.range().clone();

    // |z| of random chunks under the range.
    let m = 2000;
    let c: Vec<f32> = (0..m).flat_map(|_| random_chunk(&mut rng)).collect();
    let mut lat = acr.encode_chunks(&c, m).unwrap();
    let raw = lat.clone();
    for row in lat.chunks_mut(ld) {
        for ((v, mu), s) in row.iter_mut().zip(&r.mu).zip(&r.sigma) {
            *v = ((*v - mu) / s).abs();
        }
    }
    lat.sort_by(f32::total_cmp);
    let q = |p: f64| lat[((p * lat.len() as f64) as usize).min(lat.len() - 1)];

    // The chunks of the policy's box, of the zero chunk, and of random chunks.
    let sq = |x: &[f32]| x.iter().map(|a| a * a).sum::<f32>() as f64 / x.len() as f64;
    let zs: Vec<f32> = (0..m * ld).map(|_| rng.random_range(-r.b..=r.b)).collect();
    let boxed = acr.decode_latents(&r.latent_from_z(&zs), m).unwrap();
    let box_a2 = boxed.chunks(kd).map(sq).sum::<f64>() / m as f64;
    let box_min_a2 = boxed.chunks(kd).map(sq).fold(f64::MAX, f64::min);
    // The one-sided inverse over the box: how far E(D(μ + σu)) lands from μ + σu, in the
    // standardised coordinates the policy and (with relabelling) the critic use: RMS of
    // z' − u per dimension, and the RMS of u itself for scale.
    let mut z_again = acr.encode_chunks(&boxed, m).unwrap();
    r.standardise(&mut z_again);
    let rms = |v: &mut dyn Iterator<Item = f64>| { let (s, n) = v.fold((0.0, 0usize), |(s, n), x| (s + x * x, n + 1)); (s / n as f64).sqrt() };
    let box_inverse_rms = rms(&mut z_again.iter().zip(&zs).map(|(a, b)| f64::from(a - b)));
    let box_rms = rms(&mut zs.iter().map(|&v| f64::from(v)));
    let box_again_rms = rms(&mut z_again.iter().map(|&v| f64::from(v)));
    let zero = vec![0.0f32; kd];
    let zero_a2 = sq(&acr.decode_latents(&acr.encode_chunks(&zero, 1).unwrap(), 1).unwrap());
    let random_a2 = sq(&c);
    let through = acr.decode_latents(&raw, m).unwrap();
    let recon_mse = through.iter().zip(&c).map(|(a, b)| f64::from(a - b).powi(2)).sum::<f64>() / c.len() as f64;

    // Effect fidelity: from the same state, run c, D(E(c)) and a random c', for chunks at the
    // full scale of the action box (`scale` 1) and for small ones (`scale` 0.1: every action
    // times 0.1 around the box's centre, the fine control a high-gear arm needs).
    let trials = 300;
    let scaled = |c: Vec<f32>, scale: f32| -> Vec<f32> {
        c.iter()
            .enumerate()
            .map(|(j, v)| {
                let (lo, hi) = (spec.act_low[j % act_dim], spec.act_high[j % act_dim]);
                let mid = 0.5 * (lo + hi);
                mid + scale * (v - mid)
            })
            .collect()
    };
    let mut run = |state_seed: u64, prefix: usize, chunk: &[f32]| -> (Vec<f32>, f32) {
        env.reset(Some(state_seed));
        let mut prng = ChaCha8Rng::seed_from_u64(state_seed);
        for _ in 0..prefix {
            let a: Vec<f32> = (0..act_dim).map(|d| prng.random_range(spec.act_low[d]..spec.act_high[d])).collect();
            env.step(&a).unwrap();
        }
        let mut ret = 0.0;
        for i in 0..k {
            ret += env.step(&chunk[i * act_dim..(i + 1) * act_dim]).unwrap().reward;
        }
        (env.obs().to_vec(), ret)
    };
    let dist = |a: &[f32], b: &[f32]| a.iter().zip(b).map(|(x, y)| f64::from(x - y).powi(2)).sum::<f64>().sqrt();
    // (effect fidelity, reward fidelity, RMS of D(E(c)) − c over RMS of c).
    let mut fidelity_at = |scale: f32, rng: &mut ChaCha8Rng| -> (f64, f64, f64) {
        let originals = scaled((0..trials).flat_map(|_| random_chunk(rng)).collect(), scale);
        let others = scaled((0..trials).flat_map(|_| random_chunk(rng)).collect(), scale);
        let decoded = acr.decode_latents(&acr.encode_chunks(&originals, trials).unwrap(), trials).unwrap();
        let (mut e_rec, mut e_alt, mut r_rec, mut r_alt) = (0.0, 0.0, 0.0, 0.0);
        for t in 0..trials {
            let state_seed = 1000 + 7919 * seed + t as u64;
            let prefix = (t * 7) % 80;
            let row = t * kd..(t + 1) * kd;
            let (s0, r0) = run(state_seed, prefix, &originals[row.clone()]);
            let (s1, r1) = run(state_seed, prefix, &decoded[row.clone()]);
            let (s2, r2) = run(state_seed, prefix, &others[row]);
            e_rec += dist(&s0, &s1);
            e_alt += dist(&s0, &s2);
            r_rec += f64::from(r0 - r1).abs();
            r_alt += f64::from(r0 - r2).abs();
        }
        let err = decoded.iter().zip(&originals).map(|(a, b)| f64::from(a - b).powi(2)).sum::<f64>();
        let norm = originals.iter().map(|a| f64::from(*a).powi(2)).sum::<f64>();
        (e_rec / e_alt, r_rec / r_alt, (err / norm).sqrt())
    };
    let (fidelity, reward_fidelity, recon_rel) = fidelity_at(1.0, &mut rng);
    let (small_fidelity, small_reward_fidelity, small_recon_rel) = fidelity_at(0.1, &mut rng);
    println!("{task} seed {seed} [{}]: b {:.2}, |z| p50 {:.2} p90 {:.2} p99 {:.2} max {:.2}", overrides, r.b, q(0.5), q(0.9), q(0.99), q(1.0));
    println!("  effect fidelity {fidelity:.3}, reward fidelity {reward_fidelity:.3}, |D(E(c)) − c| / |c| {recon_rel:.3}");
    println!("  small chunks (0.1 ×): effect fidelity {small_fidelity:.3}, reward fidelity {small_reward_fidelity:.3}, |D(E(c)) − c| / |c| {small_recon_rel:.3}");
    println!("  box inverse: RMS of E(D(z)) − z {box_inverse_rms:.3} (z's RMS {box_rms:.3}, E(D(z))'s {box_again_rms:.3})");
    println!("  mean a²: box {box_a2:.3} (gentlest {box_min_a2:.3}), D(E(0)) {zero_a2:.3}, random chunks {random_a2:.3}; D(E(c)) mse {recon_mse:.3}");
    println!(
        "{}",
        serde_json::json!({
            "probe": "repr", "task": task, "seed": seed, "set": overrides, "scale_min": scale_min, "chunks": n_chunks, "steps": steps,
            "latent_dim": ld, "b": r.b, "abs_z_p50": q(0.5), "abs_z_p99": q(0.99), "abs_z_max": q(1.0),
            "fidelity": fidelity, "reward_fidelity": reward_fidelity, "recon_rel": recon_rel,
            "small_fidelity": small_fidelity, "small_reward_fidelity": small_reward_fidelity, "small_recon_rel": small_recon_rel, "box_a2": box_a2, "box_min_a2": box_min_a2,
            "zero_a2": zero_a2, "random_a2": random_a2, "recon_mse": recon_mse,
            "box_inverse_rms": box_inverse_rms, "box_rms": box_rms, "box_again_rms": box_again_rms,
            "pretrain_s": t.elapsed().as_secs_f64(),
        })
    );
}
