//! A closed-loop simulator of the synthetic world, for evaluating policies where the paper could
//! only use a real robot: `step(action)` moves the G1's arms towards joint-position targets
//! within their joint and speed limits and drives the grippers towards their commands; the mug
//! is carried by a gripper that closes on it and dropped onto the surface below when released;
//! `render()` gives the three views at the policy's resolution.
//!
//! Rules (kinematic, no dynamics):
//! - **Action** = LeRobot's `action` layout: 14 joint-position targets (left 7, right 7) and 2
//!   gripper commands 0 (open) … 1 (closed). Targets are clamped to the joint limits and each
//!   step moves every joint by at most `max_joint_speed / fps`.
//! - **Grippers** move their state (0 open … 120 closed, the release's units) towards
//!   `120 · command` at `gripper_speed`; a gripper closing on an object stops at the state where
//!   the fingers touch it (`g1::gripper_state(radius)`).
//! - **Grasp**: a closing gripper whose TCP is between the fingers' reach of the mug (within its
//!   radius of the mug's axis, between its base and top) attaches the mug at the moment the
//!   fingers touch it; it then moves rigidly with the TCP.
//! - **Release**: a holding gripper opening past the touching state releases the mug, which
//!   keeps its x, y and heading and comes to rest upright on what is below: the basket's floor
//!   (inside the basket's footprint), the table, or the floor (off the table).
//! - **Success**: the mug at rest inside the basket (centre within the basket's footprint, base
//!   on its floor, not held).

use super::scene::Scene;
use super::script::{HOME_LEFT, HOME_RIGHT, frame_values};
use super::{StateRenderer, intrinsics};
use crate::geom::Pose;
use crate::robot::{Robot, g1};
use crate::video::RgbFrame;
use nalgebra::{Translation3, UnitQuaternion};
use rand::SeedableRng;

/// The basket floor's height above the table (the scripted demos drop the mug there).
pub const BASKET_FLOOR: f64 = 0.008;

#[derive(Clone, Debug)]
pub struct SimConfig {
    /// Render size of every view.
    pub width: u32,
    pub height: u32,
    pub fps: u32,
    /// rad/s per joint (default 3, the `velocity` limit of our G1 URDF).
    pub max_joint_speed: f64,
    /// Gripper state units (0 … 120) per second.
    pub gripper_speed: f64,
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig { width: 64, height: 48, fps: 30, max_joint_speed: 3.0, gripper_speed: 600.0 }
    }
}

/// One step's command (LeRobot's `action` layout).
#[derive(Clone, Debug, PartialEq)]
pub struct Action {
    pub joints: [f64; 14],
    /// 0 open … 1 closed, [left, right].
    pub gripper: [f64; 2],
}

/// What happened in one step.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct StepInfo {
    /// The arm (0 left, 1 right) that grasped the mug in this step.
    pub grasped: Option<usize>,
    pub released: bool,
    pub success: bool,
}

pub struct Sim {
    pub cfg: SimConfig,
    pub scene: Scene,
    robot: Robot,
    renderer: StateRenderer,
    /// Arm joints, left 7 then right 7.
    pub joints: [f64; 14],
    /// Gripper states 0 … 120, [left, right].
    pub gripper: [f64; 2],
    /// world_from_object per object.
    pub objects: Vec<Pose>,
    /// The arm holding the mug and tcp_from_mug.
    held: Option<(usize, Pose)>,
    pub steps: usize,
}

impl Sim {
    /// The robot at its home pose, grippers open, objects where `scene` puts them.
    pub fn new(scene: Scene, cfg: SimConfig) -> Sim {
        let robot = g1::robot();
        let synth = super::SynthConfig { width: cfg.width, height: cfg.height, ..Default::default() };
        let renderer = StateRenderer::new(robot.clone(), scene.clone(), intrinsics(&synth));
        let mut joints = [0.0; 14];
        joints[..7].copy_from_slice(&HOME_LEFT);
        joints[7..].copy_from_slice(&HOME_RIGHT);
        let objects = scene.objects.iter().map(|o| o.pose).collect();
        Sim { cfg, scene, robot, renderer, joints, gripper: [0.0; 2], objects, held: None, steps: 0 }
    }

    /// An evaluation layout: the synthetic world's scene sampler with its own seed.
    pub fn random(seed: u64, cfg: SimConfig) -> Sim {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        Sim::new(Scene::sample(&mut rng, false), cfg)
    }

    /// An evaluation layout in one fixed workspace: the scene of `scene_seed` (as
    /// `SynthConfig::scene_seed` makes the demos) with the mug and basket placed by `seed`.
    pub fn in_workspace(scene_seed: u64, seed: u64, cfg: SimConfig) -> Sim {
        let base = Scene::sample(&mut rand_chacha::ChaCha8Rng::seed_from_u64(scene_seed), false);
        Sim::new(base.relayout(&mut rand_chacha::ChaCha8Rng::seed_from_u64(seed)), cfg)
    }

    /// The TCP of arm `a` (0 left, 1 right) at the current joints.
    pub fn tcp(&self, a: usize) -> Pose {
        let q = frame_values(&self.joints, self.gripper);
        let flange = [g1::LEFT_FLANGE, g1::RIGHT_FLANGE][a];
        self.robot.link_pose(&q, flange).expect("the G1 has both flanges") * Pose::translation(0.0, 0.0, g1::TCP_OFFSET)
    }

    /// `observation.state`: the 14 joints and the 2 gripper states.
    pub fn state(&self) -> Vec<f32> {
        self.joints.iter().chain(&self.gripper).map(|&x| x as f32).collect()
    }

    pub fn holding(&self) -> Option<usize> {
        self.held.map(|h| h.0)
    }

    /// Apply one action for 1/fps seconds.
    pub fn step(&mut self, a: &Action) -> StepInfo {
        let dq = self.cfg.max_joint_speed / self.cfg.fps as f64;
        for (k, name) in g1::LEFT_JOINTS.iter().chain(g1::RIGHT_JOINTS.iter()).enumerate() {
            let j = self.robot.joint(name).expect("the G1 has its arm joints");
            let target = a.joints[k].clamp(j.lower, j.upper);
            self.joints[k] += (target - self.joints[k]).clamp(-dq, dq);
        }
        let mut info = StepInfo::default();
        let touch = g1::gripper_state(self.scene.objects[0].dims[0]);
        let dg = self.cfg.gripper_speed / self.cfg.fps as f64;
        for arm in 0..2 {
            let before = self.gripper[arm];
            let target = 120.0 * a.gripper[arm].clamp(0.0, 1.0);
            let mut g = before + (target - before).clamp(-dg, dg);
            match self.held {
                Some((h, _)) if h == arm && g < touch => {
                    self.held = None;
                    self.objects[0] = self.rest(&self.objects[0]);
                    info.released = true;
                }
                Some((h, _)) if h == arm => g = g.min(touch),
                None if g > before && before < touch && g >= touch && self.between_fingers(arm) => {
                    g = touch;
                    self.held = Some((arm, self.tcp(arm).inverse() * self.objects[0]));
                    info.grasped = Some(arm);
                }
                _ => {}
            }
            self.gripper[arm] = g;
        }
        if let Some((arm, rel)) = self.held {
            self.objects[0] = self.tcp(arm) * rel;
        }
        self.steps += 1;
        info.success = self.success();
        info
    }

    /// The mug between arm `arm`'s fingers: its TCP within the mug's radius of the mug's axis,
    /// between its base and top.
    fn between_fingers(&self, arm: usize) -> bool {
        let (m, p) = (&self.scene.objects[0], self.objects[0]);
        let local = p.inverse() * nalgebra::Point3::from(self.tcp(arm).translation.vector);
        let r = (local.x * local.x + local.y * local.y).sqrt();
        r <= m.dims[0] && (0.0..=m.dims[1]).contains(&local.z)
    }

    /// Where a released object comes to rest: upright, same x, y and heading, on the surface
    /// below it.
    fn rest(&self, p: &Pose) -> Pose {
        let t = p.translation.vector;
        let x_axis = p.rotation * nalgebra::Vector3::x();
        let yaw = x_axis.y.atan2(x_axis.x);
        let table = &self.scene.table;
        let on_table = (t.x - table.centre[0]).abs() <= table.size[0] / 2.0
            && (t.y - table.centre[1]).abs() <= table.size[1] / 2.0;
        let z = if self.in_basket(t.x, t.y) {
            table.height + BASKET_FLOOR
        } else if on_table {
            table.height
        } else {
            0.0
        };
        Pose::from_parts(Translation3::new(t.x, t.y, z), UnitQuaternion::from_euler_angles(0.0, 0.0, yaw))
    }

    fn in_basket(&self, x: f64, y: f64) -> bool {
        let b = &self.scene.objects[1];
        let local = self.objects[1].inverse() * nalgebra::Point3::new(x, y, self.objects[1].translation.z);
        local.x.abs() < b.dims[0] / 2.0 && local.y.abs() < b.dims[1] / 2.0
    }

    /// The mug at rest inside the basket.
    pub fn success(&self) -> bool {
        let t = self.objects[0].translation.vector;
        self.held.is_none() && self.in_basket(t.x, t.y) && (t.z - self.scene.table.height - BASKET_FLOOR).abs() < 0.01
    }

    /// The three views (head, left wrist, right wrist) at `cfg.width`×`cfg.height`.
    pub fn render(&self) -> [RgbFrame; 3] {
        let q = frame_values(&self.joints, self.gripper);
        let c2w = g1::CAMERA_LINKS.map(|l| self.robot.link_pose(&q, l).expect("camera link in chain"));
        self.renderer.render(&self.objects, &q, &c2w).map(|r| r.rgb)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::{EpisodeWorld, SynthConfig, episode_seed};

    /// The scripted demos' actions (next frame's joints, the gripper commands) replayed in
    /// closed loop put the mug into the basket.
    #[test]
    fn replaying_scripted_demonstrations_succeeds() {
        let cfg = SynthConfig { frames: 120, width: 64, height: 48, ..Default::default() };
        replay_succeeds(&cfg);
        // One fixed workspace (the policy study's): the demos differ only in layout, and so do
        // the evaluation layouts of that workspace.
        let ws = SynthConfig { scene_seed: Some(7), ..cfg };
        replay_succeeds(&ws);
        let scenes: Vec<Scene> = (0..3).map(|k| EpisodeWorld::new(&ws, episode_seed(&ws, k)).scene).collect();
        let evals: Vec<Scene> = (0..3).map(|k| Sim::in_workspace(7, 100 + k, SimConfig::default()).scene).collect();
        let look = |s: &Scene| (s.table.colour, s.light_dir, s.wall_colour, s.objects[0].dims, s.objects[1].colour);
        let poses = |s: &Scene| (s.objects[0].pose.translation.vector, s.objects[1].pose.translation.vector);
        for s in scenes.iter().chain(&evals) {
            assert_eq!(look(s), look(&scenes[0]), "one workspace's appearance");
            let m = s.objects[0].pose.translation.vector;
            assert!(
                (0.62..0.72).contains(&m.x) && (-0.24..-0.14).contains(&m.y),
                "mug within the sampler's box: {m:?}"
            );
        }
        for (i, a) in scenes.iter().chain(&evals).enumerate() {
            for b in scenes.iter().chain(&evals).skip(i + 1) {
                assert_ne!(poses(a), poses(b), "layouts differ");
            }
        }
    }

    fn replay_succeeds(cfg: &SynthConfig) {
        for k in 0..4 {
            let w = EpisodeWorld::new(cfg, episode_seed(cfg, k));
            let mut sim = Sim::new(w.scene.clone(), SimConfig::default());
            let d = &w.demo;
            let (mut grasped, mut released) = (None, false);
            for t in 0..d.joints.len() {
                let next = d.joints[(t + 1).min(d.joints.len() - 1)];
                let info = sim.step(&Action { joints: next, gripper: d.gripper_cmd[t] });
                grasped = grasped.or(info.grasped);
                released |= info.released;
            }
            assert_eq!(grasped, Some(1), "episode {k}: the right gripper grasps the mug");
            assert!(released && sim.success(), "episode {k}: mug at {:?}", sim.objects[0].translation);
        }
    }

    #[test]
    fn grasp_needs_the_mug_between_the_fingers_and_release_drops_it() {
        let cfg = SynthConfig { frames: 120, width: 64, height: 48, ..Default::default() };
        let w = EpisodeWorld::new(&cfg, episode_seed(&cfg, 0));
        let mut sim = Sim::new(w.scene.clone(), SimConfig::default());
        // Closing with the arm swung away from the mug grasps nothing and closes fully.
        let mut away = sim.joints;
        away[7] -= 0.6;
        for _ in 0..20 {
            sim.step(&Action { joints: away, gripper: [0.0, 0.0] });
        }
        assert!(!sim.between_fingers(1));
        for _ in 0..10 {
            assert_eq!(sim.step(&Action { joints: away, gripper: [0.0, 1.0] }).grasped, None);
        }
        assert!((sim.gripper[1] - 120.0).abs() < 1e-9 && sim.holding().is_none());
        // Replay to the grasp, then lift and open over the table: the mug lands on the table.
        let mut sim = Sim::new(w.scene.clone(), SimConfig::default());
        let d = &w.demo;
        let mut t = 0;
        while sim.holding().is_none() {
            sim.step(&Action { joints: d.joints[t + 1], gripper: d.gripper_cmd[t] });
            t += 1;
        }
        let touch = g1::gripper_state(w.scene.objects[0].dims[0]);
        assert!((sim.gripper[1] - touch).abs() < 1e-9, "the fingers stop on the mug");
        // Follow the demo's lift: the held mug rises with the gripper.
        let z0 = sim.objects[0].translation.z;
        while sim.objects[0].translation.z < z0 + 0.05 {
            sim.step(&Action { joints: d.joints[t + 1], gripper: d.gripper_cmd[t] });
            t += 1;
            assert!(sim.holding() == Some(1), "frame {t}: the mug stays in the gripper while it closes");
        }
        let up = sim.joints;
        let info = sim.step(&Action { joints: up, gripper: [0.0, 0.0] });
        assert!(info.released && !info.success);
        let z = sim.objects[0].translation.z;
        assert!((z - w.scene.table.height).abs() < 1e-9, "released over the table, it rests on it: z = {z}");
    }

    #[test]
    fn joint_limits_and_speeds_hold_and_layouts_are_deterministic() {
        let mut sim = Sim::random(7, SimConfig::default());
        let start = sim.joints;
        let far = [10.0; 14];
        sim.step(&Action { joints: far, gripper: [0.0; 2] });
        let dq = SimConfig::default().max_joint_speed / 30.0;
        for k in 0..14 {
            assert!((sim.joints[k] - start[k]).abs() <= dq + 1e-12, "joint {k} moved more than its speed allows");
        }
        let full = (0..14).filter(|&k| ((sim.joints[k] - start[k]).abs() - dq).abs() < 1e-12).count();
        assert!(full > 0, "joints far from their targets move at the full speed");
        for _ in 0..300 {
            sim.step(&Action { joints: far, gripper: [0.0; 2] });
        }
        for (k, name) in g1::LEFT_JOINTS.iter().chain(g1::RIGHT_JOINTS.iter()).enumerate() {
            let j = sim.robot.joint(name).unwrap();
            assert!((sim.joints[k] - j.upper).abs() < 1e-9, "{name} stops at its upper limit");
        }
        let (a, b) = (Sim::random(11, SimConfig::default()), Sim::random(11, SimConfig::default()));
        assert_eq!(a.objects, b.objects);
        assert_eq!(a.render()[0].data, b.render()[0].data);
        assert_ne!(a.objects, Sim::random(12, SimConfig::default()).objects);
        let v = a.render();
        assert!(v.iter().all(|f| (f.width, f.height) == (64, 48)));
    }
}
