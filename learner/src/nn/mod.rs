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
//!
//! Every matrix product of TD3's and ACR's fast steps is a [`gemm()`] call.
//!
//! Nothing here allocates per call, spawns a thread or holds state beyond the cached CPU
//! answer; the callers own every buffer.

pub mod adam;
pub mod gemm;
pub mod linear;
pub mod simd;

pub use adam::{AdamConfig, Moments, SoftUpdate};
pub use gemm::{Dst, View, Write, gemm};
pub use linear::{Dense, InputGrad};
pub use simd::{Simd, simd};
