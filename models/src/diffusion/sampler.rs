//! Few-step sampling of one chunk (the authors' `ACWMCosmos2Pipeline` loop without guidance):
//! x starts at σ_max·ε; at each of the N steps the memory frames are replaced by their clean
//! latents (`frame_replace`) and conditioned at σ_cond, the network sees c_in·x per frame with
//! per-frame timesteps, x0 = (1−t)·x − t·v (memory frames' x0 = their latents), and the Euler step
//! moves x by (σ_next − σ)(x − x0)/σ; the last step has dt = 0 (σ_min duplicated).

use super::FlowMatch;
use burn::prelude::*;

fn per_frame<B: Backend>(v: &[f64], like: &Tensor<B, 5>) -> Tensor<B, 5> {
    let t = v.len();
    let f: Vec<f32> = v.iter().map(|x| *x as f32).collect();
    Tensor::<B, 1>::from_floats(f.as_slice(), &like.device()).reshape([1, 1, t, 1, 1])
}

fn replace_front<B: Backend>(x: Tensor<B, 5>, mem: &Tensor<B, 5>) -> Tensor<B, 5> {
    let [b, c, t, h, w] = x.dims();
    let n = mem.dims()[2];
    if n == 0 {
        return x;
    }
    x.slice_assign([0..b, 0..c, 0..n.min(t), 0..h, 0..w], mem.clone().narrow(2, 0, n.min(t)))
}

/// Sample latents `[BV, C, T, H, W]` from unit noise `eps`; `memory` holds the clean latents of
/// the first frames (`[BV, C, n_mem, H, W]`, possibly `n_mem = 0`); `velocity(input, t)` is the
/// network on the c_in-scaled input with per-frame timesteps.
pub fn sample<B: Backend>(
    fm: &FlowMatch,
    steps: usize,
    eps: Tensor<B, 5>,
    memory: &Tensor<B, 5>,
    mut velocity: impl FnMut(Tensor<B, 5>, &[f64]) -> Tensor<B, 5>,
) -> Tensor<B, 5> {
    let sig = fm.sigmas(steps);
    let nt = eps.dims()[2];
    let n_mem = memory.dims()[2];
    let mut x = eps.mul_scalar(sig[0]);
    for k in 0..steps {
        let (s, sn) = (sig[k], sig[k + 1]);
        x = replace_front(x, memory);
        let t = fm.frame_timesteps(n_mem, nt, s);
        let tt = per_frame(&t, &x);
        let v = velocity(x.clone() * (tt.clone().neg() + 1.0), &t);
        let x0 = replace_front(x.clone() * (tt.clone().neg() + 1.0) - v * tt, memory);
        let d = (x.clone() - x0).div_scalar(s);
        x = x + d.mul_scalar(sn - s);
    }
    replace_front(x, memory)
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::backend::Flex;

    #[test]
    fn an_oracle_velocity_recovers_the_clean_latents_and_memory_frames_stay() {
        let dev = Default::default();
        let fm = FlowMatch::cosmos();
        let x0 = Tensor::<Flex, 5>::random([2, 4, 5, 3, 3], burn::tensor::Distribution::Normal(0.0, 1.0), &dev);
        let eps = Tensor::<Flex, 5>::random([2, 4, 5, 3, 3], burn::tensor::Distribution::Normal(0.0, 1.0), &dev);
        let mem = x0.clone().narrow(2, 0, 2);
        let target = x0.clone();
        let mut calls = 0;
        // The ideal network: the velocity whose x0 is the truth, F = ((1−t)·x − x0)/t.
        let out = sample(&fm, 6, eps, &mem, |inp, t| {
            calls += 1;
            let tt = per_frame(t, &inp);
            let x = inp / (tt.clone().neg() + 1.0);
            (x * (tt.clone().neg() + 1.0) - target.clone()) / tt
        });
        assert_eq!(calls, 6);
        let err = (out.clone() - x0.clone()).abs().max().into_scalar();
        // What is left is the σ_min/σ_max share of the start's distance: ~ 0.002·|ε|.
        assert!(err < 0.02, "{err}");
        let mem_err = (out.narrow(2, 0, 2) - mem).abs().max().into_scalar();
        assert_eq!(mem_err, 0.0);
    }
}
