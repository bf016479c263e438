//! Bilinear resize written as two matmuls (`Ry · X · Rxᵀ`) with PyTorch's source-index rule, so
//! it has a backward on every backend (burn's `interpolate` bilinear backward panics on the
//! CubeCL backends: `shared/specs/burn-backends.md` §4); on Flex and `Autodiff<Flex>` the host
//! kernel (`nn::host::bilinear`) evaluates the same taps directly.

use burn::prelude::*;

/// The `[out, in]` bilinear weights. align_corners: `src = i·(in−1)/(out−1)`; otherwise
/// `src = max((i+0.5)·in/out − 0.5, 0)`.
pub fn interp_matrix<B: Backend>(out: usize, inp: usize, align_corners: bool, device: &B::Device) -> Tensor<B, 2> {
    let mut m = vec![0.0f32; out * inp];
    for (i, (i0, i1, f)) in taps(out, inp, align_corners).into_iter().enumerate() {
        m[i * inp + i0] += 1.0 - f;
        m[i * inp + i1] += f;
    }
    Tensor::<B, 1>::from_floats(m.as_slice(), device).reshape([out, inp])
}

/// Per output index: the two source indices and the weight of the second.
pub(crate) fn taps(out: usize, inp: usize, align_corners: bool) -> Vec<(usize, usize, f32)> {
    (0..out)
        .map(|i| {
            let src = if align_corners {
                if out > 1 { i as f64 * (inp as f64 - 1.0) / (out as f64 - 1.0) } else { 0.0 }
            } else {
                ((i as f64 + 0.5) * inp as f64 / out as f64 - 0.5).max(0.0)
            };
            let i0 = (src.floor() as usize).min(inp - 1);
            (i0, (i0 + 1).min(inp - 1), (src - i0 as f64) as f32)
        })
        .collect()
}

/// x: `[N, C, H, W]` → `[N, C, out_h, out_w]`.
pub fn bilinear<B: Backend>(x: Tensor<B, 4>, out_h: usize, out_w: usize, align_corners: bool) -> Tensor<B, 4> {
    let [_, _, h, w] = x.dims();
    if (h, w) == (out_h, out_w) {
        return x;
    }
    match super::host::bilinear(x, out_h, out_w, align_corners) {
        Ok(y) => y,
        Err(x) => bilinear_matmul(x, out_h, out_w, align_corners),
    }
}

/// [`bilinear`] as the two dense matmuls, on any backend (the host kernels' reference).
pub(crate) fn bilinear_matmul<B: Backend>(
    x: Tensor<B, 4>,
    out_h: usize,
    out_w: usize,
    align_corners: bool,
) -> Tensor<B, 4> {
    let [_, _, h, w] = x.dims();
    let (dev, dt) = (x.device(), x.dtype());
    let ry = super::cast_like(interp_matrix::<B>(out_h, h, align_corners, &dev), dt).unsqueeze::<4>();
    let rxt = super::cast_like(interp_matrix::<B>(out_w, w, align_corners, &dev).transpose(), dt).unsqueeze::<4>();
    ry.matmul(x.matmul(rxt))
}

/// Keys' cubic convolution kernel with a = −0.5, as PyTorch's antialiased bicubic path uses
/// (its plain bicubic uses a = −0.75).
fn cubic_aa(x: f64) -> f64 {
    let a = -0.5;
    let x = x.abs();
    if x < 1.0 {
        ((a + 2.0) * x - (a + 3.0)) * x * x + 1.0
    } else if x < 2.0 {
        (((x - 5.0) * x + 8.0) * x - 4.0) * a
    } else {
        0.0
    }
}

/// The `[out, in]` weights of PyTorch's `interpolate(mode="bicubic", antialias=True,
/// align_corners=False)` along one axis: support 2·scale when shrinking (2 when enlarging),
/// weights normalised to sum 1, no samples outside the input.
pub fn bicubic_aa_matrix<B: Backend>(out: usize, inp: usize, device: &B::Device) -> Tensor<B, 2> {
    Tensor::<B, 1>::from_floats(bicubic_aa_weights(out, inp).as_slice(), device).reshape([out, inp])
}

/// The same weights on the host, row-major `[out, in]`.
pub fn bicubic_aa_weights(out: usize, inp: usize) -> Vec<f32> {
    let scale = inp as f64 / out as f64;
    let support = if scale >= 1.0 { 2.0 * scale } else { 2.0 };
    let invscale = if scale >= 1.0 { 1.0 / scale } else { 1.0 };
    let mut m = vec![0.0f32; out * inp];
    for i in 0..out {
        let center = scale * (i as f64 + 0.5);
        let xmin = ((center - support + 0.5).floor() as i64).max(0) as usize;
        let xmax = ((center + support + 0.5).floor() as i64).min(inp as i64) as usize;
        let w: Vec<f64> = (xmin..xmax).map(|j| cubic_aa((j as f64 - center + 0.5) * invscale)).collect();
        let total: f64 = w.iter().sum();
        for (k, j) in (xmin..xmax).enumerate() {
            m[i * inp + j] = if total != 0.0 { (w[k] / total) as f32 } else { 0.0 };
        }
    }
    m
}

/// Antialiased bicubic resize of `[N, C, H, W]` (PyTorch `antialias=True`, `align_corners=False`).
pub fn bicubic_aa<B: Backend>(x: Tensor<B, 4>, out_h: usize, out_w: usize) -> Tensor<B, 4> {
    let [_, _, h, w] = x.dims();
    let (dev, dt) = (x.device(), x.dtype());
    // In f32 whatever the model's dtype, as upstream interpolates the position embedding.
    let x = super::cast_like(x, burn::tensor::DType::F32);
    let ry = super::cast_like(bicubic_aa_matrix::<B>(out_h, h, &dev), burn::tensor::DType::F32).unsqueeze::<4>();
    let rxt =
        super::cast_like(bicubic_aa_matrix::<B>(out_w, w, &dev).transpose(), burn::tensor::DType::F32).unsqueeze::<4>();
    super::cast_like(ry.matmul(x.matmul(rxt)), dt)
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::backend::Flex;
    use burn::tensor::module::interpolate;
    use burn::tensor::ops::{InterpolateMode, InterpolateOptions};
    use burn::tensor::{Distribution, Tolerance};

    #[test]
    fn antialiased_bicubic_keeps_constants_is_identity_at_same_size_and_weights_sum_to_one() {
        let dev = Default::default();
        for (o, i) in [(28, 37), (37, 37), (50, 37), (5, 37)] {
            let m = bicubic_aa_matrix::<Flex>(o, i, &dev);
            let rows: Vec<f32> = m.clone().sum_dim(1).into_data().to_vec().unwrap();
            assert!(rows.iter().all(|r| (r - 1.0).abs() < 1e-5), "{o}x{i}");
            if o == i {
                let eye = Tensor::<Flex, 2>::eye(i, &dev);
                m.into_data().assert_approx_eq::<f32>(&eye.into_data(), Tolerance::rel_abs(1e-6, 1e-6));
            }
        }
        let x = Tensor::<Flex, 4>::ones([1, 2, 37, 37], &dev) * 3.0;
        let y = bicubic_aa(x, 28, 37);
        let e: f32 = (y - 3.0).abs().max().into_scalar();
        assert!(e < 1e-5);
    }

    #[test]
    fn matches_burn_interpolate_both_corner_modes() {
        let dev = Default::default();
        let x = Tensor::<Flex, 4>::random([2, 3, 5, 7], Distribution::Normal(0.0, 1.0), &dev);
        for ac in [true, false] {
            for (oh, ow) in [(11, 9), (3, 4)] {
                let b = interpolate(
                    x.clone(),
                    [oh, ow],
                    InterpolateOptions::new(InterpolateMode::Bilinear).with_align_corners(ac),
                );
                // Flex without and with autodiff: the host kernel; then the portable matmul form.
                let a = bilinear(x.clone(), oh, ow, ac);
                a.into_data().assert_approx_eq::<f32>(&b.clone().into_data(), Tolerance::rel_abs(1e-5, 1e-5));
                bilinear_matmul(x.clone(), oh, ow, ac)
                    .into_data()
                    .assert_approx_eq::<f32>(&b.clone().into_data(), Tolerance::rel_abs(1e-5, 1e-5));
                let xa = Tensor::<burn::backend::Autodiff<Flex>, 4>::from_data(x.clone().into_data(), &dev);
                bilinear(xa, oh, ow, ac)
                    .into_data()
                    .assert_approx_eq::<f32>(&b.into_data(), Tolerance::rel_abs(1e-5, 1e-5));
            }
        }
    }
}
