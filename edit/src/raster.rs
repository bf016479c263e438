//! A lean CPU z-buffer rasteriser for depth and a per-pixel part id (robot links), pinhole
//! camera in OpenCV axes; pixel (i, j) samples the ray through u = i, v = j, the convention of
//! `Intrinsics::project` and of the synthetic world's renderer. Triangles are clipped at the near
//! plane; depth is interpolated perspective-correctly (1/z is affine in screen space).

use crate::robot::Tri;
use data::geom::{Intrinsics, Pose};
use data::synth::raster::{ScreenTri, project_tri};

/// The near plane (shared with the synthetic world's renderer, whose clipping this uses).
pub const NEAR: f64 = data::synth::raster::NEAR;

/// Depth (metres, +inf where empty) and part id (`u16::MAX` where empty).
pub struct DepthId {
    pub width: usize,
    pub height: usize,
    pub depth: Vec<f32>,
    pub id: Vec<u16>,
}

pub const NO_ID: u16 = u16::MAX;

impl DepthId {
    pub fn new(width: usize, height: usize) -> Self {
        DepthId { width, height, depth: vec![f32::INFINITY; width * height], id: vec![NO_ID; width * height] }
    }
    pub fn covered(&self, i: usize) -> bool {
        self.id[i] != NO_ID
    }
}

/// Rasterise world-space triangles tagged with ids into `buf` (z-test against what is there).
pub fn rasterise(buf: &mut DepthId, tris: &[(Tri, u16)], k: &Intrinsics, c2w: &Pose) {
    let w2c = c2w.inverse();
    let (w, h) = (buf.width as i64, buf.height as i64);
    for (t, id) in tris {
        let cam = t.map(|p| w2c * p);
        if cam.iter().all(|p| p.z < NEAR) {
            continue;
        }
        for ct in &data::synth::raster::clip_near(cam) {
            let Some(ScreenTri { s, area, x: (minx, maxx), y: (miny, maxy) }) = project_tri(ct, k, (w, h)) else {
                continue;
            };
            let iz = ct.map(|p| 1.0 / p.z);
            let inv_area = 1.0 / area;
            for y in miny..=maxy {
                let py = y as f64;
                for x in minx..=maxx {
                    let px = x as f64;
                    let w0 = ((s[1].0 - px) * (s[2].1 - py) - (s[1].1 - py) * (s[2].0 - px)) * inv_area;
                    let w1 = ((s[2].0 - px) * (s[0].1 - py) - (s[2].1 - py) * (s[0].0 - px)) * inv_area;
                    let w2 = 1.0 - w0 - w1;
                    if w0 < 0.0 || w1 < 0.0 || w2 < 0.0 {
                        continue;
                    }
                    let z = (1.0 / (w0 * iz[0] + w1 * iz[1] + w2 * iz[2])) as f32;
                    let i = (y * w + x) as usize;
                    if z < buf.depth[i] {
                        buf.depth[i] = z;
                        buf.id[i] = *id;
                    }
                }
            }
        }
    }
}

/// Render triangles into a fresh buffer.
pub fn render(tris: &[(Tri, u16)], k: &Intrinsics, c2w: &Pose) -> DepthId {
    let mut b = DepthId::new(k.width as usize, k.height as usize);
    rasterise(&mut b, tris, k, c2w);
    b
}

#[cfg(test)]
mod tests {
    use super::*;
    use data::synth::mesh::sphere;

    #[test]
    fn depth_matches_the_synthetic_world_renderer_and_geometry() {
        let k = Intrinsics { fx: 300.0, fy: 280.0, ppx: 160.0, ppy: 120.0, width: 320, height: 240 };
        let c2w = Pose::translation(0.0, 0.0, -1.0);
        let tris: Vec<(Tri, u16)> = sphere(0.1, 24).into_iter().map(|t| (t, 7)).collect();
        let r = render(&tris, &k, &c2w);
        // The ray through the principal point hits the sphere's front pole at z ≈ 0.9 m.
        let c = 120 * 320 + 160;
        assert_eq!(r.id[c], 7);
        assert!((r.depth[c] - 0.9).abs() < 2e-3, "{}", r.depth[c]);
        assert!(!r.covered(0));
        // Same pixels and depths as the synthetic world's full renderer.
        let mut mt = vec![];
        data::synth::mesh::place(
            &mut mt,
            &sphere(0.1, 24),
            &Pose::identity(),
            data::synth::mesh::Material::plain([0.5; 3]),
            7,
        );
        let light = data::synth::raster::Light {
            dir: nalgebra::Vector3::new(0.0, 0.0, 1.0),
            intensity: 1.0,
            ambient: 0.0,
            sky: [0.0; 3],
        };
        let full = data::synth::raster::render(&mt, &k, &c2w, &light);
        let mut diff = 0usize;
        for i in 0..320 * 240 {
            let a = if r.covered(i) { r.depth[i] } else { 0.0 };
            if (a - full.depth.metres[i]).abs() > 1e-4 {
                diff += 1;
            }
        }
        assert!(diff < 20, "{diff} pixels differ");
    }
}
