//! A multi-layer perceptron's forward and backward over any list of layers, on host buffers.
//!
//! Each [`Layer`] is a dense product in burn's `[din, dout]` layout ([`Dense`]), an optional
//! layer norm ([`LayerNorm`]) and an [`Activation`] (the identity for an output layer):
//! `out_l = act_l(norm_l(out_{l−1} · W_l + b_l))`. Where the parameters live is the caller's:
//! [`MlpParams`] and [`MlpGrads`] hand the layers' buffers over (one flat vector in [`Flat`]
//! and [`FlatMut`]'s order, or anything else, such as burn's parameters moved to the host).
//!
//! The forward leaves in a caller-owned `cache` (`[f32; cache_len(rows)]`) what the backward
//! reads: every layer's output and, for a layer with a norm, its `x̂` and `1/σ`. The backward
//! takes the same input `x`, the cache and `dy`, and uses a caller-owned `scratch`
//! (`[f32; scratch_len(rows)]`) for the gradient between layers. Nothing allocates.
//!
//! Everything is `#[inline(always)]`: a caller's AVX2 build compiles the loops for AVX2 too, and
//! (Rust neither reorders nor fuses floating-point operations) gives its plain build's bits.

use super::act::Activation;
use super::gemm::Write;
use super::linear::{Dense, InputGrad};
use super::norm::LayerNorm;

/// One layer: `act(norm(x · W + b))`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Layer {
    pub dense: Dense,
    /// A layer norm (learned `γ`, `β`) between the product and the activation.
    pub norm: bool,
    pub act: Activation,
}

impl Layer {
    /// `act(x · W + b)`, no norm.
    pub fn new(din: usize, dout: usize, act: Activation) -> Self {
        Self {
            dense: Dense { din, dout },
            norm: false,
            act,
        }
    }

    /// The same layer with a layer norm before its activation.
    pub fn with_norm(self) -> Self {
        Self { norm: true, ..self }
    }

    /// Its parameters' length in the flat order: `W`, `b`, then `γ`, `β` with a norm.
    pub fn param_len(&self) -> usize {
        let Dense { din, dout } = self.dense;
        din * dout + dout + if self.norm { 2 * dout } else { 0 }
    }

    /// Its part of the forward's cache: the output, then `x̂` and `1/σ` with a norm.
    fn cache_len(&self, rows: usize) -> usize {
        let n = rows * self.dense.dout;
        if self.norm { 2 * n + rows } else { n }
    }
}

/// Where an MLP's parameters are: layer `l`'s buffers.
pub trait MlpParams {
    /// `(W [din, dout], b [dout])`.
    fn dense(&self, layer: usize) -> (&[f32], &[f32]);
    /// `(γ [dout], β [dout])`; asked only of layers with a norm.
    fn norm(&self, layer: usize) -> (&[f32], &[f32]);
}

/// Where an MLP's parameter gradients go: layer `l`'s buffers, shaped as [`MlpParams`]'.
pub trait MlpGrads {
    /// `(dW, db)`.
    fn dense(&mut self, layer: usize) -> (&mut [f32], &mut [f32]);
    /// `(dγ, dβ)`; asked only of layers with a norm.
    fn norm(&mut self, layer: usize) -> (&mut [f32], &mut [f32]);
}

/// A multi-layer perceptron: a non-empty list of [`Layer`]s, each one's `din` the previous
/// one's `dout`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Mlp {
    layers: Vec<Layer>,
    /// Where each layer's parameters start in the flat order.
    offsets: Vec<usize>,
}

impl Mlp {
    /// Panics on an empty list or where one layer's `din` is not the previous one's `dout`.
    pub fn new(layers: Vec<Layer>) -> Self {
        assert!(!layers.is_empty(), "an MLP has at least one layer");
        for (l, w) in layers.windows(2).enumerate() {
            assert_eq!(
                w[0].dense.dout, w[1].dense.din,
                "layer {l}'s output width is not layer {}'s input width",
                l + 1
            );
        }
        let offsets = layers
            .iter()
            .scan(0, |at, l| {
                let start = *at;
                *at += l.param_len();
                Some(start)
            })
            .collect();
        Self { layers, offsets }
    }

    /// `dims = [d_0, …, d_L]`: `L` dense layers, each hidden one with `act` (after a layer
    /// norm where `norm`), the last one linear.
    pub fn uniform(dims: &[usize], act: Activation, norm: bool) -> Self {
        assert!(dims.len() >= 2, "an MLP has at least one layer");
        let last = dims.len() - 2;
        Self::new(
            dims.windows(2)
                .enumerate()
                .map(|(l, w)| {
                    if l == last {
                        Layer::new(w[0], w[1], Activation::Identity)
                    } else {
                        let layer = Layer::new(w[0], w[1], act);
                        if norm { layer.with_norm() } else { layer }
                    }
                })
                .collect(),
        )
    }

    /// The network a snapshot's [`MlpLayout`](protocol::snapshot::MlpLayout) describes: its
    /// hidden layers with their norms and activations, then a linear output layer. The flat
    /// parameter order ([`Flat`]) is the snapshot's (`W [d_in, d_out]`, `b`, then `γ`, `β`),
    /// so a kit-trained network's flat vector is its snapshot section as it is.
    pub fn from_layout(layout: &protocol::snapshot::MlpLayout) -> Self {
        let layers = (0..layout.n_layers())
            .map(|i| {
                let (din, dout) = layout.layer(i);
                match layout.after(i) {
                    None => Layer::new(din, dout, Activation::Identity),
                    Some(h) => {
                        let layer = Layer::new(din, dout, h.activation.into());
                        if h.layer_norm { layer.with_norm() } else { layer }
                    }
                }
            })
            .collect();
        Self::new(layers)
    }

    /// The snapshot's description of this network, where it has one: every layer but the last
    /// with an activation, the last one linear without a norm. `None` otherwise (a hidden
    /// identity layer, an output activation or norm), which a snapshot cannot describe.
    pub fn layout(&self) -> Option<protocol::snapshot::MlpLayout> {
        let (hidden, last) = self.layers.split_at(self.layers.len() - 1);
        if last[0].act != Activation::Identity || last[0].norm {
            return None;
        }
        let hidden = hidden
            .iter()
            .map(|l| {
                let activation = l.act.to_snapshot()?;
                Some(protocol::snapshot::Hidden { width: l.dense.dout, layer_norm: l.norm, activation })
            })
            .collect::<Option<Vec<_>>>()?;
        Some(protocol::snapshot::MlpLayout::new(self.din(), hidden, self.dout()))
    }

    pub fn layers(&self) -> &[Layer] {
        &self.layers
    }

    /// The input width.
    pub fn din(&self) -> usize {
        self.layers[0].dense.din
    }

    /// The output width.
    pub fn dout(&self) -> usize {
        self.layers[self.layers.len() - 1].dense.dout
    }

    /// The parameters' length in the flat order ([`Flat`]).
    pub fn param_len(&self) -> usize {
        self.layers.iter().map(Layer::param_len).sum()
    }

    /// The forward's cache length for `rows` rows.
    pub fn cache_len(&self, rows: usize) -> usize {
        self.layers.iter().map(|l| l.cache_len(rows)).sum()
    }

    /// The backward's scratch length for `rows` rows: two gradients of the widest layer.
    pub fn scratch_len(&self, rows: usize) -> usize {
        2 * rows * self.widest()
    }

    fn widest(&self) -> usize {
        self.layers.iter().map(|l| l.dense.dout).max().unwrap_or(0)
    }

    /// The network's output `[rows, dout]` in a cache the forward filled.
    pub fn output<'c>(&self, cache: &'c [f32], rows: usize) -> &'c [f32] {
        let last = &self.layers[self.layers.len() - 1];
        let start = self.cache_len(rows) - last.cache_len(rows);
        &cache[start..start + rows * last.dense.dout]
    }

    /// The forward of `x [rows, din]`, caching in `cache` (its first `cache_len(rows)`
    /// elements are overwritten) what [`Self::backward`] reads; the output is
    /// [`Self::output`].
    #[inline(always)]
    pub fn forward(&self, p: &impl MlpParams, x: &[f32], rows: usize, cache: &mut [f32]) {
        assert!(x.len() >= rows * self.din(), "MLP input shorter than rows × din");
        assert!(cache.len() >= self.cache_len(rows), "MLP cache shorter than cache_len");
        let (mut prev, mut at) = (0, 0);
        for (l, layer) in self.layers.iter().enumerate() {
            let Layer { dense, norm, act } = *layer;
            let n = rows * dense.dout;
            let (before, here) = cache.split_at_mut(at);
            let input = if l == 0 {
                &x[..rows * dense.din]
            } else {
                &before[prev..prev + rows * dense.din]
            };
            let (out, rest) = here.split_at_mut(n);
            let (w, b) = p.dense(l);
            dense.forward(input, rows, w, b, out);
            if norm {
                let (xhat, rest) = rest.split_at_mut(n);
                let (g, beta) = p.norm(l);
                LayerNorm { d: dense.dout }.forward_in_place(out, rows, g, beta, xhat, &mut rest[..rows]);
            }
            act.forward(out);
            prev = at;
            at += layer.cache_len(rows);
        }
    }

    /// The backward from `dy [rows, dout]` (the gradient of the output), given the input `x`
    /// and the cache of the forward that produced it: every layer's parameter gradients,
    /// written into `grads` as `params` says, and `dx = ∂/∂x` as `dx` says. `scratch` holds at
    /// least [`Self::scratch_len`] elements; its contents do not matter.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    pub fn backward(
        &self,
        p: &impl MlpParams,
        x: &[f32],
        rows: usize,
        cache: &[f32],
        dy: &[f32],
        grads: &mut impl MlpGrads,
        params: Write,
        dx: InputGrad<'_>,
        scratch: &mut [f32],
    ) {
        let last = self.layers.len() - 1;
        assert!(x.len() >= rows * self.din(), "MLP input shorter than rows × din");
        assert!(dy.len() >= rows * self.dout(), "MLP output gradient shorter than rows × dout");
        assert!(cache.len() >= self.cache_len(rows), "MLP cache shorter than cache_len");
        let width = rows * self.widest();
        let (mut cur, mut other) = scratch[..2 * width].split_at_mut(width);
        let mut dx = Some(dx);
        let mut at = self.cache_len(rows);
        for (l, layer) in self.layers.iter().enumerate().rev() {
            let Layer { dense, norm, act } = *layer;
            let n = rows * dense.dout;
            at -= layer.cache_len(rows);
            let here = &cache[at..at + layer.cache_len(rows)];
            // The gradient of this layer's output: `dy` for the last layer, else `cur`.
            let mut in_dy = l == last;
            if act != Activation::Identity {
                if in_dy {
                    cur[..n].copy_from_slice(&dy[..n]);
                    in_dy = false;
                }
                act.backward(&mut cur[..n], &here[..n]);
            }
            if norm {
                let g = if in_dy { &dy[..n] } else { &cur[..n] };
                let (xhat, rstd) = (&here[n..2 * n], &here[2 * n..2 * n + rows]);
                let (gamma, _) = p.norm(l);
                let (dgamma, dbeta) = grads.norm(l);
                LayerNorm { d: dense.dout }.backward(
                    g,
                    xhat,
                    rstd,
                    rows,
                    gamma,
                    dgamma,
                    dbeta,
                    params,
                    InputGrad::Into(&mut other[..n], Write::Overwrite),
                );
                std::mem::swap(&mut cur, &mut other);
                in_dy = false;
            }
            let g = if in_dy { &dy[..n] } else { &cur[..n] };
            let m = rows * dense.din;
            let (w, _) = p.dense(l);
            let (dw, db) = grads.dense(l);
            if l == 0 {
                let dx = dx.take().expect("the first layer comes last");
                dense.backward_with(&x[..m], g, rows, w, dw, db, params, dx);
            } else {
                let below = &self.layers[l - 1];
                let input = &cache[at - below.cache_len(rows)..][..m];
                dense.backward_with(input, g, rows, w, dw, db, params, InputGrad::Into(&mut other[..m], Write::Overwrite));
                std::mem::swap(&mut cur, &mut other);
            }
        }
    }

    /// Parameters in one flat vector, layer after layer, each `W` (row-major `[din, dout]`),
    /// `b`, then `γ`, `β` with a norm ([`Self::param_len`] in all).
    pub fn flat<'a>(&'a self, data: &'a [f32]) -> Flat<'a> {
        assert!(data.len() >= self.param_len(), "flat parameters shorter than param_len");
        Flat { mlp: self, data }
    }

    /// [`Self::flat`] for gradients.
    pub fn flat_mut<'a>(&'a self, data: &'a mut [f32]) -> FlatMut<'a> {
        assert!(data.len() >= self.param_len(), "flat gradients shorter than param_len");
        FlatMut { mlp: self, data }
    }

    /// Layer `l`'s `(W, b, γ, β)` ranges in the flat order (`γ`, `β` empty without a norm).
    fn ranges(&self, l: usize) -> [std::ops::Range<usize>; 4] {
        let Dense { din, dout } = self.layers[l].dense;
        let w = self.offsets[l];
        let b = w + din * dout;
        let g = b + dout;
        let nd = if self.layers[l].norm { dout } else { 0 };
        [w..b, b..g, g..g + nd, g + nd..g + 2 * nd]
    }
}

/// An MLP's parameters in one flat vector ([`Mlp::flat`]).
pub struct Flat<'a> {
    mlp: &'a Mlp,
    data: &'a [f32],
}

impl MlpParams for Flat<'_> {
    #[inline(always)]
    fn dense(&self, layer: usize) -> (&[f32], &[f32]) {
        let [w, b, ..] = self.mlp.ranges(layer);
        (&self.data[w], &self.data[b])
    }

    #[inline(always)]
    fn norm(&self, layer: usize) -> (&[f32], &[f32]) {
        let [_, _, g, b] = self.mlp.ranges(layer);
        (&self.data[g], &self.data[b])
    }
}

/// An MLP's gradients in one flat vector ([`Mlp::flat_mut`]).
pub struct FlatMut<'a> {
    mlp: &'a Mlp,
    data: &'a mut [f32],
}

impl MlpGrads for FlatMut<'_> {
    #[inline(always)]
    fn dense(&mut self, layer: usize) -> (&mut [f32], &mut [f32]) {
        let [w, b, ..] = self.mlp.ranges(layer);
        let (lo, hi) = self.data.split_at_mut(b.start);
        (&mut lo[w], &mut hi[..b.len()])
    }

    #[inline(always)]
    fn norm(&mut self, layer: usize) -> (&mut [f32], &mut [f32]) {
        let [_, _, g, b] = self.mlp.ranges(layer);
        let (lo, hi) = self.data.split_at_mut(b.start);
        (&mut lo[g], &mut hi[..b.len()])
    }
}

#[cfg(test)]
mod tests {
    use burn::nn::{LayerNorm as BurnLayerNorm, LayerNormConfig, Linear, LinearConfig};
    use burn::tensor::activation;
    use burn::tensor::{Device, Tensor};

    use super::*;
    use crate::nn::testing::{assert_close, host, tensor2, values};

    /// The same network in burn, on the autodiff device, with γ, β moved off 1, 0.
    struct Burn {
        layers: Vec<(Linear, Option<BurnLayerNorm>, Activation)>,
    }

    impl Burn {
        fn new(mlp: &Mlp, device: &Device) -> Self {
            let layers = mlp
                .layers()
                .iter()
                .enumerate()
                .map(|(l, layer)| {
                    let Dense { din, dout } = layer.dense;
                    let lin = LinearConfig::new(din, dout).init(device);
                    let norm = layer.norm.then(|| {
                        let mut ln = LayerNormConfig::new(dout).init(device);
                        let vector = |v: Vec<f32>| {
                            burn::module::Param::from_tensor(Tensor::<1>::from_data(burn::tensor::TensorData::new(v, [dout]), device))
                        };
                        ln.gamma = vector(values(dout, 10 + l as u64, 0.5, 1.0));
                        ln.beta = Some(vector(values(dout, 20 + l as u64, 0.2, 0.0)));
                        ln
                    });
                    (lin, norm, layer.act)
                })
                .collect();
            Self { layers }
        }

        fn flat(&self) -> Vec<f32> {
            let mut out = Vec::new();
            for (lin, norm, _) in &self.layers {
                out.extend(host(lin.weight.val()));
                out.extend(host(lin.bias.as_ref().unwrap().val()));
                if let Some(ln) = norm {
                    out.extend(host(ln.gamma.val()));
                    out.extend(host(ln.beta.as_ref().unwrap().val()));
                }
            }
            out
        }

        fn forward(&self, x: Tensor<2>) -> Tensor<2> {
            let mut h = x;
            for (lin, norm, act) in &self.layers {
                h = lin.forward(h);
                if let Some(ln) = norm {
                    h = ln.forward(h);
                }
                h = match act {
                    Activation::Identity => h,
                    Activation::Relu => activation::relu(h),
                    Activation::Selu => activation::selu(h),
                    Activation::Elu => activation::elu(h, 1.0),
                    Activation::Tanh => activation::tanh(h),
                };
            }
            h
        }

        /// The parameter gradients in the flat order.
        fn grads(&self, g: &burn::tensor::Gradients) -> Vec<f32> {
            let mut out = Vec::new();
            for (lin, norm, _) in &self.layers {
                out.extend(host(lin.weight.val().grad(g).unwrap()));
                out.extend(host(lin.bias.as_ref().unwrap().val().grad(g).unwrap()));
                if let Some(ln) = norm {
                    out.extend(host(ln.gamma.val().grad(g).unwrap()));
                    out.extend(host(ln.beta.as_ref().unwrap().val().grad(g).unwrap()));
                }
            }
            out
        }
    }

    /// Forward, every parameter gradient and the input gradient against burn's modules and
    /// autodiff; then the write modes: `Accumulate` adds one more backward's worth, `Skip`
    /// leaves `dx` alone, and dirty caches and scratch change nothing.
    fn matches_burn(mlp: &Mlp, rows: usize, seed: u64) {
        let device = Device::flex().autodiff();
        device.seed(seed);
        let net = Burn::new(mlp, &device);
        let flat = net.flat();
        assert_eq!(flat.len(), mlp.param_len());
        let (din, dout) = (mlp.din(), mlp.dout());
        let x = values(rows * din, seed, 1.5, 0.1);
        let dy = values(rows * dout, seed + 1, 1.0, 0.0);
        let xt = tensor2(&x, rows, din, &device).require_grad();
        let yt = net.forward(xt.clone());
        let g = (yt.clone() * tensor2(&dy, rows, dout, &device)).sum().backward();
        let (want_y, want_dx, want_grads) = (host(yt), host(xt.grad(&g).unwrap()), net.grads(&g));

        let mut cache = vec![f32::NAN; mlp.cache_len(rows) + 3];
        let mut scratch = vec![f32::NAN; mlp.scratch_len(rows)];
        mlp.forward(&mlp.flat(&flat), &x, rows, &mut cache);
        let what = format!("{:?}", mlp.layers().iter().map(|l| (l.norm, l.act)).collect::<Vec<_>>());
        assert_close(&format!("y of {what}"), mlp.output(&cache, rows), &want_y, 1e-5);

        let mut grads = vec![f32::NAN; mlp.param_len()];
        let mut dx = vec![f32::NAN; rows * din];
        mlp.backward(
            &mlp.flat(&flat),
            &x,
            rows,
            &cache,
            &dy,
            &mut mlp.flat_mut(&mut grads),
            Write::Overwrite,
            InputGrad::Into(&mut dx, Write::Overwrite),
            &mut scratch,
        );
        assert_close(&format!("dx of {what}"), &dx, &want_dx, 1e-4);
        for l in 0..mlp.layers().len() {
            let [w, b, gm, bt] = mlp.ranges(l);
            for (name, r) in [("dW", w), ("db", b), ("dγ", gm), ("dβ", bt)] {
                assert_close(&format!("{name} of layer {l} of {what}"), &grads[r.clone()], &want_grads[r], 1e-4);
            }
        }

        // Dirty scratch changes no bit; Accumulate doubles.
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        let (grads_once, dx_once) = (grads.clone(), dx.clone());
        scratch.fill(1e30);
        mlp.backward(
            &mlp.flat(&flat),
            &x,
            rows,
            &cache,
            &dy,
            &mut mlp.flat_mut(&mut grads),
            Write::Accumulate,
            InputGrad::Into(&mut dx, Write::Accumulate),
            &mut scratch,
        );
        let twice = |v: &[f32]| v.iter().map(|x| 2.0 * x).collect::<Vec<_>>();
        // (To the last bits: the products add into C blockwise.)
        assert_close("accumulated parameter gradients", &grads, &twice(&grads_once), 1e-6);
        assert_close("accumulated input gradient", &dx, &twice(&dx_once), 1e-6);
        let dx_twice = dx.clone();
        mlp.backward(
            &mlp.flat(&flat),
            &x,
            rows,
            &cache,
            &dy,
            &mut mlp.flat_mut(&mut grads),
            Write::Overwrite,
            InputGrad::Skip,
            &mut scratch,
        );
        assert_eq!(bits(&grads), bits(&grads_once), "overwritten again");
        assert_eq!(bits(&dx), bits(&dx_twice), "Skip leaves dx");
    }

    #[test]
    fn every_activation_with_and_without_norm_matches_burn() {
        use Activation::*;
        let mlp = Mlp::new(vec![
            Layer::new(6, 13, Relu).with_norm(),
            Layer::new(13, 9, Selu),
            Layer::new(9, 17, Elu).with_norm(),
            Layer::new(17, 8, Tanh),
            Layer::new(8, 11, Selu).with_norm(),
            Layer::new(11, 5, Identity),
        ]);
        matches_burn(&mlp, 7, 1);
        // An output activation, and one layer alone.
        matches_burn(&Mlp::new(vec![Layer::new(4, 10, Elu), Layer::new(10, 3, Tanh)]), 5, 2);
        matches_burn(&Mlp::new(vec![Layer::new(4, 3, Identity).with_norm()]), 6, 3);
        matches_burn(&Mlp::new(vec![Layer::new(4, 3, Identity)]), 1, 4);
    }

    /// The shapes of ACR's `P̂` (one hidden layer, layer norm, ReLU) and `R̂` (two ReLU
    /// layers, one output).
    #[test]
    fn the_models_shapes_match_burn() {
        matches_burn(&Mlp::uniform(&[12, 24, 5], Activation::Relu, true), 9, 5);
        matches_burn(&Mlp::uniform(&[12, 24, 24, 1], Activation::Relu, false), 9, 6);
    }

    #[test]
    fn uniform_puts_the_activation_on_hidden_layers_only() {
        let mlp = Mlp::uniform(&[3, 4, 5, 2], Activation::Tanh, true);
        let l = mlp.layers();
        assert_eq!(l.len(), 3);
        assert!(l[0].norm && l[1].norm && !l[2].norm);
        assert_eq!((l[1].act, l[2].act), (Activation::Tanh, Activation::Identity));
        assert_eq!(mlp.param_len(), (3 * 4 + 4 + 8) + (4 * 5 + 5 + 10) + (5 * 2 + 2));
        assert_eq!(mlp.cache_len(2), (2 * 8 + 2) + (2 * 10 + 2) + 4);
        assert_eq!(mlp.scratch_len(2), 2 * 2 * 5);
    }

    /// The kit's network and the snapshot's description are one: a layer list through the
    /// snapshot's layout and back is itself, and the kit's forward over a flat vector is the
    /// snapshot's reference forward (`mlp_forward`, what the actors and the export compute)
    /// over the same vector.
    #[test]
    fn a_snapshot_layout_is_a_kit_mlp_and_both_forwards_agree() {
        use protocol::snapshot::{Activation as S, ForwardScratch, Hidden, MlpLayout, mlp_forward};
        let layout = MlpLayout::new(
            6,
            vec![
                Hidden { width: 13, layer_norm: true, activation: S::Relu },
                Hidden::new(9, S::Selu),
                Hidden { width: 17, layer_norm: true, activation: S::Elu },
                Hidden::new(8, S::Tanh),
            ],
            5,
        );
        let mlp = Mlp::from_layout(&layout);
        assert_eq!(mlp.param_len(), layout.n_params());
        assert_eq!(mlp.layout().as_ref(), Some(&layout));
        assert_eq!(mlp.layers()[0], Layer::new(6, 13, Activation::Relu).with_norm());
        assert_eq!(mlp.layers()[4], Layer::new(8, 5, Activation::Identity));

        let rows = 7;
        let flat = values(mlp.param_len(), 31, 0.4, 0.0);
        let x = values(rows * 6, 32, 1.5, 0.0);
        let mut cache = vec![0.0; mlp.cache_len(rows)];
        mlp.forward(&mlp.flat(&flat), &x, rows, &mut cache);
        let mut scratch = ForwardScratch::for_mlp(&layout, rows);
        let mut reference = vec![0.0; rows * 5];
        mlp_forward(&layout, &flat, &x, rows, &mut scratch, &mut reference).unwrap();
        assert_close("kit forward against the snapshot's", mlp.output(&cache, rows), &reference, 1e-5);

        // What a snapshot cannot say is refused rather than dropped.
        assert_eq!(Mlp::new(vec![Layer::new(3, 4, Activation::Identity), Layer::new(4, 2, Activation::Identity)]).layout(), None);
        assert_eq!(Mlp::new(vec![Layer::new(3, 2, Activation::Tanh)]).layout(), None);
        assert_eq!(Mlp::new(vec![Layer::new(3, 2, Activation::Identity).with_norm()]).layout(), None);
        for a in [S::Relu, S::Selu, S::Elu, S::Tanh] {
            assert_eq!(Activation::from(a).to_snapshot(), Some(a));
        }
    }

    #[test]
    #[should_panic(expected = "input width")]
    fn mismatched_widths_are_refused() {
        Mlp::new(vec![Layer::new(3, 4, Activation::Relu), Layer::new(5, 1, Activation::Identity)]);
    }
}
