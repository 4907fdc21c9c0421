//! The numerical kit of the learner's plain-Rust paths (TD3's update in [`crate::td3`], ACR's
//! encoder + model step in [`crate::repr`]): what both need, in one place.
//!
//! - [`simd`](mod@simd): the one run-time choice of the SIMD build ([`Simd`]), cached; every dispatch
//!   site of `learner/src` asks it.
//! - [`adam`]: the one fused Adam / AdamW step ([`Moments::step`]), with the soft target
//!   update `θ̄ ← τθ + (1 − τ)θ̄` riding in the same pass when asked ([`SoftUpdate`]).
//! - [`gemm`](mod@gemm): strided matrix views ([`View`], [`Dst`]) and the general product [`gemm()`]
//!   through the `gemm` crate, with a named [`Write`] mode instead of a flag.
//! - [`linear`]: a dense layer's forward and backward ([`Dense`]) in burn's `[din, dout]`
//!   weight layout.
//! - [`act`]: ReLU's forward and backward in place ([`relu`], [`relu_bwd`]), with whole-vector
//!   stores.
//!
//! - [`all_finite`]: the divergence guard's scan of a buffer for NaN and ±∞.
//!
//! Every matrix product of TD3's and ACR's fast steps is a [`gemm()`] call.
//!
//! Nothing here allocates per call, spawns a thread or holds state beyond the cached CPU
//! answer; the callers own every buffer.

pub mod act;
pub mod adam;
pub mod gemm;
pub mod linear;
pub mod simd;

pub use act::{relu, relu_bwd};
pub use adam::{AdamConfig, Moments, SoftUpdate};
pub use gemm::{Dst, View, Write, gemm};
pub use linear::{Dense, InputGrad};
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
