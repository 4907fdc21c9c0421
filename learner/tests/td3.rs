//! TD3 over latent chunks: the target of Eq. 5 by hand, the target networks, the delayed actor,
//! the exported policy, and a small learning problem.

use learner::batch::TransitionBatch;
use learner::config::PolicyConfig;
use learner::replay::{ChunkRecord, ChunkReplay, ReplayConfig, ReplayDims};
use learner::td3::{FlatMlp, Refused, Td3Backend, Td3Config, Td3Dims, Td3State, update};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const DIMS: Td3Dims = Td3Dims {
    obs_dim: 3,
    latent_dim: 2,
    k: 4,
};

const BACKENDS: [Td3Backend; 2] = [Td3Backend::Fast, Td3Backend::Burn];

/// The hidden width of the small networks (`policy.hidden`).
const HIDDEN: usize = 32;

fn small_config() -> Td3Config {
    Td3Config::default()
}

/// Plain-Rust MLP forward over the flat convention (ReLU between layers, no output map).
fn mlp(flat: &FlatMlp, x: &[f32]) -> Vec<f32> {
    let mut cur = x.to_vec();
    for l in 0..flat.n_layers() {
        let (w, b) = flat.layer(l);
        let (d_in, d_out) = (flat.dims[l], flat.dims[l + 1]);
        assert_eq!(cur.len(), d_in);
        let mut next = b.to_vec();
        for i in 0..d_in {
            for j in 0..d_out {
                next[j] += cur[i] * w[i * d_out + j];
            }
        }
        if l + 1 < flat.n_layers() {
            next.iter_mut().for_each(|v| *v = v.max(0.0));
        }
        cur = next;
    }
    cur
}

fn policy(flat: &FlatMlp, s: &[f32], b: f32) -> Vec<f32> {
    mlp(flat, s).into_iter().map(|v| b * v.tanh()).collect()
}

fn q(flat: &FlatMlp, s: &[f32], z: &[f32], step: f32, k: usize) -> f32 {
    let mut x = s.to_vec();
    x.extend_from_slice(z);
    x.push(step / k as f32);
    mlp(flat, &x)[0]
}

#[test]
fn the_exported_policy_matches_the_training_forward_and_the_snapshot_forward() {
    for backend in BACKENDS {
        let state = Td3State::with_backend(small_config(), HIDDEN, DIMS, 1.7, 3, backend).unwrap();
        let flat = state.policy_flat();
        assert_eq!(flat.dims, [3, 32, 32, 2]);
        assert_eq!(flat.params.len(), 3 * 32 + 32 + 32 * 32 + 32 + 32 * 2 + 2);
        let states = [0.3, -1.2, 0.5, 2.0, 0.1, -0.4];
        let burn = state.policy(&states, 2);

        // The actors' forward over the same flat weights (protocol::snapshot).
        let d = &flat.dims;
        let layout = protocol::snapshot::MlpLayout::relu(d[0], &d[1..d.len() - 1], d[d.len() - 1]);
        let mut scratch = protocol::snapshot::ForwardScratch::for_mlp(&layout, 2);
        let mut pre = [0.0f32; 4];
        protocol::snapshot::mlp_forward(&layout, &flat.params, &states, 2, &mut scratch, &mut pre)
            .unwrap();
        for r in 0..2 {
            let mine = policy(&flat, &states[r * 3..(r + 1) * 3], 1.7);
            for j in 0..2 {
                assert!((burn[r * 2 + j] - mine[j]).abs() < 1e-5);
                assert!((burn[r * 2 + j] - 1.7 * pre[r * 2 + j].tanh()).abs() < 1e-5);
                assert!(burn[r * 2 + j].abs() <= 1.7);
            }
        }
    }
}

/// A stored chunk as the hand computations see it: states, rewards, terminated.
type RawChunk = (Vec<f32>, Vec<f32>, bool);

/// Fills a batch from a buffer of three chunks: full, cut short by a time limit, terminal.
fn three_chunk_batch(gamma: f32, n: usize) -> (TransitionBatch, Vec<RawChunk>) {
    let dims = ReplayDims {
        k: 4,
        obs_dim: 3,
        act_dim: 2,
        latent_dim: 2,
    };
    let mut buf = ChunkReplay::new(dims, 4).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut chunks = Vec::new();
    for (id, (k_exec, terminated, truncated)) in
        [(4, false, false), (2, false, true), (3, true, false)]
            .into_iter()
            .enumerate()
    {
        let mut states: Vec<f32> = (0..(k_exec + 1) * 3)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        states[0] = id as f32; // tag
        let rewards: Vec<f32> = (0..k_exec).map(|_| rng.random_range(-1.0..1.0)).collect();
        let z = [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)];
        buf.push(ChunkRecord {
            states: &states,
            z: &z,
            chunk: &[0.0; 8],
            rewards: &rewards,
            terminated,
            truncated,
            policy_version: 0,
        })
        .unwrap();
        chunks.push((states, rewards, terminated));
    }
    let mut batch = TransitionBatch::default();
    buf.sample_transitions(n, gamma, &mut rng, &mut batch)
        .unwrap();
    (batch, chunks)
}

#[test]
fn the_critic_target_matches_a_hand_computation_for_every_i() {
    for backend in BACKENDS {
        // With policy noise 0 the target is deterministic, and the first update computes it from
        // the freshly initialised target networks, which the hand computation reads out.
        let config = Td3Config {
            policy_noise: 0.0,
            ..small_config()
        };
        let b = 1.3;
        let state = Td3State::with_backend(config.clone(), HIDDEN, DIMS, b, 5, backend).unwrap();
        let (batch, chunks) = three_chunk_batch(config.gamma, 400);
        let actor_t = state.policy_target_flat();
        let critics_t = [state.critic_target_flat(0), state.critic_target_flat(1)];

        // Expected mean target, by hand from the raw chunk: for sample (chunk, i),
        // y = Σ_{j<k_exec−i} γ^j r_{t+i+j} + γ^{k_exec−i}·notdone·min_n Q̄_n(s_{t+k_exec}, π̄(s'), 0).
        let gamma = config.gamma;
        let mut expected = 0.0f64;
        let mut seen = std::collections::HashSet::new();
        for r in 0..batch.n {
            let id = batch.s_t[r * 3] as usize;
            let (states, rewards, terminated) = &chunks[id];
            let i = batch.step[r] as usize;
            seen.insert((id, i));
            let k_exec = rewards.len();
            let mut y: f32 = (0..k_exec - i)
                .map(|j| gamma.powi(j as i32) * rewards[i + j])
                .sum();
            let s_next = &states[k_exec * 3..(k_exec + 1) * 3];
            let z_next = policy(&actor_t, s_next, b);
            let q_min = q(&critics_t[0], s_next, &z_next, 0.0, 4).min(q(
                &critics_t[1],
                s_next,
                &z_next,
                0.0,
                4,
            ));
            if !terminated {
                y += gamma.powi((k_exec - i) as i32) * q_min;
            }
            // The per-sample pieces the buffer handed over agree with the hand computation.
            assert_eq!(&batch.s_next[r * 3..r * 3 + 3], s_next);
            expected += y as f64;
        }
        assert_eq!(seen.len(), 4 + 2 + 3, "every (chunk, i) pair was drawn");
        let expected = (expected / batch.n as f64) as f32;

        let mut state = state;
        let metrics = update(&mut state, &batch).unwrap();
        assert!(
            (metrics.target_mean - expected).abs() < 1e-4 * (1.0 + expected.abs()),
            "target mean {} against the hand computation {expected}",
            metrics.target_mean
        );
    }
}

#[test]
fn a_truncated_chunk_bootstraps_and_a_terminal_one_does_not() {
    for backend in BACKENDS {
        // One sample per case, built directly: rewards sum 1, discount γ² for a truncated chunk
        // cut at k_exec = 2 (i = 0), 0 for a terminal one.
        let config = Td3Config {
            policy_noise: 0.0,
            ..small_config()
        };
        let b = 1.0;
        let s_next = [0.2f32, -0.3, 0.9];
        let one = |discount: f32| TransitionBatch {
            n: 1,
            k: 4,
            obs_dim: 3,
            latent_dim: 2,
            s_i: vec![0.0; 3],
            z: vec![0.1, 0.1],
            step: vec![0.0],
            reward_sum: vec![1.0],
            s_next: s_next.to_vec(),
            discount: vec![discount],
            s_t: vec![0.0; 3],
            slot: Vec::new(),
        };
        let state = Td3State::with_backend(config.clone(), HIDDEN, DIMS, b, 9, backend).unwrap();
        let z_next = policy(&state.policy_target_flat(), &s_next, b);
        let q_min = q(&state.critic_target_flat(0), &s_next, &z_next, 0.0, 4).min(q(
            &state.critic_target_flat(1),
            &s_next,
            &z_next,
            0.0,
            4,
        ));
        assert!(
            q_min.abs() > 1e-3,
            "a bootstrap value that can be told from zero"
        );

        let mut truncated = Td3State::with_backend(config.clone(), HIDDEN, DIMS, b, 9, backend).unwrap();
        let m = update(&mut truncated, &one(0.99f32.powi(2))).unwrap();
        assert!((m.target_mean - (1.0 + 0.99f32.powi(2) * q_min)).abs() < 1e-5);

        let mut terminal = Td3State::with_backend(config.clone(), HIDDEN, DIMS, b, 9, backend).unwrap();
        let m = update(&mut terminal, &one(0.0)).unwrap();
        assert_eq!(m.target_mean, 1.0);
    }
}

#[test]
fn the_actor_moves_only_every_second_update_and_tau_one_copies() {
    for backend in BACKENDS {
        let config = Td3Config {
            tau: 1.0,
            ..small_config()
        };
        let mut state = Td3State::with_backend(config.clone(), HIDDEN, DIMS, 1.0, 1, backend).unwrap();
        let (batch, _) = three_chunk_batch(config.gamma, 16);
        let actor0 = state.policy_flat();
        let critic0 = state.critic_flat(0);
        let target0 = state.policy_target_flat();

        let m1 = update(&mut state, &batch).unwrap();
        assert!(m1.actor_loss.is_none());
        assert_eq!(
            state.policy_flat(),
            actor0,
            "the actor must not move on update 1"
        );
        assert_ne!(
            state.critic_flat(0),
            critic0,
            "the critic moves on every update"
        );
        assert_eq!(
            state.policy_target_flat(),
            target0,
            "targets move only with the actor"
        );

        let m2 = update(&mut state, &batch).unwrap();
        assert!(m2.actor_loss.is_some());
        let actor2 = state.policy_flat();
        assert_ne!(actor2, actor0, "the actor moves on update 2");
        // τ = 1: θ̄ ← 1·θ + 0·θ̄ is an exact copy.
        assert_eq!(state.policy_target_flat(), actor2);
        for m in 0..2 {
            assert_eq!(state.critic_target_flat(m), state.critic_flat(m));
        }

        let m3 = update(&mut state, &batch).unwrap();
        assert!(m3.actor_loss.is_none());
        assert_eq!(
            state.policy_flat(),
            actor2,
            "the actor must not move on update 3"
        );
        update(&mut state, &batch).unwrap();
        assert_ne!(state.policy_flat(), actor2, "the actor moves on update 4");
        assert_eq!(state.n_updates(), 4);
    }
}

#[test]
fn soft_updates_mix_with_tau() {
    for backend in BACKENDS {
        let config = Td3Config {
            tau: 0.25,
            ..small_config()
        };
        let mut state = Td3State::with_backend(config.clone(), HIDDEN, DIMS, 1.0, 2, backend).unwrap();
        let (batch, _) = three_chunk_batch(config.gamma, 16);
        let before = state.critic_target_flat(1);
        update(&mut state, &batch).unwrap();
        update(&mut state, &batch).unwrap();
        let online = state.critic_flat(1);
        let after = state.critic_target_flat(1);
        for ((a, o), t) in after.params.iter().zip(&online.params).zip(&before.params) {
            assert!((a - (0.25 * o + 0.75 * t)).abs() < 1e-6);
        }
    }
}

#[test]
fn bad_batches_and_configs_are_clear_errors() {
    let mut state = Td3State::new(small_config(), HIDDEN, DIMS, 1.0, 0).unwrap();
    let (mut batch, _) = three_chunk_batch(0.99, 8);
    batch.discount.pop();
    let err = update(&mut state, &batch).unwrap_err();
    assert!(err.to_string().contains("`discount`"), "{err}");

    let bad = ReplayConfig {
        batch_size: 0,
        ..ReplayConfig::default()
    };
    let err = bad.validate().unwrap_err();
    assert!(err.to_string().contains("replay.batch_size"), "{err}");
    assert!(Td3State::new(Td3Config::default(), HIDDEN, DIMS, f32::NAN, 0).is_err());
    let err = Td3State::new(Td3Config::default(), 0, DIMS, 1.0, 0).err().unwrap();
    assert!(err.to_string().contains("policy.hidden"), "{err}");

    // The official TD3 values, and the config file's strictness.
    let d = Td3Config::default();
    let (policy, replay) = (PolicyConfig::default(), ReplayConfig::default());
    assert_eq!(
        (d.actor_lr, d.critic_lr, d.gamma, d.tau),
        (3e-4, 3e-4, 0.99, 0.005)
    );
    assert_eq!(
        (d.policy_noise, d.noise_clip, d.policy_frequency),
        (0.2, 0.5, 2)
    );
    assert_eq!(
        (d.exploration_noise, policy.hidden, replay.batch_size, replay.buffer_size),
        (0.1, 256, 100, 100_000)
    );
    assert_eq!(d.adam_epsilon, 1e-8);
    let parsed: Td3Config = toml::from_str("tau = 0.01").unwrap();
    assert_eq!(parsed.tau, 0.01);
    assert_eq!(parsed.gamma, 0.99);
    assert!(toml::from_str::<Td3Config>("tua = 0.01").is_err());
    assert_eq!(replay.buffer_chunks(4), 25_000);
    assert_eq!(replay.buffer_chunks(8), 12_500);
}

/// A one-step bandit in the latent space: `s` is one of four fixed states, the reward is
/// `−‖z − z*(s)‖²` with `z*(s)` known, every chunk terminates (`discount = 0`). The optimal
/// policy is `π(s) = z*(s)`; TD3 must get within 0.1 of it in every coordinate.
#[test]
fn td3_finds_the_known_optimal_action_on_a_tiny_problem() {
    for backend in BACKENDS {
        let dims = Td3Dims {
            obs_dim: 2,
            latent_dim: 2,
            k: 1,
        };
        let (hidden, n) = (64, 64);
        let config = Td3Config {
            actor_lr: 1e-3,
            critic_lr: 1e-3,
            ..Td3Config::default()
        };
        let b = 1.0;
        let states: [[f32; 2]; 4] = [[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]];
        let optimal: [[f32; 2]; 4] = [[0.5, -0.3], [-0.6, 0.2], [0.1, 0.7], [-0.2, -0.5]];
        let mut state = Td3State::with_backend(config.clone(), hidden, dims, b, 42, backend).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(42);
        let mut batch = TransitionBatch {
            n,
            k: 1,
            obs_dim: 2,
            latent_dim: 2,
            s_i: vec![0.0; n * 2],
            z: vec![0.0; n * 2],
            step: vec![0.0; n],
            reward_sum: vec![0.0; n],
            s_next: vec![0.0; n * 2],
            discount: vec![0.0; n],
            s_t: vec![0.0; n * 2],
            slot: Vec::new(),
        };
        let updates = 1500;
        for _ in 0..updates {
            // Uniformly random actions over [-b, b]: the critic sees the whole box.
            for r in 0..n {
                let c = rng.random_range(0..4);
                let z = [rng.random_range(-b..b), rng.random_range(-b..b)];
                let reward = -((z[0] - optimal[c][0]).powi(2) + (z[1] - optimal[c][1]).powi(2));
                batch.s_i[r * 2..r * 2 + 2].copy_from_slice(&states[c]);
                batch.s_t[r * 2..r * 2 + 2].copy_from_slice(&states[c]);
                batch.s_next[r * 2..r * 2 + 2].copy_from_slice(&states[(c + 1) % 4]);
                batch.z[r * 2..r * 2 + 2].copy_from_slice(&z);
                batch.reward_sum[r] = reward;
            }
            update(&mut state, &batch).unwrap();
        }
        let flat: Vec<f32> = states.iter().flatten().copied().collect();
        let z = state.policy(&flat, 4);
        for c in 0..4 {
            for j in 0..2 {
                assert!(
                    (z[c * 2 + j] - optimal[c][j]).abs() < 0.1,
                    "state {c}: π = {:?}, optimal {:?}",
                    &z[c * 2..c * 2 + 2],
                    optimal[c]
                );
            }
        }
    }
}

/// The default plain-Rust backend and the burn reference compute the same update: the same
/// seed gives the same networks, and after a few critic and actor updates on the same batches
/// (same noise, drawn by the state) the metrics and every parameter agree.
#[test]
fn the_fast_backend_computes_what_the_burn_backend_computes() {
    let dims = Td3Dims {
        obs_dim: 5,
        latent_dim: 3,
        k: 4,
    };
    let hidden = 48;
    let config = Td3Config {
        tau: 0.1,
        ..Td3Config::default()
    };
    let b = 1.4;
    let mut fast = Td3State::with_backend(config.clone(), hidden, dims, b, 77, Td3Backend::Fast).unwrap();
    let mut burn = Td3State::with_backend(config.clone(), hidden, dims, b, 77, Td3Backend::Burn).unwrap();
    assert_eq!(fast.policy_flat(), burn.policy_flat());
    assert_eq!(fast.critic_flat(1), burn.critic_flat(1));

    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let n = 37; // not a multiple of any kernel block
    let mut max_moved = 0.0f32;
    for u in 0..6 {
        let mut batch = TransitionBatch {
            n,
            k: 4,
            obs_dim: 5,
            latent_dim: 3,
            s_i: (0..n * 5).map(|_| rng.random_range(-1.0..1.0)).collect(),
            z: (0..n * 3).map(|_| rng.random_range(-b..b)).collect(),
            step: (0..n).map(|_| rng.random_range(0..4) as f32).collect(),
            reward_sum: (0..n).map(|_| rng.random_range(-2.0..2.0)).collect(),
            s_next: (0..n * 5).map(|_| rng.random_range(-1.0..1.0)).collect(),
            discount: (0..n)
                .map(|_| if rng.random_bool(0.2) { 0.0 } else { 0.97 })
                .collect(),
            s_t: Vec::new(),
            slot: Vec::new(),
        };
        batch.s_t = batch.s_i.clone();
        let before = fast.policy_flat();
        let mf = update(&mut fast, &batch).unwrap();
        let mb = update(&mut burn, &batch).unwrap();
        let rel = |a: f32, b: f32| (a - b).abs() <= 1e-4 * (1.0 + b.abs());
        assert!(
            rel(mf.target_mean, mb.target_mean),
            "update {u}: target {} vs {}",
            mf.target_mean,
            mb.target_mean
        );
        assert!(
            rel(mf.critic_loss, mb.critic_loss),
            "update {u}: loss {} vs {}",
            mf.critic_loss,
            mb.critic_loss
        );
        assert!(
            rel(mf.q1_mean, mb.q1_mean) && rel(mf.q2_mean.unwrap(), mb.q2_mean.unwrap()),
            "update {u}: q means"
        );
        assert_eq!(mf.actor_loss.is_some(), mb.actor_loss.is_some());
        if let (Some(a), Some(c)) = (mf.actor_loss, mb.actor_loss) {
            assert!(rel(a, c), "update {u}: actor loss {a} vs {c}");
        }
        let after = fast.policy_flat();
        for (x, y) in after.params.iter().zip(&before.params) {
            max_moved = max_moved.max((x - y).abs());
        }
    }
    // Adam moves each parameter by up to lr = 3e-4 a step; the two backends must agree to a
    // small fraction of that.
    assert!(max_moved > 2e-4, "the actor moved (by {max_moved})");
    let compare = |what: &str, a: &FlatMlp, c: &FlatMlp| {
        assert_eq!(a.dims, c.dims);
        let worst = a
            .params
            .iter()
            .zip(&c.params)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0f32, f32::max);
        assert!(worst < 2e-5, "{what}: the backends differ by up to {worst}");
    };
    compare("actor", &fast.policy_flat(), &burn.policy_flat());
    compare(
        "actor target",
        &fast.policy_target_flat(),
        &burn.policy_target_flat(),
    );
    for m in 0..2 {
        compare("critic", &fast.critic_flat(m), &burn.critic_flat(m));
        compare(
            "critic target",
            &fast.critic_target_flat(m),
            &burn.critic_target_flat(m),
        );
    }
    let s = [0.1, 0.2, -0.3, 0.4, -0.5];
    let (pf, pb) = (fast.policy(&s, 1), burn.policy(&s, 1));
    for (x, y) in pf.iter().zip(&pb) {
        assert!((x - y).abs() < 1e-5);
    }
    let (qf, qb) = (
        fast.q_values(1, &s, &pf, &[2.0]),
        burn.q_values(1, &s, &pf, &[2.0]),
    );
    assert!((qf[0] - qb[0]).abs() < 1e-4);
}

#[test]
fn exploration_noise_is_scaled_by_its_unit_and_clipped_to_the_box() {
    use learner::td3::NoiseUnit;
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let b = 2.5;
    // Far from the bounds: the noise has std σ_expl·b (unit b) or σ_expl (unit one).
    let n = 20_000;
    for (unit, expected) in [(NoiseUnit::B, 0.25), (NoiseUnit::One, 0.1)] {
        let mut z = vec![0.0f32; n];
        learner::td3::explore(&mut z, b, 0.1 * unit.scale(b), &mut rng);
        let mean = z.iter().sum::<f32>() / n as f32;
        let std = (z.iter().map(|v| (v - mean).powi(2)).sum::<f32>() / n as f32).sqrt();
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((std - expected).abs() < 0.01, "{unit:?}: std {std}, expected {expected}");
    }
    // At the bound: clipped into [-b, b].
    let mut z = vec![b; 1000];
    learner::td3::explore(&mut z, b, 0.1 * b, &mut rng);
    assert!(z.iter().all(|v| (-b..=b).contains(v)));
    assert!(z.iter().any(|&v| v < b));

    // A new range moves the policy's box with it.
    let mut state = Td3State::new(small_config(), HIDDEN, DIMS, 1.0, 4).unwrap();
    state.set_range(0.3).unwrap();
    assert_eq!(state.range(), 0.3);
    let out = state.policy(&[5.0, -5.0, 5.0, -3.0, 3.0, 9.0], 2);
    assert!(out.iter().all(|v| v.abs() <= 0.3));
    assert!(state.set_range(0.0).is_err());
}

#[test]
fn a_checkpointed_state_continues_exactly_where_it_stopped() {
    let config = small_config();
    let mut state = Td3State::new(config.clone(), HIDDEN, DIMS, 1.2, 21).unwrap();
    let (batch, _) = three_chunk_batch(config.gamma, 16);
    for _ in 0..3 {
        update(&mut state, &batch).unwrap();
    }
    let bytes = state.to_bytes().unwrap();
    let mut restored = Td3State::from_bytes(&bytes).unwrap();
    assert_eq!(restored.n_updates(), 3);
    assert_eq!(restored.range(), 1.2);
    assert_eq!(restored.config(), state.config());
    assert_eq!(restored.hidden(), HIDDEN);
    // The next updates (one with the actor, one without) are bit for bit the same: parameters,
    // Adam moments, counters and the noise RNG all came back.
    for _ in 0..2 {
        let a = update(&mut state, &batch).unwrap();
        let b = update(&mut restored, &batch).unwrap();
        assert_eq!(a, b);
    }
    assert_eq!(state.policy_flat(), restored.policy_flat());
    assert_eq!(state.critic_target_flat(1), restored.critic_target_flat(1));
    assert_eq!(state.to_bytes().unwrap(), restored.to_bytes().unwrap());

    // Damage, foreign bytes and another version are errors that say so.
    let mut flipped = bytes.clone();
    let mid = flipped.len() / 2;
    flipped[mid] ^= 4;
    let err = Td3State::from_bytes(&flipped).err().unwrap();
    assert!(err.to_string().contains("damaged: checksum mismatch"), "{err}");
    let err = Td3State::from_bytes(&bytes[..bytes.len() - 1]).err().unwrap();
    assert!(err.to_string().contains("damaged: truncated"), "{err}");
    let err = Td3State::from_bytes(b"ACRCHUNK and more bytes")
        .err()
        .unwrap();
    assert!(err.to_string().contains("not a TD3 state (expected the magic"), "{err}");
    let mut old = bytes.clone();
    old[8..12].copy_from_slice(&1u32.to_le_bytes());
    let err = Td3State::from_bytes(&old).err().unwrap();
    assert!(err.to_string().contains("format version 1 is no longer read; this build reads version 2"), "{err}");
    let burn = Td3State::with_backend(config, HIDDEN, DIMS, 1.0, 0, Td3Backend::Burn).unwrap();
    assert!(burn.to_bytes().is_err());
}

/// Every network of the state, flat: policy, its target, both critics, their targets.
fn all_nets(state: &Td3State) -> Vec<FlatMlp> {
    vec![
        state.policy_flat(),
        state.policy_target_flat(),
        state.critic_flat(0),
        state.critic_flat(1),
        state.critic_target_flat(0),
        state.critic_target_flat(1),
    ]
}

#[test]
fn a_non_finite_critic_loss_is_refused_and_changes_nothing() {
    for backend in BACKENDS {
        let config = small_config();
        let mut state = Td3State::with_backend(config.clone(), HIDDEN, DIMS, 1.0, 1, backend).unwrap();
        let (mut batch, _) = three_chunk_batch(config.gamma, 16);
        // One finite update first, so that Adam's moments are not zero.
        assert_eq!(update(&mut state, &batch).unwrap().refused, None);
        let before = all_nets(&state);
        batch.reward_sum[3] = f32::INFINITY;
        for _ in 0..2 {
            // Update 2 would move the actor too; neither moves anything.
            let m = update(&mut state, &batch).unwrap();
            assert_eq!(m.refused, Some(Refused::CriticLoss), "{backend:?}");
            assert!(!m.critic_loss.is_finite());
            assert!(m.actor_loss.is_none());
            assert_eq!(all_nets(&state), before, "{backend:?}: a refused update changed a network");
        }
        assert_eq!(state.non_finite_part(), None);
        // A finite batch trains again.
        batch.reward_sum[3] = 0.5;
        assert_eq!(update(&mut state, &batch).unwrap().refused, None);
        assert_ne!(state.critic_flat(0), before[2]);
    }
}

#[test]
fn a_nan_in_the_policy_or_a_critic_is_refused_at_the_next_step_and_named() {
    let config = small_config();
    let (batch, _) = three_chunk_batch(config.gamma, 16);

    // A NaN in the policy (an output bias): the critic steps go on (they read only the target
    // policy), the actor step is refused (its gradient is NaN through tanh) and neither the
    // policy's target nor anything else takes the NaN.
    let mut state = Td3State::new(config.clone(), HIDDEN, DIMS, 1.0, 1).unwrap();
    state.poison(true).unwrap();
    assert_eq!(state.non_finite_part(), Some("the policy"));
    assert_eq!(update(&mut state, &batch).unwrap().refused, None);
    let target = state.policy_target_flat();
    let m = update(&mut state, &batch).unwrap();
    assert!(matches!(m.refused, Some(Refused::ActorLoss | Refused::ActorGradient)), "{:?}", m.refused);
    assert_eq!(state.policy_target_flat(), target, "the refused actor step moved the target policy");
    assert!(state.policy_target_flat().params.iter().all(|v| v.is_finite()));
    assert!(state.critic_flat(0).params.iter().all(|v| v.is_finite()));

    // A NaN in a critic: every update is refused whole.
    let mut state = Td3State::new(config.clone(), HIDDEN, DIMS, 1.0, 1).unwrap();
    state.poison(false).unwrap();
    assert_eq!(state.non_finite_part(), Some("a critic"));
    let before = all_nets(&state);
    for _ in 0..3 {
        assert_eq!(update(&mut state, &batch).unwrap().refused, Some(Refused::CriticLoss));
    }
    let after = all_nets(&state);
    for i in [0, 1, 2, 4, 5] {
        assert_eq!(after[i], before[i], "network {i} moved"); // 3 (critic 2) holds the NaN
    }
    assert!(state.critic_target_flat(1).params.iter().all(|v| v.is_finite()));

    // The reference backend cannot be poisoned (the fault is injected on the fast path only).
    let mut burn = Td3State::with_backend(config, HIDDEN, DIMS, 1.0, 1, Td3Backend::Burn).unwrap();
    assert!(burn.poison(false).unwrap_err().to_string().contains("not supported"));
}

// DDPG (`learner::algo::ddpg`): TD3's update with one critic, no smoothing and no delay.

use learner::algo::ddpg::{DdpgConfig, DdpgState};

#[test]
fn ddpgs_target_is_its_one_target_critic_at_the_target_policy_by_hand() {
    for backend in BACKENDS {
        let config = DdpgConfig::default();
        let b = 1.3;
        let mut state = DdpgState::with_backend(&config, HIDDEN, DIMS, b, 5, backend).unwrap();
        assert_eq!(state.core().critics(), 1);
        let (batch, chunks) = three_chunk_batch(config.gamma, 400);
        let actor_t = state.core().policy_target_flat();
        let critic_t = state.core().critic_target_flat(0);
        // y = Σ_{j<k_exec−i} γ^j r_{t+i+j} + γ^{k_exec−i}·notdone·Q̄(s_{t+k_exec}, π̄(s'), 0):
        // no noise (DDPG smooths nothing), no minimum (one critic).
        let gamma = config.gamma;
        let mut expected = 0.0f64;
        for r in 0..batch.n {
            let (states, rewards, terminated) = &chunks[batch.s_t[r * 3] as usize];
            let i = batch.step[r] as usize;
            let k_exec = rewards.len();
            let mut y: f32 = (0..k_exec - i).map(|j| gamma.powi(j as i32) * rewards[i + j]).sum();
            let s_next = &states[k_exec * 3..(k_exec + 1) * 3];
            if !terminated {
                y += gamma.powi((k_exec - i) as i32) * q(&critic_t, s_next, &policy(&actor_t, s_next, b), 0.0, 4);
            }
            expected += y as f64;
        }
        let expected = (expected / batch.n as f64) as f32;
        let m = state.step(&batch).unwrap();
        assert!((m.target_mean - expected).abs() < 1e-4 * (1.0 + expected.abs()), "target mean {} against {expected}", m.target_mean);
        assert_eq!(m.q2_mean, None, "one critic");
    }
}

#[test]
fn ddpg_moves_its_actor_and_both_targets_on_every_update() {
    for backend in BACKENDS {
        let config = DdpgConfig { tau: 1.0, ..DdpgConfig::default() };
        let mut state = DdpgState::with_backend(&config, HIDDEN, DIMS, 1.0, 1, backend).unwrap();
        let (batch, _) = three_chunk_batch(config.gamma, 16);
        let mut actor = state.core().policy_flat();
        for u in 1..=3 {
            let m = state.step(&batch).unwrap();
            assert!(m.actor_loss.is_some(), "update {u}: the actor moves (no delay)");
            let now = state.core().policy_flat();
            assert_ne!(now, actor, "update {u}");
            // τ = 1: both targets are exact copies after every update.
            assert_eq!(state.core().policy_target_flat(), now);
            assert_eq!(state.core().critic_target_flat(0), state.core().critic_flat(0));
            actor = now;
        }
    }
}

/// DDPG's fast backend against its burn reference, parameter by parameter, as TD3's.
#[test]
fn the_fast_ddpg_computes_what_the_burn_ddpg_computes() {
    let dims = Td3Dims { obs_dim: 5, latent_dim: 3, k: 4 };
    let config = DdpgConfig { tau: 0.1, ..DdpgConfig::default() };
    let b = 1.4;
    let mut fast = DdpgState::with_backend(&config, 48, dims, b, 77, Td3Backend::Fast).unwrap();
    let mut burn = DdpgState::with_backend(&config, 48, dims, b, 77, Td3Backend::Burn).unwrap();
    assert_eq!(fast.core().critic_flat(0), burn.core().critic_flat(0));
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let n = 37;
    for u in 0..6 {
        let s_i: Vec<f32> = (0..n * 5).map(|_| rng.random_range(-1.0..1.0)).collect();
        let batch = TransitionBatch {
            n,
            k: 4,
            obs_dim: 5,
            latent_dim: 3,
            s_t: s_i.clone(),
            s_i,
            z: (0..n * 3).map(|_| rng.random_range(-b..b)).collect(),
            step: (0..n).map(|_| rng.random_range(0..4) as f32).collect(),
            reward_sum: (0..n).map(|_| rng.random_range(-2.0..2.0)).collect(),
            s_next: (0..n * 5).map(|_| rng.random_range(-1.0..1.0)).collect(),
            discount: (0..n).map(|_| if rng.random_bool(0.2) { 0.0 } else { 0.97 }).collect(),
            slot: Vec::new(),
        };
        let (mf, mb) = (fast.step(&batch).unwrap(), burn.step(&batch).unwrap());
        let rel = |a: f32, b: f32| (a - b).abs() <= 1e-4 * (1.0 + b.abs());
        assert!(rel(mf.target_mean, mb.target_mean) && rel(mf.critic_loss, mb.critic_loss) && rel(mf.q1_mean, mb.q1_mean), "update {u}");
        assert!(rel(mf.actor_loss.unwrap(), mb.actor_loss.unwrap()), "update {u}: actor loss");
    }
    let worst = |a: &FlatMlp, c: &FlatMlp| a.params.iter().zip(&c.params).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
    let (f, r) = (fast.core(), burn.core());
    for (what, a, c) in [
        ("actor", f.policy_flat(), r.policy_flat()),
        ("actor target", f.policy_target_flat(), r.policy_target_flat()),
        ("critic", f.critic_flat(0), r.critic_flat(0)),
        ("critic target", f.critic_target_flat(0), r.critic_target_flat(0)),
    ] {
        assert!(worst(&a, &c) < 2e-5, "{what}: the backends differ by up to {}", worst(&a, &c));
    }
}

#[test]
fn ddpg_finds_the_known_optimal_action_on_a_tiny_problem() {
    let dims = Td3Dims { obs_dim: 2, latent_dim: 2, k: 1 };
    let n = 64;
    let config = DdpgConfig { actor_lr: 1e-3, critic_lr: 1e-3, ..DdpgConfig::default() };
    let states: [[f32; 2]; 4] = [[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]];
    let optimal: [[f32; 2]; 4] = [[0.5, -0.3], [-0.6, 0.2], [0.1, 0.7], [-0.2, -0.5]];
    let mut state = DdpgState::new(&config, 64, dims, 1.0, 42).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    let mut batch = TransitionBatch {
        n,
        k: 1,
        obs_dim: 2,
        latent_dim: 2,
        s_i: vec![0.0; n * 2],
        z: vec![0.0; n * 2],
        step: vec![0.0; n],
        reward_sum: vec![0.0; n],
        s_next: vec![0.0; n * 2],
        discount: vec![0.0; n],
        s_t: vec![0.0; n * 2],
        slot: Vec::new(),
    };
    for _ in 0..1500 {
        for r in 0..n {
            let c = rng.random_range(0..4);
            let z = [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)];
            batch.reward_sum[r] = -((z[0] - optimal[c][0]).powi(2) + (z[1] - optimal[c][1]).powi(2));
            batch.s_i[r * 2..r * 2 + 2].copy_from_slice(&states[c]);
            batch.s_t[r * 2..r * 2 + 2].copy_from_slice(&states[c]);
            batch.s_next[r * 2..r * 2 + 2].copy_from_slice(&states[(c + 1) % 4]);
            batch.z[r * 2..r * 2 + 2].copy_from_slice(&z);
        }
        state.step(&batch).unwrap();
    }
    let z = state.core().policy(&states.concat(), 4);
    for c in 0..4 {
        for j in 0..2 {
            assert!((z[c * 2 + j] - optimal[c][j]).abs() < 0.1, "state {c}: π = {:?}, optimal {:?}", &z[c * 2..c * 2 + 2], optimal[c]);
        }
    }
}
