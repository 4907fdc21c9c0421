//! Batched, allocation-free inference over one weights snapshot: the latent policy, the
//! exploration noise, the adaptive range and the decoder (ACR.md "Stage 2", acting).
//!
//! At a chunk boundary, for the `n` envs of an actor at once:
//! 1. `z = b · tanh(π_ω(s))`                        // [n, latent_dim]
//! 2. `z ← clip(z + ε, −b, b)`, `ε ~ N(0, (σ_expl · b)²)` ([`explore`], per env, own RNG)
//! 3. `c̄ = μ + σ ⊙ z`                              // [n, latent_dim]
//! 4. `c = D_ψ(c̄)`, squashed into the action box    // [n, k, act_dim]
//!
//! The arithmetic is exactly that of `protocol::snapshot::Snapshot::{policy, latent_from_z,
//! decode}` (the same `mlp_forward`, the same output maps, in the same order), so a chunk an
//! actor sends can be recomputed bit for bit from its state and the snapshot. What differs is
//! that the layouts and section ranges are computed once here: `Snapshot`'s accessors rebuild
//! the `MlpLayout`s (small `Vec`s) on every call, which would allocate at every chunk boundary.
//!
//! # Deviations and decisions
//! - The Gaussian noise is drawn with the Box–Muller transform in `f64` (one pair of uniforms
//!   per draw, the cosine branch), like the envs' reset noise, because rand 0.9 has no normal
//!   distribution without `rand_distr`. `ε = (σ_expl · b) · n` is formed in `f32`.
//! - The `b` used for the noise scale and the clip is the snapshot's own `b` entry, the same
//!   value the policy's `b · tanh` used.

use protocol::snapshot::{
    DecoderLayout, ForwardScratch, MlpLayout, SnapshotError, SnapshotLayout, SnapshotSections,
    mlp_forward, squash_to_bounds,
};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// One draw of N(0, 1) by the Box–Muller transform.
pub fn standard_normal(rng: &mut ChaCha8Rng) -> f64 {
    // 1 − U lies in (0, 1], so the logarithm is finite.
    let u1 = 1.0 - rng.random::<f64>();
    let u2 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// Exploration (ACR.md stage 2): `z ← clip(z + ε, −b, b)` with `ε ~ N(0, (σ_expl · b)²)`, one
/// draw per latent dimension, in order. // z: [latent_dim]
pub fn explore(z: &mut [f32], b: f32, expl_noise: f32, rng: &mut ChaCha8Rng) {
    let scale = expl_noise * b;
    for v in z.iter_mut() {
        let eps = scale * standard_normal(rng) as f32;
        *v = (*v + eps).clamp(-b, b);
    }
}

/// A uniform random chunk (stage 1, `D_r`): `k` independent actions, each entry uniform in
/// `[low, high]`, drawn action by action. // actions: [k, act_dim]
pub fn random_chunk(actions: &mut [f32], low: &[f32], high: &[f32], rng: &mut ChaCha8Rng) {
    for action in actions.chunks_mut(low.len()) {
        for (a, (&lo, &hi)) in action.iter_mut().zip(low.iter().zip(high)) {
            *a = rng.random_range(lo..=hi);
        }
    }
}

/// The buffers and cached layout of batched inference for up to `max_rows` envs.
#[derive(Debug, Clone)]
pub struct BatchedPolicy {
    layout: SnapshotLayout,
    sections: SnapshotSections,
    policy_mlp: MlpLayout,
    decoder_mlp: Option<MlpLayout>,
    scratch: ForwardScratch,
    max_rows: usize,
    /// States `s_t`, written by the caller. // [max_rows, obs_dim]
    obs: Vec<f32>,
    /// Latent actions `z`. // [max_rows, latent_dim]
    z: Vec<f32>,
    /// `c̄ = μ + σ ⊙ z`. // [max_rows, latent_dim]
    latent: Vec<f32>,
    /// Decoded chunks `c`. // [max_rows, k, act_dim]
    chunks: Vec<f32>,
}

impl BatchedPolicy {
    /// Buffers for `max_rows` envs of `layout` (which must be valid).
    pub fn new(layout: &SnapshotLayout, max_rows: usize) -> Result<Self, SnapshotError> {
        layout.validate()?;
        Ok(Self {
            sections: layout.sections(),
            policy_mlp: layout.policy_mlp(),
            decoder_mlp: layout.decoder_mlp(),
            scratch: ForwardScratch::new(layout, max_rows),
            max_rows,
            obs: vec![0.0; max_rows * layout.obs_dim],
            z: vec![0.0; max_rows * layout.latent_dim],
            latent: vec![0.0; max_rows * layout.latent_dim],
            chunks: vec![0.0; max_rows * layout.k * layout.act_dim],
            layout: layout.clone(),
        })
    }

    pub fn layout(&self) -> &SnapshotLayout {
        &self.layout
    }

    fn check(&self, snapshot: &[f32], rows: usize) -> Result<(), SnapshotError> {
        if snapshot.len() != self.sections.len {
            return Err(SnapshotError::Length {
                expected: self.sections.len,
                found: snapshot.len(),
            });
        }
        if rows > self.max_rows {
            return Err(SnapshotError::ScratchTooSmall {
                capacity: self.max_rows,
                rows,
            });
        }
        Ok(())
    }

    /// The snapshot's `b`.
    pub fn b(&self, snapshot: &[f32]) -> f32 {
        snapshot[self.sections.b]
    }

    /// Row `row` of the state buffer, to be filled before [`BatchedPolicy::policy`]. // [obs_dim]
    pub fn obs_row_mut(&mut self, row: usize) -> &mut [f32] {
        let d = self.layout.obs_dim;
        &mut self.obs[row * d..(row + 1) * d]
    }

    /// Row `row` of `z`. // [latent_dim]
    pub fn z_row(&self, row: usize) -> &[f32] {
        let d = self.layout.latent_dim;
        &self.z[row * d..(row + 1) * d]
    }

    /// Row `row` of `z`, for the exploration noise. // [latent_dim]
    pub fn z_row_mut(&mut self, row: usize) -> &mut [f32] {
        let d = self.layout.latent_dim;
        &mut self.z[row * d..(row + 1) * d]
    }

    /// Row `row` of the decoded chunks. // [k, act_dim]
    pub fn chunk_row(&self, row: usize) -> &[f32] {
        let d = self.layout.k * self.layout.act_dim;
        &self.chunks[row * d..(row + 1) * d]
    }

    /// Step 1: `z = b · tanh(π_ω(s))` for the first `rows` states.
    pub fn policy(&mut self, snapshot: &[f32], rows: usize) -> Result<(), SnapshotError> {
        self.check(snapshot, rows)?;
        let (obs_dim, latent_dim) = (self.layout.obs_dim, self.layout.latent_dim);
        let z = &mut self.z[..rows * latent_dim]; // [rows, latent_dim]
        mlp_forward(
            &self.policy_mlp,
            &snapshot[self.sections.policy.clone()],
            &self.obs[..rows * obs_dim],
            rows,
            &mut self.scratch,
            z,
        )?;
        let b = snapshot[self.sections.b];
        for v in z.iter_mut() {
            *v = b * v.tanh();
        }
        Ok(())
    }

    /// Steps 3 and 4: `c = D_ψ(μ + σ ⊙ z)` for the first `rows` rows of `z` (left unchanged).
    pub fn decode(&mut self, snapshot: &[f32], rows: usize) -> Result<(), SnapshotError> {
        self.check(snapshot, rows)?;
        let s = &self.sections;
        let (latent_dim, act_dim) = (self.layout.latent_dim, self.layout.act_dim);
        let latent = &mut self.latent[..rows * latent_dim]; // [rows, latent_dim]
        latent.copy_from_slice(&self.z[..rows * latent_dim]);
        let (mu, sigma) = (&snapshot[s.mu.clone()], &snapshot[s.sigma.clone()]);
        for row in latent.chunks_mut(latent_dim) {
            for ((v, m), sd) in row.iter_mut().zip(mu).zip(sigma) {
                *v = m + sd * *v;
            }
        }
        let (low, high) = (&snapshot[s.act_low.clone()], &snapshot[s.act_high.clone()]);
        let chunks = &mut self.chunks[..rows * self.layout.k * act_dim]; // [rows, k, act_dim]
        match (&self.layout.decoder, &self.decoder_mlp) {
            (DecoderLayout::Mlp { .. }, Some(mlp)) => {
                mlp_forward(mlp, &snapshot[s.decoder.clone()], latent, rows, &mut self.scratch, chunks)?;
                squash_to_bounds(chunks, low, high);
            }
            _ => {
                // Identity (k = 1, latent_dim = act_dim): clamp into the box.
                for (out_row, in_row) in chunks.chunks_mut(act_dim).zip(latent.chunks(latent_dim)) {
                    for (j, (o, &x)) in out_row.iter_mut().zip(in_row).enumerate() {
                        *o = x.clamp(low[j], high[j]);
                    }
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::snapshot::Snapshot;
    use rand::SeedableRng;

    fn layout(decoder: DecoderLayout, k: usize) -> SnapshotLayout {
        SnapshotLayout {
            obs_dim: 5,
            act_dim: 3,
            k,
            latent_dim: 3,
            policy_hidden: vec![16, 8],
            decoder,
        }
    }

    fn values(layout: &SnapshotLayout, seed: u64) -> Vec<f32> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut v: Vec<f32> = (0..layout.len()).map(|_| rng.random_range(-0.5..0.5)).collect();
        let s = layout.sections();
        v[s.sigma.clone()].iter_mut().for_each(|x| *x = x.abs() + 0.5);
        v[s.b] = 1.7;
        v[s.act_low.clone()].copy_from_slice(&[-1.0, -2.0, -0.5]);
        v[s.act_high.clone()].copy_from_slice(&[1.0, 2.0, 0.25]);
        v
    }

    /// The batched path equals `Snapshot`'s row-by-row forward bit for bit.
    #[test]
    fn batched_forward_equals_the_snapshot_forward() {
        for (decoder, k) in [(DecoderLayout::Mlp { hidden: vec![12] }, 4), (DecoderLayout::Identity, 1)] {
            let l = layout(decoder, k);
            let data = values(&l, 3);
            let snap = Snapshot::new(&l, &data).unwrap();
            let rows = 3;
            let mut batched = BatchedPolicy::new(&l, 4).unwrap();
            let obs: Vec<f32> = (0..rows * 5).map(|i| (i as f32 * 0.37).sin() * 3.0).collect();
            for r in 0..rows {
                batched.obs_row_mut(r).copy_from_slice(&obs[r * 5..(r + 1) * 5]);
            }
            batched.policy(&data, rows).unwrap();
            batched.decode(&data, rows).unwrap();
            let mut scratch = ForwardScratch::new(&l, 1);
            for r in 0..rows {
                let mut z = vec![0.0; 3];
                snap.policy(&obs[r * 5..(r + 1) * 5], 1, &mut scratch, &mut z).unwrap();
                assert_eq!(batched.z_row(r), &z[..]);
                snap.latent_from_z(&mut z);
                let mut chunk = vec![0.0; k * 3];
                snap.decode(&z, 1, &mut scratch, &mut chunk).unwrap();
                assert_eq!(batched.chunk_row(r), &chunk[..]);
            }
        }
    }

    #[test]
    fn noise_is_clipped_to_the_box_and_reproducible() {
        let mut a = ChaCha8Rng::seed_from_u64(9);
        let mut b = ChaCha8Rng::seed_from_u64(9);
        let mut z1 = [0.0f32, 1.4, -1.4, 0.1];
        let mut z2 = z1;
        explore(&mut z1, 1.5, 0.5, &mut a);
        explore(&mut z2, 1.5, 0.5, &mut b);
        assert_eq!(z1, z2);
        assert!(z1.iter().all(|v| (-1.5..=1.5).contains(v)));
        assert_ne!(z1, [0.0, 1.4, -1.4, 0.1]);
        // Zero noise leaves z alone (but still clips).
        let mut z3 = [0.3f32, 2.0];
        explore(&mut z3, 1.5, 0.0, &mut a);
        assert_eq!(z3, [0.3, 1.5]);
    }

    #[test]
    fn standard_normal_has_unit_moments() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let n = 200_000;
        let draws: Vec<f64> = (0..n).map(|_| standard_normal(&mut rng)).collect();
        let mean = draws.iter().sum::<f64>() / n as f64;
        let var = draws.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        assert!(mean.abs() < 0.01 && (var - 1.0).abs() < 0.01, "mean {mean} var {var}");
    }

    #[test]
    fn random_chunks_stay_inside_the_bounds() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let mut chunk = [0.0f32; 4 * 2];
        random_chunk(&mut chunk, &[-1.0, 0.0], &[1.0, 3.0], &mut rng);
        for a in chunk.chunks(2) {
            assert!((-1.0..=1.0).contains(&a[0]) && (0.0..=3.0).contains(&a[1]));
        }
    }
}
