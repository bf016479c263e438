//! Reading LeRobot datasets, v3.0 and v2.1 (ours or LeRobot's own), for training on them:
//! the episodes, each episode's `observation.state` and `action` rows, and its camera frames
//! decoded from the video at the episode's place in it.

use crate::error::{DataError, Result};
use crate::video::RgbFrame;
use arrow_array::{Array, FixedSizeListArray, Float32Array, Float64Array, Int64Array, ListArray, RecordBatch};
use serde_json::Value;
use std::path::{Path, PathBuf};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Version {
    V21,
    V30,
}

/// One episode: where its rows and frames are.
#[derive(Clone, Debug)]
pub struct EpisodeMeta {
    pub index: usize,
    pub length: usize,
    pub task: String,
    data: PathBuf,
    /// Per video key: the file and the first frame of the episode in it.
    videos: Vec<(String, PathBuf, usize)>,
}

pub struct Dataset {
    pub root: PathBuf,
    pub version: Version,
    pub fps: u32,
    pub video_keys: Vec<String>,
    pub state_names: Vec<String>,
    pub action_names: Vec<String>,
    pub episodes: Vec<EpisodeMeta>,
}

fn read_parquet(path: &Path) -> Result<Vec<RecordBatch>> {
    use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
    let f = std::fs::File::open(path).map_err(|e| DataError::io(path, e))?;
    let bad = |e: String| DataError::invalid(path, format!("not a readable Parquet file: {e}"));
    let r = ParquetRecordBatchReaderBuilder::try_new(f)
        .map_err(|e| bad(e.to_string()))?
        .build()
        .map_err(|e| bad(e.to_string()))?;
    r.collect::<std::result::Result<Vec<_>, _>>().map_err(|e| bad(e.to_string()))
}

fn column<'a>(b: &'a RecordBatch, name: &str, path: &Path) -> Result<&'a dyn Array> {
    b.column_by_name(name).map(|c| c.as_ref()).ok_or_else(|| DataError::missing(path, name))
}

fn i64s(b: &RecordBatch, name: &str, path: &Path) -> Result<Vec<i64>> {
    let c = column(b, name, path)?;
    let a = c
        .as_any()
        .downcast_ref::<Int64Array>()
        .ok_or_else(|| DataError::invalid(path, format!("`{name}` is not int64")))?;
    Ok(a.values().to_vec())
}

fn f64s(b: &RecordBatch, name: &str, path: &Path) -> Result<Vec<f64>> {
    let c = column(b, name, path)?;
    let a = c
        .as_any()
        .downcast_ref::<Float64Array>()
        .ok_or_else(|| DataError::invalid(path, format!("`{name}` is not float64")))?;
    Ok(a.values().to_vec())
}

/// A vector column (`fixed_size_list<float>` as pyarrow and we write it, or `list<float>`).
fn vectors(b: &RecordBatch, name: &str, path: &Path) -> Result<Vec<Vec<f32>>> {
    let c = column(b, name, path)?;
    let bad = || DataError::invalid(path, format!("`{name}` is not a list of float32"));
    let rows = |values: &dyn Array, offsets: &mut dyn Iterator<Item = (usize, usize)>| -> Result<Vec<Vec<f32>>> {
        let v = values.as_any().downcast_ref::<Float32Array>().ok_or_else(bad)?;
        Ok(offsets.map(|(a, l)| v.values()[a..a + l].to_vec()).collect())
    };
    if let Some(f) = c.as_any().downcast_ref::<FixedSizeListArray>() {
        let d = f.value_length() as usize;
        let values = f.values().slice(f.offset() * d, f.len() * d);
        return rows(values.as_ref(), &mut (0..f.len()).map(|i| (i * d, d)));
    }
    if let Some(l) = c.as_any().downcast_ref::<ListArray>() {
        let o = l.value_offsets();
        return rows(l.values().as_ref(), &mut (0..l.len()).map(|i| (o[i] as usize, (o[i + 1] - o[i]) as usize)));
    }
    Err(bad())
}

fn names(info: &Value, key: &str, path: &Path) -> Result<Vec<String>> {
    let f = &info["features"][key];
    if f.is_null() {
        return Err(DataError::missing(path, format!("features.{key}")));
    }
    let n = f["shape"][0].as_u64().unwrap_or(0) as usize;
    Ok(match f["names"].as_array() {
        Some(v) => v.iter().map(|x| x.as_str().unwrap_or_default().to_string()).collect(),
        None => (0..n).map(|k| format!("{key}_{k}")).collect(),
    })
}

/// `{name:03d}`-style templates of `info.json` filled in.
fn fill(template: &str, vars: &[(&str, String)]) -> String {
    let mut s = template.to_string();
    for (k, v) in vars {
        for fmt in [":03d", ":06d", ""] {
            let pat = format!("{{{k}{fmt}}}");
            let val = match fmt {
                ":03d" => format!("{:03}", v.parse::<u64>().unwrap_or(0)),
                ":06d" => format!("{:06}", v.parse::<u64>().unwrap_or(0)),
                _ => v.clone(),
            };
            s = s.replace(&pat, &val);
        }
    }
    s
}

impl Dataset {
    /// Open a dataset folder (`meta/info.json` says which version).
    pub fn open(root: &Path) -> Result<Dataset> {
        let ip = root.join("meta/info.json");
        let info: Value = crate::atomic::read_json(&ip)?;
        let version = match info["codebase_version"].as_str() {
            Some("v3.0") => Version::V30,
            Some("v2.1") => Version::V21,
            v => return Err(DataError::invalid(&ip, format!("codebase_version {v:?}: v2.1 or v3.0 expected"))),
        };
        let fps = info["fps"].as_u64().ok_or_else(|| DataError::missing(&ip, "fps"))? as u32;
        let mut video_keys: Vec<String> = info["features"]
            .as_object()
            .ok_or_else(|| DataError::missing(&ip, "features"))?
            .iter()
            .filter(|(_, f)| f["dtype"] == "video")
            .map(|(k, _)| k.clone())
            .collect();
        video_keys.sort();
        let (state_names, action_names) = (names(&info, "observation.state", &ip)?, names(&info, "action", &ip)?);
        let episodes = match version {
            Version::V30 => Self::episodes_v3(root, &info, &video_keys, fps)?,
            Version::V21 => Self::episodes_v2(root, &info, &video_keys)?,
        };
        Ok(Dataset { root: root.into(), version, fps, video_keys, state_names, action_names, episodes })
    }

    fn episodes_v3(root: &Path, info: &Value, keys: &[String], fps: u32) -> Result<Vec<EpisodeMeta>> {
        let dir = root.join("meta/episodes");
        let mut files: Vec<PathBuf> = vec![];
        for c in std::fs::read_dir(&dir).map_err(|e| DataError::io(&dir, e))?.flatten() {
            for f in std::fs::read_dir(c.path()).map_err(|e| DataError::io(c.path(), e))?.flatten() {
                files.push(f.path());
            }
        }
        files.sort();
        let (dp, vp) =
            (info["data_path"].as_str().unwrap_or_default(), info["video_path"].as_str().unwrap_or_default());
        let mut out = vec![];
        for p in files {
            for b in read_parquet(&p)? {
                let (idx, len) = (i64s(&b, "episode_index", &p)?, i64s(&b, "length", &p)?);
                let (dc, df) = (i64s(&b, "data/chunk_index", &p)?, i64s(&b, "data/file_index", &p)?);
                let tasks = column(&b, "tasks", &p)?.as_any().downcast_ref::<ListArray>().map(|l| {
                    (0..l.len())
                        .map(|i| {
                            let v = l.value(i);
                            v.as_any()
                                .downcast_ref::<arrow_array::StringArray>()
                                .map(|s| s.value(0).to_string())
                                .or_else(|| {
                                    v.as_any()
                                        .downcast_ref::<arrow_array::LargeStringArray>()
                                        .map(|s| s.value(0).to_string())
                                })
                                .unwrap_or_default()
                        })
                        .collect::<Vec<_>>()
                });
                let mut vids = vec![];
                for k in keys {
                    let (c, f) = (
                        i64s(&b, &format!("videos/{k}/chunk_index"), &p)?,
                        i64s(&b, &format!("videos/{k}/file_index"), &p)?,
                    );
                    let from = f64s(&b, &format!("videos/{k}/from_timestamp"), &p)?;
                    vids.push((k.clone(), c, f, from));
                }
                for r in 0..b.num_rows() {
                    let data =
                        root.join(fill(dp, &[("chunk_index", dc[r].to_string()), ("file_index", df[r].to_string())]));
                    let videos = vids
                        .iter()
                        .map(|(k, c, f, from)| {
                            let vars = [
                                ("video_key", k.clone()),
                                ("chunk_index", c[r].to_string()),
                                ("file_index", f[r].to_string()),
                            ];
                            (k.clone(), root.join(fill(vp, &vars)), (from[r] * fps as f64).round() as usize)
                        })
                        .collect();
                    let task = tasks.as_ref().and_then(|t| t.get(r).cloned()).unwrap_or_default();
                    out.push(EpisodeMeta { index: idx[r] as usize, length: len[r] as usize, task, data, videos });
                }
            }
        }
        out.sort_by_key(|e| e.index);
        Ok(out)
    }

    fn episodes_v2(root: &Path, info: &Value, keys: &[String]) -> Result<Vec<EpisodeMeta>> {
        let p = root.join("meta/episodes.jsonl");
        let text = std::fs::read_to_string(&p).map_err(|e| DataError::io(&p, e))?;
        let chunk = info["chunks_size"].as_u64().unwrap_or(1000) as usize;
        let (dp, vp) =
            (info["data_path"].as_str().unwrap_or_default(), info["video_path"].as_str().unwrap_or_default());
        let mut out = vec![];
        for (n, line) in text.lines().filter(|l| !l.trim().is_empty()).enumerate() {
            let v: Value =
                serde_json::from_str(line).map_err(|e| DataError::invalid(&p, format!("line {}: {e}", n + 1)))?;
            let e = v["episode_index"].as_u64().ok_or_else(|| DataError::missing(&p, "episode_index"))? as usize;
            let vars = |k: &str| {
                vec![
                    ("episode_chunk", (e / chunk).to_string()),
                    ("episode_index", e.to_string()),
                    ("video_key", k.to_string()),
                ]
            };
            out.push(EpisodeMeta {
                index: e,
                length: v["length"].as_u64().ok_or_else(|| DataError::missing(&p, "length"))? as usize,
                task: v["tasks"][0].as_str().unwrap_or_default().to_string(),
                data: root.join(fill(dp, &vars(""))),
                videos: keys.iter().map(|k| (k.clone(), root.join(fill(vp, &vars(k))), 0)).collect(),
            });
        }
        out.sort_by_key(|e| e.index);
        Ok(out)
    }

    /// `observation.state` and `action` of episode `e` (its position in `episodes`).
    pub fn rows(&self, e: usize) -> Result<(Vec<Vec<f32>>, Vec<Vec<f32>>)> {
        Ok(self.rows_of(&[e])?.remove(0))
    }

    /// `rows` of every episode, each data file read once (`rows` per episode reads a file
    /// holding n episodes n times).
    pub fn rows_all(&self) -> Result<Vec<(Vec<Vec<f32>>, Vec<Vec<f32>>)>> {
        self.rows_of(&(0..self.episodes.len()).collect::<Vec<_>>())
    }

    fn rows_of(&self, eps: &[usize]) -> Result<Vec<(Vec<Vec<f32>>, Vec<Vec<f32>>)>> {
        let mut out = vec![(vec![], vec![]); eps.len()];
        let mut files: Vec<&Path> = eps.iter().map(|&e| self.episodes[e].data.as_path()).collect();
        files.sort();
        files.dedup();
        for file in files {
            for b in read_parquet(file)? {
                let idx = i64s(&b, "episode_index", file)?;
                let (bs, ba) = (vectors(&b, "observation.state", file)?, vectors(&b, "action", file)?);
                for (r, &i) in idx.iter().enumerate() {
                    let hit =
                        eps.iter().position(|&e| self.episodes[e].index == i as usize && self.episodes[e].data == file);
                    if let Some(k) = hit {
                        out[k].0.push(bs[r].clone());
                        out[k].1.push(ba[r].clone());
                    }
                }
            }
        }
        for (k, &e) in eps.iter().enumerate() {
            let ep = &self.episodes[e];
            if out[k].0.len() != ep.length {
                return Err(DataError::LengthMismatch {
                    path: ep.data.clone(),
                    field: format!("rows of episode {}", ep.index),
                    got: out[k].0.len(),
                    reference: "the episode table's length".into(),
                    expected: ep.length,
                });
            }
        }
        Ok(out)
    }

    /// Every frame of episode `e` from video `key`.
    pub fn frames(&self, e: usize, key: &str) -> Result<Vec<RgbFrame>> {
        Ok(self.frames_of(&[e], key)?.remove(0))
    }

    /// `frames` of every episode, each video file decoded once (`frames` per episode decodes a
    /// file holding n episodes from its start n times: 400 generated demos took 12 min to load).
    pub fn frames_all(&self, key: &str) -> Result<Vec<Vec<RgbFrame>>> {
        self.frames_of(&(0..self.episodes.len()).collect::<Vec<_>>(), key)
    }

    fn frames_of(&self, eps: &[usize], key: &str) -> Result<Vec<Vec<RgbFrame>>> {
        let mut spans = vec![];
        for &e in eps {
            let ep = &self.episodes[e];
            let (_, path, from) = ep
                .videos
                .iter()
                .find(|v| v.0 == key)
                .ok_or_else(|| DataError::invalid(&self.root, format!("no video feature `{key}`")))?;
            spans.push((path.as_path(), *from, ep.length));
        }
        let mut out: Vec<Vec<RgbFrame>> = spans.iter().map(|s| Vec::with_capacity(s.2)).collect();
        let mut files: Vec<&Path> = spans.iter().map(|s| s.0).collect();
        files.sort();
        files.dedup();
        for file in files {
            let end = spans.iter().filter(|s| s.0 == file).map(|s| s.1 + s.2).max().unwrap_or(0);
            crate::video::decode_each(file, |i, f| {
                if let Some(k) = spans.iter().position(|s| s.0 == file && (s.1..s.1 + s.2).contains(&i)) {
                    out[k].push(f);
                }
                i + 1 < end
            })?;
        }
        for (k, &e) in eps.iter().enumerate() {
            if out[k].len() != spans[k].2 {
                return Err(DataError::LengthMismatch {
                    path: spans[k].0.to_path_buf(),
                    field: format!("frames of episode {}", self.episodes[e].index),
                    got: out[k].len(),
                    reference: "the episode table's length".into(),
                    expected: spans[k].2,
                });
            }
        }
        Ok(out)
    }
}
