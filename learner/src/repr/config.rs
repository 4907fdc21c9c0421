//! `[acr]`: the hyperparameters of the action-chunk representation, with the paper's values
//! (table 7 and appendix C.2) as defaults. The ablation switches of RQ3 are fields here.

use serde::{Deserialize, Serialize};

use crate::checks::{RangeError, check_range};

/// Which network plays the chunk encoder `E_φ`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EncoderKind {
    /// The paper's causal Transformer over the `k` action tokens.
    Transformer,
    /// Ablation "w/o Transformer": an MLP over the flattened chunk.
    Mlp,
}

/// Where the second chunk `c_j` of Eq. 2–3 comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PairSource {
    /// A second, independent batch of `N` chunks drawn from the same sampler (the spec's
    /// wording); the encoder then runs on `2N` chunks per step.
    Independent,
    /// `c_j` = the chunk of another row of the same batch (a random derangement): marginally a
    /// draw from the same buffer, independent of row `i`'s `(s_t, c_i)`, and the encoder runs on
    /// `N` chunks only.
    Shuffled,
}

/// Which chunks the adaptive range `(μ, σ, b)` is computed on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RangeSource {
    /// One fixed reference set of `range_batch_size` random chunks, drawn from `D_r` once at
    /// the end of stage 1 and re-encoded after every periodic update: the range then moves only
    /// as the encoder moves, not with the sampling noise of a fresh batch or with the policy's
    /// own chunk distribution.
    Reference,
    /// A fresh batch from the update's sampler each time (the `β`-mix in stage 2), so that as
    /// `β` falls the range follows the policy's chunks.
    Sampled,
}

/// When the adaptive range `(μ, σ, b)` is recomputed in stage 2 (`acr.range_update`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RangeUpdate {
    /// After every periodic update (appendix A.1, the paper's): `b` is a maximum over the
    /// reference latents and can jump between two updates.
    EveryUpdate,
    /// Computed once at the end of stage 1 and held for the rest of the run, while `E` and `D`
    /// keep their periodic update: the policy's box and what a stored `z` decodes through stay
    /// put (the decoder follows the encoder, which it is trained against).
    Frozen,
    /// Recomputed after every periodic update and tracked slowly: `μ`, `σ` and `b` each move
    /// by `acr.range_tracking_rate` of the way to the freshly computed value (an exponential
    /// moving average).
    Tracked,
}

/// How the states enter the models `P̂`, `R̂` (and so the transition part of `d̂`, Eq. 3).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StateScale {
    /// The raw observation (the paper's): the distance is dominated by the dimensions of
    /// largest spread, on the arms the joint velocities.
    Raw,
    /// Each dimension standardised with the mean and standard deviation of `s_t` over
    /// `range_batch_size` chunks of `D_r`, drawn once at the start of pre-training; `s_t` and
    /// `s_{t+k}` use the same statistics, so every state dimension weighs alike in `W2`.
    Standardised,
}

/// The ACR hyperparameters. Defaults are the paper's (table 7) unless a field says otherwise.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AcrConfig {
    /// Chunk length `k` (4; 8 on Thrower).
    pub k: usize,
    /// Dimension of `c̄`. Not given by the paper for ACR; `None` means `act_dim`, the baselines'
    /// choice.
    pub latent_dim: Option<usize>,
    /// Encoder network: `transformer` (paper) or `mlp` (ablation "w/o Transformer").
    pub encoder: EncoderKind,
    /// Transformer model width (hidden dim, 128).
    pub d_model: usize,
    /// Transformer feed-forward width; not given by the paper: 4 × 128.
    pub d_ff: usize,
    /// Number of Transformer layers (2). For the MLP encoder: number of hidden layers.
    pub n_layers: usize,
    /// Number of attention heads (1); must divide `d_model`.
    pub n_heads: usize,
    /// Dropout in the encoder during its own training steps (0.1).
    pub dropout: f64,
    /// Hidden width of the transition model `P̂` and the reward model `R̂` (MERLION's 256).
    pub model_hidden: usize,
    /// Hidden width of the decoder `D_ψ`. Missing in the paper's table 7: 256 as the baselines.
    pub decoder_hidden: usize,
    /// Number of linear layers of the decoder (3).
    pub decoder_layers: usize,
    /// Encoder optimiser: AdamW learning rate (1e-4).
    pub encoder_lr: f64,
    /// AdamW betas (0.9, 0.99).
    pub encoder_betas: [f32; 2],
    /// AdamW weight decay (1e-4).
    pub encoder_weight_decay: f32,
    /// `P̂`, `R̂` optimiser: Adam learning rate (1e-4).
    pub model_lr: f64,
    /// Decoder optimiser: Adam learning rate (not given: 1e-4 as the encoder and models).
    pub decoder_lr: f64,
    /// Adam/AdamW epsilon for all three optimisers (PyTorch's 1e-8, not burn's 1e-5).
    pub adam_eps: f32,
    /// `λ` of Eq. 4, the minimum-norm weight (1e-4).
    pub lambda: f32,
    /// Encoder pre-training steps `T_E` (10^4). Unset, with `schedule.from_budget` and
    /// `run.representation = "acr"`: `clamp(T / 20, 500, 10000)` for a budget of `T` steps.
    pub pretrain_encoder_steps: usize,
    /// Decoder pre-training steps `T_D` (10^4). Unset, with `schedule.from_budget` and
    /// `run.representation = "acr"`: `clamp(T / 20, 500, 10000)`, as `T_E`.
    pub pretrain_decoder_steps: usize,
    /// Batch size `N` (100).
    pub batch_size: usize,
    /// Chunks encoded to compute the adaptive range `(μ, σ, b)` (10^4), drawn from `D_r`.
    /// Unset, with `schedule.from_budget` and `run.representation = "acr"`: `clamp(T / 30,
    /// 1000, 10000)`.
    pub range_batch_size: usize,
    /// Which chunks the range is computed on; see [`RangeSource`]. The paper says "a large
    /// batch of action chunks" without naming the buffer: `reference` (default).
    pub range_source: RangeSource,
    /// Discount `γ` of Eq. 3 and of `R_{s_t}^c` (0.99).
    pub gamma: f32,
    /// Where `c_j` comes from; see [`PairSource`].
    pub pair_source: PairSource,
    /// `false`: ablation "w/o ACB metric": the encoder is trained by forward prediction (the
    /// model loss flows into `φ`, no stop-gradient), the structure of a conditional VAE.
    pub acb_loss: bool,
    /// `true`: the model loss (`P̂`, `R̂` prediction) also flows into `φ`, beside Eq. 2, instead
    /// of the stop-gradient of algorithm 1. Not in the paper; see `repr/acr/mod.rs` for why it exists.
    pub encoder_prediction_loss: bool,
    /// `false`: ablation "w/o periodic update": the representation is frozen after stage 1.
    pub periodic_update: bool,
    /// Environment steps between periodic updates, `I` (100). Scheduling is the learner loop's.
    pub update_interval: usize,
    /// Gradient steps of `φ, P̂, R̂` and of `ψ` per periodic update (1).
    pub periodic_steps: usize,
    /// `β` falls from 1 to 0 over this fraction of the run (1/4).
    pub beta_decay_fraction: f64,
    /// `false`: ablation "w/o adaptive constraint": `μ = 0`, `σ = 1`, `b = fixed_b`.
    pub adaptive_range: bool,
    /// `b` when the range is fixed (PLAS's `max_latent_action` 2).
    pub fixed_b: f32,
    /// Floor on each `σ_d`, so that a collapsed latent dimension cannot divide by zero.
    pub sigma_floor: f32,
    /// `b` is this quantile of `|z|` over the range's reference latents (all dimensions
    /// pooled); 1 (default) is the paper's maximum. Below 1 the policy's box stays where the
    /// decoder has seen latents (see `range.rs`).
    pub range_quantile: f64,
    /// When the range is recomputed in stage 2: `every_update` (default, the paper's),
    /// `frozen` (after stage 1) or `tracked` (a moving average); see [`RangeUpdate`].
    pub range_update: RangeUpdate,
    /// With `range_update = "tracked"`: the weight of the freshly computed range in the moving
    /// average, `x ← (1 − α) x + α x_new` for each of `μ_d`, `σ_d`, `b` (0.05: a time constant
    /// of 20 periodic updates, 2000 environment steps at `update_interval = 100`).
    pub range_tracking_rate: f64,
    /// `true`: when the range moves from `(μ, σ)` to `(μ', σ', b')`, every `z` stored in `D` is
    /// re-expressed in the new coordinates, `z' = clip((μ + σ z − μ') / σ', −b', b')`, so that
    /// it still names the latent `c̄` the actor decoded (the decoder itself has moved with the
    /// periodic update either way). `false` (default): stored `z` are kept as chosen.
    pub remap_stored_z: bool,
    /// Fraction of each decoder batch (Eq. 4) whose latents are drawn uniformly from the
    /// policy's box `μ + σ ⊙ [−b, b]^latent_dim` instead of being `E(c)` of sampled chunks
    /// (0, the paper's: only encoded chunks). The range used is the one in force at the step
    /// (the fixed one during pre-training until the first range is computed, so the decoder
    /// pre-training first computes a range on its sampler when this is above 0).
    pub decoder_box_fraction: f64,
    /// Weight of a reconstruction term `‖D(E(c)) − c‖²` added to Eq. 4 (0, the paper's: the
    /// decoder is only a one-sided inverse, `E(D(c̄)) ≈ c̄`, and may decode a gentle chunk's
    /// latent to a harsh chunk of the same encoding).
    pub decoder_reconstruction: f32,
    /// States as the models see them: `raw` (default, the paper's) or `standardised`.
    pub state_scale: StateScale,
    /// `true`: the critic trains on each sampled chunk's latent under the current
    /// representation (its stored raw chunk re-encoded, then standardised with the current
    /// `(μ, σ, b)`), not on the `z` the actor acted with. `false` (default, by measurement: see
    /// ARCHITECTURE.md): the stored `z`. Re-encoding moves the policy's own chunks to
    /// `E(D(z))`, which over most of the box lies far from the `z` the policy chose.
    pub relabel: bool,
    /// With `relabel`: a chunk's cached encoding is reused while it is at most this many
    /// representation versions old (0: always the current encoder). The range is applied
    /// fresh either way. Default 4 (at most 400 environment steps of encoder drift at
    /// `update_interval = 100`): measured at Pusher's sizes, 1.4 ms per environment step
    /// against 3.1 ms for 0, beside a 3.4 ms TD3 update (`benches/relabel.rs`).
    pub relabel_max_age: u64,
}

impl Default for AcrConfig {
    fn default() -> Self {
        Self {
            k: 4,
            latent_dim: None,
            encoder: EncoderKind::Transformer,
            d_model: 128,
            d_ff: 512,
            n_layers: 2,
            n_heads: 1,
            dropout: 0.1,
            model_hidden: 256,
            decoder_hidden: 256,
            decoder_layers: 3,
            encoder_lr: 1e-4,
            encoder_betas: [0.9, 0.99],
            encoder_weight_decay: 1e-4,
            model_lr: 1e-4,
            decoder_lr: 1e-4,
            adam_eps: 1e-8,
            lambda: 1e-4,
            pretrain_encoder_steps: 10_000,
            pretrain_decoder_steps: 10_000,
            batch_size: 100,
            range_batch_size: 10_000,
            range_source: RangeSource::Reference,
            gamma: 0.99,
            pair_source: PairSource::Shuffled,
            acb_loss: true,
            encoder_prediction_loss: false,
            periodic_update: true,
            update_interval: 100,
            periodic_steps: 1,
            beta_decay_fraction: 0.25,
            adaptive_range: true,
            fixed_b: 2.0,
            sigma_floor: 1e-6,
            range_quantile: 1.0,
            range_update: RangeUpdate::EveryUpdate,
            range_tracking_rate: 0.05,
            remap_stored_z: false,
            decoder_box_fraction: 0.0,
            decoder_reconstruction: 0.0,
            state_scale: StateScale::Raw,
            relabel: false,
            relabel_max_age: 4,
        }
    }
}

impl AcrConfig {
    /// `latent_dim`, resolved against the environment's action dimension.
    pub fn latent_dim_for(&self, act_dim: usize) -> usize {
        self.latent_dim.unwrap_or(act_dim)
    }

    /// `β` at environment step `t` of a run of `t_max` steps: 1 at the start, falling linearly
    /// by `1 / (beta_decay_fraction · t_max)` per step (the paper's `4 / T_max`), then 0.
    pub fn beta(&self, t: u64, t_max: u64) -> f64 {
        let horizon = self.beta_decay_fraction * t_max as f64;
        if horizon <= 0.0 {
            return 0.0;
        }
        (1.0 - t as f64 / horizon).clamp(0.0, 1.0)
    }

    /// Range-checks every field; errors name the field as `acr.<name>`.
    pub fn validate(&self) -> Result<(), RangeError> {
        check_range("acr.k", self.k, 1..=64)?;
        if let Some(d) = self.latent_dim {
            check_range("acr.latent_dim", d, 1..=4096)?;
        }
        check_range("acr.d_model", self.d_model, 1..=8192)?;
        check_range("acr.d_ff", self.d_ff, 1..=65536)?;
        check_range("acr.n_layers", self.n_layers, 1..=64)?;
        check_range("acr.n_heads", self.n_heads, 1..=self.d_model.max(1))?;
        if !self.d_model.is_multiple_of(self.n_heads) {
            return Err(RangeError {
                field: "acr.n_heads".into(),
                expected: format!("a divisor of acr.d_model ({})", self.d_model),
                found: self.n_heads.to_string(),
            });
        }
        check_range("acr.dropout", self.dropout, 0.0..=0.99)?;
        check_range("acr.model_hidden", self.model_hidden, 1..=65536)?;
        check_range("acr.decoder_hidden", self.decoder_hidden, 1..=65536)?;
        check_range("acr.decoder_layers", self.decoder_layers, 1..=64)?;
        check_range("acr.encoder_lr", self.encoder_lr, 1e-12..=1.0)?;
        check_range("acr.encoder_betas[0]", self.encoder_betas[0], 0.0..=0.999_999)?;
        check_range("acr.encoder_betas[1]", self.encoder_betas[1], 0.0..=0.999_999_9)?;
        check_range("acr.encoder_weight_decay", self.encoder_weight_decay, 0.0..=1.0)?;
        check_range("acr.model_lr", self.model_lr, 1e-12..=1.0)?;
        check_range("acr.decoder_lr", self.decoder_lr, 1e-12..=1.0)?;
        check_range("acr.adam_eps", self.adam_eps, 1e-20..=1e-1)?;
        check_range("acr.lambda", self.lambda, 0.0..=1e3)?;
        check_range("acr.pretrain_encoder_steps", self.pretrain_encoder_steps, 0..=100_000_000)?;
        check_range("acr.pretrain_decoder_steps", self.pretrain_decoder_steps, 0..=100_000_000)?;
        check_range("acr.batch_size", self.batch_size, 2..=1_000_000)?;
        check_range("acr.range_batch_size", self.range_batch_size, 2..=10_000_000)?;
        check_range("acr.gamma", self.gamma, 0.0..=1.0)?;
        check_range("acr.update_interval", self.update_interval, 1..=100_000_000)?;
        check_range("acr.periodic_steps", self.periodic_steps, 1..=100_000)?;
        check_range("acr.beta_decay_fraction", self.beta_decay_fraction, 0.0..=1.0)?;
        check_range("acr.fixed_b", self.fixed_b, 1e-6..=1e6)?;
        check_range("acr.sigma_floor", self.sigma_floor, 0.0..=1.0)?;
        check_range("acr.range_quantile", self.range_quantile, 1e-3..=1.0)?;
        check_range("acr.range_tracking_rate", self.range_tracking_rate, 1e-6..=1.0)?;
        check_range("acr.decoder_box_fraction", self.decoder_box_fraction, 0.0..=1.0)?;
        check_range("acr.decoder_reconstruction", self.decoder_reconstruction, 0.0..=1e3)?;
        check_range("acr.relabel_max_age", self.relabel_max_age, 0..=1_000_000_000)?;
        Ok(())
    }
}
