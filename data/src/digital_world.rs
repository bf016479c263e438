//! AgiBot-DigitalWorld (sim) reader: `meta_info/<twin>/<uuid>/{proprio_states.h5, parameter.json,
//! task_info.json}`, `observations/<twin>/<uuid>/video/<cam>.mp4` and
//! `observations/<twin>/<uuid>/depth/<i>/<cam>.png` (uint16 mm, every view). Quaternions are wxyz;
//! the 34 joints are named by the `name` attribute of `state/joint` (arms interleaved L/R).

use crate::camera::CAMERAS;
use crate::depth::{DepthMap, DepthUnit, read_depth_png};
use crate::error::{DataError, Result};
use crate::geom::{Intrinsics, Pose, QuatOrder, pose_from_pq};
use crate::h5::{Array, H5File};
use crate::task_info::EpisodeTaskInfo;
use crate::video::{RgbFrame, VideoInfo, probe, read_frames};
use nalgebra::{Matrix3, Rotation3, Translation3, UnitQuaternion};
use serde_json::Value;
use std::path::{Path, PathBuf};

#[derive(Clone, Debug)]
pub struct SimEpisode {
    pub twin: String,
    pub uuid: String,
    pub n_frames: usize,
    pub meta_dir: PathBuf,
    pub obs_dir: PathBuf,
    pub joint_names: Vec<String>,
    /// (N, 34) in `joint_names` order.
    pub joints: Array<f64>,
    /// (N, 2).
    pub effector: Array<f64>,
    /// Flange poses per frame, [left, right], from `state/end` (wxyz).
    pub end_poses: Vec<[Pose; 2]>,
    pub intrinsics: [Intrinsics; 3],
    /// `parameter.json` extrinsics (camera-to-base, OpenCV): one pose, or one per frame.
    pub extrinsics: [Vec<Pose>; 3],
    pub video: [VideoInfo; 3],
    pub task: EpisodeTaskInfo,
}

fn pose_from_4x4(v: &Value, path: &Path, field: &str) -> Result<Pose> {
    let bad = || DataError::invalid(path, format!("`{field}` must be a 4×4 matrix of numbers"));
    let rows = v.as_array().filter(|r| r.len() == 4).ok_or_else(bad)?;
    let mut m = [[0.0; 4]; 4];
    for (i, r) in rows.iter().enumerate() {
        let r = r.as_array().filter(|r| r.len() == 4).ok_or_else(bad)?;
        for (j, x) in r.iter().enumerate() {
            m[i][j] = x.as_f64().ok_or_else(bad)?;
        }
    }
    crate::error::check_finite(path, field, &m.concat())?;
    let r = Matrix3::new(m[0][0], m[0][1], m[0][2], m[1][0], m[1][1], m[1][2], m[2][0], m[2][1], m[2][2]);
    Ok(Pose::from_parts(
        Translation3::new(m[0][3], m[1][3], m[2][3]),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(&r)),
    ))
}

impl SimEpisode {
    pub fn open(root: &Path, twin: &str, uuid: &str) -> Result<SimEpisode> {
        let meta_dir = root.join(format!("meta_info/{twin}/{uuid}"));
        let obs_dir = root.join(format!("observations/{twin}/{uuid}"));
        let h5p = meta_dir.join("proprio_states.h5");
        let f = H5File::open(&h5p)?;
        let joints = f.f64_shaped("state/joint/position", &[None, Some(34)])?;
        let n = joints.rows();
        let joint_names = f.group_strings("state/joint", "name")?;
        if joint_names.len() != 34 {
            return Err(DataError::invalid(
                &h5p,
                format!("state/joint@name has {} names, expected 34", joint_names.len()),
            ));
        }
        let rows = |name: &str, tail: &[usize]| -> Result<Array<f64>> {
            let mut want = vec![None];
            want.extend(tail.iter().map(|&t| Some(t)));
            let a = f.f64_shaped(name, &want)?;
            if a.rows() != n {
                return Err(DataError::LengthMismatch {
                    path: h5p.clone(),
                    field: name.into(),
                    got: a.rows(),
                    reference: "state/joint/position".into(),
                    expected: n,
                });
            }
            Ok(a)
        };
        let effector = rows("state/effector/position", &[2])?;
        let ep = rows("state/end/position", &[2, 3])?;
        let eo = rows("state/end/orientation", &[2, 4])?;
        let end_poses = (0..n)
            .map(|t| {
                [0, 1].map(|a| {
                    let p = &ep.data[t * 6 + a * 3..t * 6 + a * 3 + 3];
                    let q = &eo.data[t * 8 + a * 4..t * 8 + a * 4 + 4];
                    pose_from_pq([p[0], p[1], p[2]], [q[0], q[1], q[2], q[3]], QuatOrder::Wxyz)
                })
            })
            .collect();
        let pp = meta_dir.join("parameter.json");
        let params: Value = crate::atomic::read_json(&pp)?;
        let mut intr = vec![];
        let mut extr = vec![];
        let mut video = vec![];
        for cam in CAMERAS {
            let c = params.get(cam).ok_or_else(|| DataError::missing(&pp, cam))?;
            let k = c.get("intrinsic").ok_or_else(|| DataError::missing(&pp, format!("{cam}.intrinsic")))?;
            let num = |key: &str| {
                k.get(key)
                    .and_then(Value::as_f64)
                    .ok_or_else(|| DataError::missing(&pp, format!("{cam}.intrinsic.{key}")))
            };
            intr.push(Intrinsics {
                fx: num("fx")?,
                fy: num("fy")?,
                ppx: num("ppx")?,
                ppy: num("ppy")?,
                width: num("width")? as u32,
                height: num("height")? as u32,
            });
            let e = c.get("extrinsic").ok_or_else(|| DataError::missing(&pp, format!("{cam}.extrinsic")))?;
            let field = format!("{cam}.extrinsic");
            // A single 4×4 or a per-frame list of 4×4s.
            let poses = match e.as_array().and_then(|a| a.first()).and_then(|r| r.as_array()).and_then(|r| r.first()) {
                Some(Value::Array(_)) => e
                    .as_array()
                    .expect("matched as an array just above")
                    .iter()
                    .map(|m| pose_from_4x4(m, &pp, &field))
                    .collect::<Result<Vec<_>>>()?,
                _ => vec![pose_from_4x4(e, &pp, &field)?],
            };
            if poses.len() != 1 && poses.len() != n {
                return Err(DataError::LengthMismatch {
                    path: pp.clone(),
                    field,
                    got: poses.len(),
                    reference: "proprio_states.h5 state/joint/position".into(),
                    expected: n,
                });
            }
            extr.push(poses);
            let vp = obs_dir.join(format!("video/{cam}.mp4"));
            let info = probe(&vp)?;
            if info.frames != n {
                return Err(DataError::LengthMismatch {
                    path: vp,
                    field: "video frames".into(),
                    got: info.frames,
                    reference: "proprio_states.h5 state/joint/position".into(),
                    expected: n,
                });
            }
            video.push(info);
        }
        let depth_dir = obs_dir.join("depth");
        let frames = std::fs::read_dir(&depth_dir)
            .map_err(|e| DataError::io(&depth_dir, e))?
            .filter_map(|e| e.ok())
            .filter(|e| e.path().is_dir())
            .count();
        if frames != n {
            return Err(DataError::LengthMismatch {
                path: depth_dir,
                field: "depth frame folders".into(),
                got: frames,
                reference: "proprio_states.h5 state/joint/position".into(),
                expected: n,
            });
        }
        let tp = meta_dir.join("task_info.json");
        let task: EpisodeTaskInfo = crate::atomic::read_json(&tp)?;
        task.validate(&tp, n)?;
        Ok(SimEpisode {
            twin: twin.into(),
            uuid: uuid.into(),
            n_frames: n,
            meta_dir,
            obs_dir,
            joint_names,
            joints,
            effector,
            end_poses,
            intrinsics: intr.try_into().expect("three cameras"),
            extrinsics: extr.try_into().expect("three cameras"),
            video: video.try_into().expect("three cameras"),
            task,
        })
    }

    /// Value of the named joint at frame t.
    pub fn joint(&self, t: usize, name: &str) -> Option<f64> {
        self.joint_names.iter().position(|n| n == name).map(|i| self.joints.row(t)[i])
    }

    /// Arm joints in the AgiBot-World order (left 1..7, right 1..7) from the interleaved names.
    pub fn arm_joints(&self, t: usize) -> Option<[f64; 14]> {
        let mut out = [0.0; 14];
        for k in 0..7 {
            out[k] = self.joint(t, &format!("Joint{}_l", k + 1))?;
            out[7 + k] = self.joint(t, &format!("Joint{}_r", k + 1))?;
        }
        Some(out)
    }

    /// Depth of camera `cam` at frame t, metres.
    pub fn depth(&self, t: usize, cam: usize) -> Result<DepthMap> {
        read_depth_png(&self.obs_dir.join(format!("depth/{t}/{}.png", CAMERAS[cam])), DepthUnit::Millimetre)
    }

    pub fn frames(&self, cam: usize, indices: &[usize]) -> Result<Vec<RgbFrame>> {
        read_frames(&self.obs_dir.join(format!("video/{}.mp4", CAMERAS[cam])), indices)
    }
}
