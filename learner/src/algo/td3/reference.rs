//! The TD3 update on burn-flex tensors: autodiff for the gradients, burn's Adam for the steps.
//!
//! The critics live in one module ([`Critics`], `nc` of them: TD3's two, DDPG's one): their
//! first layers side by side as one `[in, nc·hidden]` matmul, the second and third layers as
//! batched `[nc, ·, ·]` matmuls, so the twin critic costs three matmuls instead of six. The
//! targets are plain (non-autodiff) copies.

// burn's `slice` takes one range per leading dimension: `[0..1]` selects critic 1.
#![allow(clippy::single_range_in_vec_init)]

use burn::module::{Module, Param};
use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor, TensorData};

use super::{FlatMlp, Refused, Step, Td3Config, Td3Metrics};
use crate::batch::TransitionBatch;

fn tensor2(values: &[f32], shape: [usize; 2], device: &Device) -> Tensor<2> {
    Tensor::from_data(TensorData::new(values.to_vec(), shape), device)
}

fn param<const D: usize>(values: Vec<f32>, shape: [usize; D], device: &Device) -> Param<Tensor<D>> {
    Param::from_tensor(Tensor::from_data(TensorData::new(values, shape), device))
}

fn to_vec<const D: usize>(t: &Param<Tensor<D>>) -> Vec<f32> {
    t.val()
        .into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .expect("f32 parameter data")
}

/// `τ·online + (1 − τ)·target`, on the target's (plain) device.
fn soft<const D: usize>(
    target: &Param<Tensor<D>>,
    online: &Param<Tensor<D>>,
    tau: f32,
) -> Param<Tensor<D>> {
    let online = online.val().inner();
    Param::from_tensor(online.mul_scalar(tau) + target.val().mul_scalar(1.0 - tau))
}

/// `π_ω`: `obs_dim → hidden → hidden → latent_dim`, ReLU, output `b·tanh`.
#[derive(Module, Debug)]
pub(super) struct Actor {
    w1: Param<Tensor<2>>, // [obs_dim, hidden]
    b1: Param<Tensor<1>>, // [hidden]
    w2: Param<Tensor<2>>, // [hidden, hidden]
    b2: Param<Tensor<1>>, // [hidden]
    w3: Param<Tensor<2>>, // [hidden, latent_dim]
    b3: Param<Tensor<1>>, // [latent_dim]
}

impl Actor {
    fn from_flat(flat: &FlatMlp, device: &Device) -> Self {
        let p = |l: usize| {
            let (w, b) = flat.layer(l);
            let (d_in, d_out) = (flat.dims[l], flat.dims[l + 1]);
            (
                param(w.to_vec(), [d_in, d_out], device),
                param(b.to_vec(), [d_out], device),
            )
        };
        let ((w1, b1), (w2, b2), (w3, b3)) = (p(0), p(1), p(2));
        Self {
            w1,
            b1,
            w2,
            b2,
            w3,
            b3,
        }
    }

    fn to_flat(&self) -> FlatMlp {
        let [obs_dim, hidden] = self.w1.dims();
        let [_, latent_dim] = self.w3.dims();
        let mut params = Vec::new();
        for (w, b) in [
            (&self.w1, &self.b1),
            (&self.w2, &self.b2),
            (&self.w3, &self.b3),
        ] {
            params.extend(to_vec(w));
            params.extend(to_vec(b));
        }
        FlatMlp {
            dims: vec![obs_dim, hidden, hidden, latent_dim],
            params,
        }
    }

    /// `π(s) = b·tanh(…)`.  [n, obs_dim] → [n, latent_dim]
    fn forward(&self, s: Tensor<2>, b: f32) -> Tensor<2> {
        let h = relu(s.matmul(self.w1.val()) + self.b1.val().unsqueeze_dim(0)); // [n, hidden]
        let h = relu(h.matmul(self.w2.val()) + self.b2.val().unsqueeze_dim(0)); // [n, hidden]
        (h.matmul(self.w3.val()) + self.b3.val().unsqueeze_dim(0))
            .tanh()
            .mul_scalar(b) // [n, latent_dim]
    }

    fn soft_update(&self, online: &Self, tau: f32) -> Self {
        Self {
            w1: soft(&self.w1, &online.w1, tau),
            b1: soft(&self.b1, &online.b1, tau),
            w2: soft(&self.w2, &online.w2, tau),
            b2: soft(&self.b2, &online.b2, tau),
            w3: soft(&self.w3, &online.w3, tau),
            b3: soft(&self.b3, &online.b3, tau),
        }
    }
}

/// `Q_θ1, Q_θ2` (or `Q_θ1` alone): each `critic_in → hidden → hidden → 1`, ReLU, stored
/// stacked.
#[derive(Module, Debug)]
pub(super) struct Critics {
    w1: Param<Tensor<2>>, // [critic_in, nc·hidden]: critic 1's columns, then critic 2's
    b1: Param<Tensor<1>>, // [nc·hidden]
    w2: Param<Tensor<3>>, // [nc, hidden, hidden]
    b2: Param<Tensor<3>>, // [nc, 1, hidden]
    w3: Param<Tensor<3>>, // [nc, hidden, 1]
    b3: Param<Tensor<3>>, // [nc, 1, 1]
}

impl Critics {
    fn from_flat(critics: &[FlatMlp], device: &Device) -> Self {
        let (d_in, h, nc) = (critics[0].dims[0], critics[0].dims[1], critics.len());
        let mut w1 = vec![0.0; d_in * nc * h];
        let mut b1 = Vec::with_capacity(nc * h);
        let (mut w2, mut b2, mut w3, mut b3) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for (m, c) in critics.iter().enumerate() {
            let (w, b) = c.layer(0);
            for r in 0..d_in {
                w1[r * nc * h + m * h..r * nc * h + (m + 1) * h]
                    .copy_from_slice(&w[r * h..(r + 1) * h]);
            }
            b1.extend_from_slice(b);
            let (w, b) = c.layer(1);
            w2.extend_from_slice(w);
            b2.extend_from_slice(b);
            let (w, b) = c.layer(2);
            w3.extend_from_slice(w);
            b3.extend_from_slice(b);
        }
        Self {
            w1: param(w1, [d_in, nc * h], device),
            b1: param(b1, [nc * h], device),
            w2: param(w2, [nc, h, h], device),
            b2: param(b2, [nc, 1, h], device),
            w3: param(w3, [nc, h, 1], device),
            b3: param(b3, [nc, 1, 1], device),
        }
    }

    /// How many critics are stacked.
    fn count(&self) -> usize {
        self.w2.dims()[0]
    }

    fn to_flat(&self, m: usize) -> FlatMlp {
        let [d_in, h2] = self.w1.dims();
        let h = h2 / self.count();
        let w1 = to_vec(&self.w1);
        let mut params = Vec::new();
        for r in 0..d_in {
            params.extend_from_slice(&w1[r * h2 + m * h..r * h2 + (m + 1) * h]);
        }
        params.extend_from_slice(&to_vec(&self.b1)[m * h..(m + 1) * h]);
        params.extend_from_slice(&to_vec(&self.w2)[m * h * h..(m + 1) * h * h]);
        params.extend_from_slice(&to_vec(&self.b2)[m * h..(m + 1) * h]);
        params.extend_from_slice(&to_vec(&self.w3)[m * h..(m + 1) * h]);
        params.push(to_vec(&self.b3)[m]);
        FlatMlp {
            dims: vec![d_in, h, h, 1],
            params,
        }
    }

    /// All critics at once.  [n, critic_in] → [nc, n, 1]
    fn forward(&self, x: Tensor<2>) -> Tensor<3> {
        let [n, _] = x.dims();
        let [_, h2] = self.w1.dims();
        let nc = self.count();
        let h1 = relu(x.matmul(self.w1.val()) + self.b1.val().unsqueeze_dim(0)); // [n, nc·hidden]
        let h1 = h1.reshape([n, nc, h2 / nc]).swap_dims(0, 1); // [nc, n, hidden]
        let h2 = relu(h1.matmul(self.w2.val()) + self.b2.val()); // [nc, n, hidden]
        h2.matmul(self.w3.val()) + self.b3.val() // [nc, n, 1]
    }

    /// `Q_1` alone with its weights held constant, so that a loss on it moves only what
    /// produced `x` (the actor).  [n, critic_in] → [n, 1]
    fn q1_constant_weights(&self, x: Tensor<2>) -> Tensor<2> {
        let [d_in, h2] = self.w1.dims();
        let h = h2 / self.count();
        let w1 = self.w1.val().detach().slice([0..d_in, 0..h]); // [critic_in, hidden]
        let b1 = self.b1.val().detach().slice([0..h]); // [hidden]
        let w2 = self.w2.val().detach().slice([0..1]).reshape([h, h]);
        let b2 = self.b2.val().detach().slice([0..1]).reshape([1, h]);
        let w3 = self.w3.val().detach().slice([0..1]).reshape([h, 1]);
        let b3 = self.b3.val().detach().slice([0..1]).reshape([1, 1]);
        let h1 = relu(x.matmul(w1) + b1.unsqueeze_dim(0)); // [n, hidden]
        let h2 = relu(h1.matmul(w2) + b2); // [n, hidden]
        h2.matmul(w3) + b3 // [n, 1]
    }

    fn soft_update(&self, online: &Self, tau: f32) -> Self {
        Self {
            w1: soft(&self.w1, &online.w1, tau),
            b1: soft(&self.b1, &online.b1, tau),
            w2: soft(&self.w2, &online.w2, tau),
            b2: soft(&self.b2, &online.b2, tau),
            w3: soft(&self.w3, &online.w3, tau),
            b3: soft(&self.b3, &online.b3, tau),
        }
    }
}

/// The four networks and both optimisers.
pub(super) struct BurnNets {
    /// The autodiff device the online networks train on.
    device: Device,
    /// The plain device of the targets and of inference.
    plain: Device,
    actor: Actor,
    actor_target: Actor,
    critic: Critics,
    critic_target: Critics,
    actor_optim: burn::optim::ModuleOptimizer,
    critic_optim: burn::optim::ModuleOptimizer,
}

impl BurnNets {
    pub(super) fn new(config: &Td3Config, actor: &FlatMlp, critics: &[FlatMlp]) -> Self {
        let plain = Device::flex();
        let device = Device::flex().autodiff();
        let adam = AdamConfig::new().with_epsilon(config.adam_epsilon);
        Self {
            actor: Actor::from_flat(actor, &device),
            actor_target: Actor::from_flat(actor, &plain),
            critic: Critics::from_flat(critics, &device),
            critic_target: Critics::from_flat(critics, &plain),
            actor_optim: adam.init(),
            critic_optim: adam.init(),
            device,
            plain,
        }
    }

    pub(super) fn actor_flat(&self, target: bool) -> FlatMlp {
        if target {
            self.actor_target.to_flat()
        } else {
            self.actor.to_flat()
        }
    }

    pub(super) fn critic_flat(&self, m: usize, target: bool) -> FlatMlp {
        if target {
            self.critic_target.to_flat(m)
        } else {
            self.critic.to_flat(m)
        }
    }

    pub(super) fn policy(&self, states: &[f32], rows: usize, b: f32) -> Vec<f32> {
        let obs_dim = states.len() / rows.max(1);
        let s = tensor2(states, [rows, obs_dim], &self.plain);
        self.actor
            .valid()
            .forward(s, b)
            .into_data()
            .try_into_vec::<f32>()
            .expect("f32 policy output")
    }

    pub(super) fn q_values(&self, m: usize, x: &[f32], rows: usize) -> Vec<f32> {
        let width = x.len() / rows.max(1);
        let q = self
            .critic
            .valid()
            .forward(tensor2(x, [rows, width], &self.plain)); // [nc, n, 1]
        q.slice([m..m + 1])
            .into_data()
            .try_into_vec::<f32>()
            .expect("f32 q values")
    }

    pub(super) fn update(
        &mut self,
        step: &Step,
        critic_input: &[f32],
        batch: &TransitionBatch,
        noise: &[f32],
    ) -> Td3Metrics {
        let (n, b) = (step.n, step.b);
        let (obs_dim, latent_dim) = (batch.obs_dim, batch.latent_dim);
        let plain = &self.plain;

        // Target action with clipped noise: z' = clip(π̄(s_{t+k}) + ε̃, −b, b).  [n, latent_dim]
        let s_next = tensor2(&batch.s_next, [n, obs_dim], plain);
        let eps = tensor2(noise, [n, latent_dim], plain);
        let z_next = (self.actor_target.forward(s_next.clone(), b) + eps).clamp(-b, b);
        // Eq. 5: y = R + γ^{k−i}·notdone·min_n Q̄_n(s_{t+k}, z', 0) (one critic: Q̄_1).  [n]
        let x_next = Tensor::cat(vec![s_next, z_next, Tensor::zeros([n, 1], plain)], 1);
        let q_next = self.critic_target.forward(x_next); // [nc, n, 1]
        let nc = self.critic.count();
        let q_min = (1..nc)
            .fold(q_next.clone().slice([0..1]), |q, m| q.min_pair(q_next.clone().slice([m..m + 1])))
            .reshape([n]);
        let reward_sum =
            Tensor::<1>::from_data(TensorData::new(batch.reward_sum.clone(), [n]), plain);
        let discount = Tensor::<1>::from_data(TensorData::new(batch.discount.clone(), [n]), plain);
        let y = reward_sum + discount * q_min; // [n]

        // Critic loss (Eq. 5): Σ_m mean (Q_m(s_{t+i}, z, i) − y)².
        let width = critic_input.len() / n;
        let x = tensor2(critic_input, [n, width], &self.device);
        let q = self.critic.forward(x); // [nc, n, 1]
        let y_const = y.clone().reshape([1, n, 1]).autodiff(); // [1, n, 1], no gradient
        let critic_loss = (q.clone() - y_const).square().sum().div_scalar(n as f32);
        let q_plain = q.inner();
        let q1_mean = q_plain.clone().slice([0..1]).mean().into_scalar::<f32>();
        let q2_mean = (nc > 1).then(|| q_plain.slice([1..2]).mean().into_scalar::<f32>());
        let mut metrics = Td3Metrics {
            critic_loss: critic_loss.clone().inner().into_scalar::<f32>(),
            actor_loss: None,
            q1_mean,
            q2_mean,
            target_mean: y.mean().into_scalar::<f32>(),
            n_updates: 0,
            refused: None,
        };
        // The divergence guard (the reference checks the losses; the fast path also scans
        // the gradients): a step with a non-finite loss is not applied.
        if !metrics.critic_loss.is_finite() {
            metrics.refused = Some(Refused::CriticLoss);
            return metrics;
        }
        let grads = GradientsParams::from_grads(critic_loss.backward(), &self.critic);
        self.critic = self
            .critic_optim
            .step(step.critic_lr, self.critic.clone(), grads);

        if step.update_actor {
            // Soft target update of the critics: θ̄ ← τ θ + (1 − τ) θ̄.
            self.critic_target = self.critic_target.soft_update(&self.critic, step.tau);
            // Delayed policy update: maximise Q_1(s_t, π(s_t), 0).
            let s_t = tensor2(&batch.s_t, [n, obs_dim], &self.device);
            let z = self.actor.forward(s_t.clone(), b); // [n, latent_dim]
            let x = Tensor::cat(vec![s_t, z, Tensor::zeros([n, 1], &self.device)], 1);
            let actor_loss = self.critic.q1_constant_weights(x).mean().neg();
            let actor_loss_value = actor_loss.clone().inner().into_scalar::<f32>();
            metrics.actor_loss = Some(actor_loss_value);
            if !actor_loss_value.is_finite() {
                metrics.refused = Some(Refused::ActorLoss);
                return metrics;
            }
            let grads = GradientsParams::from_grads(actor_loss.backward(), &self.actor);
            self.actor = self
                .actor_optim
                .step(step.actor_lr, self.actor.clone(), grads);
            self.actor_target = self.actor_target.soft_update(&self.actor, step.tau);
        }
        metrics
    }
}
