//! `absT_quaR_FoV` pose encoding (`[T(3), quaternion xyzw(4), fov_h, fov_w]`) both ways, and depth
//! unprojection to world points. Extrinsics are OpenCV camera-from-world `[R | t]`; the
//! principal point is the image centre.

use burn::prelude::*;

/// Quaternion (xyzw, any norm) → rotation `[.., 3, 3]`, with `two_s = 2 / |q|²`.
pub fn quat_to_mat<B: Backend>(q: Tensor<B, 3>) -> Tensor<B, 5> {
    let [b, s, _] = q.dims();
    let c = |i: usize| q.clone().narrow(2, i, 1);
    let (i, j, k, r) = (c(0), c(1), c(2), c(3));
    let two_s = (q.clone().powf_scalar(2.0).sum_dim(2)).recip() * 2.0;
    let one = Tensor::<B, 3>::ones([b, s, 1], &q.device());
    let m = vec![
        one.clone() - two_s.clone() * (j.clone() * j.clone() + k.clone() * k.clone()),
        two_s.clone() * (i.clone() * j.clone() - k.clone() * r.clone()),
        two_s.clone() * (i.clone() * k.clone() + j.clone() * r.clone()),
        two_s.clone() * (i.clone() * j.clone() + k.clone() * r.clone()),
        one.clone() - two_s.clone() * (i.clone() * i.clone() + k.clone() * k.clone()),
        two_s.clone() * (j.clone() * k.clone() - i.clone() * r.clone()),
        two_s.clone() * (i.clone() * k.clone() - j.clone() * r.clone()),
        two_s.clone() * (j.clone() * k.clone() + i.clone() * r.clone()),
        one - two_s * (i.clone() * i + j.clone() * j),
    ];
    Tensor::cat(m, 2).reshape([b, s, 1, 3, 3])
}

/// Pose encoding `[B, S, 9]` → (extrinsics `[B, S, 3, 4]`, intrinsics `[B, S, 3, 3]`).
pub fn pose_encoding_to_extri_intri<B: Backend>(enc: Tensor<B, 3>, h: usize, w: usize) -> (Tensor<B, 4>, Tensor<B, 4>) {
    let [b, s, _] = enc.dims();
    let dev = enc.device();
    let t = enc.clone().narrow(2, 0, 3).reshape([b, s, 3, 1]);
    let r = quat_to_mat(enc.clone().narrow(2, 3, 4)).reshape([b, s, 3, 3]);
    let extr = Tensor::cat(vec![r, t], 3);
    let fy = (enc.clone().narrow(2, 7, 1) / 2.0).tan().recip() * (h as f64 / 2.0);
    let fx = (enc.narrow(2, 8, 1) / 2.0).tan().recip() * (w as f64 / 2.0);
    let z = Tensor::<B, 3>::zeros([b, s, 1], &dev);
    let cx = Tensor::<B, 3>::full([b, s, 1], w as f64 / 2.0, &dev);
    let cy = Tensor::<B, 3>::full([b, s, 1], h as f64 / 2.0, &dev);
    let one = Tensor::<B, 3>::ones([b, s, 1], &dev);
    let intr = Tensor::cat(vec![fx, z.clone(), cx, z.clone(), fy, cy, z.clone(), z, one], 2).reshape([b, s, 3, 3]);
    (extr, intr)
}

/// Depth `[B, S, H, W]` (metres) with camera-from-world extrinsics and intrinsics → world points
/// `[B, S, H, W, 3]`: pixel (u, v) at index (no +0.5), `x = (u − cx)·d / fx`.
pub fn unproject_depth<B: Backend>(depth: Tensor<B, 4>, extr: Tensor<B, 4>, intr: Tensor<B, 4>) -> Tensor<B, 5> {
    let [b, s, h, w] = depth.dims();
    let dev = depth.device();
    let u = Tensor::<B, 1, Int>::arange(0..w as i64, &dev).float().reshape([1, 1, 1, w]);
    let v = Tensor::<B, 1, Int>::arange(0..h as i64, &dev).float().reshape([1, 1, h, 1]);
    let k = |i: usize, j: usize| intr.clone().narrow(2, i, 1).narrow(3, j, 1).reshape([b, s, 1, 1]);
    let x = (u - k(0, 2)) * depth.clone() / k(0, 0);
    let y = (v - k(1, 2)) * depth.clone() / k(1, 1);
    let cam = Tensor::stack::<5>(vec![x, y, depth], 4); // [B,S,H,W,3]
    // world = Rᵀ (cam − t)
    let r = extr.clone().narrow(3, 0, 3); // [B,S,3,3]
    let t = extr.narrow(3, 3, 1).reshape([b, s, 1, 1, 3]);
    let centred = (cam - t).reshape([b, s, h * w, 3]);
    centred.matmul(r).reshape([b, s, h, w, 3])
}
