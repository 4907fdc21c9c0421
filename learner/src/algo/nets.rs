//! The networks the actor-critics share (TD3's, DDPG's, SAC's), in plain Rust over flat
//! buffers: the flat MLP of the snapshot convention ([`FlatMlp`]), the actor's layout, and the
//! stacked critics (`nc` of them side by side) with their forward pass, the backward pass to
//! their weights for the critic loss, and the backward pass to their input `z` with the weights
//! held constant for an actor loss. Each algorithm's `fast` module writes its own update from
//! these; their burn counterparts are [`crate::algo::nets_burn`].
//!
//! Layouts (all row-major):
//! - an MLP: for each linear layer in order, the weight `[d_in, d_out]`, then the bias `[d_out]`
//!   (the snapshot's convention; the actor's own layout);
//! - critics, stacked (`nc` of them: TD3's and SAC's two, DDPG's one): `W1 [in, nc·h]` (critic
//!   1's columns, then critic 2's), `b1 [nc·h]`, `W2 [nc, h, h]`, `b2 [nc, h]`, `w3 [nc, h]`,
//!   `b3 [nc]`. The input is `(s, z, i/k)`.
//!
//! Every function is `#[inline(always)]`, so that a caller's AVX2+FMA build compiles them too.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::nn::reduce::{col_sum, dot};
use crate::nn::{Dense, Dst, View, Write, gemm, relu, relu_bwd};

/// Flat parameters in the team's convention: for each linear layer in order, the weight
/// `[d_in, d_out]` row-major, then the bias `[d_out]`.
#[derive(Clone, Debug, PartialEq)]
pub struct FlatMlp {
    /// `[d_0, d_1, …, d_L]`.
    pub dims: Vec<usize>,
    pub params: Vec<f32>,
}

impl FlatMlp {
    /// PyTorch's `nn.Linear` default init: weight and bias `U(±1/√d_in)`.
    pub(crate) fn init(dims: &[usize], rng: &mut ChaCha8Rng) -> Self {
        let mut params = Vec::new();
        for w in dims.windows(2) {
            let (d_in, d_out) = (w[0], w[1]);
            let bound = 1.0 / (d_in as f32).sqrt();
            for _ in 0..d_in * d_out + d_out {
                params.push(rng.random_range(-bound..bound));
            }
        }
        Self {
            dims: dims.to_vec(),
            params,
        }
    }

    /// `(weight, bias)` of layer `l`.
    pub fn layer(&self, l: usize) -> (&[f32], &[f32]) {
        let mut offset = 0;
        for w in self.dims.windows(2).take(l) {
            offset += w[0] * w[1] + w[1];
        }
        let (d_in, d_out) = (self.dims[l], self.dims[l + 1]);
        (
            &self.params[offset..offset + d_in * d_out],
            &self.params[offset + d_in * d_out..offset + d_in * d_out + d_out],
        )
    }

    /// Number of linear layers.
    pub fn n_layers(&self) -> usize {
        self.dims.len() - 1
    }
}

/// The critics as named tensors for `learner export --critics`: `critic<m>.<layer>.weight`
/// (`[d_in, d_out]`) and `.bias`, critic by critic from 1.
pub(crate) fn critic_tensors(critics: impl IntoIterator<Item = FlatMlp>) -> Vec<protocol::policy_file::NamedTensor> {
    use protocol::policy_file::NamedTensor;
    let mut out = Vec::new();
    for (c, flat) in critics.into_iter().enumerate() {
        for l in 0..flat.n_layers() {
            let (w, b) = flat.layer(l);
            let (d_in, d_out) = (flat.dims[l], flat.dims[l + 1]);
            let name = format!("critic{}.{l}", c + 1);
            out.push(NamedTensor { name: format!("{name}.weight"), shape: vec![d_in, d_out], values: w.to_vec() });
            out.push(NamedTensor { name: format!("{name}.bias"), shape: vec![d_out], values: b.to_vec() });
        }
    }
    out
}

/// `flat(x)` for `rows` inputs: ReLU after every layer but the last, no output map; plain and
/// allocating, for inspection and tests.
pub(crate) fn mlp_relu(flat: &FlatMlp, x: &[f32], rows: usize) -> Vec<f32> {
    let mut a = x.to_vec();
    for l in 0..flat.n_layers() {
        let (w, b) = flat.layer(l);
        let dense = Dense { din: flat.dims[l], dout: flat.dims[l + 1] };
        let mut y = vec![0.0; rows * dense.dout];
        dense.forward(&a, rows, w, b, &mut y);
        if l + 1 < flat.n_layers() {
            crate::nn::relu(&mut y);
        }
        a = y;
    }
    a
}

/// `row += bias`, then the kit's ReLU, for each of `n` rows of width `w` (row stride `ld`).
#[inline(always)]
pub(crate) fn bias_relu(x: &mut [f32], offset: usize, n: usize, w: usize, ld: usize, bias: &[f32]) {
    for r in 0..n {
        let row = &mut x[offset + r * ld..offset + r * ld + w];
        for (v, b) in row.iter_mut().zip(bias) {
            *v += b;
        }
        relu(row);
    }
}

/// One dense layer of a flat buffer: its sizes, and the offset of its weight (`[din, dout]`,
/// row-major), which its bias (`[dout]`) follows.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Layer {
    pub(crate) dense: Dense,
    pub(crate) w: usize,
}

impl Layer {
    /// The layer's weight and bias in `p`.
    pub(crate) fn params(self, p: &[f32]) -> (&[f32], &[f32]) {
        let len = self.dense.din * self.dense.dout;
        p[self.w..self.w + len + self.dense.dout].split_at(len)
    }

    /// The same, writable (for gradient buffers of the same layout).
    pub(crate) fn params_mut(self, p: &mut [f32]) -> (&mut [f32], &mut [f32]) {
        let len = self.dense.din * self.dense.dout;
        p[self.w..self.w + len + self.dense.dout].split_at_mut(len)
    }
}

/// Sizes of the actor and where each weight starts in its flat vector (the snapshot
/// convention: `W1, b1, W2, b2, W3, b3`, each bias right after its weight).
#[derive(Clone, Copy, Debug)]
pub(crate) struct ActorLayout {
    pub(crate) obs: usize,
    pub(crate) h: usize,
    pub(crate) latent: usize,
    pub(crate) w1: usize,
    pub(crate) w2: usize,
    pub(crate) w3: usize,
    pub(crate) len: usize,
}

impl ActorLayout {
    pub(crate) fn new(obs: usize, h: usize, latent: usize) -> Self {
        let w1 = 0;
        let w2 = w1 + obs * h + h;
        let w3 = w2 + h * h + h;
        Self {
            obs,
            h,
            latent,
            w1,
            w2,
            w3,
            len: w3 + h * latent + latent,
        }
    }

    /// The three layers: sizes and where each weight starts (its bias follows it).
    pub(crate) fn layers(&self) -> [Layer; 3] {
        let (obs, h, l) = (self.obs, self.h, self.latent);
        [
            Layer { dense: Dense { din: obs, dout: h }, w: self.w1 },
            Layer { dense: Dense { din: h, dout: h }, w: self.w2 },
            Layer { dense: Dense { din: h, dout: l }, w: self.w3 },
        ]
    }
}

/// Offsets of the stacked critics' parameters in their flat vector.
#[derive(Clone, Copy, Debug)]
pub(crate) struct CriticLayout {
    pub(crate) cin: usize,
    pub(crate) h: usize,
    /// How many critics are stacked (TD3: 2, DDPG: 1).
    pub(crate) nc: usize,
    pub(crate) w1: usize,
    pub(crate) b1: usize,
    pub(crate) w2: usize,
    pub(crate) b2: usize,
    pub(crate) w3: usize,
    pub(crate) b3: usize,
    pub(crate) len: usize,
}

impl CriticLayout {
    pub(crate) fn new(cin: usize, h: usize, nc: usize) -> Self {
        let w1 = 0;
        let b1 = w1 + cin * nc * h;
        let w2 = b1 + nc * h;
        let b2 = w2 + nc * h * h;
        let w3 = b2 + nc * h;
        let b3 = w3 + nc * h;
        Self {
            cin,
            h,
            nc,
            w1,
            b1,
            w2,
            b2,
            w3,
            b3,
            len: b3 + nc,
        }
    }

    pub(crate) fn pack(&self, critics: &[FlatMlp]) -> Vec<f32> {
        let (cin, h, nc) = (self.cin, self.h, self.nc);
        assert_eq!(critics.len(), nc);
        let mut p = vec![0.0; self.len];
        for (m, c) in critics.iter().enumerate() {
            let (w, b) = c.layer(0);
            for r in 0..cin {
                p[self.w1 + r * nc * h + m * h..self.w1 + r * nc * h + (m + 1) * h]
                    .copy_from_slice(&w[r * h..(r + 1) * h]);
            }
            p[self.b1 + m * h..self.b1 + (m + 1) * h].copy_from_slice(b);
            let (w, b) = c.layer(1);
            p[self.w2 + m * h * h..self.w2 + (m + 1) * h * h].copy_from_slice(w);
            p[self.b2 + m * h..self.b2 + (m + 1) * h].copy_from_slice(b);
            let (w, b) = c.layer(2);
            p[self.w3 + m * h..self.w3 + (m + 1) * h].copy_from_slice(w);
            p[self.b3 + m] = b[0];
        }
        p
    }

    pub(crate) fn unpack(&self, p: &[f32], m: usize) -> FlatMlp {
        let (cin, h, nc) = (self.cin, self.h, self.nc);
        let mut params = Vec::with_capacity(cin * h + h + h * h + h + h + 1);
        for r in 0..cin {
            params.extend_from_slice(
                &p[self.w1 + r * nc * h + m * h..self.w1 + r * nc * h + (m + 1) * h],
            );
        }
        params.extend_from_slice(&p[self.b1 + m * h..self.b1 + (m + 1) * h]);
        params.extend_from_slice(&p[self.w2 + m * h * h..self.w2 + (m + 1) * h * h]);
        params.extend_from_slice(&p[self.b2 + m * h..self.b2 + (m + 1) * h]);
        params.extend_from_slice(&p[self.w3 + m * h..self.w3 + (m + 1) * h]);
        params.push(p[self.b3 + m]);
        FlatMlp {
            dims: vec![cin, h, h, 1],
            params,
        }
    }
}

/// The critics over `x` (`[n, cin]`): fills `h1`, `h2` (`[n, nc·h]`) and `q` (`[nc, n]`).
#[inline(always)]
pub(crate) fn critics_forward(
    cl: &CriticLayout,
    p: &[f32],
    x: &[f32],
    n: usize,
    h1: &mut [f32],
    h2: &mut [f32],
    q: &mut [f32],
) {
    let (cin, h, nc) = (cl.cin, cl.h, cl.nc);
    let ch = nc * h;
    // All first layers in one product: [n, cin] · [cin, nc·h] → [n, nc·h]
    gemm(
        Dst::at(h1, 0, ch),
        Write::Overwrite,
        View::rows(x, 0, n, cin, cin),
        View::rows(p, cl.w1, cin, ch, ch),
    );
    bias_relu(h1, 0, n, ch, ch, &p[cl.b1..cl.b1 + ch]);
    for m in 0..nc {
        // [n, h] · [h, h] → [n, h], critic m's columns of h2
        gemm(
            Dst::at(h2, m * h, ch),
            Write::Overwrite,
            View::rows(h1, m * h, n, h, ch),
            View::rows(p, cl.w2 + m * h * h, h, h, h),
        );
        bias_relu(
            h2,
            m * h,
            n,
            h,
            ch,
            &p[cl.b2 + m * h..cl.b2 + (m + 1) * h],
        );
        let w3 = &p[cl.w3 + m * h..cl.w3 + (m + 1) * h];
        let b3 = p[cl.b3 + m];
        for r in 0..n {
            let row = &h2[r * ch + m * h..r * ch + (m + 1) * h];
            q[m * n + r] = b3 + dot(row, w3);
        }
    }
}

/// `x[r] = (s[r], z[r], step)` for a chunk boundary (`step = 0`).
#[inline(always)]
pub(crate) fn boundary_input(x: &mut [f32], s: &[f32], z: &[f32], n: usize, obs: usize, l: usize) {
    let cin = obs + l + 1;
    for r in 0..n {
        let row = &mut x[r * cin..(r + 1) * cin];
        row[..obs].copy_from_slice(&s[r * obs..(r + 1) * obs]);
        row[obs..obs + l].copy_from_slice(&z[r * l..(r + 1) * l]);
        row[cin - 1] = 0.0;
    }
}


/// The backward pass of the critic loss through every critic to their weights: `dq` (`[nc, n]`,
/// `∂loss/∂Q_m` of each row) and the activations `h1`, `h2` of [`critics_forward`] over `x`
/// give the gradients `g` (overwritten, the critics' layout). `dh1`, `dh2` are scratch
/// (`[n, nc·h]`).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(crate) fn critics_backward(
    cl: &CriticLayout,
    p: &[f32],
    g: &mut [f32],
    x: &[f32],
    n: usize,
    h1: &[f32],
    h2: &[f32],
    dq: &[f32],
    dh1: &mut [f32],
    dh2: &mut [f32],
) {
    let (cin, h, nc) = (cl.cin, cl.h, cl.nc);
    let ch = nc * h;
    for m in 0..nc {
        // Layer 3: gw3 = h2ᵀ dq, gb3 = Σ dq, dh2 = dq w3ᵀ ⊙ [h2 > 0].
        let w3 = &p[cl.w3 + m * h..cl.w3 + (m + 1) * h];
        let gw3 = &mut g[cl.w3 + m * h..cl.w3 + (m + 1) * h];
        gw3.fill(0.0);
        let mut gb3 = 0.0;
        for r in 0..n {
            let dq = dq[m * n + r];
            gb3 += dq;
            let h2 = &h2[r * ch + m * h..r * ch + (m + 1) * h];
            let dh2 = &mut dh2[r * ch + m * h..r * ch + (m + 1) * h];
            for j in 0..h {
                gw3[j] += h2[j] * dq;
                dh2[j] = if h2[j] > 0.0 { dq * w3[j] } else { 0.0 };
            }
        }
        g[cl.b3 + m] = gb3;
        // Layer 2: gW2 = h1ᵀ dh2 ([h, n] · [n, h]), gb2 = Σ dh2, dh1 = dh2 W2ᵀ.
        gemm(
            Dst::at(g, cl.w2 + m * h * h, h),
            Write::Overwrite,
            View::transposed(h1, m * h, h, n, ch),
            View::rows(dh2, m * h, n, h, ch),
        );
        col_sum(dh2, m * h, n, h, ch, &mut g[cl.b2 + m * h..cl.b2 + (m + 1) * h], Write::Overwrite);
        gemm(
            Dst::at(dh1, m * h, ch),
            Write::Overwrite,
            View::rows(dh2, m * h, n, h, ch),
            View::rows(p, cl.w2 + m * h * h, h, h, h).t(),
        );
    }
    relu_bwd(&mut dh1[..n * ch], &h1[..n * ch]);
    // Layer 1, all critics at once: gW1 = xᵀ dh1 ([cin, n] · [n, nc·h]), gb1 = Σ dh1.
    gemm(
        Dst::at(g, cl.w1, ch),
        Write::Overwrite,
        View::transposed(x, 0, cin, n, cin),
        View::rows(dh1, 0, n, ch, ch),
    );
    col_sum(dh1, 0, n, ch, ch, &mut g[cl.b1..cl.b1 + ch], Write::Overwrite);
}

/// The backward pass of an actor loss through every critic to the `z` part of their input,
/// the critics' weights held constant: `dq` (`[nc, n]`, `∂loss/∂Q_m` of each row; a critic a
/// row's loss does not read has 0 there) and the activations `h1`, `h2` of [`critics_forward`]
/// give `dz` (`[n, l]`, overwritten), where the input rows are `(s [obs], z [l], i/k)`. `dh1`,
/// `dh2` are scratch (`[n, nc·h]`).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(crate) fn critics_input_backward(
    cl: &CriticLayout,
    p: &[f32],
    n: usize,
    obs: usize,
    l: usize,
    h1: &[f32],
    h2: &[f32],
    dq: &[f32],
    dh1: &mut [f32],
    dh2: &mut [f32],
    dz: &mut [f32],
) {
    let (h, nc) = (cl.h, cl.nc);
    let ch = nc * h;
    for m in 0..nc {
        // dh2 = dq w3 ⊙ [h2 > 0]; dh1 = dh2 W2ᵀ (critic m's columns).
        let w3 = &p[cl.w3 + m * h..cl.w3 + (m + 1) * h];
        for r in 0..n {
            let dq = dq[m * n + r];
            let h2 = &h2[r * ch + m * h..r * ch + (m + 1) * h];
            let dh2 = &mut dh2[r * ch + m * h..r * ch + (m + 1) * h];
            for j in 0..h {
                dh2[j] = if h2[j] > 0.0 { dq * w3[j] } else { 0.0 };
            }
        }
        gemm(
            Dst::at(dh1, m * h, ch),
            Write::Overwrite,
            View::rows(dh2, m * h, n, h, ch),
            View::rows(p, cl.w2 + m * h * h, h, h, h).t(),
        );
    }
    relu_bwd(&mut dh1[..n * ch], &h1[..n * ch]);
    // dz = dh1 · (W1's z rows)ᵀ: [n, nc·h] · [l, nc·h]ᵀ, every critic's columns at once.
    gemm(
        Dst::at(dz, 0, l),
        Write::Overwrite,
        View::rows(dh1, 0, n, ch, ch),
        View::rows(p, cl.w1 + obs * ch, l, ch, ch).t(),
    );
}
