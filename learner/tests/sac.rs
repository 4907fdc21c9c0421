//! SAC over latent chunks: one update's target, losses and temperature by hand (f64), the fast
//! backend against its burn reference, the state through bytes, the divergence guard, and a
//! small learning problem.

use learner::algo::sac::{SacBackend, SacConfig, SacState, update};
use learner::algo::{self, PolicyDims, Section, UpdateReport};
use learner::batch::TransitionBatch;
use learner::td3::{FlatMlp, Refused};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const DIMS: PolicyDims = PolicyDims { obs_dim: 3, latent_dim: 2, k: 4 };
const HIDDEN: usize = 32;
const BACKENDS: [SacBackend; 2] = [SacBackend::Fast, SacBackend::Burn];

/// Plain f64 MLP forward over the flat convention (ReLU between layers, no output map).
fn mlp(flat: &FlatMlp, x: &[f64]) -> Vec<f64> {
    let mut cur = x.to_vec();
    for l in 0..flat.n_layers() {
        let (w, b) = flat.layer(l);
        let (d_in, d_out) = (flat.dims[l], flat.dims[l + 1]);
        let mut next: Vec<f64> = b.iter().map(|&v| v as f64).collect();
        for i in 0..d_in {
            for j in 0..d_out {
                next[j] += cur[i] * w[i * d_out + j] as f64;
            }
        }
        if l + 1 < flat.n_layers() {
            next.iter_mut().for_each(|v| *v = v.max(0.0));
        }
        cur = next;
    }
    cur
}

fn f64s(x: &[f32]) -> Vec<f64> {
    x.iter().map(|&v| v as f64).collect()
}

/// The squashed Gaussian's draw by its definition: `z = b·tanh(m + σε)`,
/// `log π = Σ log N(u; m, σ²) − log(1 − tanh² u) − log b`.
fn draw(actor: &FlatMlp, s: &[f64], eps: &[f64], b: f64) -> (Vec<f64>, f64) {
    let out = mlp(actor, s);
    let l = eps.len();
    let (mut z, mut logp) = (Vec::new(), 0.0);
    for j in 0..l {
        let log_std = out[l + j].clamp(-20.0, 2.0);
        let sigma = log_std.exp();
        let u = out[j] + sigma * eps[j];
        let zu = (u - out[j]) / sigma;
        logp += -0.5 * zu * zu - log_std - 0.5 * (2.0 * std::f64::consts::PI).ln();
        logp -= (1.0 - u.tanh().powi(2)).ln();
        logp -= b.ln();
        z.push(b * u.tanh());
    }
    (z, logp)
}

fn q(critic: &FlatMlp, s: &[f64], z: &[f64], step: f64) -> f64 {
    let mut x = s.to_vec();
    x.extend_from_slice(z);
    x.push(step);
    mlp(critic, &x)[0]
}

fn batch(n: usize, dims: PolicyDims, b: f32, seed: u64) -> TransitionBatch {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let PolicyDims { obs_dim, latent_dim, k } = dims;
    let mut v = |len: usize, lo: f32, hi: f32| -> Vec<f32> { (0..len).map(|_| rng.random_range(lo..hi)).collect() };
    let s_i = v(n * obs_dim, -1.0, 1.0);
    TransitionBatch {
        n,
        k,
        obs_dim,
        latent_dim,
        s_t: v(n * obs_dim, -1.0, 1.0),
        s_i,
        z: v(n * latent_dim, -b, b),
        step: v(n, 0.0, k as f32).into_iter().map(f32::floor).collect(),
        reward_sum: v(n, -2.0, 2.0),
        s_next: v(n * obs_dim, -1.0, 1.0),
        discount: v(n, 0.0, 1.0).into_iter().map(|d| if d < 0.2 { 0.0 } else { 0.97 }).collect(),
        slot: Vec::new(),
    }
}

/// The target, the critic loss, the actor loss (through the updated critics) and the
/// temperature's loss and step, each against the module docs' formula in f64 from the networks
/// before and after the update and the update's own draws of `ε`.
#[test]
fn one_sac_update_is_its_formulas_by_hand() {
    for backend in BACKENDS {
        let b = 1.6f32;
        let config = SacConfig { initial_alpha: 0.3, ..SacConfig::default() };
        let mut state = SacState::with_backend(config.clone(), HIDDEN, DIMS, b, 4, backend).unwrap();
        let n = 9;
        let batch = batch(n, DIMS, b, 8);
        let (actor, targets, critics) = (state.policy_flat(), [state.critic_target_flat(0), state.critic_target_flat(1)], [state.critic_flat(0), state.critic_flat(1)]);
        let m = update(&mut state, &batch).unwrap();
        let (eps_next, eps) = state.last_draws();
        let (eps_next, eps) = (f64s(eps_next), f64s(eps));
        let (o, l, alpha) = (DIMS.obs_dim, DIMS.latent_dim, 0.3f64);
        let (s_next, s_t, s_i, z) = (f64s(&batch.s_next), f64s(&batch.s_t), f64s(&batch.s_i), f64s(&batch.z));
        let (mut y_sum, mut loss) = (0.0, 0.0);
        for r in 0..n {
            let (zn, logp) = draw(&actor, &s_next[r * o..(r + 1) * o], &eps_next[r * l..(r + 1) * l], b as f64);
            let sn = &s_next[r * o..(r + 1) * o];
            let v = q(&targets[0], sn, &zn, 0.0).min(q(&targets[1], sn, &zn, 0.0)) - alpha * logp;
            let y = batch.reward_sum[r] as f64 + batch.discount[r] as f64 * v;
            y_sum += y;
            for c in &critics {
                let d = q(c, &s_i[r * o..(r + 1) * o], &z[r * l..(r + 1) * l], batch.step[r] as f64 / 4.0) - y;
                loss += d * d / n as f64;
            }
        }
        let close = |what: &str, got: f32, want: f64| assert!((got as f64 - want).abs() <= 2e-4 * (1.0 + want.abs()), "{backend:?} {what}: {got} vs {want}");
        close("target mean", m.target_mean, y_sum / n as f64);
        close("critic loss", m.critic_loss, loss);
        assert_eq!(m.alpha, 0.3f32.ln().exp());
        // The actor's loss reads the critics after their step.
        let updated = [state.critic_flat(0), state.critic_flat(1)];
        let (mut actor_loss, mut logp_sum) = (0.0, 0.0);
        for r in 0..n {
            let st = &s_t[r * o..(r + 1) * o];
            let (zt, logp) = draw(&actor, st, &eps[r * l..(r + 1) * l], b as f64);
            actor_loss += (alpha * logp - q(&updated[0], st, &zt, 0.0).min(q(&updated[1], st, &zt, 0.0))) / n as f64;
            logp_sum += logp;
        }
        close("actor loss", m.actor_loss.unwrap(), actor_loss);
        close("entropy", m.entropy.unwrap(), -logp_sum / n as f64);
        let gap = logp_sum / n as f64 + state.target_entropy() as f64;
        close("alpha loss", m.alpha_loss.unwrap(), -alpha * gap);
        // Adam's first step moves log α by −lr·sign(gradient); the gradient is −α·gap.
        let moved = state.log_alpha() as f64 - 0.3f64.ln();
        assert!((moved - 3e-4 * gap.signum()).abs() < 1e-6, "{backend:?}: log α moved {moved}, gap {gap}");
        // The actor moved, the critics' targets moved towards the critics by τ.
        assert_ne!(state.policy_flat(), actor);
        let t = state.critic_target_flat(0);
        let want: Vec<f32> = targets[0].params.iter().zip(&updated[0].params).map(|(a, c)| 0.995 * a + 0.005 * c).collect();
        assert!(t.params.iter().zip(&want).all(|(a, w)| (a - w).abs() < 1e-6), "{backend:?}: the soft target update");
    }
}

/// The fast backend against its burn reference over several updates, parameter by parameter.
#[test]
fn the_fast_sac_computes_what_the_burn_sac_computes() {
    let dims = PolicyDims { obs_dim: 5, latent_dim: 3, k: 4 };
    let config = SacConfig { tau: 0.1, alpha_lr: 3e-2, ..SacConfig::default() };
    let b = 1.4;
    let mut fast = SacState::with_backend(config.clone(), 48, dims, b, 77, SacBackend::Fast).unwrap();
    let mut burn = SacState::with_backend(config, 48, dims, b, 77, SacBackend::Burn).unwrap();
    assert_eq!(fast.policy_flat(), burn.policy_flat());
    for u in 0..6 {
        let batch = batch(37, dims, b, 100 + u);
        let (mf, mb) = (update(&mut fast, &batch).unwrap(), update(&mut burn, &batch).unwrap());
        let rel = |a: f32, b: f32| (a - b).abs() <= 1e-4 * (1.0 + b.abs());
        for (what, a, c) in [
            ("target", mf.target_mean, mb.target_mean),
            ("critic loss", mf.critic_loss, mb.critic_loss),
            ("q1", mf.q1_mean, mb.q1_mean),
            ("q2", mf.q2_mean, mb.q2_mean),
            ("actor loss", mf.actor_loss.unwrap(), mb.actor_loss.unwrap()),
            ("entropy", mf.entropy.unwrap(), mb.entropy.unwrap()),
            ("alpha loss", mf.alpha_loss.unwrap(), mb.alpha_loss.unwrap()),
            ("alpha", mf.alpha, mb.alpha),
        ] {
            assert!(rel(a, c), "update {u}: {what} {a} vs {c}");
        }
    }
    let worst = |a: &FlatMlp, c: &FlatMlp| a.params.iter().zip(&c.params).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
    for (what, a, c) in [
        ("actor", fast.policy_flat(), burn.policy_flat()),
        ("critic 1", fast.critic_flat(0), burn.critic_flat(0)),
        ("critic 2", fast.critic_flat(1), burn.critic_flat(1)),
        ("critic target 2", fast.critic_target_flat(1), burn.critic_target_flat(1)),
    ] {
        assert!(worst(&a, &c) < 2e-5, "{what}: the backends differ by up to {}", worst(&a, &c));
    }
    assert!((fast.log_alpha() - burn.log_alpha()).abs() < 1e-5, "log α {} vs {}", fast.log_alpha(), burn.log_alpha());
    assert!(fast.log_alpha() != 0.0);
}

/// A state through bytes continues bit for bit; a damaged or foreign state is refused.
#[test]
fn a_sac_state_through_bytes_continues_exactly() {
    let mut a = SacState::new(SacConfig::default(), HIDDEN, DIMS, 1.2, 3).unwrap();
    for u in 0..3 {
        update(&mut a, &batch(16, DIMS, 1.2, u)).unwrap();
    }
    let bytes = a.to_bytes().unwrap();
    let mut b = SacState::from_bytes(&bytes).unwrap();
    for u in 3..6 {
        let batch = batch(16, DIMS, 1.2, u);
        assert_eq!(update(&mut a, &batch).unwrap(), update(&mut b, &batch).unwrap());
    }
    assert_eq!(a.policy_flat(), b.policy_flat());
    assert_eq!(a.critic_target_flat(1), b.critic_target_flat(1));
    assert_eq!(a.log_alpha().to_bits(), b.log_alpha().to_bits());
    let mut bad = bytes.clone();
    let at = bad.len() / 2;
    bad[at] ^= 0x40;
    assert!(SacState::from_bytes(&bad).is_err());
    let td3 = learner::td3::Td3State::new(Default::default(), HIDDEN, DIMS, 1.2, 3).unwrap().to_bytes().unwrap();
    let err = SacState::from_bytes(&td3).err().unwrap().to_string();
    assert!(err.contains("SAC"), "{err}");
}

/// Through the seam: the named scalars, a squashed Gaussian head in the snapshot, a refused
/// critic step that changes nothing.
#[test]
fn sac_through_the_seam_names_its_values_and_its_guard_refuses_by_part() {
    let config = SacConfig::default();
    let mut seam = algo::build(&config, HIDDEN, DIMS, 1.5, 9).unwrap();
    assert_eq!(seam.name(), "sac");
    assert!(seam.policy_layout().head.is_stochastic());
    assert_eq!(config.acting_noise().0, 0.0);
    let mut report = UpdateReport::default();
    let mut b = batch(12, DIMS, 1.5, 1);
    seam.update(&mut b, &mut report).unwrap();
    assert_eq!(report.applied, ["critic steps", "actor steps"]);
    let names: Vec<&str> = report.scalars.iter().map(|s| s.key).collect();
    for want in ["losses/qf_loss", "losses/qf1_values", "losses/alpha", "losses/actor_loss", "losses/entropy", "losses/alpha_loss"] {
        assert!(names.contains(&want), "{want} in {names:?}");
    }
    let bytes = seam.state_to_bytes().unwrap();
    let mut other = algo::build(&SacConfig { tau: 0.01, ..config.clone() }, HIDDEN, DIMS, 1.5, 9).unwrap();
    let err = other.load_state(&bytes).unwrap_err().to_string();
    assert!(err.contains("config differs"), "{err}");
    let td3 = algo::build(&learner::td3::Td3Config::default(), HIDDEN, DIMS, 1.5, 9).unwrap();
    assert!(seam.load_state(&td3.state_to_bytes().unwrap()).is_err());

    seam.poison("critic").unwrap();
    seam.update(&mut b, &mut report).unwrap();
    assert!(!report.counts());
    assert_eq!(report.refused.as_ref().unwrap().part, "critic steps");

    // A refused critic step moves nothing; a refused actor step leaves the actor and α.
    let mut state = SacState::new(config.clone(), HIDDEN, DIMS, 1.5, 2).unwrap();
    state.poison(false).unwrap();
    let (actor, target, log_alpha) = (state.policy_flat(), state.critic_target_flat(0), state.log_alpha());
    let m = update(&mut state, &b).unwrap();
    assert_eq!(m.refused, Some(Refused::CriticLoss));
    assert_eq!((state.policy_flat(), state.critic_target_flat(0), state.log_alpha()), (actor, target, log_alpha));
    assert_eq!(state.non_finite_part(), Some("a critic"));

    // SAC's target reads the online actor: a poisoned actor makes the target non-finite, so the
    // critics' step is refused and nothing moves.
    let mut state = SacState::new(config, HIDDEN, DIMS, 1.5, 2).unwrap();
    state.poison(true).unwrap();
    let (critic, log_alpha) = (state.critic_flat(0), state.log_alpha());
    let m = update(&mut state, &b).unwrap();
    assert_eq!(m.refused, Some(Refused::CriticLoss));
    assert_eq!((state.critic_flat(0), state.log_alpha()), (critic, log_alpha));
    assert_eq!(state.non_finite_part(), Some("the policy"));
}

/// The exported policy's mode is the snapshot's deterministic forward (what evaluation acts
/// with), and a fixed temperature stays where it was put.
#[test]
fn the_mode_is_b_tanh_of_the_mean_and_a_fixed_temperature_stays() {
    let mut state = SacState::new(SacConfig { autotune: false, initial_alpha: 0.2, ..SacConfig::default() }, HIDDEN, DIMS, 1.7, 3).unwrap();
    let flat = state.policy_flat();
    assert_eq!(flat.dims, [3, 32, 32, 4]);
    let states = [0.3f32, -1.2, 0.5, 2.0, 0.1, -0.4];
    let mode = state.policy_mode(&states, 2);
    for r in 0..2 {
        let out = mlp(&flat, &f64s(&states[r * 3..(r + 1) * 3]));
        for j in 0..2 {
            assert!((mode[r * 2 + j] as f64 - 1.7 * out[j].tanh()).abs() < 1e-5);
        }
    }
    let m = update(&mut state, &batch(8, DIMS, 1.7, 2)).unwrap();
    assert_eq!(m.alpha_loss, None);
    assert_eq!(state.alpha(), 0.2f32.ln().exp());
}

/// A contextual bandit (`γ` irrelevant: every sample is terminal): the mode approaches the
/// known optimal action of each state.
#[test]
fn sac_finds_the_known_optimal_action_on_a_tiny_problem() {
    let dims = PolicyDims { obs_dim: 2, latent_dim: 2, k: 1 };
    let n = 64;
    let config = SacConfig { actor_lr: 1e-3, critic_lr: 1e-3, alpha_lr: 1e-3, ..SacConfig::default() };
    let states: [[f32; 2]; 4] = [[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]];
    let optimal: [[f32; 2]; 4] = [[0.5, -0.3], [-0.6, 0.2], [0.1, 0.7], [-0.2, -0.5]];
    let mut state = SacState::new(config, 64, dims, 1.0, 42).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    let mut batch = batch(n, dims, 1.0, 0);
    batch.discount.fill(0.0);
    batch.step.fill(0.0);
    for _ in 0..2000 {
        for r in 0..n {
            let c = rng.random_range(0..4);
            let z = [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)];
            batch.reward_sum[r] = -((z[0] - optimal[c][0]).powi(2) + (z[1] - optimal[c][1]).powi(2));
            batch.s_i[r * 2..r * 2 + 2].copy_from_slice(&states[c]);
            batch.s_t[r * 2..r * 2 + 2].copy_from_slice(&states[c]);
            batch.s_next[r * 2..r * 2 + 2].copy_from_slice(&states[(c + 1) % 4]);
            batch.z[r * 2..r * 2 + 2].copy_from_slice(&z);
        }
        update(&mut state, &batch).unwrap();
    }
    let z = state.policy_mode(&states.concat(), 4);
    for c in 0..4 {
        for j in 0..2 {
            assert!((z[c * 2 + j] - optimal[c][j]).abs() < 0.1, "state {c}: mode {:?}, optimal {:?}", &z[c * 2..c * 2 + 2], optimal[c]);
        }
    }
    assert!(state.alpha() < 1.0, "α {} fell from 1 towards the target entropy", state.alpha());
}
