//! `cargo bench -p actors --bench envs`: environment steps per second for each task on one
//! thread, next to raw `mj_step × frame_skip` on a copy of the same compiled model (the limit).
//!
//! Both loops run the same pre-drawn uniform-random actions from the same initial states, so they
//! simulate the very same trajectory (the `same` column checks the final `qpos` bit for bit).
//! The env loop is what an actor runs: `step` through `Box<dyn Env>` (validation, pre/post-step
//! reward, observation) and `reset` at each truncation (state sampling, the reachers' contact
//! rejection, `mj_forward`). The raw loop, at each episode boundary, `mj_resetData` and copies
//! in the env's initial state (recorded beforehand, untimed); at each step it writes `ctrl` and
//! calls `mj_step` `frame_skip` times. Rounds alternate raw and env and the medians are
//! reported, because this machine is shared. The overhead columns are medians of the per-round
//! ratios (each round's env time over its raw time), once on wall-clock time and once on this
//! thread's CPU time (`/proc/thread-self/schedstat`, which leaves out time the scheduler gave to
//! other processes; `n/a` where that file is missing).
//!
//! Prints a table, then one JSON line:
//! `{"bench":"envs","results":[{"env":…,"steps_per_s":…,"raw_steps_per_s":…},…]}`.
//! Environment: `ENVS_BENCH_ROUNDS` (default 7) and `ENVS_BENCH_SCALE` (default 1.0, multiplies
//! the steps per round).

use std::hint::black_box;
use std::time::Instant;

use actors::envs::{self, TASK_NAMES};
use mujoco_rs::prelude::MjData;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Steps per round: about a quarter second each on this machine.
fn steps_per_round(frame_skip: u32) -> usize {
    match frame_skip {
        1 => 60_000,
        2 => 12_000,
        _ => 4_000,
    }
}

/// An env's initial state: qpos, qvel, mocap positions.
type InitialState = (Vec<f64>, Vec<f64>, Vec<[f64; 3]>);

/// Nanoseconds this thread has run on a CPU (Linux schedstat), if available.
fn thread_cpu_ns() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    text.split_whitespace().next()?.parse().ok()
}

/// Wall seconds and CPU seconds (if known) of `f`.
fn timed(f: impl FnOnce()) -> (f64, Option<f64>) {
    let cpu0 = thread_cpu_ns();
    let start = Instant::now();
    f();
    let wall = start.elapsed().as_secs_f64();
    let cpu = cpu0
        .zip(thread_cpu_ns())
        .map(|(a, b)| (b - a) as f64 * 1e-9);
    (wall, cpu)
}

fn median(values: &mut [f64]) -> f64 {
    values.sort_by(f64::total_cmp);
    values[values.len() / 2]
}

fn main() {
    // MuJoCo runs on the calling thread (no thread pool is set up), and so does everything here.
    let rounds: usize = std::env::var("ENVS_BENCH_ROUNDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(9);
    let scale: f64 = std::env::var("ENVS_BENCH_SCALE")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1.0);
    let mut results = Vec::new();
    println!(
        "medians of {rounds} alternating rounds, one thread; overhead = env time / raw time − 1"
    );
    println!(
        "{:<18} {:>12} {:>12} {:>14} {:>14} {:>6}",
        "env", "env steps/s", "raw steps/s", "overhead wall", "overhead cpu", "same"
    );
    for name in TASK_NAMES {
        let mut env = envs::make(name).expect("env builds");
        let spec = env.spec().clone();
        let episode = spec.max_episode_steps as usize;
        let mut steps =
            ((steps_per_round(spec.frame_skip) as f64) * scale).max(episode as f64) as usize;
        // End mid-episode, so that the final states of the two loops can be compared.
        if steps.is_multiple_of(episode) {
            steps += episode / 2;
        }
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let actions: Vec<Vec<f32>> = (0..steps)
            .map(|_| {
                spec.act_low
                    .iter()
                    .zip(&spec.act_high)
                    .map(|(&l, &h)| rng.random_range(l..=h))
                    .collect()
            })
            .collect();
        let actions_f64: Vec<Vec<f64>> = actions
            .iter()
            .map(|a| a.iter().map(|&x| x as f64).collect())
            .collect();

        let model = env.sim().model().clone();
        let mut data = MjData::new(&model);

        let (mut env_rates, mut raw_rates) = (Vec::new(), Vec::new());
        let (mut wall_ratios, mut cpu_ratios) = (Vec::new(), Vec::new());
        let mut same_trajectory = true;
        for round in 0..rounds {
            // The initial states the env loop below will reset to (resets draw only from the
            // env's RNG, so this replays them exactly). Untimed.
            let initial_states: Vec<InitialState> = (0..steps.div_ceil(episode))
                .map(|e| {
                    env.reset(if e == 0 { Some(round as u64) } else { None });
                    let d = env.sim().data();
                    (d.qpos().to_vec(), d.qvel().to_vec(), d.mocap_pos().to_vec())
                })
                .collect();

            // Raw: at each episode start mj_resetData and the initial state; then per step ctrl
            // and frame_skip × mj_step.
            let (raw_wall, raw_cpu) = timed(|| {
                for (t, action) in actions_f64.iter().enumerate() {
                    if t % episode == 0 {
                        let (qpos, qvel, mocap) = &initial_states[t / episode];
                        data.reset();
                        data.qpos_mut().copy_from_slice(qpos);
                        data.qvel_mut().copy_from_slice(qvel);
                        data.mocap_pos_mut().copy_from_slice(mocap);
                    }
                    data.ctrl_mut().copy_from_slice(action);
                    for _ in 0..spec.frame_skip {
                        data.step();
                    }
                }
                black_box(data.qpos()[0]);
            });

            // Env: what an actor runs.
            let (env_wall, env_cpu) = timed(|| {
                env.reset(Some(round as u64));
                let mut reward_sum = 0.0f64;
                for action in &actions {
                    let step = env.step(action).expect("valid action");
                    reward_sum += step.reward as f64;
                    if step.truncated || step.terminated {
                        env.reset(None);
                    }
                }
                black_box(reward_sum);
            });

            raw_rates.push(steps as f64 / raw_wall);
            env_rates.push(steps as f64 / env_wall);
            wall_ratios.push(env_wall / raw_wall);
            if let (Some(e), Some(r)) = (env_cpu, raw_cpu) {
                cpu_ratios.push(e / r);
            }
            // Both loops end mid-episode: the same trajectory ends in the same state.
            let bits = |q: &[f64]| q.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            same_trajectory &= bits(env.sim().qpos()) == bits(data.qpos());
        }
        let env_rate = median(&mut env_rates);
        let raw_rate = median(&mut raw_rates);
        let overhead_wall = 100.0 * (median(&mut wall_ratios) - 1.0);
        let overhead_cpu =
            (cpu_ratios.len() == rounds).then(|| 100.0 * (median(&mut cpu_ratios) - 1.0));
        let cpu_text = overhead_cpu.map_or("n/a".to_string(), |o| format!("{o:.1}%"));
        let same = if same_trajectory { "yes" } else { "NO" };
        println!(
            "{name:<18} {env_rate:>12.0} {raw_rate:>12.0} {:>14} {cpu_text:>14} {same:>6}",
            format!("{overhead_wall:.1}%")
        );
        results.push(serde_json::json!({
            "env": name,
            "steps_per_s": env_rate.round(),
            "raw_steps_per_s": raw_rate.round(),
            "overhead_wall_pct": (overhead_wall * 10.0).round() / 10.0,
            "overhead_cpu_pct": overhead_cpu.map(|o| (o * 10.0).round() / 10.0),
            "same_trajectory": same_trajectory,
        }));
    }
    println!(
        "{}",
        serde_json::json!({ "bench": "envs", "results": results })
    );
}
