//! MERLION, the paper's "bisimulation" baseline (appendix B.2.2, Table 6; Gu et al., "Learning
//! pseudometric-based action representations for offline reinforcement learning", ICML 2022):
//! the bisimulation metric between single actions, implemented, as the paper did, for continuous
//! actions online. Single-step (`k = 1`).
//!
//! The networks (Table 6): the action encoder `E: [s, a] → 256 → 256 → z` (ReLU), latent size
//! `act_dim`; the transition model `P̂: [s, z] → 256 → LayerNorm → ReLU → s'` and the reward model
//! `R̂: [s, z] → 256 → 256 → r` (ACR's `models.rs`, which takes its `P̂` from MERLION); and an
//! action decoder `D: [s, z] → 256 → 256 → a` (ReLU), squashed into the bounds, the snapshot's
//! decoder (it reads the state, `DecoderInput::StateLatent`). Adam, lr `1e-4` for all three,
//! batch 100.
//!
//! The losses are ACR's Eq. 2–4 at `k = 1` with the state in the encoder. For a batch of
//! transitions `(s_i, a_i, r_i, s'_i)` and a second action `a_j` of another row (a random
//! derangement of the batch), both encoded at the same state, `z_i = E(s_i, a_i)`, `z_j =
//! E(s_i, a_j)`:
//! - the metric (Eq. 3), a constant target: `d̂ = |r_i − R̂(s_i, z_j)| + γ ‖P̂(s_i, z_i) −
//!   P̂(s_i, z_j)‖₂` (the `W_2` of two point masses);
//! - the encoder (Eq. 2): `(‖z_i − z_j‖₁ − d̂)²`;
//! - the models, on stop-gradient latents: `‖P̂(s_i, sg z_i) − s'_i‖² + (R̂(s_i, sg z_i) − r_i)²`;
//! - the decoder (Eq. 4), the encoder frozen: `‖E(s, D(s, c̄)) − c̄‖² + λ ‖D(s, c̄)‖²`, `c̄ =
//!   E(s, a)`.
//!
//! Stage 1: `pretrain_encoder_steps` steps of the encoder and models, then
//! `pretrain_decoder_steps` of the decoder, then the range; the periodic update takes
//! `periodic_steps` of each, then the range again.
//!
//! # Decisions where the paper and Table 6 are silent (each written down here)
//! - `k = 1`, although Table 6 lists "multi-step action length 4": the text calls MERLION's
//!   metric one "between single-step actions", and the RQ2 discussion sets the single-step
//!   spaces against ACR's and DynE's chunks. The table's line reads as DynE's carried over.
//! - No `tanh` on `R̂`'s output (Table 6 has one): rewards here are not bounded by 1 (the mazes
//!   reward exactly 1, the arms' per-step rewards reach below −1), and a `tanh` head cannot
//!   reach them; ACR's `R̂` drops it for the same reason.
//! - The decoder: MERLION picks among a finite action set, so it has none; Table 6 names an
//!   "action decoder optimizer" without its network. This one is ACR's one-sided inverse (Eq. 4)
//!   with the state, so that MERLION differs from ACR in what the paper's RQ2 is about (single
//!   actions at a state against chunks, an MLP against the Transformer), not in how a latent is
//!   decoded.
//! - The range is HyAR's percentile constraint over `range_samples` encodings (as the CVAE's and
//!   PGRA's), not ACR's adaptive range, which is ACR's own (its RQ3 ablation).
//! - Adam (Table 6's "VAE optimizer Adam") for the encoder, where ACR's is AdamW.

use burn::module::Module;
use burn::nn::Linear;
use burn::optim::GradientsParams;
use burn::tensor::{Device, Int, Tensor, TensorData};
use protocol::snapshot::{DecoderInput, DecoderLayout, SnapshotLayout};
use rand::RngCore;
use serde::{Deserialize, Serialize};

use super::adam::FusedAdam;
use super::models::BisimModels;
use super::range::LatentRange;
use super::small::{self, forward, rows, squash, stack};
use super::{
    ChunkSampler, EnvDims, PretrainReport, ReprError, ReprMetrics, Representation, check_env, check_len,
    check_states,
};
use crate::batch::ChunkBatch;
use crate::checks::{RangeError, check_range};
use crate::frame::Kind;

/// `[merlion]`: MERLION's hyperparameters (Table 6).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MerlionConfig {
    /// Latent size; `None` means `act_dim` (Table 6).
    pub latent_dim: Option<usize>,
    /// Width of every hidden layer: the encoder's two, `P̂`'s, `R̂`'s two, the decoder's two (256).
    pub hidden: usize,
    /// Adam's learning rate, for the encoder, the models and the decoder (1e-4).
    pub lr: f64,
    /// Discount `γ` of the metric (0.99).
    pub gamma: f32,
    /// `λ` of the decoder's minimum-norm term (1e-4, ACR's).
    pub lambda: f32,
    /// Transitions per step (100).
    pub batch_size: usize,
    /// Encoder and model steps in stage 1 (10000, as ACR's `T_E`).
    pub pretrain_encoder_steps: usize,
    /// Decoder steps in stage 1 (10000, as ACR's `T_D`).
    pub pretrain_decoder_steps: usize,
    /// Steps of each per periodic update in stage 2 (1; 0 keeps it frozen after stage 1).
    pub periodic_steps: usize,
    /// Transitions the range's percentiles are computed over (5000).
    pub range_samples: usize,
    /// The lower percentile of the range (2: `[P2, P98]` per dimension).
    pub range_percentile: f32,
}

impl Default for MerlionConfig {
    fn default() -> Self {
        Self {
            latent_dim: None,
            hidden: 256,
            lr: 1e-4,
            gamma: 0.99,
            lambda: 1e-4,
            batch_size: 100,
            pretrain_encoder_steps: 10_000,
            pretrain_decoder_steps: 10_000,
            periodic_steps: 1,
            range_samples: 5000,
            range_percentile: 2.0,
        }
    }
}

impl MerlionConfig {
    pub fn validate(&self) -> Result<(), RangeError> {
        if let Some(d) = self.latent_dim {
            check_range("merlion.latent_dim", d, 1..=4096)?;
        }
        check_range("merlion.hidden", self.hidden, 1..=65536)?;
        check_range("merlion.lr", self.lr, 1e-12..=1.0)?;
        check_range("merlion.gamma", self.gamma, 0.0..=1.0)?;
        check_range("merlion.lambda", self.lambda, 0.0..=1e3)?;
        check_range("merlion.batch_size", self.batch_size, 2..=1_000_000)?;
        check_range("merlion.pretrain_encoder_steps", self.pretrain_encoder_steps, 0..=100_000_000)?;
        check_range("merlion.pretrain_decoder_steps", self.pretrain_decoder_steps, 0..=100_000_000)?;
        check_range("merlion.periodic_steps", self.periodic_steps, 0..=1_000_000)?;
        check_range("merlion.range_samples", self.range_samples, 2..=10_000_000)?;
        check_range("merlion.range_percentile", self.range_percentile, 0.0..=49.0)?;
        Ok(())
    }
}

const STATE_KIND: Kind = Kind {
    magic: *b"MERLIONR",
    version: 1,
    name: "a MERLION representation state",
    old_version_hint: " (it was written by an older build: start a new run)",
};

/// The encoder, the models and the decoder; one Adam steps each part on its own loss.
#[derive(Module, Debug)]
pub struct MerlionNets {
    /// `[s, a]` → `z`.
    pub enc: Vec<Linear>,
    pub models: BisimModels,
    /// `[s, z]` → the action (before the squashing): the snapshot's decoder.
    pub dec: Vec<Linear>,
}

/// The terms of one encoder-and-models step (means over the batch).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EncoderTerms {
    /// Eq. 2.
    pub encoder: f32,
    pub transition: f32,
    pub reward: f32,
    /// The mean of `d̂`.
    pub mean_d_hat: f32,
}

/// The MERLION representation (see the module docs).
pub struct Merlion {
    cfg: MerlionConfig,
    env: EnvDims,
    latent_dim: usize,
    device: Device,
    nets: Option<MerlionNets>,
    optim: FusedAdam,
    range: LatentRange,
}

impl Merlion {
    /// Fresh networks on `device` (autodiff enabled here), seeded with `seed`; the range is
    /// `(0, 1, 1)` until pre-training computes it.
    pub fn new(cfg: MerlionConfig, env: EnvDims, device: &Device, seed: u64) -> Result<Self, ReprError> {
        cfg.validate()?;
        check_env(&env)?;
        let device = device.clone().autodiff();
        device.seed(seed);
        let (obs, act, h) = (env.obs_dim, env.act_dim, cfg.hidden);
        let latent_dim = cfg.latent_dim.unwrap_or(act);
        let nets = MerlionNets {
            enc: stack(&[obs + act, h, h, latent_dim], &device),
            models: BisimModels::new(obs, latent_dim, h, &device),
            dec: stack(&[obs + latent_dim, h, h, act], &device),
        };
        Ok(Self { range: LatentRange::fixed(latent_dim, 1.0), optim: FusedAdam::adam(0.9, 0.999, 1e-8), cfg, env, latent_dim, device, nets: Some(nets) })
    }

    pub fn config(&self) -> &MerlionConfig {
        &self.cfg
    }

    pub fn nets(&self) -> &MerlionNets {
        self.nets.as_ref().expect("networks present between steps")
    }

    fn encoder(&self, nets: &MerlionNets, s: Tensor<2>, a: Tensor<2>) -> Tensor<2> {
        forward(&nets.enc, Tensor::cat(vec![s, a], 1))
    }

    fn decoder(&self, nets: &MerlionNets, s: Tensor<2>, z: Tensor<2>, device: &Device) -> Tensor<2> {
        squash(forward(&nets.dec, Tensor::cat(vec![s, z], 1)), &self.env, device)
    }

    /// The encoder's and models' loss on `batch` with row `i`'s second action `a_{pair[i]}` (see
    /// the module docs), and its terms.
    pub fn encoder_loss(&self, nets: &MerlionNets, batch: &ChunkBatch, pair: &[usize]) -> (Tensor<1>, EncoderTerms) {
        let (n, obs, act) = (batch.n, self.env.obs_dim, self.env.act_dim);
        let dev = &self.device;
        let s = rows(dev, &batch.s_t, n, obs);
        let a_i = rows(dev, &batch.chunk, n, act);
        let idx = Tensor::<1, Int>::from_data(TensorData::new(pair.iter().map(|&j| j as i64).collect::<Vec<_>>(), [n]), dev);
        let a_j = a_i.clone().select(0, idx);
        // One encoder pass over both actions at the same states.
        let both = self.encoder(nets, Tensor::cat(vec![s.clone(), s.clone()], 0), Tensor::cat(vec![a_i, a_j], 0));
        let (z_i, z_j) = (both.clone().narrow(0, 0, n), both.narrow(0, n, n));
        let s_zi = Tensor::cat(vec![s.clone(), z_i.clone().detach()], 1);
        let p_i = nets.models.transition.forward(s_zi.clone());
        let r_i = nets.models.reward.forward(s_zi);
        let reward = rows(dev, &batch.reward_sum, n, 1);
        let transition = (p_i.clone() - rows(dev, &batch.s_tk, n, obs)).square().sum_dim(1).mean();
        let reward_loss = (r_i - reward.clone()).square().mean();
        // Eq. 3, off the tape: the models' inference copy on the detached latents.
        let plain = nets.models.valid();
        let s_zj = Tensor::cat(vec![s.inner(), z_j.clone().detach().inner()], 1);
        let p_j = plain.transition.forward(s_zj.clone());
        let r_j = plain.reward.forward(s_zj);
        let w2 = (p_i.detach().inner() - p_j).square().sum_dim(1).sqrt();
        let d_hat = (reward.inner() - r_j).abs() + w2 * self.cfg.gamma; // [n, 1]
        let mean_d_hat = d_hat.clone().mean().into_scalar::<f32>();
        let l1 = (z_i - z_j).abs().sum_dim(1); // [n, 1]
        let encoder = (l1 - d_hat.autodiff()).square().mean();
        let terms = EncoderTerms {
            encoder: encoder.clone().into_scalar::<f32>(),
            transition: transition.clone().into_scalar::<f32>(),
            reward: reward_loss.clone().into_scalar::<f32>(),
            mean_d_hat,
        };
        (encoder + transition + reward_loss, terms)
    }

    /// The decoder's loss (Eq. 4 with the state) on `(s, a)`: `c̄ = E(s, a)` detached, the
    /// encoder's gradient discarded by the caller.
    pub fn decoder_loss(&self, nets: &MerlionNets, s: &[f32], a: &[f32], n: usize) -> Tensor<1> {
        let dev = &self.device;
        let s = rows(dev, s, n, self.env.obs_dim);
        let target = self.encoder(nets, s.clone(), rows(dev, a, n, self.env.act_dim)).detach();
        let decoded = self.decoder(nets, s.clone(), target.clone(), dev);
        let re_encoded = self.encoder(nets, s, decoded.clone());
        let inverse = (re_encoded - target).square().sum_dim(1).mean();
        let norm = decoded.square().sum_dim(1).mean();
        inverse + norm * self.cfg.lambda
    }

    /// One step of the encoder and the models on `batch` with the pairing `pair` (checked by the
    /// caller): what pre-training and the periodic update repeat, and what the bench times.
    pub fn encoder_step(&mut self, batch: &ChunkBatch, pair: &[usize]) -> EncoderTerms {
        let nets = self.nets.take().expect("networks present");
        let (loss, terms) = self.encoder_loss(&nets, batch, pair);
        // The decoder is not on this loss's tape: the gradients are the encoder's and models'.
        let grads = GradientsParams::from_grads(loss.backward(), &nets);
        self.nets = Some(self.optim.step(self.cfg.lr, nets, grads));
        terms
    }

    /// One step of the decoder on `batch`, the encoder frozen.
    pub fn decoder_step(&mut self, batch: &ChunkBatch) -> f32 {
        let nets = self.nets.take().expect("networks present");
        let loss = self.decoder_loss(&nets, &batch.s_t, &batch.chunk, batch.n);
        let value = loss.clone().into_scalar::<f32>();
        let grads = GradientsParams::from_grads(loss.backward(), &nets.dec);
        self.nets = Some(self.optim.step(self.cfg.lr, nets, grads));
        value
    }

    fn draw(&self, sampler: &mut ChunkSampler<'_>, n: usize, rng: &mut dyn RngCore) -> Result<ChunkBatch, ReprError> {
        super::draw(sampler, n, 1, &self.env, rng)
    }

    fn encoder_round(&mut self, sampler: &mut ChunkSampler<'_>, rng: &mut dyn RngCore) -> Result<EncoderTerms, ReprError> {
        let batch = self.draw(sampler, self.cfg.batch_size, rng)?;
        let pair = derangement(batch.n, rng);
        Ok(self.encoder_step(&batch, &pair))
    }

    fn decoder_round(&mut self, sampler: &mut ChunkSampler<'_>, rng: &mut dyn RngCore) -> Result<f32, ReprError> {
        let batch = self.draw(sampler, self.cfg.batch_size, rng)?;
        Ok(self.decoder_step(&batch))
    }

    fn update_range(&mut self, sampler: &mut ChunkSampler<'_>, rng: &mut dyn RngCore) -> Result<(), ReprError> {
        let batch = self.draw(sampler, self.cfg.range_samples, rng)?;
        let z = self.encode_inner(&batch.s_t, &batch.chunk, batch.n);
        self.range = LatentRange::from_percentiles(&z, self.latent_dim, self.cfg.range_percentile);
        Ok(())
    }

    fn encode_inner(&self, s: &[f32], a: &[f32], n: usize) -> Vec<f32> {
        let device = self.device.clone().inner();
        let nets = self.nets().valid();
        small::host(self.encoder(&nets, rows(&device, s, n, self.env.obs_dim), rows(&device, a, n, self.env.act_dim)))
    }
}

/// A random derangement of `0..n` (`n ≥ 2`): a uniform random shift of a random permutation,
/// so that no row is paired with itself.
pub fn derangement(n: usize, rng: &mut dyn RngCore) -> Vec<usize> {
    let mut order: Vec<usize> = (0..n).collect();
    for i in (1..n).rev() {
        order.swap(i, (rng.next_u64() % (i as u64 + 1)) as usize);
    }
    let shift = 1 + (rng.next_u64() % (n as u64 - 1)) as usize;
    let mut pair = vec![0; n];
    for (pos, &row) in order.iter().enumerate() {
        pair[row] = order[(pos + shift) % n];
    }
    pair
}

impl Representation for Merlion {
    fn name(&self) -> &'static str {
        "merlion"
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

    /// `E(s, a)`.
    fn encode(&self, states: &[f32], chunks: &[f32], n: usize) -> Result<Vec<f32>, ReprError> {
        check_states(states, n, self.env.obs_dim)?;
        check_len("chunks to encode", chunks.len(), n * self.env.act_dim)?;
        Ok(self.encode_inner(states, chunks, n))
    }

    fn decode(&self, states: &[f32], latents: &[f32], n: usize) -> Result<Vec<f32>, ReprError> {
        check_states(states, n, self.env.obs_dim)?;
        check_len("latents to decode", latents.len(), n * self.latent_dim)?;
        let device = self.device.clone().inner();
        let x = Tensor::cat(vec![rows(&device, states, n, self.env.obs_dim), rows(&device, latents, n, self.latent_dim)], 1);
        let mut out = small::host(forward(&self.nets().valid().dec, x));
        protocol::snapshot::squash_to_bounds(&mut out, &self.env.act_low, &self.env.act_high);
        Ok(out)
    }

    fn range(&self) -> &LatentRange {
        &self.range
    }

    fn pretrain(&mut self, sampler: &mut ChunkSampler<'_>, rng: &mut dyn RngCore) -> Result<PretrainReport, ReprError> {
        let (te, td) = (self.cfg.pretrain_encoder_steps, self.cfg.pretrain_decoder_steps);
        let mut enc = Vec::with_capacity(te);
        for _ in 0..te {
            enc.push(self.encoder_round(sampler, rng)?);
        }
        let mut dec = Vec::with_capacity(td);
        for _ in 0..td {
            dec.push(self.decoder_round(sampler, rng)?);
        }
        self.update_range(sampler, rng)?;
        let summary = |e: &[EncoderTerms], d: &[f32]| {
            let avg = |v: Vec<f32>| (!v.is_empty()).then(|| v.iter().sum::<f32>() / v.len() as f32);
            ReprMetrics {
                encoder_loss: avg(e.iter().map(|t| t.encoder).collect()),
                transition_loss: avg(e.iter().map(|t| t.transition).collect()),
                reward_loss: avg(e.iter().map(|t| t.reward).collect()),
                decoder_loss: avg(d.to_vec()),
                mean_d_hat: avg(e.iter().map(|t| t.mean_d_hat).collect()),
            }
        };
        let (ne, nd) = (enc.len().min(100), dec.len().min(100));
        Ok(PretrainReport {
            encoder_steps: te,
            decoder_steps: td,
            first: summary(&enc[..ne], &dec[..nd]),
            last: summary(&enc[enc.len() - ne..], &dec[dec.len() - nd..]),
        })
    }

    fn periodic_update(&mut self, sampler: &mut ChunkSampler<'_>, rng: &mut dyn RngCore) -> Result<ReprMetrics, ReprError> {
        let mut last = ReprMetrics::default();
        for _ in 0..self.cfg.periodic_steps {
            let t = self.encoder_round(sampler, rng)?;
            let d = self.decoder_round(sampler, rng)?;
            last = ReprMetrics { encoder_loss: Some(t.encoder), transition_loss: Some(t.transition), reward_loss: Some(t.reward), decoder_loss: Some(d), mean_d_hat: Some(t.mean_d_hat) };
        }
        self.update_range(sampler, rng)?;
        Ok(last)
    }

    fn learns_online(&self) -> bool {
        true
    }

    fn decoder_layout(&self) -> DecoderLayout {
        super::relu_decoder_layout(&self.nets().dec, DecoderInput::StateLatent)
    }

    fn export_into(&self, layout: &SnapshotLayout, snapshot: &mut [f32]) -> Result<(), ReprError> {
        super::export_with_decoder(self, &self.nets().dec, layout, snapshot)
    }

    fn extra_tensors(&self) -> Vec<protocol::policy_file::NamedTensor> {
        let nets = self.nets();
        let mut out = Vec::new();
        for (i, l) in nets.enc.iter().enumerate() {
            out.extend(super::export::named_tensors(&format!("encoder.{i}"), l));
        }
        out.extend(super::export::named_tensors("models", &nets.models));
        out
    }

    fn state_to_bytes(&self) -> Vec<u8> {
        small::write_state(&STATE_KIND, &self.cfg, &self.env, &self.range, self.nets(), &self.optim)
    }

    fn load_state(&mut self, bytes: &[u8]) -> Result<(), ReprError> {
        self.range = small::read_state(bytes, &STATE_KIND, "MERLION", &self.cfg, &self.env, self.latent_dim, &mut self.nets, &mut self.optim)?;
        Ok(())
    }
}
