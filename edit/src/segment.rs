//! Scene segmentation of the source's first frame without GroundingDINO/SAM2: the table plane
//! (RANSAC, normal within 30° of world up), object boxes from masks (files from any segmenter,
//! or the synthetic world's instance masks) or, built in, from clusters above the table assigned
//! to objects by where the gripper is when each skill starts; the robot is excluded with masks
//! rendered from the URDF at the source joints.
//!
//! Deviation: each object box reaches down to 1 cm below the table plane, so the object's
//! bottom slice (closer to the table than `desktop_z_thres`) moves with it instead of staying
//! behind as a ghost (the released boxes start at the clusters' lowest point).

use crate::cloud::{RobotParts, Unprojector, dilate, mask_of, render_robot, voxel_components};
use crate::config::{EditConfig, Segmenter};
use crate::plane::{Plane, RansacOptions, ransac};
use crate::robot::RobotModel;
use crate::segments::{Kind, Parsed};
use crate::source::SourceDemo;
use crate::{EditError, Result};
use data::camera::CAMERAS;
use nalgebra::{Point3, Vector3};
use rand::SeedableRng;
use serde::Serialize;

/// An axis-aligned world box (frame 0), relaxed.
#[derive(Clone, Debug, Serialize)]
pub struct ObjectBox {
    pub name: String,
    pub min: [f64; 3],
    pub max: [f64; 3],
    pub points: usize,
}

impl ObjectBox {
    pub fn centre(&self) -> Vector3<f64> {
        Vector3::new(
            0.5 * (self.min[0] + self.max[0]),
            0.5 * (self.min[1] + self.max[1]),
            0.5 * (self.min[2] + self.max[2]),
        )
    }
    #[inline]
    pub fn contains(&self, p: &Point3<f64>) -> bool {
        (0..3).all(|k| p[k] > self.min[k] && p[k] < self.max[k])
    }
    pub fn corners(&self) -> [Vector3<f64>; 8] {
        std::array::from_fn(|i| {
            Vector3::new(
                [self.min[0], self.max[0]][i & 1],
                [self.min[1], self.max[1]][(i >> 1) & 1],
                [self.min[2], self.max[2]][(i >> 2) & 1],
            )
        })
    }
}

#[derive(Clone, Debug, Serialize)]
pub struct SceneSeg {
    /// World table plane, normal up.
    pub plane: Plane,
    /// Table extent in world x/y: [x_min, x_max, y_min, y_max].
    pub table_xy: [f64; 4],
    /// Object, target, support object.
    pub objects: Vec<ObjectBox>,
    /// Per segment (index into `Parsed::segments`): the object its skill works on.
    pub skill_object: Vec<Option<usize>>,
}

/// Tool-centre point of arm `a` at source frame `t` (world).
pub fn tcp(robot: &RobotModel, src: &SourceDemo, t: usize, a: usize) -> Vector3<f64> {
    let q = robot.values(&src.joints[t], src.head, src.waist, src.gripper[t]);
    (robot.ee_pose(&q, a) * Point3::from(robot.arms[a].tcp)).coords
}

fn percentile_box(pts: &[[f32; 3]], lo: f64, hi: f64) -> ([f64; 3], [f64; 3]) {
    let mut mn = [0.0; 3];
    let mut mx = [0.0; 3];
    for k in 0..3 {
        let mut v: Vec<f32> = pts.iter().map(|p| p[k]).collect();
        v.sort_unstable_by(|a, b| a.total_cmp(b));
        let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize] as f64;
        mn[k] = at(lo);
        mx[k] = at(hi);
    }
    (mn, mx)
}

fn read_mask(path: &std::path::Path, w: usize, h: usize) -> Result<Vec<bool>> {
    let img = image::open(path).map_err(|e| EditError::Input(path.into(), format!("mask: {e}")))?.to_luma8();
    if img.width() as usize != w || img.height() as usize != h {
        return Err(EditError::Input(path.into(), format!("mask is {}×{}, depth {w}×{h}", img.width(), img.height())));
    }
    Ok(img.into_raw().into_iter().map(|v| v > 127).collect())
}

/// Points of seed `o` in a cluster that several seeds (`rivals`) picked: the cluster is
/// re-clustered on finer voxels until it falls apart into at least as many parts; each seed takes
/// the part nearest to it and the remaining fragments join the nearest taken part. When it does
/// not fall apart, the points go to their nearest seed.
fn split_touching(pts: &[[f32; 3]], rivals: &[usize], seeds: &[Vector3<f64>], o: usize) -> Vec<[f32; 3]> {
    let xy = |p: &[f32; 3]| nalgebra::Vector2::new(p[0] as f64, p[1] as f64);
    let centroid = |c: &[usize]| c.iter().fold(nalgebra::Vector2::zeros(), |a, &i| a + xy(&pts[i])) / c.len() as f64;
    for voxel in [0.006, 0.004, 0.003] {
        let sub = voxel_components(pts, voxel, 20);
        if sub.len() < rivals.len() {
            continue;
        }
        // Greedy: the closest (seed, part) pairs first.
        let mut pairs: Vec<(f64, usize, usize)> = vec![];
        for &r in rivals {
            for (k, c) in sub.iter().enumerate() {
                let d = c.iter().map(|&i| (xy(&pts[i]) - seeds[r].xy()).norm()).fold(f64::INFINITY, f64::min);
                pairs.push((d, r, k));
            }
        }
        pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut owner: Vec<Option<usize>> = vec![None; sub.len()];
        let mut done: Vec<usize> = vec![];
        for (_, r, k) in pairs {
            if !done.contains(&r) && owner[k].is_none() {
                owner[k] = Some(r);
                done.push(r);
            }
        }
        let taken: Vec<(usize, nalgebra::Vector2<f64>)> =
            (0..sub.len()).filter_map(|k| owner[k].map(|r| (r, centroid(&sub[k])))).collect();
        let mut out = vec![];
        for (k, c) in sub.iter().enumerate() {
            let r = owner[k].unwrap_or_else(|| {
                taken
                    .iter()
                    .min_by(|a, b| (a.1 - centroid(c)).norm().total_cmp(&(b.1 - centroid(c)).norm()))
                    .map(|t| t.0)
                    .expect("taken parts")
            });
            if r == o {
                out.extend(c.iter().map(|&i| pts[i]));
            }
        }
        return out;
    }
    pts.iter()
        .filter(|p| {
            rivals.iter().min_by(|&&a, &&b| (xy(p) - seeds[a].xy()).norm().total_cmp(&(xy(p) - seeds[b].xy()).norm()))
                == Some(&o)
        })
        .copied()
        .collect()
}

/// Segment the first frame.
pub fn segment(src: &SourceDemo, robot: &RobotModel, cfg: &EditConfig, parsed: &Parsed) -> Result<SceneSeg> {
    let (pts, pix) = scene_points(src, robot);
    let (plane, table_xy) = table(&pts)?;
    let names = cfg.object_names();
    let groups = match cfg.options.segmenter {
        Segmenter::Truth | Segmenter::Files => masked_groups(src, cfg, &names, &pts, &pix)?,
        Segmenter::Auto => auto_groups(src, robot, cfg, parsed, &names, &pts, (&plane, table_xy))?,
    };
    let objects = object_boxes(cfg, &names, &groups, &plane)?;
    // Which object each skill works on: the one nearest the tool when the skill starts.
    let skill_object = parsed
        .segments
        .iter()
        .map(|s| {
            (s.kind == Kind::Skill).then(|| {
                let p = tcp(robot, src, s.start.saturating_sub(1), s.arm);
                (0..objects.len())
                    .min_by(|&a, &b| {
                        (objects[a].centre() - p).xy().norm().total_cmp(&(objects[b].centre() - p).xy().norm())
                    })
                    .expect("a segmentation has at least one object")
            })
        })
        .collect();
    Ok(SceneSeg { plane, table_xy, objects, skill_object })
}

/// The points of frame 0 not on the robot (its rendered silhouette dilated by 3 px), with the
/// (view, pixel) each comes from.
fn scene_points(src: &SourceDemo, robot: &RobotModel) -> (Vec<[f32; 3]>, Vec<(usize, usize)>) {
    let (w, h) = (src.width, src.height);
    let parts = RobotParts::new(robot);
    let q0 = robot.values(&src.joints[0], src.head, src.waist, src.gripper[0]);
    let mut pts: Vec<[f32; 3]> = vec![];
    let mut pix: Vec<(usize, usize)> = vec![];
    for c in 0..3 {
        let rob =
            dilate(&mask_of(&render_robot(robot, &parts, &q0, &src.intrinsics[c], &src.c2w[0][c]), |_| true), w, h, 3);
        let un = Unprojector::new(&src.intrinsics[c], &src.c2w[0][c]);
        for (i, &z) in src.depth[0][c].iter().enumerate() {
            if z > 0.0 && !rob[i] {
                pts.push(un.at(i, z));
                pix.push((c, i));
            }
        }
    }
    (pts, pix)
}

/// The table plane (RANSAC over points at table height, within 30° of up) and its extent
/// `[x_min, x_max, y_min, y_max]` (0.5–99.5 % of its inliers).
fn table(pts: &[[f32; 3]]) -> Result<(Plane, [f64; 4])> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let opt = RansacOptions { threshold: 0.005, iterations: 1000 };
    // Only points whose height is plausible for a table top take part (robot base frame, z up).
    let band: Vec<[f32; 3]> = pts.iter().filter(|p| p[2] > 0.3 && p[2] < 1.5).copied().collect();
    let (plane, inl) = ransac(&band, &opt, Vector3::z(), &mut rng)
        .ok_or_else(|| EditError::Failed("no table plane found in frame 0".into()))?;
    if plane.normal().z < 30f64.to_radians().cos() {
        return Err(EditError::Failed(format!(
            "the dominant plane of frame 0 is tilted {:.0}° from up; not a table",
            plane.normal().z.acos().to_degrees()
        )));
    }
    let xs: Vec<[f32; 3]> = inl.iter().map(|&i| band[i]).collect();
    let (tmn, tmx) = percentile_box(&xs, 0.005, 0.995);
    Ok((plane, [tmn[0], tmx[0], tmn[1], tmx[1]]))
}

/// The mask of object `name` in view `c` (`cam`): the synthetic world's instance image
/// (`truth`) or a mask file (`files`); `None` for a missing wrist-view mask file.
fn object_mask(src: &SourceDemo, cfg: &EditConfig, name: &str, (c, cam): (usize, &str)) -> Result<Option<Vec<bool>>> {
    if cfg.options.segmenter == Segmenter::Truth {
        let t = src.truth_dir.as_ref().ok_or_else(|| {
            EditError::Config("options.segmenter = \"truth\" needs a synthetic episode with ground_truth/".into())
        })?;
        let ids: serde_json::Value = data::atomic::read_json(&t.join("instances.json"))?;
        let id = ids.as_object().and_then(|m| m.iter().find(|(_, v)| v.as_str() == Some(name)).map(|(k, _)| k.clone()));
        let id: u16 = id.and_then(|k| k.parse().ok()).ok_or_else(|| {
            EditError::Input(t.join("instances.json"), format!("no instance named `{name}` (mask_names)"))
        })?;
        let (_, _, inst) = data::synth::truth::read_instance_png(&t.join(format!("instance/{cam}/000000.png")))?;
        return Ok(Some(inst.into_iter().map(|v| v == id).collect()));
    }
    let d = cfg
        .options
        .mask_dir
        .as_ref()
        .ok_or_else(|| EditError::Config("options.segmenter = \"files\" needs options.mask_dir".into()))?;
    match ["png", "jpg"].iter().map(|e| d.join(format!("{cam}_{name}.{e}"))).find(|p| p.exists()) {
        Some(p) => Ok(Some(read_mask(&p, src.width, src.height)?)),
        None if c == 0 => {
            Err(EditError::Input(d.join(format!("{cam}_{name}.png")), "mask of the head view missing".into()))
        }
        None => Ok(None),
    }
}

/// Each object's points from its masks in every view, keeping the largest 2-cm-connected part
/// (stray mask pixels at depth edges).
fn masked_groups(
    src: &SourceDemo,
    cfg: &EditConfig,
    names: &[String],
    pts: &[[f32; 3]],
    pix: &[(usize, usize)],
) -> Result<Vec<Vec<[f32; 3]>>> {
    let mut groups: Vec<Vec<[f32; 3]>> = vec![vec![]; names.len()];
    for (o, name) in names.iter().enumerate() {
        for (c, cam) in CAMERAS.iter().enumerate() {
            let Some(mask) = object_mask(src, cfg, name, (c, cam))? else { continue };
            for (k, &(pc, i)) in pix.iter().enumerate() {
                if pc == c && mask[i] {
                    groups[o].push(pts[k]);
                }
            }
        }
        let comps = voxel_components(&groups[o], 0.02, 1);
        if let Some(best) = comps.first() {
            groups[o] = best.iter().map(|&i| groups[o][i]).collect();
        }
    }
    Ok(groups)
}

/// Objects without masks: 1-cm clusters above the table, one per object, each taken by the
/// tool position just before that object's first skill (touching objects split by seed).
fn auto_groups(
    src: &SourceDemo,
    robot: &RobotModel,
    cfg: &EditConfig,
    parsed: &Parsed,
    names: &[String],
    pts: &[[f32; 3]],
    (plane, table_xy): (&Plane, [f64; 4]),
) -> Result<Vec<Vec<[f32; 3]>>> {
    let above: Vec<[f32; 3]> = pts
        .iter()
        .filter(|p| {
            plane.signed_distance(p) > cfg.desktop_z_thres
                && (p[0] as f64) > table_xy[0]
                && (p[0] as f64) < table_xy[1]
                && (p[1] as f64) > table_xy[2]
                && (p[1] as f64) < table_xy[3]
                && plane.signed_distance(p) < 0.5
        })
        .copied()
        .collect();
    let comps = voxel_components(&above, 0.01, 50);
    // One seed per object: where the tool is just before each skill (in order), skipping a
    // seed within 5 cm of an earlier one (the same object worked on again).
    let mut seeds: Vec<Vector3<f64>> = vec![];
    for s in parsed.segments.iter().filter(|s| s.kind == Kind::Skill) {
        let p = tcp(robot, src, s.start.saturating_sub(1), s.arm);
        if seeds.len() < names.len() && seeds.iter().all(|q| (q - p).xy().norm() > 0.05) {
            seeds.push(p);
        }
    }
    if seeds.len() < names.len() || comps.is_empty() {
        return Err(EditError::Failed(format!(
            "automatic segmentation: {} skill positions and {} clusters above the table for {} objects; \
             give masks (options.segmenter = \"files\")",
            seeds.len(),
            comps.len(),
            names.len()
        )));
    }
    let xy = |p: &[f32; 3]| nalgebra::Vector2::new(p[0] as f64, p[1] as f64);
    // Each seed takes the cluster with the point nearest to it; seeds that take the same
    // cluster (objects touching) split it by nearest seed.
    let dist = |c: usize, q: &Vector3<f64>| {
        comps[c].iter().map(|&i| (xy(&above[i]) - q.xy()).norm()).fold(f64::INFINITY, f64::min)
    };
    let pick: Vec<usize> = seeds
        .iter()
        .map(|q| {
            (0..comps.len())
                .min_by(|&a, &b| dist(a, q).total_cmp(&dist(b, q)))
                .expect("at least one cluster (checked above)")
        })
        .collect();
    let mut groups: Vec<Vec<[f32; 3]>> = vec![vec![]; names.len()];
    for (o, &c) in pick.iter().enumerate() {
        let rivals: Vec<usize> = (0..seeds.len()).filter(|&k| pick[k] == c).collect();
        let pts: Vec<[f32; 3]> = comps[c].iter().map(|&i| above[i]).collect();
        groups[o] = if rivals.len() == 1 { pts } else { split_touching(&pts, &rivals, &seeds, o) };
    }
    Ok(groups)
}

/// Each object's box around its points, relaxed by `relax_thresholds` and reaching down to
/// 1 cm below the table under its centre.
fn object_boxes(cfg: &EditConfig, names: &[String], groups: &[Vec<[f32; 3]>], plane: &Plane) -> Result<Vec<ObjectBox>> {
    let table_z = |x: f64, y: f64| -(plane.n[0] * x + plane.n[1] * y + plane.d) / plane.n[2];
    let mut objects = vec![];
    for (o, name) in names.iter().enumerate() {
        if groups[o].len() < 10 {
            return Err(EditError::Failed(format!("object `{name}`: only {} points in frame 0", groups[o].len())));
        }
        let (mut mn, mut mx) = percentile_box(&groups[o], 0.0, 1.0);
        let r = cfg.relax_thresholds.of(o);
        for k in 0..3 {
            mn[k] -= r[2 * k];
            mx[k] += r[2 * k + 1];
        }
        mn[2] = mn[2].min(table_z(0.5 * (mn[0] + mx[0]), 0.5 * (mn[1] + mx[1])) - 0.01);
        objects.push(ObjectBox { name: name.clone(), min: mn, max: mx, points: groups[o].len() });
    }
    Ok(objects)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn touching_objects_are_split_at_their_gap_not_halfway_between_seeds() {
        // A small cube (mug) 8 mm from a large one (basket): one 1-cm cluster, two objects.
        let mut pts = vec![];
        let grid = |x0: f32, y0: f32, n: usize, out: &mut Vec<[f32; 3]>| {
            for i in 0..n {
                for j in 0..n {
                    out.push([x0 + i as f32 * 0.003, y0 + j as f32 * 0.003, 0.75]);
                }
            }
        };
        grid(0.0, 0.0, 20, &mut pts); // 6 cm
        let small = pts.len();
        grid(0.068, 0.0, 60, &mut pts); // 18 cm, starting 8 mm after the small one ends
        assert_eq!(voxel_components(&pts, 0.01, 1).len(), 1, "merged at 1 cm");
        let seeds = vec![Vector3::new(0.03, 0.03, 0.8), Vector3::new(0.16, 0.09, 0.8)];
        let a = split_touching(&pts, &[0, 1], &seeds, 0);
        let b = split_touching(&pts, &[0, 1], &seeds, 1);
        assert_eq!(a.len(), small);
        assert_eq!(a.len() + b.len(), pts.len());
        assert!(a.iter().all(|p| p[0] < 0.06));
    }
}
