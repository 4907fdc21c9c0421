//! `cargo bench -p learner --bench td3_update`: one full TD3 update (critic step, and the
//! delayed actor step with soft target updates every second update, averaged over the cycle)
//! at Pusher sizes (state 23, latent 7, k 4, 256-unit MLPs), at batch 100 and 256, on one
//! thread; the FLOP count of the update and the floor it implies at this machine's measured
//! matrix speed. Prints a table, then one JSON line.
//!
//! Both backends are timed: the default plain-Rust one (`b100_ms`, `b256_ms`) and the burn
//! reference (`burn_b100_ms`, `burn_b256_ms`). Each figure is the median over repeats of the
//! wall clock; beside it, the median on-CPU time of the benchmark thread (from
//! `/proc/thread-self/schedstat`: `b100_cpu_ms`, `b256_cpu_ms`), which leaves out the time
//! other processes held the core. On this 2-core machine, shared with other builds, the two
//! can differ a lot; the load average is printed too.
//!
//! One thread: burn-flex is built without its `rayon` feature here (the workspace enables only
//! `std`, `flex`, `autodiff`, `optim`), so its matmuls run on the calling thread, and the
//! plain-Rust kernels never spawn; the bench prints the process's OS thread count at the end
//! as a check. One line more: the divergence guard's gradient scans (`guard_ms`), alone; and
//! the algorithm seam's cost (`seam_over_direct_b100`: the update through `Box<dyn Algorithm>`
//! over the direct call, alternating in one process). And DDPG's update at the same sizes
//! (`ddpg_b100_ms`, `ddpg_b256_ms` and their on-CPU `ddpg_b100_cpu_ms`, `ddpg_b256_cpu_ms`):
//! TD3's update with one critic, no smoothing, the actor and targets every update. And SAC's
//! (`sac_b100_ms`, `sac_b256_ms`, on-CPU `sac_b100_cpu_ms`, `sac_b256_cpu_ms`): twin critics,
//! the squashed Gaussian actor and the temperature, the critics' soft target update, every
//! update, at the same sizes.

use std::time::Instant;

use burn::tensor::{Device, Tensor, TensorData};
use learner::batch::TransitionBatch;
use learner::replay::{ChunkRecord, ChunkReplay, ReplayDims};
use learner::td3::{Td3Backend, Td3Config, Td3Dims, Td3State, update};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const OBS: usize = 23;
const LATENT: usize = 7;
const K: usize = 4;
const HIDDEN: usize = 256;
const REPEATS: usize = 9;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[v.len() / 2]
}

/// Forward and backward FLOPs of one update averaged over the policy-frequency cycle of 2.
/// A linear layer `[n, d_in] → d_out` costs `2 n d_in d_out` forward, the same again for its
/// weight gradient and again for its input gradient.
fn update_flops(n: usize) -> f64 {
    let lin = |d_in: usize, d_out: usize| 2.0 * (n * d_in * d_out) as f64;
    let critic_in = OBS + LATENT + 1;
    let actor_layers = [(OBS, HIDDEN), (HIDDEN, HIDDEN), (HIDDEN, LATENT)];
    let critic_layers = [(critic_in, HIDDEN), (HIDDEN, HIDDEN), (HIDDEN, 1)];
    let fwd = |layers: &[(usize, usize)]| layers.iter().map(|&(a, b)| lin(a, b)).sum::<f64>();
    // Backward: weight gradients everywhere, input gradients from layer 2 on (the first
    // layer's input is data), or everywhere when the input itself needs a gradient.
    let bwd = |layers: &[(usize, usize)], weights: bool, input_of_first: bool| {
        let mut f = 0.0;
        for (l, &(a, b)) in layers.iter().enumerate() {
            if weights {
                f += lin(a, b);
            }
            if l > 0 || input_of_first {
                f += lin(a, b);
            }
        }
        f
    };
    // Target: π̄ forward, both Q̄ forward.
    let target = fwd(&actor_layers) + 2.0 * fwd(&critic_layers);
    // Critic step: both critics forward and backward (weight gradients).
    let critic = 2.0 * (fwd(&critic_layers) + bwd(&critic_layers, true, false));
    // Actor step: π forward, Q_1 forward, Q_1 backward to its input only, π backward.
    let actor = fwd(&actor_layers)
        + fwd(&critic_layers)
        + bwd(&critic_layers, false, true)
        + bwd(&actor_layers, true, false);
    target + critic + actor / 2.0
}

/// Seconds `f` took on this thread's CPU (wall clock where the kernel does not say).
fn cpu_seconds(mut f: impl FnMut()) -> f64 {
    let c0 = thread_cpu_ns();
    let t0 = Instant::now();
    f();
    let wall = t0.elapsed().as_secs_f64();
    match (c0, thread_cpu_ns()) {
        (Some(a), Some(b)) => (b - a) as f64 * 1e-9,
        _ => wall,
    }
}

/// Single-thread matrix speed of burn-flex (its `gemm` kernels) on the update's dominant
/// shape, `[n, 256] × [256, 256]`, in FLOP/s: the best of `3 × REPEATS` runs of 100 products,
/// timed on this thread's CPU (so that other processes on the core do not lower it).
fn matmul_speed(n: usize) -> f64 {
    let device = Device::flex();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut rand_t = |r: usize, c: usize| {
        let v: Vec<f32> = (0..r * c).map(|_| rng.random_range(-1.0..1.0)).collect();
        Tensor::<2>::from_data(TensorData::new(v, [r, c]), &device)
    };
    let a = rand_t(n, HIDDEN);
    let w = rand_t(HIDDEN, HIDDEN);
    let reps = 100;
    let mut best = f64::INFINITY;
    for _ in 0..3 * REPEATS {
        let t = cpu_seconds(|| {
            for _ in 0..reps {
                std::hint::black_box(a.clone().matmul(w.clone()));
            }
        });
        best = best.min(t / reps as f64);
    }
    // The best of the repeats: a floor should use the speed this machine can reach, not the
    // speed it reached while others were compiling.
    2.0 * (n * HIDDEN * HIDDEN) as f64 / best
}

/// Time of the Adam steps of one update (critics every update, the actor every second), as a
/// tight plain-Rust loop over the parameters (compiled for AVX2+FMA where the CPU has them):
/// the memory-bound part of the floor. On-CPU time, median.
/// Parameters an update steps on average: both critics every update, the actor every second.
fn params_per_update() -> usize {
    let critic_params =
        2 * ((OBS + LATENT + 1) * HIDDEN + HIDDEN + HIDDEN * HIDDEN + HIDDEN + HIDDEN + 1);
    let actor_params = OBS * HIDDEN + HIDDEN + HIDDEN * HIDDEN + HIDDEN + HIDDEN * LATENT + LATENT;
    critic_params + actor_params / 2
}

fn adam_seconds() -> f64 {
    let n = params_per_update();
    let mut p = vec![0.1f32; n];
    let g = vec![0.01f32; n];
    let mut m = vec![0.0f32; n];
    let mut v = vec![0.0f32; n];
    #[inline(always)]
    fn adam(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32]) {
        for (((p, &g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
            *m = 0.9 * *m + 0.1 * g;
            *v = 0.999 * *v + 0.001 * g * g;
            *p -= 3e-4 * *m / (v.sqrt() + 1e-8);
        }
    }
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn adam_avx2(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32]) {
        adam(p, g, m, v)
    }
    // The kit's one run-time choice, as in the update.
    let fast = learner::nn::simd().avx2_fma();
    let mut times = Vec::new();
    for _ in 0..REPEATS {
        let t = cpu_seconds(|| {
            for _ in 0..50 {
                if fast {
                    #[cfg(target_arch = "x86_64")]
                    // SAFETY: the features were detected.
                    unsafe {
                        adam_avx2(&mut p, &g, &mut m, &mut v)
                    };
                } else {
                    adam(&mut p, &g, &mut m, &mut v);
                }
                std::hint::black_box(&mut p);
            }
        });
        times.push(t / 50.0);
    }
    median(times)
}

/// The divergence guard's part of an update: the scans of the gradients for NaN and ±∞
/// (`learner::nn::all_finite`) over the critics' and half the actor's parameters, in the AVX2
/// build as in the update.
fn guard_seconds() -> f64 {
    let g = vec![0.01f32; params_per_update()];
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn scan_avx2(g: &[f32]) -> bool {
        learner::nn::all_finite(g)
    }
    // The kit's one run-time choice, as in the update.
    let fast = learner::nn::simd().avx2_fma();
    let mut times = Vec::new();
    for _ in 0..REPEATS {
        let t = cpu_seconds(|| {
            for _ in 0..200 {
                let g = std::hint::black_box(&g[..]);
                #[cfg(target_arch = "x86_64")]
                // SAFETY: the features were detected.
                let ok = if fast { unsafe { scan_avx2(g) } } else { learner::nn::all_finite(g) };
                #[cfg(not(target_arch = "x86_64"))]
                let ok = learner::nn::all_finite(g);
                assert!(std::hint::black_box(ok));
            }
        });
        times.push(t / 200.0);
    }
    median(times)
}

fn filled_buffer(rng: &mut ChaCha8Rng) -> ChunkReplay {
    let dims = ReplayDims {
        k: K,
        obs_dim: OBS,
        act_dim: LATENT,
        latent_dim: LATENT,
    };
    let mut buf = ChunkReplay::new(dims, 10_000).unwrap();
    for _ in 0..10_000 {
        let states: Vec<f32> = (0..(K + 1) * OBS)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let z: Vec<f32> = (0..LATENT).map(|_| rng.random_range(-1.0..1.0)).collect();
        let chunk: Vec<f32> = (0..K * LATENT)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let rewards: Vec<f32> = (0..K).map(|_| rng.random_range(-1.0..0.0)).collect();
        buf.push(ChunkRecord {
            states: &states,
            z: &z,
            chunk: &chunk,
            rewards: &rewards,
            terminated: false,
            truncated: false,
            policy_version: 0,
        })
        .unwrap();
    }
    buf
}

/// Nanoseconds this thread has spent on a CPU (`/proc/thread-self/schedstat`, first field),
/// or `None` where the kernel does not say.
fn thread_cpu_ns() -> Option<u64> {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

/// Median milliseconds of one update at batch `n`, over the actor/no-actor cycle: wall clock,
/// and on-CPU time of this thread (which leaves out the time other processes held the core;
/// NaN where unavailable).
fn time_update(
    n: usize,
    backend: Td3Backend,
    buf: &ChunkReplay,
    rng: &mut ChaCha8Rng,
) -> (f64, f64) {
    let config = Td3Config::default();
    let mut state = Td3State::with_backend(config.clone(), learner::config::PolicyConfig::default().hidden, DIMS, 1.0, 0, backend).unwrap();
    time_steps(n, config.gamma, buf, rng, |b| {
        std::hint::black_box(update(&mut state, b).unwrap());
    })
}

/// DDPG's update (`OurDDPG`: one critic, actor and targets every update) at batch `n`, as
/// [`time_update`] times TD3's.
fn time_ddpg(n: usize, buf: &ChunkReplay, rng: &mut ChaCha8Rng) -> (f64, f64) {
    let config = learner::algo::ddpg::DdpgConfig::default();
    let mut state = learner::algo::ddpg::DdpgState::new(&config, learner::config::PolicyConfig::default().hidden, DIMS, 1.0, 0).unwrap();
    time_steps(n, config.gamma, buf, rng, |b| {
        std::hint::black_box(state.step(b).unwrap());
    })
}

/// SAC's update (critics, actor, temperature and the critics' targets, every update) at batch
/// `n`, as [`time_update`] times TD3's.
fn time_sac(n: usize, buf: &ChunkReplay, rng: &mut ChaCha8Rng) -> (f64, f64) {
    let config = learner::algo::sac::SacConfig::default();
    let gamma = config.gamma;
    let mut state = learner::algo::sac::SacState::new(config, learner::config::PolicyConfig::default().hidden, DIMS, 1.0, 0).unwrap();
    time_steps(n, gamma, buf, rng, |b| {
        std::hint::black_box(learner::algo::sac::update(&mut state, b).unwrap());
    })
}

/// The sizes every timed update is built for (Pusher's).
const DIMS: Td3Dims = Td3Dims { obs_dim: OBS, latent_dim: LATENT, k: K };

/// Median milliseconds (wall, on-CPU) of one `step` at batch `n` over batches sampled from
/// `buf`, after 20 warm-up steps.
fn time_steps(n: usize, gamma: f32, buf: &ChunkReplay, rng: &mut ChaCha8Rng, mut step: impl FnMut(&TransitionBatch)) -> (f64, f64) {
    // A few distinct batches, sampled outside the timed region.
    let batches: Vec<TransitionBatch> = (0..8)
        .map(|_| {
            let mut b = TransitionBatch::default();
            buf.sample_transitions(n, gamma, rng, &mut b)
                .unwrap();
            b
        })
        .collect();
    for i in 0..20 {
        step(&batches[i % batches.len()]);
    }
    let per_repeat = 100; // even: 50 actor updates and 50 without
    let (mut wall, mut cpu) = (Vec::new(), Vec::new());
    for _ in 0..REPEATS {
        let c0 = thread_cpu_ns();
        let t0 = Instant::now();
        for i in 0..per_repeat {
            step(&batches[i % batches.len()]);
        }
        wall.push(t0.elapsed().as_secs_f64() * 1e3 / per_repeat as f64);
        cpu.push(match (c0, thread_cpu_ns()) {
            (Some(a), Some(b)) => (b - a) as f64 * 1e-6 / per_repeat as f64,
            _ => f64::NAN,
        });
    }
    (median(wall), median(cpu))
}

/// The algorithm seam's cost: the same update called directly (`td3::update`) and through
/// `Box<dyn Algorithm>` with its reused `UpdateReport` (what the trainer calls), from the same
/// seed on the same batches, alternating 20 updates a turn for 40 turns; the median on-CPU time
/// per update of each (wall time where the kernel gives no thread time) and their ratio.
fn seam_ratio(n: usize, buf: &ChunkReplay, rng: &mut ChaCha8Rng) -> (f64, f64, f64) {
    let config = Td3Config::default();
    let hidden = learner::config::PolicyConfig::default().hidden;
    let dims = Td3Dims { obs_dim: OBS, latent_dim: LATENT, k: K };
    let mut direct = Td3State::new(config.clone(), hidden, dims, 1.0, 0).unwrap();
    let mut seam = learner::algo::build(&config, hidden, dims, 1.0, 0).unwrap();
    let mut report = learner::algo::UpdateReport::default();
    let mut batches: Vec<TransitionBatch> = (0..8)
        .map(|_| {
            let mut b = TransitionBatch::default();
            buf.sample_transitions(n, config.gamma, rng, &mut b).unwrap();
            b
        })
        .collect();
    let clock = Instant::now();
    let stamp = || thread_cpu_ns().unwrap_or_else(|| clock.elapsed().as_nanos() as u64);
    let (mut a, mut b) = (Vec::new(), Vec::new());
    for turn in 0..41 {
        let t0 = stamp();
        for i in 0..20 {
            std::hint::black_box(update(&mut direct, &batches[i % batches.len()]).unwrap());
        }
        let t1 = stamp();
        for i in 0..20 {
            let len = batches.len();
            seam.update(&mut batches[i % len], &mut report).unwrap();
            std::hint::black_box(&report);
        }
        let t2 = stamp();
        if turn > 0 {
            a.push((t1 - t0) as f64 * 1e-6 / 20.0);
            b.push((t2 - t1) as f64 * 1e-6 / 20.0);
        }
    }
    let (a, b) = (median(a), median(b));
    (a, b, b / a)
}

fn os_threads() -> String {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("Threads:"))
                .map(|l| l["Threads:".len()..].trim().to_string())
        })
        .unwrap_or_else(|| "unknown".to_string())
}

/// The 1-minute load average, printed beside the figures: on this 2-core machine other
/// builds running at the same time slow every number down.
fn load_average() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|s| s.split_whitespace().next().map(str::to_string))
        .unwrap_or_else(|| "unknown".to_string())
}

fn main() {
    let load_before = load_average();
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let buf = filled_buffer(&mut rng);

    let speed = matmul_speed(100);
    let adam = adam_seconds();
    let guard = guard_seconds();
    let (b100, c100) = time_update(100, Td3Backend::Fast, &buf, &mut rng);
    let (b256, c256) = time_update(256, Td3Backend::Fast, &buf, &mut rng);
    let (burn100, burn_c100) = time_update(100, Td3Backend::Burn, &buf, &mut rng);
    let (burn256, burn_c256) = time_update(256, Td3Backend::Burn, &buf, &mut rng);
    let (direct100, seam100, seam_ratio100) = seam_ratio(100, &buf, &mut rng);
    let (ddpg100, ddpg_c100) = time_ddpg(100, &buf, &mut rng);
    let (ddpg256, ddpg_c256) = time_ddpg(256, &buf, &mut rng);
    let (sac100, sac_c100) = time_sac(100, &buf, &mut rng);
    let (sac256, sac_c256) = time_sac(256, &buf, &mut rng);
    let flops100 = update_flops(100);
    let flops256 = update_flops(256);
    let floor100 = (flops100 / speed + adam) * 1e3;
    let floor256 = (flops256 / speed + adam) * 1e3;

    println!(
        "td3_update: state {OBS}, latent {LATENT}, k {K}, hidden {HIDDEN}, one thread, median of {REPEATS}"
    );
    println!(
        "matrix speed ([100,256]x[256,256], burn-flex matmul, best of {}): {:.1} GFLOP/s",
        3 * REPEATS,
        speed / 1e9
    );
    println!(
        "adam (critics + half the actor, plain loop): {:.3} ms",
        adam * 1e3
    );
    println!(
        "divergence guard (gradient scans for NaN/inf, critics + half the actor): {:.3} ms, {:.1} % of the b100 update's on-CPU time",
        guard * 1e3,
        guard * 1e3 / c100 * 100.0
    );
    println!(
        "| backend | batch | update ms (wall) | on-CPU ms | MFLOP/update | floor ms | on-CPU / floor |"
    );
    println!("|---|---|---|---|---|---|---|");
    for (name, n, t, c, f, fl) in [
        ("fast (default)", 100, b100, c100, flops100, floor100),
        ("fast (default)", 256, b256, c256, flops256, floor256),
        ("burn", 100, burn100, burn_c100, flops100, floor100),
        ("burn", 256, burn256, burn_c256, flops256, floor256),
    ] {
        println!(
            "| {name} | {n} | {t:.3} | {c:.3} | {:.1} | {fl:.3} | {:.2} |",
            f / 1e6,
            c / fl
        );
    }
    println!(
        "the algorithm seam (b100, alternating in one process, median on-CPU ms): direct {direct100:.3}, through Box<dyn Algorithm> {seam100:.3}, ratio {seam_ratio100:.3}"
    );
    println!(
        "DDPG (OurDDPG: one critic, actor and targets every update), fast backend: b100 {ddpg100:.3} ms wall, {ddpg_c100:.3} ms on-CPU; b256 {ddpg256:.3} ms wall, {ddpg_c256:.3} ms on-CPU"
    );
    println!(
        "SAC (twin critics, squashed Gaussian actor, learned temperature, every update), fast backend: b100 {sac100:.3} ms wall, {sac_c100:.3} ms on-CPU; b256 {sac256:.3} ms wall, {sac_c256:.3} ms on-CPU"
    );
    println!("os threads of this process: {}", os_threads());
    println!(
        "load average (1 min) before / after: {load_before} / {} on {} cores",
        load_average(),
        std::thread::available_parallelism().map_or(0, |n| n.get())
    );
    println!(
        "{{\"bench\":\"td3_update\",\"b100_ms\":{b100:.3},\"b256_ms\":{b256:.3},\"floor_b100_ms\":{floor100:.3},\"burn_b100_ms\":{burn100:.3},\"burn_b256_ms\":{burn256:.3},\"b100_cpu_ms\":{c100:.3},\"b256_cpu_ms\":{c256:.3},\"guard_ms\":{:.4},\"seam_over_direct_b100\":{seam_ratio100:.3},\"ddpg_b100_ms\":{ddpg100:.3},\"ddpg_b256_ms\":{ddpg256:.3},\"ddpg_b100_cpu_ms\":{ddpg_c100:.3},\"ddpg_b256_cpu_ms\":{ddpg_c256:.3},\"sac_b100_ms\":{sac100:.3},\"sac_b256_ms\":{sac256:.3},\"sac_b100_cpu_ms\":{sac_c100:.3},\"sac_b256_cpu_ms\":{sac_c256:.3}}}", guard * 1e3
    );
}
