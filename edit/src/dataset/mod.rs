//! `infer run`: what it reads (`RunConfig`, `configs/infer/*.toml`), how it splits the work
//! (`Shard`, `Pair`) and what it writes for each generated demo — the AgiBot-World raw layout
//! (`agibot`), the manifest with SHA-256 checksums (`manifest`), the LeRobot datasets built from
//! the finished demos (`lerobot`) and the pictures for a person (`preview`).

pub mod agibot;
pub mod lerobot;
pub mod manifest;
pub mod preview;

use crate::{EditError, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The run config (`configs/infer/<task>.toml`, `extends` a shared base).
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    pub source: SourceSection,
    pub depth: DepthSection,
    pub edit: EditSection,
    pub videogen: VideogenSection,
    pub output: OutputSection,
}

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SourceSection {
    /// An AgiBot-World root; empty: the embedded synthetic world (`[source.synth]`), written
    /// into `<out>/source/`.
    #[serde(default)]
    pub root: String,
    /// Task id under `observations/` (the synthetic world's is `synth.task_id`).
    #[serde(default)]
    pub task: String,
    /// Episode ids; empty: every episode of the task.
    #[serde(default)]
    pub episodes: Vec<String>,
    /// Use only the first frames of each source (0: all).
    #[serde(default)]
    pub max_frames: usize,
    #[serde(default)]
    pub synth: SynthSection,
}

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SynthSection {
    pub episodes: usize,
    pub frames: usize,
    pub width: u32,
    pub height: u32,
    pub seed: u64,
    pub task_id: u64,
    /// One fixed workspace (`infer synth --scene-seed`): the episodes differ only in layout.
    #[serde(default)]
    pub scene_seed: Option<u64>,
}

impl Default for SynthSection {
    fn default() -> Self {
        SynthSection { episodes: 1, frames: 120, width: 128, height: 96, seed: 0, task_id: 9001, scene_seed: None }
    }
}

/// Where the source's depth comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum DepthMode {
    /// The synthetic world's exact depth (for measuring).
    Truth,
    /// The synthetic world's depth with the sensor's kind of noise, on every view.
    Noisy,
    /// The sensor's head depth, Metric-VGGT for the wrist views (the paper's setting).
    SensorRecon,
    /// Metric-VGGT for all views.
    Recon,
    /// Given: `depth.folder/<view>/<i:06>.png` (16-bit mm).
    Folder,
}

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct DepthSection {
    pub mode: DepthMode,
    /// Metric-VGGT checkpoint for the recon modes (relative to the config file that sets it).
    #[serde(default)]
    pub weights: String,
    #[serde(default = "vggt_1b")]
    pub preset: String,
    #[serde(default)]
    pub folder: String,
}

fn vggt_1b() -> String {
    "vggt_1b".into()
}

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct EditSection {
    /// The editing config (`configs/edit/<task>.toml`), relative to the file that sets it.
    pub config: String,
    /// Edited demos per source episode (`--num` overrides).
    pub demos_per_source: usize,
}

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct VideogenSection {
    /// `model` (the video model generates the views) or `render` (the synthetic world renders
    /// each edited frame's true state: only for synthetic sources; it separates the editing's
    /// quality from the video model's in the policy table).
    #[serde(default)]
    pub mode: VideoMode,
    /// A `train videogen` run folder (or a shipped model folder), relative to the file that
    /// sets it (unused by `render`).
    pub run: String,
    /// What the model must have been trained with (checked when it is loaded): rows, columns.
    pub size: [usize; 2],
    /// Frames generated per chunk.
    pub chunk: usize,
    /// Memory frames (`n_previous`).
    pub memory_frames: usize,
    /// Euler steps per chunk.
    pub steps: usize,
    #[serde(default = "one")]
    pub seed: u64,
}

fn one() -> u64 {
    1
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum VideoMode {
    #[default]
    Model,
    Render,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Format {
    /// The AgiBot-World raw layout (always written: the other formats are built from it).
    Agibot,
    /// LeRobot v3.0 (`<out>/lerobot_v3/`).
    LerobotV3,
    /// LeRobot v2.1 (`<out>/lerobot_v21/`).
    LerobotV21,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum CodecChoice {
    /// AV1 (libsvtav1, LeRobot's default) from 64×64 up, H.264 below (libsvtav1's lower limit).
    Auto,
    Av1,
    H264,
}

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct OutputSection {
    pub formats: Vec<Format>,
    pub fps: u32,
    pub codec: CodecChoice,
    pub robot_type: String,
    /// The LeRobot task string; empty: the source's `task_name`.
    #[serde(default)]
    pub task_text: String,
    /// A side-by-side MP4 per demo (the three generated views over their depth condition).
    #[serde(default = "yes")]
    pub previews: bool,
}

fn yes() -> bool {
    true
}

impl CodecChoice {
    pub fn pick(self, (w, h): (u32, u32)) -> data::video::VideoCodec {
        use data::video::VideoCodec;
        match self {
            CodecChoice::Av1 => VideoCodec::Av1,
            CodecChoice::H264 => VideoCodec::H264,
            CodecChoice::Auto if w >= 64 && h >= 64 => VideoCodec::Av1,
            CodecChoice::Auto => VideoCodec::H264,
        }
    }
}

impl RunConfig {
    /// Load `path` (`extends`, `--set`), check it, and resolve its path keys against the file
    /// that set each one (`--set` ones against the working folder).
    pub fn load(path: &Path, sets: &[String]) -> Result<(RunConfig, data::config::Loaded)> {
        let loaded = data::config::load(path, sets).map_err(|e| EditError::Config(e.to_string()))?;
        let mut cfg: RunConfig = loaded.parse().map_err(|e| EditError::Config(e.to_string()))?;
        let rel = |key: &str, v: &mut String| {
            if v.is_empty() || Path::new(v.as_str()).is_absolute() {
                return;
            }
            let origin = loaded.origin_of(key);
            if origin != "--set"
                && let Some(dir) = Path::new(&origin).parent()
            {
                *v = dir.join(&*v).display().to_string();
            }
        };
        rel("source.root", &mut cfg.source.root);
        rel("depth.weights", &mut cfg.depth.weights);
        rel("depth.folder", &mut cfg.depth.folder);
        rel("edit.config", &mut cfg.edit.config);
        rel("videogen.run", &mut cfg.videogen.run);
        cfg.validate().map_err(|m| EditError::Config(format!("{}: {m}", path.display())))?;
        Ok((cfg, loaded))
    }

    pub fn validate(&self) -> std::result::Result<(), String> {
        let v = &self.videogen;
        if v.chunk == 0 || v.memory_frames == 0 || v.steps == 0 {
            return Err("videogen.chunk, memory_frames and steps must be positive".into());
        }
        if self.edit.demos_per_source == 0 {
            return Err("edit.demos_per_source must be positive".into());
        }
        if self.output.fps == 0 {
            return Err("output.fps must be positive".into());
        }
        let recon = matches!(self.depth.mode, DepthMode::Recon | DepthMode::SensorRecon);
        if recon && self.depth.weights.is_empty() {
            return Err(format!("depth.mode = {:?} needs depth.weights (a Metric-VGGT checkpoint)", self.depth.mode));
        }
        if self.depth.mode == DepthMode::Folder && self.depth.folder.is_empty() {
            return Err("depth.mode = \"folder\" needs depth.folder".into());
        }
        if self.source.root.is_empty() && self.source.synth.episodes == 0 {
            return Err("source.synth.episodes must be positive (or give source.root)".into());
        }
        Ok(())
    }
}

/// `--shard i/n`: this process makes the pairs whose global index is `i` modulo `n`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    pub index: usize,
    pub count: usize,
}

impl Shard {
    pub const ALL: Shard = Shard { index: 0, count: 1 };
    pub fn owns(&self, pair: usize) -> bool {
        pair % self.count == self.index
    }
}

impl std::str::FromStr for Shard {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Shard, String> {
        let bad = || format!("--shard `{s}`: expected i/n with 0 ≤ i < n (e.g. 0/4)");
        let (i, n) = s.split_once('/').ok_or_else(bad)?;
        let (index, count): (usize, usize) =
            (i.trim().parse().map_err(|_| bad())?, n.trim().parse().map_err(|_| bad())?);
        if count == 0 || index >= count {
            return Err(bad());
        }
        Ok(Shard { index, count })
    }
}

/// One unit of work: layout `layout` of source episode `source` (their order in the run);
/// `index` = `source · demos_per_source + layout`, the demo's place in a merged dataset.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Pair {
    pub index: usize,
    pub source: usize,
    pub layout: usize,
}

/// Every pair of `n_sources` × `per_source`, in global order.
pub fn pairs(n_sources: usize, per_source: usize) -> Vec<Pair> {
    (0..n_sources)
        .flat_map(|s| (0..per_source).map(move |l| Pair { index: s * per_source + l, source: s, layout: l }))
        .collect()
}

/// The AgiBot-World episode id of a generated demo: the source id and the layout, digits only
/// when the source's id is numeric (the release's ids are integers).
pub fn episode_id(source_episode: &str, layout: usize) -> String {
    format!("{source_episode}{layout:04}")
}

/// Folder names inside a run's output.
pub fn work_dir(out: &Path) -> PathBuf {
    out.join("work")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_split_the_pairs_exactly() {
        let ps = pairs(3, 5);
        assert_eq!(ps.len(), 15);
        assert!(ps.iter().enumerate().all(|(k, p)| p.index == k && p.source * 5 + p.layout == k));
        let n = 4;
        let mut seen = vec![0; ps.len()];
        for i in 0..n {
            let s: Shard = format!("{i}/{n}").parse().unwrap();
            for p in ps.iter().filter(|p| s.owns(p.index)) {
                seen[p.index] += 1;
            }
        }
        assert!(seen.iter().all(|&c| c == 1), "every pair in exactly one shard: {seen:?}");
        for bad in ["4/4", "1", "a/2", "0/0", "-1/2"] {
            assert!(bad.parse::<Shard>().is_err(), "{bad}");
        }
    }

    #[test]
    fn codec_auto_follows_the_encoder_limit() {
        use data::video::VideoCodec;
        assert_eq!(CodecChoice::Auto.pick((64, 48)), VideoCodec::H264);
        assert_eq!(CodecChoice::Auto.pick((128, 96)), VideoCodec::Av1);
        assert_eq!(CodecChoice::H264.pick((512, 384)), VideoCodec::H264);
    }
}
