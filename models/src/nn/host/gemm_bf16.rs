//! `x·W + b` in bf16 on Flex for CPUs with AVX-512 BF16 (`vdpbf16ps`: 32 bf16 products summed
//! pairwise into 16 f32 lanes per instruction, twice the f32 FMA rate), the way PyTorch's bf16
//! matmul runs on such a CPU (oneDNN): bf16 operands, f32 accumulation, the bias added in f32,
//! one rounding to bf16 (round to nearest even) at the end.
//!
//! Why not flex's matmul: burn-flex 0.21 has no bf16 GEMM kernel; it converts bf16 to f32, so
//! a bf16 model ran slower than the same model in f32 (`vggt_1b` at 3 × 294×518: 56 s against
//! 21 s, 2026-12-24, docs/benchmarks.md).
//!
//! Layout: the weight `[k, n]` is packed per call into panels of `NR` columns, each k pair of a
//! column one u32 (the low half the even row), zero past `n`; `x` `[m, k]` is read in place,
//! row-major: a k pair of a row is one broadcast u32. Work is split into jobs of `MC` rows ×
//! `NC` columns, each accumulating its f32 tile over k blocks of `KCP` pairs in order, so every
//! output element is the same sum whatever the worker count. Odd `k` is not handled (the
//! caller converts to f32 instead).

use burn::tensor::bf16;
use rayon::prelude::*;
use std::arch::x86_64::*;

/// Rows × columns of one register tile: 12 × 2 zmm accumulators.
pub(crate) const MR: usize = 12;
pub(crate) const NR: usize = 32;
/// k pairs per cache block (1024 of k: a 32-column panel block is 128 KiB, L2-resident).
const KCP: usize = 512;
/// Rows and columns of one job.
const MC: usize = 96;
const NC: usize = 256;

/// Whether this CPU has the instructions (checked once per call; std caches the answer).
pub(crate) fn available() -> bool {
    is_x86_feature_detected!("avx512f") && is_x86_feature_detected!("avx512bf16")
}

/// `w` `[k, n]` (row-major bits) as panels `[n / NR][⌈k / 2⌉][NR]` of column pairs (an odd
/// `k`'s last pair has a zero high half).
pub(crate) fn pack_b(w: &[u16], k: usize, n: usize) -> Vec<u32> {
    let kp = k.div_ceil(2);
    let mut out = vec![0u32; n.div_ceil(NR) * kp * NR];
    out.par_chunks_mut(kp * NR).enumerate().for_each(|(p, panel)| {
        let (c0, cols) = (p * NR, NR.min(n - p * NR));
        for (q, dst) in panel.chunks_exact_mut(NR).enumerate() {
            let lo = &w[2 * q * n + c0..][..cols];
            match w.get((2 * q + 1) * n + c0..(2 * q + 1) * n + c0 + cols).filter(|_| 2 * q + 1 < k) {
                Some(hi) => dst.iter_mut().zip(lo).zip(hi).for_each(|((d, &l), &h)| *d = l as u32 | (h as u32) << 16),
                None => dst.iter_mut().zip(lo).for_each(|(d, &l)| *d = l as u32),
            }
        }
    });
    out
}

/// The panels of `B = btᵀ` for `bt` `[n, k]` row-major (`k` even): a k pair of column `j` is
/// two adjacent elements of row `j` (attention's `kᵀ`).
pub(crate) fn pack_bt(bt: &[u16], n: usize, k: usize) -> Vec<u32> {
    assert!(k.is_multiple_of(2) && bt.len() >= n * k, "pack_bt {n}×{k}");
    let kp = k / 2;
    let mut out = vec![0u32; n.div_ceil(NR) * kp * NR];
    for (p, panel) in out.chunks_mut(kp * NR).enumerate() {
        for j in 0..NR.min(n - p * NR) {
            let row = &bt[(p * NR + j) * k..][..k];
            for (q, pair) in row.chunks_exact(2).enumerate() {
                panel[q * NR + j] = pair[0] as u32 | (pair[1] as u32) << 16;
            }
        }
    }
    out
}

/// `c` (row stride `ldc`, at least `⌈rows / MR⌉ · MR` rows) = (`acc` ? `c` : 0) + A·B over `kp` k pairs for A's
/// `rows` rows at `a` (stride `lda`, each with `2·kp` readable elements) and the packed panels
/// `p0..p0 + np` of `wp` (`kp` pairs each), column block `pi` of `c` from panel `p0 + pi`.
/// k blocks are summed in order (the result does not depend on how the caller splits work).
#[allow(clippy::too_many_arguments)]
pub(crate) fn mul_packed(
    a: &[u16],
    lda: usize,
    rows: usize,
    kp: usize,
    wp: &[u32],
    (p0, np): (usize, usize),
    c: &mut [f32],
    (ldc, acc): (usize, bool),
) {
    let tiles = rows.div_ceil(MR);
    assert!(
        available()
            && rows > 0
            && a.len() >= (rows - 1) * lda + 2 * kp
            && wp.len() >= (p0 + np) * kp * NR
            && c.len() >= (tiles * MR - 1) * ldc + np * NR,
        "bf16 GEMM buffers for {rows} rows × {kp} pairs × {np} panels"
    );
    // The rows of a last, partial tile, zero-padded to MR (reads past `rows` could leave `a`).
    let pad: Vec<u16> = match rows % MR {
        0 => Vec::new(),
        rem => {
            let mut p = vec![0u16; MR * 2 * kp];
            for (i, dst) in p.chunks_exact_mut(2 * kp).take(rem).enumerate() {
                dst.copy_from_slice(&a[(rows - rem + i) * lda..][..2 * kp]);
            }
            p
        }
    };
    for kb in (0..kp).step_by(KCP) {
        let kcp = KCP.min(kp - kb);
        for pi in 0..np {
            let b = wp[((p0 + pi) * kp + kb) * NR..].as_ptr();
            for t in 0..tiles {
                let (ap, la) = match (t + 1 == tiles, pad.is_empty()) {
                    (true, false) => (pad[2 * kb..].as_ptr(), 2 * kp),
                    _ => (a[t * MR * lda + 2 * kb..].as_ptr(), lda),
                };
                // SAFETY: `available()` is asserted; `ap` has MR rows of the pairs kb..kb + kcp
                // under `la` (a's own rows or the padded copy), `b` the panel's kcp pairs from
                // kb, and `c` the tile's MR rows of NR columns under ldc (asserted above).
                unsafe { tile(ap, la, b, kcp, c[t * MR * ldc + pi * NR..].as_mut_ptr(), ldc, kb == 0 && !acc) };
            }
        }
    }
}

/// One `MR × NR` tile: `c` (row stride `ldc`) = (`first` ? 0 : `c`) + A·B over `kcp` k pairs,
/// A rows at `a` (row stride `lda` elements), B the packed panel block at `b`.
///
/// # Safety
/// The CPU has avx512f and avx512bf16; `a` holds `MR` rows of `2·kcp` elements under `lda`,
/// `b` `kcp · NR` u32 and `c` `MR` rows of `NR` floats under `ldc`.
#[target_feature(enable = "avx512f,avx512bf16")]
unsafe fn tile(a: *const u16, lda: usize, b: *const u32, kcp: usize, c: *mut f32, ldc: usize, first: bool) {
    // SAFETY (whole body): the pointer ranges are the caller's contract above.
    unsafe {
        let mut acc = [[_mm512_setzero_ps(); 2]; MR];
        if !first {
            for (r, acc) in acc.iter_mut().enumerate() {
                acc[0] = _mm512_loadu_ps(c.add(r * ldc));
                acc[1] = _mm512_loadu_ps(c.add(r * ldc + 16));
            }
        }
        for p in 0..kcp {
            let b0: __m512bh = std::mem::transmute(_mm512_loadu_ps(b.add(p * NR) as *const f32));
            let b1: __m512bh = std::mem::transmute(_mm512_loadu_ps(b.add(p * NR + 16) as *const f32));
            for (r, acc) in acc.iter_mut().enumerate() {
                let pair = (a.add(r * lda + 2 * p) as *const i32).read_unaligned();
                let av: __m512bh = std::mem::transmute(_mm512_set1_epi32(pair));
                acc[0] = _mm512_dpbf16_ps(acc[0], av, b0);
                acc[1] = _mm512_dpbf16_ps(acc[1], av, b1);
            }
        }
        for (r, acc) in acc.iter().enumerate() {
            _mm512_storeu_ps(c.add(r * ldc), acc[0]);
            _mm512_storeu_ps(c.add(r * ldc + 16), acc[1]);
        }
    }
}

/// `dst[j] = bf16(src[j] + bias[j])`, sixteen at a time (`vcvtneps2bf16`).
///
/// # Safety
/// The CPU has avx512f and avx512bf16.
#[target_feature(enable = "avx512f,avx512bf16")]
pub(crate) unsafe fn round_row(src: &[f32], bias: Option<&[f32]>, dst: &mut [bf16]) {
    let n = dst.len();
    let mut j = 0;
    while j + 16 <= n {
        // SAFETY: j + 16 ≤ n ≤ src.len(), bias.len(); dst has n elements.
        unsafe {
            let mut v = _mm512_loadu_ps(src.as_ptr().add(j));
            if let Some(b) = bias {
                v = _mm512_add_ps(v, _mm512_loadu_ps(b.as_ptr().add(j)));
            }
            let h: __m256i = std::mem::transmute(_mm512_cvtneps_pbh(v));
            _mm256_storeu_si256(dst.as_mut_ptr().add(j) as *mut __m256i, h);
        }
        j += 16;
    }
    for j in j..n {
        dst[j] = bf16::from_f32(src[j] + bias.map_or(0.0, |b| b[j]));
    }
}

pub(crate) struct OutPtr(pub(crate) *mut bf16);

impl OutPtr {
    /// The pointer (a method, so that closures capture the whole `Sync` wrapper).
    pub(crate) fn ptr(&self) -> *mut bf16 {
        self.0
    }
}
// SAFETY: the jobs of one call write disjoint row × column blocks of the output, which
// outlives the parallel loop.
unsafe impl Send for OutPtr {}
// SAFETY: as above.
unsafe impl Sync for OutPtr {}

/// One job: rows `r0..r0 + mc`, packed panels `p0..p0 + np`, written into `out` `[m, n]`.
#[allow(clippy::too_many_arguments)]
fn job(
    x: &[u16],
    (m, k, n): (usize, usize, usize),
    wp: &[u32],
    bias: Option<&[f32]>,
    r0: usize,
    p0: usize,
    np: usize,
    out: &OutPtr,
) {
    let (mc, ncols) = (MC.min(m - r0), np * NR);
    let mut c = vec![0f32; mc.div_ceil(MR) * MR * ncols];
    mul_packed(&x[r0 * k..], k, mc, k / 2, wp, (p0, np), &mut c, (ncols, false));
    let (c0, cols) = (p0 * NR, ncols.min(n - p0 * NR));
    for r in 0..mc {
        // SAFETY: row r0 + r < m, columns c0..c0 + cols ≤ n: this job's own block of `out`.
        let dst = unsafe { std::slice::from_raw_parts_mut(out.0.add((r0 + r) * n + c0), cols) };
        // SAFETY: `available()` was checked by the caller.
        unsafe { round_row(&c[r * ncols..][..cols], bias.map(|b| &b[c0..c0 + cols]), dst) };
    }
}

/// `x` `[m, k]` · `w` `[k, n]` + `bias` `[n]` (f32) in bf16, row-major; `None` when the CPU
/// lacks AVX-512 BF16 or `k` is odd.
pub(crate) fn linear(
    x: &[bf16],
    w: &[bf16],
    bias: Option<&[f32]>,
    (m, k, n): (usize, usize, usize),
) -> Option<Vec<bf16>> {
    if !available() || !k.is_multiple_of(2) || k == 0 {
        return None;
    }
    assert!(x.len() >= m * k && w.len() >= k * n && bias.is_none_or(|b| b.len() >= n), "bf16 linear {m}×{k}×{n}");
    // SAFETY: bf16 is a transparent u16.
    let bits = |s: &[bf16]| unsafe { std::slice::from_raw_parts(s.as_ptr() as *const u16, s.len()) };
    let (x, wp) = (bits(&x[..m * k]), pack_b(bits(&w[..k * n]), k, n));
    let mut y = vec![bf16::ZERO; m * n];
    let out = OutPtr(y.as_mut_ptr());
    let (panels, per) = (n.div_ceil(NR), NC / NR);
    let jobs: Vec<(usize, usize)> =
        (0..m.div_ceil(MC)).flat_map(|i| (0..panels.div_ceil(per)).map(move |j| (i * MC, j * per))).collect();
    let run = |&(r0, p0): &(usize, usize)| job(x, (m, k, n), &wp, bias, r0, p0, per.min(panels - p0), &out);
    if m * n * k < 192 * 192 * 192 {
        jobs.iter().for_each(run);
    } else {
        jobs.par_iter().for_each(run);
    }
    Some(y)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The f32 reference of the same bf16 operands: exact products, f32 sums, then one rounding.
    fn reference(x: &[bf16], w: &[bf16], b: &[f32], (m, k, n): (usize, usize, usize)) -> Vec<f32> {
        let mut y = vec![0f32; m * n];
        for i in 0..m {
            for j in 0..n {
                let s: f64 = (0..k).map(|q| x[i * k + q].to_f64() * w[q * n + j].to_f64()).sum();
                y[i * n + j] = s as f32 + b[j];
            }
        }
        y
    }

    #[test]
    fn bf16_linear_matches_the_f32_sum_of_its_operands() {
        if !available() {
            eprintln!("this CPU has no AVX-512 BF16: the bf16 GEMM is not used here, and the test checks that");
            assert!(linear(&[bf16::ONE; 4], &[bf16::ONE; 4], None, (2, 2, 2)).is_none());
            return;
        }
        // Tails in every direction: rows past a tile and a job, columns past a panel, k past a block.
        for (m, k, n) in [(1, 2, 1), (13, 6, 33), (97, 2050, 70), (200, 64, 300)] {
            let x: Vec<bf16> = (0..m * k).map(|i| bf16::from_f32(((i * 37 % 101) as f32 - 50.0) / 37.0)).collect();
            let w: Vec<bf16> = (0..k * n).map(|i| bf16::from_f32(((i * 53 % 89) as f32 - 44.0) / 61.0)).collect();
            let b: Vec<f32> = (0..n).map(|j| j as f32 * 0.25 - 3.0).collect();
            let got = linear(&x, &w, Some(&b), (m, k, n)).expect("available");
            let want = reference(&x, &w, &b, (m, k, n));
            assert_eq!(got.len(), want.len());
            for (i, (g, e)) in got.iter().zip(&want).enumerate() {
                // One bf16 rounding of the result (2⁻⁸ relative) plus f32 summation order.
                let tol = e.abs() * 2f32.powi(-8) + 1e-4 * (k as f32).sqrt();
                assert!((g.to_f32() - e).abs() <= tol, "{m}×{k}×{n} [{i}]: {g} against {e}");
            }
            assert!(linear(&x[..m * (k - 1)], &w[..(k - 1) * n], None, (m, k - 1, n)).is_none(), "odd k");
        }
    }
}
