//! `ln_rope2d` against the written-out chain (burn's LayerNorm on the head view, then
//! `rope2d::apply_rope2d`), forward on Flex and forward + backward on `Autodiff<Flex>`.

use crate::nn::rope2d::{apply_rope2d, rope2d_tables};
use burn::backend::{Autodiff, Flex};
use burn::module::Param;
use burn::nn::{LayerNorm, LayerNormConfig};
use burn::prelude::*;
use burn::tensor::{Distribution, Tolerance};

type AD = Autodiff<Flex>;

fn ln<B: Backend>(hd: usize, dev: &B::Device) -> LayerNorm<B> {
    let mut ln = LayerNormConfig::new(hd).with_epsilon(1e-5).init::<B>(dev);
    ln.gamma = Param::from_tensor(Tensor::random([hd], Distribution::Normal(1.0, 0.3), dev));
    ln.beta = Some(Param::from_tensor(Tensor::random([hd], Distribution::Normal(0.0, 0.3), dev)));
    ln
}

/// The chain as `Attention::forward_rope` writes it without the kernel.
fn reference<B: Backend>(
    y: Tensor<B, 3>,
    heads: usize,
    ln: &LayerNorm<B>,
    rope: Option<&(Tensor<B, 4>, Tensor<B, 4>)>,
) -> Tensor<B, 4> {
    let [b, l, c] = y.dims();
    let q = y.reshape([b, l, heads, c / heads]).swap_dims(1, 2);
    // burn's own LayerNorm (`fast::layer_norm` would run the host kernel under test).
    let q = ln.forward(q);
    match rope {
        Some((cos, sin)) => apply_rope2d(q, cos, sin),
        None => q,
    }
}

/// Aggregator-like tables: positions of a 3×4 patch grid after one special token, repeated
/// over `frames`, then either repeated over the heads or left at one head row.
fn tables<B: Backend>(
    b: usize,
    frames: usize,
    heads: usize,
    hd: usize,
    per_head: bool,
    dev: &B::Device,
) -> (Tensor<B, 4>, Tensor<B, 4>) {
    let mut pos = vec![(0, 0)];
    pos.extend((0..3).flat_map(|y| (0..4).map(move |x| (y + 1, x + 1))));
    let pos: Vec<(usize, usize)> = (0..frames).flat_map(|_| pos.clone()).collect();
    let (c, s) = rope2d_tables::<B>(&vec![pos; b], hd, 100.0, dev);
    if per_head { (c.repeat_dim(1, heads), s.repeat_dim(1, heads)) } else { (c, s) }
}

#[test]
fn ln_rope2d_forward_matches_the_written_out_chain_on_flex() {
    let dev = Default::default();
    let (b, frames, heads, hd) = (2, 3, 3, 8);
    let l = frames * 13;
    for (per_head, with_rope) in [(true, true), (false, true), (false, false)] {
        let ln = ln::<Flex>(hd, &dev);
        let y = Tensor::<Flex, 3>::random([b, l, heads * hd], Distribution::Normal(0.5, 2.0), &dev);
        let rope = with_rope.then(|| tables::<Flex>(b, frames, heads, hd, per_head, &dev));
        let got =
            super::ln_rope2d(y.clone(), heads, &ln, 1e-5, rope.as_ref().map(|(c, s)| (c, s))).expect("Flex applies");
        assert_eq!(got.dims(), [b, heads, l, hd]);
        let want = reference(y, heads, &ln, rope.as_ref());
        got.into_data().assert_approx_eq::<f32>(&want.into_data(), Tolerance::rel_abs(1e-4, 1e-5));
    }
}

#[test]
fn ln_rope2d_gradients_match_burns_autodiff() {
    let dev = Default::default();
    // Small shapes run on the calling thread, the second (> 2¹⁵ outputs) on the pool.
    for (b, frames, heads, hd) in [(2, 2, 2, 16), (2, 5, 4, 64)] {
        let l = frames * 13;
        let ln = ln::<AD>(hd, &dev);
        // A strided input, as the q slice of a qkv projection is.
        let qkv = Tensor::<AD, 3>::random([b, l, 3 * heads * hd], Distribution::Normal(0.0, 1.5), &dev).require_grad();
        let y = || qkv.clone().narrow(2, heads * hd, heads * hd);
        let rope = tables::<AD>(b, frames, heads, hd, true, &dev);
        let w = Tensor::<AD, 4>::random([b, heads, l, hd], Distribution::Normal(0.0, 1.0), &dev);
        let got = super::ln_rope2d(y(), heads, &ln, 1e-5, Some((&rope.0, &rope.1))).expect("Autodiff<Flex> applies");
        let want = reference(y(), heads, &ln, Some(&rope));
        got.clone().into_data().assert_approx_eq::<f32>(&want.clone().into_data(), Tolerance::rel_abs(1e-4, 1e-5));
        let (g1, g2) = ((got * w.clone()).sum().backward(), (want * w).sum().backward());
        let tol = Tolerance::rel_abs(1e-4, 1e-4);
        let grad = |t: &Tensor<AD, 3>, g| t.grad(g).expect("grad").into_data();
        grad(&qkv, &g1).assert_approx_eq::<f32>(&grad(&qkv, &g2), tol);
        let gp = |p: &Tensor<AD, 1>, g| p.grad(g).expect("param grad").into_data();
        gp(&ln.gamma.val(), &g1).assert_approx_eq::<f32>(&gp(&ln.gamma.val(), &g2), tol);
        let beta = ln.beta.as_ref().expect("bias").val();
        gp(&beta, &g1).assert_approx_eq::<f32>(&gp(&beta, &g2), tol);
    }
}

#[test]
fn ln_rope2d_hands_back_what_it_does_not_cover() {
    let dev = Default::default();
    let y = Tensor::<Flex, 3>::zeros([1, 4, 12], &dev);
    // hd = 6 is not a multiple of 4.
    assert!(super::ln_rope2d(y.clone(), 2, &ln::<Flex>(6, &dev), 1e-5, None).is_err());
    let no_bias = LayerNormConfig::new(8).with_bias(false).init::<Flex>(&dev);
    assert!(super::ln_rope2d(Tensor::<Flex, 3>::zeros([1, 4, 16], &dev), 2, &no_bias, 1e-5, None).is_err());
    assert!(super::ln_rope2d(Tensor::<Flex, 3>::zeros([1, 4, 16], &dev), 2, &ln::<Flex>(8, &dev), 1e-5, None).is_ok());
    // Tables of 3 tokens do not broadcast over 4.
    let (c, s) = (Tensor::<Flex, 4>::ones([1, 1, 3, 8], &dev), Tensor::<Flex, 4>::zeros([1, 1, 3, 8], &dev));
    let y = Tensor::<Flex, 3>::zeros([1, 4, 16], &dev);
    assert!(super::ln_rope2d(y, 2, &ln::<Flex>(8, &dev), 1e-5, Some((&c, &s))).is_err());
}
