//! The SAC update on burn-flex tensors: autodiff for the gradients, burn's Adam for the steps,
//! over the shared networks' burn form ([`crate::algo::nets_burn`]). The critics' target is a
//! plain (non-autodiff) copy; `log α` is a module of one parameter so that burn's Adam steps it.

// burn's `slice` takes one range per leading dimension: `[0..1]` selects critic 1.
#![allow(clippy::single_range_in_vec_init)]

use burn::module::{Module, Param};
use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::activation::softplus;
use burn::tensor::{Device, Tensor, TensorData};

use super::{LOG_STD_MAX, LOG_STD_MIN, SacMetrics, Step};
use crate::algo::nets::FlatMlp;
use crate::algo::nets_burn::{Actor, Critics, param, tensor2, to_vec};
use crate::algo::td3::Refused;
use crate::batch::TransitionBatch;
use crate::nn::gaussian::HALF_LOG_2PI;

/// `log α` as a module.
#[derive(Module, Debug)]
pub(super) struct LogAlpha {
    value: Param<Tensor<1>>, // [1]
}

pub(super) struct BurnNets {
    device: Device,
    plain: Device,
    actor: Actor,
    critic: Critics,
    critic_target: Critics,
    log_alpha: LogAlpha,
    actor_optim: burn::optim::ModuleOptimizer,
    critic_optim: burn::optim::ModuleOptimizer,
    alpha_optim: burn::optim::ModuleOptimizer,
}

/// The squashed Gaussian's draw: `z = b·tanh(m + σε)` and `log π(z|s)` per row (`[n]`), from the
/// actor's raw output `[n, 2L]` and `ε` `[n, L]`.
fn sample(out: Tensor<2>, eps: Tensor<2>, b: f32, log_b_sum: f32) -> (Tensor<2>, Tensor<1>) {
    let [n, two_l] = out.dims();
    let l = two_l / 2;
    let mean = out.clone().slice([0..n, 0..l]);
    let log_std = out.slice([0..n, l..two_l]).clamp(LOG_STD_MIN, LOG_STD_MAX);
    let u = mean + log_std.clone().exp() * eps.clone();
    let z = u.clone().tanh().mul_scalar(b);
    // log N(u; m, σ) = −½ε² − log σ − ½ log 2π; log(1 − tanh² u) = 2(log 2 − u − softplus(−2u)).
    let gauss = eps.square().mul_scalar(-0.5) - log_std - HALF_LOG_2PI;
    let squash = (u.clone().neg() - softplus(u.mul_scalar(-2.0), 1.0) + std::f32::consts::LN_2).mul_scalar(2.0);
    let logp = (gauss - squash).sum_dim(1).reshape([n]) - log_b_sum;
    (z, logp)
}

impl BurnNets {
    pub(super) fn new(adam_epsilon: f32, actor: &FlatMlp, critics: &[FlatMlp], log_alpha: f32) -> Self {
        let plain = Device::flex();
        let device = Device::flex().autodiff();
        let adam = AdamConfig::new().with_epsilon(adam_epsilon);
        Self {
            actor: Actor::from_flat(actor, &device),
            critic: Critics::from_flat(critics, &device),
            critic_target: Critics::from_flat(critics, &plain),
            log_alpha: LogAlpha { value: param(vec![log_alpha], [1], &device) },
            actor_optim: adam.init(),
            critic_optim: adam.init(),
            alpha_optim: adam.init(),
            device,
            plain,
        }
    }

    pub(super) fn log_alpha(&self) -> f32 {
        to_vec(&self.log_alpha.value)[0]
    }

    pub(super) fn actor_flat(&self) -> FlatMlp {
        self.actor.to_flat()
    }

    pub(super) fn critic_flat(&self, m: usize, target: bool) -> FlatMlp {
        if target { self.critic_target.to_flat(m) } else { self.critic.to_flat(m) }
    }

    pub(super) fn update(&mut self, step: &Step, critic_input: &[f32], batch: &TransitionBatch, eps_next: &[f32], eps: &[f32]) -> SacMetrics {
        let (n, b, alpha) = (step.n, step.b, step.alpha);
        let (obs_dim, latent_dim) = (batch.obs_dim, batch.latent_dim);
        let plain = &self.plain;

        // 1. The target, with the online actor on the plain device.
        let s_next = tensor2(&batch.s_next, [n, obs_dim], plain);
        let out = self.actor.valid().raw(s_next.clone());
        let (z_next, logp_next) = sample(out, tensor2(eps_next, [n, latent_dim], plain), b, step.log_b_sum);
        let x_next = Tensor::cat(vec![s_next, z_next, Tensor::zeros([n, 1], plain)], 1);
        let q_next = self.critic_target.forward(x_next); // [2, n, 1]
        let q_min = q_next.clone().slice([0..1]).min_pair(q_next.slice([1..2])).reshape([n]);
        let reward_sum = Tensor::<1>::from_data(TensorData::new(batch.reward_sum.clone(), [n]), plain);
        let discount = Tensor::<1>::from_data(TensorData::new(batch.discount.clone(), [n]), plain);
        let y = reward_sum + discount * (q_min - logp_next.mul_scalar(alpha)); // [n]

        // 2. Critic loss and step, then the soft target update.
        let width = critic_input.len() / n;
        let q = self.critic.forward(tensor2(critic_input, [n, width], &self.device)); // [2, n, 1]
        let critic_loss = (q.clone() - y.clone().reshape([1, n, 1]).autodiff()).square().sum().div_scalar(n as f32);
        let q_plain = q.inner();
        let mut metrics = SacMetrics {
            critic_loss: critic_loss.clone().inner().into_scalar::<f32>(),
            actor_loss: None,
            alpha_loss: None,
            alpha,
            entropy: None,
            q1_mean: q_plain.clone().slice([0..1]).mean().into_scalar::<f32>(),
            q2_mean: q_plain.slice([1..2]).mean().into_scalar::<f32>(),
            target_mean: y.mean().into_scalar::<f32>(),
            n_updates: 0,
            refused: None,
        };
        if !metrics.critic_loss.is_finite() {
            metrics.refused = Some(Refused::CriticLoss);
            return metrics;
        }
        let grads = GradientsParams::from_grads(critic_loss.backward(), &self.critic);
        self.critic = self.critic_optim.step(step.critic_lr, self.critic.clone(), grads);
        self.critic_target = self.critic_target.soft_update(&self.critic, step.tau);

        // 3. Actor loss through the updated critics, their weights constant.
        let s_t = tensor2(&batch.s_t, [n, obs_dim], &self.device);
        let (z, logp) = sample(self.actor.raw(s_t.clone()), tensor2(eps, [n, latent_dim], &self.device), b, step.log_b_sum);
        let x = Tensor::cat(vec![s_t, z, Tensor::zeros([n, 1], &self.device)], 1);
        let q = self.critic.forward_constant_weights(x); // [2, n, 1]
        let q_min = q.clone().slice([0..1]).min_pair(q.slice([1..2])).reshape([n]);
        let actor_loss = (logp.clone().mul_scalar(alpha) - q_min).mean();
        let actor_loss_value = actor_loss.clone().inner().into_scalar::<f32>();
        let logp_mean = logp.inner().mean().into_scalar::<f32>();
        metrics.actor_loss = Some(actor_loss_value);
        metrics.entropy = Some(-logp_mean);
        if !actor_loss_value.is_finite() {
            metrics.refused = Some(Refused::ActorLoss);
            return metrics;
        }
        let grads = GradientsParams::from_grads(actor_loss.backward(), &self.actor);
        self.actor = self.actor_optim.step(step.actor_lr, self.actor.clone(), grads);

        // 4. Temperature: −mean(exp(log α) · (log π + H̄)), log π constant.
        if let Some(target_entropy) = step.target_entropy {
            let gap = logp_mean + target_entropy;
            let loss = self.log_alpha.value.val().exp().mul_scalar(-gap).sum();
            metrics.alpha_loss = Some(-alpha * gap);
            let grads = GradientsParams::from_grads(loss.backward(), &self.log_alpha);
            self.log_alpha = self.alpha_optim.step(step.alpha_lr, self.log_alpha.clone(), grads);
        }
        metrics
    }
}
