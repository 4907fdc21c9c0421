//! The shared networks of [`crate::algo::nets`] on burn-flex tensors, for the algorithms'
//! reference updates (autodiff for the gradients): the actor MLP ([`Actor`]) and the stacked
//! critics ([`Critics`], `nc` of them: their first layers side by side as one
//! `[in, nc·hidden]` matmul, the second and third layers as batched `[nc, ·, ·]` matmuls, so the
//! twin critic costs three matmuls instead of six), built from and read back as [`FlatMlp`]s.

// burn's `slice` takes one range per leading dimension: `[0..1]` selects critic 1.
#![allow(clippy::single_range_in_vec_init)]

use burn::module::{Module, Param};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor, TensorData};

use crate::algo::nets::FlatMlp;

pub(crate) fn tensor2(values: &[f32], shape: [usize; 2], device: &Device) -> Tensor<2> {
    Tensor::from_data(TensorData::new(values.to_vec(), shape), device)
}

pub(crate) fn param<const D: usize>(values: Vec<f32>, shape: [usize; D], device: &Device) -> Param<Tensor<D>> {
    Param::from_tensor(Tensor::from_data(TensorData::new(values, shape), device))
}

pub(crate) fn to_vec<const D: usize>(t: &Param<Tensor<D>>) -> Vec<f32> {
    t.val()
        .into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .expect("f32 parameter data")
}

/// `τ·online + (1 − τ)·target`, on the target's (plain) device.
pub(crate) fn soft<const D: usize>(
    target: &Param<Tensor<D>>,
    online: &Param<Tensor<D>>,
    tau: f32,
) -> Param<Tensor<D>> {
    let online = online.val().inner();
    Param::from_tensor(online.mul_scalar(tau) + target.val().mul_scalar(1.0 - tau))
}

/// `π_ω`: `obs_dim → hidden → hidden → latent_dim`, ReLU, output `b·tanh`.
#[derive(Module, Debug)]
pub(crate) struct Actor {
    w1: Param<Tensor<2>>, // [obs_dim, hidden]
    b1: Param<Tensor<1>>, // [hidden]
    w2: Param<Tensor<2>>, // [hidden, hidden]
    b2: Param<Tensor<1>>, // [hidden]
    w3: Param<Tensor<2>>, // [hidden, latent_dim]
    b3: Param<Tensor<1>>, // [latent_dim]
}

impl Actor {
    pub(crate) fn from_flat(flat: &FlatMlp, device: &Device) -> Self {
        let p = |l: usize| {
            let (w, b) = flat.layer(l);
            let (d_in, d_out) = (flat.dims[l], flat.dims[l + 1]);
            (
                param(w.to_vec(), [d_in, d_out], device),
                param(b.to_vec(), [d_out], device),
            )
        };
        let ((w1, b1), (w2, b2), (w3, b3)) = (p(0), p(1), p(2));
        Self {
            w1,
            b1,
            w2,
            b2,
            w3,
            b3,
        }
    }

    pub(crate) fn to_flat(&self) -> FlatMlp {
        let [obs_dim, hidden] = self.w1.dims();
        let [_, latent_dim] = self.w3.dims();
        let mut params = Vec::new();
        for (w, b) in [
            (&self.w1, &self.b1),
            (&self.w2, &self.b2),
            (&self.w3, &self.b3),
        ] {
            params.extend(to_vec(w));
            params.extend(to_vec(b));
        }
        FlatMlp {
            dims: vec![obs_dim, hidden, hidden, latent_dim],
            params,
        }
    }

    /// `π(s) = b·tanh(…)`.  [n, obs_dim] → [n, latent_dim]
    pub(crate) fn forward(&self, s: Tensor<2>, b: f32) -> Tensor<2> {
        self.raw(s).tanh().mul_scalar(b) // [n, latent_dim]
    }

    /// The last layer's output, no output map (SAC's Gaussian head: mean, then raw log-std).
    /// [n, obs_dim] → [n, out]
    pub(crate) fn raw(&self, s: Tensor<2>) -> Tensor<2> {
        let h = relu(s.matmul(self.w1.val()) + self.b1.val().unsqueeze_dim(0)); // [n, hidden]
        let h = relu(h.matmul(self.w2.val()) + self.b2.val().unsqueeze_dim(0)); // [n, hidden]
        h.matmul(self.w3.val()) + self.b3.val().unsqueeze_dim(0) // [n, out]
    }

    pub(crate) fn soft_update(&self, online: &Self, tau: f32) -> Self {
        Self {
            w1: soft(&self.w1, &online.w1, tau),
            b1: soft(&self.b1, &online.b1, tau),
            w2: soft(&self.w2, &online.w2, tau),
            b2: soft(&self.b2, &online.b2, tau),
            w3: soft(&self.w3, &online.w3, tau),
            b3: soft(&self.b3, &online.b3, tau),
        }
    }
}

/// `Q_θ1, Q_θ2` (or `Q_θ1` alone): each `critic_in → hidden → hidden → 1`, ReLU, stored
/// stacked.
#[derive(Module, Debug)]
pub(crate) struct Critics {
    w1: Param<Tensor<2>>, // [critic_in, nc·hidden]: critic 1's columns, then critic 2's
    b1: Param<Tensor<1>>, // [nc·hidden]
    w2: Param<Tensor<3>>, // [nc, hidden, hidden]
    b2: Param<Tensor<3>>, // [nc, 1, hidden]
    w3: Param<Tensor<3>>, // [nc, hidden, 1]
    b3: Param<Tensor<3>>, // [nc, 1, 1]
}

impl Critics {
    pub(crate) fn from_flat(critics: &[FlatMlp], device: &Device) -> Self {
        let (d_in, h, nc) = (critics[0].dims[0], critics[0].dims[1], critics.len());
        let mut w1 = vec![0.0; d_in * nc * h];
        let mut b1 = Vec::with_capacity(nc * h);
        let (mut w2, mut b2, mut w3, mut b3) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for (m, c) in critics.iter().enumerate() {
            let (w, b) = c.layer(0);
            for r in 0..d_in {
                w1[r * nc * h + m * h..r * nc * h + (m + 1) * h]
                    .copy_from_slice(&w[r * h..(r + 1) * h]);
            }
            b1.extend_from_slice(b);
            let (w, b) = c.layer(1);
            w2.extend_from_slice(w);
            b2.extend_from_slice(b);
            let (w, b) = c.layer(2);
            w3.extend_from_slice(w);
            b3.extend_from_slice(b);
        }
        Self {
            w1: param(w1, [d_in, nc * h], device),
            b1: param(b1, [nc * h], device),
            w2: param(w2, [nc, h, h], device),
            b2: param(b2, [nc, 1, h], device),
            w3: param(w3, [nc, h, 1], device),
            b3: param(b3, [nc, 1, 1], device),
        }
    }

    /// How many critics are stacked.
    pub(crate) fn count(&self) -> usize {
        self.w2.dims()[0]
    }

    pub(crate) fn to_flat(&self, m: usize) -> FlatMlp {
        let [d_in, h2] = self.w1.dims();
        let h = h2 / self.count();
        let w1 = to_vec(&self.w1);
        let mut params = Vec::new();
        for r in 0..d_in {
            params.extend_from_slice(&w1[r * h2 + m * h..r * h2 + (m + 1) * h]);
        }
        params.extend_from_slice(&to_vec(&self.b1)[m * h..(m + 1) * h]);
        params.extend_from_slice(&to_vec(&self.w2)[m * h * h..(m + 1) * h * h]);
        params.extend_from_slice(&to_vec(&self.b2)[m * h..(m + 1) * h]);
        params.extend_from_slice(&to_vec(&self.w3)[m * h..(m + 1) * h]);
        params.push(to_vec(&self.b3)[m]);
        FlatMlp {
            dims: vec![d_in, h, h, 1],
            params,
        }
    }

    /// All critics at once.  [n, critic_in] → [nc, n, 1]
    pub(crate) fn forward(&self, x: Tensor<2>) -> Tensor<3> {
        let [n, _] = x.dims();
        let [_, h2] = self.w1.dims();
        let nc = self.count();
        let h1 = relu(x.matmul(self.w1.val()) + self.b1.val().unsqueeze_dim(0)); // [n, nc·hidden]
        let h1 = h1.reshape([n, nc, h2 / nc]).swap_dims(0, 1); // [nc, n, hidden]
        let h2 = relu(h1.matmul(self.w2.val()) + self.b2.val()); // [nc, n, hidden]
        h2.matmul(self.w3.val()) + self.b3.val() // [nc, n, 1]
    }

    /// `Q_1` alone with its weights held constant, so that a loss on it moves only what
    /// produced `x` (the actor).  [n, critic_in] → [n, 1]
    pub(crate) fn q1_constant_weights(&self, x: Tensor<2>) -> Tensor<2> {
        let [d_in, h2] = self.w1.dims();
        let h = h2 / self.count();
        let w1 = self.w1.val().detach().slice([0..d_in, 0..h]); // [critic_in, hidden]
        let b1 = self.b1.val().detach().slice([0..h]); // [hidden]
        let w2 = self.w2.val().detach().slice([0..1]).reshape([h, h]);
        let b2 = self.b2.val().detach().slice([0..1]).reshape([1, h]);
        let w3 = self.w3.val().detach().slice([0..1]).reshape([h, 1]);
        let b3 = self.b3.val().detach().slice([0..1]).reshape([1, 1]);
        let h1 = relu(x.matmul(w1) + b1.unsqueeze_dim(0)); // [n, hidden]
        let h2 = relu(h1.matmul(w2) + b2); // [n, hidden]
        h2.matmul(w3) + b3 // [n, 1]
    }

    /// Every critic with the weights held constant, so that a loss on them moves only what
    /// produced `x` (SAC's actor, through the smaller of its two critics).
    /// [n, critic_in] → [nc, n, 1]
    pub(crate) fn forward_constant_weights(&self, x: Tensor<2>) -> Tensor<3> {
        let [n, _] = x.dims();
        let [_, h2] = self.w1.dims();
        let nc = self.count();
        let h1 = relu(x.matmul(self.w1.val().detach()) + self.b1.val().detach().unsqueeze_dim(0));
        let h1 = h1.reshape([n, nc, h2 / nc]).swap_dims(0, 1); // [nc, n, hidden]
        let h2 = relu(h1.matmul(self.w2.val().detach()) + self.b2.val().detach()); // [nc, n, hidden]
        h2.matmul(self.w3.val().detach()) + self.b3.val().detach() // [nc, n, 1]
    }

    pub(crate) fn soft_update(&self, online: &Self, tau: f32) -> Self {
        Self {
            w1: soft(&self.w1, &online.w1, tau),
            b1: soft(&self.b1, &online.b1, tau),
            w2: soft(&self.w2, &online.w2, tau),
            b2: soft(&self.b2, &online.b2, tau),
            w3: soft(&self.w3, &online.w3, tau),
            b3: soft(&self.b3, &online.b3, tau),
        }
    }
}

