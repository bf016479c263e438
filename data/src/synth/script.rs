//! The scripted demonstration (mug → basket with the right arm): keyframed TCP poses with
//! minimum-jerk timing, per-frame IK seeded by the previous frame, the gripper signal, the
//! carried object following the TCP, and the motion/skill phases as ground truth.

use super::scene::Scene;
use crate::geom::Pose;
use crate::robot::ik::{IkOptions, solve};
use crate::robot::{JointValues, Robot, g1};
use crate::task_info::ActionSegment;
use nalgebra::{Translation3, UnitQuaternion};
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

/// Tilt of the gripper axis from vertical (rad).
pub const TILT: f64 = 0.52;
/// Keyframe transitions planned in joint space (approach, carry).
pub const MOTION_SEGMENTS: [usize; 2] = [0, 4];
/// Cartesian tracking tolerance of skill segments (m).
pub const TRACK_TOL: f64 = 2e-3;
/// Yaw candidates tried per episode.
pub const YAW_CANDIDATES: usize = 12;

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
    /// Largest IK position error at the keyframes (m).
    pub max_ik_error: f64,
    /// Per frame, the TCP's distance from the straight Cartesian path of skill segments (m);
    /// 0 in joint-space motion segments.
    pub ik_errors: Vec<f64>,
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

/// The right arm's TCP and its home pose.
struct Arm<'a> {
    robot: &'a Robot,
    tool: Pose,
    home: [f64; 14],
    q0: JointValues,
}

impl Arm<'_> {
    fn tcp(&self, q: &JointValues) -> Pose {
        self.robot.link_pose(q, g1::RIGHT_FLANGE).expect("the G1 robot has this flange link") * self.tool
    }
    fn solve(
        &self,
        target: &Pose,
        seed: &JointValues,
        opt: &IkOptions,
        rng: &mut impl Rng,
    ) -> crate::robot::ik::IkSolution {
        solve(self.robot, &g1::RIGHT_JOINTS, g1::RIGHT_FLANGE, &self.tool, target, seed, opt, rng)
    }
}

/// Run the script for `n` frames (n ≥ 60).
pub fn script(robot: &Robot, scene: &Scene, n: usize, rng: &mut impl Rng) -> Demo {
    let mut home = [0.0; 14];
    home[..7].copy_from_slice(&HOME_LEFT);
    home[7..].copy_from_slice(&HOME_RIGHT);
    let arm =
        Arm { robot, tool: Pose::translation(0.0, 0.0, g1::TCP_OFFSET), home, q0: frame_values(&home, [0.0, 0.0]) };
    let keys = keyframes(&arm, scene, rng);
    // Fractions of the episode per transition; the rest holds still.
    let fracs = [0.20, 0.11, 0.07, 0.10, 0.20, 0.09, 0.07, 0.10];
    let mut bounds = vec![0usize];
    for f in fracs {
        let last = *bounds.last().expect("bounds starts with 0");
        bounds.push((last + (f * n as f64).round() as usize).min(n - 1));
    }
    let (q_keys, max_err) = solve_keyframes(&arm, &keys, rng);
    let mut demo = track(&arm, scene, &keys, &q_keys, &bounds, n, rng);
    demo.max_ik_error = max_err;
    (demo.segments, demo.phases) = labels(scene, &bounds);
    demo
}

/// The TCP keyframes: home, four pick poses over the mug, four place poses over the basket.
fn keyframes(arm: &Arm<'_>, scene: &Scene, rng: &mut impl Rng) -> Vec<Pose> {
    let (mug, basket) = (&scene.objects[0], &scene.objects[1]);
    let table = scene.table.height;
    let h = mug.dims[1];
    let grasp_z = table + 0.6 * h;
    // The gripper points down, pitched by TILT (a vertical gripper leaves the G1's wrist a thin
    // reachable shell over a table). The pick keyframes share one yaw and the place keyframes
    // another (the carry between them is planned in joint space): for each, the yaw whose
    // keyframes IK reaches best from the home pose.
    let m = mug.pose.translation.vector;
    let b = basket.pose.translation.vector;
    let drop_z = table + 0.008 + 0.6 * h;
    let rot = |yaw: f64| {
        UnitQuaternion::from_euler_angles(0.0, 0.0, yaw)
            * UnitQuaternion::from_euler_angles(0.0, -TILT, 0.0)
            * UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0)
    };
    let pick = |yaw: f64| -> Vec<Pose> {
        [grasp_z + 0.10, grasp_z, grasp_z, grasp_z + 0.10]
            .iter()
            .map(|z| Pose::from_parts(Translation3::new(m.x, m.y, *z), rot(yaw)))
            .collect()
    };
    let place = |yaw: f64| -> Vec<Pose> {
        [drop_z + basket.dims[2] + 0.05, drop_z, drop_z, drop_z + 0.10]
            .iter()
            .map(|z| Pose::from_parts(Translation3::new(b.x, b.y, *z), rot(yaw)))
            .collect()
    };
    let probe = IkOptions { restarts: 4, ..IkOptions::default() };
    let mut rr = rand_chacha::ChaCha8Rng::seed_from_u64(rng.r#gen());
    let mut best_yaw = |make: &dyn Fn(f64) -> Vec<Pose>| -> f64 {
        let mut best = (0.0, f64::INFINITY);
        for i in 0..YAW_CANDIDATES {
            let y = std::f64::consts::TAU * i as f64 / YAW_CANDIDATES as f64;
            let e = make(y).iter().map(|k| arm.solve(k, &arm.q0, &probe, &mut rr).pos_err).fold(0.0, f64::max);
            if e < best.1 {
                best = (y, e);
            }
            if e < 1e-3 {
                break;
            }
        }
        best.0
    };
    let (yaw_pick, yaw_place) = (best_yaw(&pick), best_yaw(&place));
    let mut keys = vec![arm.tcp(&arm.q0)];
    keys.extend(pick(yaw_pick));
    keys.extend(place(yaw_place));
    keys
}

/// Joint solutions at the keyframes, each seeded by the previous one, and the largest
/// keyframe position error.
fn solve_keyframes(arm: &Arm<'_>, keys: &[Pose], rng: &mut impl Rng) -> (Vec<JointValues>, f64) {
    let opt = IkOptions::default();
    let mut q_keys = vec![arm.q0.clone()];
    let mut key_err: f64 = 0.0;
    for i in 1..keys.len() {
        let prev = q_keys[i - 1].clone();
        if i > 1 && keys[i] == keys[i - 1] {
            // A hold (gripper closing/opening): same joints.
            q_keys.push(prev);
            continue;
        }
        // Seeded by the previous keyframe for continuity; from home when that does not converge.
        let mut sol = arm.solve(&keys[i], &prev, &opt, rng);
        if !sol.converged {
            let alt = arm.solve(&keys[i], &arm.q0, &opt, rng);
            if alt.pos_err + alt.rot_err < sol.pos_err + sol.rot_err {
                sol = alt;
            }
        }
        key_err = key_err.max(sol.pos_err);
        q_keys.push(sol.q);
    }
    (q_keys, key_err)
}

/// Every frame: joints along the keyframe transitions (motion segments in joint space, skill
/// segments tracking the straight Cartesian path), the gripper, and the mug carried by the TCP
/// between grasp and release. Segments and phases are left empty (`labels`).
fn track(
    arm: &Arm<'_>,
    scene: &Scene,
    keys: &[Pose],
    q_keys: &[JointValues],
    bounds: &[usize],
    n: usize,
    rng: &mut impl Rng,
) -> Demo {
    let opt = IkOptions::default();
    let grasp_state = g1::gripper_state(scene.objects[0].dims[0]);
    let lerp_q = |a: &JointValues, b: &JointValues, s: f64| -> JointValues {
        let mut q = a.clone();
        for name in g1::RIGHT_JOINTS {
            q.insert(name.into(), a[name] * (1.0 - s) + b[name] * s);
        }
        q
    };
    let mut d = Demo {
        joints: Vec::with_capacity(n),
        gripper: Vec::with_capacity(n),
        gripper_cmd: Vec::with_capacity(n),
        object_poses: Vec::with_capacity(n),
        segments: vec![],
        phases: vec![],
        max_ik_error: 0.0,
        ik_errors: Vec::with_capacity(n),
    };
    let mut q = arm.q0.clone();
    let mut attach: Option<Pose> = None;
    let mut mug_pose = scene.objects[0].pose;
    for t in 0..n {
        let seg = bounds.windows(2).position(|w| t >= w[0] && t < w[1]).unwrap_or(keys.len() - 2);
        let s = if t >= *bounds.last().expect("bounds starts with 0") {
            1.0
        } else {
            min_jerk((t - bounds[seg]) as f64 / (bounds[seg + 1] - bounds[seg]).max(1) as f64)
        };
        // Motion segments (approach, carry) interpolate in joint space between keyframe
        // solutions; skill segments track the straight Cartesian path, falling back on the
        // joint-space path where the tracking IK cannot follow it.
        let joint_path = lerp_q(&q_keys[seg], &q_keys[seg + 1], s);
        if MOTION_SEGMENTS.contains(&seg) {
            q = joint_path;
            d.ik_errors.push(0.0);
        } else {
            let target = interp(&keys[seg], &keys[seg + 1], s);
            let sol = arm.solve(&target, &q, &opt, rng);
            if sol.pos_err < TRACK_TOL {
                d.ik_errors.push(sol.pos_err);
                q = sol.q;
            } else {
                d.ik_errors.push((arm.tcp(&joint_path).translation.vector - target.translation.vector).norm());
                q = joint_path;
            }
        }
        let mut row = arm.home;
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
        let tcp = arm.tcp(&q);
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
        d.joints.push(row);
        d.gripper.push([0.0, g]);
        d.gripper_cmd.push([0.0, c]);
        d.object_poses.push(poses);
    }
    d
}

/// The released-style action segments (Pick, Place) and our motion/skill phases.
fn labels(scene: &Scene, bounds: &[usize]) -> (Vec<ActionSegment>, Vec<Phase>) {
    let (mug, basket) = (&scene.objects[0], &scene.objects[1]);
    let lift_end = bounds[4];
    let segments = vec![
        ActionSegment {
            start_frame: 0,
            end_frame: lift_end,
            action_text: format!("Pick up the {} from the table.", mug.name),
            skill: "Pick".into(),
        },
        ActionSegment {
            start_frame: lift_end,
            end_frame: bounds[8].max(lift_end + 1),
            action_text: format!("Place the {} into the {}.", mug.name, basket.name),
            skill: "Place".into(),
        },
    ];
    let ph = |kind: &str, name: &str, a: usize, b: usize| Phase {
        arm: "right".into(),
        kind: kind.into(),
        name: name.into(),
        start_frame: a,
        end_frame: b,
    };
    let phases = vec![
        ph("motion", "approach", bounds[0], bounds[1]),
        ph("skill", "pick", bounds[1], bounds[4]),
        ph("motion", "carry", bounds[4], bounds[5]),
        ph("skill", "place", bounds[5], bounds[8]),
    ];
    (segments, phases)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::{EpisodeWorld, SynthConfig, episode_seed};

    #[test]
    fn scripted_demo_reaches_its_targets_and_carries_the_mug_into_the_basket() {
        let cfg = SynthConfig { frames: 90, width: 64, height: 64, ..Default::default() };
        for k in 0..6 {
            let w = EpisodeWorld::new(&cfg, episode_seed(&cfg, k));
            assert!(w.demo.max_ik_error < crate::synth::KEY_TOL, "episode {k}: IK error {} m", w.demo.max_ik_error);
            let last = w.demo.object_poses.last().unwrap();
            let (mug, basket) = (last[0].translation.vector, last[1].translation.vector);
            let b = &w.scene.objects[1].dims;
            assert!(
                (mug.x - basket.x).abs() < b[0] / 2.0 && (mug.y - basket.y).abs() < b[1] / 2.0,
                "episode {k}: mug at {mug:?}, basket at {basket:?}"
            );
            assert!(
                (mug.z - w.scene.table.height - 0.008).abs() < 0.01,
                "episode {k}: mug rests on the basket floor, z = {}",
                mug.z
            );
            // Joint limits hold on every frame.
            for row in &w.demo.joints {
                for (name, q) in g1::RIGHT_JOINTS.iter().zip(&row[7..]) {
                    let j = w.robot.joint(name).unwrap();
                    assert!(*q >= j.lower - 1e-9 && *q <= j.upper + 1e-9);
                }
            }
        }
    }
}
