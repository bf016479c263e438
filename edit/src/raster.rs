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
                let Some((x0, x1)) = row_span(&s, area, py, (minx, maxx)) else { continue };
                for x in x0..=x1 {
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

/// The columns of row `py` inside the bounding box where the triangle may cover a pixel: each
/// edge function is linear in the column, so its sign changes at one crossing; the span is
/// widened by a pixel on both sides (the per-pixel test below stays the exact one, so the
/// pixels covered are the same as scanning the whole box). `None` when the row misses it.
fn row_span(s: &[(f64, f64); 3], area: f64, py: f64, (minx, maxx): (i64, i64)) -> Option<(i64, i64)> {
    let (mut lo, mut hi) = (minx as f64, maxx as f64);
    for (p, q) in [(1, 2), (2, 0), (0, 1)] {
        // e(px) = (s_p.x − px)(s_q.y − py) − (s_p.y − py)(s_q.x − px) = a·px + b; the pixel
        // needs e·sign(area) ≥ 0.
        let a = ((s[p].1 - py) - (s[q].1 - py)) * area.signum();
        let b = (s[p].0 * (s[q].1 - py) - (s[p].1 - py) * s[q].0) * area.signum();
        // A near-horizontal edge (|a| < 1/2 px per px) bounds nothing here (ill-conditioned).
        if a >= 0.5 {
            lo = lo.max(-b / a);
        } else if a <= -0.5 {
            hi = hi.min(-b / a);
        }
    }
    let (x0, x1) = ((lo.floor() as i64 - 1).max(minx), (hi.ceil() as i64 + 1).min(maxx));
    (x0 <= x1).then_some((x0, x1))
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
    fn row_spans_cover_every_pixel_of_the_whole_box_scan() {
        // Random triangles, slivers and near-horizontal edges included: the spans must keep
        // every pixel the exact test accepts over the whole bounding box.
        let k = Intrinsics { fx: 200.0, fy: 200.0, ppx: 32.0, ppy: 24.0, width: 64, height: 48 };
        let mut state = 7u64;
        let mut rnd = || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut checked = 0;
        for t in 0..3000 {
            let mut v: [nalgebra::Point3<f64>; 3] =
                std::array::from_fn(|_| nalgebra::Point3::new(rnd() * 0.4 - 0.2, rnd() * 0.3 - 0.15, 1.0 + rnd()));
            if t % 3 == 0 {
                v[2].y = v[1].y + (rnd() - 0.5) * 1e-4;
            }
            let Some(ScreenTri { s, area, x, y }) = project_tri(&v, &k, (64, 48)) else { continue };
            let inv_area = 1.0 / area;
            for py in y.0..=y.1 {
                let span = row_span(&s, area, py as f64, x);
                for px in x.0..=x.1 {
                    let (fx, fy) = (px as f64, py as f64);
                    let w0 = ((s[1].0 - fx) * (s[2].1 - fy) - (s[1].1 - fy) * (s[2].0 - fx)) * inv_area;
                    let w1 = ((s[2].0 - fx) * (s[0].1 - fy) - (s[2].1 - fy) * (s[0].0 - fx)) * inv_area;
                    if w0 >= 0.0 && w1 >= 0.0 && 1.0 - w0 - w1 >= 0.0 {
                        checked += 1;
                        assert!(
                            span.is_some_and(|(a, b)| a <= px && px <= b),
                            "triangle {t}: ({px}, {py}) outside {span:?}"
                        );
                    }
                }
            }
        }
        assert!(checked > 10_000, "{checked}");
    }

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
