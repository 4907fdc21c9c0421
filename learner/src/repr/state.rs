//! What the representations' training states ([`Representation::state_to_bytes`]) share:
//! each is a [`crate::frame`] of its own kind (`ACRREPR`, `IDREPR`, `CHREPR`, `DYNEREPR`,
//! `CVAEREPR`, `PLASREPR`), whose sections the implementation lays out (see `acr/state.rs`,
//! `dyne/state.rs`, `cond_vae/state.rs` and `identity.rs`); this
//! module holds their error for a state that is well-formed but does not fit the
//! representation, and the burn modules' parameters in and out in visit order.
//!
//! [`Representation::state_to_bytes`]: super::Representation::state_to_bytes

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param, ParamId};
use burn::tensor::{Tensor, TensorData};

use super::ReprError;

/// A state that does not fit: `what` was `found`, the representation has `expected`.
pub(crate) fn bad(what: &'static str, expected: impl Into<String>, found: impl Into<String>) -> ReprError {
    ReprError::State { what, expected: expected.into(), found: found.into() }
}

/// Every float parameter of `module`, in visit order.
pub(crate) fn collect_params<M: Module>(module: &M) -> Vec<(ParamId, Vec<f32>)> {
    struct Collect(Vec<(ParamId, Vec<f32>)>);
    impl ModuleVisitor for Collect {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            let values = param.val().into_data().convert::<f32>().try_into_vec::<f32>().expect("f32 parameter");
            self.0.push((param.id, values));
        }
    }
    let mut c = Collect(Vec::new());
    module.visit(&mut c);
    c.0
}

/// Replaces every float parameter's values, in visit order (ids, shapes and flags kept).
pub(crate) struct LoadParams {
    pub(crate) values: std::vec::IntoIter<Vec<f32>>,
}

impl ModuleMapper for LoadParams {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let (id, tensor, mapper) = param.consume();
        let values = self.values.next().expect("counted before loading");
        let (require_grad, autodiff, shape) = (tensor.is_require_grad(), tensor.is_autodiff(), tensor.shape());
        let device = tensor.inner().device();
        let mut updated = Tensor::<D>::from_data(TensorData::new(values, shape), &device);
        if autodiff {
            updated = Tensor::from_inner(updated);
        }
        if require_grad {
            updated = updated.require_grad();
        }
        Param::from_mapped_value(id, updated, mapper)
    }
}
