//! The planner's per-segment pieces: the path of a motion segment (goal, min-jerk joints, one
//! lifted via-point around collisions), the other arm following its object, and the rigid
//! motions of arms and objects per output frame.

use super::*;

impl Planner<'_> {
    /// The other arm `b` at source frame `s`: follows its object rigidly once engaged (`held`:
    /// the object's motion), else replays the source; the target it follows, if any.
    pub(super) fn follow(
        &self,
        held: Option<Pose>,
        b: usize,
        j: &mut [f64; 14],
        s: usize,
        rng: &mut rand_chacha::ChaCha8Rng,
    ) -> Result<Option<Pose>, String> {
        match held {
            Some(g) => {
                let target = g * self.src_ee[s][b];
                *j = self.ik(j, s, b, &target, 2, rng).ok_or_else(|| {
                    format!("IK failed for the {} arm following its object at source frame {s}", ["left", "right"][b])
                })?;
                Ok(Some(target))
            }
            None => {
                j[7 * b..7 * b + 7].copy_from_slice(&self.src.joints[s][7 * b..7 * b + 7]);
                Ok(None)
            }
        }
    }

    /// The joints of motion segment `k` from `cur` to its goal — the pose before the arm's next
    /// skill, moved with that skill's object — min-jerk in joint space, with one lifted
    /// via-point when the straight path collides; and that goal.
    pub(super) fn motion_path(
        &self,
        k: usize,
        cur: &[f64; 14],
        full: &[Pose],
        rng: &mut rand_chacha::ChaCha8Rng,
        stats: &mut PlanStats,
    ) -> Result<(Vec<[f64; 14]>, Pose), String> {
        let src = self.src;
        let id = Pose::identity();
        let sg = &self.parsed.segments[k];
        let a = sg.arm;
        let next =
            self.parsed.segments[k + 1..].iter().position(|s| s.arm == a && s.kind == Kind::Skill).map(|p| k + 1 + p);
        let g = next.and_then(|n| self.seg.skill_object[n]).map_or(id, |i| full[i]);
        let goal = g * self.src_ee[sg.end - 1][a];
        // Seeded by the source's joints at the goal frame, so the edited motion stays on
        // the source's IK branch (a different branch swings the arm and its camera).
        let mut seed = *cur;
        seed[7 * a..7 * a + 7].copy_from_slice(&src.joints[sg.end - 1][7 * a..7 * a + 7]);
        let q_goal = self
            .ik(&seed, sg.end - 1, a, &goal, 8, rng)
            .ok_or_else(|| format!("IK failed for the goal of {}", sg.name))?;
        let n_src = sg.end - sg.start;
        let p_cur = self.robot.ee_pose(&self.values(cur, sg.start), a).translation.vector;
        let d_src =
            (self.src_ee[sg.end - 1][a].translation.vector - self.src_ee[sg.start][a].translation.vector).norm();
        let n_new = if self.cfg.generation.adjust_speed && d_src > 1e-3 {
            ((goal.translation.vector - p_cur).norm() * n_src as f64 / d_src) as usize
        } else {
            n_src
        };
        let n_new = n_new.max(1);
        let path = |from: &[f64; 14], to: &[f64; 14], n: usize| -> Vec<[f64; 14]> {
            (0..n)
                .map(|i| {
                    let s = min_jerk((i + 1) as f64 / n as f64);
                    let mut j = *from;
                    for c in 7 * a..7 * a + 7 {
                        j[c] = from[c] + (to[c] - from[c]) * s;
                    }
                    j
                })
                .collect()
        };
        let src_at = |i: usize| if n_new == 1 { sg.end - 1 } else { sg.start + i * (n_src - 1) / (n_new - 1) };
        let check = |p: &[[f64; 14]]| p.iter().enumerate().find_map(|(i, j)| self.collides(j, src_at(i)));
        let mut joints = path(cur, &q_goal, n_new);
        if let Some(why) = check(&joints) {
            // One via-point 10 cm above the straight end-effector path's midpoint.
            let mid_pose = self.robot.ee_pose(&self.values(&joints[n_new / 2], src_at(n_new / 2)), a);
            let via_target = Pose::translation(0.0, 0.0, 0.10) * mid_pose;
            let q_via = self
                .ik(&joints[n_new / 2], src_at(n_new / 2), a, &via_target, 4, rng)
                .ok_or_else(|| format!("{}: {why}, and the via-point is out of reach", sg.name))?;
            let h = (n_new / 2).max(1);
            joints = path(cur, &q_via, h);
            let last = *joints.last().expect("h ≥ 1");
            joints.extend(path(&last, &q_goal, n_new.saturating_sub(h).max(1)));
            joints.truncate(n_new.max(2));
            if let Some(why2) = check(&joints) {
                return Err(format!("{}: {why2} (also via a lifted point)", sg.name));
            }
            stats.via_points += 1;
        }
        Ok((joints, goal))
    }

    /// Per frame, the rigid motions from the source: each arm's (from FK of the planned joints)
    /// and each object's (carried by its arm between grasp and release, else its layout
    /// transform); returns the (mm, degrees) errors of the frames with end-effector targets.
    pub(super) fn rigid_motions(&self, frames: &mut [OutFrame], full: &[Pose]) -> Vec<(f64, f64)> {
        let boxes = &self.seg.objects;
        let mut errs = vec![];
        let mut release_t: Vec<Option<Pose>> = vec![None; boxes.len()];
        for f in frames.iter_mut() {
            let q = self.values(&f.joints, f.src);
            let ee = [self.robot.ee_pose(&q, 0), self.robot.ee_pose(&q, 1)];
            f.arm_t = std::array::from_fn(|a| ee[a] * self.src_ee[f.src][a].inverse());
            for (a, t) in f.ee_target.iter().enumerate() {
                if let Some(t) = t {
                    errs.push((
                        (ee[a].translation.vector - t.translation.vector).norm() * 1e3,
                        (ee[a].rotation.inverse() * t.rotation).angle().to_degrees(),
                    ));
                }
            }
            if f.stage == "prepare" {
                continue;
            }
            f.object_t = (0..boxes.len())
                .map(|i| match self.carry[i] {
                    Some(c) if f.src >= c.release => *release_t[i].get_or_insert(f.arm_t[c.arm]),
                    Some(c) if f.src >= c.grasp => f.arm_t[c.arm],
                    _ => full[i],
                })
                .collect();
        }
        errs
    }
}
