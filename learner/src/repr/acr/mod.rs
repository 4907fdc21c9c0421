//! ACR: Action Chunk Representation (Shi, Hao, Tang, Dong, Zheng, "Self-Supervised
//! Bisimulation Action Chunk Representation for Efficient RL"), stage 1 and the
//! representation's side of stage 2.
//!
//! Stage 1 (algorithm 1, lines 4–17):
//! 1. Pre-train the encoder `E_φ` for `T_E` steps with the action-chunk bisimulation loss
//!    (Eq. 2–3), and the models `P̂`, `R̂` with their prediction loss, on chunks from `D_r`.
//! 2. Pre-train the decoder `D_ψ` for `T_D` steps with the encoder frozen (Eq. 4).
//! 3. Compute the adaptive range `(μ, σ, b)` on a large batch.
//!
//! Stage 2 (appendix A.1): every `I` environment steps the learner calls
//! [`Representation::periodic_update`] with a sampler over the `β`-mix of `D_r` and `D`; it
//! updates `φ, P̂, R̂` and `ψ`, then recomputes `(μ, σ, b)`.
//!
//! # Deviations and decisions
//! - `c_j` ([`PairSource`]): by default the chunk of another row of the same batch (a random
//!   cyclic permutation, so never the row's own chunk), rather than a second batch. Each `c_j`
//!   is still a draw from the same buffer, independent of row `i`'s `(s_t, c_i)`; the encoder
//!   runs on `N` chunks instead of `2N`, which is what the cost figure (0.94 GFLOP per
//!   step) counts. `pair_source = "independent"` draws a second batch, as the spec words it.
//! - The encoder and model losses are summed and back-propagated once; since every input of
//!   `P̂` and `R̂` is stop-gradient and `d̂` is a constant target, this gives each of `φ` and
//!   `(P̂, R̂)` exactly the gradient of its own loss. Each has its own optimiser.
//! - `d̂` is computed off the autodiff tape: `P̂(s_t, c̄_j)` and `R̂(s_t, c̄_j)` with the models'
//!   inference copy, `P̂(s_t, c̄_i)` detached from the model-loss forward.
//! - The transition loss sums the squared error over state dimensions and averages over the
//!   batch (`‖·‖²` of algorithm 1, line 12).
//! - Ablation "w/o ACB metric" (`acb_loss = false`): Eq. 2 is dropped and the model loss flows
//!   into `φ` (no stop-gradient), i.e. the encoder learns by forward prediction like
//!   CVAE/LASER. The decoder and range are unchanged.
//! - `encoder_prediction_loss` (off by default, as algorithm 1): the model loss
//!   also trains `φ` (no stop-gradient into `c̄_i`), beside Eq. 2. Algorithm 1 trains `φ` with
//!   Eq. 2 alone; on ReacherVertical that gave a representation whose decoded chunks have
//!   nothing left of their effect: from one state, `s_{t+k}` after a random `c` and after
//!   `D(E(c))` were 7.6 apart (latent 4, 3000 steps) and 8.1 (latent 2, 10^4 steps, the
//!   paper's `T_E`), while another random chunk lands 7.0 and 7.4 away; the reward part of
//!   `d̂` was kept (|ΔR| 0.14–0.20 against 0.9–1.0). The stop-gradient leaves a self-consistent
//!   collapse: latents that do not tell effects apart let `P̂` predict alike, which keeps the
//!   transition part of `d̂` small. With the prediction loss flowing into `φ` too, the same
//!   probe gave 1.6 (latent 4, 3000 steps), the ACB metric still shaping the space. Measured
//!   by `examples/probe_repr.rs`.
//! - The decoder is trained through a copy of the encoder whose parameters do not require
//!   gradients, with dropout off (`E` is frozen in Eq. 4); `E(c)` itself is a constant target.
//! - A periodic update runs `periodic_steps` (default 1) encoder/model steps and as many
//!   decoder steps, all on batches from the caller's `β`-mixed sampler, then the range is
//!   recomputed. By default ([`RangeSource::Reference`]) it is recomputed on one fixed set of
//!   `range_batch_size` random chunks drawn from `D_r` when stage 1 computes the first range:
//!   the paper's "large batch of action chunks" names no buffer, and a fresh batch from the
//!   `β`-mix made `b` (a maximum) jump between updates (3 → 7 on ReacherVertical) and, once
//!   `β` reached 0, made `(μ, σ)` follow the policy's own chunks, rescaling the latent policy's
//!   `b · tanh` output and the meaning of every stored `z` at each update.
//!   `range_source = "sampled"` keeps the fresh batch.
//! - `acr.range_update` (issue 33): even on the fixed reference set, `b` is a maximum and moved
//!   5.5 → 8.9 → 13.6 within 5k steps on maze-medium as the encoder moved. `frozen` keeps stage
//!   1's range for the whole run, `tracked` moves it as a moving average; the default
//!   `every_update` is the paper's. With `frozen` the periodic update skips the range pass
//!   (encoding the reference set) altogether.
//! - Optimiser epsilon is PyTorch's 1e-8 for all three optimisers (burn's default is 1e-5);
//!   the decoder uses Adam with lr 1e-4 (the paper gives no decoder optimiser). The optimisers
//!   are [`FusedAdam`], the kit's fused Adam (`crate::nn::adam`, shared with TD3: PyTorch's
//!   `AdamW`/`Adam` arithmetic) in one host pass per parameter (see `adam.rs` for why).
//! - The encoder + model step of the Transformer encoder runs on the plain-Rust path of
//!   `fast/` by default ([`StepBackend::Fast`]); burn's forward and `backward()`
//!   (`reference.rs`, [`StepBackend::Burn`]) is the reference it is tested against. Both draw
//!   the dropout masks and the pairing (`draws.rs`) from the caller's `rng` in the same order and update the same burn
//!   parameters and `FusedAdam` moments. The MLP encoder and the decoder step use burn.
//! - The burn device's global RNG (dropout, initialisation) is seeded from the `seed` given to
//!   [`Acr::new`]; batches and pairings come from the caller's `rng`.

use burn::module::Module;
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor, TensorData};
use protocol::snapshot::{DecoderLayout, SnapshotLayout};
use rand::RngCore;

use super::adam::FusedAdam;
use super::config::{AcrConfig, PairSource, RangeSource, RangeUpdate, StateScale};
use super::decoder::ChunkDecoder;
use super::encoder::ChunkEncoder;
use super::fast::{self, HostParams};
use super::reference;
use super::models::BisimModels;
use super::range::LatentRange;
use super::{
    ChunkSampler, EnvDims, PretrainReport, ReprError, ReprMetrics, Representation, check_batch,
    check_env, check_len, check_states,
};
use crate::batch::ChunkBatch;

/// Chunks encoded per forward when computing the range or encoding many chunks.
const ENCODE_BLOCK: usize = 2048;

/// The ACR representation: `E_φ`, `P̂`, `R̂`, `D_ψ`, their optimisers and `(μ, σ, b)`.
pub struct Acr {
    cfg: AcrConfig,
    env: EnvDims,
    latent_dim: usize,
    device: Device,
    encoder: Option<ChunkEncoder>,
    models: Option<BisimModels>,
    decoder: Option<ChunkDecoder>,
    encoder_optim: FusedAdam,
    model_optim: FusedAdam,
    decoder_optim: FusedAdam,
    range: LatentRange,
    /// The reference chunks of [`RangeSource::Reference`] (`[n, k, act_dim]`), drawn once.
    range_reference: Option<Vec<f32>>,
    /// `state_scale = "standardised"`: the per-dimension `(mean, std)` of `s_t` the models'
    /// states are standardised with, computed once at the first encoder step.
    state_norm: Option<(Vec<f32>, Vec<f32>)>,
    step_backend: StepBackend,
    /// The plain-Rust step's activation buffers, reused from step to step.
    workspace: fast::Workspace,
    /// The plain-Rust step's gradient buffers (every one overwritten by a step), reused.
    grads: Vec<Vec<f32>>,
}

/// Which implementation computes the encoder + model step of a Transformer encoder. Both
/// compute the same gradients from the same state, batch and random source, and update the
/// same parameters with the same optimisers; `learner/tests/repr_fast.rs` holds them to each
/// other. The MLP encoder of the ablation always uses burn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StepBackend {
    /// The plain-Rust forward and hand-written backward of `fast/` (the default).
    Fast,
    /// burn's forward and autodiff `backward()`: the reference.
    Burn,
}

impl Acr {
    /// Builds fresh networks on `device` (autodiff is enabled on it here). The range starts as
    /// the fixed `(0, 1, fixed_b)` until the first pre-training or periodic update.
    pub fn new(
        cfg: AcrConfig,
        env: EnvDims,
        device: &Device,
        seed: u64,
    ) -> Result<Self, ReprError> {
        cfg.validate()?;
        check_env(&env)?;
        let device = device.clone().autodiff();
        device.seed(seed);
        let latent_dim = cfg.latent_dim_for(env.act_dim);
        let encoder = ChunkEncoder::new(&cfg, env.act_dim, &device);
        let models = BisimModels::new(env.obs_dim, latent_dim, cfg.model_hidden, &device);
        let decoder = ChunkDecoder::new(
            latent_dim,
            cfg.decoder_hidden,
            cfg.decoder_layers,
            cfg.k,
            &env.act_low,
            &env.act_high,
            &device,
        );
        let encoder_optim = FusedAdam::adamw(
            cfg.encoder_betas[0],
            cfg.encoder_betas[1],
            cfg.adam_eps,
            cfg.encoder_weight_decay,
        );
        // Adam with PyTorch's default betas.
        let model_optim = FusedAdam::adam(0.9, 0.999, cfg.adam_eps);
        let decoder_optim = FusedAdam::adam(0.9, 0.999, cfg.adam_eps);
        let range = LatentRange::fixed(latent_dim, cfg.fixed_b);
        Ok(Self {
            cfg,
            env,
            latent_dim,
            device,
            encoder: Some(encoder),
            models: Some(models),
            decoder: Some(decoder),
            encoder_optim,
            model_optim,
            decoder_optim,
            range,
            range_reference: None,
            state_norm: None,
            step_backend: StepBackend::Fast,
            workspace: fast::Workspace::default(),
            grads: Vec::new(),
        })
    }

    pub fn config(&self) -> &AcrConfig {
        &self.cfg
    }

    pub fn encoder(&self) -> &ChunkEncoder {
        self.encoder
            .as_ref()
            .expect("encoder present between steps")
    }

    pub fn models(&self) -> &BisimModels {
        self.models.as_ref().expect("models present between steps")
    }

    pub fn decoder(&self) -> &ChunkDecoder {
        self.decoder
            .as_ref()
            .expect("decoder present between steps")
    }

    fn tensor2(&self, data: &[f32], shape: [usize; 2]) -> Tensor<2> {
        Tensor::from_data(TensorData::new(data.to_vec(), shape), &self.device)
    }

    fn tensor3(&self, data: &[f32], shape: [usize; 3]) -> Tensor<3> {
        Tensor::from_data(TensorData::new(data.to_vec(), shape), &self.device)
    }

    /// Which implementation computes the encoder + model step (see [`StepBackend`]).
    pub fn step_backend(&self) -> StepBackend {
        self.step_backend
    }

    /// Chooses the implementation of the encoder + model step; both update the same
    /// parameters and optimiser moments, so this can change between steps.
    pub fn set_step_backend(&mut self, backend: StepBackend) {
        self.step_backend = backend;
    }

    /// One step of Eq. 2–3 for `E_φ` and of the prediction loss for `P̂`, `R̂` (algorithm 1,
    /// lines 6–12). `chunks_j: [n, k, act_dim]` is the second batch when `pair_source` is
    /// `independent`; with `shuffled` it must be `None`.
    pub fn encoder_model_step(
        &mut self,
        batch: &ChunkBatch,
        chunks_j: Option<&[f32]>,
        rng: &mut dyn RngCore,
    ) -> Result<ReprMetrics, ReprError> {
        self.check_step_input(batch, chunks_j)?;
        let encoder = self.encoder.take().expect("encoder present");
        let models = self.models.take().expect("models present");
        let (metrics, encoder, models) = match (encoder, self.step_backend) {
            (ChunkEncoder::Transformer(t), StepBackend::Fast) => {
                let (mut host, t, models) = HostParams::take(t, models);
                let mut grads = std::mem::take(&mut self.grads);
                if !grads.iter().map(Vec::len).eq(host.params.iter().map(|p| p.data.len())) {
                    grads = host.zero_grads();
                }
                let mut ws = std::mem::take(&mut self.workspace);
                let m = self.fast_grads(&host, batch, chunks_j, &mut grads, &mut ws, rng);
                self.workspace = ws;
                self.adam_host(&mut host, &grads);
                self.grads = grads;
                let encoder = ChunkEncoder::Transformer(host.put_back(t));
                (m, encoder, host.put_back(models))
            }
            (ChunkEncoder::Transformer(t), StepBackend::Burn) => {
                let mut host = HostParams::extract(&t, &models);
                let encoder = ChunkEncoder::Transformer(t);
                let (m, mut ge, mut gm) = reference::step_grads(&self.cfg, &self.env, &self.device, &encoder, &models, batch, chunks_j, rng);
                let grads = host.grads_from_burn(&mut ge, &mut gm);
                self.adam_host(&mut host, &grads);
                (m, host.put_back(encoder), host.put_back(models))
            }
            (encoder @ ChunkEncoder::Mlp(_), _) => {
                let (m, ge, gm) = reference::step_grads(&self.cfg, &self.env, &self.device, &encoder, &models, batch, chunks_j, rng);
                let encoder = self.encoder_optim.step(self.cfg.encoder_lr, encoder, ge);
                let models = self.model_optim.step(self.cfg.model_lr, models, gm);
                (m, encoder, models)
            }
        };
        self.encoder = Some(encoder);
        self.models = Some(models);
        Ok(metrics)
    }

    /// The gradients of one encoder + model step, by `backend`, without applying them: the
    /// encoder's and the models' parameters by name (`encoder.blocks.0.qkv.weight`, …), for
    /// holding the two implementations to each other. Transformer encoder only.
    #[allow(clippy::type_complexity)]
    pub fn encoder_model_gradients(
        &self,
        batch: &ChunkBatch,
        chunks_j: Option<&[f32]>,
        rng: &mut dyn RngCore,
        backend: StepBackend,
    ) -> Result<(ReprMetrics, Vec<(String, Vec<f32>)>), ReprError> {
        self.check_step_input(batch, chunks_j)?;
        let ChunkEncoder::Transformer(t) = self.encoder() else {
            return Err(ReprError::Shape {
                what: "encoder for named gradients",
                expected: "transformer".into(),
                found: "mlp".into(),
            });
        };
        let host = HostParams::extract(t, self.models());
        let (metrics, grads) = match backend {
            StepBackend::Fast => {
                let mut grads = host.zero_grads();
                let mut ws = fast::Workspace::default();
                let m = self.fast_grads(&host, batch, chunks_j, &mut grads, &mut ws, rng);
                (m, grads)
            }
            StepBackend::Burn => {
                let (m, mut ge, mut gm) =
                    reference::step_grads(
                        &self.cfg,
                        &self.env,
                        &self.device,
                        self.encoder(),
                        self.models(),
                        batch,
                        chunks_j,
                        rng,
                    );
                (m, host.grads_from_burn(&mut ge, &mut gm))
            }
        };
        let named = host
            .params
            .into_iter()
            .zip(grads)
            .map(|(p, g)| (p.name, g))
            .collect();
        Ok((metrics, named))
    }

    /// The encoder's and the models' parameters by name (Transformer encoder only; empty for
    /// the MLP encoder).
    pub fn named_parameters(&self) -> Vec<(String, Vec<f32>)> {
        match self.encoder() {
            ChunkEncoder::Transformer(t) => HostParams::extract(t, self.models())
                .params
                .into_iter()
                .map(|p| (p.name, p.data))
                .collect(),
            ChunkEncoder::Mlp(_) => Vec::new(),
        }
    }

    fn check_step_input(
        &self,
        batch: &ChunkBatch,
        chunks_j: Option<&[f32]>,
    ) -> Result<(), ReprError> {
        let (k, obs_dim, act_dim) = (self.cfg.k, self.env.obs_dim, self.env.act_dim);
        check_batch(batch, k, obs_dim, act_dim)?;
        let n = batch.n;
        match (self.cfg.pair_source, chunks_j) {
            (PairSource::Shuffled, None) => Ok(()),
            (PairSource::Independent, Some(cj)) => {
                check_len("second chunk batch c_j length", cj.len(), n * k * act_dim)
            }
            (source, given) => Err(ReprError::Shape {
                what: "second chunk batch c_j",
                expected: format!(
                    "{} for pair_source {source:?}",
                    if matches!(source, PairSource::Independent) {
                        "a batch"
                    } else {
                        "none"
                    }
                ),
                found: if given.is_some() {
                    "a batch".into()
                } else {
                    "none".into()
                },
            }),
        }
    }

    /// The plain-Rust gradients (`fast/`).
    fn fast_grads(
        &self,
        host: &HostParams,
        batch: &ChunkBatch,
        chunks_j: Option<&[f32]>,
        grads: &mut [Vec<f32>],
        ws: &mut fast::Workspace,
        rng: &mut dyn RngCore,
    ) -> ReprMetrics {
        let input = fast::StepInput {
            n: batch.n,
            k: self.cfg.k,
            obs_dim: self.env.obs_dim,
            s_t: &batch.s_t,
            s_tk: &batch.s_tk,
            reward: &batch.reward_sum,
            chunk: &batch.chunk,
            chunk_j: chunks_j,
            gamma: self.cfg.gamma,
            acb: self.cfg.acb_loss,
            model_grad_into_encoder: !self.cfg.acb_loss || self.cfg.encoder_prediction_loss,
        };
        let l = fast::step_grads(host, &input, grads, ws, rng);
        ReprMetrics {
            encoder_loss: l.encoder_loss,
            transition_loss: Some(l.transition_loss),
            reward_loss: Some(l.reward_loss),
            decoder_loss: None,
            mean_d_hat: l.mean_d_hat,
        }
    }

    /// The fused Adam/AdamW on the parameters moved out to the host, in place.
    fn adam_host(&mut self, host: &mut HostParams, grads: &[Vec<f32>]) {
        for (p, g) in host.params.iter_mut().zip(grads) {
            let (optim, lr) = if p.encoder {
                (&mut self.encoder_optim, self.cfg.encoder_lr)
            } else {
                (&mut self.model_optim, self.cfg.model_lr)
            };
            optim.step_host(lr, p.id, &mut p.data, g);
        }
    }

    /// `d̂(c_i, c_j | s_t)` of Eq. 3 per row, from the current encoder and models, without
    /// autodiff: the target the encoder's L1 distances are trained towards. Rows `i` come from
    /// `batch` (`s_t`, `c_i`, `R_i`); `chunks_j: [n, k, act_dim]`.
    pub fn d_hat(&self, batch: &ChunkBatch, chunks_j: &[f32]) -> Result<Vec<f32>, ReprError> {
        let (k, obs_dim, act_dim) = (self.cfg.k, self.env.obs_dim, self.env.act_dim);
        check_batch(batch, k, obs_dim, act_dim)?;
        let n = batch.n;
        check_len(
            "second chunk batch c_j length",
            chunks_j.len(),
            n * k * act_dim,
        )?;
        let c_i = self.encode_chunks(&batch.chunk, n)?;
        let c_j = self.encode_chunks(chunks_j, n)?;
        let device = self.device.clone().inner();
        let models = self.models().valid();
        let t2 =
            |v: Vec<f32>, d: usize| Tensor::<2>::from_data(TensorData::new(v, [n, d]), &device);
        let s_t = t2(batch.s_t.clone(), obs_dim);
        let s_ci = Tensor::cat(vec![s_t.clone(), t2(c_i, self.latent_dim)], 1);
        let s_cj = Tensor::cat(vec![s_t, t2(c_j, self.latent_dim)], 1);
        let w2 = (models.transition.forward(s_ci) - models.transition.forward(s_cj.clone()))
            .square()
            .sum_dim(1)
            .sqrt(); // [n, 1]
        let reward = t2(batch.reward_sum.clone(), 1);
        let d = (reward - models.reward.forward(s_cj)).abs() + w2 * self.cfg.gamma; // [n, 1]
        let d = d.into_data().convert::<f32>();
        Ok(d.as_slice::<f32>().expect("f32 distances").to_vec())
    }

    /// A frozen copy of the encoder for Eq. 4: no parameter gradients (and its forward is run
    /// without a random source, so no dropout).
    pub fn frozen_encoder(&self) -> ChunkEncoder {
        self.encoder().clone().set_require_grad(false)
    }

    /// One step of Eq. 4: `‖E(D(c̄)) − c̄‖² + λ‖D(c̄)‖²` with `c̄ = E(c)`, updating `ψ` only,
    /// plus `decoder_reconstruction · ‖D(E(c)) − c‖²` when that weight is above 0.
    /// `chunks: [n, k, act_dim]`. With `decoder_box_fraction > 0`, that fraction of the rows
    /// (the first ones) take `c̄ = μ + σ ⊙ u`, `u` uniform in `[−b, b]^latent_dim` drawn from
    /// `rng`, under the current range, instead of `E(c)`.
    pub fn decoder_step(
        &mut self,
        frozen: &ChunkEncoder,
        chunks: &[f32],
        n: usize,
        rng: &mut dyn RngCore,
    ) -> Result<ReprMetrics, ReprError> {
        let (k, act_dim) = (self.cfg.k, self.env.act_dim);
        check_len("decoder chunks", chunks.len(), n * k * act_dim)?;
        let n_box = ((self.cfg.decoder_box_fraction * n as f64).round() as usize).min(n);
        let encoded = (n_box < n).then(|| {
            let chunk = self.tensor3(&chunks[n_box * k * act_dim..], [n - n_box, k, act_dim]);
            frozen.forward(chunk, None).detach() // [n − n_box, latent]: c̄ = E(c)
        });
        let target = if n_box > 0 {
            let b = self.range.b;
            let u: Vec<f32> = (0..n_box * self.latent_dim)
                .map(|_| (rng.next_u32() as f64 / u32::MAX as f64 * 2.0 - 1.0) as f32 * b)
                .collect();
            let boxed = self.tensor2(&self.range.latent_from_z(&u), [n_box, self.latent_dim]);
            match encoded {
                Some(e) => Tensor::cat(vec![boxed, e], 0),
                None => boxed,
            }
        } else {
            encoded.expect("n_box < n")
        }; // [n, latent]
        let decoder = self.decoder.take().expect("decoder present");
        let decoded = decoder.forward(target.clone()); // [n, k, act_dim]: c* = D(c̄)
        let re_encoded = frozen.forward(decoded.clone(), None); // [n, latent]: E(c*)
        let inverse = (re_encoded - target).square().sum_dim(1).mean(); // [1]
        let norm = decoded.clone().square().reshape([n, k * act_dim]).sum_dim(1).mean(); // [1]
        let mut loss = inverse + norm * self.cfg.lambda;
        if self.cfg.decoder_reconstruction > 0.0 && n_box < n {
            // ‖D(E(c)) − c‖² on the encoded rows: the decoder reproduces the chunks it was
            // trained on, so a gentle chunk's latent decodes to a gentle chunk.
            let rows = n - n_box;
            let own = decoded.narrow(0, n_box, rows); // [rows, k, act_dim]
            let chunk = self.tensor3(&chunks[n_box * k * act_dim..], [rows, k, act_dim]);
            let reconstruction = (own - chunk).square().reshape([rows, k * act_dim]).sum_dim(1).mean(); // [1]
            loss = loss + reconstruction * self.cfg.decoder_reconstruction;
        }
        let grads = GradientsParams::from_grads(loss.backward(), &decoder);
        self.decoder = Some(self.decoder_optim.step(self.cfg.decoder_lr, decoder, grads));
        Ok(ReprMetrics {
            decoder_loss: Some(loss.into_scalar::<f32>()),
            ..ReprMetrics::default()
        })
    }

    /// `c̄ = E(c)`: ACR's encoder reads the chunk alone (Eq. 2), so the range pass and the
    /// metric's steps, which hold no states, call this. `chunks: [n, k, act_dim]`.
    pub fn encode_chunks(&self, chunks: &[f32], n: usize) -> Result<Vec<f32>, ReprError> {
        let (k, act_dim) = (self.cfg.k, self.env.act_dim);
        check_len("chunks to encode", chunks.len(), n * k * act_dim)?;
        if let (ChunkEncoder::Transformer(t), StepBackend::Fast) = (self.encoder(), self.step_backend) {
            // The plain-Rust forward (dropout off, the last block for the last token only):
            // the range pass is most of what ACR adds to a TD3 cell's time (issue 33).
            let host = HostParams::extract(t, self.models());
            let mut out = Vec::with_capacity(n * self.latent_dim);
            fast::encode(&host, chunks, n, k, &mut out);
            return Ok(out);
        }
        let encoder = self.encoder().valid();
        let device = self.device.clone().inner();
        let mut out = Vec::with_capacity(n * self.latent_dim);
        for start in (0..n).step_by(ENCODE_BLOCK) {
            let rows = ENCODE_BLOCK.min(n - start);
            let data = chunks[start * k * act_dim..(start + rows) * k * act_dim].to_vec();
            let x = Tensor::<3>::from_data(TensorData::new(data, [rows, k, act_dim]), &device);
            let latent = encoder.forward(x, None).into_data().convert::<f32>();
            out.extend_from_slice(latent.as_slice::<f32>().expect("f32 latents"));
        }
        Ok(out)
    }

    /// `c = D(c̄)`: ACR's decoder reads the latent alone. `latents: [n, latent_dim]`.
    pub fn decode_latents(&self, latents: &[f32], n: usize) -> Result<Vec<f32>, ReprError> {
        check_len("latents to decode", latents.len(), n * self.latent_dim)?;
        let decoder = self.decoder().valid();
        let device = self.device.clone().inner();
        let x = Tensor::<2>::from_data(
            TensorData::new(latents.to_vec(), [n, self.latent_dim]),
            &device,
        );
        let chunks = decoder.forward(x).into_data().convert::<f32>();
        Ok(chunks.as_slice::<f32>().expect("f32 chunks").to_vec())
    }

    /// Recomputes `(μ, σ, b)` on `chunks` (`[n, k, act_dim]`), or resets it to the fixed range
    /// in the "w/o adaptive constraint" ablation.
    pub fn update_range(&mut self, chunks: &[f32], n: usize) -> Result<&LatentRange, ReprError> {
        if self.cfg.adaptive_range {
            let latents = self.encode_chunks(chunks, n)?;
            self.range = LatentRange::from_latents_quantile(&latents, self.latent_dim, self.cfg.sigma_floor, self.cfg.range_quantile);
        } else {
            self.range = LatentRange::fixed(self.latent_dim, self.cfg.fixed_b);
        }
        Ok(&self.range)
    }

    fn draw(
        &self,
        sampler: &mut ChunkSampler<'_>,
        n: usize,
        rng: &mut dyn RngCore,
    ) -> Result<ChunkBatch, ReprError> {
        let batch = sampler(n, rng).ok_or(ReprError::Interrupted)?;
        check_batch(&batch, self.cfg.k, self.env.obs_dim, self.env.act_dim)?;
        if batch.n != n {
            return Err(ReprError::Shape {
                what: "sampled chunk batch n",
                expected: n.to_string(),
                found: batch.n.to_string(),
            });
        }
        Ok(batch)
    }

    /// One encoder/model step on fresh batches from `sampler`.
    fn sampled_encoder_step(
        &mut self,
        sampler: &mut ChunkSampler<'_>,
        rng: &mut dyn RngCore,
    ) -> Result<(ReprMetrics, ChunkBatch), ReprError> {
        let n = self.cfg.batch_size;
        if self.cfg.state_scale == StateScale::Standardised && self.state_norm.is_none() {
            let reference = self.draw(sampler, self.cfg.range_batch_size, rng)?;
            self.state_norm = Some(state_statistics(&reference.s_t, self.env.obs_dim));
        }
        let batch = self.draw(sampler, n, rng)?;
        let model_batch = match &self.state_norm {
            Some((mean, std)) => {
                let mut b = batch.clone();
                for s in [&mut b.s_t, &mut b.s_tk] {
                    for row in s.chunks_exact_mut(self.env.obs_dim) {
                        for ((v, m), sd) in row.iter_mut().zip(mean).zip(std) {
                            *v = (*v - m) / sd;
                        }
                    }
                }
                Some(b)
            }
            None => None,
        };
        let step_batch = model_batch.as_ref().unwrap_or(&batch);
        let metrics = match self.cfg.pair_source {
            PairSource::Shuffled => self.encoder_model_step(step_batch, None, rng)?,
            PairSource::Independent => {
                let second = self.draw(sampler, n, rng)?;
                self.encoder_model_step(step_batch, Some(&second.chunk), rng)?
            }
        };
        Ok((metrics, batch))
    }

    /// The range after pre-training or a periodic update: on the reference set (drawn from
    /// `sampler` the first time) or on a fresh batch, as `range_source` says.
    fn sampled_range(
        &mut self,
        sampler: &mut ChunkSampler<'_>,
        rng: &mut dyn RngCore,
    ) -> Result<(), ReprError> {
        if self.cfg.adaptive_range {
            let n = self.cfg.range_batch_size;
            match self.cfg.range_source {
                RangeSource::Sampled => {
                    let batch = self.draw(sampler, n, rng)?;
                    self.update_range(&batch.chunk, n)?;
                }
                RangeSource::Reference => {
                    let chunks = match self.range_reference.take() {
                        Some(chunks) => chunks,
                        None => self.draw(sampler, n, rng)?.chunk,
                    };
                    let result = self.update_range(&chunks, n).map(|_| ());
                    self.range_reference = Some(chunks);
                    result?;
                }
            }
        } else {
            self.range = LatentRange::fixed(self.latent_dim, self.cfg.fixed_b);
        }
        Ok(())
    }
}

/// Per-dimension mean and standard deviation (unbiased, floored at 1e-6) of `states: [n, d]`.
fn state_statistics(states: &[f32], d: usize) -> (Vec<f32>, Vec<f32>) {
    let n = (states.len() / d) as f64;
    let mut mean = vec![0.0f64; d];
    for row in states.chunks_exact(d) {
        for (m, &v) in mean.iter_mut().zip(row) {
            *m += f64::from(v) / n;
        }
    }
    let mut var = vec![0.0f64; d];
    for row in states.chunks_exact(d) {
        for ((s, &v), m) in var.iter_mut().zip(row).zip(&mean) {
            *s += (f64::from(v) - m).powi(2) / (n - 1.0).max(1.0);
        }
    }
    (mean.iter().map(|&m| m as f32).collect(), var.iter().map(|&v| v.sqrt().max(1e-6) as f32).collect())
}

/// Running means of the first and last `WINDOW` steps of a phase.
const WINDOW: usize = 100;

fn window_mean(values: &[f32]) -> Option<f32> {
    if values.is_empty() {
        None
    } else {
        Some(values.iter().sum::<f32>() / values.len() as f32)
    }
}

#[derive(Default)]
struct LossTrace {
    encoder: Vec<f32>,
    transition: Vec<f32>,
    reward: Vec<f32>,
    decoder: Vec<f32>,
    d_hat: Vec<f32>,
}

impl LossTrace {
    fn push(&mut self, m: &ReprMetrics) {
        let pairs = [
            (&mut self.encoder, m.encoder_loss),
            (&mut self.transition, m.transition_loss),
            (&mut self.reward, m.reward_loss),
            (&mut self.decoder, m.decoder_loss),
            (&mut self.d_hat, m.mean_d_hat),
        ];
        for (v, x) in pairs {
            if let Some(x) = x {
                v.push(x);
            }
        }
    }

    fn summary(&self, last: bool) -> ReprMetrics {
        let pick = |v: &Vec<f32>| {
            let w = WINDOW.min(v.len());
            if last {
                window_mean(&v[v.len() - w..])
            } else {
                window_mean(&v[..w])
            }
        };
        ReprMetrics {
            encoder_loss: pick(&self.encoder),
            transition_loss: pick(&self.transition),
            reward_loss: pick(&self.reward),
            decoder_loss: pick(&self.decoder),
            mean_d_hat: pick(&self.d_hat),
        }
    }
}

impl Representation for Acr {
    fn name(&self) -> &'static str {
        "acr"
    }

    fn k(&self) -> usize {
        self.cfg.k
    }

    fn latent_dim(&self) -> usize {
        self.latent_dim
    }

    fn env(&self) -> &EnvDims {
        &self.env
    }

    fn encode(&self, states: &[f32], chunks: &[f32], n: usize) -> Result<Vec<f32>, ReprError> {
        check_states(states, n, self.env.obs_dim)?;
        self.encode_chunks(chunks, n)
    }

    fn decode(&self, states: &[f32], latents: &[f32], n: usize) -> Result<Vec<f32>, ReprError> {
        check_states(states, n, self.env.obs_dim)?;
        self.decode_latents(latents, n)
    }

    fn range(&self) -> &LatentRange {
        &self.range
    }

    fn pretrain(
        &mut self,
        sampler: &mut ChunkSampler<'_>,
        rng: &mut dyn RngCore,
    ) -> Result<PretrainReport, ReprError> {
        let mut trace = LossTrace::default();
        // Algorithm 1, lines 5–13: the encoder and the models.
        for _ in 0..self.cfg.pretrain_encoder_steps {
            let (m, _) = self.sampled_encoder_step(sampler, rng)?;
            trace.push(&m);
        }
        // Line 16: the range. It depends on the encoder alone, frozen from here on, so it is
        // computed before the decoder is trained (a decoder trained over the policy's box
        // needs it).
        self.sampled_range(sampler, rng)?;
        // Lines 14–17: the decoder, encoder frozen.
        let frozen = self.frozen_encoder();
        for _ in 0..self.cfg.pretrain_decoder_steps {
            let batch = self.draw(sampler, self.cfg.batch_size, rng)?;
            let m = self.decoder_step(&frozen, &batch.chunk, batch.n, rng)?;
            trace.push(&m);
        }
        Ok(PretrainReport {
            encoder_steps: self.cfg.pretrain_encoder_steps,
            decoder_steps: self.cfg.pretrain_decoder_steps,
            first: trace.summary(false),
            last: trace.summary(true),
        })
    }

    fn periodic_update(
        &mut self,
        sampler: &mut ChunkSampler<'_>,
        rng: &mut dyn RngCore,
    ) -> Result<ReprMetrics, ReprError> {
        if !self.cfg.periodic_update {
            return Ok(ReprMetrics::default());
        }
        let mut metrics = ReprMetrics::default();
        for _ in 0..self.cfg.periodic_steps {
            let (m, batch) = self.sampled_encoder_step(sampler, rng)?;
            let frozen = self.frozen_encoder();
            let d = self.decoder_step(&frozen, &batch.chunk, batch.n, rng)?;
            metrics = ReprMetrics {
                decoder_loss: d.decoder_loss,
                ..m
            };
        }
        match self.cfg.range_update {
            RangeUpdate::EveryUpdate => self.sampled_range(sampler, rng)?,
            // Stage 1's range stays in force (the reference set is not even re-encoded).
            RangeUpdate::Frozen => {}
            RangeUpdate::Tracked => {
                let held = self.range.clone();
                self.sampled_range(sampler, rng)?;
                self.range = held.tracked_towards(&self.range, self.cfg.range_tracking_rate);
            }
        }
        Ok(metrics)
    }

    fn learns_online(&self) -> bool {
        true
    }

    fn decoder_layout(&self) -> DecoderLayout {
        DecoderLayout::mlp(&self.decoder().hidden_dims(), protocol::snapshot::Activation::Relu)
    }

    fn export_into(&self, layout: &SnapshotLayout, snapshot: &mut [f32]) -> Result<(), ReprError> {
        super::export_with_decoder(self, &self.decoder().layers, layout, snapshot)
    }

    fn extra_tensors(&self) -> Vec<protocol::policy_file::NamedTensor> {
        super::export::named_tensors("encoder", self.encoder())
    }

    fn state_to_bytes(&self) -> Vec<u8> {
        self.write_state()
    }

    fn load_state(&mut self, bytes: &[u8]) -> Result<(), ReprError> {
        self.read_state(bytes)
    }
}

mod state;
pub use state::ACR_STATE_KIND;
