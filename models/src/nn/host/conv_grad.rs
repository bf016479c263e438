//! 3×3 (padding 1) / 1×1 stride-1 convolution with its own backward for `Autodiff<Flex>`.
//! Flex's conv backward costs ~2.1 s for the DPT head's 32→32 conv at 3 × 294×518 against
//! 0.25 s forward. Here both gradients reuse the per-tap GEMM scheme of `conv.rs`:
//! `dX` is the same convolution of `dY` with the kernel flipped and its channels swapped
//! (stride 1, "same" padding), and `dW_t = Σ_pixels dY · X_pad(shifted by tap t)ᵀ`, one GEMM per
//! tap and image; `db = Σ dY`.

use super::buf::{HostView, SendPtr, flex_tensor, host_f32};
use super::conv::conv_kernel;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::{Autodiff, Flex};
use burn::nn::conv::Conv2d;
use burn::prelude::*;
use burn::tensor::TensorPrimitive;
use std::any::Any;
use std::sync::Arc;

type AD = Autodiff<Flex>;

/// `Ok(conv(x))` when `B` is `Autodiff<Flex>` (the caller has checked the shape and f32).
pub fn try_conv2d<B: Backend>(conv: &Conv2d<B>, x: Tensor<B, 4>) -> Result<Tensor<B, 4>, Tensor<B, 4>> {
    let Some(c) = (conv as &dyn Any).downcast_ref::<Conv2d<AD>>() else { return Err(x) };
    let x = *(Box::new(x) as Box<dyn Any>).downcast::<Tensor<AD, 4>>().expect("B is Autodiff<Flex>");
    let y = conv_autodiff(c, x);
    Ok(*(Box::new(y) as Box<dyn Any>).downcast::<Tensor<B, 4>>().expect("B is Autodiff<Flex>"))
}

#[derive(Clone, Debug)]
struct Saved {
    x: Arc<HostView>,
    /// Per tap `[Cout][Cin]`.
    wt: Arc<Vec<f32>>,
    dims: [usize; 5],
    kk: usize,
}

#[derive(Debug)]
struct ConvBackward;

impl Backward<Flex, 3> for ConvBackward {
    type State = Saved;

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _c: &mut Checkpointer) {
        let dy = HostView::of::<4>(&grads.consume::<Flex>(&ops.node));
        let Saved { x, wt, dims, kk } = ops.state;
        let [n, cin, cout, h, w] = dims;
        let taps = kk * kk;
        let [px, pw, pb] = ops.parents;
        if let Some(node) = px {
            // Flipped kernel with swapped channels: wf[t'][ci][co] = wt[taps−1−t'][co][ci].
            let mut wf = vec![0f32; taps * cin * cout];
            for t in 0..taps {
                for co in 0..cout {
                    for ci in 0..cin {
                        wf[((taps - 1 - t) * cin + ci) * cout + co] = wt[(t * cout + co) * cin + ci];
                    }
                }
            }
            let dx = conv_kernel(&dy, &wf, None, [n, cout, cin, h, w], kk);
            grads.register::<Flex>(node.id, flex_tensor(dx, [n, cin, h, w]));
        }
        if let Some(node) = pw {
            let dw = weight_grad(&x, &dy, dims, kk);
            // [tap][Cout][Cin] → [Cout][Cin][k][k]
            let mut out = vec![0f32; cout * cin * taps];
            for t in 0..taps {
                for co in 0..cout {
                    for ci in 0..cin {
                        out[(co * cin + ci) * taps + t] = dw[(t * cout + co) * cin + ci];
                    }
                }
            }
            grads.register::<Flex>(node.id, flex_tensor(out, [cout, cin, kk, kk]));
        }
        if let Some(node) = pb {
            let hw = h * w;
            // Eight-lane sums (a plain `iter().sum()` adds one element after another).
            let plane = |i: usize, co: usize| &dy[(i * cout + co) * hw..][..hw];
            let db: Vec<f32> = (0..cout)
                .map(|co| (0..n).map(|i| super::modulate::sum2(plane(i, co), plane(i, co), |a, _| a)).sum())
                .collect();
            grads.register::<Flex>(node.id, flex_tensor(db, [cout]));
        }
    }
}

/// `dW` per tap `[k·k][Cout][Cin]`, in bands of output rows as the forward (`conv.rs`): each
/// job copies its band of `dY` and the padded input rows it reads channels-last (`[pixels][C]`,
/// so the GEMM packs both by plain copies) into buffers that stay in the core's L2, then runs the
/// nine taps' GEMMs on them into its run's partial `dW` (fixed runs of jobs); the partials are
/// summed in order at the end. Was one GEMM per tap over whole images, channels-first: both operands contiguous along
/// the pixels (the reduction), which the GEMM crate reduces with its horizontal kernels
/// (`Cout·Cin ≤ 256`) or packs by transposing, streamed from memory nine times (the DPT
/// heads' 32→32 conv at 3 × 294×518: 178 ms, 16 GFLOP/s).
pub(crate) fn weight_grad(x: &[f32], dy: &[f32], dims: [usize; 5], kk: usize) -> Vec<f32> {
    let [n, cin, cout, h, w] = dims;
    let p = kk / 2;
    let wp = w + 2 * p;
    let size = kk * kk * cout * cin;
    let band = super::conv::band_rows(n, h, cin, cout, wp, rayon::current_num_threads());
    let jobs: Vec<(usize, usize)> = (0..n).flat_map(|i| (0..h).step_by(band).map(move |y| (i, y))).collect();
    // The jobs in at most RUNS fixed runs, each summed into its own partial in job order, the
    // partials then in run order: the result depends neither on which worker took which run nor
    // on the worker count (a resumed training run must equal an uninterrupted one).
    const RUNS: usize = 16;
    let per = jobs.len().div_ceil(RUNS.min(jobs.len()).max(1)).max(1);
    let runs = jobs.len().div_ceil(per);
    let mut partial = vec![0f32; runs * size];
    let next = std::sync::atomic::AtomicUsize::new(0);
    let dst = SendPtr(partial.as_mut_ptr());
    rayon::scope(|s| {
        for _ in 0..super::buf::threads_for(runs) {
            let (jobs, next, dst) = (&jobs, &next, &dst);
            s.spawn(move |_| {
                let mut xb = vec![0f32; (band + 2 * p) * wp * cin];
                let mut dyb = vec![0f32; band * wp * cout];
                loop {
                    let r = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    if r >= runs {
                        break;
                    }
                    // SAFETY: run r's partial lies inside `partial` and only this task writes it.
                    let dw = unsafe { std::slice::from_raw_parts_mut(dst.0.add(r * size), size) };
                    for &job in &jobs[r * per..((r + 1) * per).min(jobs.len())] {
                        band_weight_grad(x, dy, dims, kk, band, job, (&mut xb, &mut dyb), dw);
                    }
                }
            });
        }
    });
    let (first, rest) = partial.split_at_mut(size);
    for part in rest.chunks(size) {
        first.iter_mut().zip(part).for_each(|(a, b)| *a += b);
    }
    partial.truncate(size);
    partial
}

/// One job of `weight_grad`: rows `y0..y0 + band` of image `img` added into `dw`, through the
/// worker's channels-last buffers `xb` (padded input rows) and `dyb` (the band of dY).
#[allow(clippy::too_many_arguments)]
fn band_weight_grad(
    x: &[f32],
    dy: &[f32],
    [_, cin, cout, h, w]: [usize; 5],
    kk: usize,
    band: usize,
    (img, y0): (usize, usize),
    (xb, dyb): (&mut [f32], &mut [f32]),
    dw: &mut [f32],
) {
    let p = kk / 2;
    let wp = w + 2 * p;
    let rows = (y0 + band).min(h) - y0;
    let (xi, dyi) = (&x[img * cin * h * w..][..cin * h * w], &dy[img * cout * h * w..][..cout * h * w]);
    // Padding columns are never written: zero from the allocation on.
    for yy in 0..rows {
        channels_last_row(dyi, &mut dyb[yy * wp * cout..], cout, h, w, y0 + yy);
    }
    for ry in 0..rows + 2 * p {
        let dst = &mut xb[(ry * wp + p) * cin..][..w * cin];
        match (y0 + ry).checked_sub(p).filter(|&y| y < h) {
            Some(y) => channels_last_row(xi, dst, cin, h, w, y),
            None => dst.fill(0.0),
        }
    }
    let m = (rows - 1) * wp + w; // band pixels over the padded width
    for (t, dwt) in dw.chunks_mut(cout * cin).enumerate() {
        let shift = (t / kk) * wp + t % kk;
        // dW_t[Cout, Cin] += dY_band[Cout, m] · X_band_shifted[m, Cin]
        // SAFETY: `m` pixels from `shift` stay inside `xb` ((band + 2p)·wp pixels, see
        // conv.rs) and from 0 inside `dyb`.
        unsafe {
            gemm::gemm(
                cout,
                cin,
                m,
                dwt.as_mut_ptr(),
                1,
                cin as isize,
                true,
                dyb.as_ptr(),
                cout as isize,
                1,
                xb.as_ptr().add(shift * cin),
                1,
                cin as isize,
                1.0,
                1.0,
                false,
                false,
                false,
                gemm::Parallelism::None,
            );
        }
    }
}

/// Row `y` of one image `[C][H][W]` into `dst` as `[W][C]`.
fn channels_last_row(src: &[f32], dst: &mut [f32], c: usize, h: usize, w: usize, y: usize) {
    for ch in 0..c {
        let row = &src[(ch * h + y) * w..][..w];
        for (x, &v) in row.iter().enumerate() {
            dst[x * c + ch] = v;
        }
    }
}

fn conv_autodiff(conv: &Conv2d<AD>, x: Tensor<AD, 4>) -> Tensor<AD, 4> {
    let [n, cin, h, w] = x.dims();
    let kk = conv.kernel_size[0];
    let weight = conv.weight.val();
    let cout = weight.dims()[0];
    let dev = x.device();
    let bias = conv.bias.as_ref().map(|b| b.val()).unwrap_or_else(|| Tensor::<AD, 1>::zeros([cout], &dev));
    let has_bias = conv.bias.is_some();
    let (xa, wa, ba) = (x.into_primitive().tensor(), weight.into_primitive().tensor(), bias.into_primitive().tensor());
    let inner =
        |p: &burn::tensor::ops::FloatTensor<Flex>| Tensor::<Flex, 4>::from_primitive(TensorPrimitive::Float(p.clone()));
    let xs = HostView::of::<4>(&xa.primitive);
    let wt = host_f32(inner(&wa.primitive).permute([2, 3, 0, 1]));
    let bs =
        has_bias.then(|| host_f32(Tensor::<Flex, 1>::from_primitive(TensorPrimitive::Float(ba.primitive.clone()))));
    let dims = [n, cin, cout, h, w];
    let y = conv_kernel(&xs, &wt, bs.as_deref(), dims, kk);
    let out = flex_tensor(y, [n, cout, h, w]);
    let out = match ConvBackward
        .prepare::<burn::backend::autodiff::checkpoint::strategy::NoCheckpointing>([
            xa.node.clone(),
            wa.node.clone(),
            ba.node.clone(),
        ])
        .compute_bound()
        .stateful()
    {
        OpsKind::Tracked(prep) => prep.finish(Saved { x: Arc::new(xs), wt: Arc::new(wt), dims, kk }, out),
        OpsKind::UnTracked(prep) => prep.finish(out),
    };
    Tensor::from_primitive(TensorPrimitive::Float(out))
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::nn::PaddingConfig2d;
    use burn::nn::conv::Conv2dConfig;
    use burn::tensor::{Distribution, Tolerance};

    /// The weight gradient is the same bit for bit whatever the worker count (training runs
    /// resume exactly), for a case of many bands.
    #[test]
    fn weight_gradient_does_not_depend_on_the_worker_count() {
        let (n, cin, cout, h, w) = (2, 6, 5, 40, 300);
        let x: Vec<f32> = (0..n * cin * h * w).map(|i| ((i * 7919) % 1000) as f32 * 1e-3 - 0.5).collect();
        let dy: Vec<f32> = (0..n * cout * h * w).map(|i| ((i * 104_729) % 997) as f32 * 1e-3 - 0.5).collect();
        let on = |t: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(t).build().expect("a pool");
            pool.install(|| weight_grad(&x, &dy, [n, cin, cout, h, w], 3))
        };
        let one = on(1);
        assert!(one.iter().any(|&v| v != 0.0));
        for t in [2, 3, 5] {
            assert!(on(t) == one, "{t} workers");
        }
    }

    #[test]
    fn gradients_match_burn_conv_for_3x3_and_1x1() {
        let dev = Default::default();
        for (k, pad, bias, (n, cin, cout, h, w)) in [
            (3, 1, true, (2, 5, 7, 9, 11)),
            (3, 1, false, (1, 3, 4, 6, 1)),
            (1, 0, true, (2, 6, 3, 4, 5)),
            // Wide enough that a band is one row (`conv::band_rows`), forward and dX.
            (3, 1, true, (1, 24, 16, 4, 700)),
        ] {
            let padding = if pad == 1 { PaddingConfig2d::Explicit(1, 1, 1, 1) } else { PaddingConfig2d::Valid };
            let conv: Conv2d<AD> =
                Conv2dConfig::new([cin, cout], [k, k]).with_padding(padding).with_bias(bias).init(&dev);
            crate::nn::materialize(&conv);
            let x = Tensor::<AD, 4>::random([n, cin, h, w], Distribution::Normal(0.0, 1.0), &dev).require_grad();
            let r = Tensor::<AD, 4>::random([n, cout, h, w], Distribution::Normal(0.0, 1.0), &dev);
            let got = try_conv2d(&conv, x.clone()).expect("Autodiff<Flex> takes the host path");
            let want = conv.forward(x.clone());
            got.clone().into_data().assert_approx_eq::<f32>(&want.clone().into_data(), Tolerance::rel_abs(1e-5, 1e-5));
            let (g1, g2) = ((got * r.clone()).sum().backward(), (want * r).sum().backward());
            // dW sums n·h·w products per element: over the wide case's 2800 the partial sums
            // reach ~50 while results are ~1, so f32 summation order alone moves them by ~1e-4.
            let tol = Tolerance::rel_abs(1e-4, if n * h * w > 1000 { 1e-3 } else { 1e-4 });
            x.grad(&g1).expect("dx").into_data().assert_approx_eq::<f32>(&x.grad(&g2).unwrap().into_data(), tol);
            conv.weight
                .grad(&g1)
                .expect("dw")
                .into_data()
                .assert_approx_eq::<f32>(&conv.weight.grad(&g2).unwrap().into_data(), tol);
            if let Some(b) = &conv.bias {
                b.grad(&g1).expect("db").into_data().assert_approx_eq::<f32>(&b.grad(&g2).unwrap().into_data(), tol);
            }
        }
    }
}
