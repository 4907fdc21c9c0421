//! The optimisers of ACR's modules: the kit's fused Adam / AdamW ([`crate::nn::adam`]) over
//! burn modules, one host loop per parameter instead of burn's dozen tensor operations.
//!
//! burn's `Adam`/`AdamW` run about fifteen element-wise tensor operations per parameter, each
//! allocating a parameter-sized buffer; for the encoder's 0.4 M parameters this was a
//! noticeable part of the update step. Here each parameter's weight and gradient are read to
//! the host once, and [`Moments::step`] updates `m`, `v` and the weight in one pass (PyTorch's
//! arithmetic; the formula is in [`crate::nn::adam`]), and the weight is uploaded once.
//!
//! The moments live on the host, keyed by parameter id; a parameter without a gradient in a
//! step keeps its value and moments, as in burn.

use std::collections::HashMap;

use burn::module::{Module, ModuleMapper, Param, ParamId};
use burn::optim::GradientsParams;
use burn::tensor::{Tensor, TensorData};

use crate::nn::{AdamConfig, Moments};

/// Adam (`weight_decay = 0`) or AdamW (decoupled weight decay) over burn modules.
#[derive(Debug, Clone)]
pub struct FusedAdam {
    pub config: AdamConfig,
    states: HashMap<ParamId, Moments>,
}

impl FusedAdam {
    pub fn adam(beta_1: f32, beta_2: f32, epsilon: f32) -> Self {
        Self::adamw(beta_1, beta_2, epsilon, 0.0)
    }

    pub fn adamw(beta_1: f32, beta_2: f32, epsilon: f32, weight_decay: f32) -> Self {
        Self {
            config: AdamConfig::adamw(beta_1, beta_2, epsilon, weight_decay),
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
        let state = self
            .states
            .entry(id)
            .or_insert_with(|| Moments::zeros(w.len()));
        state.step(&self.config, lr, w, g, None);
    }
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
        self.states = moments
            .into_iter()
            .map(|(id, m, v, t)| (id, Moments { m, v, t }))
            .collect();
    }
}
