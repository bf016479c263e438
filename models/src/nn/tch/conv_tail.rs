//! `conv1x1(relu(conv3x3(x)))` (the DPT heads' `output_conv2`) as one node on the tch backends,
//! on the host tail kernels (`nn::host::conv_tail`: one pass per band of rows forward and
//! backward) for f32 CPU tensors where they run; elsewhere the input comes back and the three
//! nodes run as before.

use super::host_sdpa::elems;
use super::{AD, T, Tch, cast, host_tensor, which};
use crate::nn::host::conv_tail::{self, Tail};
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::NoCheckpointing;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::libtorch::{LibTorchDevice, TchTensor};
use burn::nn::PaddingConfig2d;
use burn::nn::conv::Conv2d;
use burn::prelude::*;
use burn::tensor::TensorPrimitive;
use burn::tensor::ops::FloatTensor;

/// The tail's sizes when `c3` is a 3×3 "same" convolution and `c1` a 1×1, both plain (stride 1,
/// no dilation or groups) with biases, `x` f32 on the CPU, and the host kernels take them.
fn tail<B: Backend>(c3: &Conv2d<B>, c1: &Conv2d<B>, x: &Tensor<B, 4>) -> Option<Tail> {
    let plain = |c: &Conv2d<B>| c.stride == [1, 1] && c.dilation == [1, 1] && c.groups == 1 && c.bias.is_some();
    let pads = matches!(
        (&c3.padding, &c1.padding),
        (PaddingConfig2d::Explicit(1, 1, 1, 1), PaddingConfig2d::Valid | PaddingConfig2d::Explicit(0, 0, 0, 0))
    );
    let cpu = matches!(cast::<B::Device, LibTorchDevice>(x.device()), Ok(LibTorchDevice::Cpu));
    let f32s =
        [x.dtype(), c3.weight.val().dtype(), c1.weight.val().dtype()].iter().all(|d| *d == burn::tensor::DType::F32);
    let ([n, cin, h, w], [mid, c3_in, 3, 3], [cout, c1_in, 1, 1]) = (x.dims(), c3.weight.dims(), c1.weight.dims())
    else {
        return None;
    };
    let t = Tail { n, cin, mid, cout, h, w };
    (plain(c3) && plain(c1) && pads && cpu && f32s && c3_in == cin && c1_in == mid && t.runs()).then_some(t)
}

/// `c1(relu(c3(x)))` on the tch backends as [`tail`] allows; the input comes back otherwise.
pub(crate) fn conv_relu_conv<B: Backend>(
    c3: &Conv2d<B>,
    c1: &Conv2d<B>,
    x: Tensor<B, 4>,
) -> Result<Tensor<B, 4>, Tensor<B, 4>> {
    let (Some(kind), Some(t)) = (which::<B>(), tail(c3, c1, &x)) else { return Err(x) };
    let bias = |c: &Conv2d<B>| c.bias.as_ref().expect("checked by `tail`").val().into_primitive().tensor();
    let ins = [x.into_primitive().tensor(), c3.weight.val().into_primitive().tensor(), bias(c3)];
    let [x, w3, b3] = ins;
    let (w2, b2) = (c1.weight.val().into_primitive().tensor(), bias(c1));
    let out: FloatTensor<B> = match kind {
        Tch::Plain => {
            let t_ = |p: FloatTensor<B>| cast::<FloatTensor<B>, TchTensor>(p).expect("B is LibTorch").tensor;
            let _guard = tch::no_grad_guard();
            let (out, _) = run(t, [&t_(x), &t_(w3), &t_(b3), &t_(w2), &t_(b2)]);
            cast(TchTensor::new(out)).expect("B is LibTorch")
        }
        Tch::Autodiff => {
            let t_ = |p: FloatTensor<B>| cast::<FloatTensor<B>, FloatTensor<AD>>(p).expect("B is AD");
            cast(node(t, [t_(x), t_(w3), t_(b3), t_(w2), t_(b2)])).expect("B is Autodiff<LibTorch>")
        }
    };
    Ok(Tensor::from_primitive(TensorPrimitive::Float(out)))
}

/// The forward on `[x, w3, b3, w2, b2]`: `(out, hid)`, the hidden activation kept for the
/// backward.
fn run(t: Tail, ins: [&tch::Tensor; 5]) -> (tch::Tensor, tch::Tensor) {
    let [x, w3, b3, w2, b2] = ins.map(|v| v.contiguous());
    let shape = |c: usize| [t.n, c, t.h, t.w].map(|v| v as i64);
    let mut hid = None;
    let out = host_tensor(&shape(t.cout), |out| {
        let fill = |hid: &mut [f32]| {
            conv_tail::forward(elems(&x), (elems(&w3), elems(&b3)), (elems(&w2), elems(&b2)), t, hid, out)
        };
        hid = Some(host_tensor(&shape(t.mid), fill));
    });
    (out, hid.expect("filled with the output"))
}

/// What the backward reads: the input and both weights (their storage handles shared with
/// burn's, so burn writes into none in place while the node lives), the hidden activation.
#[derive(Clone, Debug)]
struct Saved {
    x: TchTensor,
    hid: TchTensor,
    w3: TchTensor,
    w2: TchTensor,
    t: Tail,
}

#[derive(Debug)]
struct TailBackward;

impl Backward<T, 5> for TailBackward {
    type State = Saved;

    fn backward(self, ops: Ops<Self::State, 5>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let g = grads.consume::<T>(&ops.node).tensor;
        if ops.parents.iter().all(Option::is_none) {
            return;
        }
        let _guard = tch::no_grad_guard();
        let (s, g) = (&ops.state, g.contiguous());
        let [x, w3, w2] = [&s.x, &s.w3, &s.w2].map(|v| v.tensor.contiguous());
        let hid = &s.hid.tensor;
        let grad = |dx: Option<&mut [f32]>| {
            conv_tail::backward(elems(&x), elems(hid), (elems(&w3), elems(&w2)), elems(&g), s.t, dx)
        };
        let mut sums = None;
        let dx = ops.parents[0].is_some().then(|| host_tensor(&x.size(), |dx| sums = Some(grad(Some(dx)))));
        let [dw3, db3, dw2, db2] = sums.unwrap_or_else(|| grad(None));
        let from = |v: &[f32], like: &tch::Tensor| tch::Tensor::from_slice(v).view(like.size().as_slice());
        let d = [
            dx,
            Some(from(&dw3, &w3)),
            Some(tch::Tensor::from_slice(&db3)),
            Some(from(&dw2, &w2)),
            Some(tch::Tensor::from_slice(&db2)),
        ];
        for (parent, d) in ops.parents.iter().zip(d) {
            if let (Some(parent), Some(d)) = (parent, d) {
                grads.register::<T>(parent.id, TchTensor::new(d));
            }
        }
    }
}

fn node(t: Tail, ins: [FloatTensor<AD>; 5]) -> FloatTensor<AD> {
    let _guard = tch::no_grad_guard();
    let prims = ins.each_ref().map(|v| &v.primitive.tensor);
    let nodes = ins.each_ref().map(|v| v.node.clone());
    match TailBackward.prepare::<NoCheckpointing>(nodes).compute_bound().stateful() {
        OpsKind::Tracked(prep) => {
            let (out, hid) = run(t, prims);
            let [x, w3, w2] = [0, 1, 3].map(|i| ins[i].primitive.clone());
            prep.finish(Saved { x, hid: TchTensor::new(hid), w3, w2, t }, TchTensor::new(out))
        }
        OpsKind::UnTracked(prep) => prep.finish(TchTensor::new(run(t, prims).0)),
    }
}
