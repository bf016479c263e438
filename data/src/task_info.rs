//! `task_info/task_<task_id>.json` (real: a list, one object per episode) and the DigitalWorld
//! `task_info.json` (a single object). `action_config[k].end_frame` is exclusive.

use crate::atomic::{read_json, write_json};
use crate::error::{DataError, Result};
use serde::{Deserialize, Serialize};
use std::path::Path;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ActionSegment {
    pub start_frame: usize,
    /// Exclusive.
    pub end_frame: usize,
    #[serde(default)]
    pub action_text: String,
    #[serde(default)]
    pub skill: String,
}

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LabelInfo {
    #[serde(default)]
    pub action_config: Vec<ActionSegment>,
}

/// One episode's entry. `episode_id` is an integer in the real release and a UUID string in
/// DigitalWorld, so it is kept as JSON.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeTaskInfo {
    pub episode_id: serde_json::Value,
    #[serde(default)]
    pub task_name: String,
    #[serde(default)]
    pub init_scene_text: String,
    #[serde(default)]
    pub label_info: LabelInfo,
    /// DigitalWorld only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub task_id: Option<serde_json::Value>,
}

impl EpisodeTaskInfo {
    pub fn episode_key(&self) -> String {
        match &self.episode_id {
            serde_json::Value::String(s) => s.clone(),
            v => v.to_string(),
        }
    }
    /// Check that segments are ordered, non-overlapping and inside `n_frames`.
    pub fn validate(&self, path: &Path, n_frames: usize) -> Result<()> {
        let mut prev = 0;
        for (k, s) in self.label_info.action_config.iter().enumerate() {
            if s.start_frame >= s.end_frame || s.end_frame > n_frames || s.start_frame < prev {
                return Err(DataError::invalid(
                    path,
                    format!(
                        "label_info.action_config[{k}] = [{}, {}) is not an ordered segment inside the \
                         episode's {n_frames} frames",
                        s.start_frame, s.end_frame
                    ),
                ));
            }
            prev = s.end_frame;
        }
        Ok(())
    }
    /// The segment that contains `frame`, if any.
    pub fn segment_at(&self, frame: usize) -> Option<&ActionSegment> {
        self.label_info.action_config.iter().find(|s| s.start_frame <= frame && frame < s.end_frame)
    }
}

/// Read a real-release task file (a list of episodes).
pub fn read_task_file(path: &Path) -> Result<Vec<EpisodeTaskInfo>> {
    read_json(path)
}

pub fn write_task_file(path: &Path, eps: &[EpisodeTaskInfo]) -> Result<()> {
    write_json(path, &eps)
}

/// Find one episode in a real-release task file.
pub fn find_episode(path: &Path, episode: &str) -> Result<EpisodeTaskInfo> {
    read_task_file(path)?
        .into_iter()
        .find(|e| e.episode_key() == episode)
        .ok_or_else(|| DataError::invalid(path, format!("no entry with episode_id {episode}")))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn task_file_round_trip_and_segment_validation() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("task_327.json");
        let seg = |a, b, s: &str| ActionSegment {
            start_frame: a,
            end_frame: b,
            action_text: format!("{s} it."),
            skill: s.into(),
        };
        let eps = vec![
            EpisodeTaskInfo {
                episode_id: serde_json::json!(648533),
                task_name: "Pickup items".into(),
                init_scene_text: "A shelf.".into(),
                label_info: LabelInfo { action_config: vec![seg(8, 218, "Pick"), seg(218, 436, "Place")] },
                task_id: None,
            },
            EpisodeTaskInfo {
                episode_id: serde_json::json!(648534),
                task_name: "Pickup items".into(),
                init_scene_text: String::new(),
                label_info: LabelInfo::default(),
                task_id: None,
            },
        ];
        write_task_file(&p, &eps).unwrap();
        assert_eq!(read_task_file(&p).unwrap(), eps);
        let e = find_episode(&p, "648533").unwrap();
        assert_eq!(e.segment_at(217).unwrap().skill, "Pick");
        assert_eq!(e.segment_at(218).unwrap().skill, "Place", "end_frame is exclusive");
        assert!(e.segment_at(3).is_none());
        e.validate(&p, 436).unwrap();
        let err = e.validate(&p, 400).unwrap_err().to_string();
        assert!(err.contains("task_327.json") && err.contains("action_config[1]"), "{err}");
        assert!(find_episode(&p, "1").unwrap_err().to_string().contains("episode_id 1"));
    }
}
