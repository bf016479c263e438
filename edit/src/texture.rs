//! The texture-edit hook: replace the table's appearance in the first frame's colour images (the
//! only RGB an edited demo ships; the video model renders the rest). Table pixels are those of
//! frame 0 on the table plane (within 6 mm, inside its extent, not robot, not in an object's
//! box); the texture is tiled in
//! table coordinates and modulated by the original pixel's brightness relative to the table's
//! mean, which keeps shadows and lighting.

use crate::cloud::{RobotParts, Unprojector, mask_of, render_robot};
use crate::robot::RobotModel;
use crate::segment::SceneSeg;
use crate::source::SourceDemo;
use data::video::RgbFrame;

pub fn retexture(
    src: &SourceDemo,
    robot: &RobotModel,
    seg: &SceneSeg,
    tex: &image::RgbImage,
    tile: f64,
) -> ([RgbFrame; 3], usize) {
    let parts = RobotParts::new(robot);
    let q0 = robot.values(&src.joints[0], src.head, src.waist, src.gripper[0]);
    let (tw, th) = (tex.width() as f64, tex.height() as f64);
    let t = seg.table_xy;
    let mut changed = 0;
    let out = std::array::from_fn(|c| {
        let mut f = src.first_rgb[c].clone();
        let rob = mask_of(&render_robot(robot, &parts, &q0, &src.intrinsics[c], &src.c2w[0][c]), |_| true);
        let un = Unprojector::new(&src.intrinsics[c], &src.c2w[0][c]);
        let table: Vec<(usize, [f32; 3])> = src.depth[0][c]
            .iter()
            .enumerate()
            .filter(|(i, z)| **z > 0.0 && !rob[*i])
            .map(|(i, &z)| (i, un.at(i, z)))
            .filter(|(_, p)| {
                seg.plane.signed_distance(p).abs() < 0.006
                    && (p[0] as f64) > t[0]
                    && (p[0] as f64) < t[1]
                    && (p[1] as f64) > t[2]
                    && (p[1] as f64) < t[3]
            })
            // Not an object's own surface (a basket's floor lies on the table plane too).
            .filter(|(_, p)| {
                !seg.objects.iter().any(|b| b.contains(&nalgebra::Point3::new(p[0] as f64, p[1] as f64, p[2] as f64)))
            })
            .collect();
        let orig = f.data.clone();
        let lum = |i: usize| {
            (orig[3 * i] as f64 * 0.299 + orig[3 * i + 1] as f64 * 0.587 + orig[3 * i + 2] as f64 * 0.114).max(1.0)
        };
        let mean = table.iter().map(|(i, _)| lum(*i)).sum::<f64>() / table.len().max(1) as f64;
        for (i, p) in &table {
            let u = ((p[0] as f64 / tile).rem_euclid(1.0) * tw) as u32;
            let v = ((p[1] as f64 / tile).rem_euclid(1.0) * th) as u32;
            let k = (lum(*i) / mean).clamp(0.3, 1.6);
            let px = tex.get_pixel(u.min(tex.width() - 1), v.min(tex.height() - 1));
            for j in 0..3 {
                f.data[3 * i + j] = (px[j] as f64 * k).round().clamp(0.0, 255.0) as u8;
            }
        }
        changed += table.len();
        f
    });
    (out, changed)
}
