//! The same seed gives the same trajectory bit for bit: in one process (two envs, and one env
//! reseeded) and across processes (the `actor` binary run twice, and against this process).

use actors::envs::{self, Env, TASK_NAMES};
use actors::rollout::{RolloutPolicy, run_rollout};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Every observation and reward of `episodes` episodes under a seeded random policy, as bits.
fn trajectory(env: &mut dyn Env, seed: u64, episodes: u32, steps_per_episode: u32) -> Vec<u32> {
    let spec = env.spec().clone();
    let mut policy = ChaCha8Rng::seed_from_u64(seed ^ 0xA5A5);
    let mut bits = Vec::new();
    let mut action = vec![0.0f32; spec.act_dim];
    for episode in 0..episodes {
        bits.extend(
            env.reset(if episode == 0 { Some(seed) } else { None })
                .iter()
                .map(|x| x.to_bits()),
        );
        for _ in 0..steps_per_episode.min(spec.max_episode_steps) {
            for (a, (&l, &h)) in action
                .iter_mut()
                .zip(spec.act_low.iter().zip(&spec.act_high))
            {
                *a = policy.random_range(l..=h);
            }
            let step = env.step(&action).unwrap();
            bits.extend(step.obs.iter().map(|x| x.to_bits()));
            bits.push(step.reward.to_bits());
        }
    }
    bits
}

#[test]
fn two_envs_with_one_seed_agree_bit_for_bit() {
    for name in TASK_NAMES {
        let mut a = envs::make(name).unwrap();
        let mut b = envs::make(name).unwrap();
        let ta = trajectory(a.as_mut(), 42, 3, 200);
        let tb = trajectory(b.as_mut(), 42, 3, 200);
        assert_eq!(ta, tb, "{name}");
        // A reused env reseeded with the same seed replays the same trajectory.
        let again = trajectory(a.as_mut(), 42, 3, 200);
        assert_eq!(ta, again, "{name}: reseeding did not replay");
        // Another seed gives another trajectory.
        let other = trajectory(b.as_mut(), 43, 3, 200);
        assert_ne!(
            ta, other,
            "{name}: seeds 42 and 43 gave the same trajectory"
        );
    }
}

/// Envs sharing one compiled model (`make_many`, what an actor builds) step exactly as envs
/// with a model each, also when stepped interleaved (nothing of one leaks into another).
#[test]
fn envs_on_one_shared_model_agree_with_envs_of_their_own() {
    for name in TASK_NAMES {
        let mut own = envs::make(name).unwrap();
        let expected = trajectory(own.as_mut(), 42, 2, 150);
        let other = trajectory(own.as_mut(), 7, 2, 150);
        let mut shared = envs::make_many(name, 3).unwrap();
        assert_eq!(shared.len(), 3);
        assert_eq!(
            trajectory(shared[0].as_mut(), 42, 2, 150),
            expected,
            "{name}"
        );
        // Interleaved: env 1 and env 2 run episode by episode in turns on the same model.
        let (a, b) = shared.split_at_mut(2);
        let mut ta = Vec::new();
        let mut tb = Vec::new();
        for episode in 0..2 {
            ta.extend(trajectory_from(a[1].as_mut(), 42, episode, 150));
            tb.extend(trajectory_from(b[0].as_mut(), 7, episode, 150));
        }
        assert_eq!(ta, expected, "{name}: interleaved env 1");
        assert_eq!(tb, other, "{name}: interleaved env 2");
    }
}

/// Episode `episode` of [`trajectory`] alone (its seeded reset for 0, a continued reset
/// after), with the action stream that [`trajectory`] would have reached by then.
fn trajectory_from(env: &mut dyn Env, seed: u64, episode: u32, steps_per_episode: u32) -> Vec<u32> {
    let spec = env.spec().clone();
    let steps = steps_per_episode.min(spec.max_episode_steps);
    let mut policy = ChaCha8Rng::seed_from_u64(seed ^ 0xA5A5);
    let mut action = vec![0.0f32; spec.act_dim];
    let draw = |policy: &mut ChaCha8Rng, action: &mut [f32]| {
        for (a, (&l, &h)) in action
            .iter_mut()
            .zip(spec.act_low.iter().zip(&spec.act_high))
        {
            *a = policy.random_range(l..=h);
        }
    };
    // Skip the draws of the earlier episodes.
    for _ in 0..episode * steps {
        draw(&mut policy, &mut action);
    }
    let mut bits: Vec<u32> = env
        .reset(if episode == 0 { Some(seed) } else { None })
        .iter()
        .map(|x| x.to_bits())
        .collect();
    for _ in 0..steps {
        draw(&mut policy, &mut action);
        let step = env.step(&action).unwrap();
        bits.extend(step.obs.iter().map(|x| x.to_bits()));
        bits.push(step.reward.to_bits());
    }
    bits
}

#[test]
fn reset_without_a_seed_continues_the_stream() {
    for name in TASK_NAMES {
        let mut env = envs::make(name).unwrap();
        let first = env.reset(Some(5)).to_vec();
        let second = env.reset(None).to_vec();
        assert_ne!(
            first, second,
            "{name}: reset(None) repeated the seeded reset"
        );
        // Seeding again restarts the stream: the same two initial states.
        assert_eq!(env.reset(Some(5)), &first[..], "{name}");
        assert_eq!(env.reset(None), &second[..], "{name}");
    }
}

/// The `actor` check mode's line, parsed, and its `returns` parsed exactly: serde_json's
/// default float parser may be one ulp off, Rust's `str::parse` is correctly rounded.
fn rollout_line(env: &str, seed: &str) -> (serde_json::Value, Vec<f64>) {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_actor"))
        .args([
            "--env",
            env,
            "--rollout",
            "random",
            "--episodes",
            "2",
            "--seed",
            seed,
        ])
        .env("RUST_LOG", "warn")
        .output()
        .expect("actor binary runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8(out.stdout).unwrap();
    assert_eq!(
        stdout.lines().count(),
        1,
        "one JSON line expected: {stdout}"
    );
    let returns_text = stdout
        .split("\"returns\":[")
        .nth(1)
        .and_then(|r| r.split(']').next())
        .unwrap();
    let returns = returns_text
        .split(',')
        .map(|r| r.parse::<f64>().unwrap())
        .collect();
    (serde_json::from_str(stdout.trim()).unwrap(), returns)
}

#[test]
fn rollouts_agree_across_processes() {
    for name in TASK_NAMES {
        let (first, there) = rollout_line(name, "17");
        let (second, there_again) = rollout_line(name, "17");
        for key in ["mean_return", "std_return", "mean_episode_length"] {
            assert_eq!(
                first[key], second[key],
                "{name}: {key} differs between two processes"
            );
        }
        assert_eq!(
            there, there_again,
            "{name}: returns differ between two processes"
        );
        // And this process computes the very same returns.
        let here = run_rollout(name, RolloutPolicy::Random, 2, 17).unwrap();
        assert_eq!(
            here.returns.iter().map(|r| r.to_bits()).collect::<Vec<_>>(),
            there.iter().map(|r| r.to_bits()).collect::<Vec<_>>(),
            "{name}"
        );
    }
}

#[test]
fn rollout_line_has_the_documented_fields() {
    let (line, returns) = rollout_line("reacher-turn", "3");
    assert_eq!(returns.len(), 2);
    for key in [
        "env",
        "policy",
        "episodes",
        "mean_return",
        "std_return",
        "mean_episode_length",
        "env_steps_per_second",
    ] {
        assert!(line.get(key).is_some(), "missing {key}: {line}");
    }
    assert_eq!(line["env"], "reacher-turn");
    assert_eq!(line["policy"], "random");
    assert_eq!(line["episodes"], 2);
    assert_eq!(line["mean_episode_length"], 100.0);
    assert!(line["env_steps_per_second"].as_f64().unwrap() > 0.0);
}
