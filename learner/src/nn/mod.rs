//! The numerical kit of the learner's plain-Rust paths (the algorithms' updates in `algo`, ACR's
//! encoder + model step in `repr`) and of the algorithms and representations to come
//! (LASER, PGRA, MERLION …): what they need, in one place. It imports nothing of `repr` or
//! `algo`; SeLU's definition comes from [`protocol::snapshot`], which the actors share.
//!
//! - [`simd`](mod@simd): the one run-time choice of the SIMD build ([`Simd`]), cached; every dispatch
//!   site of `learner/src` asks it.
//! - [`adam`]: the one fused Adam / AdamW step ([`Moments::step`]), with the soft target
//!   update `θ̄ ← τθ + (1 − τ)θ̄` riding in the same pass when asked ([`SoftUpdate`]).
//! - [`gemm`](mod@gemm): strided matrix views ([`View`], [`Dst`]) and the general product [`gemm()`]
//!   through the `gemm` crate, with a named [`Write`] mode instead of a flag.
//! - [`linear`]: a dense layer's forward and backward ([`Dense`]) in burn's `[din, dout]`
//!   weight layout, parameter gradients overwritten or added ([`Dense::backward_with`]), the
//!   input gradient as [`InputGrad`] says.
//! - [`act`]: the activations' forward and backward in place, the backward from the output:
//!   ReLU ([`relu`], [`relu_bwd`], with whole-vector stores), SeLU ([`selu`]), ELU ([`elu`]),
//!   tanh ([`tanh`]), and [`Activation`] naming one of them (or the identity).
//! - [`norm`]: layer norm over rows ([`LayerNorm`]: burn's `ε = 1e-5`, biased variance,
//!   learned `γ`, `β`), forward (saving `x̂`, `1/σ`) and backward with named write modes.
//! - [`mlp`]: a multi-layer perceptron over any list of [`Layer`]s (dense, optional layer norm,
//!   activation) forward and backward ([`Mlp`]), caching in caller-owned buffers; parameters
//!   wherever the caller keeps them ([`MlpParams`], [`MlpGrads`]; one flat vector: [`Flat`]).
//! - [`gaussian`]: a diagonal Gaussian's log-probability, the tanh squash correction
//!   `log(1 − tanh(u)²)` in its stable form, and the KL divergence to the standard normal, each
//!   with its gradient.
//! - [`reduce`]: the fixed-order sums and dot products the loops share (eight lanes, so they
//!   vectorise and both builds give the same bits).
//!
//! - [`all_finite`]: the divergence guard's scan of a buffer for NaN and ±∞.
//!
//! Nothing here allocates per call, spawns a thread or holds state beyond the cached CPU
//! answer; the callers own every buffer.

pub mod act;
pub mod adam;
pub mod gaussian;
pub mod gemm;
pub mod linear;
pub mod mlp;
pub mod norm;
pub mod reduce;
pub mod simd;
#[cfg(test)]
mod testing;

pub use act::{Activation, elu, elu_bwd, relu, relu_bwd, selu, selu_bwd, tanh, tanh_bwd};
pub use adam::{AdamConfig, Moments, SoftUpdate};
pub use gemm::{Dst, View, Write, gemm};
pub use linear::{Dense, InputGrad};
pub use mlp::{Flat, FlatMut, Layer, Mlp, MlpGrads, MlpParams};
pub use norm::LayerNorm;
pub use simd::{Simd, simd};

/// Whether every element of `x` is finite (no NaN, no ±∞): `x · 0` is `0` for a finite `x`
/// and NaN otherwise, summed in eight lanes so that it vectorises (the divergence guard's
/// scan of a gradient before its Adam step; about one pass over the buffer).
#[inline(always)]
pub fn all_finite(x: &[f32]) -> bool {
    let mut lanes = [0.0f32; 8];
    let mut chunks = x.chunks_exact(8);
    for c in &mut chunks {
        for (l, v) in lanes.iter_mut().zip(c) {
            *l += v * 0.0;
        }
    }
    let tail: f32 = chunks.remainder().iter().map(|v| v * 0.0).sum();
    lanes.iter().sum::<f32>() + tail == 0.0
}

#[cfg(test)]
mod tests {
    use super::all_finite;

    #[test]
    fn all_finite_finds_a_nan_or_an_infinity_anywhere() {
        let mut x = vec![1.5f32; 37];
        assert!(all_finite(&x));
        assert!(all_finite(&[]));
        x[3] = -0.0;
        x[20] = f32::MAX;
        assert!(all_finite(&x));
        for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
            for at in [0, 7, 8, 31, 32, 36] {
                let mut y = x.clone();
                y[at] = bad;
                assert!(!all_finite(&y), "{bad} at {at}");
            }
        }
    }
}
