//! A fused Adam / AdamW: one host loop per parameter instead of burn's dozen tensor operations.
//!
//! burn's `Adam`/`AdamW` run about fifteen element-wise tensor operations per parameter, each
//! allocating a parameter-sized buffer; for the encoder's 0.4 M parameters this was a
//! noticeable part of the update step. Here each parameter's weight and gradient are read to
//! the host once, `m`, `v` and the weight are updated in one pass, and the weight is uploaded
//! once. The arithmetic is PyTorch's (and burn's):
//!
//! `m ← β₁m + (1−β₁)g`, `v ← β₂v + (1−β₂)g²`,
//! `w ← w·(1 − lr·λ) − lr · (m / (1−β₁ᵗ)) / (√(v / (1−β₂ᵗ)) + ε)` with `λ = 0` for Adam.
//!
//! The moments live on the host, keyed by parameter id; a parameter without a gradient in a
//! step keeps its value and moments, as in burn.

use std::collections::HashMap;

use burn::module::{Module, ModuleMapper, Param, ParamId};
use burn::optim::GradientsParams;
use burn::tensor::{Tensor, TensorData};

/// Adam (`weight_decay = 0`) or AdamW (decoupled weight decay).
#[derive(Debug, Clone)]
pub struct FusedAdam {
    pub beta_1: f32,
    pub beta_2: f32,
    pub epsilon: f32,
    /// Decoupled (AdamW) weight decay `λ`; 0 for Adam.
    pub weight_decay: f32,
    states: HashMap<ParamId, Moments>,
}

#[derive(Debug, Clone)]
struct Moments {
    m: Vec<f32>,
    v: Vec<f32>,
    t: i32,
}

impl FusedAdam {
    pub fn adam(beta_1: f32, beta_2: f32, epsilon: f32) -> Self {
        Self::adamw(beta_1, beta_2, epsilon, 0.0)
    }

    pub fn adamw(beta_1: f32, beta_2: f32, epsilon: f32, weight_decay: f32) -> Self {
        Self {
            beta_1,
            beta_2,
            epsilon,
            weight_decay,
            states: HashMap::new(),
        }
    }

    /// One optimiser step over every parameter of `module` that has a gradient in `grads`.
    pub fn step<M: Module>(&mut self, lr: f64, module: M, grads: GradientsParams) -> M {
        let mut mapper = StepMapper {
            optim: self,
            grads,
            lr: lr as f32,
        };
        module.map(&mut mapper)
    }

    /// One step for one parameter held on the host (the plain-Rust encoder step): `w` is
    /// updated in place from its gradient `g`, with the moments kept under `id`.
    pub fn step_host(&mut self, lr: f64, id: ParamId, w: &mut [f32], g: &[f32]) {
        assert_eq!(w.len(), g.len(), "parameter and gradient lengths");
        self.update(lr as f32, id, w, g);
    }

    fn update(&mut self, lr: f32, id: ParamId, w: &mut [f32], g: &[f32]) {
        let n = w.len();
        let state = self.states.entry(id).or_insert_with(|| Moments {
            m: vec![0.0; n],
            v: vec![0.0; n],
            t: 0,
        });
        state.t += 1;
        let (b1, b2) = (self.beta_1, self.beta_2);
        let bc1 = 1.0 - b1.powi(state.t);
        let bc2_sqrt = (1.0 - b2.powi(state.t)).sqrt();
        let step = lr / bc1;
        let decay = 1.0 - lr * self.weight_decay;
        let c = Coeffs {
            b1,
            b2,
            bc2_sqrt,
            step,
            decay,
            eps: self.epsilon,
        };
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2, checked just above.
            unsafe { adam_pass_avx2(&c, w, g, &mut state.m, &mut state.v) };
            return;
        }
        adam_pass(&c, w, g, &mut state.m, &mut state.v);
    }
}

/// The scalars of one Adam step.
struct Coeffs {
    b1: f32,
    b2: f32,
    bc2_sqrt: f32,
    step: f32,
    decay: f32,
    eps: f32,
}

/// The element-wise pass: the same arithmetic in the same order with or without AVX2 (no
/// fused multiply-adds), so both give the same bits.
#[inline(always)]
fn adam_pass(c: &Coeffs, w: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32]) {
    for (((wi, &gi), mi), vi) in w.iter_mut().zip(g).zip(m).zip(v) {
        *mi = c.b1 * *mi + (1.0 - c.b1) * gi;
        *vi = c.b2 * *vi + (1.0 - c.b2) * gi * gi;
        let denom = vi.sqrt() / c.bc2_sqrt + c.eps;
        *wi = *wi * c.decay - c.step * *mi / denom;
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn adam_pass_avx2(c: &Coeffs, w: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32]) {
    adam_pass(c, w, g, m, v);
}

struct StepMapper<'a> {
    optim: &'a mut FusedAdam,
    grads: GradientsParams,
    lr: f32,
}

impl ModuleMapper for StepMapper<'_> {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let (id, tensor, mapper) = param.consume();
        let Some(grad) = self.grads.remove::<D>(id) else {
            return Param::from_mapped_value(id, tensor, mapper);
        };
        let require_grad = tensor.is_require_grad();
        let autodiff = tensor.is_autodiff();
        let shape = tensor.shape();
        let plain = tensor.inner();
        let device = plain.device();
        let mut w = plain
            .into_data()
            .convert::<f32>()
            .try_into_vec::<f32>()
            .expect("f32 parameter");
        let g = grad.inner().into_data().convert::<f32>();
        let g = g.as_slice::<f32>().expect("f32 gradient");

        self.optim.update(self.lr, id, &mut w, g);

        let mut updated = Tensor::<D>::from_data(TensorData::new(w, shape), &device);
        if autodiff {
            updated = Tensor::from_inner(updated);
        }
        if require_grad {
            updated = updated.require_grad();
        }
        Param::from_mapped_value(id, updated, mapper)
    }
}

/// Checkpoints: the moments are read and restored by parameter, in the module's visit order.
impl FusedAdam {
    /// `(m, v, t)` of parameter `id`, or `None` if it has had no step yet.
    pub(crate) fn moments(&self, id: ParamId) -> Option<(&[f32], &[f32], i32)> {
        self.states.get(&id).map(|s| (&s.m[..], &s.v[..], s.t))
    }

    /// Replaces every moment: `(parameter, m, v, t)`.
    pub(crate) fn set_moments(&mut self, moments: Vec<(ParamId, Vec<f32>, Vec<f32>, i32)>) {
        self.states = moments.into_iter().map(|(id, m, v, t)| (id, Moments { m, v, t })).collect();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The AVX2 build of the pass gives the plain build's bits (lengths with a tail after
    /// the last full vector, AdamW decay on, gradients of both signs and of zero).
    #[test]
    fn avx2_pass_gives_the_plain_bits() {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            let c = Coeffs {
                b1: 0.9,
                b2: 0.999,
                bc2_sqrt: (1.0f32 - 0.999f32.powi(3)).sqrt(),
                step: 1e-3 / (1.0 - 0.9f32.powi(3)),
                decay: 1.0 - 1e-3 * 0.01,
                eps: 1e-8,
            };
            let n = 1003;
            let val = |i: usize, k: usize| ((i * k % 97) as f32 - 48.0) * 0.013;
            let g: Vec<f32> = (0..n)
                .map(|i| if i % 11 == 0 { 0.0 } else { val(i, 31) })
                .collect();
            let start: [Vec<f32>; 3] = [
                (0..n).map(|i| val(i, 7)).collect(),
                (0..n).map(|i| val(i, 13) * 0.1).collect(),
                (0..n).map(|i| val(i, 17).abs() * 0.01).collect(),
            ];
            let [mut w, mut m, mut v] = start.clone();
            adam_pass(&c, &mut w, &g, &mut m, &mut v);
            let [mut w2, mut m2, mut v2] = start;
            // SAFETY: the CPU has AVX2, checked above.
            unsafe { adam_pass_avx2(&c, &mut w2, &g, &mut m2, &mut v2) };
            let bits = |x: &[f32]| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&w), bits(&w2));
            assert_eq!(bits(&m), bits(&m2));
            assert_eq!(bits(&v), bits(&v2));
            assert!(w.iter().all(|x| x.is_finite()));
        }
    }
}
