//! Diagnostic (issue 33, "the cost of a cell"): what one periodic update interval of an ACR-TD3
//! run costs the training thread, part by part, on one thread: the `acr.update_interval` TD3
//! updates, the encoder + model step, the decoder step, and the range pass (encoding the
//! `acr.range_batch_size` reference chunks), against the interval's TD3 updates alone (a TD3
//! cell's work).
//!
//! `cargo run --release -p learner --example cell_cost`, with environment variables `TASK`
//! (maze-medium), `RANGE_BATCH` (6666, the grid's at 200k steps), `SET` (`[acr]` overrides
//! separated by `;`), `REPEATS` (5). Prints medians of CPU time per part and a JSON line
//! (`{"probe":"cell_cost",...}`).

use burn::tensor::Device;
use learner::batch::{ChunkBatch, TransitionBatch};
use learner::repr::{Acr, AcrConfig, EnvDims, Representation};
use learner::td3::{Td3Config, Td3Dims, Td3State, update};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn cpu_seconds() -> f64 {
    let mut t = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: a valid out-pointer.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_PROCESS_CPUTIME_ID, &mut t) };
    assert_eq!(rc, 0, "clock_gettime(CLOCK_PROCESS_CPUTIME_ID) failed");
    t.tv_sec as f64 + t.tv_nsec as f64 * 1e-9
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    // SAFETY: no other thread exists yet.
    unsafe { std::env::set_var("RAYON_NUM_THREADS", "1") };
    let task = std::env::var("TASK").unwrap_or_else(|_| "maze-medium".into());
    let spec = protocol::tasks::spec(&task).expect("a built-in task");
    let range_batch: usize = std::env::var("RANGE_BATCH").ok().map_or(6666, |v| v.parse().expect("RANGE_BATCH"));
    let repeats: usize = std::env::var("REPEATS").ok().map_or(5, |v| v.parse().expect("REPEATS"));
    let mut text = format!("range_batch_size = {range_batch}\n");
    if let Ok(set) = std::env::var("SET") {
        for item in set.split(';').filter(|s| !s.trim().is_empty()) {
            text.push_str(item.trim());
            text.push('\n');
        }
    }
    let cfg: AcrConfig = toml::from_str(&text).expect("[acr] overrides");
    let env = EnvDims { obs_dim: spec.obs_dim, act_dim: spec.act_dim, act_low: spec.act_low.clone(), act_high: spec.act_high.clone() };
    let (k, act_dim, obs_dim) = (cfg.k, env.act_dim, env.obs_dim);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut acr = Acr::new(cfg.clone(), env.clone(), &Device::flex(), 1).expect("config");
    let latent = acr.latent_dim();
    let chunk_batch = |n: usize, rng: &mut ChaCha8Rng| {
        let mut b = ChunkBatch { n, k, obs_dim, act_dim, ..ChunkBatch::default() };
        b.s_t = (0..n * obs_dim).map(|_| rng.random_range(-1.0..1.0)).collect();
        b.s_tk = (0..n * obs_dim).map(|_| rng.random_range(-1.0..1.0)).collect();
        b.chunk = (0..n * k * act_dim).map(|_| rng.random_range(-1.0..1.0)).collect();
        b.reward_sum = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
        b
    };
    let reference = chunk_batch(range_batch, &mut rng).chunk;
    let batch = chunk_batch(cfg.batch_size, &mut rng);

    let td3_cfg = Td3Config::default();
    let mut td3 = Td3State::new(td3_cfg.clone(), learner::config::PolicyConfig::default().hidden, Td3Dims { obs_dim, latent_dim: latent, k }, 3.0, 2).expect("td3");
    let n = learner::replay::ReplayConfig::default().batch_size;
    let transitions = TransitionBatch {
        n,
        k,
        obs_dim,
        latent_dim: latent,
        s_t: (0..n * obs_dim).map(|_| rng.random_range(-1.0..1.0)).collect(),
        s_i: (0..n * obs_dim).map(|_| rng.random_range(-1.0..1.0)).collect(),
        z: (0..n * latent).map(|_| rng.random_range(-1.0..1.0)).collect(),
        step: (0..n).map(|i| (i % k) as f32).collect(),
        reward_sum: (0..n).map(|_| rng.random_range(-1.0..0.0)).collect(),
        discount: vec![0.99; n],
        s_next: (0..n * obs_dim).map(|_| rng.random_range(-1.0..1.0)).collect(),
        slot: Vec::new(),
    };

    let time = |f: &mut dyn FnMut()| {
        f(); // warm
        median((0..repeats).map(|_| {
            let c = cpu_seconds();
            f();
            (cpu_seconds() - c) * 1e3
        }).collect())
    };
    let interval = cfg.update_interval;
    let td3_ms = time(&mut || {
        for _ in 0..interval {
            std::hint::black_box(update(&mut td3, &transitions).expect("update"));
        }
    });
    let encoder_ms = time(&mut || {
        std::hint::black_box(acr.encoder_model_step(&batch, None, &mut rng).expect("step"));
    });
    let frozen = acr.frozen_encoder();
    let decoder_ms = time(&mut || {
        std::hint::black_box(acr.decoder_step(&frozen, &batch.chunk, batch.n, &mut rng).expect("step"));
    });
    let range_ms = time(&mut || {
        std::hint::black_box(acr.update_range(&reference, range_batch).expect("range"));
    });
    let state_ms = time(&mut || {
        std::hint::black_box(acr.state_to_bytes());
    });
    let acr_total = td3_ms + encoder_ms + decoder_ms + range_ms + state_ms;
    println!("cell_cost: {task}, k {k}, latent {latent}, range batch {range_batch}; CPU ms per periodic-update interval ({interval} env steps), median of {repeats}");
    println!("  TD3 updates ({interval})     {td3_ms:9.1}");
    println!("  encoder + model step   {encoder_ms:9.1}");
    println!("  decoder step           {decoder_ms:9.1}");
    println!("  range pass             {range_ms:9.1}");
    println!("  state copy (undo)      {state_ms:9.1}");
    println!("  ACR interval / TD3's   {:9.2}x ({:.2}x without the range pass)", acr_total / td3_ms, (acr_total - range_ms) / td3_ms);
    println!(
        "{{\"probe\":\"cell_cost\",\"task\":\"{task}\",\"k\":{k},\"range_batch\":{range_batch},\"td3_interval_ms\":{td3_ms:.2},\"encoder_step_ms\":{encoder_ms:.2},\"decoder_step_ms\":{decoder_ms:.2},\"range_pass_ms\":{range_ms:.2},\"state_copy_ms\":{state_ms:.2},\"ratio\":{:.3},\"ratio_without_range\":{:.3}}}",
        acr_total / td3_ms,
        (acr_total - range_ms) / td3_ms
    );
}
