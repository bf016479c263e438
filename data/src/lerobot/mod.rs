//! LeRobot datasets, the format policy trainers load (LeRobot itself, openpi, GR00T).
//!
//! `V2Writer` writes **v2.1** (lerobot 0.3, what openpi and GR00T load): one parquet file and
//! one video per camera for each episode, `meta/{info.json, episodes.jsonl, tasks.jsonl,
//! episodes_stats.jsonl, stats.json}`.
//!
//! `V3Writer` writes **v3.0** (LeRobot ≥ 0.4): `meta/info.json`, `meta/stats.json`,
//! `meta/tasks.parquet`, `meta/episodes/chunk-000/file-000.parquet`,
//! `data/chunk-000/file-000.parquet` (frames of every episode) and per camera
//! `videos/observation.images.<cam>/chunk-000/file-000.mp4` (every episode concatenated; each
//! episode's place in it is `[from_timestamp, to_timestamp)` in the episode table, computed
//! from integer frame counts so that offsets never drift). Columns and types are those pyarrow
//! writes for LeRobot (vectors `fixed_size_list<float>[n]`); timestamps are exact multiples of
//! 1/fps from each episode's start. Videos: libsvtav1 (or libx264), yuv420p, GOP 2 as LeRobot's
//! own encoder, so random access by timestamp decodes at most one frame ahead.
//!
//! Statistics: min/max/mean/std/count from sums (`stats::Moments`, exactly mergeable),
//! quantiles q01…q99 of the vector features from all their values; images per channel in
//! [0, 1]. The dataset is assembled under `<root>.partial/` and renamed to `root` when complete.
//! Files roll over at episode boundaries as LeRobot's do: a new data file once one would pass
//! 100 MB (estimated from the uncompressed rows), a new video file per camera once one holds
//! 200 MB (`with_file_limits` changes both); `chunk-{k/1000}/file-{k%1000}`.

pub mod read;
pub mod stats;
mod table;
mod v2;
pub use v2::V2Writer;

use crate::error::{DataError, Result};
use crate::video::{RgbFrame, VideoCodec, VideoWriter};
use serde_json::{Value, json};
use stats::Moments;
use std::path::{Path, PathBuf};

/// What every episode of a dataset holds.
#[derive(Clone, Debug)]
pub struct Spec {
    pub fps: u32,
    pub robot_type: String,
    /// Camera names: features `observation.images.<cam>`.
    pub cameras: Vec<String>,
    /// Width, height of every camera.
    pub size: (u32, u32),
    pub state_names: Vec<String>,
    pub action_names: Vec<String>,
    /// `Av1` (libsvtav1, LeRobot's default) or `H264`.
    pub codec: VideoCodec,
}

impl Spec {
    fn video_key(&self, c: usize) -> String {
        format!("observation.images.{}", self.cameras[c])
    }
}

struct Rows {
    state: Vec<Vec<f32>>,
    action: Vec<Vec<f32>>,
    timestamp: Vec<f32>,
    frame_index: Vec<i64>,
    episode_index: Vec<i64>,
    task_index: Vec<i64>,
}

struct EpisodeRow {
    task: String,
    length: u64,
    from: u64,
    /// The video file (global number: chunk = k / 1000, file = k % 1000) and the frame of that
    /// file where the episode starts.
    video_file: usize,
    video_from: u64,
    state: Moments,
    action: Moments,
}

/// Streams episodes into a v3.0 dataset at `root` (see the module docs).
pub struct V3Writer {
    root: PathBuf,
    part: PathBuf,
    spec: Spec,
    videos: Vec<VideoWriter>,
    rows: Rows,
    episodes: Vec<EpisodeRow>,
    tasks: Vec<String>,
    state: (Moments, Vec<Vec<f64>>),
    action: (Moments, Vec<Vec<f64>>),
    images: Vec<Moments>,
    /// Roll-over sizes of data and video files, bytes.
    limits: (u64, u64),
    video_file: usize,
    video_start: u64,
}

/// Files per chunk folder.
pub const CHUNK_FILES: usize = 1000;

fn video_path(part: &Path, key: &str, k: usize) -> PathBuf {
    part.join(format!("videos/{key}/chunk-{:03}/file-{:03}.mp4", k / CHUNK_FILES, k % CHUNK_FILES))
}

/// Check a new dataset's root and spec; empty its staging folder `<root>.partial/` (a leftover
/// of an interrupted write) and return it.
fn start(root: &Path, spec: &Spec) -> Result<PathBuf> {
    if root.exists() {
        return Err(DataError::invalid(root, "already exists: a LeRobot dataset is written into a new folder"));
    }
    if spec.cameras.is_empty() || spec.state_names.is_empty() || spec.action_names.is_empty() {
        return Err(DataError::invalid(root, "a dataset needs at least one camera, state and action name"));
    }
    let (w, h) = spec.size;
    if spec.codec == VideoCodec::Av1 && (w < 64 || h < 64) {
        // Debian's libsvtav1 refuses such frames ("Invalid argument" at 64×48).
        return Err(DataError::invalid(
            root,
            format!("libsvtav1 here encodes frames of at least 64×64, not {w}×{h}: write h264 instead"),
        ));
    }
    let part = PathBuf::from(format!("{}.partial", root.display()));
    if part.exists() {
        std::fs::remove_dir_all(&part).map_err(|e| DataError::io(&part, e))?;
    }
    Ok(part)
}

impl V3Writer {
    /// Start a dataset at `root`, which must not exist yet; a leftover `<root>.partial/` of an
    /// interrupted write is removed.
    pub fn create(root: &Path, spec: Spec) -> Result<Self> {
        let part = start(root, &spec)?;
        let (ns, na) = (spec.state_names.len(), spec.action_names.len());
        Ok(V3Writer {
            root: root.into(),
            part,
            videos: vec![],
            rows: Rows {
                state: vec![],
                action: vec![],
                timestamp: vec![],
                frame_index: vec![],
                episode_index: vec![],
                task_index: vec![],
            },
            episodes: vec![],
            tasks: vec![],
            state: (Moments::new(ns), vec![vec![]; ns]),
            action: (Moments::new(na), vec![vec![]; na]),
            images: vec![Moments::new(3); spec.cameras.len()],
            spec,
            limits: (100_000_000, 200_000_000),
            video_file: 0,
            video_start: 0,
        })
    }

    /// Start a new data file once one holds `data_mb` MB (estimated from the rows) and a new
    /// video file once one holds `video_mb` MB, at episode boundaries (LeRobot: 100 and 200).
    pub fn with_file_limits(mut self, data_mb: f64, video_mb: f64) -> Self {
        self.limits = ((data_mb * 1e6) as u64, (video_mb * 1e6) as u64);
        self
    }

    /// Append one episode: `state` and `action` per frame, `frame(camera, t)` the camera images.
    pub fn add_episode(
        &mut self,
        task: &str,
        state: &[Vec<f32>],
        action: &[Vec<f32>],
        frame: &mut dyn FnMut(usize, usize) -> Result<RgbFrame>,
    ) -> Result<()> {
        let n = check_rows(&self.spec, task, state, action)?;
        if self.videos.iter().any(|v| v.bytes() >= self.limits.1) {
            for v in std::mem::take(&mut self.videos) {
                v.finish()?;
            }
            self.video_file += 1;
            self.video_start = self.rows.state.len() as u64;
        }
        if self.videos.is_empty() {
            // Opened with the first frames: an encoder that never gets a frame is never made.
            let (s, (w, h), k) = (&self.spec, self.spec.size, self.video_file);
            self.videos = (0..s.cameras.len())
                .map(|c| {
                    VideoWriter::create_with_gop(&video_path(&self.part, &s.video_key(c), k), s.codec, w, h, s.fps, 2)
                })
                .collect::<Result<Vec<_>>>()?;
        }
        for t in 0..n {
            for c in 0..self.spec.cameras.len() {
                let f = frame(c, t)?;
                self.images[c].push_frame(&channel_sums(&f));
                self.videos[c].push(&f)?;
            }
        }
        let task_index = match self.tasks.iter().position(|x| x == task) {
            Some(i) => i,
            None => {
                self.tasks.push(task.to_string());
                self.tasks.len() - 1
            }
        };
        let (ep, from) = (self.episodes.len() as i64, self.rows.state.len() as u64);
        let mut row = EpisodeRow {
            task: task.into(),
            length: n as u64,
            from,
            video_file: self.video_file,
            video_from: from - self.video_start,
            state: Moments::new(state[0].len()),
            action: Moments::new(action[0].len()),
        };
        for t in 0..n {
            let (s, a): (Vec<f64>, Vec<f64>) =
                (state[t].iter().map(|&x| x as f64).collect(), action[t].iter().map(|&x| x as f64).collect());
            row.state.push(&s);
            row.action.push(&a);
            for (k, x) in s.iter().enumerate() {
                self.state.1[k].push(*x);
            }
            for (k, x) in a.iter().enumerate() {
                self.action.1[k].push(*x);
            }
            self.rows.state.push(state[t].clone());
            self.rows.action.push(action[t].clone());
            self.rows.timestamp.push((t as f64 / self.spec.fps as f64) as f32);
            self.rows.frame_index.push(t as i64);
            self.rows.episode_index.push(ep);
            self.rows.task_index.push(task_index as i64);
        }
        self.state.0.merge(&row.state);
        self.action.0.merge(&row.action);
        self.episodes.push(row);
        Ok(())
    }

    /// Write the tables and metadata, close the videos and move the dataset into place.
    pub fn finish(mut self) -> Result<PathBuf> {
        if self.episodes.is_empty() {
            return Err(DataError::invalid(&self.root, "no episode was added"));
        }
        for v in std::mem::take(&mut self.videos) {
            v.finish()?;
        }
        self.write_data()?;
        self.write_episodes()?;
        self.write_tasks()?;
        crate::atomic::write_json(&self.part.join("meta/info.json"), &self.info())?;
        crate::atomic::write_json(&self.part.join("meta/stats.json"), &self.stats())?;
        std::fs::rename(&self.part, &self.root).map_err(|e| DataError::io(&self.root, e))?;
        Ok(self.root.clone())
    }
}

impl Drop for V3Writer {
    /// A writer dropped before `finish` (an error, an interrupted run) leaves nothing behind.
    fn drop(&mut self) {
        self.videos.clear();
        let _ = std::fs::remove_dir_all(&self.part);
    }
}

/// Check one episode's rows against the spec: as many actions as states (≥ 1), each row of the
/// named width and finite. Returns the frame count.
fn check_rows(spec: &Spec, task: &str, state: &[Vec<f32>], action: &[Vec<f32>]) -> Result<usize> {
    let n = state.len();
    let label = Path::new(task);
    if n == 0 || action.len() != n {
        return Err(DataError::invalid(
            label,
            format!("an episode needs as many actions as states (≥ 1): {n} states, {} actions", action.len()),
        ));
    }
    let bad = |v: &[Vec<f32>], d: usize| v.iter().position(|r| r.len() != d || r.iter().any(|x| !x.is_finite()));
    for (what, rows, d) in
        [("observation.state", state, spec.state_names.len()), ("action", action, spec.action_names.len())]
    {
        if let Some(t) = bad(rows, d) {
            return Err(DataError::invalid(label, format!("frame {t}: {what} must hold {d} finite values")));
        }
    }
    Ok(n)
}

/// Per channel of an RGB frame in [0, 1]: sum, sum of squares, min, max.
fn channel_sums(f: &RgbFrame) -> [[f64; 4]; 3] {
    let mut out = [[0.0, 0.0, f64::INFINITY, f64::NEG_INFINITY]; 3];
    for px in f.data.chunks_exact(3) {
        for (c, o) in out.iter_mut().enumerate() {
            let x = px[c] as f64 / 255.0;
            o[0] += x;
            o[1] += x * x;
            o[2] = o[2].min(x);
            o[3] = o[3].max(x);
        }
    }
    out
}

mod meta;
