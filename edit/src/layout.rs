//! New object layouts: translations uniform in `trans_range` (x, y, and z for height edits),
//! yaw about z from the released Normal((lo+hi)/2, (hi−lo)/6) degrees (not clipped) or uniform;
//! or a `grid` over the ranges. Candidates are drawn `n_gen_per_source × check_multiply` at a
//! time and rejected, counted per reason, when a transformed keyframe pose is out of IK reach,
//! when the rotated object boxes overlap, or when the target is on the wrong side of the object.
//!
//! Candidates are checked in a seeded random order until enough survive, which selects the same
//! distribution as the released "filter all, then pick at random" at a fraction of the IK cost.

use crate::config::{EditConfig, Mode, Side, YawDist};
use crate::segment::{ObjectBox, SceneSeg};
use data::geom::Pose;
use nalgebra::{Translation3, UnitQuaternion, Vector3};
use rand::Rng;
use rand::seq::SliceRandom;
use rand_distr::{Distribution, Normal};
use serde::Serialize;

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Layout {
    /// Per object: translation (m) and yaw (degrees) about its box centre.
    pub trans: Vec<[f64; 3]>,
    pub yaw_deg: Vec<f64>,
}

/// `Trans(t)·Trans(c)·Rz(θ)·Trans(−c)` at a fraction `frac` of the way (prepare stage).
pub fn object_transform(c: &Vector3<f64>, t: &[f64; 3], yaw_deg: f64, frac: f64) -> Pose {
    let r = UnitQuaternion::from_euler_angles(0.0, 0.0, (yaw_deg * frac).to_radians());
    let t = Vector3::from(*t) * frac;
    Pose::from_parts(Translation3::from(t + c - r * c), r)
}

impl Layout {
    pub fn transform(&self, boxes: &[ObjectBox], i: usize, frac: f64) -> Pose {
        object_transform(&boxes[i].centre(), &self.trans[i], self.yaw_deg[i], frac)
    }
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct Rejections {
    pub checked: usize,
    pub ik: usize,
    pub overlap: usize,
    pub order: usize,
}

/// World AABB of a box rotated about its centre by `yaw` and translated by `t`.
pub fn moved_aabb(b: &ObjectBox, t: &[f64; 3], yaw_deg: f64) -> ([f64; 3], [f64; 3]) {
    let tr = object_transform(&b.centre(), t, yaw_deg, 1.0);
    let mut mn = [f64::INFINITY; 3];
    let mut mx = [f64::NEG_INFINITY; 3];
    for c in b.corners() {
        let p = tr * nalgebra::Point3::from(c);
        for k in 0..3 {
            mn[k] = mn[k].min(p[k]);
            mx[k] = mx[k].max(p[k]);
        }
    }
    (mn, mx)
}

/// All candidates, in the order they are to be checked: `check_multiply` per demo wanted,
/// for `n_demos` or the config's `n_gen_per_source`, whichever is more (`infer run` and
/// `infer edit --demos` may ask for more demos than the config's count).
pub fn candidates(cfg: &EditConfig, n_objects: usize, n_demos: usize, rng: &mut impl Rng) -> Vec<Layout> {
    let g = &cfg.generation;
    match g.mode {
        Mode::FullRandom => {
            let n = g.n_gen_per_source.max(n_demos) * g.check_multiply.max(1);
            (0..n)
                .map(|_| {
                    let mut trans = vec![];
                    let mut yaw = vec![];
                    for i in 0..n_objects {
                        let [lo, hi] = g.trans_range.of(i);
                        trans.push(std::array::from_fn(|k| {
                            if hi[k] > lo[k] { rng.gen_range(lo[k]..hi[k]) } else { lo[k] }
                        }));
                        let [a, b] = g.rot_range.of(i);
                        yaw.push(match g.yaw {
                            YawDist::Normal if b > a => {
                                Normal::new(0.5 * (a + b), (b - a) / 6.0).expect("σ > 0").sample(rng)
                            }
                            YawDist::Uniform if b > a => rng.gen_range(a..b),
                            _ => a,
                        });
                    }
                    Layout { trans, yaw_deg: yaw }
                })
                .collect()
        }
        Mode::Grid => {
            let axis = |lo: f64, hi: f64, n: usize| -> Vec<f64> {
                if n <= 1 {
                    vec![0.5 * (lo + hi)]
                } else {
                    (0..n).map(|k| lo + (hi - lo) * k as f64 / (n - 1) as f64).collect()
                }
            };
            let grid = |i: usize, n: usize| -> Vec<([f64; 3], f64)> {
                let [lo, hi] = g.trans_range.of(i);
                let [a, b] = g.rot_range.of(i);
                let mut v = vec![];
                for x in axis(lo[0], hi[0], n) {
                    for y in axis(lo[1], hi[1], n) {
                        v.push(([x, y, 0.5 * (lo[2] + hi[2])], 0.5 * (a + b)));
                    }
                }
                v
            };
            let mut out: Vec<Layout> =
                grid(0, g.n_grid_obj).into_iter().map(|(t, y)| Layout { trans: vec![t], yaw_deg: vec![y] }).collect();
            for i in 1..n_objects {
                let gi = grid(i, g.n_grid_targ);
                out = out
                    .into_iter()
                    .flat_map(|l| {
                        gi.iter().map(move |(t, y)| Layout {
                            trans: [l.trans.clone(), vec![*t]].concat(),
                            yaw_deg: [l.yaw_deg.clone(), vec![*y]].concat(),
                        })
                    })
                    .collect();
            }
            out.shuffle(rng);
            out
        }
    }
}

/// The geometric checks (overlap, left/right order); `None` if the layout passes.
pub fn geometric_reject(cfg: &EditConfig, seg: &SceneSeg, l: &Layout) -> Option<&'static str> {
    let boxes: Vec<([f64; 3], [f64; 3])> =
        seg.objects.iter().enumerate().map(|(i, b)| moved_aabb(b, &l.trans[i], l.yaw_deg[i])).collect();
    for i in 0..boxes.len() {
        for j in i + 1..boxes.len() {
            let (a, b) = (&boxes[i], &boxes[j]);
            if (0..3).all(|k| a.0[k] <= b.1[k] && b.0[k] <= a.1[k]) {
                return Some("overlap");
            }
        }
    }
    if let (Some(side), true) = (cfg.target_to_object, boxes.len() >= 2) {
        let (o, t) = (&boxes[0], &boxes[1]);
        let ok = match side {
            Side::Left => t.0[1] > o.1[1],
            Side::Right => t.1[1] < o.0[1],
        };
        if !ok {
            return Some("order");
        }
    }
    None
}

/// Check candidates until `want` survive; `reachable(layout)` is the IK test.
pub fn select(
    cfg: &EditConfig,
    seg: &SceneSeg,
    cands: Vec<Layout>,
    want: usize,
    reachable: &(dyn Fn(&Layout) -> bool + Sync),
) -> (Vec<(usize, Layout)>, Rejections) {
    let mut rej = Rejections::default();
    let mut out = vec![];
    for (k, l) in cands.into_iter().enumerate() {
        if out.len() >= want {
            break;
        }
        rej.checked += 1;
        match geometric_reject(cfg, seg, &l) {
            Some("overlap") => rej.overlap += 1,
            Some(_) => rej.order += 1,
            None if !reachable(&l) => rej.ik += 1,
            None => out.push((k, l)),
        }
    }
    (out, rej)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bx(name: &str, c: [f64; 2]) -> ObjectBox {
        ObjectBox {
            name: name.into(),
            min: [c[0] - 0.05, c[1] - 0.05, 0.7],
            max: [c[0] + 0.05, c[1] + 0.05, 0.8],
            points: 100,
        }
    }

    #[test]
    fn transform_rotates_about_the_box_centre() {
        let b = bx("mug", [0.6, -0.2]);
        let t = object_transform(&b.centre(), &[0.1, 0.0, 0.0], 90.0, 1.0);
        let c = t * nalgebra::Point3::from(b.centre());
        assert!((c.coords - b.centre() - Vector3::new(0.1, 0.0, 0.0)).norm() < 1e-12);
        let half = object_transform(&b.centre(), &[0.1, 0.0, 0.0], 90.0, 0.5);
        assert!((half.rotation.angle() - std::f64::consts::FRAC_PI_4).abs() < 1e-12);
        let (mn, mx) = moved_aabb(&b, &[0.0; 3], 45.0);
        assert!(((mx[0] - mn[0]) - 0.1 * 2f64.sqrt()).abs() < 1e-9);
    }

    #[test]
    fn yaw_follows_the_released_normal_and_checks_reject() {
        let cfg: EditConfig = toml::from_str(include_str!("../../configs/edit/mug_to_basket.toml")).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        use rand::SeedableRng;
        assert_eq!(candidates(&cfg, 2, 100, &mut rng.clone()).len(), 1000, "10 per demo asked for");
        let c = candidates(&cfg, 2, 0, &mut rng);
        assert_eq!(c.len(), 600);
        let yaws: Vec<f64> = c.iter().map(|l| l.yaw_deg[0]).collect();
        let mean = yaws.iter().sum::<f64>() / 600.0;
        let sd = (yaws.iter().map(|y| (y - mean).powi(2)).sum::<f64>() / 599.0).sqrt();
        // rot_range.object = [−45, 15]: μ = −15, σ = 10.
        assert!((mean + 15.0).abs() < 1.5 && (sd - 10.0).abs() < 1.0, "{mean} {sd}");
        assert!(c.iter().all(|l| l.trans[0][0].abs() <= 0.2 && l.trans[1][1].abs() <= 0.2));
        let seg = SceneSeg {
            plane: crate::plane::Plane { n: [0.0, 0.0, 1.0], d: -0.7 },
            table_xy: [0.3, 1.2, -0.7, 0.7],
            objects: vec![bx("mug", [0.6, -0.2]), bx("basket", [0.6, 0.1])],
            skill_object: vec![],
        };
        let still = Layout { trans: vec![[0.0; 3]; 2], yaw_deg: vec![0.0; 2] };
        assert_eq!(geometric_reject(&cfg, &seg, &still), None);
        let onto = Layout { trans: vec![[0.0, 0.3, 0.0], [0.0; 3]], yaw_deg: vec![0.0; 2] };
        assert_eq!(geometric_reject(&cfg, &seg, &onto), Some("overlap"));
        let swapped = Layout { trans: vec![[0.0, 0.5, 0.0], [0.0; 3]], yaw_deg: vec![0.0; 2] };
        assert_eq!(geometric_reject(&cfg, &seg, &swapped), Some("order"));
        let (kept, rej) = select(&cfg, &seg, vec![onto, swapped, still.clone(), still], 1, &|_| true);
        assert_eq!(kept.len(), 1);
        assert_eq!((rej.checked, rej.overlap, rej.order, rej.ik), (3, 1, 1, 0));
    }
}
