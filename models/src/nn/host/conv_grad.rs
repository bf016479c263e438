//! 3×3 (padding 1) / 1×1 stride-1 convolution with its own backward for `Autodiff<Flex>`.
//! Flex's conv backward costs ~2.1 s for the DPT head's 32→32 conv at 3 × 294×518 against
//! 0.25 s forward. Here both gradients reuse the per-tap GEMM scheme of `conv.rs`:
//! `dX` is the same convolution of `dY` with the kernel flipped and its channels swapped
//! (stride 1, "same" padding), and `dW_t = Σ_pixels dY · X_pad(shifted by tap t)ᵀ`, one GEMM per
//! tap and image; `db = Σ dY`.

use super::buf::{HostView, flex_tensor, host_f32};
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
            let db: Vec<f32> = (0..cout)
                .map(|co| (0..n).map(|i| dy[(i * cout + co) * hw..][..hw].iter().sum::<f32>()).sum())
                .collect();
            grads.register::<Flex>(node.id, flex_tensor(db, [cout]));
        }
    }
}

/// `dW` per tap `[k·k][Cout][Cin]`; taps in parallel, each over every image.
fn weight_grad(x: &[f32], dy: &[f32], [n, cin, cout, h, w]: [usize; 5], kk: usize) -> Vec<f32> {
    let p = kk / 2;
    let (hp, wp) = (h + 2 * p, w + 2 * p);
    let plane = hp * wp;
    let taps = kk * kk;
    // Padded inputs [N][Cin][Hp·Wp] and dY on the padded-width grid [N][Cout][H·Wp] (zeros in
    // the padding columns, so those pixels contribute nothing).
    let mut xp = vec![0f32; n * cin * plane];
    let mut dyg = vec![0f32; n * cout * h * wp];
    for i in 0..n {
        for c in 0..cin {
            for y in 0..h {
                xp[(i * cin + c) * plane + (y + p) * wp + p..][..w]
                    .copy_from_slice(&x[((i * cin + c) * h + y) * w..][..w]);
            }
        }
        for c in 0..cout {
            for y in 0..h {
                dyg[(i * cout + c) * h * wp + y * wp..][..w].copy_from_slice(&dy[((i * cout + c) * h + y) * w..][..w]);
            }
        }
    }
    let mut dw = vec![0f32; taps * cout * cin];
    let m = (h - 1) * wp + w;
    let threads = rayon::current_num_threads().min(taps);
    let per = taps.div_ceil(threads);
    rayon::scope(|s| {
        for (ti, chunk) in dw.chunks_mut(per * cout * cin).enumerate() {
            let (xp, dyg) = (&xp, &dyg);
            s.spawn(move |_| {
                for (j, dwt) in chunk.chunks_mut(cout * cin).enumerate() {
                    let t = ti * per + j;
                    let (dy_, dx_) = (t / kk, t % kk);
                    for i in 0..n {
                        // dW_t[Cout, Cin] (+)= dY[Cout, m] · X_pad_shifted[m, Cin]
                        // SAFETY: the views stay inside `dyg` and `xp` (see conv.rs).
                        unsafe {
                            gemm::gemm(
                                cout,
                                cin,
                                m,
                                dwt.as_mut_ptr(),
                                1,
                                cin as isize,
                                i > 0,
                                dyg.as_ptr().add(i * cout * h * wp),
                                1,
                                (h * wp) as isize,
                                xp.as_ptr().add(i * cin * plane + dy_ * wp + dx_),
                                plane as isize,
                                1,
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
            });
        }
    });
    dw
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
