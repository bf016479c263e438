//! Write one synthetic episode in the AgiBot-DigitalWorld layout (`sim` flavour):
//! `meta_info/<digitaltwin_k>/<uuid>/{proprio_states.h5, parameter.json, task_info.json}`,
//! `observations/<digitaltwin_k>/<uuid>/video/<cam>.mp4` (HEVC) and
//! `observations/<digitaltwin_k>/<uuid>/depth/<i>/<cam>.png` (uint16 mm, every view).
//! Deviation: timestamps are written at the true 1/30 s spacing (the release's are 1/60 s, an
//! upstream bug; readers use the row index anyway).

use super::{EpisodeWorld, SynthConfig, episode_seed, truth};
use crate::camera::CAMERAS;
use crate::depth::{DepthUnit, write_depth_png};
use crate::error::Result;
use crate::geom::{QuatOrder, pose_matrix};
use crate::h5::{Array, H5Tree, H5Value};
use crate::robot::g1;
use crate::task_info::{ActionSegment, EpisodeTaskInfo, LabelInfo};
use crate::video::VideoCodec;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::json;
use std::path::{Path, PathBuf};

/// The 34 joint names of DigitalWorld `state/joint/position` (order as released; the 12
/// passive finger joint names, unknown from the spec, are ours).
pub fn joint_names() -> Vec<String> {
    let mut v: Vec<String> =
        ["joint_lift_body", "joint_body_pitch", "joint_head_yaw", "joint_head_pitch"].map(String::from).to_vec();
    for k in 1..=7 {
        v.push(format!("Joint{k}_l"));
        v.push(format!("Joint{k}_r"));
    }
    v.extend(
        ["left_Left_1_Joint", "left_Right_1_Joint", "right_Left_1_Joint", "right_Right_1_Joint"].map(String::from),
    );
    for hand in ["left", "right"] {
        for finger in ["Left", "Right"] {
            for j in 2..=4 {
                v.push(format!("{hand}_{finger}_{j}_Joint"));
            }
        }
    }
    v
}

pub fn uuid(cfg: &SynthConfig, k: usize) -> String {
    let mut r = ChaCha8Rng::seed_from_u64(episode_seed(cfg, k) ^ 0x5151);
    let h: Vec<u8> = (0..16).map(|_| r.r#gen::<u8>()).collect();
    let s: String = h.iter().map(|b| format!("{b:02x}")).collect();
    format!("{}-{}-{}-{}-{}", &s[0..8], &s[8..12], &s[12..16], &s[16..20], &s[20..32])
}

pub fn twin(cfg: &SynthConfig) -> String {
    format!("digitaltwin_{}", cfg.task_id)
}

fn proprio_states(w: &EpisodeWorld, n: usize) -> H5Tree {
    let mut t = H5Tree::default();
    let f32s =
        |shape: Vec<usize>, v: Vec<f64>| H5Value::F32(Array::new(shape, v.into_iter().map(|x| x as f32).collect()));
    let mut joints = vec![];
    let (mut ep, mut eo) = (vec![], vec![]);
    for f in 0..n {
        let j = &w.demo.joints[f];
        let mut row =
            vec![super::script::WAIST[1], super::script::WAIST[0], super::script::HEAD[0], super::script::HEAD[1]];
        for k in 0..7 {
            row.push(j[k]);
            row.push(j[7 + k]);
        }
        let g = w.demo.gripper[f];
        let fing = |x: f64| (x / 120.0).clamp(0.0, 1.0);
        row.extend([fing(g[0]), fing(g[0]), fing(g[1]), fing(g[1])]);
        row.extend(std::iter::repeat_n(0.0, 12));
        joints.extend(row);
        let q = w.joint_values(f);
        for fl in [g1::LEFT_FLANGE, g1::RIGHT_FLANGE] {
            let p = w.robot.link_pose(&q, fl).expect("the G1 robot has this flange link");
            ep.extend_from_slice(p.translation.vector.as_slice());
            eo.extend_from_slice(&QuatOrder::Wxyz.from_quat(&p.rotation));
        }
    }
    t.insert("timestamp", f32s(vec![n], (0..n).map(|f| f as f64 / 30.0).collect()));
    t.insert("state/joint/position", f32s(vec![n, 34], joints.clone()));
    t.insert("action/joint/position", f32s(vec![n, 34], joints));
    t.insert("state/effector/position", f32s(vec![n, 2], w.demo.gripper.iter().flatten().copied().collect()));
    t.insert("action/effector/position", f32s(vec![n, 2], w.demo.gripper_cmd.iter().flatten().copied().collect()));
    t.insert("state/end/position", f32s(vec![n, 2, 3], ep.clone()));
    t.insert("state/end/orientation", f32s(vec![n, 2, 4], eo.clone()));
    t.insert("action/end/position", f32s(vec![n, 2, 3], ep));
    t.insert("action/end/orientation", f32s(vec![n, 2, 4], eo));
    t.insert("state/robot/position", f32s(vec![n, 3], vec![0.0; n * 3]));
    t.insert("state/robot/orientation", f32s(vec![n, 4], (0..n).flat_map(|_| [1.0, 0.0, 0.0, 0.0]).collect()));
    t.group_string_attrs.insert("state/joint".into(), vec![("name".into(), joint_names())]);
    t
}

pub fn write_episode(root: &Path, cfg: &SynthConfig, k: usize, progress: &dyn Fn(usize)) -> Result<String> {
    let id = uuid(cfg, k);
    let tw = twin(cfg);
    let n = cfg.frames;
    let rel = [format!("meta_info/{tw}/{id}"), format!("observations/{tw}/{id}"), format!("ground_truth/{tw}/{id}")]
        .map(PathBuf::from);
    if root.join(&rel[2]).join("done").exists() && root.join(&rel[0]).join("task_info.json").exists() {
        progress(n);
        return Ok(id);
    }
    let world = EpisodeWorld::new(cfg, episode_seed(cfg, k));
    let staged = crate::atomic::Staged::new(root, &id)?;
    let stage = staged.path().to_path_buf();
    let (meta, obs, gt) = (stage.join(&rel[0]), stage.join(&rel[1]), stage.join(&rel[2]));
    let videos = CAMERAS.map(|cam| obs.join(format!("video/{cam}.mp4")));
    let depth = |t: usize, r: &[super::raster::Render; 3]| -> Result<()> {
        for (c, cam) in CAMERAS.iter().enumerate() {
            write_depth_png(&obs.join(format!("depth/{t}/{cam}.png")), &r[c].depth, DepthUnit::Millimetre)?;
        }
        Ok(())
    };
    super::stage::render_episode(&world, n, &videos, VideoCodec::Hevc, &gt, &depth, progress)?;
    proprio_states(&world, n).write(&meta.join("proprio_states.h5"))?;
    let poses0 = world.camera_poses(0);
    let mut params = serde_json::Map::new();
    for (c, cam) in CAMERAS.iter().enumerate() {
        let k_ = world.intrinsics[c];
        let m = pose_matrix(&poses0[c]);
        let rows: Vec<Vec<f64>> = (0..4).map(|i| (0..4).map(|j| m[(i, j)]).collect()).collect();
        params.insert(cam.to_string(), json!({
            "intrinsic": {"fx": k_.fx, "fy": k_.fy, "ppx": k_.ppx, "ppy": k_.ppy, "width": k_.width, "height": k_.height},
            "extrinsic": rows,
        }));
    }
    crate::atomic::write_json(&meta.join("parameter.json"), &params)?;
    let segs: Vec<ActionSegment> =
        world.demo.segments.iter().map(|s| ActionSegment { action_text: String::new(), ..s.clone() }).collect();
    let info = EpisodeTaskInfo {
        episode_id: json!(id),
        task_name: "place_mug_into_basket".into(),
        init_scene_text: String::new(),
        label_info: LabelInfo { action_config: segs },
        task_id: Some(json!(tw)),
    };
    crate::atomic::write_json(&meta.join("task_info.json"), &info)?;
    truth::write_episode(&gt, &world, n)?;
    staged.commit_trees(root, &rel)?;
    Ok(id)
}
