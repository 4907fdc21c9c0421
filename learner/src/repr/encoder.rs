//! The chunk encoder `E_φ: c → c̄` (paper appendix C.2): a Decision-Transformer-style causal
//! Transformer over the `k` action tokens, or (ablation "w/o Transformer") an MLP over the
//! flattened chunk.
//!
//! # Deviations and decisions
//! - Blocks are GPT-2 style pre-LayerNorm with a final LayerNorm, as in the Decision
//!   Transformer code the paper builds on, but with ReLU in the feed-forward (table 7) instead of
//!   GELU.
//! - Q, K and V come from one fused `d_model → 3·d_model` linear layer (one GEMM instead of
//!   three); with one head this is the same function as separate projections.
//! - Only the last token's output is used (`c̄` is the projection of token `k−1`). In the last
//!   block, the query, the attention output projection and the feed-forward are therefore
//!   computed for that token alone; keys and values still come from all `k` tokens. This is the
//!   same function as running the whole block and slicing afterwards, with about a third fewer
//!   FLOPs.
//! - Attention uses burn's batched matmul. Broadcast products and sums instead (for `k` of 4
//!   or 8 tokens) were measured no faster for the forward and backward at batch 100.
//! - Dropout (p = 0.1) on the embeddings, the attention weights and both residual branches, as
//!   in GPT-2. It is on when the forward is given a random source (`Some(rng)`) and off with
//!   `None`, so the decoder can backpropagate through a frozen encoder without dropout. The
//!   masks are drawn on the host from that source, 16 bits per element (keep probability
//!   `⌊65536·(1−p)⌉ / 65536`, scaled by its exact inverse), and uploaded as one tensor each:
//!   burn's per-element Bernoulli sampler cost about as much as a tenth of the whole step.
//! - The MLP encoder has `n_layers` hidden layers of width `d_model` with ReLU.

use burn::module::{Module, Param};
use burn::nn::{LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::tensor::activation::{relu, softmax};
use burn::tensor::{Device, Distribution, Tensor, TensorData};
use rand::RngCore;

use super::config::{AcrConfig, EncoderKind};
use super::draws::dropout_mask;

/// `E_φ`: either network, behind one forward. (One value per representation, so the size
/// difference between the variants does not matter.)
#[allow(clippy::large_enum_variant)]
#[derive(Module, Debug)]
pub enum ChunkEncoder {
    Transformer(CausalTransformer),
    Mlp(MlpEncoder),
}

impl ChunkEncoder {
    pub fn new(cfg: &AcrConfig, act_dim: usize, device: &Device) -> Self {
        let latent_dim = cfg.latent_dim_for(act_dim);
        match cfg.encoder {
            EncoderKind::Transformer => {
                Self::Transformer(CausalTransformer::new(cfg, act_dim, latent_dim, device))
            }
            EncoderKind::Mlp => Self::Mlp(MlpEncoder::new(cfg, act_dim, latent_dim, device)),
        }
    }

    /// `c̄ = E_φ(c)`. `chunk: [batch, k, act_dim]` → `[batch, latent_dim]`. Dropout is on
    /// when `rng` is given (training steps of `φ`), off with `None`.
    pub fn forward(&self, chunk: Tensor<3>, rng: Option<&mut dyn RngCore>) -> Tensor<2> {
        match self {
            Self::Transformer(t) => t.forward(chunk, rng),
            Self::Mlp(m) => m.forward(chunk),
        }
    }
}

/// Inverted dropout with a host-drawn mask (see the module docs).
fn dropout<const D: usize>(x: Tensor<D>, p: f64, rng: &mut Option<&mut dyn RngCore>) -> Tensor<D> {
    let Some(rng) = rng.as_deref_mut() else {
        return x;
    };
    let shape = x.shape();
    let Some(mask) = dropout_mask(shape.num_elements(), p, rng) else {
        return x;
    };
    let mask = Tensor::<D>::from_data(TensorData::new(mask, shape), &x.device());
    x * mask
}


/// One pre-LN Transformer block with causal self-attention.
#[derive(Module, Debug)]
pub struct Block {
    pub ln_1: LayerNorm,
    /// Fused `W_Q | W_K | W_V`: `[d_model, 3·d_model]`.
    pub qkv: Linear,
    pub proj: Linear,
    pub ln_2: LayerNorm,
    pub ff_in: Linear,
    pub ff_out: Linear,
}

/// The causal Transformer encoder of appendix C.2.
#[derive(Module, Debug)]
pub struct CausalTransformer {
    /// Token embedding `Linear(act_dim → d_model)`.
    pub embed_action: Linear,
    /// Learned embedding of the in-chunk index `i ∈ [0, k)`: `[k, d_model]`.
    pub embed_step: Param<Tensor<2>>,
    pub blocks: Vec<Block>,
    pub ln_f: LayerNorm,
    /// Projection of the last token to `latent_dim`.
    pub head: Linear,
    pub n_heads: usize,
    pub dropout: f64,
}

impl CausalTransformer {
    pub fn new(cfg: &AcrConfig, act_dim: usize, latent_dim: usize, device: &Device) -> Self {
        let d = cfg.d_model;
        let blocks = (0..cfg.n_layers)
            .map(|_| Block {
                ln_1: LayerNormConfig::new(d).init(device),
                qkv: LinearConfig::new(d, 3 * d).init(device),
                proj: LinearConfig::new(d, d).init(device),
                ln_2: LayerNormConfig::new(d).init(device),
                ff_in: LinearConfig::new(d, cfg.d_ff).init(device),
                ff_out: LinearConfig::new(cfg.d_ff, d).init(device),
            })
            .collect();
        let embed_step = Tensor::<2>::random([cfg.k, d], Distribution::Normal(0.0, 0.02), device);
        Self {
            embed_action: LinearConfig::new(act_dim, d).init(device),
            embed_step: Param::from_tensor(embed_step),
            blocks,
            ln_f: LayerNormConfig::new(d).init(device),
            head: LinearConfig::new(d, latent_dim).init(device),
            n_heads: cfg.n_heads,
            dropout: cfg.dropout,
        }
    }

    /// `chunk: [batch, k, act_dim]` → `c̄: [batch, latent_dim]`.
    pub fn forward(&self, chunk: Tensor<3>, rng: Option<&mut dyn RngCore>) -> Tensor<2> {
        self.forward_impl(chunk, rng, true)
    }

    /// `prune_last`: run the last block for the last token only (the same function).
    fn forward_impl(
        &self,
        chunk: Tensor<3>,
        mut rng: Option<&mut dyn RngCore>,
        prune_last: bool,
    ) -> Tensor<2> {
        let [batch, k, _] = chunk.dims();
        let device = chunk.device();
        let p = self.dropout;
        // token_i = W_a a_{t+i} + e_i
        let mut h = self.embed_action.forward(chunk) + self.embed_step.val().unsqueeze_dim(0); // [batch, k, d]
        h = dropout(h, p, &mut rng);
        let d = h.dims()[2];
        let heads = self.n_heads;
        let dh = d / heads;
        let scale = 1.0 / (dh as f32).sqrt();
        // Additive causal mask: −∞ above the diagonal (token i attends to j ≤ i).
        let mask_rows: Vec<f32> = (0..k * k)
            .map(|ij| if ij % k > ij / k { -1.0e9 } else { 0.0 })
            .collect();
        let causal =
            Tensor::<2>::from_data(burn::tensor::TensorData::new(mask_rows, [k, k]), &device); // [k, k]
        let n_blocks = self.blocks.len();
        for (idx, block) in self.blocks.iter().enumerate() {
            let last_block = prune_last && idx + 1 == n_blocks;
            let a = block.ln_1.forward(h.clone());
            let qkv = block.qkv.forward(a); // [batch, k, 3d]
            let q_rows = if last_block { 1 } else { k };
            let q = qkv.clone().narrow(1, k - q_rows, q_rows).narrow(2, 0, d); // [batch, q_rows, d]
            let key = qkv.clone().narrow(2, d, d); // [batch, k, d]
            let val = qkv.narrow(2, 2 * d, d); // [batch, k, d]
            let q = q.reshape([batch, q_rows, heads, dh]).swap_dims(1, 2); // [batch, H, q_rows, dh]
            let key = key.reshape([batch, k, heads, dh]).swap_dims(1, 2); // [batch, H, k, dh]
            let val = val.reshape([batch, k, heads, dh]).swap_dims(1, 2); // [batch, H, k, dh]
            let mask = causal.clone().narrow(0, k - q_rows, q_rows); // [q_rows, k]
            let scores = q.matmul(key.swap_dims(2, 3)) * scale + mask.unsqueeze_dims::<4>(&[0, 1]); // [batch, H, q_rows, k]
            let weights = dropout(softmax(scores, 3), p, &mut rng);
            let ctx = weights.matmul(val); // [batch, H, q_rows, dh]
            let ctx = ctx.swap_dims(1, 2).reshape([batch, q_rows, d]); // [batch, q_rows, d]
            let resid = if last_block { h.narrow(1, k - 1, 1) } else { h }; // [batch, q_rows, d]
            let h1 = resid + dropout(block.proj.forward(ctx), p, &mut rng);
            let f = relu(block.ff_in.forward(block.ln_2.forward(h1.clone()))); // [batch, q_rows, d_ff]
            h = h1 + dropout(block.ff_out.forward(f), p, &mut rng);
        }
        let rows = h.dims()[1];
        let last = h.narrow(1, rows - 1, 1).reshape([batch, d]); // [batch, d]
        self.head.forward(self.ln_f.forward(last)) // [batch, latent_dim]
    }
}

/// Ablation "w/o Transformer": `c̄ = MLP(flatten(c))`.
#[derive(Module, Debug)]
pub struct MlpEncoder {
    pub layers: Vec<Linear>,
}

impl MlpEncoder {
    pub fn new(cfg: &AcrConfig, act_dim: usize, latent_dim: usize, device: &Device) -> Self {
        let mut dims = vec![cfg.k * act_dim];
        dims.extend(std::iter::repeat_n(cfg.d_model, cfg.n_layers));
        dims.push(latent_dim);
        let layers = dims
            .windows(2)
            .map(|w| LinearConfig::new(w[0], w[1]).init(device))
            .collect();
        Self { layers }
    }

    /// `chunk: [batch, k, act_dim]` → `[batch, latent_dim]`.
    pub fn forward(&self, chunk: Tensor<3>) -> Tensor<2> {
        let [batch, k, act_dim] = chunk.dims();
        let mut x = chunk.reshape([batch, k * act_dim]); // [batch, k·act_dim]
        let n = self.layers.len();
        for (i, layer) in self.layers.iter().enumerate() {
            x = layer.forward(x);
            if i + 1 < n {
                x = relu(x);
            }
        }
        x
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn pruned_last_block_is_the_same_function() {
        let device = Device::flex();
        let cfg = AcrConfig {
            d_model: 16,
            d_ff: 32,
            n_layers: 3,
            n_heads: 2,
            ..AcrConfig::default()
        };
        let enc = CausalTransformer::new(&cfg, 3, 5, &device);
        let data: Vec<f32> = (0..6 * 4 * 3)
            .map(|i| ((i * 37 % 17) as f32 / 8.0) - 1.0)
            .collect();
        let x = Tensor::<3>::from_data(TensorData::new(data, [6, 4, 3]), &device);
        let a = enc
            .forward_impl(x.clone(), None, true)
            .into_data()
            .convert::<f32>();
        let b = enc
            .forward_impl(x, None, false)
            .into_data()
            .convert::<f32>();
        let (a, b) = (a.as_slice::<f32>().unwrap(), b.as_slice::<f32>().unwrap());
        let err = a
            .iter()
            .zip(b)
            .map(|(p, q)| (p - q).abs())
            .fold(0.0f32, f32::max);
        assert!(err < 1e-5, "pruned vs full last block: {err}");
    }

    #[test]
    fn host_dropout_keeps_the_expected_fraction_and_mean() {
        let device = Device::flex();
        let x = Tensor::<2>::ones([200, 500], &device);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let mut some: Option<&mut dyn RngCore> = Some(&mut rng);
        let y = dropout(x.clone(), 0.1, &mut some)
            .into_data()
            .convert::<f32>();
        let y = y.as_slice::<f32>().unwrap();
        let zeros = y.iter().filter(|v| **v == 0.0).count() as f64 / y.len() as f64;
        let mean = y.iter().map(|v| f64::from(*v)).sum::<f64>() / y.len() as f64;
        assert!((zeros - 0.1).abs() < 0.005, "dropped fraction {zeros}");
        assert!((mean - 1.0).abs() < 0.01, "mean {mean}");
        let mut none: Option<&mut dyn RngCore> = None;
        let same = dropout(x, 0.1, &mut none).into_data().convert::<f32>();
        assert!(same.as_slice::<f32>().unwrap().iter().all(|v| *v == 1.0));
    }
}
