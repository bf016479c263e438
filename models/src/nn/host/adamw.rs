//! One AdamW update of a parameter in one pass over its elements (the trainers' `optim::AdamW`
//! writes it as eleven tensor ops, each a pass and, on tch, a libtorch call: ~250 parameters
//! made the tiny recon step's optimizer ~2 500 calls). The same f32 operations in the same order
//! as that op chain, so the result matches it. Backend-free; Flex and tch run it on f32 CPU
//! tensors (`super::adamw`).

#[cfg(any(feature = "flex", feature = "tch"))]
use super::rows::par_groups;
use burn::prelude::*;

/// The step's constants, each the f32 the op chain multiplies or adds by.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdamStep {
    /// Gradient scale (clipping).
    pub clip: f32,
    /// `β₁` and `1 − β₁`, `β₂` and `1 − β₂`.
    pub b1: f32,
    pub one_b1: f32,
    pub b2: f32,
    pub one_b2: f32,
    /// `√(1 − β₂ᵗ)`, `ε`, `lr / (1 − β₁ᵗ)` and `1 − lr·λ`.
    pub sqrt_bc2: f32,
    pub eps: f32,
    pub lr_bc1: f32,
    pub decay: f32,
}

impl AdamStep {
    /// From the optimizer's f64 settings: step `t` (from 1), learning rate, betas, ε, weight
    /// decay λ, and the clipping scale.
    pub fn new(t: i32, lr: f64, [b1, b2]: [f64; 2], eps: f64, weight_decay: f64, clip: f64) -> Self {
        AdamStep {
            clip: clip as f32,
            b1: b1 as f32,
            one_b1: (1.0 - b1) as f32,
            b2: b2 as f32,
            one_b2: (1.0 - b2) as f32,
            sqrt_bc2: (1.0 - b2.powi(t)).sqrt() as f32,
            eps: eps as f32,
            lr_bc1: (lr / (1.0 - b1.powi(t))) as f32,
            decay: (1.0 - lr * weight_decay) as f32,
        }
    }
}

/// `(p', m', v')` of `[p, g, m, v]` (equal lengths) into `out`, in per-thread runs of elements
/// (`rows::par_groups`: inline for small parameters).
#[cfg(any(feature = "flex", feature = "tch"))]
pub(crate) fn kernel(ins: [&[f32]; 4], k: &AdamStep, out: [&mut [f32]; 3]) {
    let n = ins[0].len();
    assert!(ins.iter().all(|s| s.len() == n) && out.iter().all(|s| s.len() == n), "AdamW buffers");
    let [p, m, v] = out;
    par_groups(n, &mut [(p, 1), (m, 1), (v, 1)], |r, o| {
        let [po, mo, vo] = o else { unreachable!("three outputs") };
        for (j, i) in r.enumerate() {
            let g = ins[1][i] * k.clip;
            let m1 = ins[2][i] * k.b1 + g * k.one_b1;
            let v1 = ins[3][i] * k.b2 + g * g * k.one_b2;
            let denom = v1.sqrt() / k.sqrt_bc2 + k.eps;
            po[j] = ins[0][i] * k.decay - m1 / denom * k.lr_bc1;
            mo[j] = m1;
            vo[j] = v1;
        }
    });
}

/// A parameter, its gradient and its AdamW moments, handed back where the host kernel does not
/// apply.
pub type AdamInputs<B, const D: usize> = (Tensor<B, D>, Tensor<B, 1>, Tensor<B, 1>, Tensor<B, 1>);

/// One AdamW update `(p', m', v')` of parameter `p` (any shape, `n` elements) with gradient `g`
/// and moments `m`, `v` (`[n]`) in one pass (`kernel`), on Flex and the plain tch backend for
/// f32 CPU tensors; the inputs come back elsewhere.
pub fn adamw<B: Backend, const D: usize>(
    p: Tensor<B, D>,
    g: Tensor<B, 1>,
    m: Tensor<B, 1>,
    v: Tensor<B, 1>,
    k: &AdamStep,
) -> Result<(Tensor<B, D>, Tensor<B, 1>, Tensor<B, 1>), AdamInputs<B, D>> {
    let n = p.shape().num_elements();
    let fits = [g.dims()[0], m.dims()[0], v.dims()[0]] == [n; 3]
        && [p.dtype(), g.dtype(), m.dtype(), v.dtype()].iter().all(|d| *d == burn::tensor::DType::F32);
    if !fits {
        return Err((p, g, m, v));
    }
    #[cfg(feature = "tch")]
    if crate::nn::tch::which::<B>().is_some() {
        return crate::nn::tch::ops::adamw(p, g, m, v, k);
    }
    #[cfg(feature = "flex")]
    if super::is_flex::<B>() {
        let dims = p.dims();
        let views = [
            super::buf::host_view(p.reshape([n])),
            super::buf::host_view(g),
            super::buf::host_view(m),
            super::buf::host_view(v),
        ];
        let mut out = [vec![0f32; n], vec![0f32; n], vec![0f32; n]];
        let [a, b, c] = &mut out;
        kernel([&views[0], &views[1], &views[2], &views[3]], k, [a, b, c]);
        let [p1, m1, v1] = out;
        let t = |v: Vec<f32>| {
            Tensor::<burn::backend::Flex, 1>::from_primitive(burn::tensor::TensorPrimitive::Float(
                super::buf::flex_tensor(v, [n]),
            ))
        };
        let back = |t: Tensor<burn::backend::Flex, 1>| super::buf::back::<burn::backend::Flex, B, 1>(t);
        return Ok((back(t(p1)).reshape(dims), back(t(m1)), back(t(v1))));
    }
    let _ = k;
    Err((p, g, m, v))
}

#[cfg(all(test, any(feature = "flex", feature = "tch")))]
mod tests {
    use super::*;

    /// The kernel against the op chain written out element by element, inline and on the pool.
    #[test]
    fn matches_the_op_chain_inline_and_in_parallel() {
        let k = AdamStep::new(3, 1e-3, [0.9, 0.999], 1e-8, 0.05, 0.7);
        for n in [10, 100_003] {
            let f = |s: usize| {
                (0..n).map(|i| (((i * 7919 + s * 104_729) % 2003) as f32 - 1001.0) / 500.0).collect::<Vec<f32>>()
            };
            let (p, g, m) = (f(1), f(2), f(3));
            let v: Vec<f32> = f(4).iter().map(|x| x * x).collect();
            let mut out = [vec![0f32; n], vec![0f32; n], vec![0f32; n]];
            let [a, b, c] = &mut out;
            kernel([&p, &g, &m, &v], &k, [a, b, c]);
            for i in 0..n {
                let g = g[i] * k.clip;
                let m1 = m[i] * k.b1 + g * k.one_b1;
                let v1 = v[i] * k.b2 + g * g * k.one_b2;
                let p1 = p[i] * k.decay - m1 / (v1.sqrt() / k.sqrt_bc2 + k.eps) * k.lr_bc1;
                assert_eq!([out[0][i], out[1][i], out[2][i]], [p1, m1, v1], "element {i} of {n}");
            }
        }
    }
}
