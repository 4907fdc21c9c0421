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

use protocol::snapshot::{DecoderLayout, SnapshotLayout};
use rand::RngCore;

use super::range::LatentRange;
use super::state::{self, StateReader, StateWriter};
use super::{
    ChunkSampler, EnvDims, PretrainReport, ReprError, ReprMetrics, Representation, check_env,
    write_range_and_bounds,
};

#[derive(Debug, Clone)]
pub struct Identity {
    env: EnvDims,
    range: LatentRange,
}

impl Identity {
    pub fn new(env: EnvDims) -> Result<Self, ReprError> {
        check_env(&env)?;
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
        Ok(Self {
            env,
            range: LatentRange { mu, sigma, b: 1.0 },
        })
    }
}

impl Representation for Identity {
    fn name(&self) -> &'static str {
        "identity"
    }

    fn k(&self) -> usize {
        1
    }

    fn latent_dim(&self) -> usize {
        self.env.act_dim
    }

    fn env(&self) -> &EnvDims {
        &self.env
    }

    fn encode(&self, chunks: &[f32], n: usize) -> Result<Vec<f32>, ReprError> {
        if chunks.len() != n * self.env.act_dim {
            return Err(ReprError::Shape {
                what: "chunks to encode",
                expected: (n * self.env.act_dim).to_string(),
                found: chunks.len().to_string(),
            });
        }
        Ok(chunks.to_vec())
    }

    fn decode(&self, latents: &[f32], n: usize) -> Result<Vec<f32>, ReprError> {
        let act_dim = self.env.act_dim;
        if latents.len() != n * act_dim {
            return Err(ReprError::Shape {
                what: "latents to decode",
                expected: (n * act_dim).to_string(),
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

    fn decoder_layout(&self) -> DecoderLayout {
        DecoderLayout::Identity
    }

    fn export_into(&self, layout: &SnapshotLayout, snapshot: &mut [f32]) -> Result<(), ReprError> {
        let expected = self.snapshot_layout(&layout.policy_hidden);
        if &expected != layout {
            return Err(ReprError::Shape {
                what: "snapshot layout",
                expected: format!("{expected:?}"),
                found: format!("{layout:?}"),
            });
        }
        write_range_and_bounds(layout, snapshot, &self.range, &self.env)
    }

    /// Nothing is learnt: the state is the env's dims and bounds, checked on load.
    fn state_to_bytes(&self) -> Vec<u8> {
        let mut w = StateWriter::new(&IDENTITY_MAGIC, IDENTITY_STATE_VERSION);
        w.u64(self.env.obs_dim as u64);
        w.u64(self.env.act_dim as u64);
        w.f32s(&self.env.act_low);
        w.f32s(&self.env.act_high);
        w.finish()
    }

    fn load_state(&mut self, bytes: &[u8]) -> Result<(), ReprError> {
        let mut r = StateReader::open(bytes, &IDENTITY_MAGIC, IDENTITY_STATE_VERSION, "an identity representation state")?;
        let found = (r.u64("obs_dim")? as usize, r.u64("act_dim")? as usize, r.f32s("act_low")?, r.f32s("act_high")?);
        r.end()?;
        let expected = (self.env.obs_dim, self.env.act_dim, self.env.act_low.clone(), self.env.act_high.clone());
        if found != expected {
            return Err(state::bad("env (obs_dim, act_dim, low, high)", format!("{expected:?}"), format!("{found:?}")));
        }
        Ok(())
    }
}

const IDENTITY_MAGIC: [u8; 8] = *b"IDREPR\0\0";
const IDENTITY_STATE_VERSION: u32 = 1;
