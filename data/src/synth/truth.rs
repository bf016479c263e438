//! Ground truth beside each synthetic episode, in `<root>/ground_truth/<task>/<episode>/`:
//!
//! | file | content |
//! |---|---|
//! | `scene.json` | table, objects (kind, dims, colour, initial pose), lighting |
//! | `robot.urdf` | the robot that moved (primitive shapes) |
//! | `cameras.json` | per camera: `intrinsics` and `c2w` (N × 4×4, exact, OpenCV, base frame) |
//! | `objects.json` | per object: `world_from_object` (N × 4×4) |
//! | `phases.json` | motion/skill phases per arm (frame ranges, end exclusive) |
//! | `demo.json` | keyframe IK error and per-frame deviation from the straight skill paths (m) |
//! | `instances.json` | instance id → name (0 background, 1 table, 2.. objects, 100+k robot link k) |
//! | `depth/<cam>/<i:06>.png` | clean z-depth of every view, uint16, 0.1 mm units |
//! | `instance/<cam>/<i:06>.png` | per-pixel instance id, uint16 |
//! | `preview.png` | contact sheet: frames 0, N/2, N−1 × (colour, depth, instance) × 3 views |
//! | `done` | written last: the episode is complete |

use super::EpisodeWorld;
use super::raster::Render;
use crate::camera::CAMERAS;
use crate::depth::{DepthUnit, write_depth_png};
use crate::error::{DataError, Result};
use crate::geom::pose_matrix;
use image::{ImageBuffer, Luma};
use rayon::prelude::*;
use serde_json::json;
use std::path::Path;

/// Frames rendered per parallel batch.
pub const CHUNK: usize = 16;

/// Render every frame in parallel batches; `par(t, renders)` runs on worker threads (file
/// writes), `seq(t, renders)` runs in frame order (video encoding).
pub fn for_each_frame(
    w: &EpisodeWorld,
    n: usize,
    par: &(dyn Fn(usize, &[Render; 3]) -> Result<()> + Sync),
    seq: &mut dyn FnMut(usize, [Render; 3]) -> Result<()>,
    progress: &dyn Fn(usize),
) -> Result<()> {
    let mut t0 = 0;
    while t0 < n {
        let t1 = (t0 + CHUNK).min(n);
        let batch: Vec<Result<[Render; 3]>> = (t0..t1)
            .into_par_iter()
            .map(|t| {
                let r = w.render(t);
                par(t, &r)?;
                Ok(r)
            })
            .collect();
        for (k, r) in batch.into_iter().enumerate() {
            seq(t0 + k, r?)?;
        }
        progress(t1);
        t0 = t1;
    }
    Ok(())
}

pub fn write_instance_png(path: &Path, r: &Render) -> Result<()> {
    let buf: ImageBuffer<Luma<u16>, Vec<u16>> =
        ImageBuffer::from_raw(r.depth.width, r.depth.height, r.instance.clone())
            .ok_or_else(|| DataError::image(path, "instance buffer size"))?;
    crate::atomic::write_with(path, |tmp| {
        buf.save_with_format(tmp, image::ImageFormat::Png).map_err(|e| DataError::image(path, e))
    })
}

pub fn read_instance_png(path: &Path) -> Result<(u32, u32, Vec<u16>)> {
    match image::open(path).map_err(|e| DataError::image(path, e))? {
        image::DynamicImage::ImageLuma16(b) => Ok((b.width(), b.height(), b.into_raw())),
        o => Err(DataError::image(path, format!("expected a 16-bit instance mask, found {:?}", o.color()))),
    }
}

/// Per-frame ground truth files.
pub fn write_frame(dir: &Path, t: usize, r: &[Render; 3]) -> Result<()> {
    for (c, cam) in CAMERAS.iter().enumerate() {
        write_depth_png(&dir.join(format!("depth/{cam}/{t:06}.png")), &r[c].depth, DepthUnit::TenthMillimetre)?;
        write_instance_png(&dir.join(format!("instance/{cam}/{t:06}.png")), &r[c])?;
    }
    Ok(())
}

fn mat(p: &crate::geom::Pose) -> Vec<Vec<f64>> {
    let m = pose_matrix(p);
    (0..4).map(|i| (0..4).map(|j| m[(i, j)]).collect()).collect()
}

/// Per-episode ground truth files (`done` last).
pub fn write_episode(dir: &Path, w: &EpisodeWorld, n: usize) -> Result<()> {
    let mut cams = serde_json::Map::new();
    let poses: Vec<[crate::geom::Pose; 3]> = (0..n).map(|t| w.camera_poses(t)).collect();
    for (c, cam) in CAMERAS.iter().enumerate() {
        cams.insert(
            cam.to_string(),
            json!({"intrinsics": w.intrinsics[c], "c2w": poses.iter().map(|p| mat(&p[c])).collect::<Vec<_>>()}),
        );
    }
    crate::atomic::write_json(&dir.join("cameras.json"), &cams)?;
    let mut objs = serde_json::Map::new();
    for (i, o) in w.scene.objects.iter().enumerate() {
        objs.insert(
            o.name.clone(),
            json!({"world_from_object": (0..n).map(|t| mat(&w.demo.object_poses[t][i])).collect::<Vec<_>>()}),
        );
    }
    crate::atomic::write_json(&dir.join("objects.json"), &objs)?;
    crate::atomic::write_json(&dir.join("scene.json"), &w.scene)?;
    crate::atomic::write_json(&dir.join("phases.json"), &w.demo.phases)?;
    crate::atomic::write_json(
        &dir.join("demo.json"),
        &json!({"keyframe_ik_error_m": w.demo.max_ik_error, "path_deviation_m": w.demo.ik_errors}),
    )?;
    let mut ids = serde_json::Map::new();
    ids.insert("0".into(), json!("background"));
    ids.insert("1".into(), json!("table"));
    for o in &w.scene.objects {
        ids.insert(o.instance.to_string(), json!(o.name));
    }
    for (k, l) in w.robot.links.iter().enumerate() {
        ids.insert((super::scene::ID_ROBOT_BASE as usize + k).to_string(), json!(format!("robot/{}", l.name)));
    }
    crate::atomic::write_json(&dir.join("instances.json"), &ids)?;
    crate::robot::urdf::write_urdf(&dir.join("robot.urdf"), &w.robot)?;
    crate::atomic::write_bytes(&dir.join("done"), b"ok\n")
}
