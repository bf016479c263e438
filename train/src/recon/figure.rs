//! The point-cloud comparison picture (the paper's Figure 6, at our scale): for one held-out
//! sample, the true point cloud and each model's, every view's depth unprojected with the
//! model's own predicted cameras into the first camera's frame, rendered side by side from
//! the same oblique virtual camera with a z-buffer, coloured by the input images.

use super::eval::decode_pose;
use super::gt::Batch;
use image::{Rgb, RgbImage};
use nalgebra::{Matrix3, Rotation3, Vector3};

/// Coloured points `(xyz in camera-0 frame, rgb)` from per-view depth and camera-from-world
/// extrinsics `[S, 3, 4]`.
pub fn points(b: &Batch, depth: &[f32], extr: &[[f32; 12]]) -> Vec<(Vector3<f64>, [u8; 3])> {
    let (s, h, w) = (b.s, b.h, b.w);
    let hw = h * w;
    let mut out = vec![];
    for v in 0..s {
        let k = &b.intrinsics[v * 9..][..9];
        let e = &extr[v];
        let r = Matrix3::from_fn(|i, j| e[i * 4 + j] as f64);
        let t = Vector3::new(e[3] as f64, e[7] as f64, e[11] as f64);
        let (rt, c) = (r.transpose(), -(r.transpose() * t));
        for y in (0..h).step_by(1) {
            for x in 0..w {
                let i = v * hw + y * w + x;
                let z = depth[i] as f64;
                if z <= 1e-6 || !b.point_masks[i] {
                    continue;
                }
                let p = Vector3::new(
                    (x as f64 - k[2] as f64) * z / k[0] as f64,
                    (y as f64 - k[5] as f64) * z / k[4] as f64,
                    z,
                );
                let img = &b.images[v * 3 * hw..][..3 * hw];
                let col = [0, 1, 2].map(|ch| (img[ch * hw + y * w + x] * 255.0).round().clamp(0.0, 255.0) as u8);
                out.push((rt * p + c, col));
            }
        }
    }
    out
}

/// Extrinsics `[S][12]` decoded from pose encodings `[S·9]`.
pub fn extrinsics_from_pose(pose: &[f32], s: usize) -> Vec<[f32; 12]> {
    (0..s)
        .map(|v| {
            let (r, t) = decode_pose(&pose[v * 9..][..9]);
            let mut e = [0f32; 12];
            for i in 0..3 {
                for j in 0..3 {
                    e[i * 4 + j] = r[(i, j)] as f32;
                }
                e[i * 4 + 3] = t[i] as f32;
            }
            e
        })
        .collect()
}

/// Render panels of point clouds with titles drawn by `label` into one PNG-able image.
pub fn render(
    panels: &[(String, Vec<(Vector3<f64>, [u8; 3])>)],
    size: u32,
    label: &dyn Fn(&mut RgbImage, u32, u32, &str),
) -> RgbImage {
    let mut img = RgbImage::from_pixel(size * panels.len() as u32, size + 16, Rgb([255, 255, 255]));
    // Virtual camera: look at the centroid of the true cloud from above-behind, 35° down.
    let centre = panels.first().map_or(Vector3::new(0.0, 0.0, 1.0), |p| {
        p.1.iter().map(|q| q.0).sum::<Vector3<f64>>() / p.1.len().max(1) as f64
    });
    let rot = Rotation3::from_euler_angles(-35f64.to_radians(), 25f64.to_radians(), 0.0);
    let f = size as f64 * 0.9;
    for (pi, (title, pts)) in panels.iter().enumerate() {
        let mut zbuf = vec![f64::INFINITY; (size * size) as usize];
        for (p, col) in pts {
            let q = rot * (p - centre) + Vector3::new(0.0, 0.0, 1.2);
            if q.z <= 0.05 {
                continue;
            }
            let (u, v) = (f * q.x / q.z + size as f64 / 2.0, f * q.y / q.z + size as f64 / 2.0);
            for (du, dv) in [(0i64, 0i64), (1, 0), (0, 1), (1, 1)] {
                let (x, y) = (u as i64 + du, v as i64 + dv);
                if x < 0 || y < 0 || x >= size as i64 || y >= size as i64 {
                    continue;
                }
                let k = (y as u32 * size + x as u32) as usize;
                if q.z < zbuf[k] {
                    zbuf[k] = q.z;
                    img.put_pixel(pi as u32 * size + x as u32, y as u32 + 16, Rgb(*col));
                }
            }
        }
        label(&mut img, pi as u32 * size + 4, 4, title);
    }
    img
}
