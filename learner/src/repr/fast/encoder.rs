//! `E_φ`'s training forward (dropout on) and its backward, on the host: the token embedding,
//! the pre-LN blocks (the last one pruned to the last token's query), the final layer norm and
//! the latent head. Causal attention has its own forward and backward ([`attention_fwd`],
//! [`attention_bwd`]).

use rand::RngCore;

use super::ops::*;
use super::params::HostParams;
use super::workspace::Workspace;
use crate::nn::{InputGrad, Write};

/// What the backward of one block needs.
pub(super) struct BlockCache {
    /// Query rows per sample (`k`, or 1 in the pruned last block).
    pub(super) q: usize,
    pub(super) h_in: Vec<f32>,
    pub(super) xhat_1: Vec<f32>,
    pub(super) rstd_1: Vec<f32>,
    pub(super) a: Vec<f32>,
    pub(super) qkv: Vec<f32>,
    /// Softmax weights before dropout, `[n, H, q, k]`.
    pub(super) att: Vec<f32>,
    pub(super) att_mask: Option<Vec<f32>>,
    /// After dropout.
    pub(super) att_d: Vec<f32>,
    pub(super) ctx: Vec<f32>,
    pub(super) proj_mask: Option<Vec<f32>>,
    pub(super) h1: Vec<f32>,
    pub(super) xhat_2: Vec<f32>,
    pub(super) rstd_2: Vec<f32>,
    pub(super) c: Vec<f32>,
    pub(super) f: Vec<f32>,
    pub(super) ff_mask: Option<Vec<f32>>,
}

/// The encoder forward with its saved activations.
pub(super) struct EncoderCache {
    pub(super) rows: usize,
    pub(super) x: Vec<f32>,
    pub(super) emb_mask: Option<Vec<f32>>,
    pub(super) blocks: Vec<BlockCache>,
    /// Output of the last block: `[rows, d]` (its last token only).
    pub(super) last: Vec<f32>,
    pub(super) xhat_f: Vec<f32>,
    pub(super) rstd_f: Vec<f32>,
    pub(super) y_f: Vec<f32>,
    pub(super) latent: Vec<f32>,
}


/// `E_φ` over `rows` chunks `x: [rows, k, act_dim]` with dropout `pdrop` (`p.dropout`: the
/// training forward; 0: inference, which draws nothing from `rng`).
#[inline(always)]
pub(super) fn encoder_fwd(
    p: &HostParams,
    x: &[f32],
    rows: usize,
    k: usize,
    pdrop: f64,
    ws: &mut Workspace,
    rng: &mut dyn RngCore,
) -> EncoderCache {
    let lay = &p.layout;
    let d = lay.embed.dout;
    let heads = p.heads;
    let dh = d / heads;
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
        let shape = Attention { rows, k, q, heads, dh };
        let (att, att_mask, att_d, ctx) = attention_fwd(shape, &qkv, pdrop, rng, ws);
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
        relu(&mut f);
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

impl EncoderCache {
    /// Returns every buffer to `ws` but the latent.
    pub(super) fn recycle(self, ws: &mut Workspace) -> Vec<f32> {
        let EncoderCache { x, emb_mask, blocks, last, xhat_f, rstd_f, y_f, latent, .. } = self;
        for v in [x, last, xhat_f, rstd_f, y_f].into_iter().chain(emb_mask) {
            ws.put(v);
        }
        for b in blocks {
            let BlockCache { h_in, xhat_1, rstd_1, a, qkv, att, att_mask, att_d, ctx, proj_mask, h1, xhat_2, rstd_2, c, f, ff_mask, .. } = b;
            for v in [h_in, xhat_1, rstd_1, a, qkv, att, att_d, ctx, h1, xhat_2, rstd_2, c, f].into_iter().chain(att_mask).chain(proj_mask).chain(ff_mask) {
                ws.put(v);
            }
        }
        latent
    }
}

/// Backward of the encoder from `dlatent: [rows, latent]`; writes every encoder gradient.
#[inline(always)]
pub(super) fn encoder_bwd(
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
        InputGrad::Into(&mut dh_out, Write::Overwrite),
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
            &dc,
            &bc.xhat_2,
            &bc.rstd_2,
            nq,
            d,
            b.ln_2,
            p,
            grads,
            InputGrad::Into(&mut dh1, Write::Accumulate),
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
        let shape = Attention { rows, k, q, heads, dh };
        let dqkv = attention_bwd(
            shape,
            &bc.qkv,
            &bc.att,
            bc.att_mask.as_deref(),
            &bc.att_d,
            &dctx,
            ws,
        );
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
            &da,
            &bc.xhat_1,
            &bc.rstd_1,
            nt,
            d,
            b.ln_1,
            p,
            grads,
            InputGrad::Into(&mut dh_in, Write::Overwrite),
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

/// The shape of one block's causal self-attention: `rows` samples of `k` tokens, `heads`
/// heads of `dh` columns each (`d = heads · dh`), and queries for each sample's last `q`
/// tokens (`q = k`; 1 in the pruned last block, whose other tokens are read as keys and
/// values only).
#[derive(Clone, Copy, Debug)]
pub(super) struct Attention {
    pub(super) rows: usize,
    pub(super) k: usize,
    pub(super) q: usize,
    pub(super) heads: usize,
    pub(super) dh: usize,
}

/// Causal self-attention forward, dropout on the weights:
/// - in `qkv: [rows·k, 3d]`: each token's `Q | K | V`, head `h` in columns `h·dh..(h+1)·dh`
///   of each third;
/// - `att: [rows, heads, q, k]`: `softmax_j(q_i · k_j / √dh)` over the keys `j ≤ i` (query
///   `qi` is token `i = k − q + qi`), 0 for `j > i`;
/// - `att_mask`: the weights' dropout mask (`None` with dropout off), drawn after `att`;
/// - `att_d = att ⊙ att_mask: [rows, heads, q, k]`;
/// - `ctx: [rows·q, d]`: `Σ_j att_d[i, j] v_j` per head, the heads side by side.
///
/// Returns `(att, att_mask, att_d, ctx)`, all workspace buffers.
#[inline(always)]
#[allow(clippy::type_complexity)]
pub(super) fn attention_fwd(
    shape: Attention,
    qkv: &[f32],
    pdrop: f64,
    rng: &mut dyn RngCore,
    ws: &mut Workspace,
) -> (Vec<f32>, Option<Vec<f32>>, Vec<f32>, Vec<f32>) {
    let Attention { rows, k, q, heads, dh } = shape;
    let d = heads * dh;
    let nq = rows * q;
    let scale = 1.0 / (dh as f32).sqrt();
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
    let att_mask = masks(att.len(), pdrop, rng, ws); // drawn after the softmax, as burn's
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
    (att, att_mask, att_d, ctx)
}

/// Backward of [`attention_fwd`] from `dctx: [rows·q, d]`, given its inputs and saved
/// outputs: returns `dqkv: [rows·k, 3d]` (a workspace buffer, every element written; the `Q`
/// columns of tokens without a query stay 0). Per query row: `dV_j += att_d[i, j] · dctx_i`;
/// `dw_j = (dctx_i · v_j) · mask_j`; the softmax backward `ds_j = att_j (dw_j − Σ_l att_l dw_l)
/// / √dh`; `dq_i = Σ_j ds_j k_j`, `dk_j += ds_j q_i`.
#[inline(always)]
pub(super) fn attention_bwd(
    shape: Attention,
    qkv: &[f32],
    att_all: &[f32],
    att_mask: Option<&[f32]>,
    att_d: &[f32],
    dctx: &[f32],
    ws: &mut Workspace,
) -> Vec<f32> {
    let Attention { rows, k, q, heads, dh } = shape;
    let d = heads * dh;
    let nt = rows * k;
    let scale = 1.0 / (dh as f32).sqrt();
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
                    let dpd = dot(dc_row, &qkv[voff..voff + dh]);
                    axpy(att_d[base + j], dc_row, &mut dqkv[voff..voff + dh]);
                    let m = att_mask.map_or(1.0, |m| m[base + j]);
                    dw[j] = dpd * m;
                }
                let att = &att_all[base..base + k];
                let dsum: f32 = (0..=i).map(|j| att[j] * dw[j]).sum();
                let qoff = (s * k + i) * 3 * d + hh * dh;
                dq.fill(0.0);
                for j in 0..=i {
                    let ds = att[j] * (dw[j] - dsum) * scale;
                    let koff = (s * k + j) * 3 * d + d + hh * dh;
                    // dq_i += ds · k_j ; dk_j += ds · q_i
                    axpy(ds, &qkv[koff..koff + dh], &mut dq);
                    axpy(ds, &qkv[qoff..qoff + dh], &mut dqkv[koff..koff + dh]);
                }
                axpy(1.0, &dq, &mut dqkv[qoff..qoff + dh]);
            }
        }
    }
    dqkv
}
