//! VGGT's LayerNorms on the host kernels (`nn::host::ln_rope2d`, the ones Flex runs) for f32 CPU
//! tensors of the tch backends: the LayerNorm over the last axis and the q/k LayerNorm followed
//! by the 2-D RoPE, one pass over the rows forward and one backward, reading libtorch's buffers
//! in place. As `Graph` nodes each of them cost one run of libtorch's autograd engine (a
//! `[16, 64]` LayerNorm forward+backward took 36 µs, PyTorch's 20); under autodiff this node's
//! backward is the kernel itself.
//!
//! Elsewhere (CUDA tensors, other dtypes, `hd` not a multiple of 4, tables that do not
//! broadcast, more than [`HOST_MAX_FLOATS`] outputs) the inputs come back and `ops` runs the
//! `Graph` path.

use super::host_sdpa::elems;
use super::{AD, T, Tch, cast, which};
use crate::nn::host::ln_rope2d::{Tabs, ln_rope2d, ln_rope2d_grad, tables_fit};
use crate::nn::host::rows::Heads;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::NoCheckpointing;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::libtorch::TchTensor;
use burn::prelude::*;
use burn::tensor::TensorPrimitive;
use burn::tensor::ops::FloatTensor;
use std::sync::Arc;
use tch::{Device, Kind};

type Tab = Tabs<Vec<f32>>;

/// Outputs of more floats than this stay on the `Graph` path. There the engine's run is small
/// beside the arithmetic, and this path's copies (tables, outputs) cost memory: on the mid VGGT
/// (`[2346, 384]` LayerNorms) forward+backward took 5.2–5.4 s against 4.97 and peaked 330 MB
/// higher. The tiny configs' `[63, 64]` and the tiny recon step's `[591, 64]` run here.
const HOST_MAX_FLOATS: usize = 1 << 18;

/// What one call normalises: `z` (rows `(b, l, h)` of `hd`), the output shape, `eps`, tables.
struct Job {
    z: Heads,
    out: Vec<i64>,
    eps: f32,
    tabs: Option<Tab>,
}

fn on_host(t: &tch::Tensor) -> bool {
    t.kind() == Kind::Float && t.device() == Device::Cpu
}

/// `p` as tokens of its last axis: an alias and its token stride when the last axis is
/// contiguous and the tokens lie one stride apart (a q or k slice of the qkv projection reads in
/// place), else a contiguous copy. The alias keeps burn's storage handle, so burn writes nothing
/// into the buffer in place while a node holds it.
fn tokens(p: &TchTensor) -> (TchTensor, usize) {
    let (size, stride) = (p.tensor.size(), p.tensor.stride());
    let d = size.len();
    let rows_ok = d >= 2 && (0..d - 2).all(|i| size[i] == 1 || stride[i] == size[i + 1] * stride[i + 1]);
    if rows_ok && stride[d - 1] == 1 && stride[d - 2] >= size[d - 1] {
        let s = stride[d - 2] as usize;
        (TchTensor::from_existing(p.tensor.shallow_clone(), p.storage.clone()), s)
    } else {
        (TchTensor::from_existing(p.tensor.contiguous(), p.storage.clone()), size[d - 1] as usize)
    }
}

/// The `(tokens − 1)·ys + c` elements from the first of `t` (f32, on the CPU, laid out as
/// [`tokens`] found), `z` giving the tokens and `c`.
fn span(t: &tch::Tensor, z: Heads, ys: usize) -> &[f32] {
    let (n, c) = (z.b * z.l, z.h * z.hd);
    assert!(n > 0 && t.kind() == Kind::Float, "host LayerNorm reads f32 tokens");
    // SAFETY: `t` is a live f32 CPU tensor whose n tokens of c elements lie `ys` apart from its
    // data pointer (checked by `tokens`), all inside its storage, alive as long as the borrow.
    unsafe { std::slice::from_raw_parts(t.data_ptr() as *const f32, (n - 1) * ys + c) }
}

/// LayerNorm over the last axis of `x` `[rows, C]` (weight `gamma`, bias `beta` `[C]`).
pub(crate) fn layer_norm<B: Backend>(
    x: Tensor<B, 2>,
    gamma: Tensor<B, 1>,
    beta: Tensor<B, 1>,
    eps: f32,
) -> Result<Tensor<B, 2>, Tensor<B, 2>> {
    let [rows, c] = x.dims();
    let job = Job { z: Heads { b: rows, l: 1, h: 1, hd: c }, out: vec![rows as i64, c as i64], eps, tabs: None };
    run(x, gamma, beta, job)
}

/// VGGT's q/k path: `y` `[B, L, heads·hd]` → heads `[B, heads, L, hd]`, LayerNorm over `hd`,
/// then the 2-D RoPE with tables `[Bt, Ht, Lt, hd]` (each leading size 1 or `y`'s).
pub(crate) fn ln_rope2d_host<B: Backend>(
    y: Tensor<B, 3>,
    heads: usize,
    gamma: Tensor<B, 1>,
    beta: Tensor<B, 1>,
    eps: f32,
    rope: Option<(&Tensor<B, 4>, &Tensor<B, 4>)>,
) -> Result<Tensor<B, 4>, Tensor<B, 3>> {
    let [b, l, c] = y.dims();
    let hd = c / heads;
    let big = b * l * c > HOST_MAX_FLOATS;
    let z = Heads { b, l, h: heads, hd };
    if big || !c.is_multiple_of(heads) || rope.is_some_and(|(c, s)| !tables_fit(c.dims(), s.dims(), z)) {
        return Err(y);
    }
    let tabs = match rope {
        Some((c, s)) => match (host_copy(c.clone()), host_copy(s.clone())) {
            (Some(cv), Some(sv)) => {
                let [bt, ht, lt, _] = c.dims();
                Some(Tabs { cos: Arc::new(cv), sin: Arc::new(sv), dims: [bt, ht, lt] })
            }
            _ => return Err(y),
        },
        None => None,
    };
    let out = [b, heads, l, hd].map(|v| v as i64).to_vec();
    run(y, gamma, beta, Job { z, out, eps, tabs })
}

/// The elements of a table on a tch backend, when it is f32 on the CPU.
fn host_copy<B: Backend>(t: Tensor<B, 4>) -> Option<Vec<f32>> {
    let p = t.into_primitive().tensor();
    let t = match which::<B>()? {
        Tch::Plain => cast::<FloatTensor<B>, TchTensor>(p).ok()?.tensor,
        Tch::Autodiff => cast::<FloatTensor<B>, FloatTensor<AD>>(p).ok()?.primitive.tensor,
    };
    on_host(&t).then(|| elems(&t.contiguous()).to_vec())
}

fn run<B: Backend, const DI: usize, const DO: usize>(
    y: Tensor<B, DI>,
    gamma: Tensor<B, 1>,
    beta: Tensor<B, 1>,
    job: Job,
) -> Result<Tensor<B, DO>, Tensor<B, DI>> {
    let Some(kind) = which::<B>() else { return Err(y) };
    let Heads { b, l, h, hd } = job.z;
    if !hd.is_multiple_of(4) || hd == 0 || b * l == 0 || b * l * h * hd > HOST_MAX_FLOATS {
        return Err(y);
    }
    let (yp, gp, bp) = (y.into_primitive().tensor(), gamma.into_primitive().tensor(), beta.into_primitive().tensor());
    let back = |p: FloatTensor<B>| Tensor::from_primitive(TensorPrimitive::Float(p));
    let out: FloatTensor<B> = match kind {
        Tch::Plain => {
            let p = |t: FloatTensor<B>| cast::<FloatTensor<B>, TchTensor>(t).expect("B is LibTorch");
            let (y, g, b) = (p(yp), p(gp), p(bp));
            if ![&y, &g, &b].iter().all(|t| on_host(&t.tensor)) {
                return Err(back(cast(y).expect("B is LibTorch")));
            }
            let (y, ys) = tokens(&y);
            let (g, b) = (g.tensor.contiguous(), b.tensor.contiguous());
            let [o, _] =
                ln_rope2d(span(&y.tensor, job.z, ys), elems(&g), elems(&b), job.tabs.as_ref(), job.z, job.eps, ys);
            cast(TchTensor::new(tch::Tensor::from_slice(&o).view(job.out.as_slice()))).expect("B is LibTorch")
        }
        Tch::Autodiff => {
            let p = |t: FloatTensor<B>| cast::<FloatTensor<B>, FloatTensor<AD>>(t).expect("B is AD");
            let (y, g, b) = (p(yp), p(gp), p(bp));
            if ![&y, &g, &b].iter().all(|t| on_host(&t.primitive.tensor)) {
                return Err(back(cast(y).expect("B is AD")));
            }
            cast(node(y, g, b, job)).expect("B is Autodiff<LibTorch>")
        }
    };
    Ok(Tensor::from_primitive(TensorPrimitive::Float(out)))
}

/// What the backward needs: y (its tokens `ys` apart), γ, the row statistics and the tables.
#[derive(Clone, Debug)]
struct Saved {
    z: Heads,
    y: TchTensor,
    ys: usize,
    y_shape: Vec<i64>,
    gamma: Arc<Vec<f32>>,
    tabs: Option<Tab>,
    stats: Arc<Vec<f32>>,
}

#[derive(Debug)]
struct HostLnBackward;

impl Backward<T, 3> for HostLnBackward {
    type State = Saved;

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _: &mut Checkpointer) {
        let dout = grads.consume::<T>(&ops.node).tensor.contiguous();
        let s = ops.state;
        let y = span(&s.y.tensor, s.z, s.ys);
        let [dy, dg, db] = ln_rope2d_grad(y, &s.gamma, s.tabs.as_ref(), &s.stats, elems(&dout), s.z, s.ys);
        let hd = s.z.hd as i64;
        let [py, pg, pb] = ops.parents;
        for (parent, g, shape) in [(py, dy, s.y_shape.clone()), (pg, dg, vec![hd]), (pb, db, vec![hd])] {
            if let Some(n) = parent {
                grads.register::<T>(n.id, TchTensor::new(tch::Tensor::from_slice(&g).view(shape.as_slice())));
            }
        }
    }
}

fn node(y: FloatTensor<AD>, g: FloatTensor<AD>, b: FloatTensor<AD>, job: Job) -> FloatTensor<AD> {
    let (yt, ys) = tokens(&y.primitive);
    let (gs, bs) = (g.primitive.tensor.contiguous(), b.primitive.tensor.contiguous());
    let ye = span(&yt.tensor, job.z, ys);
    let [o, stats] = ln_rope2d(ye, elems(&gs), elems(&bs), job.tabs.as_ref(), job.z, job.eps, ys);
    let out = TchTensor::new(tch::Tensor::from_slice(&o).view(job.out.as_slice()));
    let parents = [y.node.clone(), g.node.clone(), b.node.clone()];
    match HostLnBackward.prepare::<NoCheckpointing>(parents).compute_bound().stateful() {
        OpsKind::Tracked(prep) => {
            let y_shape = y.primitive.tensor.size();
            let gamma = Arc::new(elems(&gs).to_vec());
            let (z, tabs, stats) = (job.z, job.tabs, Arc::new(stats));
            prep.finish(Saved { z, y: yt, ys, y_shape, gamma, tabs, stats }, out)
        }
        OpsKind::UnTracked(prep) => prep.finish(out),
    }
}
