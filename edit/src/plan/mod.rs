//! The edited trajectory, frame by frame: the prepare stage (objects slide to their new place,
//! robot frozen at frame 0), motion segments (IK at the transformed goal, joint-space path with
//! minimum-jerk timing, checked against the table and the other arm with link capsules, one
//! lifted via-point tried before giving up, retimed to keep the source's end-effector speed),
//! and skill segments (the source's end-effector poses moved rigidly with their object, IK per
//! frame from the previous solution). An arm that has worked on an object follows it rigidly
//! while the other arm moves; an arm that has not replays its source joints.
//!
//! Deviation: cuRobo's MotionGen (GPU, no obstacles in the released setup) is replaced by IK +
//! joint interpolation with honest collision checks; a failed plan fails the candidate.

use crate::collision::{Capsule, capsule_of, seg_dist};
use crate::config::EditConfig;
use crate::layout::Layout;
use crate::robot::RobotModel;
use crate::segment::SceneSeg;
use crate::segments::{Kind, Parsed, gripper_events};
use crate::source::SourceDemo;
use data::geom::Pose;
use data::robot::ik::{IkOptions, solve};
use nalgebra::Point3;
use rand::SeedableRng;
use serde::Serialize;

mod motion;

#[derive(Clone, Debug)]
pub struct OutFrame {
    pub src: usize,
    pub stage: String,
    pub joints: [f64; 14],
    /// Per arm: the rigid motion of its gripper points and wrist camera (world).
    pub arm_t: [Pose; 2],
    /// Per object: the rigid motion of its points (world).
    pub object_t: Vec<Pose>,
    /// IK targets of this frame, where there is one.
    pub ee_target: [Option<Pose>; 2],
}

#[derive(Debug, Clone, Serialize, Default)]
pub struct PlanStats {
    /// End-effector error against the plan's targets over all IK frames (mm, degrees).
    pub ee_pos_mm_mean: f64,
    pub ee_pos_mm_max: f64,
    pub ee_rot_deg_max: f64,
    pub ik_frames: usize,
    pub via_points: usize,
}

pub struct Plan {
    pub frames: Vec<OutFrame>,
    /// Start of every stage in the output timeline.
    pub stage_starts: Vec<(String, usize)>,
    pub stats: PlanStats,
}

/// When an object is in a gripper, in source frames: carried by `arm` in [grasp, release).
#[derive(Clone, Copy, Debug, Serialize)]
pub struct Carry {
    pub arm: usize,
    pub grasp: usize,
    pub release: usize,
}

/// Carry intervals from the skill segments' objects and the grippers' close/open events.
pub fn carries(src: &SourceDemo, parsed: &Parsed, seg: &SceneSeg) -> Vec<Option<Carry>> {
    let mut out: Vec<Option<Carry>> = vec![None; seg.objects.len()];
    for (k, s) in parsed.segments.iter().enumerate() {
        let Some(i) = seg.skill_object[k] else { continue };
        if out[i].is_some() {
            continue;
        }
        let ev = gripper_events(&src.gripper, s.arm);
        if let Some(&(g, _)) = ev.iter().find(|(t, closed)| *closed && *t >= s.start && *t < s.end) {
            let r = ev.iter().find(|(t, closed)| !*closed && *t > g).map_or(src.n, |e| e.0);
            out[i] = Some(Carry { arm: s.arm, grasp: g, release: r });
        }
    }
    out
}

pub struct Planner<'a> {
    pub robot: &'a RobotModel,
    pub src: &'a SourceDemo,
    pub seg: &'a SceneSeg,
    pub parsed: &'a Parsed,
    pub cfg: &'a EditConfig,
    pub carry: Vec<Option<Carry>>,
    /// Per arm: capsules of its arm and gripper links.
    capsules: [Vec<(String, Capsule, bool)>; 2],
    src_ee: Vec<[Pose; 2]>,
}

impl<'a> Planner<'a> {
    pub fn new(
        robot: &'a RobotModel,
        src: &'a SourceDemo,
        seg: &'a SceneSeg,
        parsed: &'a Parsed,
        cfg: &'a EditConfig,
    ) -> Self {
        let capsules = std::array::from_fn(|a| {
            let arm = &robot.arms[a];
            arm.arm_links
                .iter()
                .map(|l| (l, false))
                .chain(arm.gripper_links.iter().map(|l| (l, true)))
                .filter_map(|(l, g)| robot.link_tris.get(l).and_then(|t| capsule_of(t)).map(|c| (l.clone(), c, g)))
                .collect()
        });
        let src_ee = (0..src.n)
            .map(|t| {
                let q = robot.values(&src.joints[t], src.head, src.waist, src.gripper[t]);
                [robot.ee_pose(&q, 0), robot.ee_pose(&q, 1)]
            })
            .collect();
        Planner { robot, src, seg, parsed, cfg, carry: carries(src, parsed, seg), capsules, src_ee }
    }

    pub fn source_ee(&self, t: usize, a: usize) -> Pose {
        self.src_ee[t][a]
    }

    fn values(&self, j: &[f64; 14], t: usize) -> data::robot::JointValues {
        self.robot.values(j, self.src.head, self.src.waist, self.src.gripper[t])
    }

    /// IK for arm `a` to `target` (world), seeded from `joints`; None when it misses by > 5 mm / 3°.
    pub fn ik(
        &self,
        joints: &[f64; 14],
        t: usize,
        a: usize,
        target: &Pose,
        restarts: usize,
        rng: &mut rand_chacha::ChaCha8Rng,
    ) -> Option<[f64; 14]> {
        let names: Vec<&str> = self.robot.arms[a].joints.iter().map(|s| s.as_str()).collect();
        let opt = IkOptions { restarts, max_iters: 100, ..IkOptions::default() };
        let sol = solve(
            &self.robot.robot,
            &names,
            &self.robot.arms[a].ee_link,
            &Pose::identity(),
            target,
            &self.values(joints, t),
            &opt,
            rng,
        );
        if sol.pos_err > 5e-3 || sol.rot_err > 3f64.to_radians() {
            return None;
        }
        let mut out = *joints;
        out[7 * a..7 * a + 7].copy_from_slice(&self.robot.arm_q(&sol.q, a));
        Some(out)
    }

    /// Contacts at joints `j`: arm links with the table (over it), grippers sinking > 1 cm into
    /// it, the two arms with each other.
    fn contacts(&self, j: &[f64; 14], t: usize) -> Vec<String> {
        let fk = self.robot.robot.fk(&self.values(j, t));
        let pl = &self.seg.plane;
        let txy = self.seg.table_xy;
        let world: [Vec<(String, Point3<f64>, Point3<f64>, f64, bool)>; 2] = std::array::from_fn(|a| {
            self.capsules[a]
                .iter()
                .filter_map(|(l, c, g)| fk.get(l).map(|p| (l.clone(), p * c.a, p * c.b, c.r, *g)))
                .collect()
        });
        let mut out = vec![];
        for caps in &world {
            for (l, a, b, r, g) in caps {
                for p in [a, b] {
                    let over = p.x > txy[0] && p.x < txy[1] && p.y > txy[2] && p.y < txy[3];
                    let h = pl.signed_distance(&[p.x as f32, p.y as f32, p.z as f32]);
                    if over && ((!g && h < *r) || (*g && h < -0.01)) {
                        out.push(format!("{l} touches the table"));
                        break;
                    }
                }
            }
        }
        for (l1, a1, b1, r1, _) in &world[0] {
            for (l2, a2, b2, r2, _) in &world[1] {
                if seg_dist(a1, b1, a2, b2) < r1 + r2 {
                    out.push(format!("{l1} hits {l2}"));
                }
            }
        }
        out
    }

    /// A contact at joints `j` that the source does not have at source frame `t` (contacts the
    /// demonstration itself makes, e.g. a resting idle gripper, are the scene's, not the plan's).
    pub fn collides(&self, j: &[f64; 14], t: usize) -> Option<String> {
        let new = self.contacts(j, t);
        if new.is_empty() {
            return None;
        }
        let old = self.contacts(&self.src.joints[t], t);
        new.into_iter().find(|c| !old.contains(c))
    }

    /// Plan one candidate layout. `Err` says why it failed.
    pub fn plan(&self, layout: &Layout, seed: u64) -> Result<Plan, String> {
        let src = self.src;
        let boxes = &self.seg.objects;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let full: Vec<Pose> = (0..boxes.len()).map(|i| layout.transform(boxes, i, 1.0)).collect();
        let mut frames: Vec<OutFrame> = vec![];
        let mut stage_starts = vec![];
        let mut stats = PlanStats::default();
        let prepare = if self.cfg.options.smooth_relocation { self.parsed.prepare } else { 0 };
        let id = Pose::identity();
        if prepare > 0 {
            stage_starts.push(("prepare".to_string(), 0));
        }
        frames.extend((0..prepare).map(|j| OutFrame {
            src: 0,
            stage: "prepare".into(),
            joints: src.joints[0],
            arm_t: [id; 2],
            object_t: (0..boxes.len()).map(|i| layout.transform(boxes, i, j as f64 / prepare as f64)).collect(),
            ee_target: [None; 2],
        }));
        let mut cur = src.joints[0];
        let mut engaged: [Option<Pose>; 2] = [None; 2];
        let first = self.parsed.segments.first().map_or(src.n, |s| s.start);
        let emit =
            |frames: &mut Vec<OutFrame>, s: usize, stage: &str, joints: [f64; 14], targets: [Option<Pose>; 2]| {
                frames.push(OutFrame {
                    src: s,
                    stage: stage.into(),
                    joints,
                    arm_t: [id; 2],
                    object_t: vec![],
                    ee_target: targets,
                });
            };
        if first > 0 {
            stage_starts.push(("copy".into(), frames.len()));
        }
        for s in 0..first {
            cur = src.joints[s];
            emit(&mut frames, s, "copy", cur, [None; 2]);
        }
        for (k, sg) in self.parsed.segments.iter().enumerate() {
            stage_starts.push((sg.name.clone(), frames.len()));
            let a = sg.arm;
            let b = 1 - a;
            let follow =
                |j: &mut [f64; 14], s: usize, rng: &mut rand_chacha::ChaCha8Rng| self.follow(engaged[b], b, j, s, rng);
            match sg.kind {
                Kind::Copy => {
                    for s in sg.start..sg.end {
                        cur = src.joints[s];
                        emit(&mut frames, s, &sg.name, cur, [None; 2]);
                    }
                }
                Kind::Motion => {
                    let (joints, goal) = self.motion_path(k, &cur, &full, &mut rng, &mut stats)?;
                    let n_src = sg.end - sg.start;
                    let nj = joints.len();
                    for (i, mut j) in joints.into_iter().enumerate() {
                        let s = if nj == 1 { sg.end - 1 } else { sg.start + i * (n_src - 1) / (nj - 1) };
                        let tb = follow(&mut j, s, &mut rng)?;
                        let mut t = [None; 2];
                        t[b] = tb;
                        if i + 1 == nj {
                            t[a] = Some(goal);
                        }
                        cur = j;
                        emit(&mut frames, s, &sg.name, j, t);
                    }
                }
                Kind::Skill => {
                    let g = self.seg.skill_object[k].map_or(id, |i| full[i]);
                    for s in sg.start..sg.end {
                        let target = g * self.src_ee[s][a];
                        let mut j = self
                            .ik(&cur, s, a, &target, 2, &mut rng)
                            .ok_or_else(|| format!("IK failed in {} at source frame {s}", sg.name))?;
                        let tb = follow(&mut j, s, &mut rng)?;
                        let mut t = [None; 2];
                        t[a] = Some(target);
                        t[b] = tb;
                        cur = j;
                        emit(&mut frames, s, &sg.name, j, t);
                    }
                    engaged[a] = Some(g);
                }
            }
        }
        let errs = self.rigid_motions(&mut frames, &full);
        stats.ik_frames = errs.len();
        if !errs.is_empty() {
            stats.ee_pos_mm_mean = errs.iter().map(|e| e.0).sum::<f64>() / errs.len() as f64;
            stats.ee_pos_mm_max = errs.iter().map(|e| e.0).fold(0.0, f64::max);
            stats.ee_rot_deg_max = errs.iter().map(|e| e.1).fold(0.0, f64::max);
        }
        Ok(Plan { frames, stage_starts, stats })
    }

    /// Source pose of object `i`'s points at source frame `s`, relative to frame 0.
    pub fn object_source_motion(&self, i: usize, s: usize) -> Pose {
        match self.carry[i] {
            Some(c) if s >= c.grasp => {
                let e = s.min(c.release);
                self.src_ee[e][c.arm] * self.src_ee[c.grasp][c.arm].inverse()
            }
            _ => Pose::identity(),
        }
    }

    /// The IK reachability test of layout sampling: the moved pose at the start and the end of
    /// every skill segment.
    pub fn reachable(&self, layout: &Layout, seed: u64) -> bool {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let boxes = &self.seg.objects;
        for (k, s) in self.parsed.segments.iter().enumerate() {
            let Some(i) = self.seg.skill_object[k] else { continue };
            let g = layout.transform(boxes, i, 1.0);
            for f in [s.start.saturating_sub(1), s.end - 1] {
                if self.ik(&self.src.joints[f], f, s.arm, &(g * self.src_ee[f][s.arm]), 4, &mut rng).is_none() {
                    return false;
                }
            }
        }
        true
    }
}

fn min_jerk(t: f64) -> f64 {
    let t = t.clamp(0.0, 1.0);
    t * t * t * (10.0 - 15.0 * t + 6.0 * t * t)
}
