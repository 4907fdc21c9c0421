//! ReLU's forward and backward in place over host buffers, for both fast paths.
//!
//! Written with whole-vector stores on AVX2. The plain loops (`x = max(x, 0)`, `g = 0 where
//! h ≤ 0`) leave some elements as they were, and LLVM compiles that to masked stores
//! (`vpmaskmovd`, writing only the lanes that change), which are slow on AMD's cores: under
//! `perf` on this machine's EPYC the masked stores alone took 11 % of the ACR step's own loops,
//! and the two ReLU loops about a third.
//!
//! Both builds compute the same bits: `relu(x) = x` where `x > 0`, else `+0` (so `−0` and NaN
//! give `+0`); `relu_bwd(g, y) = g` where `y > 0`, else `+0`.

use super::simd;

/// `x = relu(x)`.
#[inline(always)]
pub fn relu(x: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if simd().avx2_fma() {
        // SAFETY: the CPU has AVX2 (the kit's detection).
        return unsafe { relu_avx2(x) };
    }
    for v in x {
        *v = if *v > 0.0 { *v } else { 0.0 };
    }
}

/// `g = g ⊙ [y > 0]` (the ReLU backward, given the layer's output `y`); equal lengths.
#[inline(always)]
pub fn relu_bwd(g: &mut [f32], y: &[f32]) {
    assert_eq!(g.len(), y.len(), "relu_bwd: gradient and output lengths");
    #[cfg(target_arch = "x86_64")]
    if simd().avx2_fma() {
        // SAFETY: the CPU has AVX2 (the kit's detection); the lengths are equal.
        return unsafe { relu_bwd_avx2(g, y) };
    }
    for (d, &v) in g.iter_mut().zip(y) {
        let keep = if v > 0.0 { u32::MAX } else { 0 };
        *d = f32::from_bits(d.to_bits() & keep);
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn relu_avx2(x: &mut [f32]) {
    use std::arch::x86_64::*;
    let zero = _mm256_setzero_ps();
    let mut chunks = x.chunks_exact_mut(8);
    for c in &mut chunks {
        let p = c.as_mut_ptr();
        // SAFETY: `c` holds 8 floats.
        unsafe {
            let v = _mm256_loadu_ps(p);
            _mm256_storeu_ps(p, _mm256_and_ps(v, _mm256_cmp_ps::<_CMP_GT_OQ>(v, zero)));
        }
    }
    for v in chunks.into_remainder() {
        *v = if *v > 0.0 { *v } else { 0.0 };
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn relu_bwd_avx2(g: &mut [f32], y: &[f32]) {
    use std::arch::x86_64::*;
    let zero = _mm256_setzero_ps();
    let mut gc = g.chunks_exact_mut(8);
    let mut yc = y.chunks_exact(8);
    for (c, h) in (&mut gc).zip(&mut yc) {
        let p = c.as_mut_ptr();
        // SAFETY: `c` and `h` hold 8 floats each.
        unsafe {
            let keep = _mm256_cmp_ps::<_CMP_GT_OQ>(_mm256_loadu_ps(h.as_ptr()), zero);
            _mm256_storeu_ps(p, _mm256_and_ps(_mm256_loadu_ps(p), keep));
        }
    }
    for (d, &v) in gc.into_remainder().iter_mut().zip(yc.remainder()) {
        let keep = if v > 0.0 { u32::MAX } else { 0 };
        *d = f32::from_bits(d.to_bits() & keep);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scalar_relu(x: f32) -> f32 {
        if x > 0.0 { x } else { 0.0 }
    }

    /// Whatever build runs, every length (the vector body and the tail) gives the scalar
    /// definition's bits, `−0` and NaN included.
    #[test]
    fn relu_and_its_backward_give_the_scalar_bits_at_every_length() {
        let special = [0.0, -0.0, f32::NAN, -f32::NAN, f32::INFINITY, f32::NEG_INFINITY, 1e-40, -1e-40, 2.5, -3.0];
        for n in [0, 1, 7, 8, 9, 16, 31, 37] {
            let x: Vec<f32> = (0..n).map(|i| if i % 3 == 0 { special[i % special.len()] } else { (i as f32 * 0.618).fract() - 0.5 }).collect();
            let mut y = x.clone();
            relu(&mut y);
            for (a, &b) in y.iter().zip(&x) {
                assert_eq!(a.to_bits(), scalar_relu(b).to_bits(), "relu({b}), n = {n}");
            }
            let g0: Vec<f32> = (0..n).map(|i| i as f32 - 4.5).collect();
            let mut g = g0.clone();
            relu_bwd(&mut g, &x);
            for ((a, &gi), &xi) in g.iter().zip(&g0).zip(&x) {
                let want = if xi > 0.0 { gi } else { 0.0 };
                assert_eq!(a.to_bits(), want.to_bits(), "relu_bwd at x = {xi}, n = {n}");
            }
        }
    }
}
