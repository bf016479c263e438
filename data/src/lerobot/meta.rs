//! The tables and metadata files of `V3Writer::finish`.

use super::stats::{image_json, vector_json};
use super::table::{self, Column};
use super::{V3Writer, Value, json};
use crate::error::Result;
use std::collections::HashMap;

const EPISODES_PATH: &str = "meta/episodes/chunk-000/file-000.parquet";

/// The per-frame columns every LeRobot dataset has, after the features.
pub(super) const DEFAULT_FEATURES: [(&str, &str); 5] = [
    ("timestamp", "float32"),
    ("frame_index", "int64"),
    ("episode_index", "int64"),
    ("index", "int64"),
    ("task_index", "int64"),
];

/// The frame table of `rows` (global `index` from `first_index`) and its schema metadata: the
/// Hugging Face `datasets` features, vectors as `list_type` (`List` for datasets ≥ 4, which
/// lerobot 0.4 uses; `Sequence` for the datasets 3 of lerobot 0.3).
pub(super) fn data_table(
    spec: &super::Spec,
    r: &super::Rows,
    first_index: i64,
    list_type: &str,
) -> Result<(Vec<Column>, HashMap<String, String>)> {
    let n = r.state.len() as i64;
    let (ns, na) = (spec.state_names.len(), spec.action_names.len());
    let cols = vec![
        table::f32_vectors("observation.state", &r.state, ns)?,
        table::f32_vectors("action", &r.action, na)?,
        table::f32s("timestamp", r.timestamp.clone()),
        table::i64s("frame_index", r.frame_index.clone()),
        table::i64s("episode_index", r.episode_index.clone()),
        table::i64s("index", (first_index..first_index + n).collect()),
        table::i64s("task_index", r.task_index.clone()),
    ];
    let list = |d: usize| json!({"feature": {"dtype": "float32", "_type": "Value"}, "length": d, "_type": list_type});
    let mut hf = serde_json::Map::new();
    hf.insert("observation.state".into(), list(ns));
    hf.insert("action".into(), list(na));
    for (k, dt) in DEFAULT_FEATURES {
        hf.insert(k.into(), json!({"dtype": dt, "_type": "Value"}));
    }
    Ok((cols, HashMap::from([("huggingface".to_string(), json!({"info": {"features": hf}}).to_string())])))
}

/// `info.json`'s `features`: the videos, state, action and the per-frame columns.
pub(super) fn features(s: &super::Spec) -> Value {
    let (w, h) = s.size;
    let codec = match s.codec {
        crate::video::VideoCodec::H264 => "h264",
        crate::video::VideoCodec::Hevc => "hevc",
        crate::video::VideoCodec::Av1 => "av1",
    };
    let mut features = serde_json::Map::new();
    for c in 0..s.cameras.len() {
        features.insert(
            s.video_key(c),
            json!({
                "dtype": "video",
                "shape": [h, w, 3],
                "names": ["height", "width", "channels"],
                "info": {
                    "video.height": h,
                    "video.width": w,
                    "video.codec": codec,
                    "video.pix_fmt": "yuv420p",
                    "video.is_depth_map": false,
                    "video.fps": s.fps,
                    "video.channels": 3,
                    "video.g": 2,
                    "has_audio": false,
                },
            }),
        );
    }
    features.insert(
        "observation.state".into(),
        json!({"dtype": "float32", "shape": [s.state_names.len()], "names": s.state_names}),
    );
    features
        .insert("action".into(), json!({"dtype": "float32", "shape": [s.action_names.len()], "names": s.action_names}));
    for (k, dt) in DEFAULT_FEATURES {
        features.insert(k.into(), json!({"dtype": dt, "shape": [1], "names": null}));
    }
    Value::Object(features)
}

impl V3Writer {
    /// Bytes of one frame's row before compression (the roll-over estimate).
    fn row_bytes(&self) -> u64 {
        (4 * (self.spec.state_names.len() + self.spec.action_names.len()) + 4 + 4 * 8) as u64
    }

    /// The data file of each episode: a new file once the current one would pass the limit.
    pub(super) fn data_files(&self) -> Vec<usize> {
        let (mut file, mut bytes) = (0usize, 0u64);
        self.episodes
            .iter()
            .map(|e| {
                let b = e.length * self.row_bytes();
                if bytes > 0 && bytes + b > self.limits.0 {
                    file += 1;
                    bytes = 0;
                }
                bytes += b;
                file
            })
            .collect()
    }

    pub(super) fn write_data(&self) -> Result<()> {
        let files = self.data_files();
        let r = &self.rows;
        for k in 0..files.last().map_or(0, |f| f + 1) {
            let eps: Vec<&super::EpisodeRow> =
                self.episodes.iter().zip(&files).filter(|(_, f)| **f == k).map(|(e, _)| e).collect();
            let (a, b) = (eps[0].from as usize, (eps[eps.len() - 1].from + eps[eps.len() - 1].length) as usize);
            let part = super::Rows {
                state: r.state[a..b].to_vec(),
                action: r.action[a..b].to_vec(),
                timestamp: r.timestamp[a..b].to_vec(),
                frame_index: r.frame_index[a..b].to_vec(),
                episode_index: r.episode_index[a..b].to_vec(),
                task_index: r.task_index[a..b].to_vec(),
            };
            let (cols, md) = data_table(&self.spec, &part, a as i64, "List")?;
            let path = format!("data/chunk-{:03}/file-{:03}.parquet", k / super::CHUNK_FILES, k % super::CHUNK_FILES);
            table::write(&self.part.join(path), cols, md)?;
        }
        Ok(())
    }

    pub(super) fn write_episodes(&self) -> Result<()> {
        let eps = &self.episodes;
        let files = self.data_files();
        let fps = self.spec.fps as f64;
        let col = |f: &dyn Fn(&super::EpisodeRow) -> i64| eps.iter().map(f).collect::<Vec<i64>>();
        let mut cols: Vec<Column> = vec![
            table::i64s("episode_index", (0..eps.len() as i64).collect()),
            table::string_lists("tasks", eps.iter().map(|e| vec![e.task.clone()]).collect()),
            table::i64s("length", col(&|e| e.length as i64)),
            table::i64s("data/chunk_index", files.iter().map(|f| (f / super::CHUNK_FILES) as i64).collect()),
            table::i64s("data/file_index", files.iter().map(|f| (f % super::CHUNK_FILES) as i64).collect()),
            table::i64s("dataset_from_index", col(&|e| e.from as i64)),
            table::i64s("dataset_to_index", col(&|e| (e.from + e.length) as i64)),
        ];
        for c in 0..self.spec.cameras.len() {
            let key = self.spec.video_key(c);
            cols.push(table::i64s(
                &format!("videos/{key}/chunk_index"),
                col(&|e| (e.video_file / super::CHUNK_FILES) as i64),
            ));
            cols.push(table::i64s(
                &format!("videos/{key}/file_index"),
                col(&|e| (e.video_file % super::CHUNK_FILES) as i64),
            ));
            // Every camera's file holds the same frames: an episode starts where the frames
            // before it in its file end, as an exact count divided once.
            cols.push(table::f64s(
                &format!("videos/{key}/from_timestamp"),
                eps.iter().map(|e| e.video_from as f64 / fps).collect(),
            ));
            cols.push(table::f64s(
                &format!("videos/{key}/to_timestamp"),
                eps.iter().map(|e| (e.video_from + e.length) as f64 / fps).collect(),
            ));
        }
        for (name, pick) in [("observation.state", 0), ("action", 1)] {
            let m = |e: &super::EpisodeRow| if pick == 0 { e.state.clone() } else { e.action.clone() };
            cols.push(table::f64_lists(&format!("stats/{name}/min"), eps.iter().map(|e| m(e).min).collect()));
            cols.push(table::f64_lists(&format!("stats/{name}/max"), eps.iter().map(|e| m(e).max).collect()));
            cols.push(table::f64_lists(&format!("stats/{name}/mean"), eps.iter().map(|e| m(e).mean(1)).collect()));
            cols.push(table::f64_lists(&format!("stats/{name}/std"), eps.iter().map(|e| m(e).std(1)).collect()));
            cols.push(table::i64_lists(
                &format!("stats/{name}/count"),
                eps.iter().map(|e| vec![m(e).count as i64]).collect(),
            ));
        }
        cols.push(table::i64s("meta/episodes/chunk_index", vec![0; eps.len()]));
        cols.push(table::i64s("meta/episodes/file_index", vec![0; eps.len()]));
        table::write(&self.part.join(EPISODES_PATH), cols, HashMap::new())
    }

    /// `meta/tasks.parquet`: column `task_index`, the task strings as the pandas index (what
    /// `pandas.read_parquet` restores and LeRobot looks tasks up by).
    pub(super) fn write_tasks(&self) -> Result<()> {
        let cols = vec![
            table::i64s("task_index", (0..self.tasks.len() as i64).collect()),
            table::large_strings("__index_level_0__", self.tasks.clone()),
        ];
        let pandas = json!({
            "index_columns": ["__index_level_0__"],
            "column_indexes": [{"name": null, "field_name": null, "pandas_type": "unicode", "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
            "columns": [
                {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64", "metadata": null},
                {"name": null, "field_name": "__index_level_0__", "pandas_type": "unicode", "numpy_type": "object", "metadata": null},
            ],
            "attributes": {},
            "creator": {"library": "r2e2r", "version": env!("CARGO_PKG_VERSION")},
            "pandas_version": "2.2.0",
        });
        table::write(
            &self.part.join("meta/tasks.parquet"),
            cols,
            HashMap::from([("pandas".to_string(), pandas.to_string())]),
        )
    }

    pub(super) fn info(&self) -> Value {
        let s = &self.spec;
        let features = features(s);
        let (eps, frames) = (self.episodes.len(), self.rows.state.len());
        json!({
            "codebase_version": "v3.0",
            "robot_type": s.robot_type,
            "total_episodes": eps,
            "total_frames": frames,
            "total_tasks": self.tasks.len(),
            "chunks_size": 1000,
            "data_files_size_in_mb": self.limits.0 as f64 / 1e6,
            "video_files_size_in_mb": self.limits.1 as f64 / 1e6,
            "fps": s.fps,
            "splits": {"train": format!("0:{eps}")},
            "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
            "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4",
            "features": features,
        })
    }

    pub(super) fn stats(&self) -> Value {
        let mut o = feature_stats(&self.spec, &self.state, &self.action, &self.images);
        let r = &self.rows;
        let n = r.state.len();
        let scalars: [(&str, Vec<f64>); 5] = [
            ("timestamp", r.timestamp.iter().map(|&x| x as f64).collect()),
            ("frame_index", r.frame_index.iter().map(|&x| x as f64).collect()),
            ("episode_index", r.episode_index.iter().map(|&x| x as f64).collect()),
            ("index", (0..n).map(|x| x as f64).collect()),
            ("task_index", r.task_index.iter().map(|&x| x as f64).collect()),
        ];
        for (k, v) in scalars {
            let mut m = super::Moments::new(1);
            for x in &v {
                m.push(&[*x]);
            }
            o.insert(k.into(), vector_json(&m, Some(&sorted(&[v]))));
        }
        Value::Object(o)
    }
}

/// `stats.json` of state and action (moments and quantiles from every value) and of each
/// camera (per channel).
pub(super) fn feature_stats(
    spec: &super::Spec,
    state: &(super::Moments, Vec<Vec<f64>>),
    action: &(super::Moments, Vec<Vec<f64>>),
    images: &[super::Moments],
) -> serde_json::Map<String, Value> {
    let mut o = serde_json::Map::new();
    o.insert("observation.state".into(), vector_json(&state.0, Some(&sorted(&state.1))));
    o.insert("action".into(), vector_json(&action.0, Some(&sorted(&action.1))));
    let (w, h) = spec.size;
    for (c, m) in images.iter().enumerate() {
        o.insert(spec.video_key(c), image_json(m, w as u64 * h as u64));
    }
    o
}

/// Each component's values, sorted (for the quantiles).
pub(super) fn sorted(v: &[Vec<f64>]) -> Vec<Vec<f64>> {
    v.iter()
        .map(|c| {
            let mut c = c.clone();
            c.sort_by(f64::total_cmp);
            c
        })
        .collect()
}
