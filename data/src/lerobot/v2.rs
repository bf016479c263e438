//! LeRobot **v2.1** (lerobot 0.3.x; openpi and GR00T pin it): per episode
//! `data/chunk-{c:03}/episode_{e:06}.parquet` and `videos/chunk-{c:03}/<key>/episode_{e:06}.mp4`
//! (chunks of 1000 episodes; each video starts at timestamp 0), and `meta/info.json`,
//! `meta/episodes.jsonl` (index, tasks, length), `meta/tasks.jsonl`, `meta/episodes_stats.jsonl`
//! (per episode min/max/mean/std/count of every feature; images per channel as `[3, 1, 1]` in
//! [0, 1]: what lerobot 0.3 aggregates into the dataset's statistics) and `meta/stats.json` (that
//! aggregate, exact from sums, with quantiles). Assembled under `<root>.partial/`, renamed when
//! complete.

use super::meta::{data_table, feature_stats, features};
use super::stats::{Moments, image_json, vector_json};
use super::{Rows, Spec, channel_sums, check_rows, table};
use crate::error::{DataError, Result};
use crate::video::{RgbFrame, VideoWriter};
use serde_json::{Value, json};
use std::path::{Path, PathBuf};

const CHUNK: usize = 1000;

/// Streams episodes into a v2.1 dataset at `root`.
pub struct V2Writer {
    root: PathBuf,
    part: PathBuf,
    spec: Spec,
    /// (task, length) per episode.
    episodes: Vec<(String, u64)>,
    tasks: Vec<String>,
    episode_stats: Vec<Value>,
    state: (Moments, Vec<Vec<f64>>),
    action: (Moments, Vec<Vec<f64>>),
    images: Vec<Moments>,
    frames: u64,
}

impl V2Writer {
    /// Start a dataset at `root` (must not exist; a leftover `<root>.partial/` is removed).
    pub fn create(root: &Path, spec: Spec) -> Result<Self> {
        let part = super::start(root, &spec)?;
        let (ns, na) = (spec.state_names.len(), spec.action_names.len());
        Ok(V2Writer {
            root: root.into(),
            part,
            episodes: vec![],
            tasks: vec![],
            episode_stats: vec![],
            state: (Moments::new(ns), vec![vec![]; ns]),
            action: (Moments::new(na), vec![vec![]; na]),
            images: vec![Moments::new(3); spec.cameras.len()],
            frames: 0,
            spec,
        })
    }

    /// Append one episode: its parquet file and videos are written now.
    pub fn add_episode(
        &mut self,
        task: &str,
        state: &[Vec<f32>],
        action: &[Vec<f32>],
        frame: &mut dyn FnMut(usize, usize) -> Result<RgbFrame>,
    ) -> Result<()> {
        let n = check_rows(&self.spec, task, state, action)?;
        let e = self.episodes.len();
        let chunk = e / CHUNK;
        let (s, (w, h)) = (&self.spec, self.spec.size);
        let mut images = vec![Moments::new(3); s.cameras.len()];
        for (c, m) in images.iter_mut().enumerate() {
            let p = self.part.join(format!("videos/chunk-{chunk:03}/{}/episode_{e:06}.mp4", s.video_key(c)));
            let mut v = VideoWriter::create_with_gop(&p, s.codec, w, h, s.fps, 2)?;
            for t in 0..n {
                let f = frame(c, t)?;
                m.push_frame(&channel_sums(&f));
                v.push(&f)?;
            }
            v.finish()?;
        }
        let task_index = match self.tasks.iter().position(|x| x == task) {
            Some(i) => i,
            None => {
                self.tasks.push(task.to_string());
                self.tasks.len() - 1
            }
        };
        let fps = s.fps as f64;
        let rows = Rows {
            state: state.to_vec(),
            action: action.to_vec(),
            timestamp: (0..n).map(|t| (t as f64 / fps) as f32).collect(),
            frame_index: (0..n as i64).collect(),
            episode_index: vec![e as i64; n],
            task_index: vec![task_index as i64; n],
        };
        let (cols, md) = data_table(s, &rows, self.frames as i64, "Sequence")?;
        table::write(&self.part.join(format!("data/chunk-{chunk:03}/episode_{e:06}.parquet")), cols, md)?;
        self.episode_stats.push(json!({"episode_index": e, "stats": self.stats_of(&rows, &images)}));
        for (k, m) in images.iter().enumerate() {
            self.images[k].merge(m);
        }
        for t in 0..n {
            let (sv, av): (Vec<f64>, Vec<f64>) =
                (state[t].iter().map(|&x| x as f64).collect(), action[t].iter().map(|&x| x as f64).collect());
            self.state.0.push(&sv);
            self.action.0.push(&av);
            sv.iter().enumerate().for_each(|(k, x)| self.state.1[k].push(*x));
            av.iter().enumerate().for_each(|(k, x)| self.action.1[k].push(*x));
        }
        self.episodes.push((task.into(), n as u64));
        self.frames += n as u64;
        Ok(())
    }

    /// One episode's statistics (what `episodes_stats.jsonl` holds).
    fn stats_of(&self, r: &Rows, images: &[Moments]) -> Value {
        let moments = |rows: &[Vec<f64>]| {
            let mut m = Moments::new(rows[0].len());
            rows.iter().for_each(|x| m.push(x));
            m
        };
        let f64s = |v: &[Vec<f32>]| v.iter().map(|x| x.iter().map(|&y| y as f64).collect()).collect::<Vec<Vec<f64>>>();
        let first = self.frames as f64;
        let scalars: [(&str, Vec<f64>); 5] = [
            ("timestamp", r.timestamp.iter().map(|&x| x as f64).collect()),
            ("frame_index", r.frame_index.iter().map(|&x| x as f64).collect()),
            ("episode_index", r.episode_index.iter().map(|&x| x as f64).collect()),
            ("index", (0..r.state.len()).map(|x| first + x as f64).collect()),
            ("task_index", r.task_index.iter().map(|&x| x as f64).collect()),
        ];
        let mut o = serde_json::Map::new();
        o.insert("observation.state".into(), vector_json(&moments(&f64s(&r.state)), None));
        o.insert("action".into(), vector_json(&moments(&f64s(&r.action)), None));
        let (w, h) = self.spec.size;
        for (c, m) in images.iter().enumerate() {
            o.insert(self.spec.video_key(c), image_json(m, w as u64 * h as u64));
        }
        for (k, v) in scalars {
            let rows: Vec<Vec<f64>> = v.into_iter().map(|x| vec![x]).collect();
            o.insert(k.into(), vector_json(&moments(&rows), None));
        }
        Value::Object(o)
    }

    /// Write the metadata and move the dataset into place.
    pub fn finish(self) -> Result<PathBuf> {
        if self.episodes.is_empty() {
            return Err(DataError::invalid(&self.root, "no episode was added"));
        }
        let lines = |v: Vec<Value>| v.iter().map(|x| x.to_string() + "\n").collect::<String>();
        let eps: Vec<Value> = self
            .episodes
            .iter()
            .enumerate()
            .map(|(e, (t, n))| json!({"episode_index": e, "tasks": [t], "length": n}))
            .collect();
        let tasks: Vec<Value> =
            self.tasks.iter().enumerate().map(|(i, t)| json!({"task_index": i, "task": t})).collect();
        let meta = self.part.join("meta");
        crate::atomic::write_bytes(&meta.join("episodes.jsonl"), lines(eps).as_bytes())?;
        crate::atomic::write_bytes(&meta.join("tasks.jsonl"), lines(tasks).as_bytes())?;
        crate::atomic::write_bytes(&meta.join("episodes_stats.jsonl"), lines(self.episode_stats.clone()).as_bytes())?;
        crate::atomic::write_json(&meta.join("stats.json"), &self.stats())?;
        crate::atomic::write_json(&meta.join("info.json"), &self.info())?;
        std::fs::rename(&self.part, &self.root).map_err(|e| DataError::io(&self.root, e))?;
        Ok(self.root.clone())
    }

    fn info(&self) -> Value {
        let n = self.episodes.len();
        json!({
            "codebase_version": "v2.1",
            "robot_type": self.spec.robot_type,
            "total_episodes": n,
            "total_frames": self.frames,
            "total_tasks": self.tasks.len(),
            "total_videos": n * self.spec.cameras.len(),
            "total_chunks": n.div_ceil(CHUNK),
            "chunks_size": CHUNK,
            "fps": self.spec.fps,
            "splits": {"train": format!("0:{n}")},
            "data_path": "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
            "video_path": "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4",
            "features": features(&self.spec),
        })
    }

    /// The dataset's statistics, merged exactly from the episodes' sums.
    fn stats(&self) -> Value {
        Value::Object(feature_stats(&self.spec, &self.state, &self.action, &self.images))
    }
}

impl Drop for V2Writer {
    /// Dropped before `finish`: nothing is left behind.
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.part);
    }
}
