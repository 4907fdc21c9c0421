//! The TD3 update in plain Rust over flat buffers: hand-written backward passes, one fused Adam
//! loop per network (the kit's [`crate::nn::Moments::step`], with the soft target update in the
//! same pass), and the kit's single-thread [`gemm`] over its [`View`]s. The
//! AVX2+FMA build of the whole update runs where the kit's [`simd`] says.
//!
//! Why it exists: at Pusher sizes and batch 100 each matrix product is small (about 6.5 MFLOP),
//! so the per-operation cost of a tensor library (graph recording, an allocation per result,
//! one pass per elementwise op, an Adam of ~10 tensor ops per parameter) is as large as the
//! arithmetic. Here every buffer is allocated once, bias, ReLU and their masks are fused into
//! the passes that need them, and the actor's backward pass goes through `Q_1` to `z` only.
//! It computes exactly what `reference` computes; the tests check the two against each other.
//!
//! The actor's layout and the stacked critics' passes are the shared networks'
//! ([`crate::algo::nets`], whose docs give the layouts); this file is TD3's update over them.

use super::{Refused, Step, Td3Metrics};
use crate::algo::nets::{
    ActorLayout, CriticLayout, FlatMlp, bias_relu, boundary_input, critics_backward, critics_forward,
};
use crate::batch::TransitionBatch;
use crate::nn::reduce::dot;
use crate::nn::{AdamConfig, Dst, InputGrad, Moments, SoftUpdate, View, Write, all_finite, gemm, relu, relu_bwd, simd};

/// Activations and gradients of one update, sized for the largest batch seen.
#[derive(Default)]
struct Scratch {
    n: usize,
    // Actor forward: hidden activations, pre-tanh output, output.
    a1: Vec<f32>, // [n, h]
    a2: Vec<f32>, // [n, h]
    u: Vec<f32>,  // [n, latent]
    z: Vec<f32>,  // [n, latent]
    // Critic input and the critics' activations (`nc` critics).
    x: Vec<f32>,  // [n, cin]
    h1: Vec<f32>, // [n, nc·h]
    h2: Vec<f32>, // [n, nc·h]
    q: Vec<f32>,  // [nc, n]
    y: Vec<f32>,  // [n]
    // Backward.
    dq: Vec<f32>,  // [nc, n]
    dh2: Vec<f32>, // [n, nc·h]
    dh1: Vec<f32>, // [n, nc·h]
    dz: Vec<f32>,  // [n, latent]
    da2: Vec<f32>, // [n, h]
    da1: Vec<f32>, // [n, h]
}

impl Scratch {
    fn resize(&mut self, n: usize, h: usize, latent: usize, cin: usize, nc: usize) {
        self.n = n;
        for (v, len) in [
            (&mut self.a1, n * h),
            (&mut self.a2, n * h),
            (&mut self.u, n * latent),
            (&mut self.z, n * latent),
            (&mut self.x, n * cin),
            (&mut self.h1, n * nc * h),
            (&mut self.h2, n * nc * h),
            (&mut self.q, nc * n),
            (&mut self.y, n),
            (&mut self.dq, nc * n),
            (&mut self.dh2, n * nc * h),
            (&mut self.dh1, n * nc * h),
            (&mut self.dz, n * latent),
            (&mut self.da2, n * h),
            (&mut self.da1, n * h),
        ] {
            v.resize(len, 0.0);
        }
    }
}

/// The four networks, both optimisers and the scratch buffers.
pub(super) struct FastNets {
    al: ActorLayout,
    cl: CriticLayout,
    actor: Vec<f32>,
    actor_target: Vec<f32>,
    actor_grad: Vec<f32>,
    actor_adam: Moments,
    critic: Vec<f32>,
    critic_target: Vec<f32>,
    critic_grad: Vec<f32>,
    critic_adam: Moments,
    /// Adam with PyTorch's defaults `β = (0.9, 0.999)` and the configured `ε`, no decay.
    adam: AdamConfig,
    s: Scratch,
}

/// `π(s) = b·tanh(…)` over `n` rows: fills `a1`, `a2`, `u`, `z`.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn actor_forward(
    al: &ActorLayout,
    p: &[f32],
    states: &[f32],
    n: usize,
    b: f32,
    a1: &mut [f32],
    a2: &mut [f32],
    u: &mut [f32],
    z: &mut [f32],
) {
    let [l1, l2, l3] = al.layers();
    // [n, obs] → [n, h] → [n, h] → [n, latent]
    let (w, bias) = l1.params(p);
    l1.dense.forward(states, n, w, bias, a1);
    relu(&mut a1[..n * l1.dense.dout]);
    let (w, bias) = l2.params(p);
    l2.dense.forward(a1, n, w, bias, a2);
    relu(&mut a2[..n * l2.dense.dout]);
    let (w, bias) = l3.params(p);
    l3.dense.forward(a2, n, w, bias, u);
    for (z, &u) in z[..n * l3.dense.dout].iter_mut().zip(&u[..n * l3.dense.dout]) {
        *z = b * u.tanh();
    }
}

impl FastNets {
    pub(super) fn new(adam_epsilon: f32, actor: &FlatMlp, critics: &[FlatMlp]) -> Self {
        let (obs, h, latent) = (actor.dims[0], actor.dims[1], actor.dims[3]);
        let al = ActorLayout::new(obs, h, latent);
        let cl = CriticLayout::new(critics[0].dims[0], h, critics.len());
        assert_eq!(actor.params.len(), al.len);
        let critic = cl.pack(critics);
        Self {
            al,
            cl,
            actor_target: actor.params.clone(),
            actor: actor.params.clone(),
            actor_grad: vec![0.0; al.len],
            actor_adam: Moments::zeros(al.len),
            critic_target: critic.clone(),
            critic_grad: vec![0.0; cl.len],
            critic_adam: Moments::zeros(cl.len),
            adam: AdamConfig::adam(0.9, 0.999, adam_epsilon),
            critic,
            s: Scratch::default(),
        }
    }

    /// Every trained number, in a fixed order, for checkpoints: parameters, targets and both
    /// Adam moments of the actor, then of the critics.
    pub(super) fn buffers(&self) -> [&[f32]; 8] {
        [
            &self.actor,
            &self.actor_target,
            &self.actor_adam.m,
            &self.actor_adam.v,
            &self.critic,
            &self.critic_target,
            &self.critic_adam.m,
            &self.critic_adam.v,
        ]
    }

    /// [`FastNets::buffers`], writable (same order).
    pub(super) fn buffers_mut(&mut self) -> [&mut Vec<f32>; 8] {
        [
            &mut self.actor,
            &mut self.actor_target,
            &mut self.actor_adam.m,
            &mut self.actor_adam.v,
            &mut self.critic,
            &mut self.critic_target,
            &mut self.critic_adam.m,
            &mut self.critic_adam.v,
        ]
    }

    /// Adam's step counters `(actor, critic)`.
    pub(super) fn adam_steps(&self) -> (i32, i32) {
        (self.actor_adam.t, self.critic_adam.t)
    }

    pub(super) fn set_adam_steps(&mut self, actor: i32, critic: i32) {
        self.actor_adam.t = actor;
        self.critic_adam.t = critic;
    }

    pub(super) fn actor_flat(&self, target: bool) -> FlatMlp {
        let al = &self.al;
        FlatMlp {
            dims: vec![al.obs, al.h, al.h, al.latent],
            params: if target {
                self.actor_target.clone()
            } else {
                self.actor.clone()
            },
        }
    }

    pub(super) fn critic_flat(&self, m: usize, target: bool) -> FlatMlp {
        self.cl.unpack(
            if target {
                &self.critic_target
            } else {
                &self.critic
            },
            m,
        )
    }

    pub(super) fn policy(&self, states: &[f32], rows: usize, b: f32) -> Vec<f32> {
        let (h, l) = (self.al.h, self.al.latent);
        let (mut a1, mut a2, mut u, mut z) = (
            vec![0.0; rows * h],
            vec![0.0; rows * h],
            vec![0.0; rows * l],
            vec![0.0; rows * l],
        );
        actor_forward(
            &self.al,
            &self.actor,
            states,
            rows,
            b,
            &mut a1,
            &mut a2,
            &mut u,
            &mut z,
        );
        z
    }

    pub(super) fn q_values(&self, m: usize, x: &[f32], rows: usize) -> Vec<f32> {
        let (h, nc) = (self.cl.h, self.cl.nc);
        let ch = nc * h;
        let (mut h1, mut h2, mut q) = (
            vec![0.0; rows * ch],
            vec![0.0; rows * ch],
            vec![0.0; nc * rows],
        );
        critics_forward(&self.cl, &self.critic, x, rows, &mut h1, &mut h2, &mut q);
        q[m * rows..(m + 1) * rows].to_vec()
    }

    /// Overwrites the last parameter of the actor (`actor`) or of the critics (an output
    /// bias, which no ReLU follows) with NaN: the fault the divergence guard's tests inject
    /// (`ACR_FAULT_POISON`). A NaN before a ReLU would vanish from the forward: the kit's ReLU
    /// maps it to 0.
    pub(super) fn poison(&mut self, actor: bool) {
        let params = if actor { &mut self.actor } else { &mut self.critic };
        if let Some(last) = params.last_mut() {
            *last = f32::NAN;
        }
    }

    pub(super) fn update(
        &mut self,
        step: &Step,
        critic_input: &[f32],
        batch: &TransitionBatch,
        noise: &[f32],
    ) -> Td3Metrics {
        #[cfg(target_arch = "x86_64")]
        if simd().avx2_fma() {
            // SAFETY: the features were detected on this CPU (the kit's detection).
            return unsafe { self.update_avx2(step, critic_input, batch, noise) };
        }
        self.update_impl(step, critic_input, batch, noise)
    }

    /// The same code compiled for AVX2+FMA, so that every elementwise pass (bias, ReLU and its
    /// mask, the fused Adam) is vectorised 8 wide; the helpers are `inline(always)` into it.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn update_avx2(
        &mut self,
        step: &Step,
        critic_input: &[f32],
        batch: &TransitionBatch,
        noise: &[f32],
    ) -> Td3Metrics {
        self.update_impl(step, critic_input, batch, noise)
    }

    #[inline(always)]
    fn update_impl(
        &mut self,
        step: &Step,
        critic_input: &[f32],
        batch: &TransitionBatch,
        noise: &[f32],
    ) -> Td3Metrics {
        let (n, b) = (step.n, step.b);
        let (al, cl) = (self.al, self.cl);
        let (obs, h, l, cin, nc) = (al.obs, al.h, al.latent, cl.cin, cl.nc);
        let ch = nc * h;
        self.s.resize(n, h, l, cin, nc);
        let s = &mut self.s;

        // Target action with clipped noise: z' = clip(π̄(s_{t+k}) + ε̃, −b, b).  [n, latent]
        actor_forward(
            &al,
            &self.actor_target,
            &batch.s_next,
            n,
            b,
            &mut s.a1,
            &mut s.a2,
            &mut s.u,
            &mut s.z,
        );
        for (z, e) in s.z.iter_mut().zip(noise) {
            *z = (*z + e).clamp(-b, b);
        }
        // Eq. 5: y = R + γ^{k−i}·notdone·min_n Q̄_n(s_{t+k}, z', 0) (one critic: Q̄_1).  [n]
        boundary_input(&mut s.x, &batch.s_next, &s.z, n, obs, l);
        critics_forward(
            &cl,
            &self.critic_target,
            &s.x,
            n,
            &mut s.h1,
            &mut s.h2,
            &mut s.q,
        );
        for r in 0..n {
            let q_min = (1..nc).fold(s.q[r], |q, m| q.min(s.q[m * n + r]));
            s.y[r] = batch.reward_sum[r] + batch.discount[r] * q_min;
        }

        // Critic loss (Eq. 5): Σ_m mean (Q_m(s_{t+i}, z, i) − y)².
        critics_forward(
            &cl,
            &self.critic,
            critic_input,
            n,
            &mut s.h1,
            &mut s.h2,
            &mut s.q,
        );
        let mut critic_loss = 0.0f32;
        for m in 0..nc {
            for r in 0..n {
                let d = s.q[m * n + r] - s.y[r];
                critic_loss += d * d;
                s.dq[m * n + r] = 2.0 * d / n as f32; // ∂loss/∂Q_m
            }
        }
        critic_loss /= n as f32;
        let q1_mean = s.q[..n].iter().sum::<f32>() / n as f32;
        let q2_mean = (nc > 1).then(|| s.q[n..2 * n].iter().sum::<f32>() / n as f32);
        let target_mean = s.y.iter().sum::<f32>() / n as f32;
        let mut metrics = Td3Metrics {
            critic_loss,
            actor_loss: None,
            q1_mean,
            q2_mean,
            target_mean,
            n_updates: 0,
            refused: None,
        };
        // The divergence guard: a step whose loss or gradient is not finite is not applied.
        if !critic_loss.is_finite() {
            metrics.refused = Some(Refused::CriticLoss);
            return metrics;
        }

        // Backward through the critics.
        let g = &mut self.critic_grad;
        critics_backward(&cl, &self.critic, g, critic_input, n, &s.h1, &s.h2, &s.dq, &mut s.dh1, &mut s.dh2);
        if !all_finite(g) {
            metrics.refused = Some(Refused::CriticGradient);
            return metrics;
        }
        // On a delayed-policy step the critic's soft target update rides in its Adam pass (the
        // actor step below reads the critic, never its target).
        let critic_target = step.update_actor.then_some(SoftUpdate {
            target: &mut self.critic_target[..],
            tau: step.tau,
        });
        self.critic_adam.step(
            &self.adam,
            step.critic_lr as f32,
            &mut self.critic,
            &self.critic_grad,
            critic_target,
        );

        if !step.update_actor {
            return metrics;
        }

        // Delayed policy update: maximise Q_1(s_t, π(s_t), 0), critic weights held constant.
        let p = &self.actor;
        actor_forward(
            &al, p, &batch.s_t, n, b, &mut s.a1, &mut s.a2, &mut s.u, &mut s.z,
        );
        boundary_input(&mut s.x, &batch.s_t, &s.z, n, obs, l);
        let c = &self.critic;
        // Q_1 alone: its columns of the stacked first layer.  [n, cin] · [cin, h] → [n, h]
        gemm(
            Dst::at(&mut s.h1, 0, h),
            Write::Overwrite,
            View::rows(&s.x, 0, n, cin, cin),
            View::rows(c, cl.w1, cin, h, ch),
        );
        bias_relu(&mut s.h1, 0, n, h, h, &c[cl.b1..cl.b1 + h]);
        gemm(
            Dst::at(&mut s.h2, 0, h),
            Write::Overwrite,
            View::rows(&s.h1, 0, n, h, h),
            View::rows(c, cl.w2, h, h, h),
        );
        bias_relu(&mut s.h2, 0, n, h, h, &c[cl.b2..cl.b2 + h]);
        let w3 = &c[cl.w3..cl.w3 + h];
        let mut q_sum = 0.0f32;
        for r in 0..n {
            let row = &s.h2[r * h..(r + 1) * h];
            q_sum += c[cl.b3] + dot(row, w3);
        }
        let actor_loss = -q_sum / n as f32;
        metrics.actor_loss = Some(actor_loss);
        if !actor_loss.is_finite() {
            metrics.refused = Some(Refused::ActorLoss);
            return metrics;
        }
        // Backward to z: dq = −1/n; dh2 = dq w3 ⊙ [h2 > 0]; dh1 = dh2 W2ᵀ ⊙ [h1 > 0];
        // dz = dh1 · (W1's z rows)ᵀ.
        let dq = -1.0 / n as f32;
        for (dh2, h2) in s.dh2[..n * h].chunks_exact_mut(h).zip(s.h2.chunks_exact(h)) {
            for ((d, &a), &w) in dh2.iter_mut().zip(h2).zip(w3) {
                *d = if a > 0.0 { dq * w } else { 0.0 };
            }
        }
        gemm(
            Dst::at(&mut s.dh1, 0, h),
            Write::Overwrite,
            View::rows(&s.dh2, 0, n, h, h),
            View::rows(c, cl.w2, h, h, h).t(),
        );
        relu_bwd(&mut s.dh1[..n * h], &s.h1[..n * h]);
        // [n, h] · [latent, h]ᵀ: the z rows of W1, critic 1's columns.
        gemm(
            Dst::at(&mut s.dz, 0, l),
            Write::Overwrite,
            View::rows(&s.dh1, 0, n, h, h),
            View::rows(c, cl.w1 + obs * ch, l, h, ch).t(),
        );
        // Through z = b·tanh(u): ∂z/∂u = b (1 − (z/b)²).
        for (dz, &z) in s.dz.iter_mut().zip(&s.z) {
            let t = z / b;
            *dz *= b * (1.0 - t * t);
        }
        // Actor backward, layer by layer: dW = xᵀ dy, db = Σ dy, dx = dy Wᵀ ⊙ [x > 0].
        let g = &mut self.actor_grad;
        let [l1, l2, l3] = al.layers();
        let (w, _) = l3.params(p);
        let (dw, db) = l3.params_mut(g);
        let da2 = InputGrad::Into(&mut s.da2, Write::Overwrite);
        l3.dense.backward(&s.a2, &s.dz, n, w, dw, db, da2);
        relu_bwd(&mut s.da2, &s.a2);
        let (w, _) = l2.params(p);
        let (dw, db) = l2.params_mut(g);
        let da1 = InputGrad::Into(&mut s.da1, Write::Overwrite);
        l2.dense.backward(&s.a1, &s.da2, n, w, dw, db, da1);
        relu_bwd(&mut s.da1, &s.a1);
        let (w, _) = l1.params(p);
        let (dw, db) = l1.params_mut(g);
        l1.dense.backward(&batch.s_t, &s.da1, n, w, dw, db, InputGrad::Skip);
        if !all_finite(g) {
            metrics.refused = Some(Refused::ActorGradient);
            return metrics;
        }
        // Adam, and the soft target update θ̄ ← τ θ + (1 − τ) θ̄ in the same pass.
        let actor_target = Some(SoftUpdate {
            target: &mut self.actor_target[..],
            tau: step.tau,
        });
        self.actor_adam.step(
            &self.adam,
            step.actor_lr as f32,
            &mut self.actor,
            &self.actor_grad,
            actor_target,
        );
        metrics
    }
}
