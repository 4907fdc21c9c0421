//! Layer norm over rows, forward and backward, as `burn::nn::LayerNorm`: `ε = 1e-5`, the
//! biased variance, a learned scale `γ` and shift `β`.
//!
//! `y = γ ⊙ x̂ + β` with `x̂ = (x − μ) / σ`, `μ` and `σ² = mean((x − μ)²)` over the row,
//! `σ = √(σ² + ε)`. The forward saves `x̂` (`[rows, d]`) and `1/σ` (`[rows]`) in the caller's
//! buffers; the backward reads only those and `γ`. The statistics are the kit's fixed-order
//! sums ([`super::reduce`]), so the plain and the AVX2 build of a caller give the same bits.

use super::linear::InputGrad;
use super::reduce::{dot, dot3, lanes};
use super::gemm::Write;

/// A layer norm over rows of width `d`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LayerNorm {
    pub d: usize,
}

impl LayerNorm {
    /// burn's `LayerNormConfig` default.
    pub const EPS: f32 = 1e-5;

    /// `y[rows, d] = LN(x[rows, d])`, saving `x̂` and `1/σ` for [`Self::backward`].
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    pub fn forward(
        self,
        x: &[f32],
        rows: usize,
        gamma: &[f32],
        beta: &[f32],
        xhat: &mut [f32],
        rstd: &mut [f32],
        y: &mut [f32],
    ) {
        let d = self.d;
        let (g, b) = (&gamma[..d], &beta[..d]);
        for r in 0..rows {
            let xr = &x[r * d..(r + 1) * d];
            let (mean, rs) = stats(xr);
            rstd[r] = rs;
            let xh = &mut xhat[r * d..(r + 1) * d];
            let yr = &mut y[r * d..(r + 1) * d];
            for j in 0..d {
                (xh[j], yr[j]) = affine(xr[j], mean, rs, g[j], b[j]);
            }
        }
    }

    /// [`Self::forward`] with `y` written over `x` (the same bits).
    #[inline(always)]
    pub fn forward_in_place(
        self,
        x: &mut [f32],
        rows: usize,
        gamma: &[f32],
        beta: &[f32],
        xhat: &mut [f32],
        rstd: &mut [f32],
    ) {
        let d = self.d;
        let (g, b) = (&gamma[..d], &beta[..d]);
        for r in 0..rows {
            let xr = &mut x[r * d..(r + 1) * d];
            let (mean, rs) = stats(xr);
            rstd[r] = rs;
            let xh = &mut xhat[r * d..(r + 1) * d];
            for j in 0..d {
                (xh[j], xr[j]) = affine(xr[j], mean, rs, g[j], b[j]);
            }
        }
    }

    /// The backward from `dy` and what the forward saved: `dγ = Σ_rows dy ⊙ x̂` and
    /// `dβ = Σ_rows dy`, written as `params` says, and
    /// `dx = (1/σ) (dy ⊙ γ − mean(dy ⊙ γ) − x̂ mean(dy ⊙ γ ⊙ x̂))` as `dx` says.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    pub fn backward(
        self,
        dy: &[f32],
        xhat: &[f32],
        rstd: &[f32],
        rows: usize,
        gamma: &[f32],
        dgamma: &mut [f32],
        dbeta: &mut [f32],
        params: Write,
        dx: InputGrad<'_>,
    ) {
        let d = self.d;
        let (g, dg, db) = (&gamma[..d], &mut dgamma[..d], &mut dbeta[..d]);
        if params == Write::Overwrite {
            dg.fill(0.0);
            db.fill(0.0);
        }
        let inv_d = 1.0 / d as f32;
        let mut dx = match dx {
            InputGrad::Skip => None,
            InputGrad::Into(dx, write) => Some((dx, write == Write::Accumulate)),
        };
        for r in 0..rows {
            let dyr = &dy[r * d..(r + 1) * d];
            let xh = &xhat[r * d..(r + 1) * d];
            for j in 0..d {
                dg[j] += dyr[j] * xh[j];
                db[j] += dyr[j];
            }
            let Some((dx, acc)) = dx.as_mut() else {
                continue;
            };
            let acc = *acc;
            let m1 = dot(dyr, g) * inv_d;
            let m2 = dot3(dyr, g, xh) * inv_d;
            let rs = rstd[r];
            let dxr = &mut dx[r * d..(r + 1) * d];
            for j in 0..d {
                let v = rs * (dyr[j] * g[j] - m1 - xh[j] * m2);
                dxr[j] = if acc { dxr[j] + v } else { v };
            }
        }
    }
}

/// A row's mean and `1/σ`.
#[inline(always)]
fn stats(x: &[f32]) -> (f32, f32) {
    let d = x.len() as f32;
    let mean = lanes(x, |v| v) / d;
    let var = lanes(x, |v| (v - mean) * (v - mean)) / d;
    (mean, 1.0 / (var + LayerNorm::EPS).sqrt())
}

/// `(x̂, γx̂ + β)` of one element.
#[inline(always)]
fn affine(x: f32, mean: f32, rs: f32, g: f32, b: f32) -> (f32, f32) {
    let h = (x - mean) * rs;
    (h, h * g + b)
}

#[cfg(test)]
mod tests {
    use burn::module::Param;
    use burn::nn::LayerNormConfig;
    use burn::tensor::{Device, Tensor, TensorData};

    use super::*;
    use crate::nn::testing::{assert_close, host, tensor2, values};

    /// Forward, `dx`, `dγ` and `dβ` against burn's `LayerNorm` and its autodiff, at a width
    /// with a vector tail; both write modes of both outputs; the in-place forward's bits.
    #[test]
    fn layer_norm_matches_burn_forward_and_backward() {
        let (rows, d) = (5, 13);
        let device = Device::flex().autodiff();
        let mut ln = LayerNormConfig::new(d).init(&device);
        // Non-trivial γ, β.
        let gamma = values(d, 1, 0.5, 1.0);
        let beta = values(d, 2, 0.3, 0.0);
        let vector = |v: &[f32]| Param::from_tensor(Tensor::<1>::from_data(TensorData::new(v.to_vec(), [d]), &device));
        ln.gamma = vector(&gamma);
        ln.beta = Some(vector(&beta));
        let x = values(rows * d, 3, 2.0, 0.7);
        let dy = values(rows * d, 4, 1.0, 0.0);
        let xt = tensor2(&x, rows, d, &device).require_grad();
        let dyt = tensor2(&dy, rows, d, &device);
        let yt = ln.forward(xt.clone());
        let grads = (yt.clone() * dyt).sum().backward();
        let want_y = host(yt);
        let want_dx = host(xt.grad(&grads).unwrap());
        let want_dg = host(ln.gamma.val().grad(&grads).unwrap());
        let want_db = host(ln.beta.as_ref().unwrap().val().grad(&grads).unwrap());

        let norm = LayerNorm { d };
        let (mut xhat, mut rstd, mut y) = (vec![f32::NAN; rows * d], vec![f32::NAN; rows], vec![f32::NAN; rows * d]);
        norm.forward(&x, rows, &gamma, &beta, &mut xhat, &mut rstd, &mut y);
        assert_close("y", &y, &want_y, 1e-5);
        let mut in_place = x.clone();
        let (mut xhat2, mut rstd2) = (vec![f32::NAN; rows * d], vec![f32::NAN; rows]);
        norm.forward_in_place(&mut in_place, rows, &gamma, &beta, &mut xhat2, &mut rstd2);
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&in_place), bits(&y));
        assert_eq!(bits(&xhat2), bits(&xhat));
        assert_eq!(bits(&rstd2), bits(&rstd));

        let (mut dg, mut db, mut dx) = (vec![f32::NAN; d], vec![f32::NAN; d], vec![f32::NAN; rows * d]);
        norm.backward(&dy, &xhat, &rstd, rows, &gamma, &mut dg, &mut db, Write::Overwrite, InputGrad::Into(&mut dx, Write::Overwrite));
        assert_close("dx", &dx, &want_dx, 1e-4);
        assert_close("dgamma", &dg, &want_dg, 1e-4);
        assert_close("dbeta", &db, &want_db, 1e-4);

        // Accumulate adds a second backward's worth; Skip leaves dx alone.
        let dx_once = dx.clone();
        norm.backward(&dy, &xhat, &rstd, rows, &gamma, &mut dg, &mut db, Write::Accumulate, InputGrad::Into(&mut dx, Write::Accumulate));
        let twice = |v: &[f32]| v.iter().map(|x| 2.0 * x).collect::<Vec<_>>();
        assert_close("2 dx", &dx, &twice(&want_dx), 1e-4);
        assert_close("2 dgamma", &dg, &twice(&want_dg), 1e-4);
        assert_close("2 dbeta", &db, &twice(&want_db), 1e-4);
        dx.copy_from_slice(&dx_once);
        norm.backward(&dy, &xhat, &rstd, rows, &gamma, &mut dg, &mut db, Write::Overwrite, InputGrad::Skip);
        assert_eq!(bits(&dx), bits(&dx_once));
        assert_close("dgamma again", &dg, &want_dg, 1e-4);
    }
}
