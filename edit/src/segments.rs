//! Motion/skill segments of the source demo.
//!
//! Manual (`parsing_frames`, the released semantics): keys are *start frames* in the source and a
//! segment ends where the next starts; `prepare` is a count of frames prepended (smooth object
//! relocation), not a source index; `end` closes the last segment. Keys: `motion-k`, `skill-k`
//! (the moving arm of a single-arm task), `left-…`/`right-…` (dual-arm tasks), `…-dual`
//! (accepted: the other arm follows whenever it has engaged) and `copy` (replayed unchanged).
//! An unprefixed key of a dual-arm task belongs to the arm of the segment before it.
//!
//! From `task_info` (`parse_task_info`): the recorded action segments split at the gripper event
//! inside each.
//!
//! Automatic: from each moving arm's gripper signal, a skill starts `pre` frames before every
//! close and every open of the gripper and the next motion `post` frames after it; the last
//! skill runs to the end.

use crate::{EditError, Result};
use serde::Serialize;
use std::collections::BTreeMap;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Kind {
    Motion,
    Skill,
    Copy,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Segment {
    pub name: String,
    /// 0 left, 1 right.
    pub arm: usize,
    pub kind: Kind,
    /// Source frames [start, end).
    pub start: usize,
    pub end: usize,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Parsed {
    pub prepare: usize,
    pub segments: Vec<Segment>,
}

/// Parse `parsing_frames` for a source of `n` frames. `moving` are the arms that move.
pub fn parse_manual(frames: &BTreeMap<String, usize>, moving: &[usize], n: usize) -> Result<Parsed> {
    let bad = |m: String| EditError::Config(format!("parsing_frames: {m}"));
    let prepare = frames.get("prepare").copied().unwrap_or(30);
    let end = frames.get("end").copied().ok_or_else(|| bad("missing `end`".into()))?;
    let end = (end + 1).min(n);
    let mut keys: Vec<(usize, &String)> =
        frames.iter().filter(|(k, _)| *k != "prepare" && *k != "end").map(|(k, v)| (*v, k)).collect();
    keys.sort();
    if keys.is_empty() {
        return Err(bad("no segments".into()));
    }
    let mut out: Vec<Segment> = vec![];
    for (i, (start, key)) in keys.iter().enumerate() {
        let seg_end = keys.get(i + 1).map_or(end, |k| k.0);
        if seg_end <= *start {
            return Err(bad(format!("`{key}` starts at {start}, not before the next segment or `end` ({seg_end})")));
        }
        if *start >= n {
            return Err(bad(format!("`{key}` starts at {start}, past the source's {n} frames")));
        }
        let (arm, rest) = if let Some(r) = key.strip_prefix("left-") {
            (Some(0), r)
        } else if let Some(r) = key.strip_prefix("right-") {
            (Some(1), r)
        } else {
            (None, key.as_str())
        };
        let rest = rest.strip_suffix("-dual").unwrap_or(rest);
        let kind = if rest.starts_with("motion") {
            Kind::Motion
        } else if rest.starts_with("skill") {
            Kind::Skill
        } else if rest == "copy" {
            Kind::Copy
        } else {
            return Err(bad(format!(
                "unknown key `{key}` (prepare, motion-k, skill-k, left-/right- prefixes, -dual, copy, end)"
            )));
        };
        let arm = match arm {
            Some(a) => a,
            None if moving.len() == 1 => moving[0],
            None => out
                .last()
                .map(|s| s.arm)
                .ok_or_else(|| bad(format!("`{key}` has no arm prefix in a dual-arm task and no segment before it")))?,
        };
        if !moving.contains(&arm) && kind != Kind::Copy {
            return Err(bad(format!("`{key}` moves the {} arm, which is in fixed_arms", ["left", "right"][arm])));
        }
        out.push(Segment { name: key.to_string(), arm, kind, start: *start, end: seg_end });
    }
    Ok(Parsed { prepare, segments: out })
}

/// Frames where arm `a`'s gripper closes (rising through half of its range) and opens.
pub fn gripper_events(gripper: &[[f64; 2]], a: usize) -> Vec<(usize, bool)> {
    let (lo, hi) = gripper.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), g| (l.min(g[a]), h.max(g[a])));
    if hi - lo < 1e-6 {
        return vec![];
    }
    let mid = 0.5 * (lo + hi);
    let mut out = vec![];
    let mut closed = gripper[0][a] > mid;
    for (t, g) in gripper.iter().enumerate() {
        let c = g[a] > mid;
        if c != closed {
            out.push((t, c));
            closed = c;
        }
    }
    out
}

/// Automatic parsing from the gripper signals of the moving arms.
pub fn parse_auto(gripper: &[[f64; 2]], moving: &[usize], prepare: usize, pre: usize, post: usize) -> Result<Parsed> {
    let n = gripper.len();
    let mut marks: Vec<(usize, usize, Kind)> = vec![];
    for &a in moving {
        let mut t = 0;
        let events = gripper_events(gripper, a);
        // An arm whose gripper never acts has no segments (it replays the source).
        if !events.is_empty() {
            marks.push((0, a, Kind::Motion));
        }
        for (f, _) in events {
            let s = f.saturating_sub(pre).max(t + 1);
            marks.push((s, a, Kind::Skill));
            t = (f + post).min(n - 1);
            if t > s {
                marks.push((t, a, Kind::Motion));
            }
        }
    }
    if marks.iter().all(|m| m.2 != Kind::Skill) {
        return Err(EditError::Failed(
            "automatic parsing: no gripper closes or opens in the source; give parsing_frames".into(),
        ));
    }
    marks.sort_by_key(|m| (m.0, m.1));
    marks.dedup_by_key(|m| m.0);
    // After an arm's last release its skill runs to the end (moving rigidly with what it placed),
    // as in the released configs, instead of a motion back to the source's pose.
    for &a in moving {
        if let Some(last) = marks.iter().rposition(|m| m.1 == a)
            && marks[last].2 == Kind::Motion
            && marks[..last].iter().any(|m| m.1 == a && m.2 == Kind::Skill)
        {
            marks.remove(last);
        }
    }
    let mut segments = vec![];
    let mut count: BTreeMap<(usize, Kind), usize> = BTreeMap::new();
    for (i, &(s, a, k)) in marks.iter().enumerate() {
        let e = marks.get(i + 1).map_or(n, |m| m.0);
        let c = count.entry((a, k)).or_insert(0);
        *c += 1;
        let kind = if k == Kind::Motion { "motion" } else { "skill" };
        let name =
            if moving.len() == 1 { format!("{kind}-{c}") } else { format!("{}-{kind}-{c}", ["left", "right"][a]) };
        segments.push(Segment { name, arm: a, kind: k, start: s, end: e });
    }
    Ok(Parsed { prepare, segments })
}

/// Parsing from AgiBot `task_info` action segments: within each action segment of a moving
/// arm, the motion runs until `pre` frames before the gripper's close/open inside it and the
/// skill from there to the segment's end (an action segment without a gripper event is a skill).
pub fn parse_task_info(
    actions: &[data::task_info::ActionSegment],
    gripper: &[[f64; 2]],
    moving: &[usize],
    prepare: usize,
    pre: usize,
) -> Result<Parsed> {
    let n = gripper.len();
    if actions.is_empty() {
        return Err(EditError::Failed("task_info has no action segments; give parsing_frames".into()));
    }
    let events: Vec<(usize, usize)> =
        moving.iter().flat_map(|&a| gripper_events(gripper, a).into_iter().map(move |(t, _)| (t, a))).collect();
    let mut segments = vec![];
    let mut count = [[0usize; 2]; 2];
    for act in actions {
        let (s, e) = (act.start_frame.min(n), act.end_frame.min(n));
        if e <= s {
            continue;
        }
        let ev = events.iter().find(|(t, _)| *t >= s && *t < e).copied();
        let arm = ev.map_or(*moving.first().unwrap_or(&1), |x| x.1);
        let name = |kind: Kind, c: usize| {
            let k = if kind == Kind::Motion { "motion" } else { "skill" };
            if moving.len() == 1 { format!("{k}-{c}") } else { format!("{}-{k}-{c}", ["left", "right"][arm]) }
        };
        let split = ev.map_or(s, |(t, _)| t.saturating_sub(pre).max(s));
        if split > s {
            count[arm][0] += 1;
            segments.push(Segment {
                name: name(Kind::Motion, count[arm][0]),
                arm,
                kind: Kind::Motion,
                start: s,
                end: split,
            });
        }
        count[arm][1] += 1;
        segments.push(Segment { name: name(Kind::Skill, count[arm][1]), arm, kind: Kind::Skill, start: split, end: e });
    }
    if let Some(last) = segments.last_mut() {
        last.end = n;
    }
    Ok(Parsed { prepare, segments })
}

impl Ord for Kind {
    fn cmp(&self, o: &Self) -> std::cmp::Ordering {
        (*self as u8).cmp(&(*o as u8))
    }
}
impl PartialOrd for Kind {
    fn partial_cmp(&self, o: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(o))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frames(v: &[(&str, usize)]) -> BTreeMap<String, usize> {
        v.iter().map(|(k, x)| (k.to_string(), *x)).collect()
    }

    #[test]
    fn released_mug_to_basket_parsing() {
        let f = frames(&[
            ("prepare", 30),
            ("motion-1", 0),
            ("skill-1", 90),
            ("motion-2", 240),
            ("skill-2", 270),
            ("end", 480),
        ]);
        let p = parse_manual(&f, &[1], 481).unwrap();
        assert_eq!(p.prepare, 30);
        let s: Vec<(usize, Kind, usize, usize)> = p.segments.iter().map(|s| (s.arm, s.kind, s.start, s.end)).collect();
        assert_eq!(
            s,
            vec![
                (1, Kind::Motion, 0, 90),
                (1, Kind::Skill, 90, 240),
                (1, Kind::Motion, 240, 270),
                (1, Kind::Skill, 270, 481)
            ]
        );
        // Dual-arm keys and the unprefixed one after them (scan_barcode).
        let f = frames(&[
            ("prepare", 30),
            ("left-motion-1", 20),
            ("left-skill-1", 70),
            ("right-motion-1", 310),
            ("skill-2", 600),
            ("end", 709),
        ]);
        let p = parse_manual(&f, &[0, 1], 710).unwrap();
        assert_eq!(p.segments.last().unwrap().arm, 1);
        assert_eq!(p.segments[0].arm, 0);
        // Errors name the key.
        let e = parse_manual(&frames(&[("motion-1", 0), ("grasp", 5), ("end", 9)]), &[1], 10).unwrap_err().to_string();
        assert!(e.contains("grasp"), "{e}");
        let e = parse_manual(&frames(&[("motion-1", 0), ("right-skill-1", 5), ("end", 9)]), &[0], 10)
            .map(|_| ())
            .unwrap_err()
            .to_string();
        assert!(e.contains("fixed_arms") && e.contains("right-skill-1"), "{e}");
    }

    #[test]
    fn automatic_parsing_follows_the_gripper() {
        let mut g = vec![[0.0, 0.0]; 200];
        for (t, x) in g.iter_mut().enumerate() {
            x[1] = if (80..150).contains(&t) { 120.0 } else { 0.0 };
        }
        assert_eq!(gripper_events(&g, 1), vec![(80, true), (150, false)]);
        let p = parse_auto(&g, &[1], 30, 20, 10).unwrap();
        let s: Vec<(Kind, usize, usize)> = p.segments.iter().map(|s| (s.kind, s.start, s.end)).collect();
        assert_eq!(
            s,
            vec![(Kind::Motion, 0, 60), (Kind::Skill, 60, 90), (Kind::Motion, 90, 130), (Kind::Skill, 130, 200)]
        );
        assert!(parse_auto(&[[0.0; 2]; 10], &[1], 30, 5, 5).is_err());
        // Both arms allowed to move, only the right one acts: the left gets no segments.
        let both = parse_auto(&g, &[0, 1], 30, 20, 10).unwrap();
        assert!(both.segments.iter().all(|s| s.arm == 1) && both.segments[0].name == "right-motion-1");
        // From task_info: Pick [0, 120), Place [120, 200).
        let seg = |a, b, s: &str| data::task_info::ActionSegment {
            start_frame: a,
            end_frame: b,
            action_text: String::new(),
            skill: s.into(),
        };
        let p = parse_task_info(&[seg(0, 120, "Pick"), seg(120, 200, "Place")], &g, &[1], 30, 20).unwrap();
        let s: Vec<(Kind, usize, usize)> = p.segments.iter().map(|s| (s.kind, s.start, s.end)).collect();
        assert_eq!(
            s,
            vec![(Kind::Motion, 0, 60), (Kind::Skill, 60, 120), (Kind::Motion, 120, 130), (Kind::Skill, 130, 200)]
        );
    }
}
