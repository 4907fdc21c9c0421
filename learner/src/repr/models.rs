//! The transition model `P̂(s_t, c̄) → s_{t+k}` and the reward model `R̂(s_t, c̄) → R_{s_t}^c`
//! that the action-chunk bisimulation metric (Eq. 3) is estimated with.
//!
//! # Deviations and decisions
//! - `P̂` is MERLION's deterministic form (paper table 6, referred to by appendix C.2):
//!   `Linear(obs+latent → hidden) → LayerNorm → ReLU → Linear(→ obs_dim)`. With a point mass
//!   the `W_2` of Eq. 3 is the Euclidean distance between two predictions. The Gaussian head the
//!   spec allows as an option is not built.
//! - `R̂` is the 3-layer MLP of appendix C.2 (ReLU after every layer but the last), without
//!   MERLION's final tanh: `R_{s_t}^c` is a discounted sum of `k` rewards and is not bounded by 1.

use burn::module::Module;
use burn::nn::{LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};

/// `P̂` and `R̂` together: they share one optimiser (Adam, lr 1e-4).
#[derive(Module, Debug)]
pub struct BisimModels {
    pub transition: TransitionModel,
    pub reward: RewardModel,
}

impl BisimModels {
    pub fn new(obs_dim: usize, latent_dim: usize, hidden: usize, device: &Device) -> Self {
        Self {
            transition: TransitionModel::new(obs_dim, latent_dim, hidden, device),
            reward: RewardModel::new(obs_dim, latent_dim, hidden, device),
        }
    }
}

#[derive(Module, Debug)]
pub struct TransitionModel {
    pub fc_in: Linear,
    pub norm: LayerNorm,
    pub fc_out: Linear,
}

impl TransitionModel {
    pub fn new(obs_dim: usize, latent_dim: usize, hidden: usize, device: &Device) -> Self {
        Self {
            fc_in: LinearConfig::new(obs_dim + latent_dim, hidden).init(device),
            norm: LayerNormConfig::new(hidden).init(device),
            fc_out: LinearConfig::new(hidden, obs_dim).init(device),
        }
    }

    /// `s_c: [batch, obs_dim + latent_dim]` (the concatenation `[s_t, c̄]`) → `[batch, obs_dim]`.
    pub fn forward(&self, s_c: Tensor<2>) -> Tensor<2> {
        self.fc_out
            .forward(relu(self.norm.forward(self.fc_in.forward(s_c))))
    }
}

#[derive(Module, Debug)]
pub struct RewardModel {
    pub fc_1: Linear,
    pub fc_2: Linear,
    pub fc_3: Linear,
}

impl RewardModel {
    pub fn new(obs_dim: usize, latent_dim: usize, hidden: usize, device: &Device) -> Self {
        Self {
            fc_1: LinearConfig::new(obs_dim + latent_dim, hidden).init(device),
            fc_2: LinearConfig::new(hidden, hidden).init(device),
            fc_3: LinearConfig::new(hidden, 1).init(device),
        }
    }

    /// `s_c: [batch, obs_dim + latent_dim]` → `[batch, 1]`.
    pub fn forward(&self, s_c: Tensor<2>) -> Tensor<2> {
        let x = relu(self.fc_1.forward(s_c));
        let x = relu(self.fc_2.forward(x));
        self.fc_3.forward(x)
    }
}
