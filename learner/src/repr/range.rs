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
//! - `b` may be a quantile instead of the maximum (`acr.range_quantile < 1`): the `q`-quantile
//!   of `|(c̄_{n,d} − μ_d) / σ_d|` over all `n · latent_dim` values (nearest rank). With the
//!   maximum, most of the box `[−b, b]^latent_dim` lies where no reference chunk's latent
//!   lies, and the decoder there extrapolates (measured on Striker: latents uniform over the box
//!   decoded to chunks harsher than uniform random ones; see `examples/probe_repr.rs`).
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

    /// Computes `(μ, σ, b)` from encoded latents `[n, latent_dim]` (row-major), `n ≥ 2`, with
    /// `b` the maximum of `|z|` (the paper's), or its `quantile`-quantile when `quantile < 1`.
    pub fn from_latents(latents: &[f32], latent_dim: usize, sigma_floor: f32) -> Self {
        Self::from_latents_quantile(latents, latent_dim, sigma_floor, 1.0)
    }

    /// [`LatentRange::from_latents`] with `b` the `quantile`-quantile (nearest rank, `0 <
    /// quantile ≤ 1`; 1 is the maximum) of `|z|` over all `n · latent_dim` values.
    pub fn from_latents_quantile(latents: &[f32], latent_dim: usize, sigma_floor: f32, quantile: f64) -> Self {
        assert!(quantile > 0.0 && quantile <= 1.0, "range quantile {quantile} outside (0, 1]");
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
        let mut abs_z = Vec::with_capacity(latents.len());
        for row in latents.chunks_exact(latent_dim) {
            for ((&v, m), s) in row.iter().zip(&mean).zip(&sigma) {
                abs_z.push(((f64::from(v) - m) / s).abs());
            }
        }
        let b = if quantile >= 1.0 {
            abs_z.iter().copied().fold(0.0f64, f64::max)
        } else {
            // Nearest rank: the smallest value with at least `quantile · len` values ≤ it.
            let rank = ((quantile * abs_z.len() as f64).ceil() as usize).clamp(1, abs_z.len());
            let (_, v, _) = abs_z.select_nth_unstable_by(rank - 1, f64::total_cmp);
            *v
        };
        Self {
            mu: mean.iter().map(|&m| m as f32).collect(),
            sigma: sigma.iter().map(|&s| s as f32).collect(),
            b: b as f32,
        }
    }

    /// `z = clip((c̄ − μ) / σ, −b, b)` in place over rows `[n, latent_dim]`: the standardised
    /// coordinates of raw latents, inside the box the policy acts in (a relabelled chunk whose
    /// latent lies outside the box is given the nearest latent the policy can choose).
    pub fn standardise(&self, latents: &mut [f32]) {
        for row in latents.chunks_exact_mut(self.latent_dim()) {
            for ((v, m), s) in row.iter_mut().zip(&self.mu).zip(&self.sigma) {
                *v = ((*v - m) / s).clamp(-self.b, self.b);
            }
        }
    }

    /// The moving average of `acr.range_update = "tracked"`: each of `μ_d`, `σ_d` and `b` moved
    /// `rate` of the way from `self` to `fresh` (`0 < rate ≤ 1`; 1 gives `fresh`).
    pub fn tracked_towards(&self, fresh: &LatentRange, rate: f64) -> LatentRange {
        assert_eq!(self.latent_dim(), fresh.latent_dim(), "ranges of different latent sizes");
        let blend = |old: f32, new: f32| (f64::from(old) + rate * (f64::from(new) - f64::from(old))) as f32;
        LatentRange {
            mu: self.mu.iter().zip(&fresh.mu).map(|(&o, &n)| blend(o, n)).collect(),
            sigma: self.sigma.iter().zip(&fresh.sigma).map(|(&o, &n)| blend(o, n)).collect(),
            b: blend(self.b, fresh.b),
        }
    }

    /// Re-expresses standardised rows `z` (`[n, latent_dim]`) of the range `from` in this
    /// range's coordinates, in place: `z' = clip((μ_from + σ_from z − μ) / σ, −b, b)`, the same
    /// raw latent `c̄` where it lies inside this range's box (`acr.remap_stored_z`).
    pub fn rebase_from(&self, from: &LatentRange, z: &mut [f32]) {
        assert_eq!(self.latent_dim(), from.latent_dim(), "ranges of different latent sizes");
        for row in z.chunks_exact_mut(self.latent_dim()) {
            for (d, v) in row.iter_mut().enumerate() {
                let latent = from.mu[d] + from.sigma[d] * *v;
                *v = ((latent - self.mu[d]) / self.sigma[d]).clamp(-self.b, self.b);
            }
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

/// HyAR's bounds from sorted values: with `border = ⌊p · n / 100⌋`, the lower bound is the
/// `border`-th smallest value and the upper the `border`-th largest (the official `z_range`:
/// `sorted[border]`, `sorted[−border − 1]`).
pub fn percentile_bounds(sorted: &[f32], p: f32) -> (f32, f32) {
    let n = sorted.len();
    let border = ((p as f64 * n as f64 / 100.0).floor() as usize).min((n - 1) / 2);
    (sorted[border], sorted[n - 1 - border])
}

impl LatentRange {
    /// HyAR's latent constraint over `latents: [n, latent_dim]`: per dimension the
    /// `percentile`-th and `(100 − percentile)`-th percentiles ([`percentile_bounds`]), onto
    /// which the policy's `[−1, 1]` maps linearly: `μ_d = (P_hi + P_lo) / 2`, `σ_d = (P_hi −
    /// P_lo) / 2` (floored at `1e-6`), `b = 1`. The CVAE's, PGRA's and MERLION's range.
    pub fn from_percentiles(latents: &[f32], latent_dim: usize, percentile: f32) -> Self {
        let (mut mu, mut sigma) = (Vec::with_capacity(latent_dim), Vec::with_capacity(latent_dim));
        for d in 0..latent_dim {
            let mut col: Vec<f32> = latents.iter().skip(d).step_by(latent_dim).copied().collect();
            col.sort_by(f32::total_cmp);
            let (lo, hi) = percentile_bounds(&col, percentile);
            mu.push(0.5 * (hi + lo));
            sigma.push((0.5 * (hi - lo)).max(1e-6));
        }
        Self { mu, sigma, b: 1.0 }
    }
}

/// Per-dimension mean and standard deviation (unbiased; a zero deviation becomes 1, as DynE's
/// official `std[std == 0] = 1`) of `rows: [n, d]`: the whitening of DynE's effect and latent
/// and of the CVAE's state residual.
pub(crate) fn whitening(rows: &[f32], d: usize) -> (Vec<f32>, Vec<f32>) {
    let n = rows.len() / d;
    let mut mean = vec![0.0f64; d];
    for row in rows.chunks_exact(d) {
        for (m, &v) in mean.iter_mut().zip(row) {
            *m += f64::from(v);
        }
    }
    mean.iter_mut().for_each(|m| *m /= n as f64);
    let mut var = vec![0.0f64; d];
    for row in rows.chunks_exact(d) {
        for ((s, &v), m) in var.iter_mut().zip(row).zip(&mean) {
            *s += (f64::from(v) - m).powi(2);
        }
    }
    let std = var.iter().map(|s| (s / (n.max(2) - 1) as f64).sqrt()).map(|s| if s > 0.0 { s } else { 1.0 });
    (mean.iter().map(|&m| m as f32).collect(), std.map(|s| s as f32).collect())
}
