//! The DiT's fused elementwise ops (`modulate`) on Flex, and on `Autodiff<Flex>` as single
//! nodes with the host backward: burn's autodiff would record each broadcast multiply, add,
//! mean and square root of these chains as its own node, and flex walks their broadcast and
//! strided operands element by element (`perf`: 22 % of a DiT step in `StridedIter::next`).
//! Each entry point hands its inputs back unless `B` is one of the two and every input is f32.

use super::buf::{HostView, back, cast, flex_tensor, host_view};
use super::modulate::{self as k, Groups, Heads, Rope};
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::NoCheckpointing;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::{Autodiff, Flex};
use burn::prelude::*;
use burn::tensor::ops::FloatTensor;
use burn::tensor::{DType, TensorPrimitive};
use std::sync::Arc;

type AD = Autodiff<Flex>;

fn host<const D: usize>(p: &FloatTensor<Flex>) -> HostView {
    HostView::of::<D>(p)
}

fn flex<const D: usize>(v: Vec<f32>, shape: [usize; D]) -> Tensor<Flex, D> {
    Tensor::from_primitive(TensorPrimitive::Float(flex_tensor(v, shape)))
}

fn all_f32(d: &[DType]) -> bool {
    d.iter().all(|d| *d == DType::F32)
}

/// `LN(x)·(1 + scale[g]) + shift[g]` for `x` `[G, R, D]`, `shift`/`scale` `[G, D]`.
pub(crate) fn ada_norm<B: Backend>(
    x: Tensor<B, 3>,
    shift: Tensor<B, 2>,
    scale: Tensor<B, 2>,
    eps: f32,
) -> Result<Tensor<B, 3>, super::Modulated<B>> {
    if !all_f32(&[x.dtype(), shift.dtype(), scale.dtype()]) {
        return Err((x, shift, scale));
    }
    let x = match cast::<B, Flex, 3>(x) {
        Ok(x) => {
            let [g, r, d] = x.dims();
            let (y, _) = k::ada_norm(
                &host_view(x),
                &host_view(cast::<B, Flex, 2>(shift).expect("B is Flex")),
                &host_view(cast::<B, Flex, 2>(scale).expect("B is Flex")),
                Groups { g, r, d },
                eps,
            );
            return Ok(back(flex(y, [g, r, d])));
        }
        Err(x) => x,
    };
    match cast::<B, AD, 3>(x) {
        Ok(x) => Ok(back(ada_norm_ad(
            x,
            cast::<B, AD, 2>(shift).expect("B is AD"),
            cast::<B, AD, 2>(scale).expect("B is AD"),
            eps,
        ))),
        Err(x) => Err((x, shift, scale)),
    }
}

#[derive(Debug)]
struct AdaNormBackward;

#[derive(Clone, Debug)]
struct AdaNormState {
    z: Groups,
    x: Arc<HostView>,
    scale: Arc<HostView>,
    stats: Arc<Vec<f32>>,
}

impl Backward<Flex, 3> for AdaNormBackward {
    type State = AdaNormState;

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _: &mut Checkpointer) {
        let dy = host::<3>(&grads.consume::<Flex>(&ops.node));
        let s = ops.state;
        let Groups { g, r, d } = s.z;
        let [dx, dsh, dsc] = k::ada_norm_grad(&s.x, &s.scale, &s.stats, &dy, s.z);
        let [px, psh, psc] = ops.parents;
        if let Some(n) = px {
            grads.register::<Flex>(n.id, flex_tensor(dx, [g, r, d]));
        }
        for (p, v) in [(psh, dsh), (psc, dsc)] {
            if let Some(n) = p {
                grads.register::<Flex>(n.id, flex_tensor(v, [g, d]));
            }
        }
    }
}

fn ada_norm_ad(x: Tensor<AD, 3>, shift: Tensor<AD, 2>, scale: Tensor<AD, 2>, eps: f32) -> Tensor<AD, 3> {
    let [g, r, d] = x.dims();
    let z = Groups { g, r, d };
    let (xa, sha, sca) =
        (x.into_primitive().tensor(), shift.into_primitive().tensor(), scale.into_primitive().tensor());
    let (xs, shs, scs) = (host::<3>(&xa.primitive), host::<2>(&sha.primitive), host::<2>(&sca.primitive));
    let (y, stats) = k::ada_norm(&xs, &shs, &scs, z, eps);
    let out = flex_tensor(y, [g, r, d]);
    let out = match AdaNormBackward
        .prepare::<NoCheckpointing>([xa.node.clone(), sha.node.clone(), sca.node.clone()])
        .compute_bound()
        .stateful()
    {
        OpsKind::Tracked(prep) => {
            prep.finish(AdaNormState { z, x: Arc::new(xs), scale: Arc::new(scs), stats: Arc::new(stats) }, out)
        }
        OpsKind::UnTracked(prep) => prep.finish(out),
    };
    Tensor::from_primitive(TensorPrimitive::Float(out))
}

/// `x + gate[g]·f` for `x`, `f` `[G, R, D]`, `gate` `[G, D]`.
pub(crate) fn gated_add<B: Backend>(
    x: Tensor<B, 3>,
    gate: Tensor<B, 2>,
    f: Tensor<B, 3>,
) -> Result<Tensor<B, 3>, super::Gated<B>> {
    if !all_f32(&[x.dtype(), gate.dtype(), f.dtype()]) {
        return Err((x, gate, f));
    }
    let x = match cast::<B, Flex, 3>(x) {
        Ok(x) => {
            let [g, r, d] = x.dims();
            let y = k::gated_add(
                &host_view(x),
                &host_view(cast::<B, Flex, 2>(gate).expect("B is Flex")),
                &host_view(cast::<B, Flex, 3>(f).expect("B is Flex")),
                Groups { g, r, d },
            );
            return Ok(back(flex(y, [g, r, d])));
        }
        Err(x) => x,
    };
    match cast::<B, AD, 3>(x) {
        Ok(x) => {
            Ok(back(gated_add_ad(x, cast::<B, AD, 2>(gate).expect("B is AD"), cast::<B, AD, 3>(f).expect("B is AD"))))
        }
        Err(x) => Err((x, gate, f)),
    }
}

#[derive(Debug)]
struct GatedBackward;

#[derive(Clone, Debug)]
struct GatedState {
    z: Groups,
    gate: Arc<HostView>,
    f: Arc<HostView>,
}

impl Backward<Flex, 3> for GatedBackward {
    type State = GatedState;

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _: &mut Checkpointer) {
        let grad = grads.consume::<Flex>(&ops.node);
        let s = ops.state;
        let Groups { g, r, d } = s.z;
        let [px, pg, pf] = ops.parents;
        if pg.is_some() || pf.is_some() {
            let [df, dgate] = k::gated_add_grad(&s.gate, &s.f, &host::<3>(&grad), s.z);
            if let Some(n) = pf {
                grads.register::<Flex>(n.id, flex_tensor(df, [g, r, d]));
            }
            if let Some(n) = pg {
                grads.register::<Flex>(n.id, flex_tensor(dgate, [g, d]));
            }
        }
        if let Some(n) = px {
            grads.register::<Flex>(n.id, grad);
        }
    }
}

fn gated_add_ad(x: Tensor<AD, 3>, gate: Tensor<AD, 2>, f: Tensor<AD, 3>) -> Tensor<AD, 3> {
    let [g, r, d] = x.dims();
    let z = Groups { g, r, d };
    let (xa, ga, fa) = (x.into_primitive().tensor(), gate.into_primitive().tensor(), f.into_primitive().tensor());
    let (gs, fs) = (host::<2>(&ga.primitive), host::<3>(&fa.primitive));
    let out = flex_tensor(k::gated_add(&host::<3>(&xa.primitive), &gs, &fs, z), [g, r, d]);
    let out = match GatedBackward
        .prepare::<NoCheckpointing>([xa.node.clone(), ga.node.clone(), fa.node.clone()])
        .compute_bound()
        .stateful()
    {
        OpsKind::Tracked(prep) => prep.finish(GatedState { z, gate: Arc::new(gs), f: Arc::new(fs) }, out),
        OpsKind::UnTracked(prep) => prep.finish(out),
    };
    Tensor::from_primitive(TensorPrimitive::Float(out))
}

/// RoPE tables `(cos, sin)` `[P, hd]` as host buffers.
pub(crate) type Tables = Option<(Arc<HostView>, Arc<HostView>)>;

fn tables<B: Backend>(rope: Option<(&Tensor<B, 2>, &Tensor<B, 2>)>) -> Tables {
    rope.map(|(c, s)| (Arc::new(host_view(c.clone())), Arc::new(host_view(s.clone()))))
}

fn as_rope(t: &Tables) -> Option<Rope<'_>> {
    t.as_ref().map(|(c, s)| Rope { cos: c, sin: s })
}

/// Per-head RMS norm (weight `w` `[hd]`) and RoPE (`rope` `[P, hd]`, row `l mod P`) of `y`
/// `[B, L, H·hd]`, giving `[B, H, L, hd]`.
pub(crate) fn qk_norm_rope<B: Backend>(
    y: Tensor<B, 3>,
    heads: usize,
    w: Tensor<B, 1>,
    rope: Option<(&Tensor<B, 2>, &Tensor<B, 2>)>,
    eps: f32,
) -> Result<Tensor<B, 4>, (Tensor<B, 3>, Tensor<B, 1>)> {
    let rope_f32 = rope.is_none_or(|(c, s)| all_f32(&[c.dtype(), s.dtype()]));
    if !all_f32(&[y.dtype(), w.dtype()]) || !rope_f32 {
        return Err((y, w));
    }
    let [b, l, c] = y.dims();
    let z = Heads { b, l, h: heads, hd: c / heads };
    let y = match cast::<B, Flex, 3>(y) {
        Ok(y) => {
            let t = tables(rope);
            let (o, _) = k::qk_norm_rope(
                &host_view(y),
                &host_view(cast::<B, Flex, 1>(w).expect("B is Flex")),
                as_rope(&t),
                z,
                eps,
            );
            return Ok(back(flex(o, [b, heads, l, z.hd])));
        }
        Err(y) => y,
    };
    match cast::<B, AD, 3>(y) {
        Ok(y) => Ok(back(qk_ad(y, cast::<B, AD, 1>(w).expect("B is AD"), tables(rope), z, eps))),
        Err(y) => Err((y, w)),
    }
}

#[derive(Debug)]
struct QkBackward;

#[derive(Clone, Debug)]
struct QkState {
    z: Heads,
    y: Arc<HostView>,
    w: Arc<HostView>,
    rope: Tables,
    rho: Arc<Vec<f32>>,
}

impl Backward<Flex, 2> for QkBackward {
    type State = QkState;

    fn backward(self, ops: Ops<Self::State, 2>, grads: &mut Gradients, _: &mut Checkpointer) {
        let dout = host::<4>(&grads.consume::<Flex>(&ops.node));
        let s = ops.state;
        let Heads { b, l, h, hd } = s.z;
        let (dy, dw) = k::qk_norm_rope_grad(&s.y, &s.w, as_rope(&s.rope), &s.rho, &dout, s.z);
        let [py, pw] = ops.parents;
        if let Some(n) = py {
            grads.register::<Flex>(n.id, flex_tensor(dy, [b, l, h * hd]));
        }
        if let Some(n) = pw {
            grads.register::<Flex>(n.id, flex_tensor(dw, [hd]));
        }
    }
}

fn qk_ad(y: Tensor<AD, 3>, w: Tensor<AD, 1>, rope: Tables, z: Heads, eps: f32) -> Tensor<AD, 4> {
    let (ya, wa) = (y.into_primitive().tensor(), w.into_primitive().tensor());
    let (ys, ws) = (host::<3>(&ya.primitive), host::<1>(&wa.primitive));
    let (o, rho) = k::qk_norm_rope(&ys, &ws, as_rope(&rope), z, eps);
    let out = flex_tensor(o, [z.b, z.h, z.l, z.hd]);
    let out = match QkBackward.prepare::<NoCheckpointing>([ya.node.clone(), wa.node.clone()]).compute_bound().stateful()
    {
        OpsKind::Tracked(prep) => {
            prep.finish(QkState { z, y: Arc::new(ys), w: Arc::new(ws), rope, rho: Arc::new(rho) }, out)
        }
        OpsKind::UnTracked(prep) => prep.finish(out),
    };
    Tensor::from_primitive(TensorPrimitive::Float(out))
}
