//! The action-chunk representation (issue 9): one interface, [`Representation`], with ACR
//! ([`Acr`]) and the identity representation of plain TD3 ([`Identity`]) behind it. The later
//! baselines (PLAS, CVAE, LASER, DynE, PGRA, MERLION) implement the same trait; the ablations
//! of RQ3 are [`AcrConfig`] switches.
//!
//! [`build`] makes the representation a [`RepresentationKind`] names; the trainer sees only the
//! trait, never the kind: what differs between representations in a run (whether stage 2
//! updates it, whether plain TD3 also learns from stage 1's random chunks) is asked of the
//! trait ([`Representation::learns_online`], [`Representation::random_chunk_latent`]).
//!
//! Pure: no IPC, no files, no clocks. Data comes in through a caller-supplied [`ChunkSampler`]
//! (the replay buffer, or a synthetic MDP in tests); the result goes out as encoded/decoded
//! rows, `(μ, σ, b)` and a flat weights snapshot section.
//!
//! # Layout
//! - [`config`]: [`AcrConfig`], the hyperparameters and ablation switches.
//! - [`encoder`]: `E_φ`, the causal Transformer (or the MLP of the ablation).
//! - [`models`]: `P̂` and `R̂`, used to estimate the bisimulation distance.
//! - [`decoder`]: `D_ψ`, the one-sided inverse, squashed into the action bounds.
//! - [`range`]: the adaptive range `(μ, σ, b)`.
//! - [`acr`]: the losses (Eq. 2–4), stage-1 pre-training, the periodic update; `acr/state.rs`
//!   its training state as bytes.
//! - `reference` and `fast` (private): the encoder + model step twice, burn's autodiff (the
//!   reference) and the plain-Rust forward and hand-written backward (the default), held to
//!   each other by `learner/tests/repr_fast.rs`; `draws`: the random draws both take.
//! - [`adam`]: a fused Adam/AdamW (burn's arithmetic, one host pass per parameter).
//! - [`identity`]: `k = 1`, `c̄ = a`.
//! - The other representations of RQ2, each a module and a config section: [`dyne`] (over
//!   chunks); the single-step [`cond_vae`] engine with [`cvae`], [`plas`] and [`laser`] on it;
//!   [`pgra`] and [`merlion`], with what they share in `small` (private).
//! - [`export`]: burn layers → the flat layout of [`protocol::snapshot`].
//! - [`synthetic`]: a synthetic chunk MDP whose reward ignores the chunk, and the effect
//!   fidelity of a representation on it (what its objective keeps of a chunk's effect).
//! - `state`: what the states of [`Representation::state_to_bytes`] share (checkpoints;
//!   each is a [`crate::frame`]): the error of a state that does not fit, and a burn module's
//!   parameters out and back in visit order.

pub mod acr;
pub mod adam;
pub mod cond_vae;
pub mod config;
pub mod cvae;
pub mod decoder;
pub mod dyne;
pub mod encoder;
pub mod export;
mod draws;
mod fast;
mod reference;
pub mod identity;
pub mod laser;
pub mod merlion;
pub mod models;
pub mod pgra;
pub mod plas;
pub mod range;
mod small;
pub(crate) mod state;
pub mod synthetic;

pub use acr::{Acr, StepBackend};
pub use cvae::{Cvae, CvaeConfig};
pub use laser::{Laser, LaserConfig};
pub use merlion::{Merlion, MerlionConfig};
pub use pgra::{Pgra, PgraConfig};
pub use plas::{Plas, PlasConfig};
pub use dyne::{Dyne, DyneConfig};
pub use config::{AcrConfig, EncoderKind, PairSource, RangeSource, RangeUpdate, StateScale};
pub use identity::Identity;
pub use range::LatentRange;

use protocol::snapshot::{DecoderLayout, PolicyLayout, SnapshotError, SnapshotLayout};
use rand::RngCore;
use serde::{Deserialize, Serialize};

use crate::batch::ChunkBatch;

/// Which action representation the policy acts through (`run.representation`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RepresentationKind {
    /// ACR: latent chunks of `acr.k` actions, decoded by `D_ψ`.
    Acr,
    /// None: plain TD3 on raw actions (`k = 1`), the RQ1 baseline.
    Identity,
    /// None, over chunks: TD3 whose policy outputs a whole raw chunk of `acr.k` actions
    /// (`latent_dim = k · act_dim`, no encoder or decoder), executed open-loop like ACR's. The
    /// control that separates the cost of acting in open-loop chunks from the representation's.
    Chunks,
    /// DynE (Whitney et al., 2020): latent chunks of `acr.k` actions from a VAE trained on the
    /// chunks' effect, decoded by a SeLU action decoder; fixed after stage 1 (`[dyne]`).
    Dyne,
    /// CVAE (HyAR's conditional VAE without its embedding table): single-step latent actions
    /// `q(z | s, a)`, decoded with the state, updated periodically (`[cvae]`).
    Cvae,
    /// PLAS: a state-conditioned VAE of single actions whose decoder is the policy's action
    /// space, a fixed range `2 · tanh` (`[plas]`).
    Plas,
    /// LASER: the CVAE of single actions with a transition model `(s, z) → s'` in place of the
    /// cascaded residual head, PLAS's fixed range (`[laser]`).
    Laser,
    /// PGRA: an inverse-dynamics encoder `(s_t, s_{t+1}) → z` and a decoder `z → a`, trained on
    /// the action's MSE; HyAR's percentile range (`[pgra]`).
    Pgra,
    /// MERLION: a bisimulation-metric encoder of single actions at their state, with its
    /// transition and reward models and a state-reading decoder (`[merlion]`).
    Merlion,
}

impl RepresentationKind {
    /// The config's spelling (`acr`, `identity`, `chunks`), for logs.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Acr => "acr",
            Self::Identity => "identity",
            Self::Chunks => "chunks",
            Self::Dyne => "dyne",
            Self::Cvae => "cvae",
            Self::Plas => "plas",
            Self::Laser => "laser",
            Self::Pgra => "pgra",
            Self::Merlion => "merlion",
        }
    }

    /// What [`build`]'s errors call it: "cannot build the {label} representation".
    pub fn label(self) -> &'static str {
        match self {
            Self::Acr => "ACR",
            Self::Identity => "identity",
            Self::Chunks => "raw-chunk",
            Self::Dyne => "DynE",
            Self::Cvae => "CVAE",
            Self::Plas => "PLAS",
            Self::Laser => "LASER",
            Self::Pgra => "PGRA",
            Self::Merlion => "MERLION",
        }
    }
}

/// The config sections the representations are built from (the learner's config gives them,
/// `LearnerConfig::repr_sections` in the config): a new representation adds its section
/// here and to the config, and no caller of [`build`] changes. `[acr]` also holds the chunk
/// length `k` every chunked representation uses.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Sections {
    pub acr: AcrConfig,
    pub dyne: DyneConfig,
    pub cvae: CvaeConfig,
    pub plas: PlasConfig,
    pub laser: LaserConfig,
    pub pgra: PgraConfig,
    pub merlion: MerlionConfig,
}

/// Builds the representation `kind` names for `env` from its section: ACR from `acr` on
/// burn's flex device, seeded with `seed` (its parameter initialisation and own streams); the
/// identity representation (`k = 1`); the raw chunks of `acr.k` actions; or DynE from `dyne`
/// over chunks of `acr.k`; or the single-step CVAE from `cvae`, PLAS from `plas`, LASER from
/// `laser`, PGRA from `pgra`, MERLION from `merlion`. `seed` is not used by the identity
/// representations.
pub fn build(
    kind: RepresentationKind,
    sections: &Sections,
    env: EnvDims,
    seed: u64,
) -> Result<Box<dyn Representation + Send>, ReprError> {
    let Sections { acr, dyne, cvae, plas, laser, pgra, merlion } = sections;
    let flex = || burn::tensor::Device::flex();
    Ok(match kind {
        RepresentationKind::Acr => Box::new(Acr::new(
            acr.clone(),
            env,
            &burn::tensor::Device::flex(),
            seed,
        )?),
        RepresentationKind::Identity => Box::new(Identity::new(env)?),
        RepresentationKind::Chunks => Box::new(Identity::over_chunks(env, acr.k)?),
        RepresentationKind::Dyne => Box::new(Dyne::new(dyne.clone(), acr.k, env, &burn::tensor::Device::flex(), seed)?),
        RepresentationKind::Cvae => Box::new(Cvae::new(cvae.clone(), env, &burn::tensor::Device::flex(), seed)?),
        RepresentationKind::Plas => Box::new(Plas::new(plas.clone(), env, &flex(), seed)?),
        RepresentationKind::Laser => Box::new(Laser::new(laser.clone(), env, &flex(), seed)?),
        RepresentationKind::Pgra => Box::new(Pgra::new(pgra.clone(), env, &flex(), seed)?),
        RepresentationKind::Merlion => Box::new(Merlion::new(merlion.clone(), env, &flex(), seed)?),
    })
}

/// Draws a batch of `n` whole chunks. Stage 1 passes one over `D_r`; the periodic update one
/// over the `β`-mix of `D_r` and `D` (the caller owns `β`, see [`AcrConfig::beta`]).
/// Returning `None` asks the representation to stop where it is ([`ReprError::Interrupted`]):
/// how a caller interrupts a long pre-training, e.g. on Ctrl-C.
pub type ChunkSampler<'a> = dyn FnMut(usize, &mut dyn RngCore) -> Option<ChunkBatch> + 'a;

/// What a representation needs to know about the environment.
#[derive(Debug, Clone, PartialEq)]
pub struct EnvDims {
    pub obs_dim: usize,
    pub act_dim: usize,
    /// `[act_dim]`
    pub act_low: Vec<f32>,
    /// `[act_dim]`
    pub act_high: Vec<f32>,
}

/// Errors of the representation modules.
#[derive(Debug, thiserror::Error)]
pub enum ReprError {
    #[error("representation input `{what}`: expected {expected}, found {found}")]
    Shape {
        what: &'static str,
        expected: String,
        found: String,
    },
    #[error("representation config: {0}")]
    Config(#[from] crate::checks::RangeError),
    #[error("action bounds: expected low < high and {expected} values each, found {found}")]
    Bounds { expected: usize, found: String },
    #[error(transparent)]
    Snapshot(#[from] SnapshotError),
    #[error("interrupted: the chunk sampler asked to stop")]
    Interrupted,
    /// An encoder of transitions (PGRA's, `(s_t, s_{t+k}) → z`) asked to encode actions alone.
    #[error("{method} encodes a transition (s_t, s_{{t+k}}), not an action: its latents come from `encode_transitions`, with the next states")]
    NeedsNextState { method: &'static str },
    #[error("representation state: {what}: expected {expected}, found {found}")]
    State {
        what: &'static str,
        expected: String,
        found: String,
    },
    /// The state's bytes are not a readable state frame of this representation.
    #[error(transparent)]
    Frame(#[from] crate::frame::FrameError),
}

/// Losses of one update step (means over the batch). Absent parts are `None`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ReprMetrics {
    /// Eq. 2: `(‖c̄_i − c̄_j‖₁ − d̂)²`.
    pub encoder_loss: Option<f32>,
    /// `‖P̂(s_t, c̄_i) − s_{t+k}‖²`.
    pub transition_loss: Option<f32>,
    /// `(R̂(s_t, c̄_i) − R_i)²`.
    pub reward_loss: Option<f32>,
    /// Eq. 4: `‖E(D(c̄)) − c̄‖² + λ‖D(c̄)‖²`.
    pub decoder_loss: Option<f32>,
    /// Mean of `d̂` (Eq. 3) over the batch, to watch the metric's scale.
    pub mean_d_hat: Option<f32>,
}

impl ReprMetrics {
    /// The representation's named scalars in the metrics line and what each is (the metrics
    /// table's rows): the newest update's losses.
    pub const SCALARS: [(&'static str, &'static str); 4] = [
        ("losses/repr_encoder", "the representation's newest update: ACR's Eq. 2 loss (MERLION's too; DynE: its VAE loss; CVAE, PLAS, LASER: the whole weighted VAE loss)"),
        ("losses/repr_transition", "… the transition model's loss, `‖P̂(s_t, c̄) − s_{t+k}‖²` (MERLION's too; DynE: its forward model's; CVAE: its whitened state residual's MSE; LASER: its transition model's, in the same units)"),
        ("losses/repr_reward", "… the reward model's loss, `(R̂(s_t, c̄) − R)²` (ACR, MERLION)"),
        ("losses/repr_decoder", "… the decoder's loss (Eq. 4 for ACR and MERLION; CVAE, PLAS, LASER: the action reconstruction's MSE; PGRA: its whole loss, the action's MSE)"),
    ];

    /// Every value for logging, under the metrics line's names (and `repr_mean_d_hat`).
    pub fn scalars(&self) -> Vec<(&'static str, f32)> {
        let [encoder, transition, reward, decoder] = Self::SCALARS.map(|(name, _)| name);
        [
            (encoder, self.encoder_loss),
            (transition, self.transition_loss),
            (reward, self.reward_loss),
            (decoder, self.decoder_loss),
            ("repr_mean_d_hat", self.mean_d_hat),
        ]
        .into_iter()
        .filter_map(|(n, v)| v.map(|v| (n, v)))
        .collect()
    }

    /// The losses as the metrics line's named scalars ([`Self::SCALARS`]; TensorBoard under
    /// the same names).
    pub fn losses(&self) -> Vec<crate::scalars::Scalar> {
        let [encoder, transition, reward, decoder] = Self::SCALARS.map(|(name, _)| name);
        [
            (encoder, self.encoder_loss),
            (transition, self.transition_loss),
            (reward, self.reward_loss),
            (decoder, self.decoder_loss),
        ]
        .into_iter()
        .filter_map(|(key, v)| v.map(|v| crate::scalars::Scalar::new(key, v)))
        .collect()
    }
}

/// What stage-1 pre-training reports: the losses averaged over the first and last
/// `min(100, steps)` steps of each phase, and the range it ended with.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PretrainReport {
    pub encoder_steps: usize,
    pub decoder_steps: usize,
    pub first: ReprMetrics,
    pub last: ReprMetrics,
}

/// The swappable action-chunk representation.
///
/// Latent coordinates: `encode` returns the raw `c̄`; the policy acts in standardised
/// `z ∈ [−b, b]^latent_dim` and `c̄ = μ + σ ⊙ z` (see [`LatentRange`]). `decode` takes `c̄`.
pub trait Representation {
    /// A short name for logs (`acr`, `identity`, …).
    fn name(&self) -> &'static str;
    /// Chunk length `k`.
    fn k(&self) -> usize;
    fn latent_dim(&self) -> usize;
    fn env(&self) -> &EnvDims;

    /// `c̄ = E(s_t, c)`: `states: [n, obs_dim]` (the state each chunk started from),
    /// `chunks: [n, k, act_dim]` → `[n, latent_dim]`. A representation whose encoder reads no
    /// state (ACR's `E(c)`, DynE's) checks the states' length and ignores them; a
    /// state-conditioned one (a CVAE's `q(z | s, a)`) reads them.
    fn encode(&self, states: &[f32], chunks: &[f32], n: usize) -> Result<Vec<f32>, ReprError>;
    /// `c̄` of whole stored transitions: `states` and `chunks` as [`Representation::encode`]'s,
    /// and `next_states: [n, obs_dim]`, the state each chunk ended in (`s_{t+k}`, or the last
    /// state of a chunk cut short). What the trainer encodes stored chunks with (`D_r`'s into
    /// `D`, relabelling). Default: [`Representation::encode`], which reads no next state;
    /// PGRA's inverse-dynamics encoder `(s_t, s_{t+k}) → z` reads it instead of the chunk.
    fn encode_transitions(&self, states: &[f32], chunks: &[f32], next_states: &[f32], n: usize) -> Result<Vec<f32>, ReprError> {
        check_states(next_states, n, self.env().obs_dim)?;
        self.encode(states, chunks, n)
    }
    /// `c = D(s_t, c̄)`: `states: [n, obs_dim]`, `latents: [n, latent_dim]` → `[n, k, act_dim]`,
    /// inside the action bounds. What the actors' decoder computes, which reads the state where
    /// [`Representation::decoder_layout`] says `DecoderInput::StateLatent`.
    fn decode(&self, states: &[f32], latents: &[f32], n: usize) -> Result<Vec<f32>, ReprError>;
    /// The current `(μ, σ, b)`.
    fn range(&self) -> &LatentRange;

    /// Stage 1: learn the representation from chunks drawn by `sampler` (over `D_r`).
    fn pretrain(
        &mut self,
        sampler: &mut ChunkSampler<'_>,
        rng: &mut dyn RngCore,
    ) -> Result<PretrainReport, ReprError>;

    /// The periodic update: `sampler` draws from the `β`-mix; afterwards the range is
    /// recomputed (adaptive constraint). Returns the metrics of the last step.
    fn periodic_update(
        &mut self,
        sampler: &mut ChunkSampler<'_>,
        rng: &mut dyn RngCore,
    ) -> Result<ReprMetrics, ReprError>;

    /// Whether the representation keeps learning in stage 2, so that the latents stored with
    /// earlier chunks go stale: only then does the trainer run the periodic update (when
    /// `acr.periodic_update` asks for it) and relabel sampled chunks (`acr.relabel`). Default
    /// `false` (a fixed encoding).
    fn learns_online(&self) -> bool {
        false
    }

    /// Whether stage 1's random chunks are also experience for the policy buffer `D`, and their
    /// latent: writes the standardised `z` of `chunk` (`[k, act_dim]`, as the actor executed it)
    /// into `out` (`[latent_dim]`) and returns `true`. Plain TD3 does this (the official
    /// implementation fills its buffer with its random start-up steps); a learned
    /// representation has no encoding of its own before pre-training, so the default writes
    /// nothing and returns `false`: random chunks go into `D_r` only.
    fn random_chunk_latent(&self, _chunk: &[f32], _out: &mut [f32]) -> bool {
        false
    }

    /// How an actor decodes with this representation.
    fn decoder_layout(&self) -> DecoderLayout;

    /// The snapshot layout for the latent policy `policy` (the RL algorithm's,
    /// `algo::Algorithm::policy_layout`) over this representation's decoder.
    fn snapshot_layout(&self, policy: &PolicyLayout) -> SnapshotLayout {
        SnapshotLayout {
            obs_dim: self.env().obs_dim,
            act_dim: self.env().act_dim,
            k: self.k(),
            latent_dim: self.latent_dim(),
            policy: policy.clone(),
            decoder: self.decoder_layout(),
        }
    }

    /// Writes the decoder, `μ`, `σ`, `b` and the action bounds into their sections of
    /// `snapshot` (laid out by `layout`); the policy section is left to the RL algorithm.
    fn export_into(&self, layout: &SnapshotLayout, snapshot: &mut [f32]) -> Result<(), ReprError>;

    /// The representation's networks beyond the snapshot's decoder, as named tensors for
    /// `learner export` (ACR: the encoder `E_φ`, under `encoder.`). Default: none.
    fn extra_tensors(&self) -> Vec<protocol::policy_file::NamedTensor> {
        Vec::new()
    }

    /// The whole training state as bytes, for checkpoints: every parameter, the optimisers'
    /// moments and step counts, and the range (a [`crate::frame`]: versioned and
    /// checksummed).
    fn state_to_bytes(&self) -> Vec<u8>;

    /// Restores a state written by [`Representation::state_to_bytes`] of a representation
    /// built with the same config and env: the next update is then bit-identical to the
    /// original's. A damaged, foreign or mismatched state is an error and changes nothing.
    fn load_state(&mut self, bytes: &[u8]) -> Result<(), ReprError>;
}

/// Shared by the implementations: fills the range and bounds sections of a snapshot.
pub(crate) fn write_range_and_bounds(
    layout: &SnapshotLayout,
    snapshot: &mut [f32],
    range: &LatentRange,
    env: &EnvDims,
) -> Result<(), ReprError> {
    let s = layout.sections();
    if snapshot.len() != s.len {
        return Err(SnapshotError::Length {
            expected: s.len,
            found: snapshot.len(),
        }
        .into());
    }
    snapshot[s.mu].copy_from_slice(&range.mu);
    snapshot[s.sigma].copy_from_slice(&range.sigma);
    snapshot[s.b] = range.b;
    snapshot[s.act_low].copy_from_slice(&env.act_low);
    snapshot[s.act_high].copy_from_slice(&env.act_high);
    Ok(())
}

/// What every representation's [`Representation::export_into`] does: checks that `layout` is
/// `repr`'s own for its policy, fills the range and bounds sections, and writes `decoder` (its
/// linear layers in order; none for the identity) into the decoder section.
pub(crate) fn export_with_decoder<'a, R: Representation + ?Sized>(
    repr: &R,
    decoder: impl IntoIterator<Item = &'a burn::nn::Linear>,
    layout: &SnapshotLayout,
    snapshot: &mut [f32],
) -> Result<(), ReprError> {
    let expected = repr.snapshot_layout(&layout.policy);
    if &expected != layout {
        return Err(ReprError::Shape { what: "snapshot layout", expected: format!("{expected:?}"), found: format!("{layout:?}") });
    }
    write_range_and_bounds(layout, snapshot, repr.range(), repr.env())?;
    let section = layout.sections().decoder;
    let mut params = Vec::with_capacity(section.len());
    export::push_mlp(decoder, &mut params);
    snapshot[section].copy_from_slice(&params);
    Ok(())
}

/// The snapshot's decoder layout of the ReLU stack `layers` (the hidden widths are every layer's
/// output but the last's), reading `input`.
pub(crate) fn relu_decoder_layout(layers: &[burn::nn::Linear], input: protocol::snapshot::DecoderInput) -> DecoderLayout {
    let hidden = layers[..layers.len() - 1]
        .iter()
        .map(|l| protocol::snapshot::Hidden::new(l.weight.dims()[1], protocol::snapshot::Activation::Relu))
        .collect();
    DecoderLayout::Mlp { input, hidden }
}

/// Draws `n` chunks of `k` from `sampler` and checks them against `env` (`None` from the sampler
/// is [`ReprError::Interrupted`]).
pub(crate) fn draw(sampler: &mut ChunkSampler<'_>, n: usize, k: usize, env: &EnvDims, rng: &mut dyn RngCore) -> Result<ChunkBatch, ReprError> {
    let batch = sampler(n, rng).ok_or(ReprError::Interrupted)?;
    check_batch(&batch, k, env.obs_dim, env.act_dim)?;
    check_len("sampled chunk batch n", batch.n, n)?;
    Ok(batch)
}

/// `Ok` if `found` is `expected`, else the shape error naming `what`.
pub(crate) fn check_len(what: &'static str, found: usize, expected: usize) -> Result<(), ReprError> {
    if found == expected {
        Ok(())
    } else {
        Err(ReprError::Shape {
            what,
            expected: expected.to_string(),
            found: found.to_string(),
        })
    }
}

/// Checks the states handed to [`Representation::encode`] and [`Representation::decode`]:
/// `[n, obs_dim]`, one `s_t` per chunk or latent.
pub(crate) fn check_states(states: &[f32], n: usize, obs_dim: usize) -> Result<(), ReprError> {
    check_len("states (each chunk's s_t)", states.len(), n * obs_dim)
}

/// Checks a batch against the representation's dimensions.
pub(crate) fn check_batch(
    batch: &ChunkBatch,
    k: usize,
    obs_dim: usize,
    act_dim: usize,
) -> Result<(), ReprError> {
    let shape = |what, expected: usize, found: usize| check_len(what, found, expected);
    shape("chunk batch k", k, batch.k)?;
    shape("chunk batch obs_dim", obs_dim, batch.obs_dim)?;
    shape("chunk batch act_dim", act_dim, batch.act_dim)?;
    shape("chunk batch s_t length", batch.n * obs_dim, batch.s_t.len())?;
    shape(
        "chunk batch chunk length",
        batch.n * k * act_dim,
        batch.chunk.len(),
    )?;
    shape(
        "chunk batch reward_sum length",
        batch.n,
        batch.reward_sum.len(),
    )?;
    shape(
        "chunk batch s_tk length",
        batch.n * obs_dim,
        batch.s_tk.len(),
    )?;
    if batch.n < 2 {
        return Err(ReprError::Shape {
            what: "chunk batch n",
            expected: "at least 2".into(),
            found: batch.n.to_string(),
        });
    }
    Ok(())
}

/// Checks action bounds: `act_dim` values each, `low < high`, all finite.
pub(crate) fn check_env(env: &EnvDims) -> Result<(), ReprError> {
    let ok = env.act_dim > 0
        && env.obs_dim > 0
        && env.act_low.len() == env.act_dim
        && env.act_high.len() == env.act_dim
        && env
            .act_low
            .iter()
            .zip(&env.act_high)
            .all(|(l, h)| l.is_finite() && h.is_finite() && l < h);
    if ok {
        Ok(())
    } else {
        Err(ReprError::Bounds {
            expected: env.act_dim,
            found: format!("low {:?}, high {:?}", env.act_low, env.act_high),
        })
    }
}
