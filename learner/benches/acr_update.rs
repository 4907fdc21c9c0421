//! `cargo bench -p learner --bench acr_update`: one ACR encoder + model update step (Eq. 2–3
//! and the model loss, with both optimiser steps) at batch 100, `k` 4 and 8, Pusher sizes
//! (obs 23, act 7, latent 7), model width 128, feed-forward 512; one decoder step (Eq. 4); the
//! floating-point operations of each and the floor they imply at this machine's measured
//! matrix speed. One thread: burn-flex parallelises its GEMMs through rayon, so the global rayon
//! pool is pinned to one thread (`RAYON_NUM_THREADS=1`, set before burn first runs) and the
//! process's thread count is printed as a check.
//!
//! The encoder + model step is timed on the default path (`learner/src/repr/fast/`, the plain-Rust
//! forward and backward, whose matrix products call the `gemm` crate on one thread) and, for
//! `k` 4, on the burn reference (`StepBackend::Burn`) in the same run. The decoder step is
//! burn's.
//!
//! Times are per step, median of 5 runs of 60 steps. The machine is shared (2 cores, other
//! builds), so both the process CPU time (what the one thread actually ran; the headline
//! figures) and the wall time are reported, with the load average.
//!
//! `--profile SECS` runs only the default `k` 4 step, for SECS seconds, and prints its CPU time
//! per step: a target for `perf record`.
//!
//! The CVAE's training step (issue 38: `cvae_b100_ms`, its wall `cvae_b100_wall_ms`) at the same
//! sizes, single-step, batch 100, on burn-flex, and its periodic update with the range's 5000
//! sampled encodings (`cvae_periodic_ms`).
//!
//! Every other representation's training step at batch 100 too (issue 38), on burn-flex, freed
//! memory retained: PLAS's and LASER's VAE step (`plas_b100_ms`, `laser_b100_ms`), PGRA's
//! (`pgra_b100_ms`), MERLION's encoder-and-models step plus its decoder step
//! (`merlion_b100_ms`), and DynE's VAE step and its action-decoder step, at its width 400
//! (`dyne_vae_b100_ms`,
//! `dyne_decoder_b100_ms`: DynE has no step outside its stage 1, so each is a stage 1 of 60 such
//! steps less a stage 1 of none, divided by 60).
//!
//! Prints a table, then one JSON line:
//! `{"bench":"acr_update","k4_b100_ms":…,"k8_b100_ms":…,"decoder_b100_ms":…,"floor_k4_b100_ms":…}`.

use std::time::Instant;

use burn::tensor::{Device, Tensor, TensorData};
use learner::batch::ChunkBatch;
use learner::service::alloc::retain_freed_memory;
use learner::repr::{
    Acr, AcrConfig, Cvae, CvaeConfig, Dyne, DyneConfig, EnvDims, Laser, LaserConfig, Merlion, MerlionConfig, PairSource, Pgra,
    PgraConfig, Plas, PlasConfig, Representation, StepBackend,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const OBS_DIM: usize = 23;
const ACT_DIM: usize = 7;
const BATCH: usize = 100;
const WARMUP: usize = 15;
const STEPS: usize = 60;
const REPEATS: usize = 5;

fn pusher_env() -> EnvDims {
    EnvDims {
        obs_dim: OBS_DIM,
        act_dim: ACT_DIM,
        act_low: vec![-2.0; ACT_DIM],
        act_high: vec![2.0; ACT_DIM],
    }
}

fn random_batch(n: usize, k: usize, rng: &mut ChaCha8Rng) -> ChunkBatch {
    let mut u = |len: usize| {
        (0..len)
            .map(|_| rng.random_range(-1.0f32..1.0))
            .collect::<Vec<_>>()
    };
    ChunkBatch {
        n,
        k,
        obs_dim: OBS_DIM,
        act_dim: ACT_DIM,
        s_t: u(n * OBS_DIM),
        chunk: u(n * k * ACT_DIM),
        reward_sum: u(n),
        s_tk: u(n * OBS_DIM),
    }
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[v.len() / 2]
}

#[repr(C)]
struct Timespec {
    tv_sec: i64,
    tv_nsec: i64,
}

unsafe extern "C" {
    fn clock_gettime(clock_id: i32, tp: *mut Timespec) -> i32;
}

/// CPU time of this process in seconds (`CLOCK_PROCESS_CPUTIME_ID`): the time its one thread
/// actually ran, which other work on the shared cores does not inflate as it does wall time.
fn cpu_seconds() -> f64 {
    let mut ts = Timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: a valid out-pointer; clock 2 is CLOCK_PROCESS_CPUTIME_ID on Linux.
    let rc = unsafe { clock_gettime(2, &mut ts) };
    assert_eq!(rc, 0, "clock_gettime(CLOCK_PROCESS_CPUTIME_ID) failed");
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

/// Per-step times in ms: (wall median, wall min, wall max, CPU-time median) over `REPEATS`
/// runs of `STEPS` steps each, after a warm-up.
fn time_ms(mut step: impl FnMut()) -> (f64, f64, f64, f64) {
    for _ in 0..WARMUP {
        step();
    }
    let mut runs = Vec::with_capacity(REPEATS);
    let mut cpu = Vec::with_capacity(REPEATS);
    for _ in 0..REPEATS {
        let (t, c) = (Instant::now(), cpu_seconds());
        for _ in 0..STEPS {
            step();
        }
        runs.push(t.elapsed().as_secs_f64() * 1e3 / STEPS as f64);
        cpu.push((cpu_seconds() - c) * 1e3 / STEPS as f64);
    }
    let min = runs.iter().copied().fold(f64::INFINITY, f64::min);
    let max = runs.iter().copied().fold(0.0, f64::max);
    (median(&mut runs), min, max, median(&mut cpu))
}

/// Forward matmul FLOPs of the encoder for one chunk. `pruned`: only the last token through
/// the last block's query, output projection and feed-forward, as the plain-Rust step
/// computes (burn's `CausalTransformer` computes the query of every token).
fn encoder_forward_flops(cfg: &AcrConfig, latent: usize, pruned: bool) -> f64 {
    let (k, d, ff) = (cfg.k as f64, cfg.d_model as f64, cfg.d_ff as f64);
    let mut f = 2.0 * k * ACT_DIM as f64 * d; // token embedding
    for layer in 0..cfg.n_layers {
        let q_rows = if pruned && layer + 1 == cfg.n_layers {
            1.0
        } else {
            k
        };
        f += 2.0 * k * d * 2.0 * d + 2.0 * q_rows * d * d; // K, V for all tokens, Q for the query rows
        f += 2.0 * q_rows * k * d * 2.0; // scores and context
        f += 2.0 * q_rows * d * d; // output projection
        f += 2.0 * q_rows * d * ff * 2.0; // feed-forward
    }
    f + 2.0 * d * latent as f64 // head
}

/// Forward FLOPs of `P̂` and `R̂` for one row.
fn models_forward_flops(cfg: &AcrConfig, latent: usize) -> f64 {
    let (i, h) = ((OBS_DIM + latent) as f64, cfg.model_hidden as f64);
    2.0 * (i * h + h * OBS_DIM as f64) + 2.0 * (i * h + h * h + h)
}

/// FLOPs of one encoder + model step: forward, and backward at twice the forward; the models
/// run with gradients on the `c̄_i` rows and, for `d̂`, without on the `c̄_j` rows.
fn encoder_step_flops(cfg: &AcrConfig, latent: usize, pruned: bool) -> f64 {
    let chunks = match cfg.pair_source {
        PairSource::Shuffled => BATCH,
        PairSource::Independent => 2 * BATCH,
    } as f64;
    3.0 * chunks * encoder_forward_flops(cfg, latent, pruned)
        + 4.0 * BATCH as f64 * models_forward_flops(cfg, latent)
}

/// FLOPs of one decoder step: `E(c)` forward (no grad), `D` forward + backward, `E(c*)`
/// forward + input backward (no weight gradients: about twice the forward).
fn decoder_step_flops(cfg: &AcrConfig, latent: usize) -> f64 {
    let e = encoder_forward_flops(cfg, latent, true);
    let mut dims = vec![latent];
    dims.extend(std::iter::repeat_n(
        cfg.decoder_hidden,
        cfg.decoder_layers - 1,
    ));
    dims.push(cfg.k * ACT_DIM);
    let dec: f64 = dims.windows(2).map(|w| 2.0 * (w[0] * w[1]) as f64).sum();
    BATCH as f64 * (e + 3.0 * dec + 3.0 * e)
}

/// Best burn-flex GEMM rate (GFLOP/s) over the encoder's main shapes, on one thread.
fn matmul_gflops(device: &Device) -> Vec<(String, f64)> {
    let shapes = [
        (400, 128, 384),
        (400, 128, 512),
        (400, 512, 128),
        (512, 400, 128),
    ];
    let mut out = Vec::new();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for (m, kk, n) in shapes {
        let a: Vec<f32> = (0..m * kk).map(|_| rng.random_range(-1.0..1.0)).collect();
        let b: Vec<f32> = (0..kk * n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let a = Tensor::<2>::from_data(TensorData::new(a, [m, kk]), device);
        let b = Tensor::<2>::from_data(TensorData::new(b, [kk, n]), device);
        let (_, _, _, ms) = time_ms(|| {
            let c = a.clone().matmul(b.clone());
            std::hint::black_box(c.into_data());
        });
        out.push((
            format!("{m}x{kk}x{n}"),
            2.0 * (m * kk * n) as f64 / (ms * 1e6),
        ));
    }
    out
}

fn load_average() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "?".into())
}

fn threads() -> String {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("Threads:"))
                .map(|l| l.trim_start_matches("Threads:").trim().to_string())
        })
        .unwrap_or_else(|| "?".into())
}

fn encoder_case(cfg: &AcrConfig, device: &Device, backend: StepBackend) -> (f64, f64, f64, f64) {
    let mut acr = Acr::new(cfg.clone(), pusher_env(), device, 7).expect("valid bench config");
    acr.set_step_backend(backend);
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let batch = random_batch(BATCH, cfg.k, &mut rng);
    let second = random_batch(BATCH, cfg.k, &mut rng);
    time_ms(|| {
        let j = match cfg.pair_source {
            PairSource::Shuffled => None,
            PairSource::Independent => Some(second.chunk.as_slice()),
        };
        std::hint::black_box(acr.encoder_model_step(&batch, j, &mut rng).expect("step"));
    })
}

/// `--profile SECS`: only the default k4 step, repeated for SECS seconds, for a profiler.
fn profile_seconds() -> Option<f64> {
    let args: Vec<String> = std::env::args().collect();
    let i = args.iter().position(|a| a == "--profile")?;
    let secs = args.get(i + 1).and_then(|v| v.parse::<f64>().ok());
    Some(secs.unwrap_or_else(|| panic!("--profile needs a number of seconds")))
}

fn profile_k4(device: &Device, secs: f64) {
    let cfg = AcrConfig {
        k: 4,
        ..AcrConfig::default()
    };
    let mut acr = Acr::new(cfg.clone(), pusher_env(), device, 7).expect("valid bench config");
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let batch = random_batch(BATCH, cfg.k, &mut rng);
    let (t, c) = (Instant::now(), cpu_seconds());
    let mut steps = 0usize;
    while t.elapsed().as_secs_f64() < secs {
        std::hint::black_box(acr.encoder_model_step(&batch, None, &mut rng).expect("step"));
        steps += 1;
    }
    println!(
        "profile: {steps} k4 b100 steps, {:.2} CPU ms/step",
        (cpu_seconds() - c) * 1e3 / steps as f64
    );
}

/// (k4, k8, k4 with an independent `c_j` batch, decoder, k4 with the burn reference step)
/// step times.
type CaseTimes = [(f64, f64, f64, f64); 5];

fn run_cases(k4: &AcrConfig, k8: &AcrConfig, k4_indep: &AcrConfig, device: &Device) -> CaseTimes {
    let k4_t = encoder_case(k4, device, StepBackend::Fast);
    let k8_t = encoder_case(k8, device, StepBackend::Fast);
    let ind_t = encoder_case(k4_indep, device, StepBackend::Fast);
    let burn_t = encoder_case(k4, device, StepBackend::Burn);
    let dec_t = {
        let mut acr = Acr::new(k4.clone(), pusher_env(), device, 7).expect("valid bench config");
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let batch = random_batch(BATCH, 4, &mut rng);
        let frozen = acr.frozen_encoder();
        time_ms(|| {
            std::hint::black_box(
                acr.decoder_step(&frozen, &batch.chunk, BATCH, &mut rng)
                    .expect("step"),
            );
        })
    };
    [k4_t, k8_t, ind_t, dec_t, burn_t]
}

fn main() {
    // Before burn or rayon run anything: one worker thread in rayon's global pool.
    // SAFETY: no other thread exists yet.
    unsafe { std::env::set_var("RAYON_NUM_THREADS", "1") };
    let device = Device::flex();
    if let Some(secs) = profile_seconds() {
        profile_k4(&device, secs);
        return;
    }
    let load_before = load_average();

    let gemm = matmul_gflops(&device);

    let base = AcrConfig::default();
    let latent = ACT_DIM;
    let k4 = AcrConfig {
        k: 4,
        ..base.clone()
    };
    let k8 = AcrConfig {
        k: 8,
        ..base.clone()
    };
    let k4_indep = AcrConfig {
        pair_source: PairSource::Independent,
        ..k4.clone()
    };

    // First with glibc's default allocator policy, then with freed memory retained (what a
    // training binary gets from `learner::service::alloc::retain_freed_memory`).
    let default_alloc = run_cases(&k4, &k8, &k4_indep, &device);
    let retained = retain_freed_memory();
    let gemm_retained = matmul_gflops(&device);
    let retained_alloc = run_cases(&k4, &k8, &k4_indep, &device);
    let best_gflops = gemm
        .iter()
        .chain(&gemm_retained)
        .map(|(_, g)| *g)
        .fold(0.0, f64::max);

    // The CVAE's training step (issue 38) at the same sizes, single-step, batch 100, freed
    // memory retained as in a training binary; and its whole periodic update (one step, then
    // the range's 5000 sampled encodings).
    let (cvae_step, cvae_periodic) = {
        let mut cvae = Cvae::new(CvaeConfig::default(), pusher_env(), &device, 5).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(13);
        let batch = random_batch(BATCH, 1, &mut rng);
        let eps: Vec<f32> = (0..BATCH * ACT_DIM).map(|_| rng.random_range(-1.0f32..1.0)).collect();
        let step = time_ms(|| {
            std::hint::black_box(cvae.train_step(&batch, &eps));
        });
        let mut sampler = |n: usize, rng: &mut dyn rand::RngCore| {
            let mut r = ChaCha8Rng::seed_from_u64(rng.next_u64());
            Some(random_batch(n, 1, &mut r))
        };
        let periodic = time_ms(|| {
            std::hint::black_box(cvae.periodic_update(&mut sampler, &mut rng).unwrap());
        });
        (step, periodic)
    };

    let others = other_representations(&device);

    let floor = |flops: f64| flops / (best_gflops * 1e6);
    let f_k4 = encoder_step_flops(&k4, latent, true);
    let f_k4_full = encoder_step_flops(&k4, latent, false);
    let f_k8 = encoder_step_flops(&k8, latent, true);
    let f_ind = encoder_step_flops(&k4_indep, latent, true);
    let f_dec = decoder_step_flops(&k4, latent);

    println!(
        "acr_update: encoder+model steps by the plain-Rust path (the default; gemm crate, one thread), the burn-flex reference for comparison; decoder step by burn-flex (process threads now: {})",
        threads()
    );
    println!(
        "load average before / after: {load_before} / {} (above ~1, other work shares the cores)",
        load_average()
    );
    println!(
        "GEMM speed (burn-flex matmul, one thread, from CPU time): default allocator / freed memory retained ({retained}):"
    );
    for ((shape, g), (_, g2)) in gemm.iter().zip(&gemm_retained) {
        println!("  {shape:<14} {g:7.1} / {g2:7.1} GFLOP/s");
    }
    println!(
        "per step: median of {REPEATS} runs of {STEPS} steps; CPU time (what the one thread ran) and wall time (min–max of the runs)\n"
    );
    println!(
        "| case | CPU ms/step | wall ms/step (min–max) | GFLOP/step | floor ms @ {best_gflops:.0} GFLOP/s |"
    );
    println!("|---|---|---|---|---|");
    let row = |name: &str, t: (f64, f64, f64, f64), flops: f64| {
        println!(
            "| {name} | {:.2} | {:.2} ({:.2}–{:.2}) | {:.3} | {:.2} |",
            t.3,
            t.0,
            t.1,
            t.2,
            flops / 1e9,
            floor(flops)
        );
    };
    for (label, t) in [
        ("default alloc", &default_alloc),
        ("memory retained", &retained_alloc),
    ] {
        row(
            &format!("encoder+model k4 b100, c_j shuffled (default) [{label}]"),
            t[0],
            f_k4,
        );
        row(
            &format!("encoder+model k8 b100, c_j shuffled [{label}]"),
            t[1],
            f_k8,
        );
        row(
            &format!("encoder+model k4 b100, c_j independent batch [{label}]"),
            t[2],
            f_ind,
        );
        row(&format!("decoder k4 b100 [{label}]"), t[3], f_dec);
        row(
            &format!("encoder+model k4 b100, burn reference step [{label}]"),
            t[4],
            f_k4,
        );
    }
    let (h, obs, act) = (256.0, OBS_DIM as f64, ACT_DIM as f64);
    // Forward FLOPs per row: encoder, both heads, decoder, residual head; a step is about 3×.
    let f_cvae = 3.0 * 2.0 * ((obs + act) * h + h * h + 2.0 * h * act + (obs + act) * h + h * h + h * act + h * h + h * obs) * BATCH as f64;
    row("CVAE step b100 (burn-flex, single-step, Pusher sizes) [memory retained]", cvae_step, f_cvae);
    row("CVAE periodic update: 1 step + range over 5000 sampled encodings [memory retained]", cvae_periodic, f_cvae);
    for (name, _, t, flops) in &others {
        row(name, *t, *flops);
    }
    println!(
        "(unpruned network, all k tokens through every block: {:.3} GFLOP, floor {:.2} ms)",
        f_k4_full / 1e9,
        floor(f_k4_full)
    );
    // The keys: CPU time per step with the default allocator policy (conservative);
    // `_retained` keys: with freed memory retained; wall time of k4 for reference.
    println!(
        "{{\"bench\":\"acr_update\",\"k4_b100_ms\":{:.3},\"k8_b100_ms\":{:.3},\"decoder_b100_ms\":{:.3},\"floor_k4_b100_ms\":{:.3},\"floor_k4_b100_unpruned_ms\":{:.3},\"k4_b100_independent_ms\":{:.3},\"k4_b100_wall_ms\":{:.3},\"k4_b100_retained_ms\":{:.3},\"k8_b100_retained_ms\":{:.3},\"decoder_b100_retained_ms\":{:.3},\"k4_b100_burn_ms\":{:.3},\"k4_b100_burn_retained_ms\":{:.3},\"cvae_b100_ms\":{:.3},\"cvae_b100_wall_ms\":{:.3},\"cvae_periodic_ms\":{:.3},{},\"gemm_gflops\":{best_gflops:.1},\"load_before\":\"{load_before}\"}}",
        default_alloc[0].3,
        default_alloc[1].3,
        default_alloc[3].3,
        floor(f_k4),
        floor(f_k4_full),
        default_alloc[2].3,
        default_alloc[0].0,
        retained_alloc[0].3,
        retained_alloc[1].3,
        retained_alloc[3].3,
        default_alloc[4].3,
        retained_alloc[4].3,
        cvae_step.3,
        cvae_step.0,
        cvae_periodic.3,
        others.iter().map(|(_, key, t, _)| format!("\"{key}\":{:.3}", t.3)).collect::<Vec<_>>().join(",")
    );
}

/// One bench line: `(table row, JSON key, times as `time_ms` gives them, FLOPs per step)`.
type Line = (String, &'static str, (f64, f64, f64, f64), f64);

/// The other representations' training steps at batch 100, Pusher sizes (issue 38). Their
/// default widths (256; DynE's 400), freed memory retained.
fn other_representations(device: &Device) -> Vec<Line> {
    let (h, obs, act) = (256.0, OBS_DIM as f64, ACT_DIM as f64);
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let batch = random_batch(BATCH, 1, &mut rng);
    let mut out = Vec::new();
    // Forward multiply-adds per row of a stack of linear layers through `dims`; a training step
    // is about 3 forwards' worth, 2 FLOPs each.
    let macs = |dims: &[f64]| dims.windows(2).map(|w| w[0] * w[1]).sum::<f64>();
    let step_flops = |forward_macs: f64| 3.0 * 2.0 * forward_macs * BATCH as f64;

    let mut plas = Plas::new(PlasConfig::default(), pusher_env(), device, 5).unwrap();
    let lat = plas.latent_dim() as f64;
    let eps: Vec<f32> = (0..BATCH * plas.latent_dim()).map(|_| rng.random_range(-1.0f32..1.0)).collect();
    let t = time_ms(|| {
        std::hint::black_box(plas.train_step(&batch, &eps));
    });
    let f = step_flops(macs(&[obs + act, h, h]) + 2.0 * h * lat + macs(&[obs + lat, h, h, act]));
    out.push(("PLAS step b100 (burn-flex, single-step) [memory retained]".to_string(), "plas_b100_ms", t, f));

    let mut laser = Laser::new(LaserConfig::default(), pusher_env(), device, 5).unwrap();
    let lat = laser.latent_dim() as f64;
    let eps: Vec<f32> = (0..BATCH * laser.latent_dim()).map(|_| rng.random_range(-1.0f32..1.0)).collect();
    let t = time_ms(|| {
        std::hint::black_box(laser.train_step(&batch, &eps));
    });
    let f = step_flops(macs(&[obs + act, h, h]) + 2.0 * h * lat + macs(&[obs + lat, h, act]) + macs(&[obs + lat, h, obs]));
    out.push(("LASER step b100 (burn-flex, single-step) [memory retained]".to_string(), "laser_b100_ms", t, f));

    let mut pgra = Pgra::new(PgraConfig::default(), pusher_env(), device, 5).unwrap();
    let t = time_ms(|| {
        std::hint::black_box(pgra.train_step(&batch));
    });
    let f = step_flops(macs(&[2.0 * obs, h, h, h, act]) + macs(&[act, h, h, act]));
    out.push(("PGRA step b100 (burn-flex, single-step) [memory retained]".to_string(), "pgra_b100_ms", t, f));

    let mut merlion = Merlion::new(MerlionConfig::default(), pusher_env(), device, 5).unwrap();
    let pair: Vec<usize> = (0..BATCH).map(|i| (i + 1) % BATCH).collect();
    let t = time_ms(|| {
        std::hint::black_box(merlion.encoder_step(&batch, &pair));
        std::hint::black_box(merlion.decoder_step(&batch));
    });
    let encoder = macs(&[obs + act, h, h, act]);
    let models = macs(&[obs + act, h, obs]) + macs(&[obs + act, h, h, 1.0]);
    let f = step_flops(2.0 * encoder + models) + step_flops(2.0 * encoder + macs(&[obs + act, h, h, act]));
    out.push(("MERLION encoder+models step + decoder step b100 (burn-flex, single-step) [memory retained]".to_string(), "merlion_b100_ms", t, f));

    // DynE has no step outside its stage 1: stage 1 with STEPS VAE steps only, with STEPS
    // decoder steps only, and with neither (its whitening over 1000 chunks and one marginal
    // batch), each built outside the timing; a step is (with − without) / STEPS. The first of
    // REPEATS + 1 rounds warms up.
    let k = 4;
    let dyne_stage1 = |vae_steps: usize, decoder_steps: usize, rng: &mut ChaCha8Rng| {
        // DynE's own width (400) at the bench's batch of 100 (its official batch is 128).
        let cfg = DyneConfig { vae_steps, decoder_steps, batch_size: BATCH, stat_samples: 1000, marginal_batches: 1, ..DyneConfig::default() };
        let (mut wall, mut cpu) = (Vec::new(), Vec::new());
        for round in 0..REPEATS + 1 {
            let mut dyne = Dyne::new(cfg.clone(), k, pusher_env(), device, round as u64).unwrap();
            let mut sampler = |n: usize, rng: &mut dyn rand::RngCore| {
                let mut r = ChaCha8Rng::seed_from_u64(rng.next_u64());
                Some(random_batch(n, k, &mut r))
            };
            let (t0, c0) = (Instant::now(), cpu_seconds());
            std::hint::black_box(dyne.pretrain(&mut sampler, rng).unwrap());
            if round > 0 {
                wall.push(t0.elapsed().as_secs_f64() * 1e3);
                cpu.push((cpu_seconds() - c0) * 1e3);
            }
        }
        (wall, cpu)
    };
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let (fixed_wall, fixed_cpu) = dyne_stage1(0, 0, &mut rng);
    let (fixed_wall, fixed_cpu) = (median(fixed_wall), median(fixed_cpu));
    let per_step = |(wall, cpu): (Vec<f64>, Vec<f64>)| {
        let lo = wall.iter().copied().fold(f64::MAX, f64::min);
        let hi = wall.iter().copied().fold(0.0, f64::max);
        let s = STEPS as f64;
        ((median(wall) - fixed_wall) / s, (lo - fixed_wall) / s, (hi - fixed_wall) / s, (median(cpu) - fixed_cpu) / s)
    };
    let (chunk, h) = (k as f64 * act, DyneConfig::default().hidden as f64);
    let vae = macs(&[chunk, h, h]) + 2.0 * h * act + macs(&[act, h, h, obs]);
    let dec = macs(&[act, h, h, chunk]) + 2.0 * (macs(&[chunk, h, h]) + h * act);
    let t = per_step(dyne_stage1(STEPS, 0, &mut rng));
    out.push((format!("DynE VAE step b100, k {k} (burn-flex, AdamW with AMSGrad; from stage 1) [memory retained]"), "dyne_vae_b100_ms", t, step_flops(vae)));
    let t = per_step(dyne_stage1(0, STEPS, &mut rng));
    out.push((format!("DynE action-decoder step b100, k {k} (burn-flex; from stage 1) [memory retained]"), "dyne_decoder_b100_ms", t, step_flops(dec)));
    out
}
