//! Rates the benchmarks print beside the backend's own (`train bench --what gemm, gemm-bf16`, the
//! tch header); each `None` where its kernels are not compiled.

/// GFLOP/s of the GEMM crate called directly on host buffers for `[m, k]·[k, n]` (best of 7),
/// beside the backend's matmul in `train bench --what gemm`; `None` without the `flex` feature.
pub fn direct_gemm_gflops(m: usize, k: usize, n: usize) -> Option<f64> {
    #[cfg(feature = "flex")]
    return Some(super::buf::direct_gemm_gflops(m, k, n));
    #[cfg(not(feature = "flex"))]
    return {
        let _ = (m, k, n);
        None
    };
}

/// On a tch build: which GEMM its f32 CPU linear layers use and the two rates measured to
/// choose (`nn::tch`'s `linear`), for the bench headers; `None` otherwise.
pub fn tch_gemm_note() -> Option<String> {
    #[cfg(feature = "tch")]
    return Some(crate::nn::tch::gemm_note());
    #[cfg(not(feature = "tch"))]
    None
}

/// GFLOP/s of the bf16 linear layer on Flex (`bf16::linear`: the AVX-512 BF16 GEMM where the
/// CPU has it) for `[m, k]·[k, n]` (best of 7 after a warm-up), for `train bench --what
/// gemm-bf16`; `None` without the `flex` feature.
pub fn bf16_linear_gflops(m: usize, k: usize, n: usize) -> Option<f64> {
    #[cfg(feature = "flex")]
    return Some(super::bf16::linear_gflops(m, k, n));
    #[cfg(not(feature = "flex"))]
    return {
        let _ = (m, k, n);
        None
    };
}
