//! Single-thread f32 matrix products for the plain-Rust TD3 update, written for its shapes
//! (a batch of 100–256 rows against 256-wide layers), with an AVX2+FMA path chosen at run time
//! and a portable scalar path that is also the reference in the tests.
//!
//! Two products cover every pass of an MLP:
//! - [`matmul_nn`]: `C = A · B` with `B`'s rows contiguous. Forward passes (`X W`) and weight
//!   gradients (`Xᵀ dY`, `A` read through strides) use it. Register block: 6 rows × 16 columns
//!   (12 accumulators), so each loaded `B` vector serves six FMAs.
//! - [`matmul_nt`]: `C = A · Bᵀ` with both `A`'s and `B`'s rows contiguous (dot products). Input
//!   gradients (`dY Wᵀ`) use it, so no weight is ever transposed in memory. Register block:
//!   2 × 4 (8 accumulators of 8 lanes), reduced together by a tree of horizontal adds.
//!
//! Neither allocates. [`Write::Accumulate`] adds to `C` instead of overwriting it. The
//! operands are the kit's [`View`]s, and the AVX2 path runs where the kit's [`simd`] says.

use crate::nn::{View, Write, simd};

fn check_dst(dst: &[f32], offset: usize, ld: usize, m: usize, n: usize) {
    assert!(
        n <= ld || m == 1,
        "destination row stride {ld} below its width {n}"
    );
    assert!(
        offset + (m - 1) * ld + n <= dst.len(),
        "matmul destination out of bounds"
    );
}

fn use_avx2() -> bool {
    simd().avx2_fma()
}

/// Both operands are non-empty (the kernels index their first row and column).
fn check_views(a: &View<'_>, b: &View<'_>) {
    assert!(
        a.rows > 0 && a.cols > 0 && b.rows > 0 && b.cols > 0,
        "empty matrix view"
    );
}

/// `C[m, n] (row stride ld, from offset) = (C or 0, as `write` says) + A[m, k] · B[k, n]`;
/// `B`'s rows must be contiguous (`b.cs == 1`).
pub(super) fn matmul_nn(
    dst: &mut [f32],
    offset: usize,
    ld: usize,
    write: Write,
    a: View<'_>,
    b: View<'_>,
) {
    check_views(&a, &b);
    let accumulate = write == Write::Accumulate;
    let (m, k, n) = (a.rows, a.cols, b.cols);
    assert_eq!(b.rows, k, "matmul_nn inner dimensions");
    assert_eq!(b.cs, 1, "matmul_nn needs B's rows contiguous");
    check_dst(dst, offset, ld, m, n);
    #[cfg(target_arch = "x86_64")]
    if use_avx2() {
        // SAFETY: AVX2 and FMA were detected; all views and the destination were bounds-checked.
        unsafe { avx2::nn(dst, offset, ld, accumulate, a, b) };
        return;
    }
    reference_nn(dst, offset, ld, accumulate, a, b);
}

/// `C[m, n] = (C or 0, as `write` says) + A[m, k] · Bt[n, k]ᵀ`; both `A`'s and `Bt`'s rows
/// must be contiguous.
pub(super) fn matmul_nt(
    dst: &mut [f32],
    offset: usize,
    ld: usize,
    write: Write,
    a: View<'_>,
    bt: View<'_>,
) {
    check_views(&a, &bt);
    let accumulate = write == Write::Accumulate;
    let (m, k, n) = (a.rows, a.cols, bt.rows);
    assert_eq!(bt.cols, k, "matmul_nt inner dimensions");
    assert!(a.cs == 1 && bt.cs == 1, "matmul_nt needs rows contiguous");
    check_dst(dst, offset, ld, m, n);
    #[cfg(target_arch = "x86_64")]
    if use_avx2() {
        // SAFETY: as above.
        unsafe { avx2::nt(dst, offset, ld, accumulate, a, bt) };
        return;
    }
    reference_nt(dst, offset, ld, accumulate, a, bt);
}

/// Portable `C = A · B` (the reference in the tests, and the path without AVX2).
pub(super) fn reference_nn(
    dst: &mut [f32],
    offset: usize,
    ld: usize,
    accumulate: bool,
    a: View<'_>,
    b: View<'_>,
) {
    let (m, k, n) = (a.rows, a.cols, b.cols);
    for i in 0..m {
        let row = &mut dst[offset + i * ld..offset + i * ld + n];
        if !accumulate {
            row.fill(0.0);
        }
        for p in 0..k {
            let aip = a.at(i, p);
            for (j, c) in row.iter_mut().enumerate() {
                *c += aip * b.at(p, j);
            }
        }
    }
}

/// Portable `C = A · Btᵀ`.
pub(super) fn reference_nt(
    dst: &mut [f32],
    offset: usize,
    ld: usize,
    accumulate: bool,
    a: View<'_>,
    bt: View<'_>,
) {
    let (m, k, n) = (a.rows, a.cols, bt.rows);
    for i in 0..m {
        for j in 0..n {
            let mut s = 0.0;
            for p in 0..k {
                s += a.at(i, p) * bt.at(j, p);
            }
            let c = &mut dst[offset + i * ld + j];
            *c = if accumulate { *c + s } else { s };
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::*;

    use crate::nn::View;

    const NN_MR: usize = 6;
    const NN_NR: usize = 16;
    const NT_NR: usize = 3;
    /// Bytes of Bt kept hot per tile: most of a 32 KiB L1 data cache.
    const NT_TILE_BYTES: usize = 24 * 1024;

    /// Lane mask for the first `n` (0..=8) lanes.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn mask(n: usize) -> __m256i {
        let lanes = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
        _mm256_cmpgt_epi32(_mm256_set1_epi32(n as i32), lanes)
    }

    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn nn(
        dst: &mut [f32],
        offset: usize,
        ld: usize,
        accumulate: bool,
        a: View<'_>,
        b: View<'_>,
    ) {
        let (m, k, n) = (a.rows, a.cols, b.cols);
        let c = unsafe { dst.as_mut_ptr().add(offset) };
        let ap = unsafe { a.data.as_ptr().add(a.offset) };
        let bp = unsafe { b.data.as_ptr().add(b.offset) };
        let mut j = 0;
        while j < n {
            let cols = (n - j).min(NN_NR);
            let (m0, m1) = unsafe { (mask(cols.min(8)), mask(cols.saturating_sub(8))) };
            let mut i = 0;
            while i < m {
                let rows = (m - i).min(NN_MR);
                let args = NnArgs {
                    k,
                    a: unsafe { ap.add(i * a.rs) },
                    a_rs: a.rs,
                    a_cs: a.cs,
                    b: unsafe { bp.add(j) },
                    b_rs: b.rs,
                    c: unsafe { c.add(i * ld + j) },
                    ldc: ld,
                    accumulate,
                    m0,
                    m1,
                };
                unsafe {
                    match (rows, cols == NN_NR) {
                        (6, true) => nn_block::<6, false>(&args),
                        (5, true) => nn_block::<5, false>(&args),
                        (4, true) => nn_block::<4, false>(&args),
                        (3, true) => nn_block::<3, false>(&args),
                        (2, true) => nn_block::<2, false>(&args),
                        (1, true) => nn_block::<1, false>(&args),
                        (6, false) => nn_block::<6, true>(&args),
                        (5, false) => nn_block::<5, true>(&args),
                        (4, false) => nn_block::<4, true>(&args),
                        (3, false) => nn_block::<3, true>(&args),
                        (2, false) => nn_block::<2, true>(&args),
                        _ => nn_block::<1, true>(&args),
                    }
                }
                i += rows;
            }
            j += cols;
        }
    }

    struct NnArgs {
        k: usize,
        a: *const f32,
        a_rs: usize,
        a_cs: usize,
        b: *const f32,
        b_rs: usize,
        c: *mut f32,
        ldc: usize,
        accumulate: bool,
        m0: __m256i,
        m1: __m256i,
    }

    /// One `MR × 16` block of `C`; `MASKED` for a block narrower than 16 columns.
    #[target_feature(enable = "avx2,fma")]
    unsafe fn nn_block<const MR: usize, const MASKED: bool>(x: &NnArgs) {
        unsafe {
            let mut acc0 = [_mm256_setzero_ps(); MR];
            let mut acc1 = [_mm256_setzero_ps(); MR];
            for p in 0..x.k {
                let bp = x.b.add(p * x.b_rs);
                let (b0, b1) = if MASKED {
                    (
                        _mm256_maskload_ps(bp, x.m0),
                        _mm256_maskload_ps(bp.add(8), x.m1),
                    )
                } else {
                    (_mm256_loadu_ps(bp), _mm256_loadu_ps(bp.add(8)))
                };
                let a = x.a.add(p * x.a_cs);
                for i in 0..MR {
                    let av = _mm256_set1_ps(*a.add(i * x.a_rs));
                    acc0[i] = _mm256_fmadd_ps(av, b0, acc0[i]);
                    acc1[i] = _mm256_fmadd_ps(av, b1, acc1[i]);
                }
            }
            for i in 0..MR {
                let cp = x.c.add(i * x.ldc);
                if MASKED {
                    let (mut v0, mut v1) = (acc0[i], acc1[i]);
                    if x.accumulate {
                        v0 = _mm256_add_ps(v0, _mm256_maskload_ps(cp, x.m0));
                        v1 = _mm256_add_ps(v1, _mm256_maskload_ps(cp.add(8), x.m1));
                    }
                    _mm256_maskstore_ps(cp, x.m0, v0);
                    _mm256_maskstore_ps(cp.add(8), x.m1, v1);
                } else {
                    let (mut v0, mut v1) = (acc0[i], acc1[i]);
                    if x.accumulate {
                        v0 = _mm256_add_ps(v0, _mm256_loadu_ps(cp));
                        v1 = _mm256_add_ps(v1, _mm256_loadu_ps(cp.add(8)));
                    }
                    _mm256_storeu_ps(cp, v0);
                    _mm256_storeu_ps(cp.add(8), v1);
                }
            }
        }
    }

    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn nt(
        dst: &mut [f32],
        offset: usize,
        ld: usize,
        accumulate: bool,
        a: View<'_>,
        bt: View<'_>,
    ) {
        let (m, k, n) = (a.rows, a.cols, bt.rows);
        let c = unsafe { dst.as_mut_ptr().add(offset) };
        let ap = unsafe { a.data.as_ptr().add(a.offset) };
        let bp = unsafe { bt.data.as_ptr().add(bt.offset) };
        let tail = unsafe { mask(k % 8) };
        // Tile Bt's rows so that a tile (NT_TILE rows of k floats) stays in L1 while every
        // block of A's rows streams past it, instead of streaming all of Bt per block of A.
        let tile = (NT_TILE_BYTES / (4 * k.max(1))).max(12) / 12 * 12;
        let mut j0 = 0;
        while j0 < n {
            let j1 = (j0 + tile).min(n);
            let mut i = 0;
            while i < m {
                // Main blocks: 2 rows × 4 columns, reduced with horizontal adds in one go.
                // Edges (fewer than 2 rows or 4 columns left): the generic blocks.
                let rows = (m - i).min(2);
                let mut j = j0;
                while j < j1 {
                    if rows == 2 && j1 - j >= 4 {
                        let args = NtArgs {
                            k,
                            a: unsafe { ap.add(i * a.rs) },
                            a_rs: a.rs,
                            b: unsafe { bp.add(j * bt.rs) },
                            b_rs: bt.rs,
                            c: unsafe { c.add(i * ld + j) },
                            ldc: ld,
                            accumulate,
                            tail,
                        };
                        unsafe { nt_block_2x4(&args) };
                        j += 4;
                        continue;
                    }
                    let cols = (j1 - j).min(NT_NR);
                    let args = NtArgs {
                        k,
                        a: unsafe { ap.add(i * a.rs) },
                        a_rs: a.rs,
                        b: unsafe { bp.add(j * bt.rs) },
                        b_rs: bt.rs,
                        c: unsafe { c.add(i * ld + j) },
                        ldc: ld,
                        accumulate,
                        tail,
                    };
                    unsafe {
                        match (rows, cols) {
                            (2, 3) => nt_block::<2, 3>(&args),
                            (2, 2) => nt_block::<2, 2>(&args),
                            (2, _) => nt_block::<2, 1>(&args),
                            (_, 3) => nt_block::<1, 3>(&args),
                            (_, 2) => nt_block::<1, 2>(&args),
                            _ => nt_block::<1, 1>(&args),
                        }
                    }
                    j += cols;
                }
                i += rows;
            }
            j0 = j1;
        }
    }

    struct NtArgs {
        k: usize,
        a: *const f32,
        a_rs: usize,
        b: *const f32,
        b_rs: usize,
        c: *mut f32,
        ldc: usize,
        accumulate: bool,
        tail: __m256i,
    }

    /// A `2 × 4` block of dot products: eight accumulators, reduced together by a tree of
    /// horizontal adds (seven instructions for all eight sums, not seven for each).
    #[target_feature(enable = "avx2,fma")]
    unsafe fn nt_block_2x4(x: &NtArgs) {
        unsafe {
            let mut acc = [_mm256_setzero_ps(); 8]; // [row · 4 + col]
            let full = x.k / 8 * 8;
            let mut p = 0;
            while p <= x.k {
                let (a, b) = if p < full {
                    (
                        [
                            _mm256_loadu_ps(x.a.add(p)),
                            _mm256_loadu_ps(x.a.add(x.a_rs + p)),
                        ],
                        [
                            _mm256_loadu_ps(x.b.add(p)),
                            _mm256_loadu_ps(x.b.add(x.b_rs + p)),
                            _mm256_loadu_ps(x.b.add(2 * x.b_rs + p)),
                            _mm256_loadu_ps(x.b.add(3 * x.b_rs + p)),
                        ],
                    )
                } else if full < x.k {
                    let t = x.tail;
                    (
                        [
                            _mm256_maskload_ps(x.a.add(p), t),
                            _mm256_maskload_ps(x.a.add(x.a_rs + p), t),
                        ],
                        [
                            _mm256_maskload_ps(x.b.add(p), t),
                            _mm256_maskload_ps(x.b.add(x.b_rs + p), t),
                            _mm256_maskload_ps(x.b.add(2 * x.b_rs + p), t),
                            _mm256_maskload_ps(x.b.add(3 * x.b_rs + p), t),
                        ],
                    )
                } else {
                    break;
                };
                for i in 0..2 {
                    for j in 0..4 {
                        acc[i * 4 + j] = _mm256_fmadd_ps(a[i], b[j], acc[i * 4 + j]);
                    }
                }
                p += 8;
            }
            // hadd(hadd(a0, a1), hadd(a2, a3)) holds the four sums split over the two halves.
            let r0 = _mm256_hadd_ps(
                _mm256_hadd_ps(acc[0], acc[1]),
                _mm256_hadd_ps(acc[2], acc[3]),
            );
            let r1 = _mm256_hadd_ps(
                _mm256_hadd_ps(acc[4], acc[5]),
                _mm256_hadd_ps(acc[6], acc[7]),
            );
            let sums = _mm256_add_ps(
                _mm256_permute2f128_ps(r0, r1, 0x20),
                _mm256_permute2f128_ps(r0, r1, 0x31),
            ); // [row 0, cols 0..4 | row 1, cols 0..4]
            let (mut s0, mut s1) = (_mm256_castps256_ps128(sums), _mm256_extractf128_ps(sums, 1));
            let (c0, c1) = (x.c, x.c.add(x.ldc));
            if x.accumulate {
                s0 = _mm_add_ps(s0, _mm_loadu_ps(c0));
                s1 = _mm_add_ps(s1, _mm_loadu_ps(c1));
            }
            _mm_storeu_ps(c0, s0);
            _mm_storeu_ps(c1, s1);
        }
    }

    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn hsum(v: __m256) -> f32 {
        let s = _mm_add_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps(v, 1));
        let s = _mm_add_ps(s, _mm_movehl_ps(s, s));
        let s = _mm_add_ss(s, _mm_shuffle_ps(s, s, 1));
        _mm_cvtss_f32(s)
    }

    /// One `MR × NR` block of dot products over `k`.
    #[target_feature(enable = "avx2,fma")]
    unsafe fn nt_block<const MR: usize, const NR: usize>(x: &NtArgs) {
        unsafe {
            let mut acc = [[_mm256_setzero_ps(); NR]; MR];
            let full = x.k / 8 * 8;
            let mut p = 0;
            while p < full {
                let mut bv = [_mm256_setzero_ps(); NR];
                for (j, b) in bv.iter_mut().enumerate() {
                    *b = _mm256_loadu_ps(x.b.add(j * x.b_rs + p));
                }
                for (i, acc) in acc.iter_mut().enumerate() {
                    let av = _mm256_loadu_ps(x.a.add(i * x.a_rs + p));
                    for j in 0..NR {
                        acc[j] = _mm256_fmadd_ps(av, bv[j], acc[j]);
                    }
                }
                p += 8;
            }
            if full < x.k {
                let mut bv = [_mm256_setzero_ps(); NR];
                for (j, b) in bv.iter_mut().enumerate() {
                    *b = _mm256_maskload_ps(x.b.add(j * x.b_rs + p), x.tail);
                }
                for (i, acc) in acc.iter_mut().enumerate() {
                    let av = _mm256_maskload_ps(x.a.add(i * x.a_rs + p), x.tail);
                    for j in 0..NR {
                        acc[j] = _mm256_fmadd_ps(av, bv[j], acc[j]);
                    }
                }
            }
            for (i, acc) in acc.iter().enumerate() {
                for (j, &v) in acc.iter().enumerate() {
                    let c = x.c.add(i * x.ldc + j);
                    let s = hsum(v);
                    *c = if x.accumulate { *c + s } else { s };
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(accumulate: bool) -> Write {
        if accumulate {
            Write::Accumulate
        } else {
            Write::Overwrite
        }
    }

    fn filled(len: usize, seed: u32) -> Vec<f32> {
        // A small deterministic generator: no RNG dependency needed for a kernel check.
        let mut x = seed.wrapping_mul(2_654_435_761).wrapping_add(1);
        (0..len)
            .map(|_| {
                x ^= x << 13;
                x ^= x >> 17;
                x ^= x << 5;
                (x % 2001) as f32 / 1000.0 - 1.0
            })
            .collect()
    }

    fn close(a: &[f32], b: &[f32]) {
        for (i, (x, y)) in a.iter().zip(b).enumerate() {
            assert!(
                (x - y).abs() <= 1e-4 * (1.0 + y.abs()),
                "element {i}: {x} against {y}"
            );
        }
    }

    #[test]
    fn nn_matches_the_reference_on_every_edge_shape() {
        for &(m, k, n) in &[
            (1, 1, 1),
            (7, 5, 3),
            (100, 23, 256),
            (13, 256, 7),
            (6, 31, 16),
            (100, 256, 17),
            (256, 100, 256),
        ] {
            let a = filled(m * k + 3, 1);
            let b = filled(k * (n + 2), 2);
            for accumulate in [false, true] {
                let init = filled(m * (n + 1), 3);
                let (mut fast, mut slow) = (init.clone(), init.clone());
                // A read with row stride k from offset 3, B with row stride n + 2.
                let av = View::rows(&a, 3, m, k, k);
                let bv = View::rows(&b, 0, k, n, n + 2);
                matmul_nn(&mut fast, 0, n + 1, write(accumulate), av, bv);
                reference_nn(&mut slow, 0, n + 1, accumulate, av, bv);
                close(&fast, &slow);
                // The transposed-A form used by weight gradients.
                let at = filled(k * m, 4);
                let atv = View::transposed(&at, 0, m, k, m);
                let (mut fast, mut slow) = (init.clone(), init);
                matmul_nn(&mut fast, 0, n + 1, write(accumulate), atv, bv);
                reference_nn(&mut slow, 0, n + 1, accumulate, atv, bv);
                close(&fast, &slow);
            }
        }
    }

    #[test]
    fn nt_matches_the_reference_on_every_edge_shape() {
        for &(m, k, n) in &[
            (1, 1, 1),
            (5, 7, 4),
            (100, 256, 256),
            (100, 7, 256),
            (100, 256, 7),
            (3, 9, 2),
        ] {
            let a = filled(m * (k + 1), 5);
            let bt = filled(n * k, 6);
            for accumulate in [false, true] {
                let init = filled(m * n, 7);
                let (mut fast, mut slow) = (init.clone(), init);
                let av = View::rows(&a, 0, m, k, k + 1);
                let bv = View::rows(&bt, 0, n, k, k);
                matmul_nt(&mut fast, 0, n, write(accumulate), av, bv);
                reference_nt(&mut slow, 0, n, accumulate, av, bv);
                close(&fast, &slow);
            }
        }
    }
}
