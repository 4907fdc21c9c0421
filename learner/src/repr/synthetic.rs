//! A synthetic chunk MDP for asking what a representation's objective keeps (issue 14).
//!
//! States `s ∈ R^obs_dim` are drawn `N(0, 1)`; a chunk `c ∈ [−1, 1]^{k × act_dim}` moves the
//! state by a fixed linear map, `s_{t+k} = s_t + M · vec(c)`; the chunk reward
//! `R_{s_t}^c = −‖s_t‖² / obs_dim` depends on the state alone. So the reward part of `d̂`
//! (Eq. 3) carries nothing about the chunk, and the only thing that tells chunks apart is
//! their effect `M · vec(c)` — which is what a latent policy needs of its chunks. Pure: batches
//! come from a caller's random source.
//!
//! [`effect_fidelity`] measures what a representation kept: from the same state, the mean
//! distance between the effect of `c` and of `D(E(c))`, over the mean distance between the
//! effects of `c` and of an independent chunk `c'`. 0: every decoded chunk has its original's
//! effect; about 1: the decoded chunks have nothing left of it.

// A standard normal draw: Box–Muller from two `random_range` uniforms.
use protocol::draws::standard_normal_ranged as normal;
use rand::{Rng, RngCore};

use super::{EnvDims, ReprError, Representation};
use crate::batch::ChunkBatch;

/// The MDP: its sizes and its effect matrix `M: [obs_dim, k · act_dim]`.
#[derive(Debug, Clone)]
pub struct ChunkMdp {
    pub obs_dim: usize,
    pub act_dim: usize,
    pub k: usize,
    /// Row-major `[obs_dim, k · act_dim]`.
    pub effect: Vec<f32>,
}

impl ChunkMdp {
    /// A random effect matrix, entries `N(0, 1 / (k · act_dim))` so that an effect has about
    /// unit size per state dimension, drawn from `rng`.
    pub fn new(obs_dim: usize, act_dim: usize, k: usize, rng: &mut dyn RngCore) -> Self {
        let cols = k * act_dim;
        let scale = (1.0 / cols as f64).sqrt();
        let effect = (0..obs_dim * cols).map(|_| (normal(rng) * scale) as f32).collect();
        Self { obs_dim, act_dim, k, effect }
    }

    /// The action bounds: `[−1, 1]` in every dimension.
    pub fn env_dims(&self) -> EnvDims {
        EnvDims {
            obs_dim: self.obs_dim,
            act_dim: self.act_dim,
            act_low: vec![-1.0; self.act_dim],
            act_high: vec![1.0; self.act_dim],
        }
    }

    /// `M · vec(c)` for one chunk. `[obs_dim]`
    pub fn effect_of(&self, chunk: &[f32]) -> Vec<f32> {
        let cols = self.k * self.act_dim;
        self.effect.chunks_exact(cols).map(|row| row.iter().zip(chunk).map(|(m, c)| m * c).sum()).collect()
    }

    /// `n` uniformly random chunks. `[n, k, act_dim]`
    pub fn random_chunks(&self, n: usize, rng: &mut dyn RngCore) -> Vec<f32> {
        (0..n * self.k * self.act_dim).map(|_| rng.random_range(-1.0f32..1.0)).collect()
    }

    /// A batch of `n` transitions with uniformly random chunks, as `D_r` would give.
    pub fn batch(&self, n: usize, rng: &mut dyn RngCore) -> ChunkBatch {
        let s_t: Vec<f32> = (0..n * self.obs_dim).map(|_| normal(rng) as f32).collect();
        let chunk = self.random_chunks(n, rng);
        let kd = self.k * self.act_dim;
        let mut s_tk = s_t.clone();
        let mut reward_sum = Vec::with_capacity(n);
        for i in 0..n {
            let s = &s_t[i * self.obs_dim..(i + 1) * self.obs_dim];
            reward_sum.push(-s.iter().map(|v| v * v).sum::<f32>() / self.obs_dim as f32);
            let e = self.effect_of(&chunk[i * kd..(i + 1) * kd]);
            for (out, d) in s_tk[i * self.obs_dim..(i + 1) * self.obs_dim].iter_mut().zip(e) {
                *out += d;
            }
        }
        ChunkBatch { n, k: self.k, obs_dim: self.obs_dim, act_dim: self.act_dim, s_t, chunk, reward_sum, s_tk }
    }
}

/// `E‖M(D(E(c)) − c)‖ / E‖M(c' − c)‖` over `n` random chunks `c` and independent `c'` (see the
/// module docs).
pub fn effect_fidelity(
    mdp: &ChunkMdp,
    repr: &dyn Representation,
    n: usize,
    rng: &mut dyn RngCore,
) -> Result<f64, ReprError> {
    let c = mdp.random_chunks(n, rng);
    let other = mdp.random_chunks(n, rng);
    // The synthetic MDP has no state: every chunk starts from the same all-zero `s_t`.
    let states = vec![0.0; n * repr.env().obs_dim];
    let decoded = repr.decode(&states, &repr.encode(&states, &c, n)?, n)?;
    let kd = mdp.k * mdp.act_dim;
    let dist = |a: &[f32], b: &[f32]| {
        let (ea, eb) = (mdp.effect_of(a), mdp.effect_of(b));
        ea.iter().zip(&eb).map(|(x, y)| f64::from(x - y).powi(2)).sum::<f64>().sqrt()
    };
    let (mut kept, mut baseline) = (0.0, 0.0);
    for i in 0..n {
        let row = i * kd..(i + 1) * kd;
        kept += dist(&c[row.clone()], &decoded[row.clone()]);
        baseline += dist(&c[row.clone()], &other[row]);
    }
    Ok(kept / baseline)
}
