//! The state-conditioned VAE over single actions that the CVAE (`repr::cvae`, HyAR's), PLAS
//! (`repr::plas`) and LASER (`repr::laser`) baselines are made of: one engine, each method a
//! config section and a [`VaeSpec`] that says its sizes, loss weights, state head and range
//! rule.
//!
//! - The encoder `q(z | s, a)`: `[s, a]` through the hidden ReLU layers, heads `μ` and `log σ`
//!   (clamped to `[−4, 15]`, both official codes' clamp), `z = μ + σ ε`.
//! - The decoder `[s, z]` through the hidden ReLU layers to the action, squashed into the bounds
//!   (`mid + half · tanh`, the official `max_action · tanh`): the snapshot's decoder, which reads
//!   the state (`DecoderInput::StateLatent`). A [`StateHead`] predicts the whitened state
//!   residual `(s' − s − mean) / std`: CVAE's cascade from the decoder's last hidden layer,
//!   `hidden → hidden (ReLU) → obs_dim`, or LASER's transition model of its own on `[s, z]`
//!   (`Linear → LayerNorm → ReLU → Linear`); PLAS has none.
//! - The loss, means: `residual_weight · MSE(Δŝ, Δs_w) + action_weight · MSE(â, a) + kl · KL`,
//!   `KL = −½ mean(1 + log σ² − μ² − σ²)`; one persistent Adam.
//! - Stage 1: the residual's whitening over `stat_samples` transitions of `D_r` (with a state
//!   head), `pretrain_steps` steps, then the range. Stage 2: the trainer's periodic update
//!   (every `acr.update_interval` environment steps, as ACR's) takes `periodic_steps` steps on
//!   the `β`-mix of `D_r` and `D`, then the range again.
//! - The range ([`RangeRule`]): HyAR's per-dimension percentiles of sampled encodings onto which
//!   the policy's `[−1, 1]` maps linearly, or PLAS's fixed `b · tanh` over the raw latent.
//!
//! Single-step: `k = 1`.

mod state;

use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::optim::GradientsParams;
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor, TensorData};
use protocol::snapshot::{DecoderInput, DecoderLayout, SnapshotLayout};
use rand::RngCore;
use serde::Serialize;
use serde::de::DeserializeOwned;

use super::adam::FusedAdam;
use super::models::TransitionModel;
use super::range::LatentRange;
use super::{
    ChunkSampler, EnvDims, PretrainReport, ReprError, ReprMetrics, Representation, check_env,
    check_states,
};
use crate::batch::ChunkBatch;
use crate::checks::RangeError;
use crate::frame::Kind;

/// `log σ`'s clamp (both official codes' `log_std.clamp(-4, 15)`).
const LOG_STD_MIN: f32 = -4.0;
const LOG_STD_MAX: f32 = 15.0;

/// What a method's section says to the engine: its sizes, loss weights and range rule.
#[derive(Debug, Clone, PartialEq)]
pub struct Shape {
    pub latent_dim: usize,
    /// The hidden widths of the encoder.
    pub enc_hidden: Vec<usize>,
    /// The hidden widths of the decoder.
    pub dec_hidden: Vec<usize>,
    /// What predicts the state's change, if anything ([`StateHead`]).
    pub head: StateHead,
    pub kl: f32,
    pub action_weight: f32,
    pub residual_weight: f32,
    pub lr: f64,
    pub batch_size: usize,
    pub pretrain_steps: usize,
    pub periodic_steps: usize,
    /// Transitions the residual's whitening is computed over (with a state head).
    pub stat_samples: usize,
    pub range: RangeRule,
}

/// What predicts the whitened state residual `(s' − s − mean) / std` beside the action.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StateHead {
    /// Nothing (PLAS): the loss is the action's reconstruction and the KL.
    None,
    /// HyAR's cascade (CVAE's): from the decoder's last hidden layer, `hidden → hidden (ReLU) →
    /// obs_dim`.
    Residual,
    /// LASER's transition model, a network of its own on `[s, z]`: `Linear(obs + latent →
    /// hidden) → LayerNorm → ReLU → Linear(→ obs_dim)` (the paper's table 3).
    Transition { hidden: usize },
}

impl StateHead {
    /// Whether the loss has a state-prediction term (and the whitening is computed).
    pub fn predicts_state(self) -> bool {
        self != Self::None
    }
}

/// Where the policy acts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RangeRule {
    /// HyAR's: per latent dimension the `percentile`-th and `(100 − percentile)`-th percentiles
    /// of `samples` sampled encodings `z = μ + σ ε` of the sampler's mix, recomputed after every
    /// update, onto which the policy's `[−1, 1]` maps linearly: `μ_range = (P_hi + P_lo) / 2`,
    /// `σ_range = (P_hi − P_lo) / 2`, `b = 1`.
    Percentile { samples: usize, percentile: f32 },
    /// PLAS's: `z ∈ [−b, b]` as the decoder reads it (`μ = 0`, `σ = 1`), never recomputed.
    Fixed { b: f32 },
}

/// A method on the engine: its config section (`[cvae]`, `[plas]`), as JSON in the state.
pub trait VaeSpec: Clone + PartialEq + std::fmt::Debug + Serialize + DeserializeOwned + Send + 'static {
    /// `run.representation`'s spelling and the logs' name.
    const NAME: &'static str;
    /// The name in errors and states.
    const LABEL: &'static str;
    /// The state's frame kind ([`crate::frame`]).
    const STATE_KIND: Kind;
    /// Range-checks every field; errors name the field as `<section>.<field>`.
    fn validate(&self) -> Result<(), RangeError>;
    /// The sizes and rules for an action of `act_dim`.
    fn shape(&self, act_dim: usize) -> Shape;
}

/// The encoder, the decoder and the state head, stepped together by one Adam.
#[derive(Module, Debug)]
pub struct VaeNets {
    /// `[s, a]` through the hidden layers.
    pub enc: Vec<Linear>,
    pub mean: Linear,
    pub log_std: Linear,
    /// `[s, z]` through the hidden layers to `act_dim`: the snapshot's decoder.
    pub dec: Vec<Linear>,
    /// From the decoder's last hidden layer: `hidden → hidden → obs_dim`; empty without
    /// [`StateHead::Residual`].
    pub residual: Vec<Linear>,
    /// LASER's transition model on `[s, z]` ([`StateHead::Transition`]).
    pub transition: Option<TransitionModel>,
}

/// What one forward of the VAE gives (every tensor `[n, ·]`).
pub struct Forward {
    pub mean: Tensor<2>,
    pub log_std: Tensor<2>,
    /// `â` inside the bounds.
    pub action: Tensor<2>,
    /// `Δŝ_w`, the whitened residual (with a state head).
    pub residual: Option<Tensor<2>>,
}

impl VaeNets {
    fn new(obs: usize, act: usize, shape: &Shape, device: &Device) -> Self {
        let lin = |i: usize, o: usize| LinearConfig::new(i, o).init(device);
        let stack = |input: usize, hidden: &[usize], output: Option<usize>| {
            let mut dims = vec![input];
            dims.extend(hidden);
            dims.extend(output);
            dims.windows(2).map(|w| lin(w[0], w[1])).collect::<Vec<_>>()
        };
        let latent = shape.latent_dim;
        let enc_last = *shape.enc_hidden.last().expect("an encoder hidden layer");
        let dec_last = *shape.dec_hidden.last().expect("a decoder hidden layer");
        Self {
            enc: stack(obs + act, &shape.enc_hidden, None),
            mean: lin(enc_last, latent),
            log_std: lin(enc_last, latent),
            dec: stack(obs + latent, &shape.dec_hidden, Some(act)),
            residual: match shape.head {
                StateHead::Residual => vec![lin(dec_last, dec_last), lin(dec_last, obs)],
                _ => Vec::new(),
            },
            transition: match shape.head {
                StateHead::Transition { hidden } => Some(TransitionModel::new(obs, latent, hidden, device)),
                _ => None,
            },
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

    /// The predicted whitened residual: LASER's transition model on `[s, z]`, or CVAE's cascade
    /// on the decoder's last hidden layer `h`; `None` without a state head.
    fn state_prediction(&self, s: Tensor<2>, z: Tensor<2>, h: Tensor<2>) -> Option<Tensor<2>> {
        if let Some(t) = &self.transition {
            return Some(t.forward(Tensor::cat(vec![s, z], 1)));
        }
        let (last, hidden) = self.residual.split_last()?;
        let mut x = h;
        for layer in hidden {
            x = relu(layer.forward(x));
        }
        Some(last.forward(x))
    }
}

pub use super::range::percentile_bounds;

/// A state-conditioned VAE representation (see the module docs): `Cvae` or
/// `Plas`.
pub struct CondVae<C: VaeSpec> {
    cfg: C,
    shape: Shape,
    env: EnvDims,
    latent_dim: usize,
    /// The autodiff device the networks train on.
    device: Device,
    nets: Option<VaeNets>,
    optim: FusedAdam,
    /// Whitening of `s' − s`.
    residual_norm: (Vec<f32>, Vec<f32>),
    /// The policy's range ([`RangeRule`]).
    range: LatentRange,
}

impl<C: VaeSpec> CondVae<C> {
    /// Fresh networks on `device` (autodiff enabled here), seeded with `seed`. A percentile
    /// range is `(0, 1, 1)` until pre-training computes it; a fixed one is `(0, 1, b)`.
    pub fn new(cfg: C, env: EnvDims, device: &Device, seed: u64) -> Result<Self, ReprError> {
        cfg.validate()?;
        check_env(&env)?;
        let shape = cfg.shape(env.act_dim);
        let device = device.clone().autodiff();
        device.seed(seed);
        let latent_dim = shape.latent_dim;
        let nets = VaeNets::new(env.obs_dim, env.act_dim, &shape, &device);
        let b = match shape.range {
            RangeRule::Percentile { .. } => 1.0,
            RangeRule::Fixed { b } => b,
        };
        Ok(Self {
            residual_norm: (vec![0.0; env.obs_dim], vec![1.0; env.obs_dim]),
            range: LatentRange::fixed(latent_dim, b),
            optim: FusedAdam::adam(0.9, 0.999, 1e-8),
            cfg,
            shape,
            env,
            latent_dim,
            device,
            nets: Some(nets),
        })
    }

    pub fn config(&self) -> &C {
        &self.cfg
    }

    /// What the config resolved to.
    pub fn shape(&self) -> &Shape {
        &self.shape
    }

    pub fn nets(&self) -> &VaeNets {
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
    pub fn forward(&self, nets: &VaeNets, s: &[f32], a: &[f32], eps: &[f32], n: usize) -> Forward {
        let (obs, act, lat) = (self.env.obs_dim, self.env.act_dim, self.latent_dim);
        let s = self.tensor2(s.to_vec(), [n, obs]);
        let a = self.tensor2(a.to_vec(), [n, act]);
        let (mean, log_std) = nets.encode(s.clone(), a);
        let z = mean.clone() + log_std.clone().exp() * self.tensor2(eps.to_vec(), [n, lat]);
        let (h, raw) = nets.decode_raw(s.clone(), z.clone());
        let (mid, half) = self.bounds_rows();
        let action = raw.tanh() * half + mid;
        let residual = nets.state_prediction(s, z, h);
        Forward { mean, log_std, action, residual }
    }

    /// The loss and its terms `(total, residual MSE, action MSE, KL)` on a batch of
    /// single-step transitions, with the noise `eps` (the residual `None` without its head).
    pub fn loss(&self, nets: &VaeNets, batch: &ChunkBatch, eps: &[f32]) -> (Tensor<1>, f32, Option<f32>, f32, f32) {
        let n = batch.n;
        let sh = &self.shape;
        let f = self.forward(nets, &batch.s_t, &batch.chunk, eps, n);
        let a = self.tensor2(batch.chunk.clone(), [n, self.env.act_dim]);
        let action = (f.action - a).square().mean();
        let log_var = f.log_std.clone() * 2.0;
        let kl = (log_var.clone() + 1.0 - f.mean.square() - log_var.exp()).mean() * -0.5;
        let mut total = action.clone() * sh.action_weight + kl.clone() * sh.kl;
        let residual = f.residual.map(|predicted| {
            let target = self.tensor2(self.whitened_residual(batch), [n, self.env.obs_dim]);
            let residual = (predicted - target).square().mean();
            total = total.clone() + residual.clone() * sh.residual_weight;
            residual.into_scalar::<f32>()
        });
        let scalar = |t: &Tensor<1>| t.clone().into_scalar::<f32>();
        let (t, a, k) = (scalar(&total), scalar(&action), scalar(&kl));
        (total, t, residual, a, k)
    }

    /// `(s' − s − mean) / std`, `[n, obs_dim]`.
    fn whitened_residual(&self, batch: &ChunkBatch) -> Vec<f32> {
        let d = self.env.obs_dim;
        let (mean, std) = &self.residual_norm;
        batch.s_tk.iter().zip(&batch.s_t).enumerate().map(|(i, (after, before))| (after - before - mean[i % d]) / std[i % d]).collect()
    }

    fn draw(&self, sampler: &mut ChunkSampler<'_>, n: usize, rng: &mut dyn RngCore) -> Result<ChunkBatch, ReprError> {
        super::draw(sampler, n, 1, &self.env, rng)
    }

    fn noise(&self, n: usize, rng: &mut dyn RngCore) -> Vec<f32> {
        (0..n * self.latent_dim).map(|_| protocol::draws::standard_normal_f32(rng)).collect()
    }

    /// One Adam step of the whole VAE on a batch drawn by `sampler`.
    fn step(&mut self, sampler: &mut ChunkSampler<'_>, rng: &mut dyn RngCore) -> Result<ReprMetrics, ReprError> {
        let batch = self.draw(sampler, self.shape.batch_size, rng)?;
        let eps = self.noise(batch.n, rng);
        Ok(self.train_step(&batch, &eps))
    }

    /// One Adam step of the whole VAE on `batch` (single-step transitions, checked by the
    /// caller) with the noise `eps` (`[n, latent]`): what pre-training and the periodic update
    /// repeat, and what the `acr_update` bench times.
    pub fn train_step(&mut self, batch: &ChunkBatch, eps: &[f32]) -> ReprMetrics {
        let nets = self.nets.take().expect("networks present");
        let (loss, total, residual, action, _kl) = self.loss(&nets, batch, eps);
        let grads = GradientsParams::from_grads(loss.backward(), &nets);
        self.nets = Some(self.optim.step(self.shape.lr, nets, grads));
        ReprMetrics { encoder_loss: Some(total), transition_loss: residual, decoder_loss: Some(action), ..Default::default() }
    }

    /// The range by its rule: HyAR's percentiles of `samples` sampled encodings per dimension;
    /// a fixed range stays as it is.
    fn update_range(&mut self, sampler: &mut ChunkSampler<'_>, rng: &mut dyn RngCore) -> Result<(), ReprError> {
        let RangeRule::Percentile { samples, percentile } = self.shape.range else { return Ok(()) };
        let batch = self.draw(sampler, samples, rng)?;
        let eps = self.noise(batch.n, rng);
        let z = self.sample_latents(&batch.s_t, &batch.chunk, &eps, batch.n);
        self.range = LatentRange::from_percentiles(&z, self.latent_dim, percentile);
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

impl<C: VaeSpec> Representation for CondVae<C> {
    fn name(&self) -> &'static str {
        C::NAME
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
        if self.shape.head.predicts_state() {
            let stats = self.draw(sampler, self.shape.stat_samples, rng)?;
            let deltas: Vec<f32> = stats.s_tk.iter().zip(&stats.s_t).map(|(a, b)| a - b).collect();
            self.residual_norm = super::range::whitening(&deltas, self.env.obs_dim);
        }
        let mut trace = Vec::with_capacity(self.shape.pretrain_steps);
        for _ in 0..self.shape.pretrain_steps {
            trace.push(self.step(sampler, rng)?);
        }
        self.update_range(sampler, rng)?;
        let n = trace.len().min(100);
        Ok(PretrainReport {
            encoder_steps: self.shape.pretrain_steps,
            decoder_steps: 0,
            first: mean_metrics(&trace[..n]),
            last: mean_metrics(&trace[trace.len() - n..]),
        })
    }

    fn periodic_update(&mut self, sampler: &mut ChunkSampler<'_>, rng: &mut dyn RngCore) -> Result<ReprMetrics, ReprError> {
        let mut last = ReprMetrics::default();
        for _ in 0..self.shape.periodic_steps {
            last = self.step(sampler, rng)?;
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
        out.extend(super::export::named_tensors("encoder.mean", &nets.mean));
        out.extend(super::export::named_tensors("encoder.log_std", &nets.log_std));
        for (i, l) in nets.residual.iter().enumerate() {
            out.extend(super::export::named_tensors(&format!("residual.{i}"), l));
        }
        if let Some(t) = &nets.transition {
            out.extend(super::export::named_tensors("transition", t));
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
