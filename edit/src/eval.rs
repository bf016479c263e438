//! Edited synthetic demos against ground truth: the synthetic world re-renders the edited scene
//! exactly (objects at their new poses, the robot at the new joints, the edited cameras), and a
//! second render of the *source* state from the same cameras tells which pixels the edit
//! uncovered. Per region — robot arm (arm and gripper links), moved objects, uncovered background
//! (robot or object in the source state, neither in the edited one), rest — the depth MAE and the
//! share of pixels off by more than 2 cm; ghost pixels: uncovered pixels whose edited depth is
//! more than 2 cm in front of the truth (old arm or object left behind).

use crate::compose::Composed;
use crate::plan::OutFrame;
use crate::robot::RobotModel;
use crate::source::SourceDemo;
use crate::{EditError, Result};
use data::geom::Pose;
use data::synth::StateRenderer;
use data::synth::scene::{ID_ROBOT_BASE, Scene};
use serde::Serialize;
use std::collections::HashSet;
use std::path::Path;

pub const BAD_M: f32 = 0.02;

#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct Region {
    pub pixels: u64,
    pub abs_sum: f64,
    pub bad: u64,
    pub ghost: u64,
}

impl Region {
    fn add(&mut self, pred: f32, gt: f32) {
        self.pixels += 1;
        self.abs_sum += (pred - gt).abs() as f64;
        if (pred - gt).abs() > BAD_M {
            self.bad += 1;
        }
        if pred < gt - BAD_M {
            self.ghost += 1;
        }
    }
    fn merge(&mut self, o: &Region) {
        self.pixels += o.pixels;
        self.abs_sum += o.abs_sum;
        self.bad += o.bad;
        self.ghost += o.ghost;
    }
    pub fn mae(&self) -> f64 {
        if self.pixels == 0 { 0.0 } else { self.abs_sum / self.pixels as f64 }
    }
    pub fn bad_share(&self) -> f64 {
        if self.pixels == 0 { 0.0 } else { self.bad as f64 / self.pixels as f64 }
    }
    pub fn ghost_share(&self) -> f64 {
        if self.pixels == 0 { 0.0 } else { self.ghost as f64 / self.pixels as f64 }
    }
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct Report {
    pub frames: usize,
    /// arm, objects, uncovered, rest.
    pub regions: [Region; 4],
}

pub const REGION_NAMES: [&str; 4] = ["arm", "objects", "uncovered", "rest"];

impl Report {
    pub fn merge(&mut self, o: &Report) {
        self.frames += o.frames;
        for k in 0..4 {
            self.regions[k].merge(&o.regions[k]);
        }
    }
    pub fn summary(&self) -> serde_json::Value {
        let mut m = serde_json::Map::new();
        m.insert("frames".into(), self.frames.into());
        for (k, n) in REGION_NAMES.iter().enumerate() {
            let r = &self.regions[k];
            m.insert(
                n.to_string(),
                serde_json::json!({
                    "pixels": r.pixels,
                    "mae_m": r.mae(),
                    "bad_2cm": r.bad_share(),
                    "ghost_2cm": r.ghost_share(),
                }),
            );
        }
        serde_json::Value::Object(m)
    }
}

/// The synthetic world behind a source demo.
pub struct Truth {
    renderer: StateRenderer,
    /// world_from_object per source frame, per object of the edit config (by name).
    object_poses: Vec<Vec<Pose>>,
    object_ids: HashSet<u16>,
    robot_ids: HashSet<u16>,
}

fn read_poses(path: &Path, name: &str) -> Result<Vec<Pose>> {
    let v: serde_json::Value = data::atomic::read_json(path)?;
    let list = v[name]["world_from_object"]
        .as_array()
        .ok_or_else(|| EditError::Input(path.into(), format!("missing `{name}.world_from_object`")))?;
    list.iter()
        .map(|m| {
            let r: Vec<Vec<f64>> =
                serde_json::from_value(m.clone()).map_err(|e| EditError::Input(path.into(), e.to_string()))?;
            Ok(data::geom::pose_from_rt(
                [[r[0][0], r[0][1], r[0][2]], [r[1][0], r[1][1], r[1][2]], [r[2][0], r[2][1], r[2][2]]],
                [r[0][3], r[1][3], r[2][3]],
            ))
        })
        .collect()
}

impl Truth {
    pub fn load(src: &SourceDemo, robot: &RobotModel) -> Result<Truth> {
        let dir = src
            .truth_dir
            .as_ref()
            .ok_or_else(|| EditError::Config("evaluation needs a synthetic episode with ground_truth/".into()))?;
        let scene: Scene = data::atomic::read_json(&dir.join("scene.json"))?;
        let urdf = data::robot::urdf::read_urdf(&dir.join("robot.urdf"))?;
        let mut object_poses = vec![];
        for o in &scene.objects {
            object_poses.push(read_poses(&dir.join("objects.json"), &o.name)?);
        }
        let object_ids = scene.objects.iter().map(|o| o.instance).collect();
        let names: HashSet<&String> =
            robot.arms.iter().flat_map(|a| a.arm_links.iter().chain(a.gripper_links.iter())).collect();
        let robot_ids = urdf
            .links
            .iter()
            .enumerate()
            .filter(|(_, l)| names.contains(&l.name))
            .map(|(k, _)| ID_ROBOT_BASE + k as u16)
            .collect();
        Ok(Truth { renderer: StateRenderer::new(urdf, scene, src.intrinsics), object_poses, object_ids, robot_ids })
    }

    /// Index of the scene object called `name`.
    pub fn object_index(&self, name: &str) -> Option<usize> {
        self.renderer.scene.objects.iter().position(|o| o.name == name)
    }

    /// The true views of one output frame's edited state: objects moved by the frame's
    /// `object_t`, the robot at its edited joints (the source frame's gripper), cameras `c2w`.
    pub fn render_edited(
        &self,
        src: &SourceDemo,
        robot: &RobotModel,
        f: &OutFrame,
        c2w: &[Pose; 3],
        object_map: &[usize],
    ) -> [data::synth::raster::Render; 3] {
        let s = f.src;
        let mut edited: Vec<Pose> = self.object_poses.iter().map(|p| p[s]).collect();
        for (i, &k) in object_map.iter().enumerate() {
            if let Some(t) = f.object_t.get(i) {
                edited[k] = t * self.object_poses[k][s];
            }
        }
        let q_new = robot.values(&f.joints, src.head, src.waist, src.gripper[s]);
        self.renderer.render(&edited, &q_new, c2w)
    }

    /// Score one output frame. `object_map[i]` is the scene index of edit object i. Also returns
    /// the true depth of the three views.
    pub fn score(
        &self,
        src: &SourceDemo,
        robot: &RobotModel,
        f: &OutFrame,
        out: &Composed,
        object_map: &[usize],
    ) -> (Report, [Vec<f32>; 3]) {
        let s = f.src;
        let source: Vec<Pose> = self.object_poses.iter().map(|p| p[s]).collect();
        let q_src = robot.values(&src.joints[s], src.head, src.waist, src.gripper[s]);
        let gt = self.render_edited(src, robot, f, &out.c2w, object_map);
        let before = self.renderer.render(&source, &q_src, &out.c2w);
        let mut rep = Report { frames: 1, ..Report::default() };
        let busy = |id: u16| self.robot_ids.contains(&id) || self.object_ids.contains(&id);
        for c in 0..3 {
            let (g, b) = (&gt[c], &before[c]);
            for i in 0..g.instance.len() {
                let z = g.depth.metres[i];
                if z <= 0.0 {
                    continue;
                }
                let id = g.instance[i];
                let region = if self.robot_ids.contains(&id) {
                    0
                } else if self.object_ids.contains(&id) {
                    1
                } else if busy(b.instance[i]) {
                    2
                } else {
                    3
                };
                rep.regions[region].add(out.depth[c][i], z);
            }
        }
        (rep, gt.map(|r| r.depth.metres))
    }
}

/// A contact sheet of (edited, true, |error| capped at 5 cm) depth for each view, one row per
/// scored frame, each tile halved.
pub fn preview(path: &Path, rows: &[(usize, [Vec<f32>; 3], [Vec<f32>; 3])], w: usize, h: usize) -> Result<()> {
    let (tw, th) = (w / 2, h / 2);
    let mut img = image::RgbImage::new((9 * tw) as u32, (rows.len() * th).max(1) as u32);
    let cm = data::synth::preview::colormap;
    for (r, (_, pred, gt)) in rows.iter().enumerate() {
        for c in 0..3 {
            for y in 0..th {
                for x in 0..tw {
                    let i = (2 * y) * w + 2 * x;
                    let (p, g) = (pred[c][i], gt[c][i]);
                    let tiles = [
                        cm((p - 0.2) / 1.6),
                        if g > 0.0 { cm((g - 0.2) / 1.6) } else { [0, 0, 0] },
                        if g > 0.0 { cm((p - g).abs() / 0.05) } else { [0, 0, 0] },
                    ];
                    for (k, col) in tiles.iter().enumerate() {
                        img.put_pixel(((3 * c + k) * tw + x) as u32, (r * th + y) as u32, image::Rgb(*col));
                    }
                }
            }
        }
    }
    data::atomic::write_with(path, |tmp| {
        img.save_with_format(tmp, image::ImageFormat::Png).map_err(|e| data::error::DataError::image(path, e))
    })?;
    Ok(())
}
