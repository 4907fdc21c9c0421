//! The fast step's building blocks on host buffers: dense layers over the kit
//! ([`crate::nn::Dense`]), the pruned QKV layer, layer norm, ReLU (the kit's
//! [`crate::nn::relu`], re-exported), dropout products, and the fixed-order reductions. All
//! `#[inline(always)]` where they run in the step, so the step's AVX2 build compiles them for
//! AVX2 too.

use super::Workspace;
use super::params::{HostParams, Lin, Ln};
use super::super::draws::dropout_mask_into;
pub(super) use crate::nn::{relu, relu_bwd};
use crate::nn::{Dst, InputGrad, View, Write, gemm};
use rand::RngCore;

/// burn's `LayerNormConfig` default.
pub(super) const LN_EPS: f32 = 1e-5;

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

/// Two distinct gradient buffers, both writable.
pub(super) fn pair_mut(grads: &mut [Vec<f32>], i: usize, j: usize) -> (&mut [f32], &mut [f32]) {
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

/// Layer norm over rows of width `d`: saves `x̂` and `1/σ` for the backward.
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
pub(super) fn ln_bwd(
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
pub(super) fn mul_inplace(x: &mut [f32], m: Option<&Vec<f32>>) {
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
pub(super) fn lanes(x: &[f32], f: impl Fn(f32) -> f32) -> f32 {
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
pub(super) fn dot3(a: &[f32], b: &[f32], c: &[f32]) -> f32 {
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
pub(super) fn dot(a: &[f32], b: &[f32]) -> f32 {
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
pub(super) fn axpy(alpha: f32, x: &[f32], y: &mut [f32]) {
    for (v, &u) in y.iter_mut().zip(x) {
        *v += alpha * u;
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
