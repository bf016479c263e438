//! Point clouds: unprojection of per-view depth into the world frame (pixel grid u = 0…W−1 as
//! released, no +0.5), robot masks rendered from the URDF at the source joints, mask dilation,
//! voxel connected components (the DBSCAN filter of the released code, on a grid) and binary PLY.

use crate::raster::{self, DepthId, NO_ID};
use crate::robot::RobotModel;
use data::geom::{Intrinsics, Pose};
use data::robot::JointValues;
use std::collections::HashMap;
use std::io::Write;
use std::path::Path;

/// World point of pixel `i` at depth `z` (OpenCV camera, c2w).
#[inline]
pub fn unproject(k: &Intrinsics, c2w: &Pose, width: usize, i: usize, z: f32) -> [f32; 3] {
    let (u, v) = ((i % width) as f64, (i / width) as f64);
    let p = c2w * k.unproject(u, v, z as f64);
    [p.x as f32, p.y as f32, p.z as f32]
}

/// A fast unprojector (the c2w transform in f32 and the inverse intrinsics).
#[derive(Clone, Copy)]
pub struct Unprojector {
    c2w: Affine32,
    ifx: f32,
    ify: f32,
    cx: f32,
    cy: f32,
    width: usize,
}

impl Unprojector {
    pub fn new(k: &Intrinsics, c2w: &Pose) -> Self {
        Unprojector {
            c2w: Affine32::new(c2w),
            ifx: 1.0 / k.fx as f32,
            ify: 1.0 / k.fy as f32,
            cx: k.ppx as f32,
            cy: k.ppy as f32,
            width: k.width as usize,
        }
    }
    #[inline]
    pub fn at(&self, i: usize, z: f32) -> [f32; 3] {
        self.at_xy(i % self.width, i / self.width, z)
    }
    /// `at` of pixel (column `x`, row `y`), without the division.
    #[inline]
    pub fn at_xy(&self, x: usize, y: usize, z: f32) -> [f32; 3] {
        let x = (x as f32 - self.cx) * z * self.ifx;
        let y = (y as f32 - self.cy) * z * self.ify;
        self.c2w.apply(&[x, y, z])
    }
}

/// A rigid transform as f32 rows, for transforming many points.
#[derive(Clone, Copy, Debug)]
pub struct Affine32 {
    pub(crate) r: [[f32; 3]; 3],
    pub(crate) t: [f32; 3],
}

impl Affine32 {
    pub fn new(p: &Pose) -> Self {
        let m = p.rotation.to_rotation_matrix().into_inner();
        let t = p.translation.vector;
        Affine32 {
            r: std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)] as f32)),
            t: [t.x as f32, t.y as f32, t.z as f32],
        }
    }
    #[inline]
    pub fn apply(&self, p: &[f32; 3]) -> [f32; 3] {
        let r = &self.r;
        [
            r[0][0] * p[0] + r[0][1] * p[1] + r[0][2] * p[2] + self.t[0],
            r[1][0] * p[0] + r[1][1] * p[1] + r[1][2] * p[2] + self.t[1],
            r[2][0] * p[0] + r[2][1] * p[1] + r[2][2] * p[2] + self.t[2],
        ]
    }
}

/// A box given in a local frame (`world_from_local` maps it into the world), with its world AABB
/// for a cheap first test.
#[derive(Clone, Copy, Debug)]
pub struct PosedBox {
    to_local: Affine32,
    min: [f32; 3],
    max: [f32; 3],
    wmin: [f32; 3],
    wmax: [f32; 3],
}

impl PosedBox {
    pub fn new(world_from_local: &Pose, min: [f64; 3], max: [f64; 3]) -> Self {
        let mut wmin = [f32::INFINITY; 3];
        let mut wmax = [f32::NEG_INFINITY; 3];
        for i in 0..8 {
            let c = nalgebra::Point3::new(
                [min[0], max[0]][i & 1],
                [min[1], max[1]][(i >> 1) & 1],
                [min[2], max[2]][(i >> 2) & 1],
            );
            let p = world_from_local * c;
            for k in 0..3 {
                wmin[k] = wmin[k].min(p[k] as f32);
                wmax[k] = wmax[k].max(p[k] as f32);
            }
        }
        PosedBox {
            to_local: Affine32::new(&world_from_local.inverse()),
            min: min.map(|v| v as f32),
            max: max.map(|v| v as f32),
            wmin,
            wmax,
        }
    }
    #[inline]
    pub fn contains(&self, p: &[f32; 3]) -> bool {
        if (0..3).any(|k| p[k] <= self.wmin[k] || p[k] >= self.wmax[k]) {
            return false;
        }
        let l = self.to_local.apply(p);
        (0..3).all(|k| l[k] > self.min[k] && l[k] < self.max[k])
    }
}

/// Ids of a robot render: arm links of the left arm, the right arm, then the grippers.
pub struct RobotParts {
    pub links: Vec<String>,
    /// Arm (0 left, 1 right) of each link and whether it is a gripper link.
    pub owner: Vec<(usize, bool)>,
}

impl RobotParts {
    pub fn new(robot: &RobotModel) -> Self {
        let mut links = vec![];
        let mut owner = vec![];
        for gripper in [false, true] {
            for (a, arm) in robot.arms.iter().enumerate() {
                for l in if gripper { &arm.gripper_links } else { &arm.arm_links } {
                    links.push(l.clone());
                    owner.push((a, gripper));
                }
            }
        }
        RobotParts { links, owner }
    }
    pub fn is_gripper(&self, id: u16) -> Option<usize> {
        self.owner.get(id as usize).and_then(|&(a, g)| g.then_some(a))
    }
    pub fn is_arm(&self, id: u16) -> bool {
        self.owner.get(id as usize).is_some_and(|&(_, g)| !g)
    }
}

/// Render arm and gripper links at `q` into one camera.
pub fn render_robot(robot: &RobotModel, parts: &RobotParts, q: &JointValues, k: &Intrinsics, c2w: &Pose) -> DepthId {
    raster::render(&robot.posed_triangles(q, &parts.links), k, c2w)
}

/// Grow the set pixels of `mask` by `r` pixels (square structuring element).
pub fn dilate(mask: &[bool], w: usize, h: usize, r: usize) -> Vec<bool> {
    if r == 0 {
        return mask.to_vec();
    }
    let mut rows = vec![false; w * h];
    for y in 0..h {
        if !mask[y * w..(y + 1) * w].iter().any(|b| *b) {
            continue;
        }
        let mut since: i64 = i64::MAX / 2;
        for x in 0..w {
            since = if mask[y * w + x] { 0 } else { since + 1 };
            if since <= r as i64 {
                rows[y * w + x] = true;
            }
        }
        since = i64::MAX / 2;
        for x in (0..w).rev() {
            since = if mask[y * w + x] { 0 } else { since + 1 };
            if since <= r as i64 {
                rows[y * w + x] = true;
            }
        }
    }
    let mut out = vec![false; w * h];
    for x in 0..w {
        let mut since: i64 = i64::MAX / 2;
        for y in 0..h {
            since = if rows[y * w + x] { 0 } else { since + 1 };
            if since <= r as i64 {
                out[y * w + x] = true;
            }
        }
        since = i64::MAX / 2;
        for y in (0..h).rev() {
            since = if rows[y * w + x] { 0 } else { since + 1 };
            if since <= r as i64 {
                out[y * w + x] = true;
            }
        }
    }
    out
}

/// Minimum of `d` over a (2r+1)² window (separable); +inf stays where nothing is near. Used to
/// carry a rendered surface's depth onto the dilated rim of its mask.
pub fn min_filter(d: &[f32], w: usize, h: usize, r: usize) -> Vec<f32> {
    if r == 0 {
        return d.to_vec();
    }
    let mut out = vec![f32::INFINITY; w * h];
    let Some((x0, x1, y0, y1)) = crate::depthops::finite_bbox(d, w, h, r) else { return out };
    // Separable, one shift at a time over whole row slices (vectorised): min is exact, so the
    // order of the taps does not matter.
    let mut rows = vec![f32::INFINITY; w * h];
    for y in y0..=y1 {
        let (src, dst) = (&d[y * w..(y + 1) * w], &mut rows[y * w..(y + 1) * w]);
        dst[x0..=x1].copy_from_slice(&src[x0..=x1]);
        for k in 1..=r.min(w - 1) {
            // dst[x] = min(dst[x], src[x − k]) and min(dst[x], src[x + k]) where in range.
            for (o, v) in dst[k..].iter_mut().zip(&src[..w - k]) {
                *o = o.min(*v);
            }
            for (o, v) in dst[..w - k].iter_mut().zip(&src[k..]) {
                *o = o.min(*v);
            }
        }
    }
    for y in y0..=y1 {
        let (a, b) = (y.saturating_sub(r), (y + r).min(h - 1));
        let o = &mut out[y * w + x0..=y * w + x1];
        for yy in a..=b {
            for (o, v) in o.iter_mut().zip(&rows[yy * w + x0..=yy * w + x1]) {
                *o = o.min(*v);
            }
        }
    }
    out
}

/// Depth of the robot parts selected by `keep` in a render (+inf elsewhere).
pub fn part_depth(r: &DepthId, keep: impl Fn(u16) -> bool) -> Vec<f32> {
    r.id.iter().zip(&r.depth).map(|(&i, &z)| if i != NO_ID && keep(i) { z } else { f32::INFINITY }).collect()
}

/// Mask of the pixels a render covers, optionally only some ids.
pub fn mask_of(r: &DepthId, keep: impl Fn(u16) -> bool) -> Vec<bool> {
    r.id.iter().map(|&i| i != NO_ID && keep(i)).collect()
}

/// Connected components of points on a voxel grid (26-neighbourhood); components with fewer
/// than `min_points` points are dropped. Returns components as lists of point indices, largest
/// first.
pub fn voxel_components(points: &[[f32; 3]], voxel: f32, min_points: usize) -> Vec<Vec<usize>> {
    let key =
        |p: &[f32; 3]| [(p[0] / voxel).floor() as i32, (p[1] / voxel).floor() as i32, (p[2] / voxel).floor() as i32];
    let mut cells: HashMap<[i32; 3], Vec<usize>> = HashMap::new();
    for (i, p) in points.iter().enumerate() {
        cells.entry(key(p)).or_default().push(i);
    }
    let mut label: HashMap<[i32; 3], usize> = HashMap::new();
    let mut comps: Vec<Vec<usize>> = vec![];
    let keys: Vec<[i32; 3]> = cells.keys().copied().collect();
    for k in keys {
        if label.contains_key(&k) {
            continue;
        }
        let id = comps.len();
        let mut stack = vec![k];
        label.insert(k, id);
        let mut members = vec![];
        while let Some(c) = stack.pop() {
            members.extend_from_slice(&cells[&c]);
            for dx in -1..=1 {
                for dy in -1..=1 {
                    for dz in -1..=1 {
                        let nk = [c[0] + dx, c[1] + dy, c[2] + dz];
                        if cells.contains_key(&nk) && !label.contains_key(&nk) {
                            label.insert(nk, id);
                            stack.push(nk);
                        }
                    }
                }
            }
        }
        comps.push(members);
    }
    comps.retain(|c| c.len() >= min_points);
    comps.sort_by_key(|c| std::cmp::Reverse(c.len()));
    comps
}

/// Binary little-endian PLY with xyz (f32) and rgb (u8), written atomically.
pub fn write_ply(path: &Path, points: &[[f32; 3]], colours: &[[u8; 3]]) -> crate::Result<()> {
    data::atomic::write_with(path, |tmp| {
        let f = std::fs::File::create(tmp).map_err(|e| data::error::DataError::io(tmp, e))?;
        let mut w = std::io::BufWriter::new(f);
        let io = |e| data::error::DataError::io(path, e);
        write!(w, "ply\nformat binary_little_endian 1.0\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n", points.len()).map_err(io)?;
        for (p, c) in points.iter().zip(colours) {
            for v in p {
                w.write_all(&v.to_le_bytes()).map_err(io)?;
            }
            w.write_all(c).map_err(io)?;
        }
        w.flush().map_err(io)
    })?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn min_filter_is_the_window_minimum() {
        let mut state = 3u32;
        for (w, h) in [(7, 5), (1, 4), (23, 11)] {
            let d: Vec<f32> = (0..w * h)
                .map(|_| {
                    state = state.wrapping_mul(1664525).wrapping_add(1013904223);
                    if state >> 30 == 0 { (state >> 8) as f32 / 1e6 } else { f32::INFINITY }
                })
                .collect();
            for r in 0..4 {
                let got = min_filter(&d, w, h, r);
                for y in 0..h {
                    for x in 0..w {
                        let want = (y.saturating_sub(r)..=(y + r).min(h - 1))
                            .flat_map(|yy| (x.saturating_sub(r)..=(x + r).min(w - 1)).map(move |xx| yy * w + xx))
                            .fold(f32::INFINITY, |m, j| m.min(d[j]));
                        assert_eq!(got[y * w + x], want, "{w}×{h} r {r} at ({x}, {y})");
                    }
                }
            }
        }
    }

    #[test]
    fn unprojectors_agree_and_dilation_and_components_work() {
        let k = Intrinsics { fx: 300.0, fy: 280.0, ppx: 160.0, ppy: 120.0, width: 320, height: 240 };
        let c2w = Pose::from_parts(
            nalgebra::Translation3::new(0.1, -0.2, 1.0),
            nalgebra::UnitQuaternion::from_euler_angles(0.3, -0.2, 1.0),
        );
        let fast = Unprojector::new(&k, &c2w);
        for i in [0, 1234, 320 * 240 - 1] {
            let (a, b) = (unproject(&k, &c2w, 320, i, 1.7), fast.at(i, 1.7));
            assert!((0..3).all(|j| (a[j] - b[j]).abs() < 1e-5));
        }
        let mut m = vec![false; 25];
        m[12] = true;
        let d = dilate(&m, 5, 5, 1);
        assert_eq!(d.iter().filter(|b| **b).count(), 9);
        assert!(d[6] && d[18] && !d[0]);
        let pts = vec![[0.0, 0.0, 0.0], [0.005, 0.0, 0.0], [0.011, 0.0, 0.0], [0.5, 0.5, 0.5]];
        let c = voxel_components(&pts, 0.01, 1);
        assert_eq!(c.len(), 2);
        assert_eq!(c[0].len(), 3);
    }
}
