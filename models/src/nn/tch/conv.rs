//! 2-D convolutions on the tch backends: libtorch's `conv2d` / `conv_transpose2d` forward, and
//! under autodiff one node whose backward is ATen's `convolution_backward` (the kernel behind
//! PyTorch's `ConvolutionBackward0`), called through `csrc/tch_conv.cpp` because the `tch` crate
//! does not bind it.
//!
//! A `graph::Graph` node reached the same kernel through libtorch's autograd engine: per call an
//! engine run, the root product `⟨out, g⟩` and its backward (a pass over the output), and a copy
//! of a non-contiguous `g` for the root's reshape. On the tiny recon step (~50 convolutions in
//! the two DPT heads) that was ~15 % of the backward outside the kernel itself.
//!
//! f32 CPU convolutions with few input channels (3×3, padding 1, at most 32 input channels;
//! 1×1 with at most 64 outputs; stride 1, no dilation or groups) run on the host kernels
//! (`nn::host::conv_cols`), forward and backward. Against oneDNN's in PyTorch 2.9 (2 threads,
//! 3 images): 8→32 channels 3×3 at 168×224, forward 2.4 ms against 5.9, backward 8.2 against
//! 13.3; 32→3 1×1 there 0.23 / 0.54 against 1.6 / 5.1; 32→32 3×3 at 147×259 10.1 / 21.5 against
//! 11.9 / 28.2. With 48 or 64 input channels oneDNN was faster (64→64 at 74×130: 6.3 / 13.6
//! against 8.3 / 15.4), so those stay on libtorch.

use super::host_sdpa::elems;
use super::{AD, T, Tch, cast, host_tensor, which};
use crate::nn::host::conv_cols::{self, Geo};
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::NoCheckpointing;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::libtorch::TchTensor;
use burn::prelude::*;
use burn::tensor::TensorPrimitive;
use burn::tensor::ops::FloatTensor;
use std::ffi::{CStr, c_char, c_int};
use torch_sys::C_tensor;

unsafe extern "C" {
    fn r2e2r_convolution_backward(
        grad: *const C_tensor,
        input: *const C_tensor,
        weight: *const C_tensor,
        bias_len: i64,
        stride: *const i64,
        padding: *const i64,
        dilation: *const i64,
        transposed: c_int,
        output_padding: *const i64,
        groups: i64,
        mask: *const c_int,
        out: *mut *mut C_tensor,
        err: *mut c_char,
        err_len: usize,
    ) -> c_int;
}

/// A convolution's hyper-parameters, in libtorch's terms (`padding` symmetric per axis).
#[derive(Clone, Debug)]
pub(crate) struct Spec {
    pub stride: [i64; 2],
    pub padding: [i64; 2],
    pub dilation: [i64; 2],
    pub groups: i64,
    /// `Some(output_padding)` for a transposed convolution.
    pub transposed: Option<[i64; 2]>,
    /// A ReLU after the convolution (in the same node).
    pub relu: bool,
}

impl Spec {
    /// The host kernels' sizes for this convolution of `x` by `w` (and `b`), when they run it.
    fn host(&self, x: &tch::Tensor, w: &tch::Tensor, b: Option<&tch::Tensor>) -> Option<Geo> {
        let cpu = |t: &tch::Tensor| t.kind() == tch::Kind::Float && t.device() == tch::Device::Cpu;
        let plain = self.stride == [1, 1] && self.dilation == [1, 1] && self.groups == 1 && self.transposed.is_none();
        if !(plain && cpu(x) && cpu(w) && b.is_none_or(cpu)) {
            return None;
        }
        let (&[n, cin, h, wd], &[cout, wc, kh, kw]) = (x.size().as_slice(), w.size().as_slice()) else {
            return None;
        };
        let fits = match kh {
            1 => cout <= 64,
            3 => cin <= 32,
            _ => false,
        };
        let ok = fits && kh == kw && wc == cin && self.padding == [kh / 2; 2] && n * h * wd * cout > 0;
        let u = |v: i64| v as usize;
        ok.then(|| Geo { n: u(n), cin: u(cin), cout: u(cout), h: u(h), w: u(wd), k: u(kh) })
    }

    fn forward(&self, x: &tch::Tensor, w: &tch::Tensor, b: Option<&tch::Tensor>) -> tch::Tensor {
        if let Some(g) = self.host(x, w, b) {
            let (x, w, b) = (x.contiguous(), w.contiguous(), b.map(|b| b.contiguous()));
            let shape = [g.n, g.cout, g.h, g.w].map(|v| v as i64);
            let b = b.as_ref().map(elems);
            return host_tensor(&shape, |y| conv_cols::forward(elems(&x), elems(&w), b, g, self.relu, y));
        }
        let (s, p, d, g) = (self.stride, self.padding, self.dilation, self.groups);
        let y = match self.transposed {
            None => x.conv2d(w, b, s, p, d, g),
            Some(op) => x.conv_transpose2d(w, b, s, p, op, g, d),
        };
        if self.relu { y.relu() } else { y }
    }
}

/// The gradients `[dx, dw, db]` that `mask` asks for: on the host kernels where the forward ran
/// there, else from ATen's `convolution_backward`.
fn gradients(g: &tch::Tensor, saved: &Saved, mask: [bool; 3]) -> Result<[Option<tch::Tensor>; 3], String> {
    // Through the ReLU first: the gradient where the output is positive.
    let masked = saved.relu_out.as_ref().map(|out| out.tensor.threshold_backward(g, 0.0));
    let g = masked.as_ref().unwrap_or(g);
    let Some(geo) = saved.host else { return convolution_backward(g, saved, mask) };
    let (g, x, w) = (g.contiguous(), saved.x.tensor.contiguous(), saved.w.tensor.contiguous());
    let dx = mask[0].then(|| host_tensor(&x.size(), |dx| conv_cols::input_grad(elems(&w), elems(&g), geo, dx)));
    let (mut dw, mut db) = (None, None);
    if mask[1] || mask[2] {
        let (w_grad, b_grad) = conv_cols::weight_grad(elems(&x), elems(&g), geo);
        dw = mask[1].then(|| tch::Tensor::from_slice(&w_grad).view(w.size().as_slice()));
        db = mask[2].then(|| tch::Tensor::from_slice(&b_grad));
    }
    Ok([dx, dw, db])
}

/// The gradients `[dx, dw, db]` that `mask` asks for, from ATen's `convolution_backward`.
fn convolution_backward(g: &tch::Tensor, saved: &Saved, mask: [bool; 3]) -> Result<[Option<tch::Tensor>; 3], String> {
    let s = &saved.spec;
    let out_pad = s.transposed.unwrap_or([0, 0]);
    let m = mask.map(c_int::from);
    let mut out = [std::ptr::null_mut(); 3];
    let mut err = [0 as c_char; 1024];
    // SAFETY: the three tensor pointers are live tch handles (`at::Tensor*`) for the call; each
    // array has the length the C side reads (2 or 3); `err` is `err.len()` bytes and comes back
    // NUL-terminated (snprintf); each non-null `out[i]` is a fresh heap `at::Tensor`, which
    // `Tensor::from_ptr` takes over (tch frees it).
    let rc = unsafe {
        r2e2r_convolution_backward(
            g.as_ptr(),
            saved.x.tensor.as_ptr(),
            saved.w.tensor.as_ptr(),
            saved.bias_len,
            s.stride.as_ptr(),
            s.padding.as_ptr(),
            s.dilation.as_ptr(),
            c_int::from(s.transposed.is_some()),
            out_pad.as_ptr(),
            s.groups,
            m.as_ptr(),
            out.as_mut_ptr(),
            err.as_mut_ptr(),
            err.len(),
        )
    };
    if rc != 0 {
        // SAFETY: written by snprintf on the C side, NUL-terminated within `err`.
        return Err(unsafe { CStr::from_ptr(err.as_ptr()) }.to_string_lossy().into_owned());
    }
    // SAFETY: see above; a null entry is a gradient the mask did not ask for.
    Ok(out.map(|p| (!p.is_null()).then(|| unsafe { tch::Tensor::from_ptr(p) })))
}

/// The convolution of `x` `[N, C, H, W]` by `w` (and bias `b`) as `spec` says, on the tch
/// backends; the inputs come back on others.
pub(crate) fn conv<B: Backend>(
    x: Tensor<B, 4>,
    w: Tensor<B, 4>,
    b: Option<Tensor<B, 1>>,
    spec: Spec,
) -> Result<Tensor<B, 4>, Tensor<B, 4>> {
    let Some(kind) = which::<B>() else { return Err(x) };
    let prim = |t: Tensor<B, 4>| t.into_primitive().tensor();
    let (x, w, b) = (prim(x), prim(w), b.map(|b| b.into_primitive().tensor()));
    let out: FloatTensor<B> = match kind {
        Tch::Plain => {
            let t = |p: FloatTensor<B>| cast::<FloatTensor<B>, TchTensor>(p).expect("B is LibTorch").tensor;
            let _guard = tch::no_grad_guard();
            let (x, w, b) = (t(x), t(w), b.map(t));
            cast(TchTensor::new(spec.forward(&x, &w, b.as_ref()))).expect("B is LibTorch")
        }
        Tch::Autodiff => {
            let t = |p: FloatTensor<B>| cast::<FloatTensor<B>, FloatTensor<AD>>(p).expect("B is AD");
            cast(conv_ad(t(x), t(w), b.map(t), spec)).expect("B is Autodiff<LibTorch>")
        }
    };
    Ok(Tensor::from_primitive(TensorPrimitive::Float(out)))
}

/// What the backward reads: the input and the weight (their storage handles shared with burn's,
/// so burn writes into neither in place while the node lives), the bias' length (0: none), and
/// the host kernels' sizes where the forward ran on them, and the output when a ReLU followed
/// (sharing its storage handle with burn's value, as the inputs do).
#[derive(Clone, Debug)]
struct Saved {
    x: TchTensor,
    w: TchTensor,
    bias_len: i64,
    spec: Spec,
    host: Option<Geo>,
    relu_out: Option<TchTensor>,
}

#[derive(Debug)]
struct ConvBackward;

impl<const N: usize> Backward<T, N> for ConvBackward {
    type State = Saved;

    fn backward(self, ops: Ops<Self::State, N>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let g = grads.consume::<T>(&ops.node).tensor;
        let mask: [bool; 3] = std::array::from_fn(|i| i < N && ops.parents[i].is_some());
        if !mask.contains(&true) {
            return;
        }
        let _guard = tch::no_grad_guard();
        let d = gradients(&g, &ops.state, mask).unwrap_or_else(|e| {
            let (x, w) = (ops.state.x.tensor.size(), ops.state.w.tensor.size());
            panic!("libtorch convolution_backward (input {x:?}, weight {w:?}, gradient {:?}): {e}", g.size())
        });
        for (parent, d) in ops.parents.iter().zip(d) {
            if let (Some(parent), Some(d)) = (parent, d) {
                grads.register::<T>(parent.id, TchTensor::new(d));
            }
        }
    }
}

fn conv_ad(x: FloatTensor<AD>, w: FloatTensor<AD>, b: Option<FloatTensor<AD>>, spec: Spec) -> FloatTensor<AD> {
    match b {
        Some(b) => node([x, w, b], spec),
        None => node([x, w], spec),
    }
}

fn node<const N: usize>(ins: [FloatTensor<AD>; N], spec: Spec) -> FloatTensor<AD> {
    let _guard = tch::no_grad_guard();
    let run = |ins: &[FloatTensor<AD>; N]| {
        let b = ins.get(2).map(|b| &b.primitive.tensor);
        TchTensor::new(spec.forward(&ins[0].primitive.tensor, &ins[1].primitive.tensor, b))
    };
    let nodes = ins.each_ref().map(|t| t.node.clone());
    match ConvBackward.prepare::<NoCheckpointing>(nodes).compute_bound().stateful() {
        OpsKind::Tracked(prep) => {
            let out = run(&ins);
            let bias_len = ins.get(2).map_or(0, |b| b.primitive.tensor.numel() as i64);
            let [x, w] = [0, 1].map(|i| ins[i].primitive.clone());
            let host = spec.host(&x.tensor, &w.tensor, ins.get(2).map(|b| &b.primitive.tensor));
            let relu_out = spec.relu.then(|| out.clone());
            prep.finish(Saved { x, w, bias_len, spec, host, relu_out }, out)
        }
        OpsKind::UnTracked(prep) => prep.finish(run(&ins)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Which convolutions the host kernels take: few input channels at 3×3, few outputs at 1×1,
    /// stride 1, f32; the others (and a bias of another dtype) stay on libtorch.
    #[test]
    fn the_host_kernels_take_the_few_channel_convolutions() {
        let f = (tch::Kind::Float, tch::Device::Cpu);
        let t = |s: &[i64]| tch::Tensor::zeros(s, f);
        let spec = |k: i64| Spec {
            stride: [1, 1],
            padding: [k / 2; 2],
            dilation: [1, 1],
            groups: 1,
            transposed: None,
            relu: false,
        };
        let x = t(&[2, 32, 5, 6]);
        let g = spec(3).host(&x, &t(&[8, 32, 3, 3]), Some(&t(&[8]))).expect("32 → 8, 3×3");
        assert_eq!(g, Geo { n: 2, cin: 32, cout: 8, h: 5, w: 6, k: 3 });
        assert!(spec(3).host(&t(&[2, 33, 5, 6]), &t(&[8, 33, 3, 3]), None).is_none(), "33 inputs");
        assert!(spec(1).host(&x, &t(&[64, 32, 1, 1]), None).is_some(), "1×1 to 64");
        assert!(spec(1).host(&x, &t(&[65, 32, 1, 1]), None).is_none(), "1×1 to 65");
        let strided = Spec { stride: [2, 2], ..spec(3) };
        assert!(strided.host(&x, &t(&[8, 32, 3, 3]), None).is_none(), "stride 2");
        let half = t(&[8]).to_kind(tch::Kind::Half);
        assert!(spec(3).host(&x, &t(&[8, 32, 3, 3]), Some(&half)).is_none(), "an f16 bias");
        assert!(Spec { padding: [0, 0], ..spec(3) }.host(&x, &t(&[8, 32, 3, 3]), None).is_none(), "no padding");
    }

    /// libtorch's error comes back as text (no abort across the C++ boundary).
    #[test]
    fn a_gradient_of_the_wrong_shape_is_an_error_naming_it() {
        let x = tch::Tensor::ones([1, 3, 5, 5], (tch::Kind::Float, tch::Device::Cpu));
        let w = tch::Tensor::ones([4, 3, 3, 3], (tch::Kind::Float, tch::Device::Cpu));
        let spec = Spec { stride: [1, 1], padding: [1, 1], dilation: [1, 1], groups: 1, transposed: None, relu: false };
        let saved = Saved { x: TchTensor::new(x), w: TchTensor::new(w), bias_len: 4, spec, host: None, relu_out: None };
        let right = tch::Tensor::ones([1, 4, 5, 5], (tch::Kind::Float, tch::Device::Cpu));
        let [dx, dw, db] = convolution_backward(&right, &saved, [true, true, true]).expect("shapes agree");
        assert_eq!(dx.expect("dx").size(), [1, 3, 5, 5]);
        assert_eq!(dw.expect("dw").size(), [4, 3, 3, 3]);
        assert_eq!(db.expect("db").double_value(&[0]), 25.0);
        let [dx, dw, db] = convolution_backward(&right, &saved, [false, true, false]).expect("mask");
        assert!(dx.is_none() && dw.is_some() && db.is_none());
        let wrong = tch::Tensor::ones([1, 7, 5, 5], (tch::Kind::Float, tch::Device::Cpu));
        let e = convolution_backward(&wrong, &saved, [true, true, true]).expect_err("7 channels against 4");
        assert!(e.contains('7') || e.to_lowercase().contains("size"), "message: {e}");
    }
}
