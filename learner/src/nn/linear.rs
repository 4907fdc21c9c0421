//! A dense layer's forward and backward over host buffers, burn's layout: `W` is row-major
//! `[din, dout]` and `y = x·W + b`. The products are the kit's [`gemm()`].

use super::gemm::{Dst, View, Write, gemm};
use super::reduce::col_sum;

/// The sizes of a dense layer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Dense {
    pub din: usize,
    pub dout: usize,
}

/// Where the backward puts `dx = dy · Wᵀ`, if anywhere.
pub enum InputGrad<'a> {
    /// The layer's input needs no gradient.
    Skip,
    /// `dx` (`[rows, din]`, row-major) is overwritten or added to.
    Into(&'a mut [f32], Write),
}

impl<'a> InputGrad<'a> {
    /// [`InputGrad::Into`] `dx` with `write` where there is a `dx`, else [`InputGrad::Skip`].
    pub fn maybe(dx: Option<&'a mut [f32]>, write: Write) -> Self {
        match dx {
            Some(dx) => Self::Into(dx, write),
            None => Self::Skip,
        }
    }
}

impl Dense {
    /// `y[rows, dout] = x[rows, din] · W + b`.
    #[inline(always)]
    pub fn forward(self, x: &[f32], rows: usize, w: &[f32], b: &[f32], y: &mut [f32]) {
        let Self { din, dout } = self;
        for row in y[..rows * dout].chunks_exact_mut(dout) {
            row.copy_from_slice(b);
        }
        gemm(
            Dst::rows(y, dout),
            Write::Accumulate,
            View::rows(x, 0, rows, din, din),
            View::rows(w, 0, din, dout, dout),
        );
    }

    /// `dW = xᵀ dy`, `db = Σ_rows dy` (both overwritten), and `dx = dy Wᵀ` as `dx` says.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    pub fn backward(
        self,
        x: &[f32],
        dy: &[f32],
        rows: usize,
        w: &[f32],
        dw: &mut [f32],
        db: &mut [f32],
        dx: InputGrad<'_>,
    ) {
        self.backward_with(x, dy, rows, w, dw, db, Write::Overwrite, dx);
    }

    /// [`Self::backward`] with `dW`, `db` overwritten or added to as `params` says.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    pub fn backward_with(
        self,
        x: &[f32],
        dy: &[f32],
        rows: usize,
        w: &[f32],
        dw: &mut [f32],
        db: &mut [f32],
        params: Write,
        dx: InputGrad<'_>,
    ) {
        let Self { din, dout } = self;
        gemm(
            Dst::rows(dw, dout),
            params,
            View::transposed(x, 0, din, rows, din),
            View::rows(dy, 0, rows, dout, dout),
        );
        col_sum(dy, 0, rows, dout, dout, db, params);
        if let InputGrad::Into(dx, write) = dx {
            gemm(
                Dst::rows(dx, din),
                write,
                View::rows(dy, 0, rows, dout, dout),
                View::transposed(w, 0, dout, din, dout),
            );
        }
    }
}
