//! The `real` flavour's sensor model: head depth with range-dependent noise, holes at depth
//! edges and on dark or specular surfaces, random dropouts, mm quantisation (by the PNG), and a
//! small hand-eye calibration drift on the reported extrinsics.

use super::raster::Render;
use crate::depth::DepthMap;
use crate::geom::Pose;
use nalgebra::{Translation3, UnitQuaternion, Vector3};
use rand::Rng;
use rand_distr::{Distribution, Normal};

/// Max sensing range of the simulated head depth camera (m).
pub const MAX_RANGE: f32 = 4.0;

/// Corrupt a clean render's depth like an active-stereo sensor.
pub fn sensor_depth(r: &Render, rng: &mut impl Rng) -> DepthMap {
    let (w, h) = (r.depth.width as usize, r.depth.height as usize);
    let clean = &r.depth.metres;
    let mut out = clean.clone();
    let unit = Normal::new(0.0f32, 1.0).expect("valid normal");
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            let z = clean[i];
            if z <= 0.0 || z > MAX_RANGE {
                out[i] = 0.0;
                continue;
            }
            let mut edge = 0.0f32;
            for (dx, dy) in [(1i64, 0i64), (-1, 0), (0, 1), (0, -1)] {
                let (nx, ny) = (x as i64 + dx, y as i64 + dy);
                if nx >= 0 && ny >= 0 && (nx as usize) < w && (ny as usize) < h {
                    edge = edge.max((clean[ny as usize * w + nx as usize] - z).abs());
                }
            }
            let c = &r.rgb.data[i * 3..i * 3 + 3];
            let lum = 0.299 * c[0] as f32 + 0.587 * c[1] as f32 + 0.114 * c[2] as f32;
            let p_hole = if edge > 0.04 { 0.7 } else { 0.0f32 }
                .max(if lum < 35.0 { 0.5 } else { 0.0 })
                .max(if r.specular[i] { 0.35 } else { 0.0 })
                .max(0.004);
            if rng.gen_range(0.0f32..1.0) < p_hole {
                out[i] = 0.0;
                continue;
            }
            let sigma = 0.0008 + 0.0022 * z * z;
            out[i] = (z + sigma * unit.sample(rng)).max(0.0);
        }
    }
    DepthMap { width: r.depth.width, height: r.depth.height, metres: out }
}

/// A constant calibration error for one camera: ~0.2° rotation, ~2 mm translation.
pub fn calibration_drift(rng: &mut impl Rng) -> Pose {
    let n = Normal::new(0.0, 1.0).expect("valid normal");
    let axis = Vector3::new(n.sample(rng), n.sample(rng), n.sample(rng));
    let rot = UnitQuaternion::from_scaled_axis(axis.normalize() * 0.2f64.to_radians());
    Pose::from_parts(Translation3::new(0.002 * n.sample(rng), 0.002 * n.sample(rng), 0.002 * n.sample(rng)), rot)
}
