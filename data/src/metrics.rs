//! Image similarity of generated frames against the truth: PSNR and SSIM on [−1, 1] images.

/// PSNR (dB) of two images in [−1, 1] (peak-to-peak 2).
pub fn psnr(a: &[f32], b: &[f32]) -> f64 {
    let mse = a.iter().zip(b).map(|(x, y)| ((x.clamp(-1.0, 1.0) - y.clamp(-1.0, 1.0)) as f64).powi(2)).sum::<f64>()
        / a.len().max(1) as f64;
    10.0 * (4.0 / mse.max(1e-12)).log10()
}

/// Mean SSIM (Gaussian window 11, σ 1.5, C₁ = (0.01·2)², C₂ = (0.03·2)²) of planar `c`×`h`×`w`
/// images in [−1, 1], averaged over channels.
pub fn ssim(a: &[f32], b: &[f32], c: usize, h: usize, w: usize) -> f64 {
    let g: Vec<f64> = (-5..=5).map(|i: i32| (-(i * i) as f64 / (2.0 * 1.5 * 1.5)).exp()).collect();
    let gs: f64 = g.iter().sum();
    let g: Vec<f64> = g.iter().map(|x| x / gs).collect();
    let blur = |x: &[f64]| -> Vec<f64> {
        let mut tmp = vec![0.0; h * w];
        let mut out = vec![0.0; h * w];
        for y in 0..h {
            for xx in 0..w {
                tmp[y * w + xx] =
                    (0..11).map(|k| g[k] * x[y * w + (xx as i64 + k as i64 - 5).clamp(0, w as i64 - 1) as usize]).sum();
            }
        }
        for y in 0..h {
            for xx in 0..w {
                out[y * w + xx] = (0..11)
                    .map(|k| g[k] * tmp[(y as i64 + k as i64 - 5).clamp(0, h as i64 - 1) as usize * w + xx])
                    .sum();
            }
        }
        out
    };
    let (c1, c2) = (0.02f64.powi(2), 0.06f64.powi(2));
    let mut total = 0.0;
    for k in 0..c {
        let x: Vec<f64> = a[k * h * w..(k + 1) * h * w].iter().map(|v| v.clamp(-1.0, 1.0) as f64).collect();
        let y: Vec<f64> = b[k * h * w..(k + 1) * h * w].iter().map(|v| v.clamp(-1.0, 1.0) as f64).collect();
        let (mx, my) = (blur(&x), blur(&y));
        let sxx = blur(&x.iter().map(|v| v * v).collect::<Vec<_>>());
        let syy = blur(&y.iter().map(|v| v * v).collect::<Vec<_>>());
        let sxy = blur(&x.iter().zip(&y).map(|(p, q)| p * q).collect::<Vec<_>>());
        let mut s = 0.0;
        for i in 0..h * w {
            let (vx, vy, cxy) = (sxx[i] - mx[i] * mx[i], syy[i] - my[i] * my[i], sxy[i] - mx[i] * my[i]);
            s += ((2.0 * mx[i] * my[i] + c1) * (2.0 * cxy + c2))
                / ((mx[i] * mx[i] + my[i] * my[i] + c1) * (vx + vy + c2));
        }
        total += s / (h * w) as f64;
    }
    total / c as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn psnr_and_ssim_of_equal_and_different_images() {
        let a: Vec<f32> = (0..3 * 16 * 16).map(|i| ((i * 37 % 101) as f32 / 60.0) - 0.8).collect();
        assert!(psnr(&a, &a) > 100.0);
        assert!((ssim(&a, &a, 3, 16, 16) - 1.0).abs() < 1e-9);
        let b: Vec<f32> = a.iter().map(|x| x + 0.1).collect();
        assert!((psnr(&a, &b) - 10.0 * (4.0f64 / 0.01).log10()).abs() < 0.2);
        let zeros = vec![0.0f32; a.len()];
        assert!(ssim(&a, &zeros, 3, 16, 16) < 0.2);
    }
}
