//! Write one synthetic episode in the AgiBot-World raw-release layout (`real` flavour).
//! The episode is assembled in `<root>/.staging/<episode>/` and its four trees are moved into
//! place only when complete; `task_info/task_<t>.json` is updated last.

use super::noise::{calibration_drift, sensor_depth};
use super::{EpisodeWorld, ParamLayout, SynthConfig, episode_seed, truth};
use crate::camera::{CAMERAS, write_extrinsic, write_extrinsics_aligned, write_intrinsics};
use crate::depth::{DepthUnit, write_depth_png};
use crate::error::Result;
use crate::geom::{Pose, QuatOrder};
use crate::h5::Array;
use crate::proprio::{ActionStream, ProprioStats};
use crate::robot::g1;
use crate::task_info::{EpisodeTaskInfo, LabelInfo, read_task_file, write_task_file};
use crate::video::VideoCodec;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

pub const TASK_NAME: &str = "Put the mug into the basket";

pub fn episode_id(cfg: &SynthConfig, k: usize) -> u64 {
    cfg.seed * 10_000 + k as u64 + 1
}

/// Relative folder of the camera parameters for a layout.
pub fn camera_dir(layout: ParamLayout, task: u64, ep: u64) -> PathBuf {
    match layout {
        ParamLayout::Alpha => PathBuf::from(format!("parameters/{task}/{ep}/camera")),
        ParamLayout::Beta => PathBuf::from(format!("parameters/{task}/{ep}/parameters/camera")),
    }
}

fn trees(cfg: &SynthConfig, ep: u64) -> [PathBuf; 4] {
    let t = cfg.task_id;
    [
        format!("observations/{t}/{ep}"),
        format!("parameters/{t}/{ep}"),
        format!("proprio_stats/{t}/{ep}"),
        format!("ground_truth/{t}/{ep}"),
    ]
    .map(PathBuf::from)
}

/// Build the proprio streams from the scripted demo.
pub fn proprio(w: &EpisodeWorld, n: usize, order: QuatOrder) -> ProprioStats {
    let mut jp = vec![];
    let (mut ep, mut eo, mut aep, mut aeo) = (vec![], vec![], vec![], vec![]);
    let mut cur = vec![];
    for t in 0..n {
        jp.extend_from_slice(&w.demo.joints[t]);
        cur.extend(w.demo.joints[t].iter().map(|q| (q * 4096.0 / std::f64::consts::PI).round()));
        for (tt, (p_out, o_out)) in [(t, (&mut ep, &mut eo)), ((t + 1).min(n - 1), (&mut aep, &mut aeo))] {
            let q = w.joint_values(tt);
            for fl in [g1::LEFT_FLANGE, g1::RIGHT_FLANGE] {
                let p = w.robot.link_pose(&q, fl).expect("the G1 robot has this flange link");
                p_out.extend_from_slice(p.translation.vector.as_slice());
                o_out.extend_from_slice(&order.from_quat(&p.rotation));
            }
        }
    }
    let next = |t: usize| (t + 1).min(n - 1);
    let rows = |w_: usize, f: &dyn Fn(usize) -> Vec<f64>| Array::new(vec![n, w_], (0..n).flat_map(f).collect());
    let full = |a: Array<f64>| ActionStream { values: a, index: (0..n as i64).collect() };
    let head = rows(2, &|_| super::script::HEAD.to_vec());
    let waist = rows(2, &|_| super::script::WAIST.to_vec());
    ProprioStats {
        timestamp: (0..n).map(|t| 1_740_000_000_000_000_000i64 + (t as i64) * 33_333_333).collect(),
        joint_position: Array::new(vec![n, 14], jp),
        joint_current_value: Array::new(vec![n, 14], cur),
        effector_position: rows(2, &|t| w.demo.gripper[t].to_vec()),
        end_position: Array::new(vec![n, 2, 3], ep),
        end_orientation: Array::new(vec![n, 2, 4], eo),
        head_position: head.clone(),
        waist_position: waist.clone(),
        robot_position: Array::new(vec![0], vec![]),
        robot_orientation: Array::new(vec![0], vec![]),
        action_joint: full(rows(14, &|t| w.demo.joints[next(t)].to_vec())),
        action_effector: full(rows(2, &|t| w.demo.gripper_cmd[t].to_vec())),
        action_end_position: full(Array::new(vec![n, 2, 3], aep)),
        action_end_orientation: Array::new(vec![n, 2, 4], aeo),
        action_head: full(head),
        action_waist: full(waist),
        action_robot_velocity: full(rows(2, &|_| vec![0.0, 0.0])),
    }
}

/// Write episode `k`; returns its id. A complete episode already on disk is kept.
pub fn write_episode(root: &Path, cfg: &SynthConfig, k: usize, progress: &dyn Fn(usize)) -> Result<String> {
    let ep = episode_id(cfg, k);
    let n = cfg.frames;
    let gt_done = root.join(format!("ground_truth/{}/{ep}/done", cfg.task_id));
    if gt_done.exists() && root.join(format!("proprio_stats/{}/{ep}/proprio_stats.h5", cfg.task_id)).exists() {
        progress(n);
        return Ok(ep.to_string());
    }
    let world = EpisodeWorld::new(cfg, episode_seed(cfg, k));
    let mut rng = ChaCha8Rng::seed_from_u64(episode_seed(cfg, k) ^ 0xDEAD_BEEF);
    let staged = crate::atomic::Staged::new(root, &ep.to_string())?;
    let stage = staged.path().to_path_buf();
    let rel = trees(cfg, ep);
    let obs = stage.join(&rel[0]);
    let gt = stage.join(&rel[3]);
    let videos = CAMERAS.map(|cam| obs.join(format!("videos/{cam}_color.mp4")));
    let noise_rngs: Vec<Mutex<ChaCha8Rng>> = (0..n)
        .map(|t| Mutex::new(ChaCha8Rng::seed_from_u64(episode_seed(cfg, k).wrapping_add(7919 * t as u64))))
        .collect();
    let head_depth = |t: usize, r: &[super::raster::Render; 3]| -> Result<()> {
        let mut rg = noise_rngs[t].lock().expect("rng mutex");
        let d = sensor_depth(&r[0], &mut *rg);
        write_depth_png(&obs.join(format!("depth/head_depth_{t:06}.png")), &d, DepthUnit::Millimetre)
    };
    super::stage::render_episode(&world, n, &videos, VideoCodec::Av1, &gt, &head_depth, progress)?;
    // Cameras: intrinsics, mounts, and per-frame c2b with a constant calibration drift.
    let cam_dir = stage.join(camera_dir(cfg.param_layout, cfg.task_id, ep));
    let mounts = g1::camera_mounts();
    for (c, cam) in CAMERAS.iter().enumerate() {
        write_intrinsics(&cam_dir.join(format!("{cam}_intrinsic_params.json")), &world.intrinsics[c])?;
        write_extrinsic(&cam_dir.join(format!("{cam}_extrinsic_params.json")), &mounts[c].2)?;
        let drift: Pose = calibration_drift(&mut rng);
        let poses: Vec<Pose> = (0..n).map(|t| world.camera_poses(t)[c] * drift).collect();
        write_extrinsics_aligned(&cam_dir.join(format!("{cam}_extrinsic_params_aligned.json")), &poses)?;
    }
    proprio(&world, n, QuatOrder::Xyzw).write(&stage.join(&rel[2]).join("proprio_stats.h5"))?;
    truth::write_episode(&gt, &world, n)?;
    staged.commit_trees(root, &rel)?;
    let tpath = root.join(format!("task_info/task_{}.json", cfg.task_id));
    let mut eps = if tpath.exists() { read_task_file(&tpath)? } else { vec![] };
    eps.retain(|e| e.episode_key() != ep.to_string());
    eps.push(EpisodeTaskInfo {
        episode_id: serde_json::json!(ep),
        task_name: TASK_NAME.into(),
        init_scene_text: "A mug and a basket on a wooden table.".into(),
        label_info: LabelInfo { action_config: world.demo.segments.clone() },
        task_id: None,
    });
    eps.sort_by_key(|e| e.episode_key().parse::<u64>().unwrap_or(0));
    write_task_file(&tpath, &eps)?;
    Ok(ep.to_string())
}
