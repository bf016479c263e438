//! Ground truth of a training batch on the host: the batch layout the losses read, the
//! first-camera normalisation (with or without upstream's scale by points) and the
//! `absT_quaR_FoV` pose encoding of the true cameras.

use nalgebra::{Matrix3, Matrix4, Vector3};

/// One batch of B sequences of S frames at H×W (row-major buffers).
#[derive(Clone, Debug)]
pub struct Batch {
    pub b: usize,
    pub s: usize,
    pub h: usize,
    pub w: usize,
    /// `[B, S, 3, H, W]` RGB in [0, 1].
    pub images: Vec<f32>,
    /// `[B, S, H, W]` metres, 0 where invalid.
    pub depths: Vec<f32>,
    /// `[B, S, 3, 4]` camera-from-world (OpenCV).
    pub extrinsics: Vec<f32>,
    /// `[B, S, 3, 3]`.
    pub intrinsics: Vec<f32>,
    /// `[B, S, H, W, 3]`.
    pub cam_points: Vec<f32>,
    /// `[B, S, H, W, 3]`.
    pub world_points: Vec<f32>,
    /// `[B, S, H, W]`.
    pub point_masks: Vec<bool>,
    /// `[B]`: sample comes from a simulated dataset (camera and point losses use only these).
    pub is_sim: Vec<bool>,
}

fn extr(e: &[f32]) -> Matrix4<f64> {
    let mut m = Matrix4::identity();
    for r in 0..3 {
        for c in 0..4 {
            m[(r, c)] = e[r * 4 + c] as f64;
        }
    }
    m
}

impl Batch {
    /// Batches of the same S, H, W stacked along B.
    pub fn concat(v: Vec<Batch>) -> Batch {
        let mut it = v.into_iter();
        let mut out = it.next().expect("at least one batch");
        for b in it {
            assert_eq!((b.s, b.h, b.w), (out.s, out.h, out.w), "batches of different sizes");
            out.b += b.b;
            out.images.extend(b.images);
            out.depths.extend(b.depths);
            out.extrinsics.extend(b.extrinsics);
            out.intrinsics.extend(b.intrinsics);
            out.cam_points.extend(b.cam_points);
            out.world_points.extend(b.world_points);
            out.point_masks.extend(b.point_masks);
            out.is_sim.extend(b.is_sim);
        }
        out
    }

    /// Sample `i` as a batch of one (the inverse of [`Batch::concat`]).
    pub fn sample(&self, i: usize) -> Batch {
        let (s, hw) = (self.s, self.pixels());
        let part = |v: &[f32], per: usize| v[i * per..(i + 1) * per].to_vec();
        Batch {
            b: 1,
            s,
            h: self.h,
            w: self.w,
            images: part(&self.images, s * 3 * hw),
            depths: part(&self.depths, s * hw),
            extrinsics: part(&self.extrinsics, s * 12),
            intrinsics: part(&self.intrinsics, s * 9),
            cam_points: part(&self.cam_points, s * hw * 3),
            world_points: part(&self.world_points, s * hw * 3),
            point_masks: self.point_masks[i * s * hw..(i + 1) * s * hw].to_vec(),
            is_sim: vec![self.is_sim[i]],
        }
    }

    pub fn pixels(&self) -> usize {
        self.h * self.w
    }

    /// Upstream `normalize_camera_extrinsics_and_points_batch`: every camera re-anchored to
    /// frame 0 (`E_i ← E_i·E_0⁻¹`, world points into frame 0's camera) and, with
    /// `scale_by_points`, everything divided by the mean distance of the valid world points
    /// (clamped to [1e-6, 1e6]). Metric-VGGT uses `scale_by_points = false`.
    pub fn normalize(&mut self, scale_by_points: bool) {
        let (s, hw) = (self.s, self.pixels());
        for bi in 0..self.b {
            let e0 = extr(&self.extrinsics[bi * s * 12..][..12]);
            let inv0 = e0.try_inverse().unwrap_or_else(Matrix4::identity);
            for si in 0..s {
                let o = (bi * s + si) * 12;
                let e = extr(&self.extrinsics[o..o + 12]) * inv0;
                for r in 0..3 {
                    for c in 0..4 {
                        self.extrinsics[o + r * 4 + c] = e[(r, c)] as f32;
                    }
                }
            }
            let r0 = e0.fixed_view::<3, 3>(0, 0).into_owned();
            let t0 = Vector3::new(e0[(0, 3)], e0[(1, 3)], e0[(2, 3)]);
            let wp = &mut self.world_points[bi * s * hw * 3..][..s * hw * 3];
            for p in wp.chunks_exact_mut(3) {
                let q = r0 * Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64) + t0;
                p.copy_from_slice(&[q.x as f32, q.y as f32, q.z as f32]);
            }
            if scale_by_points {
                let m = &self.point_masks[bi * s * hw..][..s * hw];
                let (mut sum, mut n) = (0.0f64, 0usize);
                for (p, &v) in wp.chunks_exact(3).zip(m) {
                    if v {
                        sum += ((p[0] as f64).powi(2) + (p[1] as f64).powi(2) + (p[2] as f64).powi(2)).sqrt();
                        n += 1;
                    }
                }
                let avg = (sum / (n as f64 + 1e-3)).clamp(1e-6, 1e6);
                let inv = 1.0 / avg;
                wp.iter_mut().for_each(|v| *v = (*v as f64 * inv) as f32);
                self.cam_points[bi * s * hw * 3..][..s * hw * 3].iter_mut().for_each(|v| *v = (*v as f64 * inv) as f32);
                self.depths[bi * s * hw..][..s * hw].iter_mut().for_each(|v| *v = (*v as f64 * inv) as f32);
                for si in 0..s {
                    for r in 0..3 {
                        let t = &mut self.extrinsics[(bi * s + si) * 12 + r * 4 + 3];
                        *t = (*t as f64 * inv) as f32;
                    }
                }
                // check_and_fix_inf_nan(hard_max=None): NaN/Inf → 0.
                for v in wp.iter_mut().chain(self.depths[bi * s * hw..][..s * hw].iter_mut()) {
                    if !v.is_finite() {
                        *v = 0.0;
                    }
                }
            }
        }
    }

    /// `[B, S, 9]` pose encoding of the (normalised) true cameras.
    pub fn pose_encoding(&self) -> Vec<f32> {
        let n = self.b * self.s;
        (0..n)
            .flat_map(|i| {
                let e = &self.extrinsics[i * 12..][..12];
                let k = &self.intrinsics[i * 9..][..9];
                pose_encoding(e, k, self.h, self.w)
            })
            .collect()
    }
}

/// `extri_intri_to_pose_encoding` for one camera: `[t, quaternion xyzw (w ≥ 0), fov_h, fov_w]`.
pub fn pose_encoding(e: &[f32], k: &[f32], h: usize, w: usize) -> [f32; 9] {
    let r = Matrix3::from_fn(|i, j| e[i * 4 + j] as f64);
    let q = mat_to_quat_xyzw(&r);
    let (fx, fy) = (k[0] as f64, k[4] as f64);
    let fov_h = 2.0 * ((h as f64 / 2.0) / fy).atan();
    let fov_w = 2.0 * ((w as f64 / 2.0) / fx).atan();
    [e[3], e[7], e[11], q[0] as f32, q[1] as f32, q[2] as f32, q[3] as f32, fov_h as f32, fov_w as f32]
}

/// Rotation matrix → quaternion (x, y, z, w) by the best-conditioned of the four candidate
/// formulas (the pytorch3d `matrix_to_quaternion` scheme VGGT uses), then w ≥ 0.
pub fn mat_to_quat_xyzw(m: &Matrix3<f64>) -> [f64; 4] {
    let (m00, m01, m02, m10, m11, m12, m20, m21, m22) =
        (m[(0, 0)], m[(0, 1)], m[(0, 2)], m[(1, 0)], m[(1, 1)], m[(1, 2)], m[(2, 0)], m[(2, 1)], m[(2, 2)]);
    let q_abs = [1.0 + m00 + m11 + m22, 1.0 + m00 - m11 - m22, 1.0 - m00 + m11 - m22, 1.0 - m00 - m11 + m22]
        .map(|v: f64| v.max(0.0).sqrt());
    // Candidates in (w, x, y, z).
    let cand = [
        [q_abs[0] * q_abs[0], m21 - m12, m02 - m20, m10 - m01],
        [m21 - m12, q_abs[1] * q_abs[1], m10 + m01, m02 + m20],
        [m02 - m20, m10 + m01, q_abs[2] * q_abs[2], m12 + m21],
        [m10 - m01, m20 + m02, m21 + m12, q_abs[3] * q_abs[3]],
    ];
    let best = (0..4).fold(0, |b, i| if q_abs[i] > q_abs[b] { i } else { b });
    let d = 2.0 * q_abs[best].max(0.1);
    let [w, x, y, z] = cand[best].map(|v| v / d);
    if w < 0.0 { [-x, -y, -z, -w] } else { [x, y, z, w] }
}
