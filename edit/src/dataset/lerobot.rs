//! LeRobot datasets (v2.1 and v3.0) from the finished demos of a run (or of several shards' runs): each demo is
//! read back from the AgiBot-World layout with `data::agibot` — exactly as a recorded episode
//! would be — and appended in global pair order, so a merged dataset equals a one-process one.
//!
//! Features: `observation.images.{head,hand_left,hand_right}` (video), `observation.state` =
//! the 14 arm joints (rad) + the 2 gripper states (`state/effector/position`, 0 open … 120
//! closed), `action` = the next joint command (`action/joint/position`) + the 2 gripper
//! commands (`action/effector/position`, 0 … 1), the release's streams.

use crate::{EditError, Result};
use data::agibot::RawEpisode;
use data::lerobot::{Spec, V2Writer, V3Writer};
use data::video::{RgbFrame, VideoCodec};
use std::path::{Path, PathBuf};

fn arm_names(what: &str) -> Vec<String> {
    let mut v: Vec<String> =
        ["left", "right"].iter().flat_map(|a| (1..=7).map(move |j| format!("{a}_arm_joint{j}{what}"))).collect();
    v.push(format!("left_gripper{what}"));
    v.push(format!("right_gripper{what}"));
    v
}

/// `observation.state` names.
pub fn state_names() -> Vec<String> {
    arm_names("")
}

/// `action` names.
pub fn action_names() -> Vec<String> {
    arm_names("_cmd")
}

/// One demo as LeRobot rows: state and action per frame.
pub fn rows(ep: &RawEpisode) -> Result<(Vec<Vec<f32>>, Vec<Vec<f32>>)> {
    let p = &ep.proprio;
    let path = &ep.paths.proprio;
    let aj = p.action_joint_full(path)?;
    let ae = p.action_effector_full(path)?;
    let (jp, eff) = (&p.joint_position, &p.effector_position);
    if eff.row_len() != 2 || ae.row_len() != 2 || aj.row_len() != 14 {
        return Err(EditError::Input(path.clone(), "expected 2 grippers and 14 joint commands per frame".into()));
    }
    let n = ep.n_frames;
    let f = |a: &[f64], b: &[f64]| a.iter().chain(b).map(|&x| x as f32).collect::<Vec<f32>>();
    let state = (0..n).map(|t| f(jp.row(t), eff.row(t))).collect();
    let action = (0..n).map(|t| f(aj.row(t), ae.row(t))).collect();
    Ok((state, action))
}

/// Every frame of the three videos of `ep`.
fn decode(ep: &RawEpisode) -> Result<[Vec<RgbFrame>; 3]> {
    let mut out: [Vec<RgbFrame>; 3] = Default::default();
    for (c, o) in out.iter_mut().enumerate() {
        data::video::decode_each(&ep.paths.videos[c], |_, f| {
            o.push(f);
            true
        })?;
        if o.len() != ep.n_frames {
            return Err(EditError::Input(
                ep.paths.videos[c].clone(),
                format!("decoded {} frames, the episode has {}", o.len(), ep.n_frames),
            ));
        }
    }
    Ok(out)
}

/// The LeRobot versions written.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Version {
    /// v2.1 (lerobot 0.3; openpi, GR00T).
    V21,
    /// v3.0 (lerobot ≥ 0.4).
    V30,
}

enum Writer {
    V21(V2Writer),
    V30(V3Writer),
}

impl Writer {
    fn add(
        &mut self,
        task: &str,
        s: &[Vec<f32>],
        a: &[Vec<f32>],
        f: &mut dyn FnMut(usize, usize) -> data::Result<RgbFrame>,
    ) -> data::Result<()> {
        match self {
            Writer::V21(w) => w.add_episode(task, s, a, f),
            Writer::V30(w) => w.add_episode(task, s, a, f),
        }
    }
    fn finish(self) -> data::Result<PathBuf> {
        match self {
            Writer::V21(w) => w.finish(),
            Writer::V30(w) => w.finish(),
        }
    }
}

/// What every dataset of a run shares.
pub struct Build<'a> {
    pub fps: u32,
    pub robot_type: &'a str,
    /// `None`: AV1 from 64×64 up, H.264 below.
    pub codec: Option<VideoCodec>,
    /// The task string; empty: each episode's `task_name`.
    pub task_text: &'a str,
    /// Frames resized to (width, height) (area-averaged); `None`: as recorded.
    pub resize: Option<(u32, u32)>,
}

/// One AgiBot-World episode to put into a dataset.
pub struct Episode<'a> {
    pub root: &'a Path,
    pub task: &'a str,
    pub episode: &'a str,
}

fn resized(f: &RgbFrame, size: Option<(u32, u32)>) -> RgbFrame {
    match size {
        Some((w, h)) if (w, h) != (f.width, f.height) => {
            let img = image::RgbImage::from_raw(f.width, f.height, f.data.clone()).expect("a frame holds w·h·3 bytes");
            let r = image::imageops::resize(&img, w, h, image::imageops::FilterType::Triangle);
            RgbFrame { width: w, height: h, data: r.into_raw() }
        }
        _ => f.clone(),
    }
}

/// Build one dataset per `(dest, version)` from `records` (each with its AgiBot-World root),
/// decoding each demo once. A complete dataset already at a `dest` is replaced only once the
/// new one is complete.
pub fn build(
    dests: &[(PathBuf, Version)],
    records: &[Episode],
    b: &Build,
    progress: &dyn Fn(usize, usize),
) -> Result<()> {
    let Some(first) = records.first() else {
        return Err(EditError::Failed("no finished demo to put into a dataset".into()));
    };
    let ep0 = RawEpisode::open(first.root, first.task, first.episode)?;
    let size = b.resize.unwrap_or((ep0.video[0].width, ep0.video[0].height));
    let codec = b.codec.unwrap_or(if size.0 >= 64 && size.1 >= 64 { VideoCodec::Av1 } else { VideoCodec::H264 });
    let spec = Spec {
        fps: b.fps,
        robot_type: b.robot_type.into(),
        cameras: data::camera::CAMERAS.iter().map(|s| s.to_string()).collect(),
        size,
        state_names: state_names(),
        action_names: action_names(),
        codec,
    };
    let next = |d: &Path| PathBuf::from(format!("{}.next", d.display()));
    let mut writers = vec![];
    for (d, v) in dests {
        let n = next(d);
        if n.exists() {
            std::fs::remove_dir_all(&n).map_err(|e| data::DataError::io(&n, e))?;
        }
        writers.push(match v {
            Version::V21 => Writer::V21(V2Writer::create(&n, spec.clone())?),
            Version::V30 => Writer::V30(V3Writer::create(&n, spec.clone())?),
        });
    }
    for (k, r) in records.iter().enumerate() {
        let ep = RawEpisode::open(r.root, r.task, r.episode)?;
        let got = (ep.video[0].width, ep.video[0].height);
        if b.resize.is_none() && got != size {
            return Err(EditError::Input(
                ep.paths.videos[0].clone(),
                format!("{}×{} video, the dataset's first demo is {}×{}", got.0, got.1, size.0, size.1),
            ));
        }
        let (state, action) = rows(&ep)?;
        let frames = decode(&ep)?;
        let task = if b.task_text.is_empty() { ep.task.task_name.clone() } else { b.task_text.to_string() };
        for w in writers.iter_mut() {
            w.add(&task, &state, &action, &mut |c, t| Ok(resized(&frames[c][t], b.resize)))?;
        }
        progress(k + 1, records.len());
    }
    for (w, (dest, _)) in writers.into_iter().zip(dests) {
        let n = w.finish()?;
        if dest.exists() {
            let old = PathBuf::from(format!("{}.old", dest.display()));
            std::fs::rename(dest, &old).map_err(|e| data::DataError::io(dest, e))?;
            std::fs::rename(&n, dest).map_err(|e| data::DataError::io(dest, e))?;
            std::fs::remove_dir_all(&old).map_err(|e| data::DataError::io(&old, e))?;
        } else {
            std::fs::rename(&n, dest).map_err(|e| data::DataError::io(dest, e))?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    #[test]
    fn names_are_16_and_distinct() {
        let (s, a) = (super::state_names(), super::action_names());
        assert_eq!((s.len(), a.len()), (16, 16));
        assert_eq!(s[0], "left_arm_joint1");
        assert_eq!(a[15], "right_gripper_cmd");
        let mut all = s.clone();
        all.extend(a);
        all.sort();
        all.dedup();
        assert_eq!(all.len(), 32);
    }
}
