//! Export synthetic episodes into the Metric-VGGT frame-folder format (`crate::frames`), the
//! training data of stage 1: `real` episodes give the `agibot_world` variant (head = noisy sensor
//! depth in mm, wrists = ground-truth depth in 0.1 mm as the real training folders store them,
//! reported drifted extrinsics), `sim` episodes the `agibot_sim` variant (clean depth for every
//! view, exact poses from the ground truth).

use super::Flavor;
use crate::agibot::RawEpisode;
use crate::camera::CAMERAS;
use crate::depth::{DepthUnit, read_depth_png};
use crate::digital_world::SimEpisode;
use crate::error::{DataError, Result};
use crate::frames::{FrameView, Variant, write_episode};
use crate::geom::Pose;
use nalgebra::{Matrix3, Rotation3, Translation3, UnitQuaternion};
use std::path::Path;

fn gt_poses(gt: &Path) -> Result<Vec<Vec<Pose>>> {
    let p = gt.join("cameras.json");
    let v: serde_json::Value = crate::atomic::read_json(&p)?;
    CAMERAS
        .iter()
        .map(|cam| {
            let list = v[cam]["c2w"].as_array().ok_or_else(|| DataError::missing(&p, format!("{cam}.c2w")))?;
            list.iter()
                .map(|m| {
                    let at = |i: usize, j: usize| {
                        m[i][j].as_f64().ok_or_else(|| DataError::invalid(&p, format!("{cam}.c2w is not 4×4 numbers")))
                    };
                    let r = Matrix3::new(
                        at(0, 0)?,
                        at(0, 1)?,
                        at(0, 2)?,
                        at(1, 0)?,
                        at(1, 1)?,
                        at(1, 2)?,
                        at(2, 0)?,
                        at(2, 1)?,
                        at(2, 2)?,
                    );
                    Ok(Pose::from_parts(
                        Translation3::new(at(0, 3)?, at(1, 3)?, at(2, 3)?),
                        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(&r)),
                    ))
                })
                .collect()
        })
        .collect()
}

fn subdirs(p: &Path) -> Result<Vec<String>> {
    let mut v: Vec<String> = std::fs::read_dir(p)
        .map_err(|e| DataError::io(p, e))?
        .filter_map(|e| e.ok())
        .filter(|e| e.path().is_dir())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    Ok(v)
}

/// Export every episode of a synthetic root; frames 0, every, 2·every, …; returns samples written.
/// Frames `idx` of camera `c` of an opened episode.
type FramesOf = Box<dyn Fn(usize, &[usize]) -> Result<Vec<crate::video::RgbFrame>>>;

pub fn export_frames(root: &Path, flavor: Flavor, out: &Path, every: usize) -> Result<usize> {
    export_frames_with(root, flavor, out, every, false)
}

/// As [`export_frames`]; with `truth`, real-flavour episodes are written with their true
/// geometry instead of the sensor's (clean head depth and exact camera poses from
/// `ground_truth/`), in the same real-variant layout: the held-out reference for evaluating
/// models trained on the sensor version.
pub fn export_frames_with(root: &Path, flavor: Flavor, out: &Path, every: usize, truth: bool) -> Result<usize> {
    let every = every.max(1);
    let mut count = 0;
    let base = root.join(match flavor {
        Flavor::Real => "proprio_stats",
        Flavor::Sim => "meta_info",
    });
    for task in subdirs(&base)? {
        for ep in subdirs(&base.join(&task))? {
            let gt = root.join(format!("ground_truth/{task}/{ep}"));
            let (n, intr, poses, variant, frames_of): (usize, _, Vec<Vec<Pose>>, Variant, FramesOf) = match flavor {
                Flavor::Real => {
                    let e = RawEpisode::open(root, &task, &ep)?;
                    let poses = if truth { gt_poses(&gt)? } else { e.extrinsics.to_vec() };
                    (e.n_frames, e.intrinsics, poses, Variant::Real, Box::new(move |c, idx| e.frames(c, idx)))
                }
                Flavor::Sim => {
                    let e = SimEpisode::open(root, &task, &ep)?;
                    (e.n_frames, e.intrinsics, gt_poses(&gt)?, Variant::Sim, Box::new(move |c, idx| e.frames(c, idx)))
                }
            };
            let idx: Vec<usize> = (0..n).step_by(every).collect();
            let colour: Vec<Vec<crate::video::RgbFrame>> = (0..3).map(|c| frames_of(c, &idx)).collect::<Result<_>>()?;
            let mut frames = vec![];
            for (k, &f) in idx.iter().enumerate() {
                let mut views = vec![];
                for (c, cam) in CAMERAS.iter().enumerate() {
                    let depth = match (flavor, c) {
                        (Flavor::Real, 0) if !truth => read_depth_png(
                            &root.join(format!("observations/{task}/{ep}/depth/head_depth_{f:06}.png")),
                            DepthUnit::Millimetre,
                        )?,
                        (Flavor::Real, _) => {
                            read_depth_png(&gt.join(format!("depth/{cam}/{f:06}.png")), DepthUnit::TenthMillimetre)?
                        }
                        (Flavor::Sim, _) => read_depth_png(
                            &root.join(format!("observations/{task}/{ep}/depth/{f}/{cam}.png")),
                            DepthUnit::Millimetre,
                        )?,
                    };
                    views.push(FrameView {
                        view: cam.to_string(),
                        rgb: colour[c][k].clone(),
                        depth,
                        intrinsics: intr[c],
                        c2w: poses[c][f],
                    });
                }
                frames.push((f, views));
            }
            let named: Vec<(String, Vec<Pose>)> = CAMERAS.iter().zip(poses).map(|(c, p)| (c.to_string(), p)).collect();
            write_episode(out, variant, &task, &ep, &frames, &named)?;
            count += frames.len();
        }
    }
    Ok(count)
}
