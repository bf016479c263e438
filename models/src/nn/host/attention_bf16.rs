//! Attention in bf16 on Flex (inference) with the AVX-512 BF16 GEMM, the way PyTorch's bf16
//! attention runs on a CPU: `q·kᵀ` from bf16 operands into f32 scores, the softmax in f32
//! (`attention::softmax_unnormalised`), the unnormalised probabilities rounded to bf16 for
//! `p·v`, f32 accumulation, each row divided by its sum and rounded to bf16 once.
//!
//! Per (batch, head), `kᵀ` and `v` are packed once into the GEMM's column panels; jobs are
//! blocks of `ROWS` query rows of one head, with per-worker score buffers, writing the
//! `[B, N, H·Dv]` token layout the output projection reads (as `attention::forward_kernel`).

use super::attention::{Dims, softmax_unnormalised};
use super::gemm_bf16::{MR, NR, OutPtr, available, mul_packed, pack_b, pack_bt, round_row};
use burn::tensor::bf16;
use rayon::prelude::*;

/// Query rows per job: six register tiles.
const ROWS: usize = 6 * MR;

/// Per-worker buffers: scores `[ROWS, m rounded up to NR]`, probabilities `[ROWS, m rounded up
/// to even]` (the odd column stays zero), outputs `[ROWS, dv rounded up to NR]`.
struct Scratch {
    scores: Vec<f32>,
    p: Vec<u16>,
    o: Vec<f32>,
}

fn bits(s: &[bf16]) -> &[u16] {
    // SAFETY: bf16 is a transparent u16.
    unsafe { std::slice::from_raw_parts(s.as_ptr() as *const u16, s.len()) }
}

/// `q` `[B, H, N, D]`, `k` `[B, H, M, D]`, `v` `[B, H, M, Dv]` (contiguous, logical order) →
/// `[B, N, H·Dv]`; `None` without AVX-512 BF16 or for an odd `D`.
pub(crate) fn sdpa(q: &[bf16], k: &[bf16], v: &[bf16], z: Dims) -> Option<Vec<bf16>> {
    let Dims { b, h, n, m, d, dv } = z;
    if !available() || !d.is_multiple_of(2) || n == 0 || m == 0 {
        return None;
    }
    assert!(
        q.len() == b * h * n * d && k.len() == b * h * m * d && v.len() == b * h * m * dv,
        "bf16 attention buffers do not match {z:?}"
    );
    let (q, k, v) = (bits(q), bits(k), bits(v));
    let (mp, kpv, dvp) = (m.div_ceil(NR) * NR, m.div_ceil(2), dv.div_ceil(NR) * NR);
    let packs: Vec<(Vec<u32>, Vec<u32>)> = (0..b * h)
        .into_par_iter()
        .map(|bh| (pack_bt(&k[bh * m * d..][..m * d], m, d), pack_b(&v[bh * m * dv..][..m * dv], m, dv)))
        .collect();
    let mut out = vec![bf16::ZERO; b * n * h * dv];
    let dst = OutPtr(out.as_mut_ptr());
    let jobs: Vec<(usize, usize)> = (0..b * h).flat_map(|bh| (0..n).step_by(ROWS).map(move |r| (bh, r))).collect();
    let scale = z.scale();
    let new = || Scratch { scores: vec![0f32; ROWS * mp], p: vec![0u16; ROWS * 2 * kpv], o: vec![0f32; ROWS * dvp] };
    jobs.par_iter().for_each_init(new, |s, &(bh, r0)| {
        let rows = ROWS.min(n - r0);
        let (kt, vt) = &packs[bh];
        mul_packed(&q[(bh * n + r0) * d..], d, rows, d / 2, kt, (0, mp / NR), &mut s.scores, (mp, false));
        let mut sums = [0f32; ROWS];
        for (i, sum) in sums.iter_mut().enumerate().take(rows) {
            let row = &mut s.scores[i * mp..][..m];
            row.iter_mut().for_each(|x| *x *= scale);
            *sum = softmax_unnormalised(row).1;
            // SAFETY: the AVX-512 BF16 check passed above; `p`'s row i has 2·kpv ≥ m elements.
            let p = unsafe { std::slice::from_raw_parts_mut(s.p[i * 2 * kpv..].as_mut_ptr() as *mut bf16, m) };
            // SAFETY: as above.
            unsafe { round_row(row, None, p) };
        }
        mul_packed(&s.p, 2 * kpv, rows, kpv, vt, (0, dvp / NR), &mut s.o, (dvp, false));
        let (bb, hh) = (bh / h, bh % h);
        for (i, &sum) in sums.iter().enumerate().take(rows) {
            let o = &mut s.o[i * dvp..][..dv];
            let inv = 1.0 / sum;
            o.iter_mut().for_each(|x| *x *= inv);
            // SAFETY: row r0 + i of head hh of batch bb: dv elements inside `out`
            // (b·n·h·dv), written by this job only.
            let row = unsafe { std::slice::from_raw_parts_mut(dst.ptr().add(((bb * n + r0 + i) * h + hh) * dv), dv) };
            // SAFETY: as above.
            unsafe { round_row(o, None, row) };
        }
    });
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bf16_attention_matches_f32_attention_of_the_same_operands() {
        // Odd key count (the zero pair column), query rows past a job, two heads, dv ≠ d.
        let z = Dims { b: 1, h: 2, n: 77, m: 45, d: 16, dv: 40 };
        let make = |len: usize, s: usize| -> Vec<bf16> {
            (0..len).map(|i| bf16::from_f32(((i * s % 97) as f32 - 48.0) / 40.0)).collect()
        };
        let (q, k, v) =
            (make(z.b * z.h * z.n * z.d, 31), make(z.b * z.h * z.m * z.d, 17), make(z.b * z.h * z.m * z.dv, 23));
        let Some(got) = sdpa(&q, &k, &v, z) else {
            assert!(!available(), "sdpa declined on a CPU with AVX-512 BF16");
            eprintln!("this CPU has no AVX-512 BF16: the bf16 attention is not used here");
            return;
        };
        let f = |t: &[bf16]| t.iter().map(|x| x.to_f32()).collect::<Vec<_>>();
        let want = super::super::attention::forward_kernel(&f(&q), &f(&k), &f(&v), z, None);
        assert_eq!(got.len(), want.len());
        let worst = got.iter().zip(&want).map(|(g, w)| (g.to_f32() - w).abs()).fold(0f32, f32::max);
        // Outputs are averages of v (|v| ≤ 1.2): the probabilities' and the output's bf16
        // roundings (2⁻⁸ relative each) bound the error.
        assert!(worst <= 1.5e-2, "largest difference {worst}");
        assert!(got.iter().all(|x| x.to_f32().is_finite()));
    }
}
