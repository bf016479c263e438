//! VGGT's per-head q/k LayerNorm followed by its 2-D RoPE, as one host op forward and backward
//! (Flex, and `Autodiff<Flex>` as one node), from the qkv projection's token layout
//! `[B, L, H·hd]` to attention's `[B, H, L, hd]`. Written out, the chain is a strided reshape
//! and copy, LayerNorm's six broadcast ops, four narrows, two negations, a concatenation and
//! two table multiplies, each walked by Flex one element at a time (mid global attention, q and
//! k: 17 ms LayerNorm + 51 ms RoPE forward, more backward).
//!
//! Per row `y` of `hd`: `x̂ = (y − μ)·ρ`, `ρ = (var(y) + ε)^(−1/2)` (biased variance),
//! `n = x̂·γ + β`; then in each half of `hd` (quarter `q = hd/4`) the rotate-half rotation
//! `o[j] = n[j]·c[j] − n[j+q]·s[j]`, `o[j+q] = n[j+q]·c[j+q] + n[j]·s[j+q]`.
//! Backward: `dn[j] = g[j]·c[j] + g[j+q]·s[j+q]`, `dn[j+q] = g[j+q]·c[j+q] − g[j]·s[j]`,
//! `dγ = Σ dn·x̂`, `dβ = Σ dn`, `dy = ρ·(dx̂ − mean(dx̂) − x̂·mean(dx̂·x̂))`, `dx̂ = dn·γ`.
//! The tables `[Bt, Ht, Lt, hd]` broadcast over `[B, H, L, hd]` (each leading size 1 or the
//! input's): row `(b mod Bt, h mod Ht, l mod Lt)`.

use super::buf::{HostView, SendPtr, back, cast, flex_tensor, host_view, threads_for};
use super::modulate::{Heads, par_groups, sum2};
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::NoCheckpointing;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::{Autodiff, Flex};
use burn::prelude::*;
use burn::tensor::{DType, TensorPrimitive};
use std::sync::Arc;

type AD = Autodiff<Flex>;

/// cos and sin tables with their leading sizes `[Bt, Ht, Lt]`.
#[derive(Clone, Debug)]
pub(crate) struct Tabs {
    pub cos: Arc<HostView>,
    pub sin: Arc<HostView>,
    pub dims: [usize; 3],
}

impl Tabs {
    fn row(&self, bi: usize, hi: usize, li: usize, hd: usize) -> (&[f32], &[f32]) {
        let [bt, ht, lt] = self.dims;
        let r = (((bi % bt) * ht + hi % ht) * lt + li % lt) * hd;
        (&self.cos[r..r + hd], &self.sin[r..r + hd])
    }
}

fn rotate(n: &[f32], c: &[f32], s: &[f32], o: &mut [f32]) {
    let q = n.len() / 4;
    for half in [0, 2 * q] {
        for j in half..half + q {
            o[j] = n[j] * c[j] - n[j + q] * s[j];
            o[j + q] = n[j + q] * c[j + q] + n[j] * s[j + q];
        }
    }
}

fn rotate_t(g: &[f32], c: &[f32], s: &[f32], dn: &mut [f32]) {
    let q = g.len() / 4;
    for half in [0, 2 * q] {
        for j in half..half + q {
            dn[j] = g[j] * c[j] + g[j + q] * s[j + q];
            dn[j + q] = g[j + q] * c[j + q] - g[j] * s[j];
        }
    }
}

/// Forward: the output `[B, H, L, hd]` and `(μ, ρ)` per `(b, h, l)`.
pub(crate) fn ln_rope2d(y: &[f32], gamma: &[f32], beta: &[f32], t: Option<&Tabs>, z: Heads, eps: f32) -> [Vec<f32>; 2] {
    let Heads { b, l, h, hd } = z;
    assert!(
        y.len() == b * l * h * hd && gamma.len() == hd && beta.len() == hd && hd.is_multiple_of(4),
        "ln_rope2d: {z:?}"
    );
    let (mut out, mut stats) = (vec![0f32; y.len()], vec![0f32; 2 * b * h * l]);
    par_groups(b * h, &mut [(&mut out, l * hd), (&mut stats, 2 * l)], |bhs, o| {
        let [out, st] = o else { unreachable!() };
        let mut n = vec![0f32; hd];
        for (k, bh) in bhs.enumerate() {
            let (bi, hi) = (bh / h, bh % h);
            for li in 0..l {
                let row = &y[((bi * l + li) * h + hi) * hd..][..hd];
                let mu = sum2(row, row, |a, _| a) / hd as f32;
                let var = sum2(row, row, |a, _| (a - mu) * (a - mu)) / hd as f32;
                let rho = 1.0 / (var + eps).sqrt();
                st[2 * (k * l + li)] = mu;
                st[2 * (k * l + li) + 1] = rho;
                for j in 0..hd {
                    n[j] = (row[j] - mu) * rho * gamma[j] + beta[j];
                }
                let dst = &mut out[(k * l + li) * hd..][..hd];
                match t {
                    Some(t) => {
                        let (c, s) = t.row(bi, hi, li, hd);
                        rotate(&n, c, s, dst);
                    }
                    None => dst.copy_from_slice(&n),
                }
            }
        }
    });
    [out, stats]
}

/// Backward: `[dy` `[B, L, H·hd]`, `dγ, dβ]` from `dout` `[B, H, L, hd]`.
pub(crate) fn ln_rope2d_grad(
    y: &[f32],
    gamma: &[f32],
    t: Option<&Tabs>,
    stats: &[f32],
    dout: &[f32],
    z: Heads,
) -> [Vec<f32>; 3] {
    let Heads { b, l, h, hd } = z;
    assert!(dout.len() == y.len() && stats.len() == 2 * b * h * l, "ln_rope2d grads: {z:?}");
    let mut dy = vec![0f32; y.len()];
    let dyp = SendPtr(dy.as_mut_ptr());
    let threads = threads_for(b * h);
    let per = (b * h).div_ceil(threads);
    // One (dγ, dβ) row pair per thread, summed after.
    let mut dgb = vec![0f32; threads * 2 * hd];
    par_groups(threads, &mut [(&mut dgb, 2 * hd)], |slots, o| {
        let acc = &mut o[0];
        let dyp = &dyp;
        let (mut dn, mut xh) = (vec![0f32; hd], vec![0f32; hd]);
        for bh in slots.start * per..(slots.end * per).min(b * h) {
            let (bi, hi) = (bh / h, bh % h);
            for li in 0..l {
                let g = &dout[(bh * l + li) * hd..][..hd];
                match t {
                    Some(t) => {
                        let (c, s) = t.row(bi, hi, li, hd);
                        rotate_t(g, c, s, &mut dn);
                    }
                    None => dn.copy_from_slice(g),
                }
                let off = ((bi * l + li) * h + hi) * hd;
                let row = &y[off..off + hd];
                let (mu, rho) = (stats[2 * (bh * l + li)], stats[2 * (bh * l + li) + 1]);
                for j in 0..hd {
                    xh[j] = (row[j] - mu) * rho;
                    acc[j] += dn[j] * xh[j];
                    acc[hd + j] += dn[j];
                    dn[j] *= gamma[j];
                }
                let m1 = sum2(&dn, &dn, |a, _| a) / hd as f32;
                let m2 = sum2(&dn, &xh, |a, x| a * x) / hd as f32;
                for j in 0..hd {
                    // SAFETY: each (b, l, h) row of dy is written by the one thread owning (b, h).
                    unsafe { *dyp.0.add(off + j) = rho * (dn[j] - m1 - xh[j] * m2) };
                }
            }
        }
    });
    let (mut dg, mut db) = (vec![0f32; hd], vec![0f32; hd]);
    for r in dgb.chunks(2 * hd) {
        for j in 0..hd {
            dg[j] += r[j];
            db[j] += r[hd + j];
        }
    }
    [dy, dg, db]
}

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
    // Tables broadcast as the written-out multiply would: each leading size 1 or y's.
    let fits = |t: &Tensor<B, 4>| {
        let [bt, ht, lt, d] = t.dims();
        d == z.hd && [(bt, b), (ht, heads), (lt, l)].iter().all(|&(a, n)| a == 1 || a == n)
    };
    let tab_ok = rope.is_none_or(|(c, s)| fits(c) && c.dims() == s.dims());
    if f32s.into_iter().any(|d| d != DType::F32) || !c.is_multiple_of(heads) || !z.hd.is_multiple_of(4) || !tab_ok {
        return Err(y);
    }
    let y = match cast::<B, Flex, 3>(y) {
        Ok(y) => {
            let t = tabs(rope.map(|(c, s)| (cast::<B, Flex, 4>(c.clone()).expect("B is Flex"), back(s.clone()))));
            let g = |p: Tensor<B, 1>| host_view(cast::<B, Flex, 1>(p).expect("B is Flex"));
            let [o, _] = ln_rope2d(&host_view(y), &g(gamma), &g(beta), t.as_ref(), z, eps);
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
        let [dy, dg, db] = ln_rope2d_grad(&s.y, &s.gamma, s.tabs.as_ref(), &s.stats, &dout, s.z);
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
    let [o, stats] = ln_rope2d(&ys, &gs, &bs, t.as_ref(), z, eps);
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
