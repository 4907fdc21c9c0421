//! The SAC update in plain Rust over flat buffers, on the shared networks' passes
//! ([`crate::algo::nets`]: the stacked critics' forward, their backward to the weights for the
//! critic loss and to `z` for the actor's): hand-written backward passes through the squashed
//! Gaussian, one fused Adam pass per network (the critics' soft target update riding in
//! theirs), the whole update compiled for AVX2+FMA where the kit's [`simd`] says. It computes
//! what `reference` computes; the tests hold the two to each other.
//!
//! The actor's layout is the snapshot convention `W1 [obs, h], b1, W2 [h, h], b2, W3 [h, 2L],
//! b3`: output columns `0..L` the mean, `L..2L` the raw log-std.

use super::{LOG_STD_MAX, LOG_STD_MIN, SacMetrics, Step};
use crate::algo::nets::{ActorLayout, CriticLayout, FlatMlp, boundary_input, critics_backward, critics_forward, critics_input_backward};
use crate::algo::td3::Refused;
use crate::batch::TransitionBatch;
use crate::nn::gaussian::{HALF_LOG_2PI, softplus};
use crate::nn::{AdamConfig, InputGrad, Moments, SoftUpdate, all_finite, relu, relu_bwd, simd};

/// Activations and gradients of one update, sized for the batch.
#[derive(Default)]
struct Scratch {
    a1: Vec<f32>,   // [n, h]
    a2: Vec<f32>,   // [n, h]
    out: Vec<f32>,  // [n, 2L]: mean, raw log-std
    u: Vec<f32>,    // [n, L]: m + σε
    z: Vec<f32>,    // [n, L]: b·tanh(u)
    logp: Vec<f32>, // [n]
    x: Vec<f32>,    // [n, cin]
    h1: Vec<f32>,   // [n, 2h]
    h2: Vec<f32>,   // [n, 2h]
    q: Vec<f32>,    // [2, n]
    y: Vec<f32>,    // [n]
    dq: Vec<f32>,   // [2, n]
    dh2: Vec<f32>,  // [n, 2h]
    dh1: Vec<f32>,  // [n, 2h]
    dz: Vec<f32>,   // [n, L]
    dout: Vec<f32>, // [n, 2L]
    da2: Vec<f32>,  // [n, h]
    da1: Vec<f32>,  // [n, h]
}

impl Scratch {
    fn resize(&mut self, n: usize, h: usize, l: usize, cin: usize) {
        for (v, len) in [
            (&mut self.a1, n * h),
            (&mut self.a2, n * h),
            (&mut self.out, n * 2 * l),
            (&mut self.u, n * l),
            (&mut self.z, n * l),
            (&mut self.logp, n),
            (&mut self.x, n * cin),
            (&mut self.h1, n * 2 * h),
            (&mut self.h2, n * 2 * h),
            (&mut self.q, 2 * n),
            (&mut self.y, n),
            (&mut self.dq, 2 * n),
            (&mut self.dh2, n * 2 * h),
            (&mut self.dh1, n * 2 * h),
            (&mut self.dz, n * l),
            (&mut self.dout, n * 2 * l),
            (&mut self.da2, n * h),
            (&mut self.da1, n * h),
        ] {
            v.resize(len, 0.0);
        }
    }
}

/// The actor, the critics and their targets, `log α`, the three optimisers and the scratch.
pub(super) struct FastNets {
    al: ActorLayout,
    cl: CriticLayout,
    actor: Vec<f32>,
    actor_grad: Vec<f32>,
    actor_adam: Moments,
    critic: Vec<f32>,
    critic_target: Vec<f32>,
    critic_grad: Vec<f32>,
    critic_adam: Moments,
    /// `[log α]`, a buffer of one so that it steps and checkpoints as the networks do.
    log_alpha: Vec<f32>,
    alpha_adam: Moments,
    adam: AdamConfig,
    s: Scratch,
}

/// The actor's draw for `n` states: `out = MLP(s)`, `u = m + σε`, `z = b·tanh(u)`, and
/// `log π(z|s) = Σ_j [−½ε² − log σ − ½ log 2π − log(1 − tanh² u) − log b]` per row.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn actor_sample(al: &ActorLayout, p: &[f32], states: &[f32], eps: &[f32], n: usize, step: &Step, s: &mut Scratch) {
    let [l1, l2, l3] = al.layers();
    let l = al.latent / 2;
    let (w, bias) = l1.params(p);
    l1.dense.forward(states, n, w, bias, &mut s.a1);
    relu(&mut s.a1[..n * al.h]);
    let (w, bias) = l2.params(p);
    l2.dense.forward(&s.a1, n, w, bias, &mut s.a2);
    relu(&mut s.a2[..n * al.h]);
    let (w, bias) = l3.params(p);
    l3.dense.forward(&s.a2, n, w, bias, &mut s.out);
    for r in 0..n {
        let (mean, raw) = s.out[r * 2 * l..(r + 1) * 2 * l].split_at(l);
        let mut lp = -step.log_b_sum;
        for j in 0..l {
            let i = r * l + j;
            let ls = raw[j].clamp(LOG_STD_MIN, LOG_STD_MAX);
            let e = eps[i];
            let u = mean[j] + ls.exp() * e;
            s.u[i] = u;
            s.z[i] = step.b * u.tanh();
            // −log(1 − tanh² u) = −2(log 2 − u − softplus(−2u)).
            lp += -0.5 * e * e - ls - HALF_LOG_2PI - 2.0 * (std::f32::consts::LN_2 - u - softplus(-2.0 * u));
        }
        s.logp[r] = lp;
    }
}

impl FastNets {
    pub(super) fn new(adam_epsilon: f32, actor: &FlatMlp, critics: &[FlatMlp], log_alpha: f32) -> Self {
        let (obs, h, out) = (actor.dims[0], actor.dims[1], actor.dims[3]);
        let al = ActorLayout::new(obs, h, out);
        let cl = CriticLayout::new(critics[0].dims[0], h, critics.len());
        assert_eq!(actor.params.len(), al.len);
        let critic = cl.pack(critics);
        Self {
            al,
            cl,
            actor: actor.params.clone(),
            actor_grad: vec![0.0; al.len],
            actor_adam: Moments::zeros(al.len),
            critic_target: critic.clone(),
            critic_grad: vec![0.0; cl.len],
            critic_adam: Moments::zeros(cl.len),
            critic,
            log_alpha: vec![log_alpha],
            alpha_adam: Moments::zeros(1),
            adam: AdamConfig::adam(0.9, 0.999, adam_epsilon),
            s: Scratch::default(),
        }
    }

    /// Every trained number in a fixed order, for checkpoints: the actor and its Adam moments,
    /// the critics, their target and moments, `log α` and its moments.
    pub(super) fn buffers(&self) -> [&[f32]; 10] {
        [
            &self.actor,
            &self.actor_adam.m,
            &self.actor_adam.v,
            &self.critic,
            &self.critic_target,
            &self.critic_adam.m,
            &self.critic_adam.v,
            &self.log_alpha,
            &self.alpha_adam.m,
            &self.alpha_adam.v,
        ]
    }

    pub(super) fn buffers_mut(&mut self) -> [&mut Vec<f32>; 10] {
        [
            &mut self.actor,
            &mut self.actor_adam.m,
            &mut self.actor_adam.v,
            &mut self.critic,
            &mut self.critic_target,
            &mut self.critic_adam.m,
            &mut self.critic_adam.v,
            &mut self.log_alpha,
            &mut self.alpha_adam.m,
            &mut self.alpha_adam.v,
        ]
    }

    pub(super) fn adam_steps(&self) -> (i32, i32, i32) {
        (self.actor_adam.t, self.critic_adam.t, self.alpha_adam.t)
    }

    pub(super) fn set_adam_steps(&mut self, (actor, critic, alpha): (i32, i32, i32)) {
        self.actor_adam.t = actor;
        self.critic_adam.t = critic;
        self.alpha_adam.t = alpha;
    }

    pub(super) fn log_alpha(&self) -> f32 {
        self.log_alpha[0]
    }

    pub(super) fn actor_flat(&self) -> FlatMlp {
        let al = &self.al;
        FlatMlp { dims: vec![al.obs, al.h, al.h, al.latent], params: self.actor.clone() }
    }

    pub(super) fn critic_flat(&self, m: usize, target: bool) -> FlatMlp {
        self.cl.unpack(if target { &self.critic_target } else { &self.critic }, m)
    }

    /// The last parameter of the actor or of the critics becomes NaN (as TD3's).
    pub(super) fn poison(&mut self, actor: bool) {
        let params = if actor { &mut self.actor } else { &mut self.critic };
        if let Some(last) = params.last_mut() {
            *last = f32::NAN;
        }
    }

    pub(super) fn update(&mut self, step: &Step, critic_input: &[f32], batch: &TransitionBatch, eps_next: &[f32], eps: &[f32]) -> SacMetrics {
        #[cfg(target_arch = "x86_64")]
        if simd().avx2_fma() {
            // SAFETY: the features were detected on this CPU (the kit's detection).
            return unsafe { self.update_avx2(step, critic_input, batch, eps_next, eps) };
        }
        self.update_impl(step, critic_input, batch, eps_next, eps)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn update_avx2(&mut self, step: &Step, critic_input: &[f32], batch: &TransitionBatch, eps_next: &[f32], eps: &[f32]) -> SacMetrics {
        self.update_impl(step, critic_input, batch, eps_next, eps)
    }

    #[inline(always)]
    fn update_impl(&mut self, step: &Step, critic_input: &[f32], batch: &TransitionBatch, eps_next: &[f32], eps: &[f32]) -> SacMetrics {
        let (n, b, alpha) = (step.n, step.b, step.alpha);
        let (al, cl) = (self.al, self.cl);
        let (obs, h, l, cin) = (al.obs, al.h, al.latent / 2, cl.cin);
        self.s.resize(n, h, l, cin);
        let s = &mut self.s;

        // 1. The target: z' ~ π(s_{t+k}), y = R + γ^{k−i}·notdone·(min_m Q̄_m(s', z', 0) − α log π(z'|s')).
        actor_sample(&al, &self.actor, &batch.s_next, eps_next, n, step, s);
        boundary_input(&mut s.x, &batch.s_next, &s.z, n, obs, l);
        critics_forward(&cl, &self.critic_target, &s.x, n, &mut s.h1, &mut s.h2, &mut s.q);
        for r in 0..n {
            let soft_v = s.q[r].min(s.q[n + r]) - alpha * s.logp[r];
            s.y[r] = batch.reward_sum[r] + batch.discount[r] * soft_v;
        }

        // 2. Critic loss: Σ_m mean (Q_m(s_{t+i}, z, i) − y)².
        critics_forward(&cl, &self.critic, critic_input, n, &mut s.h1, &mut s.h2, &mut s.q);
        let mut critic_loss = 0.0f32;
        for m in 0..2 {
            for r in 0..n {
                let d = s.q[m * n + r] - s.y[r];
                critic_loss += d * d;
                s.dq[m * n + r] = 2.0 * d / n as f32;
            }
        }
        critic_loss /= n as f32;
        let mut metrics = SacMetrics {
            critic_loss,
            actor_loss: None,
            alpha_loss: None,
            alpha,
            entropy: None,
            q1_mean: s.q[..n].iter().sum::<f32>() / n as f32,
            q2_mean: s.q[n..2 * n].iter().sum::<f32>() / n as f32,
            target_mean: s.y.iter().sum::<f32>() / n as f32,
            n_updates: 0,
            refused: None,
        };
        if !critic_loss.is_finite() {
            metrics.refused = Some(Refused::CriticLoss);
            return metrics;
        }
        critics_backward(&cl, &self.critic, &mut self.critic_grad, critic_input, n, &s.h1, &s.h2, &s.dq, &mut s.dh1, &mut s.dh2);
        if !all_finite(&self.critic_grad) {
            metrics.refused = Some(Refused::CriticGradient);
            return metrics;
        }
        let target = Some(SoftUpdate { target: &mut self.critic_target[..], tau: step.tau });
        self.critic_adam.step(&self.adam, step.critic_lr as f32, &mut self.critic, &self.critic_grad, target);

        // 3. Actor loss: mean (α log π(z̃|s_t) − min_m Q_m(s_t, z̃, 0)), the critics' weights constant.
        let p = &self.actor;
        actor_sample(&al, p, &batch.s_t, eps, n, step, s);
        boundary_input(&mut s.x, &batch.s_t, &s.z, n, obs, l);
        critics_forward(&cl, &self.critic, &s.x, n, &mut s.h1, &mut s.h2, &mut s.q);
        let (mut loss, mut logp_sum) = (0.0f32, 0.0f32);
        for r in 0..n {
            let (q1, q2) = (s.q[r], s.q[n + r]);
            // ∂loss/∂Q_m: −1/n on the smaller critic of the row (the first on a tie, as `min`).
            let first = q1 <= q2;
            s.dq[r] = if first { -1.0 / n as f32 } else { 0.0 };
            s.dq[n + r] = if first { 0.0 } else { -1.0 / n as f32 };
            loss += alpha * s.logp[r] - q1.min(q2);
            logp_sum += s.logp[r];
        }
        let actor_loss = loss / n as f32;
        let logp_mean = logp_sum / n as f32;
        metrics.actor_loss = Some(actor_loss);
        metrics.entropy = Some(-logp_mean);
        if !actor_loss.is_finite() {
            metrics.refused = Some(Refused::ActorLoss);
            return metrics;
        }
        critics_input_backward(&cl, &self.critic, n, obs, l, &s.h1, &s.h2, &s.dq, &mut s.dh1, &mut s.dh2, &mut s.dz);
        // Through the squashed Gaussian: with t = tanh(u), ∂z/∂u = b(1 − t²) and
        // ∂(α/n · log π)/∂u = α/n · 2t; u = m + σε, σ = exp(clamp(l)), and log π's −log σ
        // gives ∂/∂l = −α/n where the clamp does not bind.
        let g_logp = alpha / n as f32;
        for r in 0..n {
            for j in 0..l {
                let i = r * l + j;
                let t = s.z[i] / b;
                let du = s.dz[i] * b * (1.0 - t * t) + g_logp * 2.0 * t;
                let raw = s.out[r * 2 * l + l + j];
                s.dout[r * 2 * l + j] = du;
                s.dout[r * 2 * l + l + j] = if (LOG_STD_MIN..=LOG_STD_MAX).contains(&raw) {
                    let sigma = raw.exp();
                    du * sigma * eps[i] - g_logp
                } else {
                    0.0
                };
            }
        }
        // The actor's backward, layer by layer (ReLU masks from the outputs).
        let g = &mut self.actor_grad;
        let [l1, l2, l3] = al.layers();
        let (w, _) = l3.params(p);
        let (dw, db) = l3.params_mut(g);
        l3.dense.backward(&s.a2, &s.dout, n, w, dw, db, InputGrad::Into(&mut s.da2, crate::nn::Write::Overwrite));
        relu_bwd(&mut s.da2, &s.a2);
        let (w, _) = l2.params(p);
        let (dw, db) = l2.params_mut(g);
        l2.dense.backward(&s.a1, &s.da2, n, w, dw, db, InputGrad::Into(&mut s.da1, crate::nn::Write::Overwrite));
        relu_bwd(&mut s.da1, &s.a1);
        let (w, _) = l1.params(p);
        let (dw, db) = l1.params_mut(g);
        l1.dense.backward(&batch.s_t, &s.da1, n, w, dw, db, InputGrad::Skip);
        if !all_finite(g) {
            metrics.refused = Some(Refused::ActorGradient);
            return metrics;
        }
        self.actor_adam.step(&self.adam, step.actor_lr as f32, &mut self.actor, &self.actor_grad, None);

        // 4. Temperature: loss −α·mean(log π + H̄), its gradient with respect to log α.
        if let Some(target_entropy) = step.target_entropy {
            let gap = logp_mean + target_entropy;
            metrics.alpha_loss = Some(-alpha * gap);
            let grad = [-alpha * gap];
            if grad[0].is_finite() {
                self.alpha_adam.step(&self.adam, step.alpha_lr as f32, &mut self.log_alpha, &grad, None);
            }
        }
        metrics
    }
}
