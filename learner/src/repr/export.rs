//! Export of burn layers into the flat weights layout of [`protocol::snapshot`].
//!
//! The convention (fixed there): for each linear layer in order, the weight `[d_in, d_out]`
//! row-major (burn's `Linear` weight layout, `y = x W + b`), then the bias `[d_out]` (zeros for a
//! layer built without bias). The TD3 policy uses the same exporter for its section.

use burn::nn::Linear;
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
    MlpLayout { dims }
}
