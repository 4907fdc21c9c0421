//! The identity representation of plain TD3 (and DDPG, SAC) on the raw action space: `k = 1`,
//! `latent_dim = act_dim`, `c̄ = a`, and nothing to learn.
//!
//! # Deviations and decisions
//! - The range is chosen so that the policy's box maps exactly onto the action bounds:
//!   `μ = (high + low) / 2`, `σ = (high − low) / 2`, `b = 1`. A policy with output `1 · tanh`
//!   gives `z ∈ [−1, 1]`, and `c̄ = μ + σ ⊙ z` sweeps `[low, high]`; this is TD3's
//!   `max_action · tanh` generalised to asymmetric bounds.
//! - `decode` clamps to the bounds (exploration noise is added to `z` and clipped to `[−b, b]`
//!   upstream, so the clamp only guards against rounding).
//! - Pre-training and periodic updates do nothing and report no losses.
//! - [`Identity::over_chunks`] is the same over raw chunks of `k` actions (`latent_dim = k ·
//!   act_dim`, the range tiled over the `k` steps): TD3 whose policy outputs a whole chunk,
//!   executed open-loop, with no representation (`run.representation = "chunks"`). Its state
//!   has a magic of its own.

use protocol::snapshot::{DecoderLayout, SnapshotLayout};
use rand::RngCore;

use super::range::LatentRange;
use serde::{Deserialize, Serialize};

use super::state;
use crate::frame::{self, FrameReader, Kind};
use super::{
    ChunkSampler, EnvDims, PretrainReport, ReprError, ReprMetrics, Representation, check_env,
    check_states,
};

#[derive(Debug, Clone)]
pub struct Identity {
    env: EnvDims,
    range: LatentRange,
    /// Chunk length: 1 for plain TD3.
    k: usize,
}

impl Identity {
    pub fn new(env: EnvDims) -> Result<Self, ReprError> {
        Self::over_chunks(env, 1)
    }

    /// The identity over raw chunks of `k ≥ 1` actions: `c̄ = c`, `latent_dim = k · act_dim`.
    pub fn over_chunks(env: EnvDims, k: usize) -> Result<Self, ReprError> {
        check_env(&env)?;
        if k == 0 {
            return Err(ReprError::Shape { what: "raw chunk length k", expected: "at least 1".into(), found: "0".into() });
        }
        let mu = env
            .act_low
            .iter()
            .zip(&env.act_high)
            .map(|(l, h)| 0.5 * (h + l))
            .collect();
        let sigma = env
            .act_low
            .iter()
            .zip(&env.act_high)
            .map(|(l, h)| 0.5 * (h - l))
            .collect();
        let (mu, sigma): (Vec<f32>, Vec<f32>) = (mu, sigma);
        Ok(Self {
            range: LatentRange { mu: mu.repeat(k), sigma: sigma.repeat(k), b: 1.0 },
            env,
            k,
        })
    }
}

impl Representation for Identity {
    fn name(&self) -> &'static str {
        if self.k == 1 { "identity" } else { "chunks" }
    }

    fn k(&self) -> usize {
        self.k
    }

    fn latent_dim(&self) -> usize {
        self.k * self.env.act_dim
    }

    fn env(&self) -> &EnvDims {
        &self.env
    }

    fn encode(&self, states: &[f32], chunks: &[f32], n: usize) -> Result<Vec<f32>, ReprError> {
        check_states(states, n, self.env.obs_dim)?;
        if chunks.len() != n * self.latent_dim() {
            return Err(ReprError::Shape {
                what: "chunks to encode",
                expected: (n * self.latent_dim()).to_string(),
                found: chunks.len().to_string(),
            });
        }
        Ok(chunks.to_vec())
    }

    fn decode(&self, states: &[f32], latents: &[f32], n: usize) -> Result<Vec<f32>, ReprError> {
        check_states(states, n, self.env.obs_dim)?;
        let act_dim = self.env.act_dim;
        if latents.len() != n * self.latent_dim() {
            return Err(ReprError::Shape {
                what: "latents to decode",
                expected: (n * self.latent_dim()).to_string(),
                found: latents.len().to_string(),
            });
        }
        Ok(latents
            .iter()
            .enumerate()
            .map(|(i, &x)| x.clamp(self.env.act_low[i % act_dim], self.env.act_high[i % act_dim]))
            .collect())
    }

    fn range(&self) -> &LatentRange {
        &self.range
    }

    fn pretrain(
        &mut self,
        _sampler: &mut ChunkSampler<'_>,
        _rng: &mut dyn RngCore,
    ) -> Result<PretrainReport, ReprError> {
        Ok(PretrainReport::default())
    }

    fn periodic_update(
        &mut self,
        _sampler: &mut ChunkSampler<'_>,
        _rng: &mut dyn RngCore,
    ) -> Result<ReprMetrics, ReprError> {
        Ok(ReprMetrics::default())
    }

    fn random_chunk_latent(&self, chunk: &[f32], out: &mut [f32]) -> bool {
        // `z` is the action in standardised coordinates, so a random chunk is valid experience
        // for `D` once its `z` is written.
        let range = self.range();
        for (j, zj) in out.iter_mut().enumerate() {
            *zj = ((chunk[j] - range.mu[j]) / range.sigma[j]).clamp(-range.b, range.b);
        }
        true
    }

    fn decoder_layout(&self) -> DecoderLayout {
        DecoderLayout::Identity
    }

    fn export_into(&self, layout: &SnapshotLayout, snapshot: &mut [f32]) -> Result<(), ReprError> {
        super::export_with_decoder(self, [], layout, snapshot)
    }

    /// Nothing is learnt: the state is the env's dims and bounds and `k`, checked on load
    /// (a frame of kind [`IDENTITY_STATE_KIND`] or [`CHUNKS_STATE_KIND`] with one structured
    /// section).
    fn state_to_bytes(&self) -> Vec<u8> {
        let head = StateHead {
            obs_dim: self.env.obs_dim,
            act_dim: self.env.act_dim,
            act_low: self.env.act_low.clone(),
            act_high: self.env.act_high.clone(),
            k: self.k,
        };
        frame::to_vec(self.state_kind(), |w| w.structured(&head))
    }

    fn load_state(&mut self, bytes: &[u8]) -> Result<(), ReprError> {
        let kind = self.state_kind();
        let file = if self.k == 1 { "identity representation state" } else { "raw-chunk representation state" };
        let mut r = FrameReader::open_slice(bytes, kind, file)?;
        let head: StateHead = r.structured("head: env, k")?;
        r.finish()?;
        if head.k != self.k {
            return Err(state::bad("k", self.k.to_string(), head.k.to_string()));
        }
        let found = (head.obs_dim, head.act_dim, head.act_low, head.act_high);
        let expected = (self.env.obs_dim, self.env.act_dim, self.env.act_low.clone(), self.env.act_high.clone());
        if found != expected {
            return Err(state::bad("env (obs_dim, act_dim, low, high)", format!("{expected:?}"), format!("{found:?}")));
        }
        Ok(())
    }
}

impl Identity {
    fn state_kind(&self) -> &'static Kind {
        if self.k == 1 { &IDENTITY_STATE_KIND } else { &CHUNKS_STATE_KIND }
    }
}

/// The identity state's frame ([`crate::frame`]). 2: the frame (1 had its own layout and an
/// FNV-1a checksum).
pub const IDENTITY_STATE_KIND: Kind = Kind {
    magic: *b"IDREPR\0\0",
    version: 2,
    name: "an identity representation state",
    old_version_hint: " (it was written by an older build: start a new run)",
};

/// The raw-chunk identity's ([`Identity::over_chunks`]) state frame; versions as
/// [`IDENTITY_STATE_KIND`].
pub const CHUNKS_STATE_KIND: Kind = Kind {
    magic: *b"CHREPR\0\0",
    version: 2,
    name: "a raw-chunk representation state",
    old_version_hint: " (it was written by an older build: start a new run)",
};

/// The whole identity state.
#[derive(Serialize, Deserialize)]
struct StateHead {
    obs_dim: usize,
    act_dim: usize,
    act_low: Vec<f32>,
    act_high: Vec<f32>,
    k: usize,
}
