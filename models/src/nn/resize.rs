//! Bilinear resize written as two matmuls (`Ry · X · Rxᵀ`) with PyTorch's source-index rule, so
//! it has a backward on every backend (burn's `interpolate` bilinear backward panics on the
//! CubeCL backends: `shared/specs/burn-backends.md` §4).

use burn::prelude::*;

/// The `[out, in]` bilinear weights. align_corners: `src = i·(in−1)/(out−1)`; otherwise
/// `src = max((i+0.5)·in/out − 0.5, 0)`.
pub fn interp_matrix<B: Backend>(out: usize, inp: usize, align_corners: bool, device: &B::Device) -> Tensor<B, 2> {
    let mut m = vec![0.0f32; out * inp];
    for i in 0..out {
        let src = if align_corners {
            if out > 1 { i as f64 * (inp as f64 - 1.0) / (out as f64 - 1.0) } else { 0.0 }
        } else {
            ((i as f64 + 0.5) * inp as f64 / out as f64 - 0.5).max(0.0)
        };
        let i0 = (src.floor() as usize).min(inp - 1);
        let i1 = (i0 + 1).min(inp - 1);
        let f = (src - i0 as f64) as f32;
        m[i * inp + i0] += 1.0 - f;
        m[i * inp + i1] += f;
    }
    Tensor::<B, 1>::from_floats(m.as_slice(), device).reshape([out, inp])
}

/// x: `[N, C, H, W]` → `[N, C, out_h, out_w]`.
pub fn bilinear<B: Backend>(x: Tensor<B, 4>, out_h: usize, out_w: usize, align_corners: bool) -> Tensor<B, 4> {
    let [_, _, h, w] = x.dims();
    if (h, w) == (out_h, out_w) {
        return x;
    }
    let dev = x.device();
    let ry = interp_matrix::<B>(out_h, h, align_corners, &dev).unsqueeze::<4>();
    let rxt = interp_matrix::<B>(out_w, w, align_corners, &dev).transpose().unsqueeze::<4>();
    ry.matmul(x.matmul(rxt))
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::backend::Flex;
    use burn::tensor::module::interpolate;
    use burn::tensor::ops::{InterpolateMode, InterpolateOptions};
    use burn::tensor::{Distribution, Tolerance};

    #[test]
    fn matches_burn_interpolate_both_corner_modes() {
        let dev = Default::default();
        let x = Tensor::<Flex, 4>::random([2, 3, 5, 7], Distribution::Normal(0.0, 1.0), &dev);
        for ac in [true, false] {
            let a = bilinear(x.clone(), 11, 9, ac);
            let b = interpolate(x.clone(), [11, 9], InterpolateOptions::new(InterpolateMode::Bilinear).with_align_corners(ac));
            a.into_data().assert_approx_eq::<f32>(&b.into_data(), Tolerance::rel_abs(1e-5, 1e-5));
        }
    }
}
