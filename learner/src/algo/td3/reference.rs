//! The TD3 update on burn-flex tensors: autodiff for the gradients, burn's Adam for the steps.
//!
//! The networks are the shared ones' burn form ([`crate::algo::nets_burn`]: the actor, the
//! stacked critics); the targets are plain (non-autodiff) copies.

// burn's `slice` takes one range per leading dimension: `[0..1]` selects critic 1.
#![allow(clippy::single_range_in_vec_init)]

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::{Device, Tensor, TensorData};

use super::{FlatMlp, Refused, Step, Td3Config, Td3Metrics};
use crate::algo::nets_burn::{Actor, Critics, tensor2};
use crate::batch::TransitionBatch;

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
