//! The element-wise activations of the kit, forward and backward in place over host buffers:
//! ReLU, SeLU, ELU, tanh, and [`Activation`], the one name a layer list carries for them.
//!
//! Every backward takes the activation's *output* `y` (what a forward in place leaves, so a
//! layer caches one buffer): ReLU's `[y > 0]`, tanh's `1 − y²`, SeLU's `λ` for `y > 0` and
//! `y + λα` otherwise (`= λα eˣ`), ELU's `1` for `y > 0` and `y + 1` otherwise (`= eˣ`). At
//! `x = 0` the derivative is the left one (ReLU's 0, SeLU's `λα`, ELU's 1), as PyTorch's
//! backward from the result. Computing `eˣ` as `y + 1` loses relative precision where `y` is
//! near −1 (`x ≲ −10`), about `1e-7` absolute: below anything a gradient there carries.
//!
//! ReLU is written with whole-vector stores on AVX2. The plain loops (`x = max(x, 0)`, `g = 0
//! where h ≤ 0`) leave some elements as they were, and LLVM compiles that to masked stores
//! (`vpmaskmovd`, writing only the lanes that change), which are slow on AMD's cores: under
//! `perf` on this machine's EPYC the masked stores alone took 11 % of the ACR step's own loops,
//! and the two ReLU loops about a third (A/B of the ACR step against the build before, `k` 4:
//! 0.91-0.96× over two runs; TD3 at batch 100: 0.95×). Both builds compute the same bits: `relu(x) = x` where
//! `x > 0`, else `+0` (so `−0` and NaN give `+0`); `relu_bwd(g, y) = g` where `y > 0`, else `+0`.
//!
//! SeLU is [`protocol::snapshot::selu`] (PyTorch's `λ`, `α`, the one definition the actors'
//! decoders use too); tanh is `f32::tanh`, ELU (`α = 1`) is `x` for `x > 0`, `eˣ − 1`
//! (`exp_m1`) otherwise. Their loops call the C library's `tanhf`/`expm1f`, which neither build
//! vectorises, so the AVX2 build of a caller gives the plain build's bits.

pub use protocol::snapshot::{SELU_ALPHA, SELU_SCALE};
use super::simd;

/// `x = relu(x)`.
#[inline(always)]
pub fn relu(x: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if simd().avx2_fma() {
        // SAFETY: the CPU has AVX2 (the kit's detection).
        return unsafe { relu_avx2(x) };
    }
    for v in x {
        *v = if *v > 0.0 { *v } else { 0.0 };
    }
}

/// `g = g ⊙ [y > 0]` (the ReLU backward, given the layer's output `y`); equal lengths.
#[inline(always)]
pub fn relu_bwd(g: &mut [f32], y: &[f32]) {
    assert_eq!(g.len(), y.len(), "relu_bwd: gradient and output lengths");
    #[cfg(target_arch = "x86_64")]
    if simd().avx2_fma() {
        // SAFETY: the CPU has AVX2 (the kit's detection); the lengths are equal.
        return unsafe { relu_bwd_avx2(g, y) };
    }
    for (d, &v) in g.iter_mut().zip(y) {
        let keep = if v > 0.0 { u32::MAX } else { 0 };
        *d = f32::from_bits(d.to_bits() & keep);
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn relu_avx2(x: &mut [f32]) {
    use std::arch::x86_64::*;
    let zero = _mm256_setzero_ps();
    let mut chunks = x.chunks_exact_mut(8);
    for c in &mut chunks {
        let p = c.as_mut_ptr();
        // SAFETY: `c` holds 8 floats.
        unsafe {
            let v = _mm256_loadu_ps(p);
            _mm256_storeu_ps(p, _mm256_and_ps(v, _mm256_cmp_ps::<_CMP_GT_OQ>(v, zero)));
        }
    }
    for v in chunks.into_remainder() {
        *v = if *v > 0.0 { *v } else { 0.0 };
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn relu_bwd_avx2(g: &mut [f32], y: &[f32]) {
    use std::arch::x86_64::*;
    let zero = _mm256_setzero_ps();
    let mut gc = g.chunks_exact_mut(8);
    let mut yc = y.chunks_exact(8);
    for (c, h) in (&mut gc).zip(&mut yc) {
        let p = c.as_mut_ptr();
        // SAFETY: `c` and `h` hold 8 floats each.
        unsafe {
            let keep = _mm256_cmp_ps::<_CMP_GT_OQ>(_mm256_loadu_ps(h.as_ptr()), zero);
            _mm256_storeu_ps(p, _mm256_and_ps(_mm256_loadu_ps(p), keep));
        }
    }
    for (d, &v) in gc.into_remainder().iter_mut().zip(yc.remainder()) {
        let keep = if v > 0.0 { u32::MAX } else { 0 };
        *d = f32::from_bits(d.to_bits() & keep);
    }
}

/// The activation of a layer (after its dense product and, where it has one, its layer norm).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
pub enum Activation {
    /// None: `y = x` (an output layer).
    #[default]
    Identity,
    /// `max(x, 0)`, [`relu`].
    Relu,
    /// [`selu`]: PyTorch's SeLU.
    Selu,
    /// [`elu`] with `α = 1`.
    Elu,
    /// [`tanh`].
    Tanh,
}

impl From<protocol::snapshot::Activation> for Activation {
    /// A snapshot layer's activation as the kit's (the same functions: the kit's SeLU is the
    /// protocol's, and ReLU, ELU and tanh give the same bits, see the module docs).
    fn from(a: protocol::snapshot::Activation) -> Self {
        use protocol::snapshot::Activation as S;
        match a {
            S::Relu => Self::Relu,
            S::Selu => Self::Selu,
            S::Elu => Self::Elu,
            S::Tanh => Self::Tanh,
        }
    }
}

impl Activation {
    /// The snapshot's name for it: `None` for the identity, which a snapshot's hidden layer
    /// cannot carry (its last layer is linear by definition).
    pub fn to_snapshot(self) -> Option<protocol::snapshot::Activation> {
        use protocol::snapshot::Activation as S;
        match self {
            Self::Identity => None,
            Self::Relu => Some(S::Relu),
            Self::Selu => Some(S::Selu),
            Self::Elu => Some(S::Elu),
            Self::Tanh => Some(S::Tanh),
        }
    }
}

impl Activation {
    /// `x = f(x)` in place.
    #[inline(always)]
    pub fn forward(self, x: &mut [f32]) {
        match self {
            Self::Identity => {}
            Self::Relu => relu(x),
            Self::Selu => selu(x),
            Self::Elu => elu(x),
            Self::Tanh => tanh(x),
        }
    }

    /// `g = g ⊙ f'(x)`, given the forward's output `y = f(x)`; equal lengths.
    #[inline(always)]
    pub fn backward(self, g: &mut [f32], y: &[f32]) {
        match self {
            Self::Identity => assert_eq!(g.len(), y.len(), "activation backward: lengths"),
            Self::Relu => relu_bwd(g, y),
            Self::Selu => selu_bwd(g, y),
            Self::Elu => elu_bwd(g, y),
            Self::Tanh => tanh_bwd(g, y),
        }
    }
}

/// `x = tanh(x)`.
#[inline(always)]
pub fn tanh(x: &mut [f32]) {
    for v in x {
        *v = v.tanh();
    }
}

/// `g = g ⊙ (1 − y²)` (tanh's backward, given its output `y`); equal lengths.
#[inline(always)]
pub fn tanh_bwd(g: &mut [f32], y: &[f32]) {
    assert_eq!(g.len(), y.len(), "tanh_bwd: gradient and output lengths");
    for (d, &v) in g.iter_mut().zip(y) {
        *d *= 1.0 - v * v;
    }
}

/// `x = selu(x)`: `λx` for `x > 0`, `λα(eˣ − 1)` otherwise ([`protocol::snapshot::selu`]).
#[inline(always)]
pub fn selu(x: &mut [f32]) {
    for v in x {
        *v = protocol::snapshot::selu(*v);
    }
}

/// `g = g ⊙ selu'(x)` given `y = selu(x)`: `λ` where `y > 0`, else `y + λα` (`= λα eˣ`).
#[inline(always)]
pub fn selu_bwd(g: &mut [f32], y: &[f32]) {
    assert_eq!(g.len(), y.len(), "selu_bwd: gradient and output lengths");
    let la = SELU_SCALE * SELU_ALPHA;
    for (d, &v) in g.iter_mut().zip(y) {
        *d *= if v > 0.0 { SELU_SCALE } else { v + la };
    }
}

/// `x = elu(x)` with `α = 1`: `x` for `x > 0`, `eˣ − 1` otherwise ([`protocol::snapshot::elu`]).
#[inline(always)]
pub fn elu(x: &mut [f32]) {
    for v in x {
        *v = protocol::snapshot::elu(*v);
    }
}

/// `g = g ⊙ elu'(x)` given `y = elu(x)` (`α = 1`): `1` where `y > 0`, else `y + 1` (`= eˣ`).
#[inline(always)]
pub fn elu_bwd(g: &mut [f32], y: &[f32]) {
    assert_eq!(g.len(), y.len(), "elu_bwd: gradient and output lengths");
    for (d, &v) in g.iter_mut().zip(y) {
        *d *= if v > 0.0 { 1.0 } else { v + 1.0 };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scalar_relu(x: f32) -> f32 {
        if x > 0.0 { x } else { 0.0 }
    }

    /// Whatever build runs, every length (the vector body and the tail) gives the scalar
    /// definition's bits, `−0` and NaN included.
    #[test]
    fn relu_and_its_backward_give_the_scalar_bits_at_every_length() {
        let special = [0.0, -0.0, f32::NAN, -f32::NAN, f32::INFINITY, f32::NEG_INFINITY, 1e-40, -1e-40, 2.5, -3.0];
        for n in [0, 1, 7, 8, 9, 16, 31, 37] {
            let x: Vec<f32> = (0..n).map(|i| if i % 3 == 0 { special[i % special.len()] } else { (i as f32 * 0.618).fract() - 0.5 }).collect();
            let mut y = x.clone();
            relu(&mut y);
            for (a, &b) in y.iter().zip(&x) {
                assert_eq!(a.to_bits(), scalar_relu(b).to_bits(), "relu({b}), n = {n}");
            }
            let g0: Vec<f32> = (0..n).map(|i| i as f32 - 4.5).collect();
            let mut g = g0.clone();
            relu_bwd(&mut g, &x);
            for ((a, &gi), &xi) in g.iter().zip(&g0).zip(&x) {
                let want = if xi > 0.0 { gi } else { 0.0 };
                assert_eq!(a.to_bits(), want.to_bits(), "relu_bwd at x = {xi}, n = {n}");
            }
        }
    }

    /// tanh, SeLU and ELU, forward and backward (from the output), against burn's activations
    /// and autodiff, at points away from the kink at 0 (where burn's `mask_where` takes the
    /// right-hand derivative and the kit the left one), plus the derivative at 0 itself.
    #[test]
    fn tanh_selu_and_elu_match_burn_forward_and_backward() {
        use crate::nn::testing::{assert_close, host, tensor2, values};
        use burn::tensor::{Device, activation};

        let n = 37;
        let x: Vec<f32> = values(n, 7, 4.0, 0.0).into_iter().map(|v| if v.abs() < 1e-3 { 0.5 } else { v }).collect();
        let g = values(n, 8, 1.0, 0.0);
        let device = Device::flex().autodiff();
        for act in [Activation::Tanh, Activation::Selu, Activation::Elu, Activation::Relu, Activation::Identity] {
            let xt = tensor2(&x, 1, n, &device).require_grad();
            let yt = match act {
                Activation::Tanh => activation::tanh(xt.clone()),
                Activation::Selu => activation::selu(xt.clone()),
                Activation::Elu => activation::elu(xt.clone(), 1.0),
                Activation::Relu => activation::relu(xt.clone()),
                Activation::Identity => xt.clone() * 1.0,
            };
            let grads = (yt.clone() * tensor2(&g, 1, n, &device)).sum().backward();
            let mut y = x.clone();
            act.forward(&mut y);
            assert_close(&format!("{act:?}"), &y, &host(yt), 2e-6);
            let mut d = g.clone();
            act.backward(&mut d, &y);
            assert_close(&format!("{act:?}'"), &d, &host(xt.grad(&grads).unwrap()), 1e-5);
        }
        // SeLU is the snapshot's definition, bit for bit.
        let mut y = x.clone();
        selu(&mut y);
        for (a, &b) in y.iter().zip(&x) {
            assert_eq!(a.to_bits(), protocol::snapshot::selu(b).to_bits());
        }
        // At 0: the left derivatives.
        for (act, want) in [(Activation::Selu, SELU_SCALE * SELU_ALPHA), (Activation::Elu, 1.0), (Activation::Tanh, 1.0), (Activation::Relu, 0.0)] {
            let mut y = [0.0f32];
            act.forward(&mut y);
            assert_eq!(y[0], 0.0);
            let mut d = [1.0f32];
            act.backward(&mut d, &y);
            assert_eq!(d[0], want, "{act:?} at 0");
        }
    }

    /// Each derivative is its function's central difference (f64 around the f32 points).
    #[test]
    fn the_derivatives_are_the_finite_differences() {
        let xs = [-9.0f32, -2.3, -0.4, 0.3, 1.7, 6.0];
        for act in [Activation::Tanh, Activation::Selu, Activation::Elu, Activation::Relu] {
            let f = |v: f64| {
                let mut y = [v as f32];
                act.forward(&mut y);
                y[0] as f64
            };
            for &x in &xs {
                let h = 1e-2;
                let want = (f(x as f64 + h) - f(x as f64 - h)) / (2.0 * h);
                let mut y = [x];
                act.forward(&mut y);
                let mut d = [1.0f32];
                act.backward(&mut d, &y);
                assert!((d[0] as f64 - want).abs() < 2e-3 * want.abs().max(1.0), "{act:?}'({x}) = {} vs {want}", d[0]);
            }
        }
    }
}
