//! 3×3 (padding 1) and 1×1 stride-1 convolutions for host backends without autodiff, as a
//! sum of per-tap GEMMs over a zero-padded copy of the input:
//! with the padded width `Wp = W + 2`, output pixel `p = y·Wp + x` of tap `(dy, dx)` reads
//! padded pixel `p + dy·Wp + dx` of every channel, a constant offset, so each tap is one
//! `[Cout × Cin] · [Cin × pixels]` GEMM on the channels-first padded input, accumulated into
//! the same output (the two padding columns of each row are computed and dropped). Flex's own conv
//! runs the DPT head's 32→32 3×3 conv at 294×518 at 33 GFLOP/s. Same maths as `Conv2d::forward`;
//! the test compares them.

use super::buf::{SendPtr, host_f32, host_view};
use burn::nn::PaddingConfig2d;
use burn::nn::conv::Conv2d;
use burn::prelude::*;
use burn::tensor::TensorData;

/// Whether the host kernels compute `conv`: stride 1, no dilation or groups, 3×3 with padding 1
/// or 1×1 without.
pub(crate) fn supported<B: Backend>(conv: &Conv2d<B>) -> bool {
    let k = conv.kernel_size;
    let pad = match conv.padding {
        PaddingConfig2d::Explicit(a, b, c, d) if a == b && b == c && c == d => Some(a),
        PaddingConfig2d::Valid => Some(0),
        _ => None,
    };
    conv.stride == [1, 1]
        && conv.dilation == [1, 1]
        && conv.groups == 1
        && ((k == [3, 3] && pad == Some(1)) || (k == [1, 1] && pad == Some(0)))
}

/// `conv.forward(x)` on host buffers; `B` is Flex, `x` f32 and `supported(conv)` (checked by
/// the dispatch in `super`).
pub(crate) fn host_conv2d<B: Backend>(conv: &Conv2d<B>, x: Tensor<B, 4>) -> Tensor<B, 4> {
    let k = conv.kernel_size;
    let dev = x.device();
    let [n, cin, h, w] = x.dims();
    let kk = k[0];
    let weight = conv.weight.val(); // [Cout, Cin, k, k]
    let cout = weight.dims()[0];
    // Per tap [Cout, Cin], taps outermost.
    let wt = host_f32(weight.permute([2, 3, 0, 1]));
    let bias = conv.bias.as_ref().map(|b| host_f32(b.val()));
    let out = conv_kernel(&host_view(x), &wt, bias.as_deref(), [n, cin, cout, h, w], kk);
    Tensor::from_data(TensorData::new(out, [n, cout, h, w]), (&dev, burn::tensor::DType::F32))
}

/// The host forward on buffers: `xs` `[N, Cin, H, W]`, `wt` per tap `[k·k][Cout][Cin]`,
/// `bias` `[Cout]`; returns `[N, Cout, H, W]` (k = 3 with padding 1, or k = 1).
pub(crate) fn conv_kernel(
    xs: &[f32],
    wt: &[f32],
    bias: Option<&[f32]>,
    [n, cin, cout, h, w]: [usize; 5],
    kk: usize,
) -> Vec<f32> {
    // The raw-pointer loops below rely on these lengths.
    assert!(kk == 1 || kk == 3, "kernel size {kk} (1 or 3)");
    assert!(
        xs.len() == n * cin * h * w && wt.len() == kk * kk * cout * cin,
        "conv buffers do not match [{n}, {cin}, {cout}, {h}, {w}] k {kk}"
    );
    assert!(bias.is_none_or(|b| b.len() == cout), "conv bias does not match {cout} outputs");
    let p = kk / 2;
    let wp = w + 2 * p;
    let mut out = vec![0f32; n * cout * h * w];
    let threads = rayon::current_num_threads();
    // Jobs: (image, band of output rows); a band computes rows y0..y1 over the padded width.
    let band = band_rows(n, h, cin, cout, wp, threads);
    let jobs: Vec<(usize, usize)> = (0..n).flat_map(|i| (0..h).step_by(band).map(move |y| (i, y))).collect();
    let next = std::sync::atomic::AtomicUsize::new(0);
    let dst = SendPtr(out.as_mut_ptr());
    rayon::scope(|s| {
        for _ in 0..threads.min(jobs.len()) {
            let (jobs, next, dst) = (&jobs, &next, &dst);
            s.spawn(move |_| {
                let plane = (band + 2 * p) * wp; // padded rows of one band, per channel
                let mut padded = vec![0f32; cin * plane];
                let mut acc = vec![0f32; cout * band * wp];
                loop {
                    let j = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    let Some(&(img, y0)) = jobs.get(j) else { break };
                    let y1 = (y0 + band).min(h);
                    let rows = y1 - y0;
                    // Zero-padded channels-first copy of the input rows this band reads.
                    let src = &xs[img * cin * h * w..][..cin * h * w];
                    padded.fill(0.0);
                    for c in 0..cin {
                        for ry in 0..rows + 2 * p {
                            let Some(y) = (y0 + ry).checked_sub(p).filter(|&y| y < h) else { continue };
                            padded[c * plane + ry * wp + p..][..w].copy_from_slice(&src[(c * h + y) * w..][..w]);
                        }
                    }
                    let m = (rows - 1) * wp + w; // pixels over the padded width; last row: valid columns only
                    for t in 0..kk * kk {
                        let (dy, dx) = (t / kk, t % kk);
                        // acc[Cout, m] (+)= W_t[Cout, Cin] · padded[Cin, m shifted by the tap]
                        // SAFETY: indices stay inside `padded` (see the module comment) and `acc`.
                        unsafe {
                            gemm::gemm(
                                cout,
                                m,
                                cin,
                                acc.as_mut_ptr(),
                                1,
                                (band * wp) as isize,
                                t > 0,
                                wt.as_ptr().add(t * cin * cout),
                                1,
                                cin as isize,
                                padded.as_ptr().add(dy * wp + dx),
                                1,
                                plane as isize,
                                1.0,
                                1.0,
                                false,
                                false,
                                false,
                                gemm::Parallelism::None,
                            );
                        }
                    }
                    for co in 0..cout {
                        let b = bias.map_or(0.0, |b| b[co]);
                        for yy in 0..rows {
                            // SAFETY: jobs write disjoint (image, row band) cells of `out`.
                            let o = unsafe {
                                std::slice::from_raw_parts_mut(dst.0.add(((img * cout + co) * h + y0 + yy) * w), w)
                            };
                            for (v, &a) in o.iter_mut().zip(&acc[co * band * wp + yy * wp..][..w]) {
                                *v = a + b;
                            }
                        }
                    }
                }
            });
        }
    });
    out
}

/// 128 KiB of f32: measured on the mid DPT heads (3 × 294×518, 2 cores), 4–32 Ki floats were
/// alike within the machine's noise, and one band per thread took the heads from ~680 to ~900 ms.
const BAND_FLOATS: usize = 32 * 1024;

/// Output rows per job: as many as keep a band's padded input and its accumulator (the
/// `(Cin + Cout) · rows · Wp` floats every tap's GEMM streams through) within `BAND_FLOATS`, so
/// the nine taps re-read them from a core's L2 instead of memory (one band per thread made the
/// DPT head's 32→32 conv at 294×518 memory-bound: 52 GFLOP/s); at most an even share of the rows.
pub(crate) fn band_rows(n: usize, h: usize, cin: usize, cout: usize, wp: usize, threads: usize) -> usize {
    let fit = (BAND_FLOATS / ((cin + cout) * wp).max(1)).max(1);
    let share = (n * h).div_ceil(threads.max(1)).max(1);
    fit.min(share).min(h).max(1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::backend::Flex;
    use burn::nn::conv::Conv2dConfig;
    use burn::tensor::{Distribution, Tolerance};

    #[test]
    fn matches_burn_conv_for_3x3_and_1x1_with_and_without_bias() {
        let dev = Default::default();
        for (k, pad, bias, (n, cin, cout, h, w)) in [
            (3, 1, true, (2, 5, 7, 9, 11)),
            (3, 1, false, (1, 3, 4, 1, 6)),
            (1, 0, true, (2, 6, 3, 4, 5)),
            // Wide enough that a band is one row (`band_rows`): five bands per image.
            (3, 1, true, (1, 40, 24, 5, 600)),
        ] {
            let padding = if pad == 1 { PaddingConfig2d::Explicit(1, 1, 1, 1) } else { PaddingConfig2d::Valid };
            let conv: Conv2d<Flex> =
                Conv2dConfig::new([cin, cout], [k, k]).with_padding(padding).with_bias(bias).init(&dev);
            let x = Tensor::<Flex, 4>::random([n, cin, h, w], Distribution::Normal(0.0, 1.0), &dev);
            super::super::conv2d(&conv, x.clone())
                .expect("Flex takes the host path")
                .into_data()
                .assert_approx_eq::<f32>(&conv.forward(x).into_data(), Tolerance::rel_abs(1e-5, 1e-5));
        }
    }
}
