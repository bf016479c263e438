//! Attention on the host kernels (`nn::host::attention`, `attention_bwd`: the ones Flex runs)
//! for f32 CPU tensors of the tch backends, when this process runs its linear layers on the gemm
//! crate (`linear::gemm_choice`): the kernels' GEMMs are that crate's, while libtorch's CPU
//! flash attention calls MKL's `sgemm` (~42 % of the FP32 peak on the Zen machines here).
//!
//! The kernels read libtorch's buffers in place (contiguous copies where a view is not) and
//! write the output straight into token layout `[B, N, H·Dv]`. Under autodiff the node keeps
//! q, k, v, the output and each row's log-sum-exp; the backward recomputes the probabilities
//! block by block.

use super::linear::gemm_choice;
use super::{AD, T};
use crate::nn::host::Qkv;
use crate::nn::host::attention::{Dims, forward_kernel};
use crate::nn::host::attention_bwd::backward_kernel;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::NoCheckpointing;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::libtorch::TchTensor;
use burn::prelude::*;
use burn::tensor::TensorPrimitive;
use std::sync::Arc;
use tch::{Device, Kind};

/// Scores per head below which libtorch's attention stays: on the tiny VGGT configs (19 and 57
/// tokens) the host path's copies and task spawns cost more than its GEMMs save.
const MIN_SCORES: i64 = 64 * 64;

/// Whether the host kernels take these tensors (f32 on the CPU, at least `MIN_SCORES` scores).
fn eligible(ts: &[&tch::Tensor; 3]) -> bool {
    let big = ts[0].size()[2] * ts[1].size()[2] >= MIN_SCORES;
    big && ts.iter().all(|t| t.kind() == Kind::Float && t.device() == Device::Cpu)
}

/// The elements of a contiguous f32 CPU tensor.
pub(super) fn elems(t: &tch::Tensor) -> &[f32] {
    assert!(t.is_contiguous() && t.kind() == Kind::Float, "host attention reads contiguous f32 tensors");
    // SAFETY: a contiguous f32 tensor of `numel` elements, alive as long as the borrow.
    unsafe { std::slice::from_raw_parts(t.data_ptr() as *const f32, t.numel()) }
}

fn dims(q: &tch::Tensor, k: &tch::Tensor, v: &tch::Tensor) -> Dims {
    let (s, m, dv) = (q.size(), k.size()[2], v.size()[3]);
    let u = |x: i64| x as usize;
    Dims { b: u(s[0]), h: u(s[1]), n: u(s[2]), m: u(m), d: u(s[3]), dv: u(dv) }
}

fn tensor(v: Vec<f32>, shape: [usize; 4]) -> tch::Tensor {
    tch::Tensor::from_slice(&v).view(shape.map(|x| x as i64))
}

/// `LibTorch` without autodiff: `Ok(out)` `[B, N, H·Dv]` when the gemm crate was chosen and the
/// tensors are f32 on the CPU, or the inputs back.
pub(crate) fn plain(q: Tensor<T, 4>, k: Tensor<T, 4>, v: Tensor<T, 4>) -> Result<Tensor<T, 3>, Qkv<T>> {
    if !gemm_choice().crate_gemm {
        return Err((q, k, v));
    }
    plain_on_host(q, k, v)
}

/// [`plain`] whichever GEMM the linears use.
pub(crate) fn plain_on_host(q: Tensor<T, 4>, k: Tensor<T, 4>, v: Tensor<T, 4>) -> Result<Tensor<T, 3>, Qkv<T>> {
    let (qp, kp, vp) = (q.into_primitive().tensor(), k.into_primitive().tensor(), v.into_primitive().tensor());
    if !eligible(&[&qp.tensor, &kp.tensor, &vp.tensor]) {
        let t = |p: TchTensor| Tensor::from_primitive(TensorPrimitive::Float(p));
        return Err((t(qp), t(kp), t(vp)));
    }
    let (q, k, v) = (qp.tensor.contiguous(), kp.tensor.contiguous(), vp.tensor.contiguous());
    let z = dims(&q, &k, &v);
    let o = forward_kernel(elems(&q), elems(&k), elems(&v), z, None);
    let o = tch::Tensor::from_slice(&o).view([z.b as i64, z.n as i64, (z.h * z.dv) as i64]);
    Ok(Tensor::from_primitive(TensorPrimitive::Float(TchTensor::new(o))))
}

/// What the backward needs: contiguous q, k, v, the output and the row statistics.
#[derive(Clone, Debug)]
struct Saved {
    z: Dims,
    qkv: [TchTensor; 3],
    o: TchTensor,
    lse: Arc<Vec<f32>>,
}

#[derive(Debug)]
struct HostSdpaBackward;

impl Backward<T, 3> for HostSdpaBackward {
    type State = Saved;

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let d_o = grads.consume::<T>(&ops.node).tensor.contiguous();
        let Saved { z, qkv: [q, k, v], o, lse } = ops.state;
        let (q, k, v, o) = (&q.tensor, &k.tensor, &v.tensor, &o.tensor);
        let (dq, dk, dv) = backward_kernel(elems(q), elems(k), elems(v), elems(o), elems(&d_o), &lse, z);
        let [pq, pk, pv] = ops.parents;
        for (parent, g, len, w) in [(pq, dq, z.n, z.d), (pk, dk, z.m, z.d), (pv, dv, z.m, z.dv)] {
            if let Some(node) = parent {
                grads.register::<T>(node.id, TchTensor::new(tensor(g, [z.b, z.h, len, w])));
            }
        }
    }
}

/// `Autodiff<LibTorch>`: `Ok(out)` `[B, N, H·Dv]` as one node with the host backward, as
/// [`plain`], or the inputs back.
pub(crate) fn autodiff(q: Tensor<AD, 4>, k: Tensor<AD, 4>, v: Tensor<AD, 4>) -> Result<Tensor<AD, 3>, Qkv<AD>> {
    if !gemm_choice().crate_gemm {
        return Err((q, k, v));
    }
    autodiff_on_host(q, k, v)
}

/// [`autodiff`] whichever GEMM the linears use.
pub(crate) fn autodiff_on_host(q: Tensor<AD, 4>, k: Tensor<AD, 4>, v: Tensor<AD, 4>) -> Result<Tensor<AD, 3>, Qkv<AD>> {
    let (qa, ka, va) = (q.into_primitive().tensor(), k.into_primitive().tensor(), v.into_primitive().tensor());
    if !eligible(&[&qa.primitive.tensor, &ka.primitive.tensor, &va.primitive.tensor]) {
        let t = |p| Tensor::from_primitive(TensorPrimitive::Float(p));
        return Err((t(qa), t(ka), t(va)));
    }
    // Contiguous aliases keep burn's storage handle (so burn writes nothing into them in place
    // while the node lives); copies get their own.
    let c = |p: &TchTensor| TchTensor::from_existing(p.tensor.contiguous(), p.storage.clone());
    let qkv = [c(&qa.primitive), c(&ka.primitive), c(&va.primitive)];
    let z = dims(&qkv[0].tensor, &qkv[1].tensor, &qkv[2].tensor);
    let run = |lse: Option<&mut [f32]>| {
        let o = forward_kernel(elems(&qkv[0].tensor), elems(&qkv[1].tensor), elems(&qkv[2].tensor), z, lse);
        TchTensor::new(tch::Tensor::from_slice(&o).view([z.b as i64, z.n as i64, (z.h * z.dv) as i64]))
    };
    let nodes = [qa.node.clone(), ka.node.clone(), va.node.clone()];
    let out = match HostSdpaBackward.prepare::<NoCheckpointing>(nodes).compute_bound().stateful() {
        OpsKind::Tracked(prep) => {
            let mut lse = vec![0f32; z.b * z.h * z.n];
            let o = run(Some(&mut lse));
            let value = o.clone();
            prep.finish(Saved { z, qkv, o, lse: Arc::new(lse) }, value)
        }
        OpsKind::UnTracked(prep) => prep.finish(run(None)),
    };
    Ok(Tensor::from_primitive(TensorPrimitive::Float(out)))
}
