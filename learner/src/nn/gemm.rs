//! Matrix views and the one general product of the kit: `C = (C or 0) + A · B` on one thread
//! through the `gemm` crate (the library burn-flex's own matmul calls; it picks its AVX2 or
//! AVX-512 kernels at run time itself).

/// A strided read-only view of a matrix inside a slice: element `(i, j)` is
/// `data[offset + i·rs + j·cs]`. A view with no rows or no columns is allowed (and reads
/// nothing); any other is bounds-checked when built.
#[derive(Clone, Copy, Debug)]
pub struct View<'a> {
    pub data: &'a [f32],
    pub offset: usize,
    pub rows: usize,
    pub cols: usize,
    /// Row stride.
    pub rs: usize,
    /// Column stride.
    pub cs: usize,
}

impl<'a> View<'a> {
    /// A row-major `[rows, cols]` block with row stride `ld`, starting at `offset`.
    pub fn rows(data: &'a [f32], offset: usize, rows: usize, cols: usize, ld: usize) -> Self {
        Self::strided(data, offset, rows, cols, ld, 1)
    }

    /// The `[rows, cols]` transpose of a row-major `[cols, rows]` block with row stride `ld`.
    pub fn transposed(data: &'a [f32], offset: usize, rows: usize, cols: usize, ld: usize) -> Self {
        Self::strided(data, offset, rows, cols, 1, ld)
    }

    /// Any strides: element `(i, j)` at `offset + i·rs + j·cs`.
    pub fn strided(
        data: &'a [f32],
        offset: usize,
        rows: usize,
        cols: usize,
        rs: usize,
        cs: usize,
    ) -> Self {
        if rows > 0 && cols > 0 {
            let last = offset + (rows - 1) * rs + (cols - 1) * cs;
            assert!(
                last < data.len(),
                "matrix view out of bounds: element {last} of {}",
                data.len()
            );
        }
        Self {
            data,
            offset,
            rows,
            cols,
            rs,
            cs,
        }
    }

    /// The transpose: the same elements, rows and columns swapped.
    pub fn t(self) -> Self {
        Self {
            rows: self.cols,
            cols: self.rows,
            rs: self.cs,
            cs: self.rs,
            ..self
        }
    }

    /// Element `(i, j)`.
    #[inline(always)]
    pub fn at(&self, i: usize, j: usize) -> f32 {
        self.data[self.offset + i * self.rs + j * self.cs]
    }
}

/// What a product does with its destination.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Write {
    /// `C = A · B`.
    Overwrite,
    /// `C = C + A · B`.
    Accumulate,
}

/// A row-major destination block: `[rows, cols]` of `data` from `offset`, row stride `ld`.
pub struct Dst<'a> {
    pub data: &'a mut [f32],
    pub offset: usize,
    pub ld: usize,
}

impl<'a> Dst<'a> {
    /// Rows of stride `ld` from the start of `data`.
    pub fn rows(data: &'a mut [f32], ld: usize) -> Self {
        Self::at(data, 0, ld)
    }

    /// Rows of stride `ld` from `offset`.
    pub fn at(data: &'a mut [f32], offset: usize, ld: usize) -> Self {
        Self { data, offset, ld }
    }
}

/// `C[m, n] = (C or 0) + A[m, k] · B[k, n]` with `m = a.rows`, `k = a.cols = b.rows`,
/// `n = b.cols`, on the calling thread. Any strides in `a` and `b`; `C`'s columns are
/// contiguous. With `k = 0` the product is zero (so `Overwrite` clears `C`).
pub fn gemm(c: Dst<'_>, write: Write, a: View<'_>, b: View<'_>) {
    let (m, k, n) = (a.rows, a.cols, b.cols);
    assert_eq!(b.rows, k, "gemm inner dimensions");
    if m == 0 || n == 0 {
        return;
    }
    let Dst { data, offset, ld } = c;
    assert!(
        offset + (m - 1) * ld + n <= data.len(),
        "gemm destination out of bounds"
    );
    let acc = write == Write::Accumulate;
    if k == 0 {
        if !acc {
            for i in 0..m {
                data[offset + i * ld..offset + i * ld + n].fill(0.0);
            }
        }
        return;
    }
    // SAFETY: the views were bounds-checked when built and the destination just above; `c`
    // does not alias `a` or `b` (it is borrowed mutably).
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            data.as_mut_ptr().add(offset),
            1,
            ld as isize,
            acc,
            a.data.as_ptr().add(a.offset),
            a.cs as isize,
            a.rs as isize,
            b.data.as_ptr().add(b.offset),
            b.cs as isize,
            b.rs as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive(c: &mut [f32], ld: usize, write: Write, a: View<'_>, b: View<'_>) {
        for i in 0..a.rows {
            for j in 0..b.cols {
                let s: f32 = (0..a.cols).map(|p| a.at(i, p) * b.at(p, j)).sum();
                let x = &mut c[i * ld + j];
                *x = if write == Write::Accumulate {
                    *x + s
                } else {
                    s
                };
            }
        }
    }

    #[test]
    fn gemm_matches_the_naive_product_over_strides_and_writes() {
        let val = |i: usize| ((i * 37 % 101) as f32 - 50.0) * 0.01;
        let data: Vec<f32> = (0..4096).map(val).collect();
        for (m, k, n) in [(1, 1, 1), (5, 7, 3), (17, 33, 9), (4, 0, 6)] {
            for write in [Write::Overwrite, Write::Accumulate] {
                for transpose_a in [false, true] {
                    let a = if transpose_a {
                        View::transposed(&data, 3, m, k, m + 2)
                    } else {
                        View::rows(&data, 3, m, k, k + 1)
                    };
                    let b = View::strided(&data, 11, k, n, n + 5, 1);
                    let ld = n + 2;
                    let mut c: Vec<f32> = (0..m * ld).map(|i| val(i + 7)).collect();
                    let mut want = c.clone();
                    gemm(Dst::rows(&mut c, ld), write, a, b);
                    naive(&mut want, ld, write, a, b);
                    for (x, y) in c.iter().zip(&want) {
                        assert!((x - y).abs() < 1e-4, "{m}x{k}x{n} {write:?}: {x} vs {y}");
                    }
                }
            }
        }
    }
}
