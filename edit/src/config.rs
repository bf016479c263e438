//! The editing config: the authors' task YAML fields in TOML (same names), plus `[options]`
//! for the switches of this implementation (pose correction, smooth relocation, background,
//! fill, segmenter) used by the ablations. Loaded through `train::config` (`extends`, `--set`,
//! unknown keys rejected naming file and key).

use crate::robot::RobotConfig;
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::PathBuf;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Side {
    Left,
    Right,
}

impl Side {
    pub fn index(self) -> usize {
        match self {
            Side::Left => 0,
            Side::Right => 1,
        }
    }
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EditConfig {
    pub task_name: String,
    /// 1, 2 or 3 (object, target, support object).
    pub task_n_object: usize,
    /// Where the target must end up relative to the object (+y = the robot's left).
    #[serde(default)]
    pub target_to_object: Option<Side>,
    /// Arms that do not move (their joints are replayed from the source).
    #[serde(default)]
    pub fixed_arms: Vec<Side>,
    /// Confidence percentile filter for reconstructed depth with confidences (the released 30).
    #[serde(default = "d30")]
    pub confidence_thres: f64,
    /// Released semantics: keys are start frames in the source, `prepare` is a count of frames
    /// prepended, `end` the last source frame. Absent: automatic parsing from the gripper signal.
    #[serde(default)]
    pub parsing_frames: Option<BTreeMap<String, usize>>,
    pub mask_names: MaskNames,
    #[serde(default)]
    pub robot: RobotConfig,
    pub generation: Generation,
    pub relax_thresholds: Relax,
    /// Points closer than this to the table plane (m) are the table.
    pub desktop_z_thres: f64,
    #[serde(default)]
    pub options: Options,
}

fn d30() -> f64 {
    30.0
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MaskNames {
    pub object: String,
    #[serde(default)]
    pub target: Option<String>,
    #[serde(default)]
    pub support_object: Option<String>,
    #[serde(default = "desk")]
    pub desktop: String,
}

fn desk() -> String {
    "white desktop".into()
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    FullRandom,
    Grid,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum YawDist {
    /// The released Normal(mid, (hi − lo)/6), not clipped.
    Normal,
    Uniform,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Ranges<T> {
    pub object: T,
    #[serde(default)]
    pub target: Option<T>,
    #[serde(default)]
    pub support_object: Option<T>,
}

impl<T: Clone> Ranges<T> {
    /// Range of object `i` (0 object, 1 target, 2 support); the object's when not given.
    pub fn of(&self, i: usize) -> T {
        match i {
            1 => self.target.clone().unwrap_or_else(|| self.object.clone()),
            2 => self.support_object.clone().unwrap_or_else(|| self.object.clone()),
            _ => self.object.clone(),
        }
    }
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Generation {
    #[serde(default = "d60")]
    pub n_gen_per_source: usize,
    #[serde(default = "d10")]
    pub check_multiply: usize,
    #[serde(default = "mode")]
    pub mode: Mode,
    #[serde(default = "d5")]
    pub n_grid_obj: usize,
    #[serde(default = "d5")]
    pub n_grid_targ: usize,
    #[serde(default = "yes")]
    pub adjust_speed: bool,
    /// High Canny threshold of the editing variant (the released 10).
    #[serde(default = "d10f")]
    pub canny_thres2: f64,
    #[serde(default = "yaw")]
    pub yaw: YawDist,
    /// [[x−, y−, z−], [x+, y+, z+]] metres; z is the height edit (0 in the released configs).
    pub trans_range: Ranges<[[f64; 3]; 2]>,
    /// [lo, hi] degrees about z.
    pub rot_range: Ranges<[f64; 2]>,
    #[serde(default)]
    pub seed: u64,
}

fn d60() -> usize {
    60
}
fn d10() -> usize {
    10
}
fn d5() -> usize {
    5
}
fn d10f() -> f64 {
    10.0
}
fn yes() -> bool {
    true
}
fn mode() -> Mode {
    Mode::FullRandom
}
fn yaw() -> YawDist {
    YawDist::Normal
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Relax {
    /// [x−, x+, y−, y+, z−, z+] metres added to the object's box.
    pub object: [f64; 6],
    #[serde(default)]
    pub target: Option<[f64; 6]>,
    #[serde(default)]
    pub support_object: Option<[f64; 6]>,
    /// Half-size margins [x, y, z] around each gripper's box (points inside move with it).
    pub ee: [f64; 3],
}

impl Relax {
    pub fn of(&self, i: usize) -> [f64; 6] {
        match i {
            1 => self.target.unwrap_or(self.object),
            2 => self.support_object.unwrap_or(self.object),
            _ => self.object,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Background {
    /// Temporal accumulation where robot and objects move away, table-plane completion, fill.
    Complete,
    /// Only what the current source frame shows (holes filled by the fill rule).
    None,
    /// An externally inpainted background depth (`options.background_dir/{view}.png`, mm, at the
    /// frame-0 cameras), aligned by the released plane-scale rule.
    External,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Fill {
    EdgeAware,
    /// 3×3 min with a 3 m cap, as released.
    Released,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Segmenter {
    /// RANSAC table plane, clusters above it, arm removed by FK link masks.
    Auto,
    /// The synthetic world's instance masks (ground truth).
    Truth,
    /// Masks from files `<mask_dir>/{view}_{name}.png` (any segmenter; nonzero = inside).
    Files,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Options {
    /// Remove the source arm's points and re-render its links at the new joints.
    #[serde(default = "yes")]
    pub pose_correction: bool,
    /// Re-render the gripper links too (false: move the gripper's points rigidly, as released).
    #[serde(default = "yes")]
    pub render_gripper: bool,
    /// Paste the rendered arm over the depth without a z-test (as released).
    #[serde(default)]
    pub arm_overwrite: bool,
    /// Move objects to their new place over `prepare` frames (false: prepare = 0).
    #[serde(default = "yes")]
    pub smooth_relocation: bool,
    #[serde(default = "bg")]
    pub background: Background,
    #[serde(default = "fill")]
    pub fill: Fill,
    /// Drop flying pixels of the source depth (relative jump to the 3×3 median).
    #[serde(default = "yes")]
    pub depth_filter: bool,
    #[serde(default = "seg")]
    pub segmenter: Segmenter,
    #[serde(default)]
    pub mask_dir: Option<PathBuf>,
    #[serde(default)]
    pub background_dir: Option<PathBuf>,
    /// A texture image that replaces the table in the first frame's colour images.
    #[serde(default)]
    pub texture: Option<PathBuf>,
    /// Size of one texture tile on the table (m).
    #[serde(default = "tile")]
    pub texture_tile: f64,
    /// Source frames between background samples.
    #[serde(default = "d8")]
    pub background_stride: usize,
    /// Without `parsing_frames`: `gripper` (automatic, from the gripper signal) or `task_info`
    /// (the episode's action segments, split at their gripper event).
    #[serde(default = "parsing")]
    pub parsing: Parsing,
    /// Automatic parsing: frames before a grasp/release where the skill starts, and after it
    /// where the next motion starts.
    #[serde(default = "d30u")]
    pub auto_pre: usize,
    #[serde(default = "d30u")]
    pub auto_post: usize,
    /// Write preview videos (depth, Canny) and the first frame's PLY.
    #[serde(default = "yes")]
    pub previews: bool,
    /// `depthmap.npz` / `depthmap_canny.npz`: `deflate` (default, `np.load` reads it as is) or
    /// `stored` (the released byte layout, ~5× larger).
    #[serde(default)]
    pub npz: crate::npz::NpzStorage,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Parsing {
    Gripper,
    TaskInfo,
}

fn parsing() -> Parsing {
    Parsing::Gripper
}

fn bg() -> Background {
    Background::Complete
}
fn fill() -> Fill {
    Fill::EdgeAware
}
fn seg() -> Segmenter {
    Segmenter::Auto
}
fn tile() -> f64 {
    0.25
}
fn d8() -> usize {
    8
}
fn d30u() -> usize {
    30
}

impl Default for Options {
    fn default() -> Self {
        toml::from_str("").expect("all options have defaults")
    }
}

impl EditConfig {
    pub fn validate(&self) -> Result<(), String> {
        if !(1..=3).contains(&self.task_n_object) {
            return Err(format!("task_n_object = {} (1, 2 or 3)", self.task_n_object));
        }
        if self.task_n_object >= 2 && self.mask_names.target.is_none() {
            return Err("task_n_object ≥ 2 needs mask_names.target".into());
        }
        if self.fixed_arms.len() > 1 {
            return Err("fixed_arms: at most one arm can be fixed".into());
        }
        for i in 0..self.task_n_object {
            let [lo, hi] = self.generation.trans_range.of(i);
            if (0..3).any(|k| lo[k] > hi[k]) {
                return Err(format!("generation.trans_range of object {i}: lower {lo:?} above upper {hi:?}"));
            }
            let [a, b] = self.generation.rot_range.of(i);
            if a > b {
                return Err(format!("generation.rot_range of object {i}: {a} > {b}"));
            }
        }
        Ok(())
    }
    /// Object names in order (object, target, support).
    pub fn object_names(&self) -> Vec<String> {
        let m = &self.mask_names;
        [Some(m.object.clone()), m.target.clone(), m.support_object.clone()]
            .into_iter()
            .flatten()
            .take(self.task_n_object)
            .collect()
    }
    /// The arms that move.
    pub fn moving_arms(&self) -> Vec<usize> {
        (0..2).filter(|a| !self.fixed_arms.iter().any(|s| s.index() == *a)).collect()
    }
}
