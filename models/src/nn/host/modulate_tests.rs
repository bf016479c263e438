//! Tests of `modulate_grad`: each fused op against the burn ops it replaces, values and
//! gradients of every input, on `Autodiff<Flex>` (and the Flex forward bit for bit).

use super::modulate_grad::{ada_norm, gated_add, qk_norm_rope};
use burn::backend::{Autodiff, Flex};
use burn::prelude::*;
use burn::tensor::{TensorData, Tolerance};

type AD = Autodiff<Flex>;

fn data<const D: usize>(shape: [usize; D], seed: u64) -> TensorData {
    let n = shape.iter().product::<usize>();
    let mut s = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    let v: Vec<f32> = (0..n)
        .map(|_| {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((s >> 40) as f32 / (1u64 << 24) as f32) * 4.0 - 2.0
        })
        .collect();
    TensorData::new(v, shape)
}

fn leaf<const D: usize>(shape: [usize; D], seed: u64) -> Tensor<AD, D> {
    Tensor::from_data(data(shape, seed), &Default::default()).require_grad()
}

fn close<const D: usize>(a: Tensor<AD, D>, b: Tensor<AD, D>, tol: f32) {
    a.into_data().assert_approx_eq::<f32>(&b.into_data(), Tolerance::rel_abs(tol, tol));
}

fn grad<const D: usize>(
    t: &Tensor<AD, D>,
    g: &<AD as burn::tensor::backend::AutodiffBackend>::Gradients,
) -> Tensor<Flex, D> {
    t.grad(g).expect("a gradient")
}

fn same_grads<const D: usize>(
    a: &Tensor<AD, D>,
    ga: &<AD as burn::tensor::backend::AutodiffBackend>::Gradients,
    gb: &<AD as burn::tensor::backend::AutodiffBackend>::Gradients,
) {
    grad(a, ga).into_data().assert_approx_eq::<f32>(&grad(a, gb).into_data(), Tolerance::rel_abs(1e-4, 1e-5));
}

fn layer_norm(x: Tensor<AD, 3>) -> Tensor<AD, 3> {
    let c = x.clone() - x.mean_dim(2);
    let var = c.clone().powi_scalar(2).mean_dim(2);
    c / var.add_scalar(1e-6).sqrt()
}

#[test]
fn ada_norm_and_gated_add_match_burn_ops_and_their_gradients() {
    // Small shapes run on the calling thread, the second (2¹⁵ outputs) on the pool.
    for (g, r, d) in [(5, 7, 20), (8, 64, 64)] {
        let (x, sh, sc) = (leaf([g, r, d], 1), leaf([g, d], 2), leaf([g, d], 3));
        let w = leaf([g, r, d], 4);
        let fused = ada_norm(x.clone(), sh.clone(), sc.clone(), 1e-6).expect("the host op");
        let plain = layer_norm(x.clone()) * (sc.clone().unsqueeze_dim(1) + 1.0) + sh.clone().unsqueeze_dim(1);
        close(fused.clone(), plain.clone(), 1e-5);
        // On Flex itself the same kernel, without a node.
        let xf = Tensor::<Flex, 3>::from_data(data([g, r, d], 1), &Default::default());
        let (shf, scf) = (sh.clone().inner(), sc.clone().inner());
        let yf = ada_norm(xf, shf, scf, 1e-6).expect("the host op");
        yf.into_data().assert_approx_eq::<f32>(&fused.clone().inner().into_data(), Tolerance::rel_abs(0.0, 0.0));
        let ga = (fused * w.clone()).sum().backward();
        let plain = layer_norm(x.clone()) * (sc.clone().unsqueeze_dim(1) + 1.0) + sh.clone().unsqueeze_dim(1);
        let gb = (plain * w.clone()).sum().backward();
        same_grads(&x, &ga, &gb);
        same_grads(&sh, &ga, &gb);
        same_grads(&sc, &ga, &gb);

        let (gate, f) = (leaf([g, d], 5), leaf([g, r, d], 6));
        let fused = gated_add(x.clone(), gate.clone(), f.clone()).expect("the host op");
        let plain = x.clone() + gate.clone().unsqueeze_dim(1) * f.clone();
        close(fused.clone(), plain.clone(), 1e-6);
        // Each graph built just before its backward (a graph sharing leaves with one already
        // backpropagated loses their gradients in burn 0.21).
        let ga = (fused * w.clone()).sum().backward();
        let plain = x.clone() + gate.clone().unsqueeze_dim(1) * f.clone();
        let gb = (plain * w).sum().backward();
        same_grads(&x, &ga, &gb);
        same_grads(&gate, &ga, &gb);
        same_grads(&f, &ga, &gb);
    }
}

fn rotate_half(x: Tensor<AD, 4>) -> Tensor<AD, 4> {
    let d = x.dims()[3];
    let (a, b) = (x.clone().narrow(3, 0, d / 2), x.narrow(3, d / 2, d / 2));
    Tensor::cat(vec![b.neg(), a], 3)
}

#[test]
fn qk_norm_rope_matches_burn_ops_and_their_gradients() {
    // Two views of 6 tokens concatenated: the tables repeat every 6 tokens.
    for (b, l, h, hd, p) in [(2, 12, 3, 8, 6), (2, 96, 4, 48, 48)] {
        let (y, w) = (leaf([b, l, h * hd], 7), leaf([hd], 8));
        let (cos, sin) = (leaf([p, hd], 9).detach(), leaf([p, hd], 10).detach());
        let out = leaf([b, h, l, hd], 11);
        for rope in [Some((&cos, &sin)), None] {
            let fused = qk_norm_rope(y.clone(), h, w.clone(), rope, 1e-5).expect("the host op");
            let yh = y.clone().reshape([b, l, h, hd]);
            let rms = yh.clone().powi_scalar(2).mean_dim(3).add_scalar(1e-5).sqrt();
            let n = (yh / rms * w.clone().reshape([1, 1, 1, hd])).swap_dims(1, 2);
            let plain = match rope {
                Some((c, s)) => {
                    let tile = |t: &Tensor<AD, 2>| t.clone().repeat_dim(0, l / p).reshape([1, 1, l, hd]);
                    n.clone() * tile(c) + rotate_half(n) * tile(s)
                }
                None => n,
            };
            close(fused.clone(), plain.clone(), 1e-5);
            let ga = (fused * out.clone()).sum().backward();
            let gb = (plain * out.clone()).sum().backward();
            same_grads(&y, &ga, &gb);
            same_grads(&w, &ga, &gb);
        }
    }
}
