//! The one run-time choice of the SIMD build.
//!
//! Every hot loop of the learner's plain-Rust numerics is compiled twice, once portable and
//! once with `#[target_feature(enable = "avx2,fma")]`, and [`simd`] picks between them. The
//! CPU is asked once per process (the answer is cached), so all dispatch sites agree.
//!
//! Rust neither reorders nor fuses floating-point operations unless told to (`mul_add`), so
//! the portable build and the AVX2 build of a loop do the same arithmetic in the same order
//! and give the same bits.
//!
//! [`Simd::Avx512`] is reported where the CPU has AVX-512F (with AVX2 and FMA); no loop here
//! has an AVX-512 build of its own yet, so it takes the AVX2 one. The `gemm` crate, which the
//! kit's [`gemm`](mod@super::gemm) wraps, does its own detection and uses AVX-512 kernels there.

use std::sync::OnceLock;

/// The widest SIMD build this CPU runs, ordered `Scalar < Avx2Fma < Avx512`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Simd {
    /// The portable build.
    Scalar,
    /// x86-64 with AVX2 and FMA.
    Avx2Fma,
    /// x86-64 with AVX-512F, AVX2 and FMA.
    Avx512,
}

impl Simd {
    /// Asks the CPU (uncached; [`simd`] caches it).
    pub fn detect() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            let avx2_fma = std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma");
            if avx2_fma && std::arch::is_x86_feature_detected!("avx512f") {
                return Self::Avx512;
            }
            if avx2_fma {
                return Self::Avx2Fma;
            }
        }
        Self::Scalar
    }

    /// Whether the AVX2+FMA builds may run (`Avx2Fma` or wider).
    pub fn avx2_fma(self) -> bool {
        self >= Self::Avx2Fma
    }
}

/// The SIMD build chosen for this process (detected on the first call).
pub fn simd() -> Simd {
    static CHOICE: OnceLock<Simd> = OnceLock::new();
    *CHOICE.get_or_init(Simd::detect)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_cached_choice_is_the_detected_one() {
        assert_eq!(simd(), Simd::detect());
        assert_eq!(simd(), simd());
        assert!(!Simd::Scalar.avx2_fma());
        assert!(Simd::Avx2Fma.avx2_fma() && Simd::Avx512.avx2_fma());
    }
}
