//! The one home of the standard-normal draws (Box–Muller; rand 0.9 has no normal distribution
//! without `rand_distr`), shared by the actors and the learner.
//!
//! Three variants exist because three random streams were drawn three ways before they met
//! here, and every stream must stay bit-identical (the actor chunks are compared bit for bit
//! against a replay, and runs are reproducible from their seeds). Each consumes exactly two
//! uniforms and keeps no second value (the sine half of Box–Muller is thrown away):
//!
//! - [`standard_normal`]: `f64`, `u1 = 1 − U`, `u2 = U` with `U = rng.random::<f64>()` (53
//!   bits). The actors' exploration noise and the envs' reset noise.
//! - [`standard_normal_f32`]: the same in `f32` throughout (`U = rng.random::<f32>()`, 24
//!   bits; `ln`, `sqrt`, `cos` in `f32`). TD3's target-policy smoothing and exploration noise.
//! - [`standard_normal_ranged`]: `f64`, `u1` from `random_range(ε..1)` and `u2` from
//!   `random_range(0..1)` (rand's `UniformFloat`, which draws differently from `random`). The
//!   learner's synthetic representation data.

use rand::Rng;

/// One `N(0, 1)` draw in `f64`: `√(−2 ln(1 − U₁)) · cos(2π U₂)`, `U = rng.random::<f64>()`.
pub fn standard_normal<R: Rng + ?Sized>(rng: &mut R) -> f64 {
    // 1 − U lies in (0, 1], so the logarithm is finite.
    let u1 = 1.0 - rng.random::<f64>();
    let u2 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// One `N(0, 1)` draw computed in `f32` from two `rng.random::<f32>()` uniforms (the formula
/// of [`standard_normal`], every step in single precision).
pub fn standard_normal_f32<R: Rng + ?Sized>(rng: &mut R) -> f32 {
    // u1 in (0, 1] so that ln(u1) is finite.
    let u1: f32 = 1.0 - rng.random::<f32>();
    let u2: f32 = rng.random::<f32>();
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

/// One `N(0, 1)` draw in `f64` from `U₁ = random_range(ε..1)`, `U₂ = random_range(0..1)`:
/// `√(−2 ln U₁) · cos(2π U₂)`.
pub fn standard_normal_ranged<R: Rng + ?Sized>(rng: &mut R) -> f64 {
    let u1: f64 = rng.random_range(f64::EPSILON..1.0);
    let u2: f64 = rng.random_range(0.0..1.0);
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngCore, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn moments(draws: &[f64]) -> (f64, f64) {
        let n = draws.len() as f64;
        let mean = draws.iter().sum::<f64>() / n;
        let var = draws.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / n;
        (mean, var)
    }

    #[test]
    fn every_variant_has_unit_moments() {
        let n = 200_000;
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let a: Vec<f64> = (0..n).map(|_| standard_normal(&mut rng)).collect();
        let b: Vec<f64> = (0..n)
            .map(|_| standard_normal_f32(&mut rng) as f64)
            .collect();
        let c: Vec<f64> = (0..n).map(|_| standard_normal_ranged(&mut rng)).collect();
        for d in [a, b, c] {
            let (mean, var) = moments(&d);
            assert!(mean.abs() < 0.01, "mean {mean}");
            assert!((var - 1.0).abs() < 0.02, "variance {var}");
            assert!(d.iter().all(|x| x.is_finite()));
        }
    }

    /// Each variant consumes exactly the uniforms its formula names, as the copies it
    /// replaced did (two `u64` words for the `f64` forms, two `u32` for the `f32` one; the
    /// ranged form's `UniformFloat` draws one `u64` per uniform).
    #[test]
    fn each_variant_consumes_two_uniforms() {
        let mut a = ChaCha8Rng::seed_from_u64(3);
        let mut b = a.clone();
        let _ = standard_normal(&mut a);
        b.next_u64();
        b.next_u64();
        assert_eq!(a.next_u64(), b.next_u64());
        let _ = standard_normal_f32(&mut a);
        b.next_u32();
        b.next_u32();
        assert_eq!(a.next_u64(), b.next_u64());
        let _ = standard_normal_ranged(&mut a);
        b.next_u64();
        b.next_u64();
        assert_eq!(a.next_u64(), b.next_u64());
    }

    /// Generic over the generator, a trait object draws the same bits as the concrete type.
    #[test]
    fn a_dyn_generator_draws_the_same_bits() {
        let mut a = ChaCha8Rng::seed_from_u64(11);
        let mut b = a.clone();
        let dyn_b: &mut dyn RngCore = &mut b;
        for _ in 0..100 {
            assert_eq!(
                standard_normal_ranged(&mut a).to_bits(),
                standard_normal_ranged(dyn_b).to_bits()
            );
            assert_eq!(
                standard_normal(&mut a).to_bits(),
                standard_normal(dyn_b).to_bits()
            );
        }
    }
}
