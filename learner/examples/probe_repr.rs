//! Diagnostic: pre-trains ACR on 5000 random chunks of a task (in-process, no actors) and
//! reports what the representation keeps of the chunks' effects.
//!
//! `cargo run --release -p learner --example probe_repr`, with environment variables
//! `TASK` (reacher-vertical), `LATENT` (latent_dim; act_dim), `STEPS` (`T_E` = `T_D`, 3000),
//! `ACB=0` (ablation w/o ACB metric), `BOTH=1` (`encoder_prediction_loss`), `MODEL_LR`.
//!
//! The last line is the one that matters: from the same simulator state, the distance between
//! `s_{t+k}` after a random chunk `c` and after `D(E(c))`, against the distance after another
//! random chunk `c'`. A representation the latent policy can act through must make the first far
//! smaller than the second.
use learner::batch::ChunkBatch;
use learner::replay::{ChunkRecord, ChunkReplay, ReplayDims};
use learner::repr::{Acr, AcrConfig, EnvDims, Representation};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn main() {
    let task = std::env::var("TASK").unwrap_or("reacher-vertical".into());
    let latent: Option<usize> = std::env::var("LATENT").ok().map(|v| v.parse().unwrap());
    let steps: usize = std::env::var("STEPS").ok().map(|v| v.parse().unwrap()).unwrap_or(3000);
    let mut env = actors::envs::make(&task).unwrap();
    let spec = env.spec().clone();
    let k = 4;
    let (obs_dim, act_dim) = (spec.obs_dim, spec.act_dim);
    let mut cfg = AcrConfig::default();
    cfg.k = k;
    cfg.latent_dim = latent;
    cfg.pretrain_encoder_steps = steps;
    cfg.pretrain_decoder_steps = steps;
    cfg.range_batch_size = 2000;
    if std::env::var("ACB").as_deref() == Ok("0") { cfg.acb_loss = false; }
    if std::env::var("BOTH").as_deref() == Ok("1") { cfg.encoder_prediction_loss = true; }
    if let Ok(v) = std::env::var("MODEL_LR") { cfg.model_lr = v.parse().unwrap(); }
    let ld = cfg.latent_dim_for(act_dim);
    let dims = ReplayDims { k, obs_dim, act_dim, latent_dim: ld };
    let mut d_r = ChunkReplay::new(dims, 5000).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    env.reset(Some(1));
    let z = vec![0.0f32; ld];
    while d_r.len() < 5000 {
        let mut states = env.obs().to_vec();
        let mut chunk = vec![0.0f32; k * act_dim];
        for (j, c) in chunk.iter_mut().enumerate() {
            let d = j % act_dim;
            *c = rng.random_range(spec.act_low[d]..spec.act_high[d]);
        }
        let mut rewards = vec![];
        let mut trunc = false;
        for i in 0..k {
            let s = env.step(&chunk[i * act_dim..(i + 1) * act_dim]).unwrap();
            states.extend_from_slice(s.obs);
            rewards.push(s.reward);
            if s.truncated { trunc = true; break; }
        }
        d_r.push(ChunkRecord { states: &states, z: &z, chunk: &chunk, rewards: &rewards, terminated: false, truncated: trunc, policy_version: 0 }).unwrap();
        if trunc { env.reset(None); }
    }
    let env_dims = EnvDims { obs_dim, act_dim, act_low: spec.act_low.clone(), act_high: spec.act_high.clone() };
    let mut acr = Acr::new(cfg, env_dims, &burn::tensor::Device::flex(), 7).unwrap();
    let mut sampler = |n: usize, rng: &mut dyn rand::RngCore| {
        let mut b = ChunkBatch::default();
        d_r.sample_chunks(n, 0.99, rng, &mut b).unwrap();
        Some(b)
    };
    let t = std::time::Instant::now();
    let rep = acr.pretrain(&mut sampler, &mut rng).unwrap();
    eprintln!("pretrain {:.1}s first {:?} last {:?}", t.elapsed().as_secs_f64(), rep.first.scalars(), rep.last.scalars());
    let r = acr.range().clone();
    println!("range mu {:?} sigma {:?} b {}", r.mu, r.sigma, r.b);
    // Random chunks: reconstruction D(E(c)) vs c.
    let mut b = ChunkBatch::default();
    d_r.sample_chunks(1000, 0.99, &mut rng, &mut b).unwrap();
    let lat = acr.encode(&b.chunk, 1000).unwrap();
    let rec = acr.decode(&lat, 1000).unwrap();
    let mse: f32 = rec.iter().zip(&b.chunk).map(|(a, c)| (a - c).powi(2)).sum::<f32>() / rec.len() as f32;
    let zs: Vec<f32> = lat.chunks(ld).flat_map(|row| row.iter().enumerate().map(|(d, v)| (v - r.mu[d]) / r.sigma[d]).collect::<Vec<_>>()).collect();
    let mut absz: Vec<f32> = zs.iter().map(|v| v.abs()).collect();
    absz.sort_by(|a, b| a.partial_cmp(b).unwrap());
    println!("random chunks: D(E(c)) mse per action {:.4} (uniform var {:.4}); |z| p50 {:.2} p90 {:.2} p99 {:.2} max {:.2}", mse,
        (spec.act_high[0]-spec.act_low[0]).powi(2)/12.0, absz[absz.len()/2], absz[absz.len()*9/10], absz[absz.len()*99/100], absz[absz.len()-1]);
    // Decoded set: z uniform in [-b, b]^ld.
    let m = 4000;
    let zq: Vec<f32> = (0..m * ld).map(|_| rng.random_range(-r.b..r.b)).collect();
    let cb = r.latent_from_z(&zq);
    let dec = acr.decode(&cb, m).unwrap();
    for d in 0..act_dim {
        let vals: Vec<f32> = dec.chunks(act_dim).map(|a| a[d]).collect();
        let mn = vals.iter().cloned().fold(f32::MAX, f32::min);
        let mx = vals.iter().cloned().fold(f32::MIN, f32::max);
        let mean_abs = vals.iter().map(|v| v.abs()).sum::<f32>() / vals.len() as f32;
        println!("decoded action dim {d}: min {mn:.2} max {mx:.2} mean|a| {mean_abs:.2}");
    }
    // Constant chunks (a,a,a,a) with a random in the box: distance to nearest decoded chunk, and to D(E(c)).
    let nconst = 200;
    let mut consts = vec![0.0f32; nconst * k * act_dim];
    for i in 0..nconst {
        let a: Vec<f32> = (0..act_dim).map(|d| rng.random_range(spec.act_low[d]..spec.act_high[d])).collect();
        for s in 0..k { consts[(i * k + s) * act_dim..(i * k + s + 1) * act_dim].copy_from_slice(&a); }
    }
    let lc = acr.encode(&consts, nconst).unwrap();
    let rc = acr.decode(&lc, nconst).unwrap();
    let kd = k * act_dim;
    let mut nearest = 0.0; let mut through = 0.0;
    for i in 0..nconst {
        let c = &consts[i * kd..(i + 1) * kd];
        let best = dec.chunks(kd).map(|x| x.iter().zip(c).map(|(a, b)| (a - b).powi(2)).sum::<f32>()).fold(f32::MAX, f32::min);
        nearest += best / kd as f32;
        through += rc[i * kd..(i + 1) * kd].iter().zip(c).map(|(a, b)| (a - b).powi(2)).sum::<f32>() / kd as f32;
    }
    let zero = vec![0.0f32; kd];
    let lz = acr.encode(&zero, 1).unwrap();
    let rz = acr.decode(&lz, 1).unwrap();
    let sq = |x: &[f32]| x.iter().map(|a| a * a).sum::<f32>() / x.len() as f32;
    let min_sq = dec.chunks(kd).map(|x| sq(x)).fold(f32::MAX, f32::min);
    let mean_sq = dec.chunks(kd).map(|x| sq(x)).sum::<f32>() / m as f32;
    println!("zero chunk: D(E(0)) mean a^2 {:.4}; decoded set mean a^2 {:.4} min {:.4}; D(E(c)) on random c mean a^2 {:.4}",
        sq(&rz), mean_sq, min_sq, rec.chunks(kd).map(|x| sq(x)).sum::<f32>() / 1000.0);
    println!("constant chunks: nearest decoded mse {:.4}, D(E(c)) mse {:.4}", nearest / nconst as f32, through / nconst as f32);

    // Effect fidelity: from the same state, run c and D(E(c)) (and a random c' as a baseline).
    let trials = 300;
    let mut st_chunks = vec![0.0f32; trials * kd];
    let mut alt = vec![0.0f32; trials * kd];
    for v in st_chunks.iter_mut().enumerate() { let d = v.0 % act_dim; *v.1 = rng.random_range(spec.act_low[d]..spec.act_high[d]); }
    for v in alt.iter_mut().enumerate() { let d = v.0 % act_dim; *v.1 = rng.random_range(spec.act_low[d]..spec.act_high[d]); }
    let lat_t = acr.encode(&st_chunks, trials).unwrap();
    let rec_t = acr.decode(&lat_t, trials).unwrap();
    let zero_c = vec![0.0f32; kd];
    let mut run = |seed: u64, prefix: usize, c: &[f32]| -> (Vec<f32>, f32) {
        env.reset(Some(seed));
        let mut prng = ChaCha8Rng::seed_from_u64(seed);
        for _ in 0..prefix {
            let a: Vec<f32> = (0..act_dim).map(|d| prng.random_range(spec.act_low[d]..spec.act_high[d])).collect();
            env.step(&a).unwrap();
        }
        let mut r = 0.0;
        for i in 0..k { r += env.step(&c[i * act_dim..(i + 1) * act_dim]).unwrap().reward; }
        (env.obs().to_vec(), r)
    };
    let mut e_rec = 0.0; let mut e_alt = 0.0; let mut e_zero = 0.0; let mut r_rec = 0.0; let mut r_alt = 0.0;
    for t in 0..trials {
        let seed = 1000 + t as u64;
        let prefix = (t * 7) % 80;
        let (s0, r0) = run(seed, prefix, &st_chunks[t * kd..(t + 1) * kd]);
        let (s1, r1) = run(seed, prefix, &rec_t[t * kd..(t + 1) * kd]);
        let (s2, r2) = run(seed, prefix, &alt[t * kd..(t + 1) * kd]);
        let (s3, _) = run(seed, prefix, &zero_c);
        let dist = |a: &[f32], b: &[f32]| a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum::<f32>().sqrt();
        e_rec += dist(&s0, &s1); e_alt += dist(&s0, &s2); e_zero += dist(&s0, &s3);
        r_rec += (r0 - r1).abs(); r_alt += (r0 - r2).abs();
    }
    let n = trials as f32;
    println!("effect of c vs D(E(c)): |ds_k| {:.3} |dR| {:.3};  vs random c': |ds_k| {:.3} |dR| {:.3};  vs zero chunk |ds_k| {:.3}", e_rec / n, r_rec / n, e_alt / n, r_alt / n, e_zero / n);
}
