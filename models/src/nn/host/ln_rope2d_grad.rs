//! The Flex op and `Autodiff<Flex>` node of VGGT's q/k LayerNorm + 2-D RoPE (the kernels are
//! in `ln_rope2d`, shared with the tch backends' host path).

use super::buf::{HostView, back, cast, flex_tensor, host_view};
use super::ln_rope2d::{ln_rope2d, ln_rope2d_grad, tables_fit};
use super::rows::Heads;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::NoCheckpointing;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::{Autodiff, Flex};
use burn::prelude::*;
use burn::tensor::{DType, TensorPrimitive};
use std::sync::Arc;

type AD = Autodiff<Flex>;
type Tabs = super::ln_rope2d::Tabs<HostView>;

fn tabs<T: Backend>(rope: Option<(Tensor<T, 4>, Tensor<T, 4>)>) -> Option<Tabs> {
    rope.map(|(c, s)| {
        let [bt, ht, lt, _] = c.dims();
        Tabs { cos: Arc::new(host_view(c)), sin: Arc::new(host_view(s)), dims: [bt, ht, lt] }
    })
}

type Rope<'a, B> = Option<(&'a Tensor<B, 4>, &'a Tensor<B, 4>)>;

/// `LN(y)` per head (weight `gamma`, bias `beta` `[hd]`) then the 2-D RoPE, for `y`
/// `[B, L, heads·hd]`; hands `y` back unless `B` is Flex or `Autodiff<Flex>` and all is f32.
pub(crate) fn ln_rope2d_op<B: Backend>(
    y: Tensor<B, 3>,
    heads: usize,
    gamma: Tensor<B, 1>,
    beta: Tensor<B, 1>,
    eps: f32,
    rope: Rope<B>,
) -> Result<Tensor<B, 4>, Tensor<B, 3>> {
    let f32s = [y.dtype(), gamma.dtype(), beta.dtype()]
        .into_iter()
        .chain(rope.iter().flat_map(|(c, s)| [c.dtype(), s.dtype()]));
    let [b, l, c] = y.dims();
    let z = Heads { b, l, h: heads, hd: c / heads };
    let tab_ok = rope.is_none_or(|(c, s)| tables_fit(c.dims(), s.dims(), z));
    if f32s.into_iter().any(|d| d != DType::F32) || !c.is_multiple_of(heads) || !z.hd.is_multiple_of(4) || !tab_ok {
        return Err(y);
    }
    let y = match cast::<B, Flex, 3>(y) {
        Ok(y) => {
            let t = tabs(rope.map(|(c, s)| (cast::<B, Flex, 4>(c.clone()).expect("B is Flex"), back(s.clone()))));
            let g = |p: Tensor<B, 1>| host_view(cast::<B, Flex, 1>(p).expect("B is Flex"));
            let [o, _] = ln_rope2d(&host_view(y), &g(gamma), &g(beta), t.as_ref(), z, eps, z.h * z.hd);
            return Ok(back(Tensor::<Flex, 4>::from_primitive(TensorPrimitive::Float(flex_tensor(
                o,
                [b, heads, l, z.hd],
            )))));
        }
        Err(y) => y,
    };
    match cast::<B, AD, 3>(y) {
        Ok(y) => {
            let inner = |t: &Tensor<B, 4>| cast::<B, AD, 4>(t.clone()).expect("B is AD").inner();
            let t = tabs(rope.map(|(c, s)| (inner(c), inner(s))));
            let ad = |p: Tensor<B, 1>| cast::<B, AD, 1>(p).expect("B is AD");
            Ok(back(ln_rope2d_ad(y, ad(gamma), ad(beta), t, z, eps)))
        }
        Err(y) => Err(y),
    }
}

#[derive(Debug)]
struct LnRopeBackward;

#[derive(Clone, Debug)]
struct LnRopeState {
    z: Heads,
    y: Arc<HostView>,
    gamma: Arc<HostView>,
    tabs: Option<Tabs>,
    stats: Arc<Vec<f32>>,
}

impl Backward<Flex, 3> for LnRopeBackward {
    type State = LnRopeState;

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _: &mut Checkpointer) {
        let dout = HostView::of::<4>(&grads.consume::<Flex>(&ops.node));
        let s = ops.state;
        let Heads { b, l, h, hd } = s.z;
        let [dy, dg, db] = ln_rope2d_grad(&s.y, &s.gamma, s.tabs.as_ref(), &s.stats, &dout, s.z, h * hd);
        let [py, pg, pb] = ops.parents;
        if let Some(n) = py {
            grads.register::<Flex>(n.id, flex_tensor(dy, [b, l, h * hd]));
        }
        if let Some(n) = pg {
            grads.register::<Flex>(n.id, flex_tensor(dg, [hd]));
        }
        if let Some(n) = pb {
            grads.register::<Flex>(n.id, flex_tensor(db, [hd]));
        }
    }
}

fn ln_rope2d_ad(
    y: Tensor<AD, 3>,
    gamma: Tensor<AD, 1>,
    beta: Tensor<AD, 1>,
    t: Option<Tabs>,
    z: Heads,
    eps: f32,
) -> Tensor<AD, 4> {
    let (ya, ga, ba) = (y.into_primitive().tensor(), gamma.into_primitive().tensor(), beta.into_primitive().tensor());
    let (ys, gs, bs) =
        (HostView::of::<3>(&ya.primitive), HostView::of::<1>(&ga.primitive), HostView::of::<1>(&ba.primitive));
    let [o, stats] = ln_rope2d(&ys, &gs, &bs, t.as_ref(), z, eps, z.h * z.hd);
    let out = flex_tensor(o, [z.b, z.h, z.l, z.hd]);
    let parents = [ya.node.clone(), ga.node.clone(), ba.node.clone()];
    let out = match LnRopeBackward.prepare::<NoCheckpointing>(parents).compute_bound().stateful() {
        OpsKind::Tracked(prep) => {
            let state = LnRopeState { z, y: Arc::new(ys), gamma: Arc::new(gs), tabs: t, stats: Arc::new(stats) };
            prep.finish(state, out)
        }
        OpsKind::UnTracked(prep) => prep.finish(out),
    };
    Tensor::from_primitive(TensorPrimitive::Float(out))
}
