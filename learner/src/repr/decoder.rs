//! The chunk decoder `D_ψ: c̄ → c`, a one-sided inverse of the encoder (Eq. 4).
//!
//! An MLP `latent_dim → hidden → … → k·act_dim` with ReLU between layers; its output is
//! squashed with `tanh` and scaled to the action bounds, `c = mid + half ⊙ tanh(·)`, so that
//! every decoded chunk is executable. The same network runs in the actors from a weights
//! snapshot ([`protocol::snapshot::Snapshot::decode`]).

use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor, TensorData};

#[derive(Module, Debug)]
pub struct ChunkDecoder {
    pub layers: Vec<Linear>,
    /// `(high + low) / 2` per action dimension, repeated over the `k` steps. `[k·act_dim]`
    pub mid: Tensor<1>,
    /// `(high − low) / 2`, likewise. `[k·act_dim]`
    pub half: Tensor<1>,
    pub k: usize,
    pub act_dim: usize,
}

impl ChunkDecoder {
    /// `n_layers` linear layers (≥ 1); `hidden` is the width of the hidden ones.
    pub fn new(
        latent_dim: usize,
        hidden: usize,
        n_layers: usize,
        k: usize,
        act_low: &[f32],
        act_high: &[f32],
        device: &Device,
    ) -> Self {
        let act_dim = act_low.len();
        let mut dims = vec![latent_dim];
        dims.extend(std::iter::repeat_n(hidden, n_layers.saturating_sub(1)));
        dims.push(k * act_dim);
        let layers = dims
            .windows(2)
            .map(|w| LinearConfig::new(w[0], w[1]).init(device))
            .collect();
        let mid: Vec<f32> = (0..k * act_dim)
            .map(|i| 0.5 * (act_high[i % act_dim] + act_low[i % act_dim]))
            .collect();
        let half: Vec<f32> = (0..k * act_dim)
            .map(|i| 0.5 * (act_high[i % act_dim] - act_low[i % act_dim]))
            .collect();
        Self {
            layers,
            mid: Tensor::from_data(TensorData::new(mid, [k * act_dim]), device),
            half: Tensor::from_data(TensorData::new(half, [k * act_dim]), device),
            k,
            act_dim,
        }
    }

    /// Hidden widths, for the snapshot layout.
    pub fn hidden_dims(&self) -> Vec<usize> {
        self.layers[..self.layers.len() - 1]
            .iter()
            .map(|l| l.weight.dims()[1])
            .collect()
    }

    /// `c = D_ψ(c̄)`. `latent: [batch, latent_dim]` → `[batch, k, act_dim]`, inside the bounds.
    pub fn forward(&self, latent: Tensor<2>) -> Tensor<3> {
        let batch = latent.dims()[0];
        let mut x = latent;
        let n = self.layers.len();
        for (i, layer) in self.layers.iter().enumerate() {
            x = layer.forward(x);
            if i + 1 < n {
                x = relu(x);
            }
        }
        // [batch, k·act_dim]: mid + half ⊙ tanh(x)
        let c = x.tanh() * self.half.clone().unsqueeze_dim(0) + self.mid.clone().unsqueeze_dim(0);
        c.reshape([batch, self.k, self.act_dim])
    }
}
