//! Cosmos's 3-D RoPE (`VideoRopePosition3DEmb` as the authors' multi-view DiT builds it): per
//! head, dim_h = dim_w = head_dim//6·2 and dim_t = head_dim − 2·dim_h; NTK-scaled bases
//! θ_axis = 10000 · ratio_axis^(dim/(dim−2)) with `rope_scale` = [t, h, w] ratios (released
//! [1, 3, 3]); frequencies θ^(−2k/dim); positions t = arange(T)·24/fps (fps given), h, w =
//! arange; per token `cat([t·f_t, h·f_h, w·f_w] × 2)`, tokens in (t, h, w) order, applied
//! rotate-half style. All views share the same positions (RoPE is applied per view).

/// The per-axis split of a head's dimensions: (dim_t, dim_h, dim_w).
pub fn split(head_dim: usize) -> (usize, usize, usize) {
    let dh = head_dim / 6 * 2;
    (head_dim - 2 * dh, dh, dh)
}

fn freqs(dim: usize, ratio: f64) -> Vec<f64> {
    let theta = 10000.0 * ratio.powf(dim as f64 / (dim as f64 - 2.0));
    (0..dim / 2).map(|k| theta.powf(-((2 * k) as f64) / dim as f64)).collect()
}

/// (cos, sin), each `[T·H·W, head_dim]` row-major, for a latent grid of `t`×`h`×`w` tokens.
pub fn tables(
    head_dim: usize,
    t: usize,
    h: usize,
    w: usize,
    fps: Option<f64>,
    rope_scale: [f64; 3],
) -> (Vec<f32>, Vec<f32>) {
    let (dt, dh, dw) = split(head_dim);
    let (ft, fh, fw) = (freqs(dt, rope_scale[0]), freqs(dh, rope_scale[1]), freqs(dw, rope_scale[2]));
    let tscale = fps.map_or(1.0, |f| 24.0 / f);
    let mut cos = Vec::with_capacity(t * h * w * head_dim);
    let mut sin = Vec::with_capacity(t * h * w * head_dim);
    let mut angles = Vec::with_capacity(head_dim / 2);
    for ti in 0..t {
        for hi in 0..h {
            for wi in 0..w {
                angles.clear();
                angles.extend(ft.iter().map(|f| f * ti as f64 * tscale));
                angles.extend(fh.iter().map(|f| f * hi as f64));
                angles.extend(fw.iter().map(|f| f * wi as f64));
                for _ in 0..2 {
                    cos.extend(angles.iter().map(|a| a.cos() as f32));
                    sin.extend(angles.iter().map(|a| a.sin() as f32));
                }
            }
        }
    }
    (cos, sin)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn split_and_ntk_bases_of_the_2b_head() {
        assert_eq!(split(128), (44, 42, 42));
        // θ_h = 10000·3^(42/40) = 31 694.02: the frequencies are θ^(−2k/42), values computed
        // independently (Python, float64): k = 1 → 0.6104748077716035, k = 20 → θ^(−40/42).
        let f = freqs(42, 3.0);
        assert_eq!(f.len(), 21);
        assert_eq!(f[0], 1.0);
        assert!((f[1] - 0.610_474_807_771_603_5).abs() < 1e-14, "{}", f[1]);
        assert!((f[20] - 31_694.019_256_486_14f64.powf(-40.0 / 42.0)).abs() < 1e-16);
        let (c, s) = tables(16, 2, 1, 1, Some(30.0), [1.0, 3.0, 3.0]);
        assert_eq!(c.len(), 2 * 16);
        assert_eq!((c[0], s[0]), (1.0, 0.0));
        // Frame 1's first temporal angle is 1·(24/30)·θ^0 = 0.8.
        assert!((s[16] - 0.8f32.sin()).abs() < 1e-7);
    }
}
