//! The plain-Rust encoder + model step: the forward and hand-written backward of Eq. 2–3 and
//! the model loss for the causal Transformer `E_φ` and `P̂`, `R̂`, on the host, with the matrix
//! products and dense layers of the kit ([`crate::nn::gemm()`], [`crate::nn::Dense`]: the
//! `gemm` crate, the library burn-flex's own matmul calls, on one thread).
//!
//! The same function as [`super::acr::Acr`]'s burn forward and `backward()` (the reference,
//! which `learner/tests/repr_fast.rs` holds this one to): the same dropout masks drawn from the
//! same random source in the same order, the same pairing, the same losses and gradients. What
//! burn spends on its per-operation copies, allocations and autodiff bookkeeping is gone: the
//! activations live in a reused [`Workspace`], and each element-wise pass (layer norm, softmax,
//! ReLU, dropout, residuals and their backward) is one loop.
//!
//! Parameters and optimiser moments stay where they are (the burn modules and
//! [`super::adam::FusedAdam`], keyed by parameter id): a step moves the parameters out of the
//! modules ([`HostParams::take`]; burn hands over its buffers without a copy when nothing else
//! holds them), computes the gradients here, runs the fused Adam on the host in place and moves
//! the buffers back ([`HostParams::put_back`]). So `encode`, `decode`, `export_into` and any
//! save/load of the burn state see exactly what was trained, and a step neither copies nor
//! allocates the parameters.
//!
//! # Deviations and decisions
//! - Layer norms use burn's `ε = 1e-5` and the biased variance, as `burn::nn::LayerNorm`.
//! - ReLU's derivative at 0 is 0 and `|x|`'s is `sign(x)` with `sign(0) = 0`, as burn's.
//! - Sums (layer-norm statistics, losses, column sums) are in `f32` in a fixed order; the
//!   result differs from burn's in the last bits, which the tests' tolerance covers.

use std::collections::HashMap;

use burn::module::{Module, ModuleMapper, Param, ParamId};
use burn::nn::{LayerNorm, Linear};
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor, TensorData};
use rand::{Rng, RngCore};

use super::encoder::{CausalTransformer, dropout_mask_into};
use super::models::BisimModels;
use crate::nn::{Dense, Dst, InputGrad, View, Write, gemm, simd};

/// burn's `LayerNormConfig` default.
const LN_EPS: f32 = 1e-5;

/// One parameter copied to the host.
#[derive(Debug, Clone)]
pub struct HostParam {
    /// A path like `encoder.blocks.0.qkv.weight`.
    pub name: String,
    pub id: ParamId,
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
    /// Part of `E_φ` (the encoder's optimiser) rather than of `P̂`, `R̂`.
    pub encoder: bool,
    /// How the tensor is rebuilt by [`HostParams::put_back`].
    require_grad: bool,
    autodiff: bool,
}

#[derive(Debug, Clone, Copy)]
struct Lin {
    w: usize,
    b: usize,
    din: usize,
    dout: usize,
}

impl Lin {
    fn dense(self) -> Dense {
        Dense {
            din: self.din,
            dout: self.dout,
        }
    }
}

#[derive(Debug, Clone, Copy)]
struct Ln {
    g: usize,
    b: usize,
}

#[derive(Debug, Clone, Copy)]
struct BlockIdx {
    ln_1: Ln,
    qkv: Lin,
    proj: Lin,
    ln_2: Ln,
    ff_in: Lin,
    ff_out: Lin,
}

#[derive(Debug, Clone)]
struct Layout {
    embed: Lin,
    step: usize,
    blocks: Vec<BlockIdx>,
    ln_f: Ln,
    head: Lin,
    p_in: Lin,
    p_norm: Ln,
    p_out: Lin,
    r_1: Lin,
    r_2: Lin,
    r_3: Lin,
}

/// The encoder's and the models' parameters on the host, with where each one sits.
#[derive(Debug, Clone)]
pub struct HostParams {
    pub params: Vec<HostParam>,
    layout: Layout,
    heads: usize,
    dropout: f64,
    /// The modules' device without autodiff (where `put_back` builds the tensors).
    device: Device,
    /// Where each parameter id sits in `params`.
    index: HashMap<ParamId, usize>,
}

fn host_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.inner()
        .into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .expect("f32 parameter")
}

struct Builder {
    params: Vec<HostParam>,
    /// Copy the values (`extract`), or leave them empty for `take` to move in.
    copy: bool,
    device: Option<Device>,
}

impl Builder {
    fn param<const D: usize>(
        &mut self,
        name: String,
        p: &Param<Tensor<D>>,
        encoder: bool,
    ) -> usize {
        let t = p.val();
        self.device
            .get_or_insert_with(|| t.clone().inner().device());
        self.params.push(HostParam {
            name,
            id: p.id,
            shape: t.dims().to_vec(),
            require_grad: t.is_require_grad(),
            autodiff: t.is_autodiff(),
            data: if self.copy { host_vec(t) } else { Vec::new() },
            encoder,
        });
        self.params.len() - 1
    }

    fn lin(&mut self, name: &str, l: &Linear, encoder: bool) -> Lin {
        let [din, dout] = l.weight.val().dims();
        let w = self.param(format!("{name}.weight"), &l.weight, encoder);
        let bias = l.bias.as_ref().expect("linear layers have a bias");
        let b = self.param(format!("{name}.bias"), bias, encoder);
        Lin { w, b, din, dout }
    }

    fn ln(&mut self, name: &str, l: &LayerNorm, encoder: bool) -> Ln {
        let g = self.param(format!("{name}.gamma"), &l.gamma, encoder);
        let beta = l.beta.as_ref().expect("layer norms have a bias");
        let b = self.param(format!("{name}.beta"), beta, encoder);
        Ln { g, b }
    }
}

impl HostParams {
    /// Copies the parameters of a Transformer encoder and the models to the host.
    pub fn extract(enc: &CausalTransformer, models: &BisimModels) -> Self {
        Self::build(enc, models, true)
    }

    /// Moves the parameters out of the modules (burn's buffers without a copy where nothing
    /// else holds them), leaving empty placeholders in their place: the modules are unusable
    /// until [`Self::put_back`] returns the values to them.
    pub fn take(
        enc: CausalTransformer,
        models: BisimModels,
    ) -> (Self, CausalTransformer, BisimModels) {
        let mut host = Self::build(&enc, &models, false);
        let enc = host.move_values(enc, Direction::Out);
        let models = host.move_values(models, Direction::Out);
        (host, enc, models)
    }

    /// Gives every parameter's values back to `module` (the modules [`Self::take`] emptied, or
    /// any with the same parameter ids, whose values it replaces), keeping ids, shapes and
    /// autodiff settings. The values move: this copy's `data` is empty afterwards.
    pub fn put_back<M: Module>(&mut self, module: M) -> M {
        self.move_values(module, Direction::In)
    }

    fn move_values<M: Module>(&mut self, module: M, direction: Direction) -> M {
        module.map(&mut Mover {
            host: self,
            direction,
        })
    }

    fn build(enc: &CausalTransformer, models: &BisimModels, copy: bool) -> Self {
        let mut b = Builder {
            params: Vec::new(),
            copy,
            device: None,
        };
        let embed = b.lin("encoder.embed_action", &enc.embed_action, true);
        let step = b.param("encoder.embed_step".into(), &enc.embed_step, true);
        let blocks = enc
            .blocks
            .iter()
            .enumerate()
            .map(|(i, blk)| {
                let p = format!("encoder.blocks.{i}");
                BlockIdx {
                    ln_1: b.ln(&format!("{p}.ln_1"), &blk.ln_1, true),
                    qkv: b.lin(&format!("{p}.qkv"), &blk.qkv, true),
                    proj: b.lin(&format!("{p}.proj"), &blk.proj, true),
                    ln_2: b.ln(&format!("{p}.ln_2"), &blk.ln_2, true),
                    ff_in: b.lin(&format!("{p}.ff_in"), &blk.ff_in, true),
                    ff_out: b.lin(&format!("{p}.ff_out"), &blk.ff_out, true),
                }
            })
            .collect();
        let ln_f = b.ln("encoder.ln_f", &enc.ln_f, true);
        let head = b.lin("encoder.head", &enc.head, true);
        let (t, r) = (&models.transition, &models.reward);
        let layout = Layout {
            embed,
            step,
            blocks,
            ln_f,
            head,
            p_in: b.lin("models.transition.fc_in", &t.fc_in, false),
            p_norm: b.ln("models.transition.norm", &t.norm, false),
            p_out: b.lin("models.transition.fc_out", &t.fc_out, false),
            r_1: b.lin("models.reward.fc_1", &r.fc_1, false),
            r_2: b.lin("models.reward.fc_2", &r.fc_2, false),
            r_3: b.lin("models.reward.fc_3", &r.fc_3, false),
        };
        let index = b
            .params
            .iter()
            .enumerate()
            .map(|(i, p)| (p.id, i))
            .collect();
        Self {
            params: b.params,
            layout,
            heads: enc.n_heads,
            dropout: enc.dropout,
            device: b.device.expect("the encoder has parameters"),
            index,
        }
    }

    /// Zeroed gradients, one per parameter.
    pub fn zero_grads(&self) -> Vec<Vec<f32>> {
        self.params
            .iter()
            .map(|p| vec![0.0; p.data.len()])
            .collect()
    }

    /// Gradients from burn's `backward()` (for the reference path), in this list's order.
    pub fn grads_from_burn(
        &self,
        enc: &mut GradientsParams,
        models: &mut GradientsParams,
    ) -> Vec<Vec<f32>> {
        self.params
            .iter()
            .map(|p| {
                let g = if p.encoder { &mut *enc } else { &mut *models };
                let v = match p.shape.len() {
                    1 => g.remove::<1>(p.id).map(host_vec),
                    2 => g.remove::<2>(p.id).map(host_vec),
                    r => unreachable!("rank-{r} parameter"),
                };
                v.unwrap_or_else(|| vec![0.0; p.data.len()])
            })
            .collect()
    }

    fn data(&self, i: usize) -> &[f32] {
        &self.params[i].data
    }
}

/// Which way [`Mover`] moves the values of the parameters `HostParams` lists.
#[derive(Clone, Copy)]
enum Direction {
    /// Into `HostParams`, leaving empty placeholder tensors.
    Out,
    /// Back into new tensors, with the recorded shapes and autodiff settings.
    In,
}

struct Mover<'a> {
    host: &'a mut HostParams,
    direction: Direction,
}

impl ModuleMapper for Mover<'_> {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let (id, tensor, mapper) = param.consume();
        let Some(&i) = self.host.index.get(&id) else {
            return Param::from_mapped_value(id, tensor, mapper);
        };
        let (p, device) = (&mut self.host.params[i], &self.host.device);
        let value = match self.direction {
            Direction::Out => {
                p.data = host_vec(tensor);
                Tensor::<D>::from_data(TensorData::new(Vec::<f32>::new(), [0; D]), device)
            }
            Direction::In => {
                let data = TensorData::new(std::mem::take(&mut p.data), p.shape.clone());
                let mut t = Tensor::<D>::from_data(data, device);
                if p.autodiff {
                    t = Tensor::from_inner(t);
                }
                if p.require_grad {
                    t = t.require_grad();
                }
                t
            }
        };
        Param::from_mapped_value(id, value, mapper)
    }
}

/// One step's batch and settings.
pub struct StepInput<'a> {
    pub n: usize,
    pub k: usize,
    pub obs_dim: usize,
    pub act_dim: usize,
    /// `[n, obs_dim]`
    pub s_t: &'a [f32],
    /// `[n, obs_dim]`
    pub s_tk: &'a [f32],
    /// `[n]`
    pub reward: &'a [f32],
    /// `[n, k, act_dim]`
    pub chunk: &'a [f32],
    /// `[n, k, act_dim]` for an independent `c_j` batch; `None`: a cyclic permutation of the
    /// batch, drawn after the encoder's forward (as the burn path does).
    pub chunk_j: Option<&'a [f32]>,
    pub gamma: f32,
    /// Eq. 2 on (`acb_loss`).
    pub acb: bool,
    /// The model loss flows into the encoder: `!acb_loss || encoder_prediction_loss`;
    /// otherwise the models' inputs are stop-gradient.
    pub model_grad_into_encoder: bool,
}

/// What the step reports.
#[derive(Debug, Clone, Default)]
pub struct StepLosses {
    pub encoder_loss: Option<f32>,
    pub transition_loss: f32,
    pub reward_loss: f32,
    pub mean_d_hat: Option<f32>,
}

/// Reused activation buffers, pooled by length: after the first step at a shape, a step
/// allocates nothing here. A buffer comes back with the contents it was returned with; every
/// user overwrites (or explicitly clears) what it takes.
#[derive(Default)]
pub struct Workspace {
    free: HashMap<usize, Vec<Vec<f32>>>,
}

impl Workspace {
    fn get(&mut self, len: usize) -> Vec<f32> {
        self.free
            .get_mut(&len)
            .and_then(Vec::pop)
            .unwrap_or_else(|| vec![0.0; len])
    }

    fn put(&mut self, v: Vec<f32>) {
        self.free.entry(v.len()).or_default().push(v);
    }
}

/// `y[rows, dout] = x[rows, din] · W + b` (burn's `[din, dout]` weight).
#[inline(always)]
fn linear_fwd(x: &[f32], rows: usize, l: Lin, p: &HostParams, y: &mut [f32]) {
    l.dense().forward(x, rows, p.data(l.w), p.data(l.b), y);
}

/// `dW = xᵀ dy`, `db = Σ_rows dy` (both overwritten), and `dx = dy Wᵀ` as `dx` says.
#[inline(always)]
fn linear_bwd(
    x: &[f32],
    dy: &[f32],
    rows: usize,
    l: Lin,
    p: &HostParams,
    grads: &mut [Vec<f32>],
    dx: InputGrad<'_>,
) {
    let (dw, db) = pair_mut(grads, l.w, l.b);
    l.dense().backward(x, dy, rows, p.data(l.w), dw, db, dx);
}

/// Two distinct gradient buffers, both writable.
fn pair_mut(grads: &mut [Vec<f32>], i: usize, j: usize) -> (&mut [f32], &mut [f32]) {
    assert_ne!(i, j, "one buffer twice");
    if i < j {
        let (lo, hi) = grads.split_at_mut(j);
        (&mut lo[i], &mut hi[0])
    } else {
        let (lo, hi) = grads.split_at_mut(i);
        (&mut hi[0], &mut lo[j])
    }
}

/// The fused QKV layer of the pruned last block: `K`, `V` for all `rows·k` tokens, `Q` for
/// each sample's last token only (the other rows' `Q` columns are left as they were and never
/// read).
#[inline(always)]
fn qkv_last_fwd(a: &[f32], rows: usize, k: usize, l: Lin, p: &HostParams, qkv: &mut [f32]) {
    let d = l.din;
    let (w, b) = (p.data(l.w), p.data(l.b));
    for (r, row) in qkv[..rows * k * 3 * d].chunks_exact_mut(3 * d).enumerate() {
        let from = if r % k == k - 1 { 0 } else { d };
        row[from..].copy_from_slice(&b[from..]);
    }
    gemm(
        Dst::rows(&mut qkv[d..], 3 * d),
        Write::Accumulate,
        View::strided(a, 0, rows * k, d, d, 1),
        View::strided(&w[d..], 0, d, 2 * d, 3 * d, 1),
    );
    let last = (k - 1) * 3 * d;
    gemm(
        Dst::rows(&mut qkv[last..], k * 3 * d),
        Write::Accumulate,
        View::strided(&a[(k - 1) * d..], 0, rows, d, k * d, 1),
        View::strided(w, 0, d, d, 3 * d, 1),
    );
}

/// Backward of [`qkv_last_fwd`]: `dW`, `db` overwritten, `da` overwritten. `dqkv`'s `Q`
/// columns are zero outside the last tokens.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn qkv_last_bwd(
    a: &[f32],
    dqkv: &[f32],
    rows: usize,
    k: usize,
    l: Lin,
    p: &HostParams,
    grads: &mut [Vec<f32>],
    da: &mut [f32],
) {
    let d = l.din;
    let nt = rows * k;
    let w = p.data(l.w);
    let dw = &mut grads[l.w];
    gemm(
        Dst::rows(&mut dw[d..], 3 * d),
        Write::Overwrite,
        View::strided(a, 0, d, nt, 1, d),
        View::strided(&dqkv[d..], 0, nt, 2 * d, 3 * d, 1),
    );
    let (la, lq) = ((k - 1) * d, (k - 1) * 3 * d);
    gemm(
        Dst::rows(dw, 3 * d),
        Write::Overwrite,
        View::strided(&a[la..], 0, d, rows, 1, k * d),
        View::strided(&dqkv[lq..], 0, rows, d, k * 3 * d, 1),
    );
    let db = &mut grads[l.b];
    db.fill(0.0);
    for row in dqkv[..nt * 3 * d].chunks_exact(3 * d) {
        for (g, v) in db.iter_mut().zip(row) {
            *g += v;
        }
    }
    gemm(
        Dst::rows(da, d),
        Write::Overwrite,
        View::strided(&dqkv[d..], 0, nt, 2 * d, 3 * d, 1),
        View::strided(&w[d..], 0, 2 * d, d, 1, 3 * d),
    );
    gemm(
        Dst::rows(&mut da[la..], k * d),
        Write::Accumulate,
        View::strided(&dqkv[lq..], 0, rows, d, k * 3 * d, 1),
        View::strided(w, 0, d, d, 1, 3 * d),
    );
}

/// Layer norm over rows of width `d`: saves `x̂` and `1/σ` for the backward.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn ln_fwd(
    x: &[f32],
    rows: usize,
    d: usize,
    l: Ln,
    p: &HostParams,
    xhat: &mut [f32],
    rstd: &mut [f32],
    y: &mut [f32],
) {
    let (g, b) = (p.data(l.g), p.data(l.b));
    for r in 0..rows {
        let xr = &x[r * d..(r + 1) * d];
        let mean = lanes(xr, |v| v) / d as f32;
        let var = lanes(xr, |v| (v - mean) * (v - mean)) / d as f32;
        let rs = 1.0 / (var + LN_EPS).sqrt();
        rstd[r] = rs;
        let xh = &mut xhat[r * d..(r + 1) * d];
        let yr = &mut y[r * d..(r + 1) * d];
        for j in 0..d {
            let h = (xr[j] - mean) * rs;
            xh[j] = h;
            yr[j] = h * g[j] + b[j];
        }
    }
}

/// Layer-norm backward: `dx` (overwritten, or added with `acc`), `dγ`, `dβ` (overwritten).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn ln_bwd(
    dy: &[f32],
    xhat: &[f32],
    rstd: &[f32],
    rows: usize,
    d: usize,
    l: Ln,
    p: &HostParams,
    grads: &mut [Vec<f32>],
    dx: &mut [f32],
    acc: bool,
) {
    let g = p.data(l.g);
    let mut dg = std::mem::take(&mut grads[l.g]);
    let mut db = std::mem::take(&mut grads[l.b]);
    dg.fill(0.0);
    db.fill(0.0);
    let inv_d = 1.0 / d as f32;
    for r in 0..rows {
        let dyr = &dy[r * d..(r + 1) * d];
        let xh = &xhat[r * d..(r + 1) * d];
        for j in 0..d {
            dg[j] += dyr[j] * xh[j];
            db[j] += dyr[j];
        }
        let m1 = dot(dyr, g) * inv_d;
        let m2 = dot3(dyr, g, xh) * inv_d;
        let rs = rstd[r];
        let dxr = &mut dx[r * d..(r + 1) * d];
        for j in 0..d {
            let v = rs * (dyr[j] * g[j] - m1 - xh[j] * m2);
            dxr[j] = if acc { dxr[j] + v } else { v };
        }
    }
    grads[l.g] = dg;
    grads[l.b] = db;
}

#[inline(always)]
fn relu_inplace(x: &mut [f32]) {
    for v in x {
        *v = v.max(0.0);
    }
}

/// `dx ⊙= (y > 0)`.
#[inline(always)]
fn relu_bwd(dx: &mut [f32], y: &[f32]) {
    // A bit mask rather than a branch (the sign of `y` is as good as random, and a branch on
    // it mispredicts half the time) or a select (which compiles to masked stores, slow on
    // some CPUs).
    for (d, &v) in dx.iter_mut().zip(y) {
        let keep = if v > 0.0 { u32::MAX } else { 0 };
        *d = f32::from_bits(d.to_bits() & keep);
    }
}

#[inline(always)]
fn mul_inplace(x: &mut [f32], m: Option<&Vec<f32>>) {
    if let Some(m) = m {
        for (v, s) in x.iter_mut().zip(m) {
            *v *= s;
        }
    }
}

// The reductions below keep eight partial sums (element `i` into lane `i mod 8`, the tail
// after the last full eight added in order) and add them up at the end: an order the compiler
// can vectorise, where a running sum (which Rust never reorders) stays one add at a time.

/// `Σ f(x_i)`.
#[inline(always)]
fn lanes(x: &[f32], f: impl Fn(f32) -> f32) -> f32 {
    let mut acc = [0.0f32; 8];
    let c = x.chunks_exact(8);
    let rest = c.remainder();
    for v in c {
        for l in 0..8 {
            acc[l] += f(v[l]);
        }
    }
    let mut s = acc.iter().sum::<f32>();
    for &v in rest {
        s += f(v);
    }
    s
}

/// `Σ a_i b_i c_i`.
#[inline(always)]
fn dot3(a: &[f32], b: &[f32], c: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let (ca, cb, cc) = (a.chunks_exact(8), b.chunks_exact(8), c.chunks_exact(8));
    let (ra, rb, rc) = (ca.remainder(), cb.remainder(), cc.remainder());
    for ((x, y), z) in ca.zip(cb).zip(cc) {
        for l in 0..8 {
            acc[l] += x[l] * y[l] * z[l];
        }
    }
    let mut s = acc.iter().sum::<f32>();
    for ((x, y), z) in ra.iter().zip(rb).zip(rc) {
        s += x * y * z;
    }
    s
}

#[inline(always)]
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for l in 0..8 {
            acc[l] += x[l] * y[l];
        }
    }
    let mut s = acc.iter().sum::<f32>();
    for (x, y) in ra.iter().zip(rb) {
        s += x * y;
    }
    s
}

#[inline(always)]
fn axpy(alpha: f32, x: &[f32], y: &mut [f32]) {
    for (v, &u) in y.iter_mut().zip(x) {
        *v += alpha * u;
    }
}

/// What the backward of one block needs.
struct BlockCache {
    /// Query rows per sample (`k`, or 1 in the pruned last block).
    q: usize,
    h_in: Vec<f32>,
    xhat_1: Vec<f32>,
    rstd_1: Vec<f32>,
    a: Vec<f32>,
    qkv: Vec<f32>,
    /// Softmax weights before dropout, `[n, H, q, k]`.
    att: Vec<f32>,
    att_mask: Option<Vec<f32>>,
    /// After dropout.
    att_d: Vec<f32>,
    ctx: Vec<f32>,
    proj_mask: Option<Vec<f32>>,
    h1: Vec<f32>,
    xhat_2: Vec<f32>,
    rstd_2: Vec<f32>,
    c: Vec<f32>,
    f: Vec<f32>,
    ff_mask: Option<Vec<f32>>,
}

/// The encoder forward with its saved activations.
struct EncoderCache {
    rows: usize,
    x: Vec<f32>,
    emb_mask: Option<Vec<f32>>,
    blocks: Vec<BlockCache>,
    /// Output of the last block: `[rows, d]` (its last token only).
    last: Vec<f32>,
    xhat_f: Vec<f32>,
    rstd_f: Vec<f32>,
    y_f: Vec<f32>,
    latent: Vec<f32>,
}

/// A dropout mask of `len` elements in a workspace buffer (the same draws as the burn path's
/// `dropout_mask`), or `None` when dropout is off.
#[inline(always)]
fn masks(len: usize, p: f64, rng: &mut dyn RngCore, ws: &mut Workspace) -> Option<Vec<f32>> {
    if p <= 0.0 {
        return None;
    }
    let mut m = ws.get(len);
    dropout_mask_into(&mut m, p, rng);
    Some(m)
}

/// `E_φ` over `rows` chunks `x: [rows, k, act_dim]`, dropout on (the training forward).
#[inline(always)]
fn encoder_fwd(
    p: &HostParams,
    x: &[f32],
    rows: usize,
    k: usize,
    ws: &mut Workspace,
    rng: &mut dyn RngCore,
) -> EncoderCache {
    let lay = &p.layout;
    let d = lay.embed.dout;
    let heads = p.heads;
    let dh = d / heads;
    let scale = 1.0 / (dh as f32).sqrt();
    let pdrop = p.dropout;
    let nt = rows * k;
    let mut xv = ws.get(x.len());
    xv.copy_from_slice(x);
    // token_i = W_a a_{t+i} + e_i, then dropout.
    let mut h = ws.get(nt * d);
    linear_fwd(&xv, nt, lay.embed, p, &mut h);
    let step = p.data(lay.step);
    for tok in h.chunks_exact_mut(k * d) {
        for (v, e) in tok.iter_mut().zip(step) {
            *v += e;
        }
    }
    let emb_mask = masks(nt * d, pdrop, rng, ws);
    mul_inplace(&mut h, emb_mask.as_ref());

    let n_blocks = lay.blocks.len();
    let mut blocks = Vec::with_capacity(n_blocks);
    for (bi, b) in lay.blocks.iter().enumerate() {
        let q = if bi + 1 == n_blocks { 1 } else { k };
        let nq = rows * q;
        let h_in = h;
        let mut xhat_1 = ws.get(nt * d);
        let mut rstd_1 = ws.get(nt);
        let mut a = ws.get(nt * d);
        ln_fwd(&h_in, nt, d, b.ln_1, p, &mut xhat_1, &mut rstd_1, &mut a);
        let mut qkv = ws.get(nt * 3 * d);
        if q == k {
            linear_fwd(&a, nt, b.qkv, p, &mut qkv);
        } else {
            qkv_last_fwd(&a, rows, k, b.qkv, p, &mut qkv);
        }
        // Causal attention, per sample and head; query rows are the last q tokens.
        let mut att = ws.get(rows * heads * q * k);
        for s in 0..rows {
            for hh in 0..heads {
                for qi in 0..q {
                    let i = k - q + qi;
                    let qrow = &qkv[(s * k + i) * 3 * d + hh * dh..][..dh];
                    let w = &mut att[((s * heads + hh) * q + qi) * k..][..k];
                    let mut max = f32::NEG_INFINITY;
                    for (j, wj) in w.iter_mut().enumerate().take(i + 1) {
                        let krow = &qkv[(s * k + j) * 3 * d + d + hh * dh..][..dh];
                        *wj = dot(qrow, krow) * scale;
                        max = max.max(*wj);
                    }
                    let mut sum = 0.0;
                    for wj in w.iter_mut().take(i + 1) {
                        *wj = (*wj - max).exp();
                        sum += *wj;
                    }
                    for (j, wj) in w.iter_mut().enumerate() {
                        *wj = if j <= i { *wj / sum } else { 0.0 };
                    }
                }
            }
        }
        let att_mask = masks(att.len(), pdrop, rng, ws);
        let mut att_d = ws.get(att.len());
        att_d.copy_from_slice(&att);
        mul_inplace(&mut att_d, att_mask.as_ref());
        let mut ctx = ws.get(nq * d);
        ctx.fill(0.0);
        for s in 0..rows {
            for hh in 0..heads {
                for qi in 0..q {
                    let i = k - q + qi;
                    let w = &att_d[((s * heads + hh) * q + qi) * k..][..k];
                    let out = &mut ctx[(s * q + qi) * d + hh * dh..][..dh];
                    for (j, &wj) in w.iter().enumerate().take(i + 1) {
                        let vrow = &qkv[(s * k + j) * 3 * d + 2 * d + hh * dh..][..dh];
                        axpy(wj, vrow, out);
                    }
                }
            }
        }
        // h1 = resid + dropout(proj(ctx))
        let mut h1 = ws.get(nq * d);
        linear_fwd(&ctx, nq, b.proj, p, &mut h1);
        let proj_mask = masks(nq * d, pdrop, rng, ws);
        mul_inplace(&mut h1, proj_mask.as_ref());
        for s in 0..rows {
            for qi in 0..q {
                let i = k - q + qi;
                let r = &h_in[(s * k + i) * d..][..d];
                for (v, u) in h1[(s * q + qi) * d..][..d].iter_mut().zip(r) {
                    *v += u;
                }
            }
        }
        let mut xhat_2 = ws.get(nq * d);
        let mut rstd_2 = ws.get(nq);
        let mut c = ws.get(nq * d);
        ln_fwd(&h1, nq, d, b.ln_2, p, &mut xhat_2, &mut rstd_2, &mut c);
        let ff = b.ff_in.dout;
        let mut f = ws.get(nq * ff);
        linear_fwd(&c, nq, b.ff_in, p, &mut f);
        relu_inplace(&mut f);
        let mut out = ws.get(nq * d);
        linear_fwd(&f, nq, b.ff_out, p, &mut out);
        let ff_mask = masks(nq * d, pdrop, rng, ws);
        mul_inplace(&mut out, ff_mask.as_ref());
        for (v, u) in out.iter_mut().zip(&h1) {
            *v += u;
        }
        h = out;
        blocks.push(BlockCache {
            q,
            h_in,
            xhat_1,
            rstd_1,
            a,
            qkv,
            att,
            att_mask,
            att_d,
            ctx,
            proj_mask,
            h1,
            xhat_2,
            rstd_2,
            c,
            f,
            ff_mask,
        });
    }
    // The last block ran for the last token only: h is [rows, d].
    let mut xhat_f = ws.get(rows * d);
    let mut rstd_f = ws.get(rows);
    let mut y_f = ws.get(rows * d);
    ln_fwd(&h, rows, d, lay.ln_f, p, &mut xhat_f, &mut rstd_f, &mut y_f);
    let mut latent = ws.get(rows * lay.head.dout);
    linear_fwd(&y_f, rows, lay.head, p, &mut latent);
    EncoderCache {
        rows,
        x: xv,
        emb_mask,
        blocks,
        last: h,
        xhat_f,
        rstd_f,
        y_f,
        latent,
    }
}

/// Backward of the encoder from `dlatent: [rows, latent]`; writes every encoder gradient.
#[inline(always)]
fn encoder_bwd(
    p: &HostParams,
    cache: EncoderCache,
    dlatent: &[f32],
    k: usize,
    grads: &mut [Vec<f32>],
    ws: &mut Workspace,
) {
    let lay = &p.layout;
    let d = lay.embed.dout;
    let heads = p.heads;
    let dh = d / heads;
    let scale = 1.0 / (dh as f32).sqrt();
    let rows = cache.rows;
    let nt = rows * k;
    let mut dy_f = ws.get(rows * d);
    linear_bwd(
        &cache.y_f,
        dlatent,
        rows,
        lay.head,
        p,
        grads,
        InputGrad::Into(&mut dy_f, Write::Overwrite),
    );
    let mut dh_out = ws.get(rows * d);
    ln_bwd(
        &dy_f,
        &cache.xhat_f,
        &cache.rstd_f,
        rows,
        d,
        lay.ln_f,
        p,
        grads,
        &mut dh_out,
        false,
    );
    ws.put(dy_f);
    for buf in [
        cache.last,
        cache.xhat_f,
        cache.rstd_f,
        cache.y_f,
        cache.latent,
    ] {
        ws.put(buf);
    }

    for (b, bc) in lay.blocks.iter().zip(cache.blocks).rev() {
        let q = bc.q;
        let nq = rows * q;
        let ff = b.ff_in.dout;
        // h_out = h1 + dropout(ff_out(relu(ff_in(ln_2(h1)))))
        let mut dg = ws.get(nq * d);
        dg.copy_from_slice(&dh_out);
        mul_inplace(&mut dg, bc.ff_mask.as_ref());
        let mut df = ws.get(nq * ff);
        linear_bwd(
            &bc.f,
            &dg,
            nq,
            b.ff_out,
            p,
            grads,
            InputGrad::Into(&mut df, Write::Overwrite),
        );
        relu_bwd(&mut df, &bc.f);
        let mut dc = ws.get(nq * d);
        linear_bwd(
            &bc.c,
            &df,
            nq,
            b.ff_in,
            p,
            grads,
            InputGrad::Into(&mut dc, Write::Overwrite),
        );
        let mut dh1 = dh_out;
        ln_bwd(
            &dc, &bc.xhat_2, &bc.rstd_2, nq, d, b.ln_2, p, grads, &mut dh1, true,
        );
        // h1 = resid + dropout(proj(ctx))
        let mut du = dg;
        du.copy_from_slice(&dh1);
        mul_inplace(&mut du, bc.proj_mask.as_ref());
        let mut dctx = dc;
        linear_bwd(
            &bc.ctx,
            &du,
            nq,
            b.proj,
            p,
            grads,
            InputGrad::Into(&mut dctx, Write::Overwrite),
        );
        // Attention backward.
        let mut dqkv = ws.get(nt * 3 * d);
        dqkv.fill(0.0);
        let mut dw = vec![0.0f32; k];
        let mut dq = vec![0.0f32; dh];
        for s in 0..rows {
            for hh in 0..heads {
                for qi in 0..q {
                    let i = k - q + qi;
                    let base = ((s * heads + hh) * q + qi) * k;
                    let dc_row = &dctx[(s * q + qi) * d + hh * dh..][..dh];
                    // dP' and dV
                    for j in 0..=i {
                        let voff = (s * k + j) * 3 * d + 2 * d + hh * dh;
                        let dpd = dot(dc_row, &bc.qkv[voff..voff + dh]);
                        axpy(bc.att_d[base + j], dc_row, &mut dqkv[voff..voff + dh]);
                        let m = bc.att_mask.as_ref().map_or(1.0, |m| m[base + j]);
                        dw[j] = dpd * m;
                    }
                    let att = &bc.att[base..base + k];
                    let dsum: f32 = (0..=i).map(|j| att[j] * dw[j]).sum();
                    let qoff = (s * k + i) * 3 * d + hh * dh;
                    dq.fill(0.0);
                    for j in 0..=i {
                        let ds = att[j] * (dw[j] - dsum) * scale;
                        let koff = (s * k + j) * 3 * d + d + hh * dh;
                        // dq_i += ds · k_j ; dk_j += ds · q_i
                        axpy(ds, &bc.qkv[koff..koff + dh], &mut dq);
                        axpy(ds, &bc.qkv[qoff..qoff + dh], &mut dqkv[koff..koff + dh]);
                    }
                    axpy(1.0, &dq, &mut dqkv[qoff..qoff + dh]);
                }
            }
        }
        let mut da = ws.get(nt * d);
        if q == k {
            linear_bwd(
                &bc.a,
                &dqkv,
                nt,
                b.qkv,
                p,
                grads,
                InputGrad::Into(&mut da, Write::Overwrite),
            );
        } else {
            qkv_last_bwd(&bc.a, &dqkv, rows, k, b.qkv, p, grads, &mut da);
        }
        let mut dh_in = ws.get(nt * d);
        ln_bwd(
            &da, &bc.xhat_1, &bc.rstd_1, nt, d, b.ln_1, p, grads, &mut dh_in, false,
        );
        for s in 0..rows {
            for qi in 0..q {
                let i = k - q + qi;
                let dst = &mut dh_in[(s * k + i) * d..][..d];
                for (v, u) in dst.iter_mut().zip(&dh1[(s * q + qi) * d..][..d]) {
                    *v += u;
                }
            }
        }
        for buf in [dh1, du, dctx, df, dqkv, da] {
            ws.put(buf);
        }
        for buf in [bc.att_mask, bc.proj_mask, bc.ff_mask]
            .into_iter()
            .flatten()
        {
            ws.put(buf);
        }
        for buf in [
            bc.h_in, bc.xhat_1, bc.rstd_1, bc.a, bc.qkv, bc.att, bc.att_d, bc.ctx, bc.h1,
            bc.xhat_2, bc.rstd_2, bc.c, bc.f,
        ] {
            ws.put(buf);
        }
        dh_out = dh_in;
    }
    // Embedding: h0 = dropout(x W_a + b_a + e_i)
    mul_inplace(&mut dh_out, cache.emb_mask.as_ref());
    linear_bwd(&cache.x, &dh_out, nt, lay.embed, p, grads, InputGrad::Skip);
    let dstep = &mut grads[lay.step];
    dstep.fill(0.0);
    for tok in dh_out.chunks_exact(k * d) {
        for (g, v) in dstep.iter_mut().zip(tok) {
            *g += v;
        }
    }
    ws.put(dh_out);
    ws.put(cache.x);
    if let Some(m) = cache.emb_mask {
        ws.put(m);
    }
}

/// Saved activations of `P̂` and `R̂` on one input.
struct ModelCache {
    xin: Vec<f32>,
    xhat: Vec<f32>,
    rstd: Vec<f32>,
    /// relu(LN(fc_in(x)))
    r: Vec<f32>,
    pred: Vec<f32>,
    y1: Vec<f32>,
    y2: Vec<f32>,
    rew: Vec<f32>,
}

/// `P̂(s_t, c̄)` and `R̂(s_t, c̄)` for `xin = [s_t, c̄]` rows.
#[inline(always)]
fn models_fwd(p: &HostParams, xin: Vec<f32>, n: usize, ws: &mut Workspace) -> ModelCache {
    let lay = &p.layout;
    let hdim = lay.p_in.dout;
    let mut z = ws.get(n * hdim);
    linear_fwd(&xin, n, lay.p_in, p, &mut z);
    let mut xhat = ws.get(n * hdim);
    let mut rstd = ws.get(n);
    let mut r = ws.get(n * hdim);
    ln_fwd(&z, n, hdim, lay.p_norm, p, &mut xhat, &mut rstd, &mut r);
    ws.put(z);
    relu_inplace(&mut r);
    let mut pred = ws.get(n * lay.p_out.dout);
    linear_fwd(&r, n, lay.p_out, p, &mut pred);
    let mut y1 = ws.get(n * lay.r_1.dout);
    linear_fwd(&xin, n, lay.r_1, p, &mut y1);
    relu_inplace(&mut y1);
    let mut y2 = ws.get(n * lay.r_2.dout);
    linear_fwd(&y1, n, lay.r_2, p, &mut y2);
    relu_inplace(&mut y2);
    let mut rew = ws.get(n);
    linear_fwd(&y2, n, lay.r_3, p, &mut rew);
    ModelCache {
        xin,
        xhat,
        rstd,
        r,
        pred,
        y1,
        y2,
        rew,
    }
}

#[inline(always)]
fn model_input(
    s_t: &[f32],
    latent: &[f32],
    rows: impl Iterator<Item = usize>,
    obs: usize,
    lat: usize,
    ws: &mut Workspace,
) -> Vec<f32> {
    let mut xin = ws.get(s_t.len() / obs * (obs + lat));
    for (s, src) in rows.enumerate() {
        let dst = &mut xin[s * (obs + lat)..(s + 1) * (obs + lat)];
        dst[..obs].copy_from_slice(&s_t[s * obs..(s + 1) * obs]);
        dst[obs..].copy_from_slice(&latent[src * lat..(src + 1) * lat]);
    }
    xin
}

/// The gradients of one encoder + model step (the sum of the encoder loss and the model loss,
/// as the burn path back-propagates it), into `grads` (one per parameter of `p`; every one is
/// overwritten, so the buffers can be reused from step to step), and the losses. Dropout masks
/// and the cyclic permutation come from `rng` in the burn path's order.
///
/// On an x86-64 CPU with AVX2 and FMA (the kit's [`simd`]) the step's own loops (not the
/// `gemm` calls, which choose their own kernels, nor the few helpers that stay out of line,
/// such as the dropout draws) are compiled a second time for AVX2+FMA and chosen at run time. Rust neither reorders nor fuses
/// floating-point operations, so both builds do the same arithmetic in the same order and give
/// the same bits.
pub fn step_grads(
    p: &HostParams,
    inp: &StepInput<'_>,
    grads: &mut [Vec<f32>],
    ws: &mut Workspace,
    rng: &mut dyn RngCore,
) -> StepLosses {
    #[cfg(target_arch = "x86_64")]
    if simd().avx2_fma() {
        // SAFETY: the CPU has AVX2 and FMA (the kit's detection).
        return unsafe { step_grads_avx2(p, inp, grads, ws, rng) };
    }
    step_grads_impl(p, inp, grads, ws, rng)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn step_grads_avx2(
    p: &HostParams,
    inp: &StepInput<'_>,
    grads: &mut [Vec<f32>],
    ws: &mut Workspace,
    rng: &mut dyn RngCore,
) -> StepLosses {
    step_grads_impl(p, inp, grads, ws, rng)
}

#[inline(always)]
fn step_grads_impl(
    p: &HostParams,
    inp: &StepInput<'_>,
    grads: &mut [Vec<f32>],
    ws: &mut Workspace,
    rng: &mut dyn RngCore,
) -> StepLosses {
    let lay = &p.layout;
    let (n, k, obs) = (inp.n, inp.k, inp.obs_dim);
    let lat = lay.head.dout;
    // c̄_i = E(c_i), c̄_j = E(c_j): one encoder pass over n or 2n chunks.
    let (enc, perm) = match inp.chunk_j {
        None => {
            let enc = encoder_fwd(p, inp.chunk, n, k, ws, rng);
            (enc, cyclic_permutation(n, rng))
        }
        Some(cj) => {
            let mut both = ws.get(2 * inp.chunk.len());
            both[..inp.chunk.len()].copy_from_slice(inp.chunk);
            both[inp.chunk.len()..].copy_from_slice(cj);
            let enc = encoder_fwd(p, &both, 2 * n, k, ws, rng);
            ws.put(both);
            (enc, (n..2 * n).collect())
        }
    };
    let latent = &enc.latent;

    // Model loss on [s_t, sg(c̄_i)] (without the ACB loss, c̄_i keeps its gradient).
    let xin = model_input(inp.s_t, latent, 0..n, obs, lat, ws);
    let mc = models_fwd(p, xin, n, ws);
    let mut dpred = ws.get(n * obs);
    let mut transition_loss = 0.0f32;
    for ((dp, &pr), &t) in dpred.iter_mut().zip(&mc.pred).zip(inp.s_tk) {
        let e = pr - t;
        transition_loss += e * e;
        *dp = 2.0 * e / n as f32;
    }
    transition_loss /= n as f32;
    let mut drew = ws.get(n);
    let mut reward_loss = 0.0f32;
    for ((dr, &r), &t) in drew.iter_mut().zip(&mc.rew).zip(inp.reward) {
        let e = r - t;
        reward_loss += e * e;
        *dr = 2.0 * e / n as f32;
    }
    reward_loss /= n as f32;

    let mut dlatent = ws.get(enc.rows * lat);
    dlatent.fill(0.0);
    let mut encoder_loss = None;
    let mut mean_d_hat = None;
    if inp.acb {
        // Eq. 3: d̂ = |R_i − R̂(s_t, c̄_j)| + γ ‖P̂(s_t, c̄_i) − P̂(s_t, c̄_j)‖₂, a constant.
        let xj = model_input(inp.s_t, latent, perm.iter().copied(), obs, lat, ws);
        let mj = models_fwd(p, xj, n, ws);
        let mut loss = 0.0f32;
        let mut dsum = 0.0f32;
        for s in 0..n {
            let pi = &mc.pred[s * obs..(s + 1) * obs];
            let pj = &mj.pred[s * obs..(s + 1) * obs];
            let w2 = pi
                .iter()
                .zip(pj)
                .map(|(a, b)| (a - b) * (a - b))
                .sum::<f32>()
                .sqrt();
            let d_hat = (inp.reward[s] - mj.rew[s]).abs() + w2 * inp.gamma;
            dsum += d_hat;
            // Eq. 2: (‖c̄_i − c̄_j‖₁ − d̂)²
            let (ri, rj) = (s, perm[s]);
            let l1: f32 = (0..lat)
                .map(|l| (latent[ri * lat + l] - latent[rj * lat + l]).abs())
                .sum();
            let e = l1 - d_hat;
            loss += e * e;
            let g = 2.0 * e / n as f32;
            for l in 0..lat {
                let diff = latent[ri * lat + l] - latent[rj * lat + l];
                let sg = if diff > 0.0 {
                    g
                } else if diff < 0.0 {
                    -g
                } else {
                    0.0
                };
                dlatent[ri * lat + l] += sg;
                dlatent[rj * lat + l] -= sg;
            }
        }
        encoder_loss = Some(loss / n as f32);
        mean_d_hat = Some(dsum / n as f32);
        release_models(mj, ws);
    }

    // Backward of the models.
    let xdim = obs + lat;
    let mut dxin = if inp.model_grad_into_encoder {
        Some(ws.get(n * xdim))
    } else {
        None
    };
    let mut dr = ws.get(n * lay.p_out.din);
    linear_bwd(
        &mc.r,
        &dpred,
        n,
        lay.p_out,
        p,
        grads,
        InputGrad::Into(&mut dr, Write::Overwrite),
    );
    relu_bwd(&mut dr, &mc.r);
    let mut dz = ws.get(n * lay.p_in.dout);
    ln_bwd(
        &dr,
        &mc.xhat,
        &mc.rstd,
        n,
        lay.p_in.dout,
        lay.p_norm,
        p,
        grads,
        &mut dz,
        false,
    );
    linear_bwd(
        &mc.xin,
        &dz,
        n,
        lay.p_in,
        p,
        grads,
        InputGrad::maybe(dxin.as_deref_mut(), Write::Overwrite),
    );
    let mut dy2 = ws.get(n * lay.r_3.din);
    linear_bwd(
        &mc.y2,
        &drew,
        n,
        lay.r_3,
        p,
        grads,
        InputGrad::Into(&mut dy2, Write::Overwrite),
    );
    relu_bwd(&mut dy2, &mc.y2);
    let mut dy1 = ws.get(n * lay.r_2.din);
    linear_bwd(
        &mc.y1,
        &dy2,
        n,
        lay.r_2,
        p,
        grads,
        InputGrad::Into(&mut dy1, Write::Overwrite),
    );
    relu_bwd(&mut dy1, &mc.y1);
    linear_bwd(
        &mc.xin,
        &dy1,
        n,
        lay.r_1,
        p,
        grads,
        InputGrad::maybe(dxin.as_deref_mut(), Write::Accumulate),
    );
    if let Some(dx) = dxin {
        for s in 0..n {
            axpy(
                1.0,
                &dx[s * xdim + obs..(s + 1) * xdim],
                &mut dlatent[s * lat..(s + 1) * lat],
            );
        }
        ws.put(dx);
    }
    for buf in [dpred, drew, dr, dz, dy2, dy1] {
        ws.put(buf);
    }
    release_models(mc, ws);

    encoder_bwd(p, enc, &dlatent, k, grads, ws);
    ws.put(dlatent);
    StepLosses {
        encoder_loss,
        transition_loss,
        reward_loss,
        mean_d_hat,
    }
}

#[inline(always)]
fn release_models(m: ModelCache, ws: &mut Workspace) {
    for buf in [m.xin, m.xhat, m.rstd, m.r, m.pred, m.y1, m.y2, m.rew] {
        ws.put(buf);
    }
}

/// A uniformly random cyclic permutation (Sattolo's algorithm): `perm[r] ≠ r` for every row.
pub(crate) fn cyclic_permutation(n: usize, rng: &mut dyn RngCore) -> Vec<usize> {
    let mut perm: Vec<usize> = (0..n).collect();
    for i in (1..n).rev() {
        let j = rng.random_range(0..i);
        perm.swap(i, j);
    }
    perm
}

#[cfg(test)]
mod tests {
    use burn::tensor::Device;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    use super::*;
    use crate::repr::config::AcrConfig;

    /// Widths that are not multiples of 8, so every reduction has a tail.
    fn setup() -> (HostParams, Vec<Vec<f32>>) {
        let device = Device::flex();
        let cfg = AcrConfig {
            k: 3,
            d_model: 20,
            d_ff: 36,
            n_layers: 2,
            n_heads: 2,
            dropout: 0.1,
            model_hidden: 24,
            ..AcrConfig::default()
        };
        let enc = CausalTransformer::new(&cfg, 3, 3, &device);
        let models = BisimModels::new(5, 3, cfg.model_hidden, &device);
        let host = HostParams::extract(&enc, &models);
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let n = 7;
        let data = [n * 5, n * 5, n, n * 3 * 3]
            .map(|len| (0..len).map(|_| rng.random_range(-1.0f32..1.0)).collect());
        (host, data.into())
    }

    fn run(
        host: &HostParams,
        data: &[Vec<f32>],
        grads: &mut [Vec<f32>],
        ws: &mut Workspace,
        avx2: bool,
    ) -> (StepLosses, Vec<u64>) {
        let inp = StepInput {
            n: 7,
            k: 3,
            obs_dim: 5,
            act_dim: 3,
            s_t: &data[0],
            s_tk: &data[1],
            reward: &data[2],
            chunk: &data[3],
            chunk_j: None,
            gamma: 0.99,
            acb: true,
            model_grad_into_encoder: true,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let losses = if avx2 {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: only called where the CPU has AVX2.
            unsafe {
                step_grads_avx2(host, &inp, grads, ws, &mut rng)
            }
            #[cfg(not(target_arch = "x86_64"))]
            unreachable!()
        } else {
            step_grads_impl(host, &inp, grads, ws, &mut rng)
        };
        // Where the random stream ended: both must draw the same amount.
        (losses, vec![rng.next_u64()])
    }

    fn bits(losses: &StepLosses, grads: &[Vec<f32>]) -> Vec<u32> {
        let mut out = vec![
            losses.encoder_loss.unwrap().to_bits(),
            losses.transition_loss.to_bits(),
            losses.reward_loss.to_bits(),
            losses.mean_d_hat.unwrap().to_bits(),
        ];
        out.extend(grads.iter().flatten().map(|g| g.to_bits()));
        out
    }

    /// Reused (dirty) workspace buffers and gradient buffers full of NaN give the bits of a
    /// fresh workspace and zeroed gradients, and the AVX2 build of the step gives the bits of
    /// the plain one.
    #[test]
    fn reused_buffers_and_the_avx2_build_give_the_same_bits() {
        let (host, data) = setup();
        let mut ws = Workspace::default();
        let mut grads = host.zero_grads();
        let (l, end) = run(&host, &data, &mut grads, &mut ws, false);
        let reference = bits(&l, &grads);
        assert!(grads.iter().flatten().all(|g| g.is_finite()));
        assert!(grads.iter().flatten().any(|g| *g != 0.0));

        for g in &mut grads {
            g.fill(f32::NAN);
        }
        // Every pooled buffer comes back full of NaN: a read before a write would show.
        assert!(!ws.free.is_empty());
        for buf in ws.free.values_mut().flatten() {
            buf.fill(f32::NAN);
        }
        let (l, end_again) = run(&host, &data, &mut grads, &mut ws, false);
        assert_eq!(end, end_again);
        assert!(
            bits(&l, &grads) == reference,
            "reused buffers changed the step"
        );

        #[cfg(target_arch = "x86_64")]
        if simd().avx2_fma() {
            for g in &mut grads {
                g.fill(f32::NAN);
            }
            for buf in ws.free.values_mut().flatten() {
                buf.fill(f32::NAN);
            }
            let (l, end_avx2) = run(&host, &data, &mut grads, &mut ws, true);
            assert_eq!(end, end_avx2);
            assert!(bits(&l, &grads) == reference, "the AVX2 build differs");
        }
    }
}
