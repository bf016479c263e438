//! Link capsules for the planner's collision checks: a capsule per link from the bounding box of
//! its triangles (axis along the longest side), and the segment–segment distance.

use nalgebra::{Point3, Vector3};

/// A capsule in a link frame: segment `a`–`b`, radius `r`.
#[derive(Clone, Copy, Debug)]
pub struct Capsule {
    pub link: usize,
    pub a: Point3<f64>,
    pub b: Point3<f64>,
    pub r: f64,
}

pub fn seg_dist(p1: &Point3<f64>, q1: &Point3<f64>, p2: &Point3<f64>, q2: &Point3<f64>) -> f64 {
    let (d1, d2, r) = (q1 - p1, q2 - p2, p1 - p2);
    let (a, e, f) = (d1.dot(&d1), d2.dot(&d2), d2.dot(&r));
    let (s, t) = if a < 1e-12 && e < 1e-12 {
        (0.0, 0.0)
    } else if a < 1e-12 {
        (0.0, (f / e).clamp(0.0, 1.0))
    } else {
        let c = d1.dot(&r);
        if e < 1e-12 {
            ((-c / a).clamp(0.0, 1.0), 0.0)
        } else {
            let b = d1.dot(&d2);
            let den = a * e - b * b;
            let mut s = if den > 1e-12 { ((b * f - c * e) / den).clamp(0.0, 1.0) } else { 0.0 };
            let mut t = (b * s + f) / e;
            if t < 0.0 {
                t = 0.0;
                s = (-c / a).clamp(0.0, 1.0);
            } else if t > 1.0 {
                t = 1.0;
                s = ((b - c) / a).clamp(0.0, 1.0);
            }
            (s, t)
        }
    };
    ((p1 + d1 * s) - (p2 + d2 * t)).norm()
}

pub fn capsule_of(tris: &[crate::robot::Tri]) -> Option<Capsule> {
    let mut mn = [f64::INFINITY; 3];
    let mut mx = [f64::NEG_INFINITY; 3];
    for t in tris {
        for p in t {
            for k in 0..3 {
                mn[k] = mn[k].min(p[k]);
                mx[k] = mx[k].max(p[k]);
            }
        }
    }
    if !mn[0].is_finite() {
        return None;
    }
    let ext = [mx[0] - mn[0], mx[1] - mn[1], mx[2] - mn[2]];
    let ax = (0..3).max_by(|&a, &b| ext[a].total_cmp(&ext[b])).expect("3 axes");
    let r = (0..3).filter(|&k| k != ax).map(|k| ext[k] / 2.0).fold(0.0, f64::max);
    let c = Point3::new((mn[0] + mx[0]) / 2.0, (mn[1] + mx[1]) / 2.0, (mn[2] + mx[2]) / 2.0);
    let mut d = Vector3::zeros();
    d[ax] = (ext[ax] / 2.0 - r).max(0.0);
    Some(Capsule { link: 0, a: c - d, b: c + d, r })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn segment_distance_cases() {
        let p = |x, y, z| Point3::new(x, y, z);
        assert!((seg_dist(&p(0., 0., 0.), &p(1., 0., 0.), &p(0., 1., 0.), &p(1., 1., 0.)) - 1.0).abs() < 1e-12);
        assert!((seg_dist(&p(0., 0., 0.), &p(1., 0., 0.), &p(0.5, -1., 1.), &p(0.5, 1., 1.)) - 1.0).abs() < 1e-12);
        assert!((seg_dist(&p(0., 0., 0.), &p(1., 0., 0.), &p(2., 0., 0.), &p(3., 0., 0.)) - 1.0).abs() < 1e-12);
        assert!(seg_dist(&p(0., 0., 0.), &p(0., 0., 0.), &p(0., 0., 0.), &p(0., 0., 0.)) < 1e-12);
        let c = capsule_of(&data::synth::mesh::cylinder(0.05, 0.3, 16, (true, true))).unwrap();
        assert!((c.r - 0.05).abs() < 1e-3 && ((c.b - c.a).norm() - 0.2).abs() < 2e-3);
    }
}
