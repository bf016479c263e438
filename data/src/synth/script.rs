//! The scripted demonstration (mug → basket with the right arm): keyframed TCP poses with
//! minimum-jerk timing, per-frame IK seeded by the previous frame, the gripper signal, the
//! carried object following the TCP, and the motion/skill phases as ground truth.

use super::scene::Scene;
use crate::geom::Pose;
use crate::robot::ik::{IkOptions, solve};
use crate::robot::{JointValues, Robot, g1};
use crate::task_info::ActionSegment;
use nalgebra::{Translation3, UnitQuaternion};
use rand::Rng;
use serde::{Deserialize, Serialize};

/// Home joints (the reference pose of `agibot-data.md` §4.5).
pub const HOME_LEFT: [f64; 7] = [-1.0610, 0.6017, 0.2783, -1.2697, 0.7225, 1.4796, -0.1850];
pub const HOME_RIGHT: [f64; 7] = [1.0736, -0.6105, -0.2793, 1.2836, -0.7302, -1.4487, 0.1876];
pub const HEAD: [f64; 2] = [0.0, 0.4363];
pub const WAIST: [f64; 2] = [0.5061, 0.27];

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Phase {
    pub arm: String,
    /// "motion" (free space, re-plannable) or "skill" (contact-rich, moves with the object).
    pub kind: String,
    pub name: String,
    pub start_frame: usize,
    pub end_frame: usize,
}

/// Everything that moves, per frame.
#[derive(Clone, Debug)]
pub struct Demo {
    /// (N, 14) arm joints, left then right.
    pub joints: Vec<[f64; 14]>,
    /// Gripper state 0 (open) … 120 (closed), [left, right].
    pub gripper: Vec<[f64; 2]>,
    /// Gripper command 0 (open) … 1 (closed).
    pub gripper_cmd: Vec<[f64; 2]>,
    /// world_from_object per object per frame.
    pub object_poses: Vec<Vec<Pose>>,
    pub segments: Vec<ActionSegment>,
    pub phases: Vec<Phase>,
    /// Largest IK position error over the episode (m).
    pub max_ik_error: f64,
}

fn min_jerk(t: f64) -> f64 {
    let t = t.clamp(0.0, 1.0);
    t * t * t * (10.0 - 15.0 * t + 6.0 * t * t)
}

fn interp(a: &Pose, b: &Pose, s: f64) -> Pose {
    let t = a.translation.vector.lerp(&b.translation.vector, s);
    Pose::from_parts(Translation3::from(t), a.rotation.slerp(&b.rotation, s))
}

/// Joint values for one frame.
pub fn frame_values(j: &[f64; 14], g: [f64; 2]) -> JointValues {
    g1::joint_values(j, HEAD, WAIST, g)
}

/// Run the script for `n` frames (n ≥ 60).
pub fn script(robot: &Robot, scene: &Scene, n: usize, rng: &mut impl Rng) -> Demo {
    let tool = Pose::translation(0.0, 0.0, g1::TCP_OFFSET);
    let mut home = [0.0; 14];
    home[..7].copy_from_slice(&HOME_LEFT);
    home[7..].copy_from_slice(&HOME_RIGHT);
    let q0 = frame_values(&home, [0.0, 0.0]);
    let tcp0 = robot.link_pose(&q0, g1::RIGHT_FLANGE).expect("flange in chain") * tool;

    let (mug, basket) = (&scene.objects[0], &scene.objects[1]);
    let table = scene.table.height;
    let [r, h, _] = mug.dims;
    let grasp_z = table + 0.6 * h;
    // Top-down TCP (flange z → world −z), yaw following the mug's yaw.
    let (_, _, mug_yaw) = mug.pose.rotation.euler_angles();
    let down = |yaw: f64| UnitQuaternion::from_euler_angles(0.0, 0.0, yaw) * UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0);
    let yaw = mug_yaw + 1.2;
    let at = |x: f64, y: f64, z: f64| Pose::from_parts(Translation3::new(x, y, z), down(yaw));
    let m = mug.pose.translation.vector;
    let b = basket.pose.translation.vector;
    let drop_z = table + 0.008 + 0.6 * h;
    let keys = [
        tcp0,
        at(m.x, m.y, grasp_z + 0.12),
        at(m.x, m.y, grasp_z),
        at(m.x, m.y, grasp_z),
        at(m.x, m.y, grasp_z + 0.15),
        at(b.x, b.y, drop_z + basket.dims[2] + 0.06),
        at(b.x, b.y, drop_z),
        at(b.x, b.y, drop_z),
        at(b.x, b.y, drop_z + 0.12),
    ];
    // Fractions of the episode per transition; the rest holds still.
    let fracs = [0.20, 0.11, 0.07, 0.10, 0.20, 0.09, 0.07, 0.10];
    let mut bounds = vec![0usize];
    for f in fracs {
        let last = *bounds.last().expect("non-empty");
        bounds.push((last + (f * n as f64).round() as usize).min(n - 1));
    }
    let grasp_state = 120.0 * (1.0 - (r / g1::FINGER_OPEN).min(1.0));
    let opt = IkOptions::default();
    let mut joints = Vec::with_capacity(n);
    let mut gripper = Vec::with_capacity(n);
    let mut cmd = Vec::with_capacity(n);
    let mut object_poses = Vec::with_capacity(n);
    let mut q = q0.clone();
    let mut max_err: f64 = 0.0;
    let mut attach: Option<Pose> = None;
    let mut mug_pose = mug.pose;
    for t in 0..n {
        let seg = bounds.windows(2).position(|w| t >= w[0] && t < w[1]).unwrap_or(keys.len() - 2);
        let s = if t >= *bounds.last().expect("non-empty") { 1.0 } else { min_jerk((t - bounds[seg]) as f64 / (bounds[seg + 1] - bounds[seg]).max(1) as f64) };
        let target = interp(&keys[seg], &keys[seg + 1], s);
        let sol = solve(robot, &g1::RIGHT_JOINTS, g1::RIGHT_FLANGE, &tool, &target, &q, &opt, rng);
        max_err = max_err.max(sol.pos_err);
        q = sol.q;
        let mut row = home;
        for (k, name) in g1::RIGHT_JOINTS.iter().enumerate() {
            row[7 + k] = q[*name];
        }
        // Gripper: closes over transition 2→3, opens over 6→7.
        let g = match seg {
            2 => grasp_state * s,
            3..=5 => grasp_state,
            6 => grasp_state * (1.0 - s),
            _ if t >= bounds[3] && t < bounds[6] => grasp_state,
            _ => 0.0,
        };
        let c = if (2..6).contains(&seg) { 1.0 } else { 0.0 };
        let tcp = robot.link_pose(&q, g1::RIGHT_FLANGE).expect("flange") * tool;
        if seg == 3 && attach.is_none() {
            attach = Some(tcp.inverse() * mug_pose);
        }
        if seg >= 6 && attach.is_some() {
            attach = None;
        }
        if let Some(a) = attach {
            mug_pose = tcp * a;
        }
        let mut poses: Vec<Pose> = scene.objects.iter().map(|o| o.pose).collect();
        poses[0] = mug_pose;
        joints.push(row);
        gripper.push([0.0, g]);
        cmd.push([0.0, c]);
        object_poses.push(poses);
    }
    let lift_end = bounds[4];
    let segments = vec![
        ActionSegment { start_frame: 0, end_frame: lift_end, action_text: format!("Pick up the {} from the table.", mug.name), skill: "Pick".into() },
        ActionSegment { start_frame: lift_end, end_frame: bounds[8].max(lift_end + 1), action_text: format!("Place the {} into the {}.", mug.name, basket.name), skill: "Place".into() },
    ];
    let ph = |kind: &str, name: &str, a: usize, b: usize| Phase { arm: "right".into(), kind: kind.into(), name: name.into(), start_frame: a, end_frame: b };
    let phases = vec![
        ph("motion", "approach", bounds[0], bounds[1]),
        ph("skill", "pick", bounds[1], bounds[4]),
        ph("motion", "carry", bounds[4], bounds[5]),
        ph("skill", "place", bounds[5], bounds[8]),
    ];
    Demo { joints, gripper, gripper_cmd: cmd, object_poses, segments, phases, max_ik_error: max_err }
}
