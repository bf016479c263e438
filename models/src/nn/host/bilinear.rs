//! Bilinear resize of `[N, C, H, W]` evaluated directly (`bilinear_kernel`: two taps per axis,
//! planes in parallel) on Flex, and as one node with its own backward (the adjoint: each
//! output's gradient scattered back onto its four sources) on `Autodiff<Flex>`. The portable form,
//! `Ry · X · Rxᵀ` as two dense matmuls (`nn::resize`), spends 10–20× the FLOPs on zeros
//! (Flex, [3, 32, 168, 296] → 294×518: 137 ms as matmuls), and under autodiff its backward is
//! two more pairs of them; the DPT heads resize ten times per forward.

use super::bilinear_kernel::{Plan, resize_into, resize_t_into};
use super::buf::{HostView, flex_tensor};
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::NoCheckpointing;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::{Autodiff, Flex};
use burn::prelude::*;
use burn::tensor::TensorPrimitive;

type AD = Autodiff<Flex>;
fn resize(src: &[f32], p: &Plan) -> Vec<f32> {
    let mut out = vec![0f32; p.planes * p.oh * p.ow];
    resize_into(src, p, &mut out);
    out
}

fn resize_t(dy: &[f32], p: &Plan) -> Vec<f32> {
    let mut dx = vec![0f32; p.planes * p.h * p.w];
    resize_t_into(dy, p, &mut dx);
    dx
}

/// Flex without autodiff, f32 (checked by the dispatch in `super`).
pub(crate) fn host_bilinear<B: Backend>(x: Tensor<B, 4>, oh: usize, ow: usize, align_corners: bool) -> Tensor<B, 4> {
    let dims = x.dims();
    let dev = x.device();
    let p = Plan::new(dims, oh, ow, align_corners);
    let out = resize(&super::buf::host_view(x), &p);
    Tensor::from_data(burn::tensor::TensorData::new(out, [dims[0], dims[1], oh, ow]), (&dev, burn::tensor::DType::F32))
}

#[derive(Debug)]
struct BilinearBackward;

impl Backward<Flex, 1> for BilinearBackward {
    type State = (Plan, [usize; 4]);

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let grad = grads.consume::<Flex>(&ops.node);
        let [parent] = ops.parents;
        let Some(node) = parent else { return };
        let (p, in_dims) = ops.state;
        let dy = HostView::of::<4>(&grad);
        grads.register::<Flex>(node.id, flex_tensor(resize_t(&dy, &p), in_dims));
    }
}

/// `Some(resize)` when `B` is `Autodiff<Flex>` (f32, checked by the dispatch); else `x` back.
pub(crate) fn try_bilinear<B: Backend>(
    x: Tensor<B, 4>,
    oh: usize,
    ow: usize,
    align_corners: bool,
) -> Result<Tensor<B, 4>, Tensor<B, 4>> {
    let x = super::buf::cast::<B, AD, 4>(x)?;
    let dims = x.dims();
    let p = Plan::new(dims, oh, ow, align_corners);
    let xa = x.into_primitive().tensor();
    let out = flex_tensor(resize(&HostView::of::<4>(&xa.primitive), &p), [dims[0], dims[1], oh, ow]);
    let out = match BilinearBackward.prepare::<NoCheckpointing>([xa.node.clone()]).compute_bound().stateful() {
        OpsKind::Tracked(prep) => prep.finish((p, dims), out),
        OpsKind::UnTracked(prep) => prep.finish(out),
    };
    Ok(super::buf::back::<AD, B, 4>(Tensor::from_primitive(TensorPrimitive::Float(out))))
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::{Distribution, Tolerance};

    /// Values and input gradients against the dense-matmul form, which burn's autodiff
    /// differentiates itself, for up- and downscaling in both corner modes.
    #[test]
    fn matches_the_matmul_form_and_its_gradient() {
        let dev = Default::default();
        for ac in [true, false] {
            for (oh, ow) in [(11, 9), (3, 4), (5, 7)] {
                let x0 = Tensor::<Flex, 4>::random([2, 3, 5, 7], Distribution::Normal(0.0, 1.0), &dev);
                let w = Tensor::<AD, 4>::random([2, 3, oh, ow], Distribution::Normal(0.0, 1.0), &dev);
                let run = |host: bool| {
                    let x = Tensor::<AD, 4>::from_data(x0.clone().into_data(), &dev).require_grad();
                    let y = if host {
                        try_bilinear(x.clone(), oh, ow, ac).expect("Autodiff<Flex>")
                    } else {
                        crate::nn::resize::bilinear_matmul(x.clone(), oh, ow, ac)
                    };
                    let g = (y.clone() * w.clone()).sum().backward();
                    (y.into_data(), x.grad(&g).expect("x has a gradient").into_data())
                };
                let ((y, gx), (ye, gxe)) = (run(true), run(false));
                let tol = Tolerance::rel_abs(1e-5, 1e-5);
                y.assert_approx_eq::<f32>(&ye, tol);
                gx.assert_approx_eq::<f32>(&gxe, tol);
            }
        }
    }
}
