//! Stride-1 3×3 (padding 1) and 1×1 convolutions in bf16 on Flex (inference) with the AVX-512
//! BF16 GEMM: bf16 operands, f32 accumulation over the taps and channels, the bias added in f32
//! and one rounding to bf16, as PyTorch's bf16 convolution on such a CPU (oneDNN).
//!
//! Unlike the f32 kernel (`conv`, channels-first, the weights as the GEMM's left operand), the
//! image is the left operand here: a job copies its band of rows channels-last and zero-padded
//! (`[pixels over the padded width, Cin]`, Cin rounded up to even), so that a tap's shift is an
//! offset of whole rows of that operand, read in place; each tap's weights `[Cin, Cout]` are
//! packed once into the GEMM's panels. The accumulator `[pixels, Cout]` is written back
//! channels-first.

use super::gemm_bf16::{MR, NR, available, mul_packed, pack_b};
use burn::tensor::bf16;
use rayon::prelude::*;

/// Bytes of a band's padded input and accumulator, kept within a core's L2 across the taps.
const BAND_BYTES: usize = 512 * 1024;

struct OutPtr(*mut bf16);
// SAFETY: jobs write disjoint (image, row band) blocks of the output, which outlives the loop.
unsafe impl Send for OutPtr {}
// SAFETY: as above.
unsafe impl Sync for OutPtr {}

impl OutPtr {
    fn ptr(&self) -> *mut bf16 {
        self.0
    }
}

/// `xs` `[N, Cin, H, W]`, `wt` per tap `[k·k][Cin][Cout]`, `bias` `[Cout]` → `[N, Cout, H, W]`
/// (k = 3 with padding 1, or 1); `None` without AVX-512 BF16.
pub(crate) fn conv(
    xs: &[bf16],
    wt: &[bf16],
    bias: Option<&[f32]>,
    [n, cin, cout, h, w]: [usize; 5],
    kk: usize,
) -> Option<Vec<bf16>> {
    if !available() || n * cin * cout * h * w == 0 {
        return None;
    }
    assert!(kk == 1 || kk == 3, "kernel size {kk} (1 or 3)");
    assert!(
        xs.len() == n * cin * h * w && wt.len() == kk * kk * cin * cout && bias.is_none_or(|b| b.len() == cout),
        "bf16 conv buffers do not match [{n}, {cin}, {cout}, {h}, {w}] k {kk}"
    );
    // SAFETY: bf16 is a transparent u16.
    let bits = |s: &[bf16]| unsafe { std::slice::from_raw_parts(s.as_ptr() as *const u16, s.len()) };
    let (xs, wt) = (bits(xs), bits(wt));
    let (p, ce, coutp) = (kk / 2, cin.div_ceil(2) * 2, cout.div_ceil(NR) * NR);
    let wp = w + 2 * p;
    let packs: Vec<Vec<u32>> = (0..kk * kk).map(|t| pack_b(&wt[t * cin * cout..][..cin * cout], cin, cout)).collect();
    let fit = (BAND_BYTES / (wp * (2 * ce + 4 * coutp))).max(1);
    let band = fit.min((n * h).div_ceil(rayon::current_num_threads().max(1))).clamp(1, h);
    let jobs: Vec<(usize, usize)> = (0..n).flat_map(|i| (0..h).step_by(band).map(move |y| (i, y))).collect();
    let mut out = vec![bf16::ZERO; n * cout * h * w];
    let dst = OutPtr(out.as_mut_ptr());
    jobs.par_iter().for_each_init(
        || (Vec::<u16>::new(), Vec::<f32>::new()),
        |(pad, acc), &(img, y0)| {
            let rows = band.min(h - y0);
            pad.clear();
            pad.resize((rows + 2 * p) * wp * ce, 0);
            let src = &xs[img * cin * h * w..][..cin * h * w];
            for ry in 0..rows + 2 * p {
                let Some(y) = (y0 + ry).checked_sub(p).filter(|&y| y < h) else { continue };
                let prow = &mut pad[(ry * wp + p) * ce..][..w * ce];
                // Sixteen channels at a time: sixteen sequential reads, one contiguous write.
                for c0 in (0..cin).step_by(16) {
                    let cs = 16.min(cin - c0);
                    let rows: Vec<&[u16]> = (c0..c0 + cs).map(|c| &src[(c * h + y) * w..][..w]).collect();
                    for (x, px) in prow.chunks_exact_mut(ce).enumerate() {
                        for (d, r) in px[c0..c0 + cs].iter_mut().zip(&rows) {
                            *d = r[x];
                        }
                    }
                }
            }
            // Pixels over the padded width; the last row's valid columns only.
            let m = (rows - 1) * wp + w;
            acc.resize(m.div_ceil(MR) * MR * coutp, 0.0);
            for (t, wpk) in packs.iter().enumerate() {
                let a = &pad[((t / kk) * wp + t % kk) * ce..];
                mul_packed(a, ce, m, ce / 2, wpk, (0, coutp / NR), acc, (coutp, t > 0));
            }
            // Sixteen channels at a time: one contiguous read per pixel, sixteen sequential writes.
            for c0 in (0..cout).step_by(16) {
                let cs = 16.min(cout - c0);
                let b: Vec<f32> = (c0..c0 + cs).map(|c| bias.map_or(0.0, |b| b[c])).collect();
                for yy in 0..rows {
                    // SAFETY: row y0 + yy of channels c0..c0 + cs of image img: this job's own cells.
                    let mut o: Vec<&mut [bf16]> = (c0..c0 + cs)
                        .map(|c| unsafe {
                            std::slice::from_raw_parts_mut(dst.ptr().add(((img * cout + c) * h + y0 + yy) * w), w)
                        })
                        .collect();
                    for x in 0..w {
                        let a = &acc[(yy * wp + x) * coutp + c0..][..cs];
                        for ((o, &a), &b) in o.iter_mut().zip(a).zip(&b) {
                            o[x] = super::bf16::round(a + b);
                        }
                    }
                }
            }
        },
    );
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bf16_conv_matches_the_f32_kernel_on_the_same_operands() {
        // Odd Cin (the zero channel), Cout past a panel, bands of several rows, 3×3 and 1×1.
        for (kk, [n, cin, cout, h, w]) in [(3, [2, 5, 33, 9, 11]), (1, [1, 6, 3, 4, 5]), (3, [1, 40, 24, 5, 60])] {
            let xs: Vec<bf16> =
                (0..n * cin * h * w).map(|i| bf16::from_f32(((i * 37 % 101) as f32 - 50.0) / 50.0)).collect();
            let wt: Vec<bf16> =
                (0..kk * kk * cin * cout).map(|i| bf16::from_f32(((i * 53 % 89) as f32 - 44.0) / 90.0)).collect();
            let bias: Vec<f32> = (0..cout).map(|c| c as f32 * 0.1 - 1.0).collect();
            let Some(got) = conv(&xs, &wt, Some(&bias), [n, cin, cout, h, w], kk) else {
                assert!(!available(), "conv declined on a CPU with AVX-512 BF16");
                eprintln!("this CPU has no AVX-512 BF16: the bf16 convolution is not used here");
                return;
            };
            // The f32 kernel takes its taps as [k·k][Cout][Cin].
            let mut w32 = vec![0f32; wt.len()];
            for t in 0..kk * kk {
                for ci in 0..cin {
                    for co in 0..cout {
                        w32[(t * cout + co) * cin + ci] = wt[(t * cin + ci) * cout + co].to_f32();
                    }
                }
            }
            let x32: Vec<f32> = xs.iter().map(|x| x.to_f32()).collect();
            let want = super::super::conv::conv_kernel(&x32, &w32, Some(&bias), [n, cin, cout, h, w], kk);
            assert_eq!(got.len(), want.len());
            for (i, (g, e)) in got.iter().zip(&want).enumerate() {
                let tol = e.abs() * 2f32.powi(-8) + 1e-4;
                assert!((g.to_f32() - e).abs() <= tol, "k {kk} [{i}]: {g} against {e}");
            }
        }
    }
}
