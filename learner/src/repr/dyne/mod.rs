//! DynE (Whitney, Agarwal, Cho, Gupta: "Dynamics-aware Embeddings", ICLR 2020) as a
//! representation: a VAE over `k`-step action sequences whose decoder is a forward model of
//! the sequence's effect on the state, and an action decoder trained afterwards as a one-sided
//! inverse of its encoder. The latent policy acts in the whitened latent space, inside
//! `max_embedding · tanh`. `docs/dyne.md` is what this is held to: the official code
//! (`willwhitney/dynamics-aware-embeddings`, commit `fb047cf`), file by file.
//!
//! Stage 1 (pre-training, on `D_r`'s uniform random chunks):
//! 1. The whitening of the chunk's effect: per-dimension mean and standard deviation of
//!    `Δs = s_{t+k} − s_t` over `stat_samples` chunks.
//! 2. `vae_steps` steps of the VAE at batch `batch_size`: the encoder
//!    `k·act_dim → 400 → 400` (SeLU) with heads `μ` and `log σ²`, `z = μ + σ ε`, the forward
//!    model `latent → 400 → 400 → obs_dim` (SeLU) predicting the whitened `Δs`; loss
//!    `Σ (pred − Δs_w)² / obs_dim + kl · KL` summed over the batch (`size_average=False`, as the
//!    official code), Adam with AMSGrad, lr `vae_lr`.
//! 3. The latent's whitening: per-dimension mean and standard deviation of the encoder's `μ`
//!    over `marginal_batches · batch_size` chunks; `max_embedding` = the largest `|μ_w|` over
//!    all of them and all dimensions, one scalar.
//! 4. `decoder_steps` steps of the action decoder `latent → 400 → 400 → k·act_dim` (SeLU, then
//!    `tanh` scaled to the action bounds): `z = whiten(μ(c))`, `ĉ = D(z)`, loss
//!    `mean (whiten(μ(ĉ)) − z)² + norm_loss · Σ_{rows, steps} ‖ĉ_t‖₂`, the encoder frozen, Adam
//!    lr `decoder_lr`.
//!
//! In the snapshot the range is `μ = 0`, `σ = 1`, `b = max_embedding`: the decoder reads the
//! whitened latent the policy outputs, as DynE's does. Nothing is learnt in stage 2 (the
//! official code keeps the embedding fixed), and stage 1's random chunks do not go into `D`
//! (its TD3 has no random start-up steps: `start_timesteps = 0`).
//!
//! # Differences from the official code
//! - The effect is the change of the observation after the chunk, `s_{t+k} − s_t`, not of
//!   MuJoCo's `[qpos, qvel]`; it is whitened over `s_{t+k} − s_t` alone, where the official
//!   statistics also pool the intermediate steps' deltas and the all-zero first row.
//! - The forward model reads the latent only (`dyne.model_state = false`, the default). The
//!   official one also reads the first state of the sequence, but with `delta = True` that
//!   state is the whitened zero vector, a constant, which a bias absorbs. Our effect is the
//!   observation's change, part of which (`Δcos θ`, `Δsin θ`, the fingertip's) depends on the
//!   angle the latent cannot see, where DynE's `Δqpos` hardly does: `model_state = true` gives
//!   the model `s_t` (whitened), the input the official code was written with.
//! - The data are `D_r`'s chunks (`schedule.random_chunks` of them, drawn with replacement),
//!   not a separate cache of 100k sequences.
//! - The action-norm term uses `sqrt(‖ĉ_t‖² + 1e-12)`, so that its gradient is finite at 0.
//! - The decoded actions are `mid + half · tanh(·)` for the task's bounds (the official envs'
//!   are `[−1, 1]`, where the two agree).
//! - `max_embedding` over `marginal_batches · batch_size` chunks of `D_r` (the official code:
//!   1000 batches of 128, 128k sequences).

mod state;

use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::optim::{AdamWConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::activation::selu;
use burn::tensor::{Device, Tensor, TensorData};
use protocol::snapshot::{Activation, DecoderLayout, SnapshotLayout};
use rand::RngCore;
use serde::{Deserialize, Serialize};

use super::adam::FusedAdam;
use super::range::{LatentRange, whitening};
use super::{
    ChunkSampler, EnvDims, PretrainReport, ReprError, ReprMetrics, Representation, check_env,
    check_states,
};
use crate::batch::ChunkBatch;
use crate::checks::{RangeError, check_range};

/// `[dyne]`: DynE's hyperparameters, the official code's defaults (`embedding/main.py`). The
/// chunk length is `acr.k` (the official `--traj-len`, 4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DyneConfig {
    /// Latent size; `None` means `act_dim` (the official `embed_size = action_size`).
    pub latent_dim: Option<usize>,
    /// Width of every hidden layer of the encoder, the forward model and the action decoder
    /// (400).
    pub hidden: usize,
    /// Weight of the KL term (`--kl`, 1e-4).
    pub kl: f32,
    /// Gradient steps of the VAE (`--epochs 50` × `epoch_size 10000 // 128` = 3900). Unset,
    /// with `schedule.from_budget` and `run.representation = "dyne"`: scaled as ACR's `T_E`,
    /// `3900 · clamp(T / 20, 500, 10000) / 10^4` for a budget of `T` steps.
    pub vae_steps: usize,
    /// Adam (AMSGrad) learning rate of the VAE (`--lr`, 1e-4).
    pub vae_lr: f64,
    /// Chunks per VAE and decoder step (`--batch-size`, 128).
    pub batch_size: usize,
    /// Chunks the effect's whitening is computed over (the official: the whole cache). Unset,
    /// with `schedule.from_budget` and `run.representation = "dyne"`: `clamp(T / 30, 1000,
    /// 10000)`, as ACR's range batch.
    pub stat_samples: usize,
    /// Batches of `batch_size` chunks the latent's whitening and `max_embedding` are computed
    /// over (1000). Unset, with `schedule.from_budget` and `run.representation = "dyne"`:
    /// `clamp(T / 20, 500, 10000) / 10`.
    pub marginal_batches: usize,
    /// Gradient steps of the action decoder (`--decoder-epochs 10` × 1000). Unset, with
    /// `schedule.from_budget` and `run.representation = "dyne"`: `clamp(T / 20, 500, 10000)`.
    pub decoder_steps: usize,
    /// Adam learning rate of the action decoder (1e-4).
    pub decoder_lr: f64,
    /// Weight of the action-norm term of the decoder's loss (`--norm-loss`, 1e-4).
    pub norm_loss: f32,
    /// `true`: the forward model also reads the chunk's first state (whitened over the
    /// effect's statistics batch), `[s_t, z] → Δs`, the input the official `model(states[:, 0],
    /// actions)` was written with. `false` (default, what that code computes): the latent only,
    /// since with `delta = True` its first state is the whitened zero vector, a constant.
    pub model_state: bool,
}

impl Default for DyneConfig {
    fn default() -> Self {
        Self {
            latent_dim: None,
            hidden: 400,
            kl: 1e-4,
            vae_steps: 3900,
            vae_lr: 1e-4,
            batch_size: 128,
            stat_samples: 10_000,
            marginal_batches: 1000,
            decoder_steps: 10_000,
            decoder_lr: 1e-4,
            norm_loss: 1e-4,
            model_state: false,
        }
    }
}

impl DyneConfig {
    /// Range-checks every field; errors name the field as `dyne.<name>`.
    pub fn validate(&self) -> Result<(), RangeError> {
        if let Some(d) = self.latent_dim {
            check_range("dyne.latent_dim", d, 1..=4096)?;
        }
        check_range("dyne.hidden", self.hidden, 1..=65536)?;
        check_range("dyne.kl", self.kl, 0.0..=1e3)?;
        check_range("dyne.vae_steps", self.vae_steps, 0..=100_000_000)?;
        check_range("dyne.vae_lr", self.vae_lr, 1e-12..=1.0)?;
        check_range("dyne.batch_size", self.batch_size, 2..=1_000_000)?;
        check_range("dyne.stat_samples", self.stat_samples, 2..=10_000_000)?;
        check_range("dyne.marginal_batches", self.marginal_batches, 1..=1_000_000)?;
        check_range("dyne.decoder_steps", self.decoder_steps, 0..=100_000_000)?;
        check_range("dyne.decoder_lr", self.decoder_lr, 1e-12..=1.0)?;
        check_range("dyne.norm_loss", self.norm_loss, 0.0..=1e3)?;
        Ok(())
    }
}

/// `x → 400 → 400` (SeLU after each), then `μ` and `log σ²` heads.
#[derive(Module, Debug)]
pub struct DyneEncoder {
    pub fc1: Linear,
    pub fc2: Linear,
    pub mu: Linear,
    pub logvar: Linear,
}

impl DyneEncoder {
    fn new(input: usize, hidden: usize, latent: usize, device: &Device) -> Self {
        Self {
            fc1: LinearConfig::new(input, hidden).init(device),
            fc2: LinearConfig::new(hidden, hidden).init(device),
            mu: LinearConfig::new(hidden, latent).init(device),
            logvar: LinearConfig::new(hidden, latent).init(device),
        }
    }

    /// `chunks: [n, k·act_dim]` → `(μ, log σ²)`, each `[n, latent]`.
    pub fn forward(&self, chunks: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        let h = selu(self.fc2.forward(selu(self.fc1.forward(chunks))));
        (self.mu.forward(h.clone()), self.logvar.forward(h))
    }
}

/// An MLP with SeLU between its layers and a linear output: DynE's forward model and its
/// action decoder (whose output the caller squashes).
#[derive(Module, Debug)]
pub struct SeluMlp {
    pub layers: Vec<Linear>,
}

impl SeluMlp {
    fn new(dims: &[usize], device: &Device) -> Self {
        Self { layers: dims.windows(2).map(|w| LinearConfig::new(w[0], w[1]).init(device)).collect() }
    }

    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let n = self.layers.len();
        let mut x = x;
        for (i, layer) in self.layers.iter().enumerate() {
            x = layer.forward(x);
            if i + 1 < n {
                x = selu(x);
            }
        }
        x
    }

    fn hidden_dims(&self) -> Vec<usize> {
        self.layers[..self.layers.len() - 1].iter().map(|l| l.weight.dims()[1]).collect()
    }
}

/// DynE (see the module docs).
pub struct Dyne {
    cfg: DyneConfig,
    k: usize,
    env: EnvDims,
    latent_dim: usize,
    /// The autodiff device the networks train on.
    device: Device,
    encoder: Option<DyneEncoder>,
    model: Option<SeluMlp>,
    decoder: Option<SeluMlp>,
    /// `(high + low) / 2` and `(high − low) / 2` per action dimension, over the `k` steps.
    mid: Vec<f32>,
    half: Vec<f32>,
    /// Whitening of `Δs` (stage 1, step 1).
    effect_norm: (Vec<f32>, Vec<f32>),
    /// Whitening of `s_t`, for the forward model's input with `model_state` (step 1).
    state_norm: (Vec<f32>, Vec<f32>),
    /// Whitening of the encoder's `μ` (step 3).
    latent_norm: (Vec<f32>, Vec<f32>),
    /// `(0, 1, max_embedding)`.
    range: LatentRange,
}

impl Dyne {
    /// Fresh networks on `device` (autodiff enabled here), seeded with `seed`; chunks of `k`.
    /// The range is `(0, 1, 1)` until pre-training computes `max_embedding`.
    pub fn new(cfg: DyneConfig, k: usize, env: EnvDims, device: &Device, seed: u64) -> Result<Self, ReprError> {
        cfg.validate()?;
        check_env(&env)?;
        check_range("acr.k", k, 1..=64)?;
        let device = device.clone().autodiff();
        device.seed(seed);
        let latent_dim = cfg.latent_dim.unwrap_or(env.act_dim);
        let (h, chunk) = (cfg.hidden, k * env.act_dim);
        let encoder = DyneEncoder::new(chunk, h, latent_dim, &device);
        let model_in = latent_dim + if cfg.model_state { env.obs_dim } else { 0 };
        let model = SeluMlp::new(&[model_in, h, h, env.obs_dim], &device);
        let decoder = SeluMlp::new(&[latent_dim, h, h, chunk], &device);
        let mid = (0..chunk).map(|i| 0.5 * (env.act_high[i % env.act_dim] + env.act_low[i % env.act_dim])).collect();
        let half = (0..chunk).map(|i| 0.5 * (env.act_high[i % env.act_dim] - env.act_low[i % env.act_dim])).collect();
        Ok(Self {
            effect_norm: (vec![0.0; env.obs_dim], vec![1.0; env.obs_dim]),
            state_norm: (vec![0.0; env.obs_dim], vec![1.0; env.obs_dim]),
            latent_norm: (vec![0.0; latent_dim], vec![1.0; latent_dim]),
            range: LatentRange::fixed(latent_dim, 1.0),
            cfg,
            k,
            env,
            latent_dim,
            device,
            encoder: Some(encoder),
            model: Some(model),
            decoder: Some(decoder),
            mid,
            half,
        })
    }

    pub fn config(&self) -> &DyneConfig {
        &self.cfg
    }

    fn tensor2(&self, data: Vec<f32>, shape: [usize; 2]) -> Tensor<2> {
        Tensor::from_data(TensorData::new(data, shape), &self.device)
    }

    fn row_tensor(&self, v: &[f32]) -> Tensor<2> {
        self.tensor2(v.to_vec(), [1, v.len()])
    }

    /// `whiten(μ(c))` on the autodiff graph: `chunks: [n, k·act_dim]` → `[n, latent]`.
    fn whitened_mu(&self, encoder: &DyneEncoder, chunks: Tensor<2>) -> Tensor<2> {
        let (mu, _) = encoder.forward(chunks);
        (mu - self.row_tensor(&self.latent_norm.0)) / self.row_tensor(&self.latent_norm.1)
    }

    /// `D(z)` squashed into the bounds: `[n, latent]` → `[n, k·act_dim]`.
    fn decode_tensor(&self, decoder: &SeluMlp, z: Tensor<2>) -> Tensor<2> {
        decoder.forward(z).tanh() * self.row_tensor(&self.half) + self.row_tensor(&self.mid)
    }

    fn draw(&self, sampler: &mut ChunkSampler<'_>, n: usize, rng: &mut dyn RngCore) -> Result<ChunkBatch, ReprError> {
        super::draw(sampler, n, self.k, &self.env, rng)
    }

    /// `Δs_w = (s_{t+k} − s_t − mean) / std` of a batch, `[n, obs_dim]`.
    fn whitened_effect(&self, batch: &ChunkBatch) -> Vec<f32> {
        let d = self.env.obs_dim;
        let (mean, std) = &self.effect_norm;
        batch
            .s_tk
            .iter()
            .zip(&batch.s_t)
            .enumerate()
            .map(|(i, (after, before))| (after - before - mean[i % d]) / std[i % d])
            .collect()
    }

    /// One VAE step on `batch`; returns `(loss per chunk, prediction loss per chunk)`.
    fn vae_step(
        &mut self,
        optim: &mut ModuleOptimizer,
        batch: &ChunkBatch,
        rng: &mut dyn RngCore,
    ) -> (f32, f32) {
        let (n, obs, lat) = (batch.n, self.env.obs_dim, self.latent_dim);
        let chunks = self.tensor2(batch.chunk.clone(), [n, self.k * self.env.act_dim]);
        let target = self.tensor2(self.whitened_effect(batch), [n, obs]);
        let eps: Vec<f32> = (0..n * lat).map(|_| protocol::draws::standard_normal_f32(rng)).collect();
        let eps = self.tensor2(eps, [n, lat]);
        let (encoder, model) = (self.encoder.take().expect("encoder"), self.model.take().expect("model"));
        let (mu, logvar) = encoder.forward(chunks);
        let z = mu.clone() + (logvar.clone() * 0.5).exp() * eps;
        let input = if self.cfg.model_state {
            let d = obs;
            let (mean, std) = &self.state_norm;
            let s: Vec<f32> = batch.s_t.iter().enumerate().map(|(i, v)| (v - mean[i % d]) / std[i % d]).collect();
            Tensor::cat(vec![self.tensor2(s, [n, obs]), z], 1)
        } else {
            z
        };
        let pred = model.forward(input);
        // F.mse_loss(size_average=False) / input_nelement, and the summed KL.
        let likelihood = (pred - target).square().sum() / obs as f32;
        let kld = (logvar.clone() + 1.0 - mu.square() - logvar.exp()).sum() * -0.5;
        let loss = likelihood.clone() + kld * self.cfg.kl;
        let (loss_v, likelihood_v) = (loss.clone().into_scalar::<f32>(), likelihood.into_scalar::<f32>());
        let mut both = VaeNets { encoder, model };
        let grads = GradientsParams::from_grads(loss.backward(), &both);
        both = optim.step(self.cfg.vae_lr, both, grads);
        self.encoder = Some(both.encoder);
        self.model = Some(both.model);
        (loss_v / n as f32, likelihood_v / n as f32)
    }

    /// One action-decoder step on `chunks` (`[n, k·act_dim]`); returns the loss.
    fn decoder_step(&mut self, optim: &mut FusedAdam, frozen: &DyneEncoder, chunks: Vec<f32>, n: usize) -> f32 {
        let (k, act_dim) = (self.k, self.env.act_dim);
        let chunks = self.tensor2(chunks, [n, k * act_dim]);
        let z = self.whitened_mu(frozen, chunks).detach(); // [n, latent]
        let decoder = self.decoder.take().expect("decoder");
        let decoded = self.decode_tensor(&decoder, z.clone()); // [n, k·act_dim]
        let z_hat = self.whitened_mu(frozen, decoded.clone());
        let inverse = (z_hat - z).square().mean();
        // Σ over rows and steps of ‖ĉ_t‖₂.
        let norms = (decoded.reshape([n * k, act_dim]).square().sum_dim(1) + 1e-12).sqrt().sum();
        let loss = inverse + norms * self.cfg.norm_loss;
        let value = loss.clone().into_scalar::<f32>();
        let grads = GradientsParams::from_grads(loss.backward(), &decoder);
        self.decoder = Some(optim.step(self.cfg.decoder_lr, decoder, grads));
        value
    }

    /// Steps 1 and 3 of stage 1 need whole-batch statistics; these run without autodiff.
    fn encode_mu(&self, chunks: &[f32], n: usize) -> Vec<f32> {
        let encoder = self.encoder.as_ref().expect("encoder").valid();
        let device = self.device.clone().inner();
        let x = Tensor::<2>::from_data(TensorData::new(chunks.to_vec(), [n, self.k * self.env.act_dim]), &device);
        let (mu, _) = encoder.forward(x);
        mu.into_data().convert::<f32>().try_into_vec::<f32>().expect("f32 latents")
    }
}

/// The encoder and the forward model, stepped together by one optimiser.
#[derive(Module, Debug)]
struct VaeNets {
    encoder: DyneEncoder,
    model: SeluMlp,
}

impl Representation for Dyne {
    fn name(&self) -> &'static str {
        "dyne"
    }

    fn k(&self) -> usize {
        self.k
    }

    fn latent_dim(&self) -> usize {
        self.latent_dim
    }

    fn env(&self) -> &EnvDims {
        &self.env
    }

    /// The whitened `μ` of each chunk (the coordinates the policy and the decoder use).
    fn encode(&self, states: &[f32], chunks: &[f32], n: usize) -> Result<Vec<f32>, ReprError> {
        check_states(states, n, self.env.obs_dim)?;
        let len = n * self.k * self.env.act_dim;
        if chunks.len() != len {
            return Err(ReprError::Shape { what: "chunks to encode", expected: len.to_string(), found: chunks.len().to_string() });
        }
        let mut mu = self.encode_mu(chunks, n);
        let (mean, std) = &self.latent_norm;
        for row in mu.chunks_exact_mut(self.latent_dim) {
            for ((v, m), s) in row.iter_mut().zip(mean).zip(std) {
                *v = (*v - m) / s;
            }
        }
        Ok(mu)
    }

    fn decode(&self, states: &[f32], latents: &[f32], n: usize) -> Result<Vec<f32>, ReprError> {
        check_states(states, n, self.env.obs_dim)?;
        if latents.len() != n * self.latent_dim {
            return Err(ReprError::Shape { what: "latents to decode", expected: (n * self.latent_dim).to_string(), found: latents.len().to_string() });
        }
        let decoder = self.decoder.as_ref().expect("decoder").valid();
        let device = self.device.clone().inner();
        let z = Tensor::<2>::from_data(TensorData::new(latents.to_vec(), [n, self.latent_dim]), &device);
        let row = |v: &[f32]| Tensor::<2>::from_data(TensorData::new(v.to_vec(), [1, v.len()]), &device);
        let c = decoder.forward(z).tanh() * row(&self.half) + row(&self.mid);
        let mut out = c.into_data().convert::<f32>().try_into_vec::<f32>().expect("f32 chunks");
        let act_dim = self.env.act_dim;
        for (j, v) in out.iter_mut().enumerate() {
            *v = v.clamp(self.env.act_low[j % act_dim], self.env.act_high[j % act_dim]);
        }
        Ok(out)
    }

    fn range(&self) -> &LatentRange {
        &self.range
    }

    fn pretrain(&mut self, sampler: &mut ChunkSampler<'_>, rng: &mut dyn RngCore) -> Result<PretrainReport, ReprError> {
        let cfg = self.cfg.clone();
        let obs = self.env.obs_dim;
        // 1. The effect's whitening.
        let stats = self.draw(sampler, cfg.stat_samples, rng)?;
        let deltas: Vec<f32> = stats.s_tk.iter().zip(&stats.s_t).map(|(a, b)| a - b).collect();
        self.effect_norm = whitening(&deltas, obs);
        self.state_norm = whitening(&stats.s_t, obs);
        // 2. The VAE (Adam with AMSGrad, as `optim.Adam(..., amsgrad=True)`).
        let mut vae_optim = AdamWConfig::new().with_epsilon(1e-8).with_weight_decay(0.0).with_amsgrad(true).init();
        let mut trace = Trace::default();
        for _ in 0..cfg.vae_steps {
            let batch = self.draw(sampler, cfg.batch_size, rng)?;
            let (loss, prediction) = self.vae_step(&mut vae_optim, &batch, rng);
            trace.push(ReprMetrics { encoder_loss: Some(loss), transition_loss: Some(prediction), ..Default::default() });
        }
        // 3. The latent's whitening and max_embedding.
        let mut mus = Vec::with_capacity(cfg.marginal_batches * cfg.batch_size * self.latent_dim);
        for _ in 0..cfg.marginal_batches {
            let batch = self.draw(sampler, cfg.batch_size, rng)?;
            mus.extend(self.encode_mu(&batch.chunk, batch.n));
        }
        self.latent_norm = whitening(&mus, self.latent_dim);
        let (mean, std) = &self.latent_norm;
        let max_embedding = mus
            .chunks_exact(self.latent_dim)
            .flat_map(|row| row.iter().zip(mean).zip(std).map(|((v, m), s)| ((v - m) / s).abs()))
            .fold(0.0f32, f32::max);
        self.range = LatentRange::fixed(self.latent_dim, max_embedding.max(f32::MIN_POSITIVE));
        // 4. The action decoder, the encoder frozen (only the decoder's parameters step).
        let frozen = self.encoder.as_ref().expect("encoder").clone().set_require_grad(false);
        let mut decoder_optim = FusedAdam::adam(0.9, 0.999, 1e-8);
        for _ in 0..cfg.decoder_steps {
            let batch = self.draw(sampler, cfg.batch_size, rng)?;
            let loss = self.decoder_step(&mut decoder_optim, &frozen, batch.chunk, batch.n);
            trace.push(ReprMetrics { decoder_loss: Some(loss), ..Default::default() });
        }
        Ok(PretrainReport { encoder_steps: cfg.vae_steps, decoder_steps: cfg.decoder_steps, first: trace.first(), last: trace.last() })
    }

    /// The embedding is fixed after stage 1 (as the official code keeps it).
    fn periodic_update(&mut self, _sampler: &mut ChunkSampler<'_>, _rng: &mut dyn RngCore) -> Result<ReprMetrics, ReprError> {
        Ok(ReprMetrics::default())
    }

    fn decoder_layout(&self) -> DecoderLayout {
        DecoderLayout::mlp(&self.decoder.as_ref().expect("decoder").hidden_dims(), Activation::Selu)
    }

    fn export_into(&self, layout: &SnapshotLayout, snapshot: &mut [f32]) -> Result<(), ReprError> {
        super::export_with_decoder(self, &self.decoder.as_ref().expect("decoder").layers, layout, snapshot)
    }

    fn extra_tensors(&self) -> Vec<protocol::policy_file::NamedTensor> {
        let mut out = super::export::named_tensors("encoder", self.encoder.as_ref().expect("encoder"));
        out.extend(super::export::named_tensors("forward_model", self.model.as_ref().expect("model")));
        out
    }

    fn state_to_bytes(&self) -> Vec<u8> {
        self.write_state()
    }

    fn load_state(&mut self, bytes: &[u8]) -> Result<(), ReprError> {
        self.read_state(bytes)
    }
}

/// The losses of the first and last `min(100, steps)` steps of each phase, averaged.
#[derive(Default)]
struct Trace {
    steps: Vec<ReprMetrics>,
}

impl Trace {
    fn push(&mut self, m: ReprMetrics) {
        self.steps.push(m);
    }

    fn mean(of: &[&ReprMetrics]) -> ReprMetrics {
        let avg = |f: fn(&ReprMetrics) -> Option<f32>| {
            let v: Vec<f32> = of.iter().filter_map(|m| f(m)).collect();
            (!v.is_empty()).then(|| v.iter().sum::<f32>() / v.len() as f32)
        };
        ReprMetrics {
            encoder_loss: avg(|m| m.encoder_loss),
            transition_loss: avg(|m| m.transition_loss),
            decoder_loss: avg(|m| m.decoder_loss),
            ..Default::default()
        }
    }

    /// Each phase's first (or last) 100 steps.
    fn ends(&self, last: bool) -> ReprMetrics {
        let (vae, dec): (Vec<&ReprMetrics>, Vec<&ReprMetrics>) = self.steps.iter().partition(|m| m.decoder_loss.is_none());
        fn pick(v: Vec<&ReprMetrics>, last: bool) -> Vec<&ReprMetrics> {
            let n = v.len().min(100);
            if last { v[v.len() - n..].to_vec() } else { v[..n].to_vec() }
        }
        let (a, b) = (Self::mean(&pick(vae, last)), Self::mean(&pick(dec, last)));
        ReprMetrics { decoder_loss: b.decoder_loss, ..a }
    }

    fn first(&self) -> ReprMetrics {
        self.ends(false)
    }

    fn last(&self) -> ReprMetrics {
        self.ends(true)
    }
}
