//! The fast step's building blocks on host buffers, over `HostParams`' indices: dense layers
//! and layer norms through the kit ([`crate::nn::Dense`], [`crate::nn::LayerNorm`]), the pruned
//! QKV layer, dropout products; ReLU and the fixed-order reductions are the kit's
//! ([`crate::nn::relu`], [`crate::nn::reduce`]), re-exported. All `#[inline(always)]` where they
//! run in the step, so the step's AVX2 build compiles them for AVX2 too.

use super::params::{HostParams, Lin, Ln, pair_mut};
use super::workspace::Workspace;
use super::super::draws::dropout_mask_into;
pub(super) use crate::nn::reduce::{axpy, dot};
pub(super) use crate::nn::{relu, relu_bwd};
use crate::nn::{Dst, InputGrad, LayerNorm, View, Write, gemm};
use rand::RngCore;

/// `y[rows, dout] = x[rows, din] · W + b` (burn's `[din, dout]` weight).
#[inline(always)]
pub(super) fn linear_fwd(x: &[f32], rows: usize, l: Lin, p: &HostParams, y: &mut [f32]) {
    l.dense().forward(x, rows, p.data(l.w), p.data(l.b), y);
}

/// `dW = xᵀ dy`, `db = Σ_rows dy` (both overwritten), and `dx = dy Wᵀ` as `dx` says.
#[inline(always)]
pub(super) fn linear_bwd(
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

/// The fused QKV layer of the pruned last block: `K`, `V` for all `rows·k` tokens, `Q` for
/// each sample's last token only (the other rows' `Q` columns are left as they were and never
/// read).
#[inline(always)]
pub(super) fn qkv_last_fwd(a: &[f32], rows: usize, k: usize, l: Lin, p: &HostParams, qkv: &mut [f32]) {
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
pub(super) fn qkv_last_bwd(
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

/// Layer norm over rows of width `d` (the kit's [`LayerNorm`]): saves `x̂` and `1/σ` for the
/// backward.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(super) fn ln_fwd(
    x: &[f32],
    rows: usize,
    d: usize,
    l: Ln,
    p: &HostParams,
    xhat: &mut [f32],
    rstd: &mut [f32],
    y: &mut [f32],
) {
    LayerNorm { d }.forward(x, rows, p.data(l.g), p.data(l.b), xhat, rstd, y);
}

/// Layer-norm backward: `dγ`, `dβ` overwritten, `dx` as it says.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(super) fn ln_bwd(
    dy: &[f32],
    xhat: &[f32],
    rstd: &[f32],
    rows: usize,
    d: usize,
    l: Ln,
    p: &HostParams,
    grads: &mut [Vec<f32>],
    dx: InputGrad<'_>,
) {
    let (dg, db) = pair_mut(grads, l.g, l.b);
    LayerNorm { d }.backward(dy, xhat, rstd, rows, p.data(l.g), dg, db, Write::Overwrite, dx);
}

#[inline(always)]
pub(super) fn mul_inplace(x: &mut [f32], m: Option<&Vec<f32>>) {
    if let Some(m) = m {
        for (v, s) in x.iter_mut().zip(m) {
            *v *= s;
        }
    }
}

/// A dropout mask of `len` elements in a workspace buffer (the same draws as the burn path's
/// `dropout_mask`), or `None` when dropout is off.
#[inline(always)]
pub(super) fn masks(len: usize, p: f64, rng: &mut dyn RngCore, ws: &mut Workspace) -> Option<Vec<f32>> {
    if p <= 0.0 {
        return None;
    }
    let mut m = ws.get(len);
    dropout_mask_into(&mut m, p, rng);
    Some(m)
}
