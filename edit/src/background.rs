//! Background completion without any model. The edited scene needs depth behind where the
//! robot and the objects were; the authors get it from an image-editing API plus a second
//! Metric-VGGT pass. Here, from the source demo itself:
//! 1. temporal accumulation: samples of every view over the episode (every `stride` frames)
//!    where neither the robot (URDF-rendered mask, dilated) nor an object (its box, wherever it is
//!    in that frame) is — revealed whenever the arm or a lifted object moves away. The static head
//!    view keeps the per-pixel median; all views feed a 5 mm voxel cloud in world space;
//! 2. at composition time, holes on the table get the exact ray–table-plane depth;
//! 3. what is left is filled (`depthops`).
//!
//! For an externally inpainted background (any inpainter + any depth model), `plane_scale`
//! is the released RANSAC plane alignment: depth × |d_frame0| / |d_background| per camera.

use crate::cloud::{RobotParts, Unprojector, dilate, mask_of, render_robot};
use crate::plan::Planner;
use crate::plane::{Plane, RansacOptions, ransac};
use crate::robot::RobotModel;
use crate::segment::SceneSeg;
use crate::source::SourceDemo;
use nalgebra::{Point3, Vector3};
use rand::SeedableRng;
use rayon::prelude::*;
use std::collections::HashMap;

pub const VOXEL: f32 = 0.005;

pub struct Background {
    /// Per-pixel median of the head view's background samples (+inf where never seen).
    pub head: Vec<f32>,
    /// World points (voxel centroids) of the background seen by any view, grouped in cells.
    pub cloud: Vec<[f32; 3]>,
    /// Cells of `CELL` m: (centre, bounding radius, range in `cloud`), for frustum culling.
    cells: Vec<([f32; 3], f32, std::ops::Range<usize>)>,
    /// Head pixels never seen without robot or object in front.
    pub head_unseen: usize,
}

pub const CELL: f32 = 0.1;

impl Background {
    /// Splat the cloud into a view, skipping cells wholly outside its frustum.
    pub fn splat_into(&self, buf: &mut [f32], cam: &crate::depthops::Projector) {
        for (c, r, range) in &self.cells {
            if cam.sphere_visible(c, *r) {
                crate::depthops::splat(buf, cam, &self.cloud[range.clone()]);
            }
        }
    }
}

/// The objects' boxes at one source frame (their inverse motions computed once): whether a
/// world point lies in any of them.
pub struct ObjectsAt<'a> {
    seg: &'a SceneSeg,
    inv: Vec<data::geom::Pose>,
}

impl<'a> ObjectsAt<'a> {
    pub fn new(planner: &Planner, seg: &'a SceneSeg, s: usize) -> Self {
        let inv = (0..seg.objects.len()).map(|i| planner.object_source_motion(i, s).inverse()).collect();
        ObjectsAt { seg, inv }
    }
    pub fn contains(&self, p: &[f32; 3]) -> bool {
        let p = Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
        self.seg.objects.iter().zip(&self.inv).any(|(b, inv)| b.contains(&(inv * p)))
    }
}

pub fn build(src: &SourceDemo, robot: &RobotModel, seg: &SceneSeg, planner: &Planner, stride: usize) -> Background {
    let (w, h) = (src.width, src.height);
    let parts = RobotParts::new(robot);
    let frames: Vec<usize> = (0..src.n).step_by(stride.max(1)).collect();
    // Per sampled frame and view: background samples (pixel, depth, world point).
    let samples: Vec<[Vec<(u32, f32, [f32; 3])>; 3]> = frames
        .par_iter()
        .map(|&s| {
            let q = robot.values(&src.joints[s], src.head, src.waist, src.gripper[s]);
            std::array::from_fn(|c| {
                let rob = dilate(
                    &mask_of(&render_robot(robot, &parts, &q, &src.intrinsics[c], &src.c2w[s][c]), |_| true),
                    w,
                    h,
                    4,
                );
                let un = Unprojector::new(&src.intrinsics[c], &src.c2w[s][c]);
                let objects = ObjectsAt::new(planner, seg, s);
                let mut out = vec![];
                for (i, &z) in src.depth[s][c].iter().enumerate() {
                    if z <= 0.0 || rob[i] {
                        continue;
                    }
                    let p = un.at(i, z);
                    if !objects.contains(&p) {
                        out.push((i as u32, z, p));
                    }
                }
                out
            })
        })
        .collect();
    let mut per_pixel: Vec<Vec<f32>> = vec![vec![]; w * h];
    for f in &samples {
        for &(i, z, _) in &f[0] {
            per_pixel[i as usize].push(z);
        }
    }
    let head: Vec<f32> = per_pixel
        .into_par_iter()
        .map(|mut v| {
            if v.is_empty() {
                return f32::INFINITY;
            }
            v.sort_unstable_by(|a, b| a.total_cmp(b));
            v[v.len() / 2]
        })
        .collect();
    let points: Vec<[f32; 3]> = samples.iter().flat_map(|f| f.iter().flat_map(|v| v.iter().map(|x| x.2))).collect();
    Background::from_parts(head, &points)
}

impl Background {
    /// A background from a head-view depth image and world points (voxelised, celled).
    pub fn from_parts(head: Vec<f32>, points: &[[f32; 3]]) -> Background {
        let head_unseen = head.iter().filter(|v| !v.is_finite()).count();
        let mut vox: HashMap<[i32; 3], ([f32; 3], u32)> = HashMap::new();
        for p in points {
            let k = [(p[0] / VOXEL).floor() as i32, (p[1] / VOXEL).floor() as i32, (p[2] / VOXEL).floor() as i32];
            let e = vox.entry(k).or_insert(([0.0; 3], 0));
            for j in 0..3 {
                e.0[j] += p[j];
            }
            e.1 += 1;
        }
        let mut by_cell: HashMap<[i32; 3], Vec<[f32; 3]>> = HashMap::new();
        for (s, n) in vox.into_values() {
            let p = [s[0] / n as f32, s[1] / n as f32, s[2] / n as f32];
            by_cell
                .entry([(p[0] / CELL).floor() as i32, (p[1] / CELL).floor() as i32, (p[2] / CELL).floor() as i32])
                .or_default()
                .push(p);
        }
        let mut cloud = vec![];
        let mut cells = vec![];
        let mut keys: Vec<[i32; 3]> = by_cell.keys().copied().collect();
        keys.sort();
        for k in keys {
            let pts = &by_cell[&k];
            let c = [(k[0] as f32 + 0.5) * CELL, (k[1] as f32 + 0.5) * CELL, (k[2] as f32 + 0.5) * CELL];
            let start = cloud.len();
            cloud.extend_from_slice(pts);
            cells.push((c, CELL * 0.87, start..cloud.len()));
        }
        Background { head, cloud, cells, head_unseen }
    }
}

/// An externally inpainted background: `<dir>/{view}.png` (16-bit mm depth of the scene without
/// robot and objects, seen by the frame-0 cameras, from any inpainter + depth model), each view
/// rescaled by the released plane alignment against frame 0's table pixels.
pub fn external(src: &SourceDemo, seg: &SceneSeg, dir: &std::path::Path) -> crate::Result<(Background, [f64; 3])> {
    let mut head = vec![];
    let mut points = vec![];
    let mut scales = [1.0; 3];
    for (c, cam) in data::camera::CAMERAS.iter().enumerate() {
        let p = dir.join(format!("{cam}.png"));
        let d = data::depth::read_depth_png(&p, data::depth::DepthUnit::Millimetre)?;
        if d.width as usize != src.width || d.height as usize != src.height {
            return Err(crate::EditError::Input(
                p,
                format!("background depth is {}×{}, the source {}×{}", d.width, d.height, src.width, src.height),
            ));
        }
        let un = Unprojector::new(&src.intrinsics[c], &src.c2w[0][c]);
        let desk: Vec<bool> = src.depth[0][c]
            .iter()
            .enumerate()
            .map(|(i, &z)| z > 0.0 && seg.plane.signed_distance(&un.at(i, z)).abs() < 0.005)
            .collect();
        let s = plane_scale(&src.depth[0][c], &d.metres, &desk, &src.intrinsics[c])
            .ok_or_else(|| crate::EditError::Input(p.clone(), "no table plane in the background depth".into()))?;
        scales[c] = s;
        let scaled: Vec<f32> = d.metres.iter().map(|&z| if z > 0.0 { z * s as f32 } else { f32::INFINITY }).collect();
        for (i, &z) in scaled.iter().enumerate() {
            if z.is_finite() {
                points.push(un.at(i, z));
            }
        }
        if c == 0 {
            head = scaled;
        }
    }
    Ok((Background::from_parts(head, &points), scales))
}

/// Fill holes (+inf) of a depth image with the ray–plane depth where the ray meets the table
/// inside its extent. Returns the number of pixels set.
pub fn plane_complete(
    d: &mut [f32],
    k: &data::geom::Intrinsics,
    c2w: &data::geom::Pose,
    plane: &Plane,
    table_xy: [f64; 4],
) -> usize {
    let w = k.width as usize;
    let o = c2w.translation.vector;
    let r = c2w.rotation.to_rotation_matrix();
    let mut n = 0;
    for (y, row) in d.chunks_exact_mut(w).enumerate() {
        let dy = (y as f64 - k.ppy) / k.fy;
        for (x, z) in row.iter_mut().enumerate() {
            if z.is_finite() {
                continue;
            }
            let dir = r * Vector3::new((x as f64 - k.ppx) / k.fx, dy, 1.0);
            if let Some(t) = plane.ray(&o, &dir) {
                let p = o + dir * t;
                if p.x > table_xy[0] && p.x < table_xy[1] && p.y > table_xy[2] && p.y < table_xy[3] {
                    *z = t as f32;
                    n += 1;
                }
            }
        }
    }
    n
}

/// The released background scale: fit a plane to the desk pixels of frame 0 and of the
/// external background (both unprojected in the same camera), return |d_frame0| / |d_bg|.
pub fn plane_scale(frame0: &[f32], background: &[f32], desk: &[bool], k: &data::geom::Intrinsics) -> Option<f64> {
    let pts = |d: &[f32]| -> Vec<[f32; 3]> {
        let un = Unprojector::new(k, &data::geom::Pose::identity());
        d.iter()
            .enumerate()
            .filter(|(i, z)| desk[*i] && **z > 0.0 && z.is_finite())
            .map(|(i, &z)| un.at(i, z))
            .collect()
    };
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let opt = RansacOptions { threshold: 0.001 * 5.0, iterations: 1000 };
    let (a, _) = ransac(&pts(frame0), &opt, -Vector3::z(), &mut rng)?;
    let (b, _) = ransac(&pts(background), &opt, -Vector3::z(), &mut rng)?;
    (b.d.abs() > 1e-9).then(|| a.d.abs() / b.d.abs())
}

#[cfg(test)]
mod tests {
    use super::*;
    use data::geom::{Intrinsics, Pose};

    #[test]
    fn plane_completion_and_scale_recover_a_table() {
        let k = Intrinsics { fx: 200.0, fy: 200.0, ppx: 80.0, ppy: 60.0, width: 160, height: 120 };
        // Camera 1 m above a table at z = 0.7, looking straight down (OpenCV: z forward = −world z).
        let c2w = Pose::from_parts(
            nalgebra::Translation3::new(0.5, 0.0, 1.7),
            nalgebra::UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0),
        );
        let plane = Plane { n: [0.0, 0.0, 1.0], d: -0.7 };
        let mut d = vec![f32::INFINITY; 160 * 120];
        let n = plane_complete(&mut d, &k, &c2w, &plane, [0.0, 1.0, -0.1, 1.0]);
        assert!(n > 0 && n < 160 * 120, "{n}");
        assert!(d.iter().filter(|z| z.is_finite()).all(|z| (z - 1.0).abs() < 1e-5));
        // Table extent cuts off the y < −0.1 part of the image.
        assert!(!d[0].is_finite() || !d[160 * 120 - 1].is_finite());
        let frame0 = vec![1.0f32; 160 * 120];
        let bg = vec![0.8f32; 160 * 120];
        let s = plane_scale(&frame0, &bg, &vec![true; 160 * 120], &k).unwrap();
        assert!((s - 1.25).abs() < 1e-3, "{s}");
    }
}
