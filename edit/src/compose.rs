//! One edited frame: the source frame's points split into static scene, objects (by their boxes,
//! wherever the source has them at that frame) and grippers (rendered gripper links, or inside a
//! relaxed box around each gripper), the source arm removed (URDF-rendered link masks), every
//! part moved rigidly, then splatted into the new cameras (head static, wrists moved with their
//! arm) over the completed background, holes repaired, and the arm links re-rendered at the new
//! joints with a z-test (or pasted over, as released).
//!
//! Moved points are splatted as surfels covering their source pixel's footprint (up to 5×5 px),
//! so an object seen from nearer than in the source does not tear into see-through dots.
//!
//! A pixel belongs to a robot part when the part, rendered from the URDF at the source joints,
//! covers it (mask dilated by 2 px) and the measured depth is within `ROBOT_TOL` of the rendered
//! surface: what is in front of the arm (a held object) or behind it (the table at its rim) stays.
//!
//! Deviations: points that belong to nothing segmented stay static (the released code moves the
//! whole remainder with the moving gripper); the gripper links are re-rendered like the arm
//! (`options.render_gripper`, default) instead of moving the gripper's points, which thin out or
//! tear when the gripper ends up nearer a camera than in the source.

/// Depth tolerance (m) between a measured pixel and the rendered robot surface.
pub const ROBOT_TOL: f32 = 0.04;

use crate::background::{Background, plane_complete};
use crate::cloud::{Affine32, PosedBox, RobotParts, Unprojector, min_filter, part_depth, render_robot};
use crate::config::{Background as BgMode, EditConfig, Fill};
use crate::depthops::{Projector, drop_flying, fill_median, fill_released, repair_see_through, splat, splat_sized};
use crate::plan::{OutFrame, Planner};
use crate::raster;
use crate::robot::RobotModel;
use crate::segment::SceneSeg;
use crate::source::SourceDemo;
use data::geom::Pose;

pub struct Composer<'a> {
    pub src: &'a SourceDemo,
    pub robot: &'a RobotModel,
    pub seg: &'a SceneSeg,
    pub planner: &'a Planner<'a>,
    pub bg: Option<&'a Background>,
    pub cfg: &'a EditConfig,
    parts: RobotParts,
    /// Per arm: the gripper's box in the IK link frame, relaxed.
    grip_box: [([f64; 3], [f64; 3]); 2],
    arm_links: Vec<String>,
}

pub struct Composed {
    pub depth: [Vec<f32>; 3],
    pub c2w: [Pose; 3],
    /// Pixels where the re-rendered arm is visible.
    pub arm_mask: [Vec<bool>; 3],
}

/// One source frame's points, sorted for composition (`Composer::lift`).
struct Lifted {
    /// Per source view, points that stay where they are.
    stat: [Vec<[f32; 3]>; 3],
    /// Points moved with an object or a gripper, and the world size of each one's source pixel.
    moved: Vec<[f32; 3]>,
    sizes: Vec<f32>,
}

impl<'a> Composer<'a> {
    pub fn new(
        src: &'a SourceDemo,
        robot: &'a RobotModel,
        seg: &'a SceneSeg,
        planner: &'a Planner<'a>,
        bg: Option<&'a Background>,
        cfg: &'a EditConfig,
    ) -> Self {
        let q0 = robot.values(&src.joints[0], src.head, src.waist, [0.0; 2]);
        let fk = robot.robot.fk(&q0);
        let grip_box = std::array::from_fn(|a| {
            let inv = robot.ee_pose(&q0, a).inverse();
            let mut mn = [f64::INFINITY; 3];
            let mut mx = [f64::NEG_INFINITY; 3];
            for l in &robot.arms[a].gripper_links {
                let (Some(p), Some(tris)) = (fk.get(l), robot.link_tris.get(l)) else { continue };
                for t in tris {
                    for v in t {
                        let e = inv * (p * v);
                        for k in 0..3 {
                            mn[k] = mn[k].min(e[k]);
                            mx[k] = mx[k].max(e[k]);
                        }
                    }
                }
            }
            let r = cfg.relax_thresholds.ee;
            (std::array::from_fn(|k| mn[k] - r[k]), std::array::from_fn(|k| mx[k] + r[k]))
        });
        let arm_links = robot
            .arms
            .iter()
            .flat_map(|a| {
                a.arm_links.iter().chain(a.gripper_links.iter().filter(|_| cfg.options.render_gripper)).cloned()
            })
            .collect();
        Composer { src, robot, seg, planner, bg, cfg, parts: RobotParts::new(robot), grip_box, arm_links }
    }

    /// The cameras of an output frame: head as in the source, wrists moved with their arm.
    pub fn cameras(&self, f: &OutFrame) -> [Pose; 3] {
        let c = &self.src.c2w[f.src];
        [c[0], f.arm_t[0] * c[1], f.arm_t[1] * c[2]]
    }

    pub fn frame(&self, f: &OutFrame) -> Composed {
        let lifted = self.lift(f);
        self.render(f, &lifted)
    }

    /// The source frame's depth of every view as world points, sorted by where they go: static
    /// (per view), or moved with an object or a gripper (with each point's footprint); points
    /// on the robot are dropped when it is re-rendered.
    fn lift(&self, f: &OutFrame) -> Lifted {
        let (src, opts) = (self.src, &self.cfg.options);
        let (w, h) = (src.width, src.height);
        let s = f.src;
        let q_src = self.robot.values(&src.joints[s], src.head, src.waist, src.gripper[s]);
        let grip_boxes: [PosedBox; 2] = std::array::from_fn(|a| {
            PosedBox::new(&self.planner.source_ee(s, a), self.grip_box[a].0, self.grip_box[a].1)
        });
        let obj_boxes: Vec<PosedBox> = self
            .seg
            .objects
            .iter()
            .enumerate()
            .map(|(i, b)| PosedBox::new(&self.planner.object_source_motion(i, s), b.min, b.max))
            .collect();
        let obj_t: Vec<Affine32> = f.object_t.iter().map(Affine32::new).collect();
        let arm_t: [Affine32; 2] = f.arm_t.map(|t| Affine32::new(&t));
        // Sized for the worst case: growing vectors of this size copy megabytes per frame.
        let mut stat: [Vec<[f32; 3]>; 3] = std::array::from_fn(|_| Vec::with_capacity(w * h));
        let mut moved: Vec<[f32; 3]> = Vec::with_capacity(3 * w * h);
        // World size of each moved point's source pixel (its footprint), for surfel splatting.
        let mut sizes: Vec<f32> = Vec::with_capacity(3 * w * h);
        for c in 0..3 {
            let rob = render_robot(self.robot, &self.parts, &q_src, &src.intrinsics[c], &src.c2w[s][c]);
            let render_grip = opts.render_gripper && opts.pose_correction;
            // Surfaces removed (re-rendered later) and gripper surfaces whose points move.
            let removed = min_filter(
                &part_depth(&rob, |i| self.parts.is_arm(i) || (render_grip && self.parts.is_gripper(i).is_some())),
                w,
                h,
                2,
            );
            // Gripper surfaces whose points move (only when the gripper is not re-rendered).
            let grip_d: Option<[Vec<f32>; 2]> = (!render_grip).then(|| {
                std::array::from_fn(|a| min_filter(&part_depth(&rob, |i| self.parts.is_gripper(i) == Some(a)), w, h, 2))
            });
            let mut d = src.depth[s][c].clone();
            if opts.depth_filter {
                drop_flying(&mut d, w, h, 0.03);
            }
            let un = Unprojector::new(&src.intrinsics[c], &src.c2w[s][c]);
            let inv_f = 1.0 / src.intrinsics[c].fx.min(src.intrinsics[c].fy) as f32;
            for (y, row) in d.chunks_exact(w).enumerate() {
                for (x, &z) in row.iter().enumerate() {
                    let i = y * w + x;
                    if z <= 0.0 {
                        continue;
                    }
                    if opts.pose_correction && (z - removed[i]).abs() < ROBOT_TOL {
                        continue;
                    }
                    let p = un.at_xy(x, y, z);
                    if let Some(a) = grip_d.as_ref().and_then(|g| (0..2).find(|&a| (z - g[a][i]).abs() < ROBOT_TOL)) {
                        moved.push(arm_t[a].apply(&p));
                        sizes.push(z * inv_f);
                        continue;
                    }
                    if let Some(o) = obj_boxes.iter().position(|b| b.contains(&p)) {
                        moved.push(obj_t[o].apply(&p));
                        sizes.push(z * inv_f);
                        continue;
                    }
                    // Near a gripper (an in-hand object, the pads): moves with it.
                    match (0..2).find(|&a| grip_boxes[a].contains(&p)) {
                        Some(a) => {
                            moved.push(arm_t[a].apply(&p));
                            sizes.push(z * inv_f);
                        }
                        None => stat[c].push(p),
                    }
                }
            }
        }
        Lifted { stat, moved, sizes }
    }

    /// Depth of the three output views from the lifted points: background (completed, filled),
    /// the moved points as surfels over it, and the re-rendered arm.
    fn render(&self, f: &OutFrame, Lifted { stat, moved, sizes }: &Lifted) -> Composed {
        let (src, opts) = (self.src, &self.cfg.options);
        let (w, h) = (src.width, src.height);
        let s = f.src;
        let cams = self.cameras(f);
        let q_new = self.robot.values(&f.joints, src.head, src.waist, src.gripper[s]);
        let arm_tris = if opts.pose_correction { self.robot.posed_triangles(&q_new, &self.arm_links) } else { vec![] };
        let mut depth: [Vec<f32>; 3] = Default::default();
        let mut arm_mask: [Vec<bool>; 3] = Default::default();
        for c in 0..3 {
            let k = &src.intrinsics[c];
            let cam = Projector::new(k, &cams[c]);
            let mut bg = match (opts.background, self.bg) {
                (BgMode::Complete | BgMode::External, Some(b)) if c == 0 => b.head.clone(),
                (BgMode::Complete | BgMode::External, Some(b)) => {
                    let mut v = vec![f32::INFINITY; w * h];
                    b.splat_into(&mut v, &cam);
                    v
                }
                _ => vec![f32::INFINITY; w * h],
            };
            // With the completed background, the static head camera needs no static points (its
            // background image holds the static scene); the wrist cameras take every view's.
            let complete = opts.background != BgMode::None && self.bg.is_some();
            if !(complete && c == 0) {
                for pts in stat {
                    splat(&mut bg, &cam, pts);
                }
            }
            let mut fg = vec![f32::INFINITY; w * h];
            // Moved points land where no source camera looked from: each covers its footprint.
            splat_sized(&mut fg, &cam, moved, sizes);
            // Background completion ends with the table plane; then the fill rule.
            if opts.background != BgMode::None {
                plane_complete(&mut bg, k, &cams[c], &self.seg.plane, self.seg.table_xy);
            }
            match opts.fill {
                Fill::Released => fill_released(&mut bg, w, h),
                Fill::EdgeAware => {
                    fill_median(&mut bg, w, h, 16);
                    repair_see_through(&mut fg, &bg, w, h, 2);
                }
            }
            for i in 0..w * h {
                bg[i] = bg[i].min(fg[i]);
            }
            let mut mask = vec![false; w * h];
            if !arm_tris.is_empty() {
                let r = raster::render(&arm_tris, k, &cams[c]);
                for i in 0..w * h {
                    if r.covered(i) && (opts.arm_overwrite || r.depth[i] <= bg[i]) {
                        bg[i] = r.depth[i];
                        mask[i] = true;
                    }
                }
            }
            depth[c] = bg;
            arm_mask[c] = mask;
        }
        Composed { depth, c2w: cams, arm_mask }
    }
}
