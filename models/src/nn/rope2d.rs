//! VGGT's 2-D rotary position embedding (`RotaryPositionEmbedding2D`, frequency 100): each head
//! vector is split in halves, the first rotated by the token's y position and the second by its
//! x position, each with the rotate-half convention `cat(-t[D/2:], t[:D/2])` on its half.
//! burn's `RotaryEncoding` is 1-D with interleaved pairs, so this is written out.

use burn::prelude::*;

/// cos and sin tables `[B, 1, N, head_dim]` for integer positions `pos[b][n] = (y, x)`.
pub fn rope2d_tables<B: Backend>(
    pos: &[Vec<(usize, usize)>],
    head_dim: usize,
    frequency: f64,
    device: &B::Device,
) -> (Tensor<B, 4>, Tensor<B, 4>) {
    assert_eq!(head_dim % 4, 0, "2-D RoPE needs head_dim divisible by 4, got {head_dim}");
    let d = head_dim / 2;
    let inv: Vec<f64> = (0..d / 2).map(|j| 1.0 / frequency.powf((2 * j) as f64 / d as f64)).collect();
    let (b, n) = (pos.len(), pos.first().map_or(0, Vec::len));
    let mut cos = Vec::with_capacity(b * n * head_dim);
    let mut sin = Vec::with_capacity(b * n * head_dim);
    for row in pos {
        assert_eq!(row.len(), n, "every batch row needs the same token count");
        for &(y, x) in row {
            for p in [y, x] {
                for k in 0..d {
                    let a = p as f64 * inv[k % (d / 2)];
                    cos.push(a.cos() as f32);
                    sin.push(a.sin() as f32);
                }
            }
        }
    }
    let t = |v: Vec<f32>| Tensor::<B, 1>::from_floats(v.as_slice(), device).reshape([b, 1, n, head_dim]);
    (t(cos), t(sin))
}

/// Apply the rotation to `x` `[B, H, N, head_dim]`.
pub fn apply_rope2d<B: Backend>(x: Tensor<B, 4>, cos: &Tensor<B, 4>, sin: &Tensor<B, 4>) -> Tensor<B, 4> {
    let hd = x.dims()[3];
    let q = hd / 4;
    let part = |i: usize| x.clone().narrow(3, i * q, q);
    let rotated = Tensor::cat(vec![part(1).neg(), part(0), part(3).neg(), part(2)], 3);
    x * cos.clone() + rotated * sin.clone()
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::backend::Flex;
    use burn::tensor::Distribution;

    #[test]
    fn rotation_preserves_norms_is_identity_at_origin_and_relative() {
        let dev = Default::default();
        let x = Tensor::<Flex, 4>::random([1, 2, 3, 16], Distribution::Normal(0.0, 1.0), &dev);
        let (c, s) = rope2d_tables::<Flex>(&[vec![(0, 0), (3, 5), (7, 2)]], 16, 100.0, &dev);
        let y = apply_rope2d(x.clone(), &c, &s);
        let n0: f32 =
            x.clone().powf_scalar(2.0).sum_dim(3).sub(y.clone().powf_scalar(2.0).sum_dim(3)).abs().max().into_scalar();
        assert!(n0 < 1e-4, "rotations keep norms");
        let d0: f32 = (x.clone().narrow(2, 0, 1) - y.narrow(2, 0, 1)).abs().max().into_scalar();
        assert_eq!(d0, 0.0, "position (0,0) is not rotated");
        // q·k depends only on the position difference.
        let q = Tensor::<Flex, 4>::random([1, 1, 1, 16], Distribution::Normal(0.0, 1.0), &dev);
        let k = Tensor::<Flex, 4>::random([1, 1, 1, 16], Distribution::Normal(0.0, 1.0), &dev);
        let dot = |pq: (usize, usize), pk: (usize, usize)| -> f32 {
            let (cq, sq) = rope2d_tables::<Flex>(&[vec![pq]], 16, 100.0, &dev);
            let (ck, sk) = rope2d_tables::<Flex>(&[vec![pk]], 16, 100.0, &dev);
            (apply_rope2d(q.clone(), &cq, &sq) * apply_rope2d(k.clone(), &ck, &sk)).sum().into_scalar()
        };
        assert!((dot((2, 3), (1, 1)) - dot((5, 7), (4, 5))).abs() < 1e-4);
    }
}
