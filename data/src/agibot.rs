//! AgiBot-World raw release reader: one episode across the four trees
//! (`observations/`, `parameters/` in either layout, `proprio_stats/`, `task_info/`), validated so
//! that frame i of every stream lines up, with lazy frame access.

use crate::camera::{CAMERAS, read_extrinsic, read_extrinsics_aligned, read_intrinsics};
use crate::depth::{DepthMap, DepthUnit, read_depth_png};
use crate::error::{DataError, Result};
use crate::geom::{Intrinsics, Pose};
use crate::proprio::ProprioStats;
use crate::task_info::{EpisodeTaskInfo, find_episode};
use crate::video::{RgbFrame, VideoInfo, probe, read_frames};
use std::path::{Path, PathBuf};

/// File locations of one episode.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EpisodePaths {
    pub videos: [PathBuf; 3],
    pub depth_dir: PathBuf,
    pub camera_dir: PathBuf,
    pub proprio: PathBuf,
    pub task_info: PathBuf,
}

impl EpisodePaths {
    /// Resolve the paths; the camera folder may be `parameters/<t>/<e>/camera` (Alpha card) or
    /// `parameters/<t>/<e>/parameters/camera` (Beta as extracted by AgiBot's code).
    pub fn resolve(root: &Path, task: &str, ep: &str) -> Result<EpisodePaths> {
        let alpha = root.join(format!("parameters/{task}/{ep}/camera"));
        let beta = root.join(format!("parameters/{task}/{ep}/parameters/camera"));
        let camera_dir = if alpha.is_dir() {
            alpha
        } else if beta.is_dir() {
            beta
        } else {
            return Err(DataError::invalid(
                root.join(format!("parameters/{task}/{ep}")),
                "no camera parameters (looked for camera/ and parameters/camera/)",
            ));
        };
        let obs = root.join(format!("observations/{task}/{ep}"));
        Ok(EpisodePaths {
            videos: CAMERAS.map(|c| obs.join(format!("videos/{c}_color.mp4"))),
            depth_dir: obs.join("depth"),
            camera_dir,
            proprio: root.join(format!("proprio_stats/{task}/{ep}/proprio_stats.h5")),
            task_info: root.join(format!("task_info/task_{task}.json")),
        })
    }
    pub fn head_depth(&self, i: usize) -> PathBuf {
        self.depth_dir.join(format!("head_depth_{i:06}.png"))
    }
}

/// The episode ids of `task` under an AgiBot-World `root` (the folders of
/// `observations/<task>/`), sorted; none is an error naming the folder.
pub fn episode_ids(root: &Path, task: &str) -> Result<Vec<String>> {
    let dir = root.join("observations").join(task);
    let mut v: Vec<String> = std::fs::read_dir(&dir)
        .map_err(|e| DataError::io(&dir, e))?
        .filter_map(|e| e.ok())
        .filter(|e| e.path().is_dir())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    if v.is_empty() {
        return Err(DataError::invalid(&dir, "no episode folder here"));
    }
    Ok(v)
}

/// One validated episode. Videos and depth are read on demand.
#[derive(Clone, Debug)]
pub struct RawEpisode {
    pub task_id: String,
    pub episode_id: String,
    pub n_frames: usize,
    pub paths: EpisodePaths,
    pub video: [VideoInfo; 3],
    pub intrinsics: [Intrinsics; 3],
    /// Camera-to-base (OpenCV) per frame, per camera.
    pub extrinsics: [Vec<Pose>; 3],
    /// Camera mounts (`<cam>_extrinsic_params.json`) where present.
    pub mounts: [Option<Pose>; 3],
    pub proprio: ProprioStats,
    pub task: EpisodeTaskInfo,
    pub has_depth: bool,
}

fn mismatch(path: &Path, field: &str, got: usize, n: usize) -> DataError {
    DataError::LengthMismatch {
        path: path.into(),
        field: field.into(),
        got,
        reference: "proprio_stats.h5 state/joint/position".into(),
        expected: n,
    }
}

impl RawEpisode {
    /// Open and validate: every stream must have N = `len(state/joint/position)` frames.
    pub fn open(root: &Path, task_id: &str, ep: &str) -> Result<RawEpisode> {
        let paths = EpisodePaths::resolve(root, task_id, ep)?;
        let proprio = ProprioStats::read(&paths.proprio)?;
        let n = proprio.len();
        if n == 0 {
            return Err(DataError::invalid(&paths.proprio, "episode has no frames"));
        }
        let mut video = Vec::new();
        for p in &paths.videos {
            let info = probe(p)?;
            if info.frames != n {
                return Err(mismatch(p, "video frames", info.frames, n));
            }
            video.push(info);
        }
        let video: [VideoInfo; 3] = video.try_into().expect("three cameras");
        let mut intr = Vec::new();
        let mut extr = Vec::new();
        let mut mounts = Vec::new();
        for (c, cam) in CAMERAS.iter().enumerate() {
            intr.push(read_intrinsics(
                &paths.camera_dir.join(format!("{cam}_intrinsic_params.json")),
                video[c].width,
                video[c].height,
            )?);
            let ap = paths.camera_dir.join(format!("{cam}_extrinsic_params_aligned.json"));
            let e = read_extrinsics_aligned(&ap)?;
            if e.len() != n {
                return Err(mismatch(&ap, "extrinsic entries", e.len(), n));
            }
            extr.push(e);
            let mp = paths.camera_dir.join(format!("{cam}_extrinsic_params.json"));
            mounts.push(if mp.exists() { Some(read_extrinsic(&mp)?) } else { None });
        }
        let has_depth = paths.depth_dir.is_dir();
        if has_depth {
            let count = std::fs::read_dir(&paths.depth_dir)
                .map_err(|e| DataError::io(&paths.depth_dir, e))?
                .filter_map(|e| e.ok())
                .filter(|e| e.file_name().to_string_lossy().starts_with("head_depth_"))
                .count();
            if count != n {
                return Err(mismatch(&paths.depth_dir, "head_depth_*.png files", count, n));
            }
            if let Some(i) = (0..n).find(|i| !paths.head_depth(*i).exists()) {
                return Err(DataError::invalid(
                    paths.head_depth(i),
                    "missing depth frame (frames must be numbered 0..N-1)",
                ));
            }
        }
        let task = find_episode(&paths.task_info, ep)?;
        task.validate(&paths.task_info, n)?;
        Ok(RawEpisode {
            task_id: task_id.into(),
            episode_id: ep.into(),
            n_frames: n,
            paths,
            video,
            intrinsics: intr.try_into().expect("three cameras"),
            extrinsics: extr.try_into().expect("three cameras"),
            mounts: mounts.try_into().expect("three cameras"),
            proprio,
            task,
            has_depth,
        })
    }

    /// Decode colour frames `indices` of camera `cam` (0 head, 1 hand_left, 2 hand_right).
    pub fn frames(&self, cam: usize, indices: &[usize]) -> Result<Vec<RgbFrame>> {
        if let Some(&i) = indices.iter().find(|&&i| i >= self.n_frames) {
            return Err(DataError::invalid(
                &self.paths.videos[cam],
                format!("frame {i} out of range 0..{}", self.n_frames),
            ));
        }
        read_frames(&self.paths.videos[cam], indices)
    }

    /// Head sensor depth of frame i, metres (0 = no measurement).
    pub fn head_depth(&self, i: usize) -> Result<DepthMap> {
        if !self.has_depth {
            return Err(DataError::invalid(&self.paths.depth_dir, "episode has no depth folder"));
        }
        read_depth_png(&self.paths.head_depth(i), DepthUnit::Millimetre)
    }

    /// Text prompt as the official converter builds it: `"{task_name}.{init_scene_text}"`.
    pub fn caption(&self) -> String {
        format!("{}.{}", self.task.task_name, self.task.init_scene_text)
    }
}
