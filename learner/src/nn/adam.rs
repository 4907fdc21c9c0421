//! The one fused Adam / AdamW step of the learner's plain-Rust paths (TD3's and ACR's).
//!
//! One pass over a parameter vector updates the moments and the weights, and on request the
//! soft target update `θ̄ ← τθ + (1 − τ)θ̄` of the new weights rides along. The function is
//! PyTorch's non-fused `Adam`/`AdamW`, with the bias corrections folded into two scalars so
//! that each element costs one division:
//!
//! `m ← β₁m + (1−β₁)g`, `v ← β₂v + (1−β₂)g²`,
//! `w ← w·(1 − lr·λ) − f · m / (√v + ε')`, `f = lr·√(1−β₂ᵗ) / (1−β₁ᵗ)`, `ε' = ε·√(1−β₂ᵗ)`,
//! with `λ = 0` for Adam (then `w·1` is exact). PyTorch computes
//! `(lr / (1−β₁ᵗ)) · m / (√v / √(1−β₂ᵗ) + ε)` (two divisions per element, measured 3-6 %
//! slower on TD3's update) and burn `(m/(1−β₁ᵗ)) / (√(v/(1−β₂ᵗ)) + ε) · lr`: the same function,
//! other last bits, which the reference tests' tolerances cover.
//!
//! The state of one parameter vector is [`Moments`]; who keys them (ACR by burn parameter
//! id, TD3 one per network) is the caller's business.

use super::simd::simd;

/// Adam's hyper-parameters: `β₁`, `β₂`, `ε` and the decoupled (AdamW) weight decay `λ`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdamConfig {
    pub beta_1: f32,
    pub beta_2: f32,
    pub epsilon: f32,
    /// Decoupled weight decay `λ`; 0 for Adam.
    pub weight_decay: f32,
}

impl AdamConfig {
    pub fn adam(beta_1: f32, beta_2: f32, epsilon: f32) -> Self {
        Self::adamw(beta_1, beta_2, epsilon, 0.0)
    }

    pub fn adamw(beta_1: f32, beta_2: f32, epsilon: f32, weight_decay: f32) -> Self {
        Self {
            beta_1,
            beta_2,
            epsilon,
            weight_decay,
        }
    }
}

/// The moments and the step count of one parameter vector.
#[derive(Clone, Debug, PartialEq)]
pub struct Moments {
    pub m: Vec<f32>,
    pub v: Vec<f32>,
    /// Steps taken so far (the `t` of the bias corrections).
    pub t: i32,
}

/// The soft target update `θ̄ ← τθ + (1 − τ)θ̄` that rides in an Adam pass, over the new `θ`.
pub struct SoftUpdate<'a> {
    pub target: &'a mut [f32],
    pub tau: f32,
}

impl Moments {
    /// Zero moments for `len` parameters, before the first step.
    pub fn zeros(len: usize) -> Self {
        Self {
            m: vec![0.0; len],
            v: vec![0.0; len],
            t: 0,
        }
    }

    /// One step: `t ← t + 1`, then the fused pass over `w` (updated in place) from its
    /// gradient `g`, and the soft update of `soft`'s target when given.
    pub fn step(
        &mut self,
        config: &AdamConfig,
        lr: f32,
        w: &mut [f32],
        g: &[f32],
        soft: Option<SoftUpdate<'_>>,
    ) {
        let n = w.len();
        assert!(
            g.len() == n && self.m.len() == n && self.v.len() == n,
            "Adam: parameter, gradient and moment lengths differ"
        );
        if let Some(s) = &soft {
            assert_eq!(s.target.len(), n, "Adam: soft-update target length");
        }
        self.t += 1;
        let c = Coeffs::new(config, lr, self.t);
        #[cfg(target_arch = "x86_64")]
        if simd().avx2_fma() {
            // SAFETY: the CPU has AVX2 and FMA (the kit's detection).
            unsafe { pass_avx2(&c, w, g, &mut self.m, &mut self.v, soft) };
            return;
        }
        pass(&c, w, g, &mut self.m, &mut self.v, soft);
    }
}

/// The scalars of one Adam step.
#[derive(Clone, Copy, Debug)]
struct Coeffs {
    b1: f32,
    b2: f32,
    /// `lr · √(1 − β₂ᵗ) / (1 − β₁ᵗ)`.
    factor: f32,
    /// `1 − lr·λ`.
    decay: f32,
    /// `ε · √(1 − β₂ᵗ)`.
    eps: f32,
}

impl Coeffs {
    fn new(config: &AdamConfig, lr: f32, t: i32) -> Self {
        let (b1, b2) = (config.beta_1, config.beta_2);
        let bc2_sqrt = (1.0 - b2.powi(t)).sqrt();
        Self {
            b1,
            b2,
            factor: lr * bc2_sqrt / (1.0 - b1.powi(t)),
            decay: 1.0 - lr * config.weight_decay,
            eps: config.epsilon * bc2_sqrt,
        }
    }
}

#[inline(always)]
fn adam(c: &Coeffs, w: &mut f32, g: f32, m: &mut f32, v: &mut f32) {
    *m = c.b1 * *m + (1.0 - c.b1) * g;
    *v = c.b2 * *v + (1.0 - c.b2) * g * g;
    *w = *w * c.decay - c.factor * *m / (v.sqrt() + c.eps);
}

/// The element-wise pass: the same arithmetic in the same order in both builds (no fused
/// multiply-adds), so both give the same bits.
#[inline(always)]
fn pass(
    c: &Coeffs,
    w: &mut [f32],
    g: &[f32],
    m: &mut [f32],
    v: &mut [f32],
    soft: Option<SoftUpdate<'_>>,
) {
    let params = w.iter_mut().zip(g).zip(m).zip(v);
    match soft {
        None => {
            for (((wi, &gi), mi), vi) in params {
                adam(c, wi, gi, mi, vi);
            }
        }
        Some(SoftUpdate { target, tau }) => {
            for ((((wi, &gi), mi), vi), ti) in params.zip(target) {
                adam(c, wi, gi, mi, vi);
                *ti = tau * *wi + (1.0 - tau) * *ti;
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn pass_avx2(
    c: &Coeffs,
    w: &mut [f32],
    g: &[f32],
    m: &mut [f32],
    v: &mut [f32],
    soft: Option<SoftUpdate<'_>>,
) {
    pass(c, w, g, m, v, soft);
}

#[cfg(test)]
mod tests {
    use super::*;

    fn start(n: usize) -> ([Vec<f32>; 4], Vec<f32>) {
        let val = |i: usize, k: usize| ((i * k % 97) as f32 - 48.0) * 0.013;
        let g = (0..n)
            .map(|i| if i % 11 == 0 { 0.0 } else { val(i, 31) })
            .collect();
        let s = [
            (0..n).map(|i| val(i, 7)).collect(),
            (0..n).map(|i| val(i, 13) * 0.1).collect(),
            (0..n).map(|i| val(i, 17).abs() * 0.01).collect(),
            (0..n).map(|i| val(i, 19)).collect(),
        ];
        (s, g)
    }

    fn bits(x: &[f32]) -> Vec<u32> {
        x.iter().map(|v| v.to_bits()).collect()
    }

    /// The AVX2 build of the pass gives the plain build's bits (a length with a tail after
    /// the last full vector, AdamW decay on, gradients of both signs and of zero, with and
    /// without the soft update).
    #[test]
    fn avx2_pass_gives_the_plain_bits() {
        #[cfg(target_arch = "x86_64")]
        if simd().avx2_fma() {
            let config = AdamConfig::adamw(0.9, 0.999, 1e-8, 0.01);
            let c = Coeffs::new(&config, 1e-3, 3);
            let n = 1003;
            for with_soft in [false, true] {
                let (s, g) = start(n);
                let [mut w, mut m, mut v, mut t] = s.clone();
                let soft = with_soft.then_some(SoftUpdate {
                    target: &mut t,
                    tau: 0.005,
                });
                pass(&c, &mut w, &g, &mut m, &mut v, soft);
                let [mut w2, mut m2, mut v2, mut t2] = s;
                let soft = with_soft.then_some(SoftUpdate {
                    target: &mut t2,
                    tau: 0.005,
                });
                // SAFETY: the CPU has AVX2 and FMA, checked above.
                unsafe { pass_avx2(&c, &mut w2, &g, &mut m2, &mut v2, soft) };
                assert_eq!(bits(&w), bits(&w2));
                assert_eq!(bits(&m), bits(&m2));
                assert_eq!(bits(&v), bits(&v2));
                assert_eq!(bits(&t), bits(&t2));
                assert!(w.iter().all(|x| x.is_finite()));
            }
        }
    }

    /// Two steps against the formula written out in `f64`, with the soft update.
    #[test]
    fn steps_follow_the_formula() {
        let config = AdamConfig::adamw(0.9, 0.999, 1e-8, 0.1);
        let (lr, tau) = (1e-2f32, 0.25f32);
        let ([w0, _, _, t0], g) = start(37);
        let (mut w, mut t) = (w0.clone(), t0.clone());
        let mut state = Moments::zeros(37);
        for _ in 0..2 {
            let soft = Some(SoftUpdate {
                target: &mut t,
                tau,
            });
            state.step(&config, lr, &mut w, &g, soft);
        }
        assert_eq!(state.t, 2);
        for i in 0..37 {
            let (b1, b2, lr, tau) = (0.9f64, 0.999f64, lr as f64, tau as f64);
            let gi = g[i] as f64;
            let (mut wi, mut ti, mut m, mut v) = (w0[i] as f64, t0[i] as f64, 0.0, 0.0);
            for step in 1..=2 {
                m = b1 * m + (1.0 - b1) * gi;
                v = b2 * v + (1.0 - b2) * gi * gi;
                let mh = m / (1.0 - b1.powi(step));
                let vh = v / (1.0 - b2.powi(step));
                wi = wi * (1.0 - lr * 0.1) - lr * mh / (vh.sqrt() + 1e-8);
                ti = tau * wi + (1.0 - tau) * ti;
            }
            assert!((w[i] as f64 - wi).abs() < 1e-5, "w[{i}]: {} vs {wi}", w[i]);
            assert!((t[i] as f64 - ti).abs() < 1e-5, "t[{i}]: {} vs {ti}", t[i]);
        }
    }
}
