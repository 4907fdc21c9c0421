//! A diagonal Gaussian's log-probability, the tanh squash's correction to it, and the KL
//! divergence to the standard normal, with their gradients: the densities of SAC's squashed
//! Gaussian policy and of a VAE's (CVAE's, PLAS's) latent, as plain functions over rows.
//!
//! Every function takes `[rows, d]` buffers, row-major, with the spread as `log σ` (the
//! network's output; a caller that has `log σ²` halves it and the gradient), and gives one
//! value per row (`out: [rows]`, summed over the row's `d` elements in order). Each backward
//! takes the gradient of a loss with respect to those values (`g: [rows]`) and writes the
//! gradients of its inputs as a [`Write`] mode says; the input gradient `∂/∂x` is optional
//! ([`InputGrad`]). Everything is `f32`; `#[inline(always)]` so a caller's AVX2 build compiles
//! them too.
//!
//! - [`log_prob`]: `log N(x; μ, σ²) = Σ_j −½ z_j² − log σ_j − ½ log 2π`, `z = (x − μ)/σ`;
//!   `∂/∂μ = z/σ`, `∂/∂log σ = z² − 1`, `∂/∂x = −z/σ`. With a reparameterised sample
//!   `x = μ + σε` the caller adds `∂/∂x` into `∂/∂μ` and `∂/∂x · σε` into `∂/∂log σ`.
//! - [`tanh_log_det`]: `Σ_j log(1 − tanh(u_j)²)` in the stable form SAC's implementations use,
//!   `2(log 2 − u − softplus(−2u))` (no `1 − tanh² = 0` at large `|u|`, no `+ 1e-6`), whose
//!   derivative is `−2 tanh(u)`. A squashed sample `a = tanh(u)` has
//!   `log π(a) = log N(u; μ, σ²) − tanh_log_det(u)` (minus `Σ log scale` for a scaled action).
//! - [`kl_std_normal`]: `KL(N(μ, σ²) ‖ N(0, 1)) = ½ Σ_j (μ_j² + σ_j² − 1 − 2 log σ_j)`;
//!   `∂/∂μ = μ`, `∂/∂log σ = σ² − 1`.

use super::gemm::Write;
use super::linear::InputGrad;

/// `½ log 2π`.
pub const HALF_LOG_2PI: f32 = 0.918_938_5;

/// `log 2`.
const LN_2: f32 = std::f32::consts::LN_2;

/// `log(1 + eˣ)` without overflow: `max(x, 0) + log(1 + e^{−|x|})`.
#[inline(always)]
pub fn softplus(x: f32) -> f32 {
    x.max(0.0) + (-x.abs()).exp().ln_1p()
}

#[inline(always)]
fn put(dst: &mut f32, v: f32, write: Write) {
    *dst = match write {
        Write::Overwrite => v,
        Write::Accumulate => *dst + v,
    };
}

#[inline(always)]
fn rows_of(out_or_g: &[f32], d: usize, inputs: &[&[f32]]) -> usize {
    let rows = out_or_g.len();
    for x in inputs {
        assert_eq!(x.len(), rows * d, "a [rows, d] input has rows · d elements");
    }
    rows
}

/// `out[r] = log N(x_r; μ_r, diag σ_r²)` over rows of width `d`.
#[inline(always)]
pub fn log_prob(x: &[f32], mean: &[f32], log_std: &[f32], d: usize, out: &mut [f32]) {
    rows_of(out, d, &[x, mean, log_std]);
    for (r, o) in out.iter_mut().enumerate() {
        let s = r * d..(r + 1) * d;
        let mut acc = 0.0f32;
        for ((&x, &m), &ls) in x[s.clone()].iter().zip(&mean[s.clone()]).zip(&log_std[s]) {
            let z = (x - m) * (-ls).exp();
            acc += -0.5 * z * z - ls - HALF_LOG_2PI;
        }
        *o = acc;
    }
}

/// The backward of [`log_prob`] for `g[r] = ∂L/∂out[r]`: `dmean`, `dlog_std` as `write`
/// says, `dx` as it says.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub fn log_prob_bwd(
    g: &[f32],
    x: &[f32],
    mean: &[f32],
    log_std: &[f32],
    d: usize,
    dmean: &mut [f32],
    dlog_std: &mut [f32],
    write: Write,
    dx: InputGrad<'_>,
) {
    let rows = rows_of(g, d, &[x, mean, log_std, dmean, dlog_std]);
    let mut dx = match dx {
        InputGrad::Skip => None,
        InputGrad::Into(dx, w) => {
            assert_eq!(dx.len(), rows * d, "dx has rows · d elements");
            Some((dx, w))
        }
    };
    for i in 0..rows * d {
        let gr = g[i / d];
        let inv = (-log_std[i]).exp();
        let z = (x[i] - mean[i]) * inv;
        let dm = gr * z * inv;
        put(&mut dmean[i], dm, write);
        put(&mut dlog_std[i], gr * (z * z - 1.0), write);
        if let Some((dx, w)) = dx.as_mut() {
            put(&mut dx[i], -dm, *w);
        }
    }
}

/// `out[r] = Σ_j log(1 − tanh(u_rj)²)`, as `2(log 2 − u − softplus(−2u))`.
#[inline(always)]
pub fn tanh_log_det(u: &[f32], d: usize, out: &mut [f32]) {
    let rows = rows_of(out, d, &[u]);
    for r in 0..rows {
        let mut acc = 0.0f32;
        for &v in &u[r * d..(r + 1) * d] {
            acc += 2.0 * (LN_2 - v - softplus(-2.0 * v));
        }
        out[r] = acc;
    }
}

/// The backward of [`tanh_log_det`]: `du = g[r] · (−2 tanh(u))`, as `write` says.
#[inline(always)]
pub fn tanh_log_det_bwd(g: &[f32], u: &[f32], d: usize, du: &mut [f32], write: Write) {
    let rows = rows_of(g, d, &[u, du]);
    for i in 0..rows * d {
        put(&mut du[i], g[i / d] * (-2.0 * u[i].tanh()), write);
    }
}

/// `out[r] = KL(N(μ_r, diag σ_r²) ‖ N(0, I))`.
#[inline(always)]
pub fn kl_std_normal(mean: &[f32], log_std: &[f32], d: usize, out: &mut [f32]) {
    rows_of(out, d, &[mean, log_std]);
    for (r, o) in out.iter_mut().enumerate() {
        let s = r * d..(r + 1) * d;
        let mut acc = 0.0f32;
        for (&m, &ls) in mean[s.clone()].iter().zip(&log_std[s]) {
            acc += 0.5 * (m * m + (2.0 * ls).exp() - 1.0) - ls;
        }
        *o = acc;
    }
}

/// The backward of [`kl_std_normal`]: `dmean = g[r] μ`, `dlog_std = g[r] (σ² − 1)`, as
/// `write` says.
#[inline(always)]
pub fn kl_std_normal_bwd(
    g: &[f32],
    mean: &[f32],
    log_std: &[f32],
    d: usize,
    dmean: &mut [f32],
    dlog_std: &mut [f32],
    write: Write,
) {
    let rows = rows_of(g, d, &[mean, log_std, dmean, dlog_std]);
    for i in 0..rows * d {
        let gr = g[i / d];
        put(&mut dmean[i], gr * mean[i], write);
        put(&mut dlog_std[i], gr * ((2.0 * log_std[i]).exp() - 1.0), write);
    }
}

#[cfg(test)]
mod tests {
    use burn::tensor::{Device, Tensor};

    use super::*;
    use crate::nn::testing::{assert_close, host, tensor2, values};

    const ROWS: usize = 6;
    const D: usize = 5;

    fn inputs() -> (Vec<f32>, Vec<f32>, Vec<f32>, Vec<f32>) {
        (
            values(ROWS * D, 1, 2.0, 0.0),
            values(ROWS * D, 2, 1.0, 0.2),
            values(ROWS * D, 3, 1.0, -0.3),
            values(ROWS, 4, 1.0, 0.1),
        )
    }

    fn twice(v: &[f32]) -> Vec<f32> {
        v.iter().map(|x| 2.0 * x).collect()
    }

    /// The log-probability and its three gradients against burn's autodiff of the formula.
    #[test]
    fn log_prob_and_its_gradients_match_burn() {
        let (x, mean, log_std, g) = inputs();
        let device = Device::flex().autodiff();
        let t = |v: &[f32]| tensor2(v, ROWS, D, &device).require_grad();
        let (xt, mt, lt) = (t(&x), t(&mean), t(&log_std));
        let z = (xt.clone() - mt.clone()) / lt.clone().exp();
        let lp: Tensor<2> = (z.powf_scalar(2.0) * -0.5 - lt.clone()).sum_dim(1) - HALF_LOG_2PI * D as f32;
        let grads = (lp.clone() * tensor2(&g, ROWS, 1, &device)).sum().backward();

        let mut out = vec![f32::NAN; ROWS];
        log_prob(&x, &mean, &log_std, D, &mut out);
        assert_close("log_prob", &out, &host(lp), 1e-5);
        let (mut dm, mut dl, mut dx) = (vec![f32::NAN; ROWS * D], vec![f32::NAN; ROWS * D], vec![f32::NAN; ROWS * D]);
        log_prob_bwd(&g, &x, &mean, &log_std, D, &mut dm, &mut dl, Write::Overwrite, InputGrad::Into(&mut dx, Write::Overwrite));
        let (want_dm, want_dl, want_dx) = (host(mt.grad(&grads).unwrap()), host(lt.grad(&grads).unwrap()), host(xt.grad(&grads).unwrap()));
        assert_close("dmean", &dm, &want_dm, 1e-5);
        assert_close("dlog_std", &dl, &want_dl, 1e-5);
        assert_close("dx", &dx, &want_dx, 1e-5);
        log_prob_bwd(&g, &x, &mean, &log_std, D, &mut dm, &mut dl, Write::Accumulate, InputGrad::Into(&mut dx, Write::Accumulate));
        assert_close("2 dmean", &dm, &twice(&want_dm), 1e-5);
        assert_close("2 dlog_std", &dl, &twice(&want_dl), 1e-5);
        assert_close("2 dx", &dx, &twice(&want_dx), 1e-5);
        let before = dx.clone();
        log_prob_bwd(&g, &x, &mean, &log_std, D, &mut dm, &mut dl, Write::Overwrite, InputGrad::Skip);
        assert_eq!(dx, before);
        assert_close("dmean again", &dm, &want_dm, 1e-5);
    }

    /// A standard normal at its mean: `−d/2 log 2π`.
    #[test]
    fn log_prob_of_the_standard_normal_at_zero() {
        let mut out = [0.0];
        log_prob(&[0.0; 3], &[0.0; 3], &[0.0; 3], 3, &mut out);
        assert!((out[0] + 3.0 * 0.5 * (2.0 * std::f64::consts::PI).ln() as f32).abs() < 1e-6);
    }

    /// The stable form equals `log(1 − tanh²)` (in f64) where that is representable, stays
    /// finite and right (`≈ 2 log 2 − 2|u|`) where `1 − tanh(u)²` rounds to 0 in f32, and its
    /// gradient is the f64 central difference.
    #[test]
    fn the_tanh_correction_is_stable_and_its_gradient_is_the_difference() {
        let us = [-30.0f32, -12.0, -3.0, -0.7, -1e-3, 0.0, 0.4, 2.5, 9.0, 20.0, 45.0];
        let mut out = vec![0.0; us.len()];
        tanh_log_det(&us, 1, &mut out);
        for (&u, &got) in us.iter().zip(&out) {
            let u64_ = u as f64;
            let want = if u64_.abs() < 15.0 {
                (1.0 - u64_.tanh().powi(2)).ln()
            } else {
                2.0 * (2f64.ln() - u64_.abs())
            };
            assert!(got.is_finite(), "u = {u}: {got}");
            assert!((got as f64 - want).abs() <= 1e-5 * want.abs().max(1.0), "u = {u}: {got} vs {want}");
        }
        // The gradient: −2 tanh(u), against a central difference of the f64 form.
        let f = |u: f64| 2.0 * (2f64.ln() - u - ((-2.0 * u).max(0.0) + (-(2.0 * u).abs()).exp().ln_1p()));
        let g = vec![1.5; us.len()];
        let mut du = vec![f32::NAN; us.len()];
        tanh_log_det_bwd(&g, &us, 1, &mut du, Write::Overwrite);
        for (&u, &got) in us.iter().zip(&du) {
            let h = 1e-5;
            let want = 1.5 * (f(u as f64 + h) - f(u as f64 - h)) / (2.0 * h);
            assert!((got as f64 - want).abs() < 1e-4, "u = {u}: {got} vs {want}");
        }
        // Rows sum; Accumulate adds.
        let mut two = [0.0];
        tanh_log_det(&[0.4, -3.0], 2, &mut two);
        assert!((two[0] - (out[6] + out[2])).abs() < 1e-6);
        tanh_log_det_bwd(&g, &us, 1, &mut du, Write::Accumulate);
        for (&u, &got) in us.iter().zip(&du) {
            assert!((got - 2.0 * 1.5 * -2.0 * u.tanh()).abs() < 1e-6);
        }
    }

    /// The KL divergence and its gradients against burn's autodiff of the formula; zero at the
    /// standard normal itself.
    #[test]
    fn kl_to_the_standard_normal_matches_burn() {
        let (_, mean, log_std, g) = inputs();
        let device = Device::flex().autodiff();
        let (mt, lt) = (tensor2(&mean, ROWS, D, &device).require_grad(), tensor2(&log_std, ROWS, D, &device).require_grad());
        let kl: Tensor<2> = ((mt.clone().powf_scalar(2.0) + (lt.clone() * 2.0).exp() - 1.0) * 0.5 - lt.clone()).sum_dim(1);
        let grads = (kl.clone() * tensor2(&g, ROWS, 1, &device)).sum().backward();
        let mut out = vec![f32::NAN; ROWS];
        kl_std_normal(&mean, &log_std, D, &mut out);
        assert_close("kl", &out, &host(kl), 1e-5);
        let (mut dm, mut dl) = (vec![f32::NAN; ROWS * D], vec![f32::NAN; ROWS * D]);
        kl_std_normal_bwd(&g, &mean, &log_std, D, &mut dm, &mut dl, Write::Overwrite);
        let (want_dm, want_dl) = (host(mt.grad(&grads).unwrap()), host(lt.grad(&grads).unwrap()));
        assert_close("dmean", &dm, &want_dm, 1e-5);
        assert_close("dlog_std", &dl, &want_dl, 1e-5);
        kl_std_normal_bwd(&g, &mean, &log_std, D, &mut dm, &mut dl, Write::Accumulate);
        assert_close("2 dmean", &dm, &twice(&want_dm), 1e-5);
        assert_close("2 dlog_std", &dl, &twice(&want_dl), 1e-5);

        let mut zero = [1.0];
        kl_std_normal(&[0.0; 4], &[0.0; 4], 4, &mut zero);
        assert_eq!(zero[0], 0.0);
    }

    #[test]
    fn softplus_is_stable_at_both_ends() {
        assert_eq!(softplus(100.0), 100.0);
        assert_eq!(softplus(-100.0), (-100f32).exp());
        assert!((softplus(0.0) - LN_2).abs() < 1e-7);
        assert!((softplus(1.3) - (1.0 + 1.3f32.exp()).ln()).abs() < 1e-6);
    }
}
