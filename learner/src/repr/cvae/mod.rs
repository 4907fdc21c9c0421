//! CVAE, the paper's "forward prediction" baseline (appendix B.2.2, Table 2): HyAR's
//! conditional VAE (Li et al., ICLR 2022) without its embedding table for discrete actions, as
//! a single-step (`k = 1`), state-conditioned latent action space. `docs/cvae.md` is what this
//! is held to: the official code (`TJU-DRL-LAB/self-supervised-rl`, `HyAR/`, commit `ece9562`),
//! file by file.
//!
//! The networks (Table 2):
//! - the encoder `q(z | s, a)`: `[s, a] → 256 → 256` (ReLU), heads `μ` and `log σ` (clamped to
//!   `[−4, 15]`, the official clamp), `z = μ + σ ε`;
//! - the decoder `[s, z] → 256 → 256` (ReLU) with two heads on its last hidden layer: the action
//!   `â = mid + half · tanh(·)` (the official `max_action · tanh` for the task's bounds), and the
//!   cascaded residual head `256 → 256 (ReLU) → obs_dim` predicting the whitened state residual
//!   `(s' − s − mean) / std`.
//!
//! The loss (the official `loss`, means): `residual_weight · MSE(Δŝ, Δs_w) + action_weight ·
//! MSE(â, a) + kl · KL(q ‖ N(0, I))`, with `KL = −½ mean(1 + log σ² − μ² − σ²)`; defaults 1, 2,
//! 0.5 as the code's live line. Adam, lr `1e-4`.
//!
//! Stage 1: the residual's whitening over `stat_samples` transitions of `D_r`, then
//! `pretrain_steps` steps at `batch_size`, then the range. Stage 2: every `acr.update_interval`
//! environment steps (the trainer's periodic update, as ACR's), `periodic_steps` steps on the
//! `β`-mix of `D_r` and `D`, then the range again (HyAR recomputes its bounds after every VAE
//! step).
//!
//! The range (HyAR's latent constraint): per latent dimension the `range_percentile`-th and
//! `(100 − range_percentile)`-th percentiles (2 and 98) of `range_samples` sampled encodings
//! `z = μ + σ ε` of `D`'s mix, and the policy's `z ∈ [−1, 1]` maps linearly onto them: in our
//! terms `μ_range = (P_hi + P_lo) / 2`, `σ_range = (P_hi − P_lo) / 2`, `b = 1`.
//!
//! The snapshot's decoder reads the state: `DecoderInput::StateLatent`, `[s_t, c̄] → 256 → 256
//! → act_dim`, squashed into the bounds by the actors as here.
//!
//! # Differences from the official code (each a decision, `docs/cvae.md`'s last section)
//! - Table 2's network: `[s, a]` and `[s, z]` concatenated into two hidden layers, where the code
//!   gates a `(s, e_k)` branch with the action's (or latent's) branch and has a third layer; the
//!   gate exists to mix in the discrete embedding, which CVAE drops.
//! - Latent size `act_dim` (Table 2), where HyAR uses twice the continuous parameters' size.
//! - The residual target is whitened and predicted linearly: HyAR's `tanh(Δŝ)` relies on its
//!   states scaled into `[−1, 1]`; raw MuJoCo residuals are not.
//! - One persistent Adam (the code re-creates its Adam at every step, which makes each step
//!   about `lr · sign(g)`).
//! - Batch 100 (Table 2; the code's VAE uses 64). Pre-training data: `D_r`'s uniform random
//!   actions (HyAR's 5000 random episodes), drawn with replacement.
//! - The periodic update follows ACR's schedule, as issue 38 asks ("updated periodically as ACR
//!   is"), where HyAR takes one step every 10 episodes from episode 1000.
//! - HyAR's representation-shift correction (a sampled latent is re-encoded where the decoder's
//!   residual prediction misses by more than 5× its mean error) is not done here; the trainer's
//!   `acr.relabel` re-encodes sampled transitions unconditionally, with their state.

mod state;

use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::optim::GradientsParams;
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor, TensorData};
use protocol::snapshot::{Activation, DecoderInput, DecoderLayout, Hidden, SnapshotLayout};
use rand::RngCore;
use serde::{Deserialize, Serialize};

use super::adam::FusedAdam;
use super::range::LatentRange;
use super::{
    ChunkSampler, EnvDims, PretrainReport, ReprError, ReprMetrics, Representation, check_batch, check_env,
    check_states, write_range_and_bounds,
};
use crate::batch::ChunkBatch;
use crate::checks::{RangeError, check_range};

/// `log σ`'s clamp (the official `log_std.clamp(-4, 15)`).
const LOG_STD_MIN: f32 = -4.0;
const LOG_STD_MAX: f32 = 15.0;

/// `[cvae]`: the CVAE's hyperparameters (Table 2 and the official code, `docs/cvae.md`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CvaeConfig {
    /// Latent size; `None` means `act_dim` (Table 2).
    pub latent_dim: Option<usize>,
    /// Width of every hidden layer (256).
    pub hidden: usize,
    /// Weight of the KL term (0.5).
    pub kl: f32,
    /// Weight of the action reconstruction term (2.0).
    pub action_weight: f32,
    /// Weight of the state-residual term (1.0).
    pub residual_weight: f32,
    /// Adam's learning rate (1e-4).
    pub lr: f64,
    /// Transitions per step (100, Table 2).
    pub batch_size: usize,
    /// Gradient steps in stage 1 (5000, the official `vae_train(train_step=5000)`).
    pub pretrain_steps: usize,
    /// Gradient steps per periodic update in stage 2 (1, as HyAR's and ACR's).
    pub periodic_steps: usize,
    /// Transitions the residual's whitening is computed over (10000).
    pub stat_samples: usize,
    /// Sampled encodings the range's percentiles are computed over (5000, the official).
    pub range_samples: usize,
    /// The lower percentile of the range (2: the range is `[P2, P98]` per dimension).
    pub range_percentile: f32,
}

impl Default for CvaeConfig {
    fn default() -> Self {
        Self {
            latent_dim: None,
            hidden: 256,
            kl: 0.5,
            action_weight: 2.0,
            residual_weight: 1.0,
            lr: 1e-4,
            batch_size: 100,
            pretrain_steps: 5000,
            periodic_steps: 1,
            stat_samples: 10_000,
            range_samples: 5000,
            range_percentile: 2.0,
        }
    }
}

impl CvaeConfig {
    /// Range-checks every field; errors name the field as `cvae.<name>`.
    pub fn validate(&self) -> Result<(), RangeError> {
        if let Some(d) = self.latent_dim {
            check_range("cvae.latent_dim", d, 1..=4096)?;
        }
        check_range("cvae.hidden", self.hidden, 1..=65536)?;
        check_range("cvae.kl", self.kl, 0.0..=1e3)?;
        check_range("cvae.action_weight", self.action_weight, 0.0..=1e3)?;
        check_range("cvae.residual_weight", self.residual_weight, 0.0..=1e3)?;
        check_range("cvae.lr", self.lr, 1e-12..=1.0)?;
        check_range("cvae.batch_size", self.batch_size, 2..=1_000_000)?;
        check_range("cvae.pretrain_steps", self.pretrain_steps, 0..=100_000_000)?;
        check_range("cvae.periodic_steps", self.periodic_steps, 0..=1_000_000)?;
        check_range("cvae.stat_samples", self.stat_samples, 2..=10_000_000)?;
        check_range("cvae.range_samples", self.range_samples, 2..=10_000_000)?;
        check_range("cvae.range_percentile", self.range_percentile, 0.0..=49.0)?;
        Ok(())
    }
}

/// The encoder, the decoder and its residual head, stepped together by one Adam.
#[derive(Module, Debug)]
pub struct CvaeNets {
    /// `[s, a] → hidden → hidden`.
    pub enc: Vec<Linear>,
    pub mean: Linear,
    pub log_std: Linear,
    /// `[s, z] → hidden → hidden → act_dim`: the snapshot's decoder.
    pub dec: Vec<Linear>,
    /// From the decoder's last hidden layer: `hidden → hidden → obs_dim`.
    pub residual: Vec<Linear>,
}

/// What one forward of the VAE gives (every tensor `[n, ·]`).
pub struct Forward {
    pub mean: Tensor<2>,
    pub log_std: Tensor<2>,
    /// `â` inside the bounds.
    pub action: Tensor<2>,
    /// `Δŝ_w`, the whitened residual.
    pub residual: Tensor<2>,
}

impl CvaeNets {
    fn new(obs: usize, act: usize, latent: usize, hidden: usize, device: &Device) -> Self {
        let lin = |i, o| LinearConfig::new(i, o).init(device);
        Self {
            enc: vec![lin(obs + act, hidden), lin(hidden, hidden)],
            mean: lin(hidden, latent),
            log_std: lin(hidden, latent),
            dec: vec![lin(obs + latent, hidden), lin(hidden, hidden), lin(hidden, act)],
            residual: vec![lin(hidden, hidden), lin(hidden, obs)],
        }
    }

    /// `(μ, log σ)` of `q(z | s, a)`; `log σ` clamped.
    pub fn encode(&self, s: Tensor<2>, a: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        let mut h = Tensor::cat(vec![s, a], 1);
        for layer in &self.enc {
            h = relu(layer.forward(h));
        }
        (self.mean.forward(h.clone()), self.log_std.forward(h).clamp(LOG_STD_MIN, LOG_STD_MAX))
    }

    /// The decoder's last hidden layer and its raw action output, from `[s, z]`.
    fn decode_raw(&self, s: Tensor<2>, z: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        let mut h = Tensor::cat(vec![s, z], 1);
        let last = self.dec.len() - 1;
        for layer in &self.dec[..last] {
            h = relu(layer.forward(h));
        }
        let raw = self.dec[last].forward(h.clone());
        (h, raw)
    }

    fn residual_head(&self, h: Tensor<2>) -> Tensor<2> {
        let mut x = h;
        let last = self.residual.len() - 1;
        for layer in &self.residual[..last] {
            x = relu(layer.forward(x));
        }
        self.residual[last].forward(x)
    }
}

/// Per-dimension mean and standard deviation (unbiased; a zero deviation becomes 1) of
/// `rows: [n, d]`.
fn whitening(rows: &[f32], d: usize) -> (Vec<f32>, Vec<f32>) {
    let n = rows.len() / d;
    let mut mean = vec![0.0f64; d];
    for row in rows.chunks_exact(d) {
        for (m, &v) in mean.iter_mut().zip(row) {
            *m += f64::from(v);
        }
    }
    mean.iter_mut().for_each(|m| *m /= n as f64);
    let mut var = vec![0.0f64; d];
    for row in rows.chunks_exact(d) {
        for ((s, &v), m) in var.iter_mut().zip(row).zip(&mean) {
            *s += (f64::from(v) - m).powi(2);
        }
    }
    let std = var.iter().map(|s| (s / (n.max(2) - 1) as f64).sqrt()).map(|s| if s > 0.0 { s } else { 1.0 });
    (mean.iter().map(|&m| m as f32).collect(), std.map(|s| s as f32).collect())
}

/// HyAR's bounds from sorted values: with `border = ⌊p · n / 100⌋`, the lower bound is the
/// `border`-th smallest value and the upper the `border`-th largest (the official `z_range`:
/// `sorted[border]`, `sorted[−border − 1]`).
pub fn percentile_bounds(sorted: &[f32], p: f32) -> (f32, f32) {
    let n = sorted.len();
    let border = ((p as f64 * n as f64 / 100.0).floor() as usize).min((n - 1) / 2);
    (sorted[border], sorted[n - 1 - border])
}

/// The CVAE representation (see the module docs).
pub struct Cvae {
    cfg: CvaeConfig,
    env: EnvDims,
    latent_dim: usize,
    /// The autodiff device the networks train on.
    device: Device,
    nets: Option<CvaeNets>,
    optim: FusedAdam,
    /// Whitening of `s' − s`.
    residual_norm: (Vec<f32>, Vec<f32>),
    /// `(center, half, 1)` from the percentiles.
    range: LatentRange,
}

impl Cvae {
    /// Fresh networks on `device` (autodiff enabled here), seeded with `seed`. The range is
    /// `(0, 1, 1)` until pre-training computes it.
    pub fn new(cfg: CvaeConfig, env: EnvDims, device: &Device, seed: u64) -> Result<Self, ReprError> {
        cfg.validate()?;
        check_env(&env)?;
        let device = device.clone().autodiff();
        device.seed(seed);
        let latent_dim = cfg.latent_dim.unwrap_or(env.act_dim);
        let nets = CvaeNets::new(env.obs_dim, env.act_dim, latent_dim, cfg.hidden, &device);
        Ok(Self {
            residual_norm: (vec![0.0; env.obs_dim], vec![1.0; env.obs_dim]),
            range: LatentRange::fixed(latent_dim, 1.0),
            optim: FusedAdam::adam(0.9, 0.999, 1e-8),
            cfg,
            env,
            latent_dim,
            device,
            nets: Some(nets),
        })
    }

    pub fn config(&self) -> &CvaeConfig {
        &self.cfg
    }

    pub fn nets(&self) -> &CvaeNets {
        self.nets.as_ref().expect("networks present between steps")
    }

    /// The residual's whitening `(mean, std)`.
    pub fn residual_norm(&self) -> &(Vec<f32>, Vec<f32>) {
        &self.residual_norm
    }

    fn tensor2(&self, data: Vec<f32>, shape: [usize; 2]) -> Tensor<2> {
        Tensor::from_data(TensorData::new(data, shape), &self.device)
    }

    fn row(&self, v: Vec<f32>) -> Tensor<2> {
        let n = v.len();
        self.tensor2(v, [1, n])
    }

    fn bounds_rows(&self) -> (Tensor<2>, Tensor<2>) {
        let (low, high) = (&self.env.act_low, &self.env.act_high);
        let mid = low.iter().zip(high).map(|(l, h)| 0.5 * (h + l)).collect();
        let half = low.iter().zip(high).map(|(l, h)| 0.5 * (h - l)).collect();
        (self.row(mid), self.row(half))
    }

    /// The VAE on `(s, a)` with the noise `eps` (`[n, latent]`): everything the loss reads.
    pub fn forward(&self, nets: &CvaeNets, s: &[f32], a: &[f32], eps: &[f32], n: usize) -> Forward {
        let (obs, act, lat) = (self.env.obs_dim, self.env.act_dim, self.latent_dim);
        let s = self.tensor2(s.to_vec(), [n, obs]);
        let a = self.tensor2(a.to_vec(), [n, act]);
        let (mean, log_std) = nets.encode(s.clone(), a);
        let z = mean.clone() + log_std.clone().exp() * self.tensor2(eps.to_vec(), [n, lat]);
        let (h, raw) = nets.decode_raw(s, z);
        let (mid, half) = self.bounds_rows();
        let action = raw.tanh() * half + mid;
        let residual = nets.residual_head(h);
        Forward { mean, log_std, action, residual }
    }

    /// The loss and its three terms `(total, residual MSE, action MSE, KL)` on a batch of
    /// single-step transitions, with the noise `eps`.
    pub fn loss(&self, nets: &CvaeNets, batch: &ChunkBatch, eps: &[f32]) -> (Tensor<1>, [f32; 4]) {
        let n = batch.n;
        let f = self.forward(nets, &batch.s_t, &batch.chunk, eps, n);
        let target = self.tensor2(self.whitened_residual(batch), [n, self.env.obs_dim]);
        let a = self.tensor2(batch.chunk.clone(), [n, self.env.act_dim]);
        let residual = (f.residual - target).square().mean();
        let action = (f.action - a).square().mean();
        let log_var = f.log_std.clone() * 2.0;
        let kl = (log_var.clone() + 1.0 - f.mean.square() - log_var.exp()).mean() * -0.5;
        let total = residual.clone() * self.cfg.residual_weight + action.clone() * self.cfg.action_weight + kl.clone() * self.cfg.kl;
        let values = [&total, &residual, &action, &kl].map(|t| t.clone().into_scalar::<f32>());
        (total, values)
    }

    /// `(s' − s − mean) / std`, `[n, obs_dim]`.
    fn whitened_residual(&self, batch: &ChunkBatch) -> Vec<f32> {
        let d = self.env.obs_dim;
        let (mean, std) = &self.residual_norm;
        batch.s_tk.iter().zip(&batch.s_t).enumerate().map(|(i, (after, before))| (after - before - mean[i % d]) / std[i % d]).collect()
    }

    fn draw(&self, sampler: &mut ChunkSampler<'_>, n: usize, rng: &mut dyn RngCore) -> Result<ChunkBatch, ReprError> {
        let batch = sampler(n, rng).ok_or(ReprError::Interrupted)?;
        check_batch(&batch, 1, self.env.obs_dim, self.env.act_dim)?;
        if batch.n != n {
            return Err(ReprError::Shape { what: "sampled chunk batch n", expected: n.to_string(), found: batch.n.to_string() });
        }
        Ok(batch)
    }

    fn noise(&self, n: usize, rng: &mut dyn RngCore) -> Vec<f32> {
        (0..n * self.latent_dim).map(|_| protocol::draws::standard_normal_f32(rng)).collect()
    }

    /// One Adam step of the whole VAE on a batch drawn by `sampler`.
    fn step(&mut self, sampler: &mut ChunkSampler<'_>, rng: &mut dyn RngCore) -> Result<ReprMetrics, ReprError> {
        let batch = self.draw(sampler, self.cfg.batch_size, rng)?;
        let eps = self.noise(batch.n, rng);
        Ok(self.train_step(&batch, &eps))
    }

    /// One Adam step of the whole VAE on `batch` (single-step transitions, checked by the
    /// caller) with the noise `eps` (`[n, latent]`): what pre-training and the periodic update
    /// repeat, and what the `acr_update` bench times.
    pub fn train_step(&mut self, batch: &ChunkBatch, eps: &[f32]) -> ReprMetrics {
        let nets = self.nets.take().expect("networks present");
        let (loss, [total, residual, action, _kl]) = self.loss(&nets, batch, eps);
        let grads = GradientsParams::from_grads(loss.backward(), &nets);
        self.nets = Some(self.optim.step(self.cfg.lr, nets, grads));
        ReprMetrics { encoder_loss: Some(total), transition_loss: Some(residual), decoder_loss: Some(action), ..Default::default() }
    }

    /// HyAR's range: the percentiles of `range_samples` sampled encodings per dimension.
    fn update_range(&mut self, sampler: &mut ChunkSampler<'_>, rng: &mut dyn RngCore) -> Result<(), ReprError> {
        let batch = self.draw(sampler, self.cfg.range_samples, rng)?;
        let eps = self.noise(batch.n, rng);
        let z = self.sample_latents(&batch.s_t, &batch.chunk, &eps, batch.n);
        let lat = self.latent_dim;
        let (mut mu, mut sigma) = (Vec::with_capacity(lat), Vec::with_capacity(lat));
        for d in 0..lat {
            let mut col: Vec<f32> = z.iter().skip(d).step_by(lat).copied().collect();
            col.sort_by(f32::total_cmp);
            let (lo, hi) = percentile_bounds(&col, self.cfg.range_percentile);
            mu.push(0.5 * (hi + lo));
            sigma.push((0.5 * (hi - lo)).max(1e-6));
        }
        self.range = LatentRange { mu, sigma, b: 1.0 };
        Ok(())
    }

    /// `z = μ + σ ε` of `q(z | s, a)`, without autodiff.
    fn sample_latents(&self, s: &[f32], a: &[f32], eps: &[f32], n: usize) -> Vec<f32> {
        let (mean, log_std) = self.encode_inner(s, a, n);
        mean.iter().zip(&log_std).zip(eps).map(|((m, l), e)| m + l.exp() * e).collect()
    }

    /// `(μ, log σ)` on the inner (no autodiff) device.
    fn encode_inner(&self, s: &[f32], a: &[f32], n: usize) -> (Vec<f32>, Vec<f32>) {
        let nets = self.nets().valid();
        let device = self.device.clone().inner();
        let t = |v: &[f32], d: usize| Tensor::<2>::from_data(TensorData::new(v.to_vec(), [n, d]), &device);
        let (mean, log_std) = nets.encode(t(s, self.env.obs_dim), t(a, self.env.act_dim));
        let host = |x: Tensor<2>| x.into_data().convert::<f32>().try_into_vec::<f32>().expect("f32 latents");
        (host(mean), host(log_std))
    }
}

impl Representation for Cvae {
    fn name(&self) -> &'static str {
        "cvae"
    }

    /// Single-step: each "chunk" is one action.
    fn k(&self) -> usize {
        1
    }

    fn latent_dim(&self) -> usize {
        self.latent_dim
    }

    fn env(&self) -> &EnvDims {
        &self.env
    }

    /// The encoder's mean `μ(s, a)`: the latent the action is most likely under.
    fn encode(&self, states: &[f32], chunks: &[f32], n: usize) -> Result<Vec<f32>, ReprError> {
        check_states(states, n, self.env.obs_dim)?;
        super::check_len("chunks to encode", chunks.len(), n * self.env.act_dim)?;
        Ok(self.encode_inner(states, chunks, n).0)
    }

    fn decode(&self, states: &[f32], latents: &[f32], n: usize) -> Result<Vec<f32>, ReprError> {
        check_states(states, n, self.env.obs_dim)?;
        super::check_len("latents to decode", latents.len(), n * self.latent_dim)?;
        let nets = self.nets().valid();
        let device = self.device.clone().inner();
        let t = |v: &[f32], d: usize| Tensor::<2>::from_data(TensorData::new(v.to_vec(), [n, d]), &device);
        let (_, raw) = nets.decode_raw(t(states, self.env.obs_dim), t(latents, self.latent_dim));
        let mut out = raw.into_data().convert::<f32>().try_into_vec::<f32>().expect("f32 actions");
        protocol::snapshot::squash_to_bounds(&mut out, &self.env.act_low, &self.env.act_high);
        Ok(out)
    }

    fn range(&self) -> &LatentRange {
        &self.range
    }

    fn pretrain(&mut self, sampler: &mut ChunkSampler<'_>, rng: &mut dyn RngCore) -> Result<PretrainReport, ReprError> {
        let stats = self.draw(sampler, self.cfg.stat_samples, rng)?;
        let deltas: Vec<f32> = stats.s_tk.iter().zip(&stats.s_t).map(|(a, b)| a - b).collect();
        self.residual_norm = whitening(&deltas, self.env.obs_dim);
        let mut trace = Vec::with_capacity(self.cfg.pretrain_steps);
        for _ in 0..self.cfg.pretrain_steps {
            trace.push(self.step(sampler, rng)?);
        }
        self.update_range(sampler, rng)?;
        let n = trace.len().min(100);
        Ok(PretrainReport {
            encoder_steps: self.cfg.pretrain_steps,
            decoder_steps: 0,
            first: mean_metrics(&trace[..n]),
            last: mean_metrics(&trace[trace.len() - n..]),
        })
    }

    fn periodic_update(&mut self, sampler: &mut ChunkSampler<'_>, rng: &mut dyn RngCore) -> Result<ReprMetrics, ReprError> {
        let mut last = ReprMetrics::default();
        for _ in 0..self.cfg.periodic_steps {
            last = self.step(sampler, rng)?;
        }
        self.update_range(sampler, rng)?;
        Ok(last)
    }

    fn learns_online(&self) -> bool {
        true
    }

    fn decoder_layout(&self) -> DecoderLayout {
        let dec = &self.nets().dec;
        let hidden = dec[..dec.len() - 1].iter().map(|l| Hidden::new(l.weight.dims()[1], Activation::Relu)).collect();
        DecoderLayout::Mlp { input: DecoderInput::StateLatent, hidden }
    }

    fn export_into(&self, layout: &SnapshotLayout, snapshot: &mut [f32]) -> Result<(), ReprError> {
        let expected = self.snapshot_layout(&layout.policy);
        if &expected != layout {
            return Err(ReprError::Shape { what: "snapshot layout", expected: format!("{expected:?}"), found: format!("{layout:?}") });
        }
        write_range_and_bounds(layout, snapshot, &self.range, &self.env)?;
        let mut params = Vec::with_capacity(layout.sections().decoder.len());
        super::export::push_mlp(&self.nets().dec, &mut params);
        snapshot[layout.sections().decoder].copy_from_slice(&params);
        Ok(())
    }

    fn extra_tensors(&self) -> Vec<protocol::policy_file::NamedTensor> {
        let nets = self.nets();
        let mut out = Vec::new();
        for (i, l) in nets.enc.iter().enumerate() {
            out.extend(super::export::named_tensors(&format!("encoder.{i}"), l));
        }
        out.extend(super::export::named_tensors("encoder.mean", &nets.mean));
        out.extend(super::export::named_tensors("encoder.log_std", &nets.log_std));
        for (i, l) in nets.residual.iter().enumerate() {
            out.extend(super::export::named_tensors(&format!("residual.{i}"), l));
        }
        out
    }

    fn state_to_bytes(&self) -> Vec<u8> {
        self.write_state()
    }

    fn load_state(&mut self, bytes: &[u8]) -> Result<(), ReprError> {
        self.read_state(bytes)
    }
}

/// The mean of each loss over `steps`.
fn mean_metrics(steps: &[ReprMetrics]) -> ReprMetrics {
    let avg = |f: fn(&ReprMetrics) -> Option<f32>| {
        let v: Vec<f32> = steps.iter().filter_map(f).collect();
        (!v.is_empty()).then(|| v.iter().sum::<f32>() / v.len() as f32)
    };
    ReprMetrics {
        encoder_loss: avg(|m| m.encoder_loss),
        transition_loss: avg(|m| m.transition_loss),
        decoder_loss: avg(|m| m.decoder_loss),
        ..Default::default()
    }
}
