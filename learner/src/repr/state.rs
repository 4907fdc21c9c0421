//! What the representations' training states ([`Representation::state_to_bytes`]) share:
//! each is a [`crate::frame`] of its own kind (`ACRREPR`, `IDREPR`, `CHREPR`, `DYNEREPR`,
//! `CVAEREPR`, `PLASREPR`, `LASERREP`, `PGRAREPR`, `MERLIONR`), whose sections the
//! implementation lays out (see `acr/state.rs`, `dyne/state.rs`, `cond_vae/state.rs`, `small.rs`
//! and `identity.rs`); this
//! module holds their error for a state that is well-formed but does not fit the
//! representation, and the burn modules' parameters in and out in visit order.
//!
//! [`Representation::state_to_bytes`]: super::Representation::state_to_bytes

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param, ParamId};
use burn::tensor::{Tensor, TensorData};

use super::ReprError;
use super::adam::FusedAdam;
use crate::frame::{FrameReader, FrameWriter};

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

/// One saved parameter: its values and, if it has had an Adam step, `(t, m, v)`.
pub(crate) type SavedParam = (Vec<f32>, Option<(i32, Vec<f32>, Vec<f32>)>);

/// Writes one parameter as the states lay it out: its values, then, if `optim` has stepped it,
/// its Adam `m` and `v` (`f32` sections each; the step count goes in the state's head).
pub(crate) fn write_param<W: std::io::Write>(w: &mut FrameWriter<W>, optim: &FusedAdam, id: ParamId, values: &[f32]) -> std::io::Result<()> {
    w.f32s(&[values])?;
    if let Some((m, v, _)) = optim.moments(id) {
        w.f32s(&[m])?;
        w.f32s(&[v])?;
    }
    Ok(())
}

/// Reads one parameter written by [`write_param`], checking it against the current one's
/// length: `saved_len` and `adam_step` are what the state's head recorded for it.
pub(crate) fn read_param<R: std::io::Read + std::io::Seek>(
    r: &mut FrameReader<R>,
    current_len: usize,
    saved_len: u64,
    adam_step: Option<i32>,
) -> Result<SavedParam, ReprError> {
    if saved_len != current_len as u64 {
        return Err(bad("parameter length", current_len.to_string(), saved_len.to_string()));
    }
    let mut v = vec![0.0; current_len];
    r.f32s_into("parameter", &mut v)?;
    let moments = match adam_step {
        None => None,
        Some(t) if t < 1 => return Err(bad("adam step", "t ≥ 1", t.to_string())),
        Some(t) => {
            let (mut m, mut mv) = (vec![0.0; current_len], vec![0.0; current_len]);
            r.f32s_into("adam m", &mut m)?;
            r.f32s_into("adam v", &mut mv)?;
            Some((t, m, mv))
        }
    };
    Ok((v, moments))
}

/// Hands `saved` (in visit order, `ids` the current parameters') back: the Adam moments into
/// `optim`, and the values as a mapper that loads them into the module.
pub(crate) fn restore_params(optim: &mut FusedAdam, ids: Vec<ParamId>, saved: Vec<SavedParam>) -> LoadParams {
    let mut values = Vec::with_capacity(saved.len());
    let mut moments = Vec::new();
    for (id, (v, m)) in ids.into_iter().zip(saved) {
        values.push(v);
        if let Some((t, m, mv)) = m {
            moments.push((id, m, mv, t));
        }
    }
    optim.set_moments(moments);
    LoadParams { values: values.into_iter() }
}
