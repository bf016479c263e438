//! `infer to-lerobot`: AgiBot-World episodes (recorded, synthetic or generated) → a LeRobot
//! dataset, with the mapping `infer run` uses (`edit::dataset::lerobot`).

use anyhow::Result;
use edit::dataset::lerobot::{Build, Episode, Version, build};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct ToLerobotArgs {
    /// An AgiBot-World root.
    #[arg(long)]
    pub root: PathBuf,
    #[arg(long)]
    pub task: String,
    /// Episode ids, comma-separated; every episode of the task when omitted.
    #[arg(long, value_delimiter = ',')]
    pub episodes: Vec<String>,
    /// The dataset folder to write (must not exist).
    #[arg(long)]
    pub out: PathBuf,
    /// `v3` (lerobot ≥ 0.4) or `v21` (lerobot 0.3, openpi, GR00T).
    #[arg(long, default_value = "v3")]
    pub version: String,
    /// Resize every frame to WIDTH HEIGHT (e.g. a policy's input size).
    #[arg(long, num_args = 2)]
    pub size: Vec<u32>,
    #[arg(long, default_value_t = 30)]
    pub fps: u32,
    #[arg(long, default_value = "agibot_g1")]
    pub robot_type: String,
}

pub fn run(a: ToLerobotArgs) -> Result<()> {
    let version = match a.version.as_str() {
        "v3" => Version::V30,
        "v21" => Version::V21,
        o => anyhow::bail!("--version must be v3 or v21, not `{o}`"),
    };
    let eps = if a.episodes.is_empty() { data::agibot::episode_ids(&a.root, &a.task)? } else { a.episodes.clone() };
    let list: Vec<Episode> = eps.iter().map(|e| Episode { root: &a.root, task: &a.task, episode: e }).collect();
    let resize = match a.size.as_slice() {
        [w, h] => Some((*w, *h)),
        _ => None,
    };
    let b = Build { fps: a.fps, robot_type: &a.robot_type, codec: None, task_text: "", resize };
    build(&[(a.out.clone(), version)], &list, &b, &|k, n| tracing::debug!("{k}/{n} episodes"))?;
    tracing::info!("wrote {} episodes to {}", list.len(), a.out.display());
    Ok(())
}
