//! The fixed-order reductions of the kit's loops: sums, dot products, `y += αx`, and the
//! column sums of a strided block (a bias's gradient).
//!
//! The sums keep eight partial sums (element `i` into lane `i mod 8`, the tail after the last
//! full eight added in order) and add them up at the end: an order the compiler can vectorise,
//! where a running sum (which Rust never reorders) stays one add at a time. The order is fixed,
//! so the plain and the AVX2 build of a caller give the same bits. All `#[inline(always)]`, so
//! they compile into the caller's build.

use super::gemm::Write;

/// `Σ f(x_i)`.
#[inline(always)]
pub fn lanes(x: &[f32], f: impl Fn(f32) -> f32) -> f32 {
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

/// `Σ a_i b_i c_i` over the shortest of the three.
#[inline(always)]
pub fn dot3(a: &[f32], b: &[f32], c: &[f32]) -> f32 {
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

/// `Σ a_i b_i` over the shorter of the two.
#[inline(always)]
pub fn dot(a: &[f32], b: &[f32]) -> f32 {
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

/// `y += α x` over the shorter of the two.
#[inline(always)]
pub fn axpy(alpha: f32, x: &[f32], y: &mut [f32]) {
    for (v, &u) in y.iter_mut().zip(x) {
        *v += alpha * u;
    }
}

/// The column sums of `rows` rows of width `w` (row `r` at `x[offset + r·ld ..][..w]`) into
/// `out[..w]`, overwritten or added to as `write` says; rows are added in order.
#[inline(always)]
pub fn col_sum(x: &[f32], offset: usize, rows: usize, w: usize, ld: usize, out: &mut [f32], write: Write) {
    let out = &mut out[..w];
    if write == Write::Overwrite {
        out.fill(0.0);
    }
    for r in 0..rows {
        for (o, v) in out.iter_mut().zip(&x[offset + r * ld..offset + r * ld + w]) {
            *o += v;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_reductions_are_the_sums_they_name_at_every_length() {
        for n in [0, 1, 7, 8, 9, 17, 40] {
            let a: Vec<f32> = (0..n).map(|i| (i as f32 * 0.37).sin()).collect();
            let b: Vec<f32> = (0..n).map(|i| (i as f32 * 0.11).cos()).collect();
            let c: Vec<f32> = (0..n).map(|i| 1.0 + i as f32 * 0.01).collect();
            let close = |x: f32, y: f64| (x as f64 - y).abs() < 1e-5 * (1.0 + y.abs());
            let sq: f64 = a.iter().map(|&v| (v as f64).powi(2)).sum();
            assert!(close(lanes(&a, |v| v * v), sq), "lanes, n = {n}");
            let ab: f64 = a.iter().zip(&b).map(|(&x, &y)| x as f64 * y as f64).sum();
            assert!(close(dot(&a, &b), ab), "dot, n = {n}");
            let abc: f64 = (0..n).map(|i| a[i] as f64 * b[i] as f64 * c[i] as f64).sum();
            assert!(close(dot3(&a, &b, &c), abc), "dot3, n = {n}");
            // Columns of a strided block: a as rows of 3 at stride 5 from 1.
            let rows = n.saturating_sub(1) / 5;
            let mut sums = vec![f32::NAN; 3];
            col_sum(&a, 1, rows, 3, 5, &mut sums, Write::Overwrite);
            for j in 0..3 {
                let want: f32 = (0..rows).map(|r| a[1 + r * 5 + j]).fold(0.0, |s, v| s + v);
                assert_eq!(sums[j], want, "col_sum, n = {n}, column {j}");
            }
            col_sum(&a, 1, rows, 3, 5, &mut sums, Write::Accumulate);
            assert!((0..3).all(|j| (sums[j] - 2.0 * (0..rows).map(|r| a[1 + r * 5 + j]).sum::<f32>()).abs() < 1e-6));
            let mut y = c.clone();
            axpy(-2.0, &a, &mut y);
            for i in 0..n {
                assert_eq!(y[i], c[i] + -2.0 * a[i]);
            }
        }
    }
}
