//! PGRA, the paper's "inverse prediction" baseline (appendix B.2.2, Table 5; Chandak,
//! Theocharous, Kostas, Jordan, Thomas, ICML 2019, "Learning action representations for
//! reinforcement learning"): the action's representation is what an inverse-dynamics model
//! infers from the change of state it caused, and a decoder maps a representation back to the
//! action. Single-step (`k = 1`).
//!
//! The networks (the paper's appendix and Table 5): the encoder `g: [s_t, s_{t+k}] → 256 → 256 →
//! 256 → z` (three hidden ReLU layers, input `2 · obs_dim`), latent size `act_dim`; the decoder
//! `f: z → 256 → 256 → a` (two hidden ReLU layers), the action squashed into the bounds (`mid +
//! half · tanh`). The loss: `MSE(f(g(s_t, s_{t+k})), a)`. Adam, lr `1e-4`, batch 100.
//!
//! # Decisions where the paper and Table 5 are silent (each written down here)
//! - `k = 1`: PGRA's representation is of one action (Chandak et al.'s `(s_t, s_{t+1})`); the
//!   paper counts it among the single-step spaces its chunks are compared against (RQ2).
//! - The decoder reads the latent only, as Chandak et al.'s `f(e)`, so the actors need no next
//!   state at acting time: the policy outputs `z`, `f` decodes it (`DecoderInput::Latent`). The
//!   encoder, which needs `s_{t+k}`, is used on stored transitions only: in training, in the
//!   range, and when the trainer encodes stored chunks ([`Representation::encode_transitions`]).
//!   [`Representation::encode`], which has no next state, is refused by name.
//! - The range is HyAR's latent constraint (per-dimension 2nd and 98th percentiles of the
//!   encodings of `range_samples` transitions of the update's sampler, recomputed after every
//!   update), as the CVAE's: Chandak et al. leave the embedding unbounded, and a TD3 policy needs
//!   a box. The policy's `[−1, 1]` maps linearly onto it (`b = 1`).
//! - Trained as every baseline here: stage 1 on `D_r`'s uniform random actions
//!   (`pretrain_steps`), then the periodic update on ACR's schedule (`periodic_steps` per
//!   `acr.update_interval`), where Chandak et al. first train the representation on a random
//!   policy's data and then keep updating it beside the policy.
//! - The critic and the noise are the project's TD3 over the latent (`Q(s, z)`), as for the other
//!   latent representations, where Chandak et al. use an actor-critic policy gradient.

use burn::module::Module;
use burn::nn::Linear;
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor};
use protocol::snapshot::{DecoderInput, DecoderLayout, SnapshotLayout};
use rand::RngCore;
use serde::{Deserialize, Serialize};

use super::adam::FusedAdam;
use super::range::LatentRange;
use super::small::{self, forward, rows, squash, stack};
use super::{
    ChunkSampler, EnvDims, PretrainReport, ReprError, ReprMetrics, Representation, check_env, check_len,
    check_states,
};
use crate::batch::ChunkBatch;
use crate::checks::{RangeError, check_range};
use crate::frame::Kind;

/// `[pgra]`: PGRA's hyperparameters (Table 5).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PgraConfig {
    /// Latent size; `None` means `act_dim` (Table 5).
    pub latent_dim: Option<usize>,
    /// Width of every hidden layer (256).
    pub hidden: usize,
    /// The encoder's hidden layers (3).
    pub encoder_layers: usize,
    /// The decoder's hidden layers (2).
    pub decoder_layers: usize,
    /// Adam's learning rate (1e-4).
    pub lr: f64,
    /// Transitions per step (100).
    pub batch_size: usize,
    /// Gradient steps in stage 1 (10000, as ACR's `T_E`).
    pub pretrain_steps: usize,
    /// Gradient steps per periodic update in stage 2 (1; 0 keeps it frozen after stage 1).
    pub periodic_steps: usize,
    /// Transitions the range's percentiles are computed over (5000, as the CVAE's).
    pub range_samples: usize,
    /// The lower percentile of the range (2: `[P2, P98]` per dimension).
    pub range_percentile: f32,
}

impl Default for PgraConfig {
    fn default() -> Self {
        Self {
            latent_dim: None,
            hidden: 256,
            encoder_layers: 3,
            decoder_layers: 2,
            lr: 1e-4,
            batch_size: 100,
            pretrain_steps: 10_000,
            periodic_steps: 1,
            range_samples: 5000,
            range_percentile: 2.0,
        }
    }
}

impl PgraConfig {
    pub fn validate(&self) -> Result<(), RangeError> {
        if let Some(d) = self.latent_dim {
            check_range("pgra.latent_dim", d, 1..=4096)?;
        }
        check_range("pgra.hidden", self.hidden, 1..=65536)?;
        check_range("pgra.encoder_layers", self.encoder_layers, 1..=16)?;
        check_range("pgra.decoder_layers", self.decoder_layers, 1..=16)?;
        check_range("pgra.lr", self.lr, 1e-12..=1.0)?;
        check_range("pgra.batch_size", self.batch_size, 2..=1_000_000)?;
        check_range("pgra.pretrain_steps", self.pretrain_steps, 0..=100_000_000)?;
        check_range("pgra.periodic_steps", self.periodic_steps, 0..=1_000_000)?;
        check_range("pgra.range_samples", self.range_samples, 2..=10_000_000)?;
        check_range("pgra.range_percentile", self.range_percentile, 0.0..=49.0)?;
        Ok(())
    }
}

const STATE_KIND: Kind = Kind {
    magic: *b"PGRAREPR",
    version: 1,
    name: "a PGRA representation state",
    old_version_hint: " (it was written by an older build: start a new run)",
};

/// The inverse-dynamics encoder `g` and the decoder `f`, stepped together by one Adam.
#[derive(Module, Debug)]
pub struct PgraNets {
    /// `[s_t, s_{t+k}]` → `z`.
    pub enc: Vec<Linear>,
    /// `z` → the action (before the squashing): the snapshot's decoder.
    pub dec: Vec<Linear>,
}

/// The PGRA representation (see the module docs).
pub struct Pgra {
    cfg: PgraConfig,
    env: EnvDims,
    latent_dim: usize,
    /// The autodiff device the networks train on.
    device: Device,
    nets: Option<PgraNets>,
    optim: FusedAdam,
    range: LatentRange,
}

impl Pgra {
    /// Fresh networks on `device` (autodiff enabled here), seeded with `seed`; the range is
    /// `(0, 1, 1)` until pre-training computes it.
    pub fn new(cfg: PgraConfig, env: EnvDims, device: &Device, seed: u64) -> Result<Self, ReprError> {
        cfg.validate()?;
        check_env(&env)?;
        let device = device.clone().autodiff();
        device.seed(seed);
        let latent_dim = cfg.latent_dim.unwrap_or(env.act_dim);
        let dims = |input: usize, layers: usize, output: usize| {
            let mut d = vec![input];
            d.extend(std::iter::repeat_n(cfg.hidden, layers));
            d.push(output);
            d
        };
        let nets = PgraNets {
            enc: stack(&dims(2 * env.obs_dim, cfg.encoder_layers, latent_dim), &device),
            dec: stack(&dims(latent_dim, cfg.decoder_layers, env.act_dim), &device),
        };
        Ok(Self { range: LatentRange::fixed(latent_dim, 1.0), optim: FusedAdam::adam(0.9, 0.999, 1e-8), cfg, env, latent_dim, device, nets: Some(nets) })
    }

    pub fn config(&self) -> &PgraConfig {
        &self.cfg
    }

    pub fn nets(&self) -> &PgraNets {
        self.nets.as_ref().expect("networks present between steps")
    }

    /// `g(s_t, s_{t+k})` on `device`.
    fn encoder(&self, nets: &PgraNets, device: &Device, s: &[f32], s_next: &[f32], n: usize) -> Tensor<2> {
        let d = self.env.obs_dim;
        forward(&nets.enc, Tensor::cat(vec![rows(device, s, n, d), rows(device, s_next, n, d)], 1))
    }

    /// The loss `MSE(f(g(s_t, s_{t+k})), a)` on a batch of single-step transitions.
    pub fn loss(&self, nets: &PgraNets, batch: &ChunkBatch) -> Tensor<1> {
        let n = batch.n;
        let z = self.encoder(nets, &self.device, &batch.s_t, &batch.s_tk, n);
        let a_hat = squash(forward(&nets.dec, z), &self.env, &self.device);
        (a_hat - rows(&self.device, &batch.chunk, n, self.env.act_dim)).square().mean()
    }

    /// One Adam step on `batch` (single-step transitions, checked by the caller): what
    /// pre-training and the periodic update repeat, and what the `acr_update` bench times.
    pub fn train_step(&mut self, batch: &ChunkBatch) -> ReprMetrics {
        let nets = self.nets.take().expect("networks present");
        let loss = self.loss(&nets, batch);
        let value = loss.clone().into_scalar::<f32>();
        let grads = GradientsParams::from_grads(loss.backward(), &nets);
        self.nets = Some(self.optim.step(self.cfg.lr, nets, grads));
        ReprMetrics { decoder_loss: Some(value), ..Default::default() }
    }

    fn draw(&self, sampler: &mut ChunkSampler<'_>, n: usize, rng: &mut dyn RngCore) -> Result<ChunkBatch, ReprError> {
        super::draw(sampler, n, 1, &self.env, rng)
    }

    fn step(&mut self, sampler: &mut ChunkSampler<'_>, rng: &mut dyn RngCore) -> Result<ReprMetrics, ReprError> {
        let batch = self.draw(sampler, self.cfg.batch_size, rng)?;
        Ok(self.train_step(&batch))
    }

    /// HyAR's percentile range over the encodings of `range_samples` sampled transitions.
    fn update_range(&mut self, sampler: &mut ChunkSampler<'_>, rng: &mut dyn RngCore) -> Result<(), ReprError> {
        let batch = self.draw(sampler, self.cfg.range_samples, rng)?;
        let z = self.encode_inner(&batch.s_t, &batch.s_tk, batch.n);
        self.range = LatentRange::from_percentiles(&z, self.latent_dim, self.cfg.range_percentile);
        Ok(())
    }

    /// `g(s_t, s_{t+k})` without autodiff.
    fn encode_inner(&self, s: &[f32], s_next: &[f32], n: usize) -> Vec<f32> {
        let device = self.device.clone().inner();
        small::host(self.encoder(&self.nets().valid(), &device, s, s_next, n))
    }
}

impl Representation for Pgra {
    fn name(&self) -> &'static str {
        "pgra"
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

    /// Refused: PGRA encodes transitions, not actions ([`ReprError::NeedsNextState`]).
    fn encode(&self, states: &[f32], _chunks: &[f32], n: usize) -> Result<Vec<f32>, ReprError> {
        check_states(states, n, self.env.obs_dim)?;
        Err(ReprError::NeedsNextState { method: "PGRA" })
    }

    /// `g(s_t, s_{t+k})`; the chunk is checked and not read.
    fn encode_transitions(&self, states: &[f32], chunks: &[f32], next_states: &[f32], n: usize) -> Result<Vec<f32>, ReprError> {
        check_states(states, n, self.env.obs_dim)?;
        check_len("next states (each chunk's last state)", next_states.len(), n * self.env.obs_dim)?;
        check_len("chunks to encode", chunks.len(), n * self.env.act_dim)?;
        Ok(self.encode_inner(states, next_states, n))
    }

    /// `f(z)`; the states are checked and not read.
    fn decode(&self, states: &[f32], latents: &[f32], n: usize) -> Result<Vec<f32>, ReprError> {
        check_states(states, n, self.env.obs_dim)?;
        check_len("latents to decode", latents.len(), n * self.latent_dim)?;
        let device = self.device.clone().inner();
        let raw = forward(&self.nets().valid().dec, rows(&device, latents, n, self.latent_dim));
        let mut out = small::host(raw);
        protocol::snapshot::squash_to_bounds(&mut out, &self.env.act_low, &self.env.act_high);
        Ok(out)
    }

    fn range(&self) -> &LatentRange {
        &self.range
    }

    fn pretrain(&mut self, sampler: &mut ChunkSampler<'_>, rng: &mut dyn RngCore) -> Result<PretrainReport, ReprError> {
        let mut trace = Vec::with_capacity(self.cfg.pretrain_steps);
        for _ in 0..self.cfg.pretrain_steps {
            trace.push(self.step(sampler, rng)?);
        }
        self.update_range(sampler, rng)?;
        let n = trace.len().min(100);
        let mean = |steps: &[ReprMetrics]| {
            let v: Vec<f32> = steps.iter().filter_map(|m| m.decoder_loss).collect();
            ReprMetrics { decoder_loss: (!v.is_empty()).then(|| v.iter().sum::<f32>() / v.len() as f32), ..Default::default() }
        };
        Ok(PretrainReport { encoder_steps: self.cfg.pretrain_steps, decoder_steps: 0, first: mean(&trace[..n]), last: mean(&trace[trace.len() - n..]) })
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
        super::relu_decoder_layout(&self.nets().dec, DecoderInput::Latent)
    }

    fn export_into(&self, layout: &SnapshotLayout, snapshot: &mut [f32]) -> Result<(), ReprError> {
        super::export_with_decoder(self, &self.nets().dec, layout, snapshot)
    }

    fn extra_tensors(&self) -> Vec<protocol::policy_file::NamedTensor> {
        let mut out = Vec::new();
        for (i, l) in self.nets().enc.iter().enumerate() {
            out.extend(super::export::named_tensors(&format!("encoder.{i}"), l));
        }
        out
    }

    fn state_to_bytes(&self) -> Vec<u8> {
        small::write_state(&STATE_KIND, &self.cfg, &self.env, &self.range, self.nets(), &self.optim)
    }

    fn load_state(&mut self, bytes: &[u8]) -> Result<(), ReprError> {
        self.range = small::read_state(bytes, &STATE_KIND, "PGRA", &self.cfg, &self.env, self.latent_dim, &mut self.nets, &mut self.optim)?;
        Ok(())
    }
}
