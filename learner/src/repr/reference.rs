//! The reference encoder + model step: burn's forward of `E_φ`, `P̂`, `R̂` on the autodiff
//! device and `backward()` through Eq. 2, Eq. 3 and the model loss. The default step
//! ([`super::fast`]) computes the same gradients by hand; `learner/tests/repr_fast.rs` holds
//! the two to each other. Both draw their dropout masks and pairing from [`super::draws`] in
//! the same order. The MLP encoder of the ablation has only this step.

use burn::module::Module;
use burn::optim::GradientsParams;
use burn::tensor::{Device, Int, Tensor, TensorData};
use rand::RngCore;

use super::config::AcrConfig;
use super::draws::cyclic_permutation;
use super::encoder::ChunkEncoder;
use super::models::BisimModels;
use super::{ChunkBatch, EnvDims, ReprMetrics};

fn tensor2(device: &Device, data: &[f32], shape: [usize; 2]) -> Tensor<2> {
    Tensor::from_data(TensorData::new(data.to_vec(), shape), device)
}

fn tensor3(device: &Device, data: &[f32], shape: [usize; 3]) -> Tensor<3> {
    Tensor::from_data(TensorData::new(data.to_vec(), shape), device)
}

/// The burn reference: forward on the autodiff device, `backward()`, and the gradients of
/// `φ` and of `(P̂, R̂)`. The input was checked by the caller (`Acr::check_step_input`).
#[allow(clippy::too_many_arguments)]
pub(super) fn step_grads(
    cfg: &AcrConfig,
    env: &EnvDims,
    device: &Device,
    encoder: &ChunkEncoder,
    models: &BisimModels,
    batch: &ChunkBatch,
    chunks_j: Option<&[f32]>,
    rng: &mut dyn RngCore,
) -> (ReprMetrics, GradientsParams, GradientsParams) {
    let (k, obs_dim, act_dim) = (cfg.k, env.obs_dim, env.act_dim);
    let n = batch.n;
    let s_t = tensor2(device, &batch.s_t, [n, obs_dim]); // [n, obs_dim]
    let s_tk = tensor2(device, &batch.s_tk, [n, obs_dim]); // [n, obs_dim]
    let reward = tensor2(device, &batch.reward_sum, [n, 1]); // [n, 1]: R_i = R_{s_t}^{c_i}
    let chunk_i = tensor3(device, &batch.chunk, [n, k, act_dim]); // [n, k, act_dim]

    // c̄_i = E(c_i), c̄_j = E(c_j).
    let (c_i, c_j) = match chunks_j {
        None => {
            let c_i = encoder.forward(chunk_i, Some(&mut *rng)); // [n, latent]
            let perm: Vec<i64> = cyclic_permutation(n, rng)
                .into_iter()
                .map(|v| v as i64)
                .collect();
            let idx = Tensor::<1, Int>::from_data(TensorData::new(perm, [n]), device);
            let c_j = c_i.clone().select(0, idx); // [n, latent]
            (c_i, c_j)
        }
        Some(chunks_j) => {
            let chunk_j = tensor3(device, chunks_j, [n, k, act_dim]);
            // One encoder pass over [c_i; c_j]: fewer, larger operations.
            let both = encoder.forward(Tensor::cat(vec![chunk_i, chunk_j], 0), Some(&mut *rng)); // [2n, latent]
            (both.clone().narrow(0, 0, n), both.narrow(0, n, n))
        }
    };

    // Model inputs [s_t, sg(c̄)] (all stop-gradient, Eq. 3); without the ACB loss, or with
    // `encoder_prediction_loss`, the model loss trains the encoder too, so c̄_i keeps its
    // gradient there.
    let acb = cfg.acb_loss;
    let c_i_in = if acb && !cfg.encoder_prediction_loss { c_i.clone().detach() } else { c_i.clone() };
    let s_ci = Tensor::cat(vec![s_t.clone(), c_i_in], 1); // [n, obs_dim + latent]
    let p_i = models.transition.forward(s_ci.clone()); // [n, obs_dim]: P̂(s_t, c̄_i)
    let r_i = models.reward.forward(s_ci); // [n, 1]: R̂(s_t, c̄_i)

    // Model loss (algorithm 1, line 12).
    let transition_loss = (p_i.clone() - s_tk).square().sum_dim(1).mean(); // [1]
    let reward_loss = (r_i - reward.clone()).square().mean(); // [1]
    let mut total = transition_loss.clone() + reward_loss.clone();

    let mut encoder_loss_value = None;
    let mut mean_d_hat = None;
    if acb {
        // Eq. 3: d̂ = |R_i − R̂(s_t, c̄_j)| + γ · W2(P̂(·|s_t, c̄_i), P̂(·|s_t, c̄_j)), a
        // constant: computed off the tape, with the models' inference copy.
        let plain = models.valid();
        let s_cj = Tensor::cat(vec![s_t.inner(), c_j.clone().detach().inner()], 1); // [n, obs_dim + latent]
        let p_j = plain.transition.forward(s_cj.clone()); // [n, obs_dim]
        let r_j = plain.reward.forward(s_cj); // [n, 1]
        let w2 = (p_i.clone().detach().inner() - p_j)
            .square()
            .sum_dim(1)
            .sqrt(); // [n, 1]
        let d_hat = (reward.inner() - r_j).abs() + w2 * cfg.gamma; // [n, 1]
        mean_d_hat = Some(d_hat.clone().mean().into_scalar::<f32>());
        // Eq. 2: (‖c̄_i − c̄_j‖₁ − d̂)².
        let l1 = (c_i - c_j).abs().sum_dim(1); // [n, 1]
        let encoder_loss = (l1 - d_hat.autodiff()).square().mean(); // [1]
        total = total + encoder_loss.clone();
        encoder_loss_value = Some(encoder_loss.into_scalar::<f32>());
    }

    let mut grads = total.backward();
    let encoder_grads = GradientsParams::from_module(&mut grads, encoder);
    let model_grads = GradientsParams::from_grads(grads, models);
    let metrics = ReprMetrics {
        encoder_loss: encoder_loss_value,
        transition_loss: Some(transition_loss.into_scalar::<f32>()),
        reward_loss: Some(reward_loss.into_scalar::<f32>()),
        decoder_loss: None,
        mean_d_hat,
    };
    (metrics, encoder_grads, model_grads)
}
