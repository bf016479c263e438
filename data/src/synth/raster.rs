//! A CPU z-buffer rasteriser: RGB (Lambert + ambient, procedural textures), metric z-depth and
//! per-pixel instance ids, for a pinhole camera in OpenCV axes. Pixel (i, j) samples the ray
//! through u = i, v = j, the convention of `Intrinsics::project`. Triangles are clipped at the
//! near plane, so depth is exact (perspective-correct) everywhere.

use super::mesh::{Texture, Triangle};
use crate::depth::DepthMap;
use crate::geom::{Intrinsics, Pose};
use crate::video::RgbFrame;
use nalgebra::{Point3, Vector3};

pub const NEAR: f64 = 0.02;

#[derive(Clone, Copy, Debug)]
pub struct Light {
    /// Direction the light travels (world), normalised.
    pub dir: Vector3<f64>,
    pub intensity: f32,
    pub ambient: f32,
    /// Background colour (where nothing is hit).
    pub sky: [f32; 3],
}

pub struct Render {
    pub rgb: RgbFrame,
    /// z-depth in metres, 0 where nothing was hit.
    pub depth: DepthMap,
    /// Instance id per pixel, 0 = background.
    pub instance: Vec<u16>,
    /// Whether the visible surface is specular (for sensor-noise simulation).
    pub specular: Vec<bool>,
}

fn shade(t: &Triangle, world: &Point3<f64>, n: &Vector3<f64>, light: &Light) -> [f32; 3] {
    let m = t.material;
    let mut c = m.albedo;
    match m.texture {
        Texture::Plain => {}
        Texture::Wood { period } => {
            let s = ((world.x / period + 0.3 * (world.y * 7.0).sin()) * std::f64::consts::TAU).sin() as f32;
            let k = 0.82 + 0.18 * s;
            c = [c[0] * k, c[1] * k, c[2] * k];
        }
        Texture::Checker { cell, other } => {
            let a = (world.x / cell).floor() as i64 + (world.y / cell).floor() as i64;
            if a.rem_euclid(2) == 1 {
                c = other;
            }
        }
    }
    let lambert = (-n.dot(&light.dir)).abs() as f32;
    let k = light.ambient + light.intensity * lambert;
    [(c[0] * k).min(1.0), (c[1] * k).min(1.0), (c[2] * k).min(1.0)]
}

/// A camera-space triangle projected to pixels: its screen vertices, signed area and the
/// pixel bounding box clipped to a `w`×`h` image (inclusive), or None when degenerate or off
/// screen. Shared by this renderer and `edit`'s depth rasteriser.
pub struct ScreenTri {
    pub s: [(f64, f64); 3],
    pub area: f64,
    pub x: (i64, i64),
    pub y: (i64, i64),
}

pub fn project_tri(cam: &[Point3<f64>; 3], k: &Intrinsics, (w, h): (i64, i64)) -> Option<ScreenTri> {
    let s: [(f64, f64); 3] = cam.map(|p| (k.fx * p.x / p.z + k.ppx, k.fy * p.y / p.z + k.ppy));
    let area = (s[1].0 - s[0].0) * (s[2].1 - s[0].1) - (s[1].1 - s[0].1) * (s[2].0 - s[0].0);
    if area.abs() < 1e-12 {
        return None;
    }
    let lo = |f: fn(&(f64, f64)) -> f64| s.iter().map(f).fold(f64::INFINITY, f64::min).ceil().max(0.0) as i64;
    let hi = |f: fn(&(f64, f64)) -> f64, n: i64| {
        s.iter().map(f).fold(f64::NEG_INFINITY, f64::max).floor().min(n as f64 - 1.0) as i64
    };
    let (x, y) = ((lo(|p| p.0), hi(|p| p.0, w)), (lo(|p| p.1), hi(|p| p.1, h)));
    (x.0 <= x.1 && y.0 <= y.1).then_some(ScreenTri { s, area, x, y })
}

/// Clip a camera-space triangle against z = NEAR; returns 0, 1 or 2 triangles.
pub fn clip_near(v: [Point3<f64>; 3]) -> Vec<[Point3<f64>; 3]> {
    let inside: Vec<bool> = v.iter().map(|p| p.z >= NEAR).collect();
    let n_in = inside.iter().filter(|b| **b).count();
    if n_in == 3 {
        return vec![v];
    }
    if n_in == 0 {
        return vec![];
    }
    let mut poly = vec![];
    for i in 0..3 {
        let (a, b) = (v[i], v[(i + 1) % 3]);
        if a.z >= NEAR {
            poly.push(a);
        }
        if (a.z >= NEAR) != (b.z >= NEAR) {
            let t = (NEAR - a.z) / (b.z - a.z);
            poly.push(a + (b - a) * t);
        }
    }
    (1..poly.len() - 1).map(|k| [poly[0], poly[k], poly[k + 1]]).collect()
}

/// Render `tris` seen from camera `c2w` with intrinsics `k`.
pub fn render(tris: &[Triangle], k: &Intrinsics, c2w: &Pose, light: &Light) -> Render {
    let (w, h) = (k.width as usize, k.height as usize);
    let w2c = c2w.inverse();
    let mut zbuf = vec![f64::INFINITY; w * h];
    let mut rgb = RgbFrame::new(k.width, k.height);
    let mut instance = vec![0u16; w * h];
    let mut specular = vec![false; w * h];
    let sky = [(light.sky[0] * 255.0) as u8, (light.sky[1] * 255.0) as u8, (light.sky[2] * 255.0) as u8];
    for px in rgb.data.chunks_exact_mut(3) {
        px.copy_from_slice(&sky);
    }
    for t in tris {
        let nw = (t.v[1] - t.v[0]).cross(&(t.v[2] - t.v[0]));
        if nw.norm() < 1e-14 {
            continue;
        }
        let nw = nw.normalize();
        let cam = [w2c * t.v[0], w2c * t.v[1], w2c * t.v[2]];
        if cam.iter().all(|p| p.z < NEAR) {
            continue;
        }
        let flat_colour = matches!(t.material.texture, Texture::Plain).then(|| shade(t, &t.v[0], &nw, light));
        for ct in clip_near(cam) {
            let Some(ScreenTri { s, area, x: (minx, maxx), y: (miny, maxy) }) =
                project_tri(&ct, k, (w as i64, h as i64))
            else {
                continue;
            };
            let inv_z = [1.0 / ct[0].z, 1.0 / ct[1].z, 1.0 / ct[2].z];
            for y in miny..=maxy {
                let py = y as f64;
                for x in minx..=maxx {
                    let px = x as f64;
                    let e0 = ((s[2].0 - s[1].0) * (py - s[1].1) - (s[2].1 - s[1].1) * (px - s[1].0)) / area;
                    let e1 = ((s[0].0 - s[2].0) * (py - s[2].1) - (s[0].1 - s[2].1) * (px - s[2].0)) / area;
                    let e2 = 1.0 - e0 - e1;
                    if e0 < 0.0 || e1 < 0.0 || e2 < 0.0 {
                        continue;
                    }
                    let iz = e0 * inv_z[0] + e1 * inv_z[1] + e2 * inv_z[2];
                    let z = 1.0 / iz;
                    let idx = y as usize * w + x as usize;
                    if z >= zbuf[idx] {
                        continue;
                    }
                    zbuf[idx] = z;
                    let c = match flat_colour {
                        Some(c) => c,
                        None => {
                            // Perspective-correct world position of the sample.
                            let pc = Point3::from(
                                (ct[0].coords * (e0 * inv_z[0])
                                    + ct[1].coords * (e1 * inv_z[1])
                                    + ct[2].coords * (e2 * inv_z[2]))
                                    * z,
                            );
                            shade(t, &(c2w * pc), &nw, light)
                        }
                    };
                    let o = idx * 3;
                    rgb.data[o] = (c[0] * 255.0) as u8;
                    rgb.data[o + 1] = (c[1] * 255.0) as u8;
                    rgb.data[o + 2] = (c[2] * 255.0) as u8;
                    instance[idx] = t.instance;
                    specular[idx] = t.material.specular;
                }
            }
        }
    }
    let metres = zbuf.iter().map(|z| if z.is_finite() { *z as f32 } else { 0.0 }).collect();
    Render { rgb, depth: DepthMap { width: k.width, height: k.height, metres }, instance, specular }
}

#[cfg(test)]
mod tests {
    use super::super::mesh::{Material, cuboid, place};
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    fn cam_looking_down(height: f64) -> Pose {
        // OpenCV camera whose z axis points to world −z (x right = world x, y down = world −y).
        Pose::from_parts(
            Translation3::new(0.0, 0.0, height),
            UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0),
        )
    }

    #[test]
    fn depth_of_a_tilted_plane_and_a_box_is_analytic() {
        let k = Intrinsics { fx: 200.0, fy: 260.0, ppx: 80.3, ppy: 59.7, width: 160, height: 120 };
        let light = Light { dir: Vector3::new(0.0, 0.0, -1.0), intensity: 0.8, ambient: 0.2, sky: [0.0; 3] };
        // A large tilted plane through the origin: z = 0.2·x.
        let tilt = UnitQuaternion::from_euler_angles(0.0, -0.2f64.atan(), 0.0);
        let mut tris = vec![];
        place(
            &mut tris,
            &cuboid([20.0, 20.0, 1e-6]),
            &Pose::from_parts(Translation3::identity(), tilt),
            Material::plain([0.5; 3]),
            1,
        );
        // A box 0.2×0.3×0.25 standing on the origin.
        place(
            &mut tris,
            &cuboid([0.2, 0.3, 0.25]),
            &Pose::from_parts(Translation3::new(0.0, 0.0, 0.125 + 0.5), UnitQuaternion::identity()),
            Material::plain([0.9; 3]),
            2,
        );
        let c2w = cam_looking_down(1.5);
        let r = render(&tris, &k, &c2w, &light);
        let mut checked = (0, 0);
        for y in 0..120u32 {
            for x in 0..160u32 {
                let d = r.depth.at(x, y) as f64;
                let id = r.instance[(y * 160 + x) as usize];
                let ray = c2w.rotation * Vector3::new((x as f64 - k.ppx) / k.fx, (y as f64 - k.ppy) / k.fy, 1.0);
                let o = c2w.translation.vector;
                if id == 2 {
                    // Top face of the box at world z = 0.625 + 0.125 = 0.75 (camera looks straight down).
                    let top = (o.z - 0.75) / -ray.z;
                    if (top - d).abs() < 1e-4 {
                        checked.1 += 1;
                    }
                } else if id == 1 {
                    // Plane z = 0.2·x: solve o + t·ray on the plane; depth is t (ray has unit z in camera).
                    let t = (o.z - 0.2 * o.x) / (0.2 * ray.x - ray.z);
                    assert!((t - d).abs() < 1e-4, "plane depth {d} vs analytic {t} at ({x},{y})");
                    checked.0 += 1;
                }
            }
        }
        assert!(checked.0 > 5000 && checked.1 > 1000, "{checked:?}");
        // Every box pixel is its top face (seen straight down).
        assert_eq!(checked.1, r.instance.iter().filter(|&&i| i == 2).count());
    }
}
