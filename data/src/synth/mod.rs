//! The procedural synthetic tabletop world: our embedded default and our ground truth.
//!
//! `generate` writes episodes in the AgiBot-World raw-release layout (`real` flavour: head-only
//! noisy sensor depth, AV1 videos, drifted extrinsics) or the AgiBot-DigitalWorld layout (`sim`:
//! clean depth for every view, exact poses, HEVC videos), plus a `ground_truth/` tree the release
//! lacks (see `truth.rs` for its documented layout). Deterministic per seed.

pub mod export;
pub mod mesh;
pub mod noise;
pub mod preview;
pub mod raster;
pub mod scene;
pub mod script;
pub mod sim;
pub mod stage;
pub mod truth;
pub mod write_real;
pub mod write_sim;

use crate::error::Result;
use crate::geom::{Intrinsics, Pose};
use crate::robot::{Geometry, Robot, g1};
use mesh::{Material, Triangle, cuboid, cylinder, place, sphere};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use raster::Render;
use serde::{Deserialize, Serialize};
use std::path::Path;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Flavor {
    Real,
    Sim,
}

impl std::str::FromStr for Flavor {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "real" => Ok(Flavor::Real),
            "sim" => Ok(Flavor::Sim),
            o => Err(format!("unknown flavor `{o}` (real|sim)")),
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ParamLayout {
    /// `parameters/<t>/<e>/camera/` (Alpha card).
    Alpha,
    /// `parameters/<t>/<e>/parameters/camera/` (Beta as extracted by AgiBot's code).
    Beta,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SynthConfig {
    pub flavor: Flavor,
    pub episodes: usize,
    pub frames: usize,
    pub seed: u64,
    pub width: u32,
    pub height: u32,
    pub task_id: u64,
    pub with_cup: bool,
    pub param_layout: ParamLayout,
    /// One fixed workspace: every episode's scene is the one sampled from this seed (table,
    /// light, object sizes and colours) with its own layout (`Scene::relayout`); `None`: every
    /// episode samples a whole scene.
    pub scene_seed: Option<u64>,
}

impl Default for SynthConfig {
    fn default() -> Self {
        SynthConfig {
            flavor: Flavor::Real,
            episodes: 1,
            frames: 300,
            seed: 0,
            width: 640,
            height: 480,
            task_id: 9001,
            with_cup: false,
            param_layout: ParamLayout::Beta,
            scene_seed: None,
        }
    }
}

/// The real AgiBot intrinsics at 640×480 (fx ≠ fy), scaled to the configured size.
pub fn intrinsics(cfg: &SynthConfig) -> [Intrinsics; 3] {
    let k = |fx, fy, ppx, ppy| Intrinsics { fx, fy, ppx, ppy, width: 640, height: 480 }.resized(cfg.width, cfg.height);
    [k(322.32, 429.34, 324.36, 239.19), k(328.41, 434.56, 318.81, 238.39), k(328.58, 434.73, 318.05, 238.01)]
}

/// Keyframe IK tolerance for accepting a layout (m).
pub const KEY_TOL: f64 = 3e-3;
/// Layout draws per episode before giving up.
pub const MAX_LAYOUTS: usize = 10;

/// Everything one episode needs to render any frame.
pub struct EpisodeWorld {
    pub robot: Robot,
    pub scene: scene::Scene,
    pub demo: script::Demo,
    pub intrinsics: [Intrinsics; 3],
    statics: Vec<Triangle>,
}

impl EpisodeWorld {
    pub fn new(cfg: &SynthConfig, episode_seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(episode_seed);
        let robot = g1::robot();
        // Layouts whose keyframes the arm cannot reach within KEY_TOL are redrawn (the script
        // would otherwise grasp thin air); the best of MAX_LAYOUTS is kept if none succeeds.
        let mut best: Option<(scene::Scene, script::Demo)> = None;
        let base = cfg.scene_seed.map(|s| scene::Scene::sample(&mut ChaCha8Rng::seed_from_u64(s), cfg.with_cup));
        for _ in 0..MAX_LAYOUTS {
            let scene = match &base {
                Some(b) => b.relayout(&mut rng),
                None => scene::Scene::sample(&mut rng, cfg.with_cup),
            };
            let demo = script::script(&robot, &scene, cfg.frames.max(60), &mut rng);
            let ok = demo.max_ik_error < KEY_TOL;
            if best.as_ref().is_none_or(|(_, d)| demo.max_ik_error < d.max_ik_error) {
                best = Some((scene, demo));
            }
            if ok {
                break;
            }
        }
        let (scene, demo) = best.expect("at least one layout");
        if demo.max_ik_error >= KEY_TOL {
            tracing::warn!(
                "no reachable layout in {MAX_LAYOUTS} draws; keyframe IK error {:.1} mm",
                demo.max_ik_error * 1e3
            );
        }
        let statics = scene.static_triangles();
        EpisodeWorld { robot, scene, demo, intrinsics: intrinsics(cfg), statics }
    }

    pub fn joint_values(&self, t: usize) -> crate::robot::JointValues {
        script::frame_values(&self.demo.joints[t], self.demo.gripper[t])
    }

    /// Exact camera-to-base poses (OpenCV) of the three cameras at frame t.
    pub fn camera_poses(&self, t: usize) -> [Pose; 3] {
        let q = self.joint_values(t);
        g1::CAMERA_LINKS.map(|l| self.robot.link_pose(&q, l).expect("camera link in chain"))
    }

    pub fn triangles(&self, t: usize) -> Vec<Triangle> {
        state_triangles(&self.statics, &self.scene, &self.robot, &self.demo.object_poses[t], &self.joint_values(t))
    }

    /// Render all three views at frame t.
    pub fn render(&self, t: usize) -> [Render; 3] {
        let tris = self.triangles(t);
        let poses = self.camera_poses(t);
        let light = self.scene.light();
        [0, 1, 2].map(|c| raster::render(&tris, &self.intrinsics[c], &poses[c], &light))
    }
}

/// Triangles of `scene` (static part `statics`) with its objects at `object_poses` and the robot
/// at joint values `q`; robot link k gets instance `ID_ROBOT_BASE + k`. Mesh visuals are skipped
/// (the synthetic robot is made of primitives).
pub fn state_triangles(
    statics: &[Triangle],
    scene: &scene::Scene,
    robot: &Robot,
    object_poses: &[Pose],
    q: &crate::robot::JointValues,
) -> Vec<Triangle> {
    let mut tris = statics.to_vec();
    for (i, p) in object_poses.iter().enumerate() {
        scene.object_triangles(i, p, &mut tris);
    }
    let fk = robot.fk(q);
    for (li, link) in robot.links.iter().enumerate() {
        let Some(lp) = fk.get(&link.name) else { continue };
        for v in &link.visuals {
            let local = match &v.geometry {
                Geometry::Box { size } => cuboid(*size),
                Geometry::Cylinder { radius, length } => cylinder(*radius, *length, 16, (true, true)),
                Geometry::Sphere { radius } => sphere(*radius, 8),
                Geometry::Mesh { .. } => continue,
            };
            let m = Material::plain([v.rgba[0] as f32, v.rgba[1] as f32, v.rgba[2] as f32]);
            place(&mut tris, &local, &(lp * v.origin()), m, scene::ID_ROBOT_BASE + li as u16);
        }
    }
    tris
}

/// Renders arbitrary states of one synthetic scene (the ground truth of edited demos: objects
/// moved, joints changed), from the files of `ground_truth/` or an `EpisodeWorld`.
pub struct StateRenderer {
    pub robot: Robot,
    pub scene: scene::Scene,
    pub intrinsics: [Intrinsics; 3],
    statics: Vec<Triangle>,
}

impl StateRenderer {
    pub fn new(robot: Robot, scene: scene::Scene, intrinsics: [Intrinsics; 3]) -> Self {
        let statics = scene.static_triangles();
        StateRenderer { robot, scene, intrinsics, statics }
    }
    /// Render the three views with objects at `object_poses`, the robot at `q`, cameras `c2w`.
    pub fn render(&self, object_poses: &[Pose], q: &crate::robot::JointValues, c2w: &[Pose; 3]) -> [Render; 3] {
        let tris = state_triangles(&self.statics, &self.scene, &self.robot, object_poses, q);
        let light = self.scene.light();
        [0, 1, 2].map(|c| raster::render(&tris, &self.intrinsics[c], &c2w[c], &light))
    }
}

/// Seed of episode k (so that episodes can be regenerated one at a time).
pub fn episode_seed(cfg: &SynthConfig, k: usize) -> u64 {
    cfg.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15).wrapping_add(k as u64 + 1)
}

/// Generate `cfg.episodes` episodes under `out`. `progress(done_frames, total_frames)` is called
/// as frames complete. Existing complete episodes are kept (resume).
pub fn generate(out: &Path, cfg: &SynthConfig, progress: &(dyn Fn(usize, usize) + Sync)) -> Result<Vec<String>> {
    let mut written = vec![];
    let total = cfg.episodes * cfg.frames;
    for k in 0..cfg.episodes {
        let base = k * cfg.frames;
        let p = |d: usize| progress(base + d, total);
        let id = match cfg.flavor {
            Flavor::Real => write_real::write_episode(out, cfg, k, &p)?,
            Flavor::Sim => write_sim::write_episode(out, cfg, k, &p)?,
        };
        written.push(id);
    }
    progress(total, total);
    Ok(written)
}
