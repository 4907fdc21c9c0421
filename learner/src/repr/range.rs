//! The adaptive range `(μ, σ, b)` (paper appendix A.1, "Adaptive Constraint").
//!
//! After stage 1 and after every periodic update, a large batch of chunks is encoded;
//! `μ_d`, `σ_d` are the per-dimension mean and standard deviation of `c̄`, and
//! `b = max_{n,d} |(c̄_{n,d} − μ_d) / σ_d|`. The latent policy outputs `z ∈ [−b, b]^latent_dim`
//! (`b · tanh`) and actors decode `c̄ = μ + σ ⊙ z`.
//!
//! # Deviations and decisions
//! - `σ` is the unbiased (`n − 1`) standard deviation, PyTorch's `Tensor.std` default, floored
//!   at `sigma_floor` so that a collapsed latent dimension cannot divide by zero.
//! - Computed in `f64` on the host from the encoded batch: it is `O(n · latent_dim)`, negligible
//!   beside the encoding itself.

/// `(μ, σ, b)`: the box the latent policy acts in, in standardised coordinates.
#[derive(Debug, Clone, PartialEq)]
pub struct LatentRange {
    /// `[latent_dim]`
    pub mu: Vec<f32>,
    /// `[latent_dim]`
    pub sigma: Vec<f32>,
    pub b: f32,
}

impl LatentRange {
    /// The fixed range of the "w/o adaptive constraint" ablation: `μ = 0`, `σ = 1`.
    pub fn fixed(latent_dim: usize, b: f32) -> Self {
        Self {
            mu: vec![0.0; latent_dim],
            sigma: vec![1.0; latent_dim],
            b,
        }
    }

    pub fn latent_dim(&self) -> usize {
        self.mu.len()
    }

    /// Computes `(μ, σ, b)` from encoded latents `[n, latent_dim]` (row-major), `n ≥ 2`.
    pub fn from_latents(latents: &[f32], latent_dim: usize, sigma_floor: f32) -> Self {
        let n = latents.len() / latent_dim;
        assert!(n >= 2, "the adaptive range needs at least 2 latents, found {n}");
        let mut mean = vec![0.0f64; latent_dim];
        for row in latents.chunks_exact(latent_dim) {
            for (m, &v) in mean.iter_mut().zip(row) {
                *m += f64::from(v);
            }
        }
        for m in &mut mean {
            *m /= n as f64;
        }
        let mut var = vec![0.0f64; latent_dim];
        for row in latents.chunks_exact(latent_dim) {
            for ((s, &v), m) in var.iter_mut().zip(row).zip(&mean) {
                let d = f64::from(v) - m;
                *s += d * d;
            }
        }
        let sigma: Vec<f64> = var
            .iter()
            .map(|s| (s / (n - 1) as f64).sqrt().max(f64::from(sigma_floor)))
            .collect();
        let mut b = 0.0f64;
        for row in latents.chunks_exact(latent_dim) {
            for ((&v, m), s) in row.iter().zip(&mean).zip(&sigma) {
                b = b.max(((f64::from(v) - m) / s).abs());
            }
        }
        Self {
            mu: mean.iter().map(|&m| m as f32).collect(),
            sigma: sigma.iter().map(|&s| s as f32).collect(),
            b: b as f32,
        }
    }

    /// `c̄ = μ + σ ⊙ z` over rows `[n, latent_dim]`.
    pub fn latent_from_z(&self, z: &[f32]) -> Vec<f32> {
        z.chunks_exact(self.latent_dim())
            .flat_map(|row| {
                row.iter()
                    .zip(&self.mu)
                    .zip(&self.sigma)
                    .map(|((z, m), s)| m + s * z)
            })
            .collect()
    }
}
