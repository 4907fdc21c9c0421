//! `cargo bench -p learner --bench relabel`: what relabelling (`acr.relabel`, issue 14) costs
//! per environment step, at Pusher's sizes (obs 23, act 7, latent 7, the paper's encoder) and
//! TD3 batch 100, beside the TD3 update it precedes, in the same run. One thread (rayon pinned
//! as in `acr_update`).
//!
//! At one update per environment step, each step samples 100 `(chunk, i)` pairs and, with
//! `relabel_max_age = 0` after every representation change, re-encodes each distinct sampled
//! chunk (at most 100). With `relabel_max_age = A` a chunk is re-encoded at most once per `A + 1`
//! versions; measured here by replaying the sampling of a full buffer across versions. The
//! alternative, relabelling all of `D` in bulk at every change (`I = 100` steps), is timed
//! too (25 000 chunks: `D` of 10^5 steps at k = 4).
//!
//! Times are CPU time of this thread, median of 5 runs. Prints a table, then one JSON line
//! `{"bench":"relabel",...}`.

use std::time::Instant;

use burn::tensor::Device;
use learner::batch::TransitionBatch;
use learner::replay::{ChunkRecord, ChunkReplay, ReplayDims};
use learner::service::alloc::retain_freed_memory;
use learner::repr::{Acr, AcrConfig, EnvDims, ReprError, Representation};
use learner::td3::{Td3Config, Td3Dims, Td3State, update};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const OBS: usize = 23;
const ACT: usize = 7;
const LATENT: usize = 7;
const K: usize = 4;
const BATCH: usize = 100;
const D_CHUNKS: usize = 25_000;
const REPEATS: usize = 5;
/// Environment steps between representation changes (`acr.update_interval`).
const INTERVAL: u64 = 100;

fn thread_cpu_s() -> f64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: a valid timespec out-pointer.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Median over `REPEATS` of the CPU ms of `f` divided by `per`.
fn ms(per: usize, mut f: impl FnMut()) -> f64 {
    f();
    let mut runs: Vec<f64> = (0..REPEATS)
        .map(|_| {
            let c = thread_cpu_s();
            f();
            (thread_cpu_s() - c) * 1e3 / per as f64
        })
        .collect();
    median(&mut runs)
}

fn main() {
    // SAFETY: no other thread exists yet.
    unsafe { std::env::set_var("RAYON_NUM_THREADS", "1") };
    retain_freed_memory();
    let started = Instant::now();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let env = EnvDims { obs_dim: OBS, act_dim: ACT, act_low: vec![-2.0; ACT], act_high: vec![2.0; ACT] };
    let acr = Acr::new(AcrConfig { k: K, ..AcrConfig::default() }, env, &Device::flex(), 3).unwrap();

    let dims = ReplayDims { k: K, obs_dim: OBS, act_dim: ACT, latent_dim: LATENT };
    let mut d = ChunkReplay::new(dims, D_CHUNKS).unwrap();
    let states: Vec<f32> = (0..(K + 1) * OBS).map(|_| rng.random_range(-1.0..1.0)).collect();
    for _ in 0..D_CHUNKS {
        let chunk: Vec<f32> = (0..K * ACT).map(|_| rng.random_range(-2.0..2.0)).collect();
        d.push(ChunkRecord { states: &states, z: &[0.0; LATENT], chunk: &chunk, rewards: &[0.0; K], terminated: false, truncated: false, policy_version: 1 })
            .unwrap();
    }
    let mut batch = TransitionBatch::default();
    let mut encode = |s: &[f32], c: &[f32], next: &[f32], n: usize| -> Result<Vec<f32>, ReprError> { acr.encode_transitions(s, c, next, n) };

    // One update's relabel, every sampled chunk stale (max_age 0 right after a change; with
    // max_age 0 and a change every 100 steps almost every sample is stale in a large D).
    let mut version = 1;
    let mut encoded = 0;
    let per_update = ms(50, || {
        for _ in 0..50 {
            d.sample_transitions(BATCH, 0.99, &mut rng, &mut batch).unwrap();
            version += 1;
            encoded += d.relabel(&mut batch, version, 0, &mut encode).unwrap();
            acr.range().standardise(&mut batch.z);
        }
    });
    let sampling = ms(50, || {
        for _ in 0..50 {
            d.sample_transitions(BATCH, 0.99, &mut rng, &mut batch).unwrap();
        }
    });

    // max_age A: replay a stretch of the run, one update per step, a new version every
    // INTERVAL steps, and count what is encoded.
    let stretch = |d: &mut ChunkReplay, batch: &mut TransitionBatch, rng: &mut ChaCha8Rng, max_age: u64, version: &mut u64| {
        let steps = 2_000u64;
        let c = thread_cpu_s();
        let mut n = 0;
        for step in 0..steps {
            if step % INTERVAL == 0 {
                *version += 1;
            }
            d.sample_transitions(BATCH, 0.99, rng, batch).unwrap();
            let mut encode = |s: &[f32], c: &[f32], next: &[f32], n: usize| -> Result<Vec<f32>, ReprError> { acr.encode_transitions(s, c, next, n) };
            n += d.relabel(batch, *version, max_age, &mut encode).unwrap();
            acr.range().standardise(&mut batch.z);
        }
        ((thread_cpu_s() - c) * 1e3 / steps as f64, n as f64 / steps as f64)
    };
    let mut ages = Vec::new();
    for max_age in [0u64, 4, 19] {
        // Warm the cache at this setting first, so the stretch sees the steady state.
        version += 100;
        stretch(&mut d, &mut batch, &mut rng, max_age, &mut version);
        let (per_step, chunks) = stretch(&mut d, &mut batch, &mut rng, max_age, &mut version);
        ages.push((max_age, per_step - sampling, chunks));
    }

    // Bulk: every chunk of D at once.
    let all: Vec<f32> = (0..D_CHUNKS).flat_map(|i| d.record(i).unwrap().chunk.to_vec()).collect();
    let bulk = ms(1, || {
        std::hint::black_box(acr.encode_chunks(&all, D_CHUNKS).unwrap());
    });

    // The TD3 update at the same shapes.
    let td3_cfg = Td3Config::default();
    let mut td3 = Td3State::new(td3_cfg, learner::config::PolicyConfig::default().hidden, Td3Dims { obs_dim: OBS, latent_dim: LATENT, k: K }, 1.0, 0).unwrap();
    d.sample_transitions(BATCH, 0.99, &mut rng, &mut batch).unwrap();
    let td3_ms = ms(100, || {
        for _ in 0..100 {
            update(&mut td3, &batch).unwrap();
        }
    });

    println!("relabel: Pusher sizes (obs {OBS}, act {ACT}, latent {LATENT}, k {K}), TD3 batch {BATCH}, D {D_CHUNKS} chunks, one thread, CPU ms");
    println!("| what | ms | per env step (replay ratio 1) | vs TD3 update |");
    println!("|---|---|---|---|");
    println!("| TD3 update | {td3_ms:.3} | {td3_ms:.3} | 1.00 |");
    println!("| relabel one batch, all stale (encode ≤ {BATCH} chunks, standardise) | {:.3} | {:.3} | {:.2} |", per_update - sampling, per_update - sampling, (per_update - sampling) / td3_ms);
    for (age, per_step, chunks) in &ages {
        println!("| relabel, max_age {age}, a change every {INTERVAL} steps ({chunks:.1} chunks encoded per step) | | {per_step:.3} | {:.2} |", per_step / td3_ms);
    }
    println!("| bulk: all of D once per change | {bulk:.1} | {:.3} | {:.2} |", bulk / INTERVAL as f64, bulk / INTERVAL as f64 / td3_ms);
    println!("(sampling a batch: {sampling:.3} ms, left out of the relabel rows; {encoded} chunks encoded in the first row's runs; {:.0} s in all)", started.elapsed().as_secs_f64());
    println!(
        "{}",
        serde_json::json!({
            "bench": "relabel", "td3_update_ms": td3_ms, "relabel_batch_ms": per_update - sampling,
            "relabel_per_step_ms": ages.iter().map(|(a, p, c)| serde_json::json!({"max_age": a, "ms": p, "chunks": c})).collect::<Vec<_>>(),
            "bulk_d_ms": bulk, "bulk_per_step_ms": bulk / INTERVAL as f64,
        })
    );
}
