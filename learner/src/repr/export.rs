//! Export of burn layers into the flat weights layout of [`protocol::snapshot`].
//!
//! The convention (fixed there): for each linear layer in order, the weight `[d_in, d_out]`
//! row-major (burn's `Linear` weight layout, `y = x W + b`), then the bias `[d_out]` (zeros for a
//! layer built without bias). The TD3 policy uses the same exporter for its section.

use burn::module::{Module, ModuleVisitor, Param};
use burn::nn::Linear;
use burn::tensor::Tensor;
use protocol::policy_file::NamedTensor;
use protocol::snapshot::MlpLayout;

/// Appends one `Linear` layer (weight, then bias) to `out`.
pub fn push_linear(linear: &Linear, out: &mut Vec<f32>) {
    let [_, d_out] = linear.weight.dims();
    let weight = linear.weight.val().into_data().convert::<f32>();
    out.extend_from_slice(weight.as_slice::<f32>().expect("f32 weight data"));
    match &linear.bias {
        Some(bias) => {
            let bias = bias.val().into_data().convert::<f32>();
            out.extend_from_slice(bias.as_slice::<f32>().expect("f32 bias data"));
        }
        None => out.extend(std::iter::repeat_n(0.0, d_out)),
    }
}

/// Appends an MLP (its layers in order) to `out`.
pub fn push_mlp<'a>(layers: impl IntoIterator<Item = &'a Linear>, out: &mut Vec<f32>) {
    for layer in layers {
        push_linear(layer, out);
    }
}

/// The [`MlpLayout`] of a stack of `Linear` layers, `[d_in of the first, d_out of each…]`.
pub fn mlp_layout<'a>(layers: impl IntoIterator<Item = &'a Linear>) -> MlpLayout {
    let mut dims = Vec::new();
    for layer in layers {
        let [d_in, d_out] = layer.weight.dims();
        if dims.is_empty() {
            dims.push(d_in);
        }
        dims.push(d_out);
    }
    MlpLayout::relu(dims[0], &dims[1..dims.len() - 1], dims[dims.len() - 1])
}

/// Every float parameter of `module` as a named tensor, `prefix.path.to.param` (burn's own
/// field names and `Vec` indices), in visiting order: what `learner export` carries beside the
/// snapshot (the encoder). Shapes and values as burn holds them (a `Linear` weight is
/// `[d_in, d_out]`).
pub fn named_tensors<M: Module>(prefix: &str, module: &M) -> Vec<NamedTensor> {
    struct Collect {
        path: Vec<String>,
        out: Vec<NamedTensor>,
    }
    impl ModuleVisitor for Collect {
        fn enter_module(&mut self, name: &str, _container_type: &str) {
            self.path.push(name.to_string());
        }
        fn exit_module(&mut self, _name: &str, _container_type: &str) {
            self.path.pop();
        }
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            let tensor = param.val();
            let shape = tensor.dims().to_vec();
            let data = tensor.into_data().convert::<f32>();
            let values = data.as_slice::<f32>().expect("f32 parameter data").to_vec();
            let name = self.path.iter().filter(|p| !p.is_empty()).cloned().collect::<Vec<_>>().join(".");
            self.out.push(NamedTensor { name, shape, values });
        }
    }
    let mut c = Collect { path: vec![prefix.to_string()], out: Vec::new() };
    module.visit(&mut c);
    c.out
}
