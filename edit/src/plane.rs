//! Plane fitting: RANSAC on 3-point samples (the authors use Open3D `segment_plane(0.001, 3,
//! 1000)`), then a least-squares refit on the inliers (normal = the centred inliers' smallest
//! singular vector), oriented so that `up` is on the positive side; and ray–plane depth.

use nalgebra::{Matrix3, Vector3};
use rand::Rng;

/// `n·p + d = 0` with |n| = 1.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Plane {
    pub n: [f64; 3],
    pub d: f64,
}

impl Plane {
    pub fn signed_distance(&self, p: &[f32; 3]) -> f64 {
        self.n[0] * p[0] as f64 + self.n[1] * p[1] as f64 + self.n[2] * p[2] as f64 + self.d
    }
    pub fn normal(&self) -> Vector3<f64> {
        Vector3::from(self.n)
    }
    /// Distance along the ray `o + t·dir` to the plane, if it hits in front.
    pub fn ray(&self, o: &Vector3<f64>, dir: &Vector3<f64>) -> Option<f64> {
        let n = self.normal();
        let den = n.dot(dir);
        if den.abs() < 1e-9 {
            return None;
        }
        let t = -(n.dot(o) + self.d) / den;
        (t > 0.0).then_some(t)
    }
}

#[derive(Clone, Debug)]
pub struct RansacOptions {
    pub threshold: f64,
    pub iterations: usize,
}

impl Default for RansacOptions {
    fn default() -> Self {
        RansacOptions { threshold: 0.005, iterations: 1000 }
    }
}

fn refit(points: &[[f32; 3]], idx: &[usize]) -> Option<Plane> {
    if idx.len() < 3 {
        return None;
    }
    let c = idx.iter().fold(Vector3::zeros(), |a, &i| {
        a + Vector3::new(points[i][0] as f64, points[i][1] as f64, points[i][2] as f64)
    }) / idx.len() as f64;
    let mut m = Matrix3::zeros();
    for &i in idx {
        let p = Vector3::new(points[i][0] as f64, points[i][1] as f64, points[i][2] as f64) - c;
        m += p * p.transpose();
    }
    let eig = m.symmetric_eigen();
    let k = eig.eigenvalues.imin();
    let n = eig.eigenvectors.column(k).normalize();
    Some(Plane { n: [n.x, n.y, n.z], d: -n.dot(&c) })
}

/// Fit the dominant plane of `points`; returns it and its inlier indices. `None` with fewer than
/// 3 points or no consensus.
pub fn ransac(
    points: &[[f32; 3]],
    opt: &RansacOptions,
    up: Vector3<f64>,
    rng: &mut impl Rng,
) -> Option<(Plane, Vec<usize>)> {
    if points.len() < 3 {
        return None;
    }
    let v = |i: usize| Vector3::new(points[i][0] as f64, points[i][1] as f64, points[i][2] as f64);
    // Score on a subsample for speed; refit on all inliers.
    let step = (points.len() / 20_000).max(1);
    let sample: Vec<usize> = (0..points.len()).step_by(step).collect();
    let mut best: Option<(usize, Plane)> = None;
    for _ in 0..opt.iterations {
        let (a, b, c) =
            (rng.gen_range(0..points.len()), rng.gen_range(0..points.len()), rng.gen_range(0..points.len()));
        let n = (v(b) - v(a)).cross(&(v(c) - v(a)));
        if n.norm() < 1e-9 {
            continue;
        }
        let n = n.normalize();
        let pl = Plane { n: [n.x, n.y, n.z], d: -n.dot(&v(a)) };
        let score = sample.iter().filter(|&&i| pl.signed_distance(&points[i]).abs() < opt.threshold).count();
        if best.as_ref().is_none_or(|(s, _)| score > *s) {
            best = Some((score, pl));
        }
    }
    let (_, pl) = best?;
    let inliers: Vec<usize> =
        (0..points.len()).filter(|&i| pl.signed_distance(&points[i]).abs() < opt.threshold).collect();
    let mut fit = refit(points, &inliers)?;
    if fit.normal().dot(&up) < 0.0 {
        fit = Plane { n: [-fit.n[0], -fit.n[1], -fit.n[2]], d: -fit.d };
    }
    let inliers: Vec<usize> =
        (0..points.len()).filter(|&i| fit.signed_distance(&points[i]).abs() < opt.threshold).collect();
    Some((fit, inliers))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn recovers_a_tilted_plane_among_outliers() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let n = Vector3::new(0.1, -0.05, 1.0).normalize();
        let d = -0.7;
        let mut pts = vec![];
        for _ in 0..4000 {
            let (x, y): (f64, f64) = (rng.gen_range(-0.5..0.5), rng.gen_range(-0.5..0.5));
            let z = (-d - n.x * x - n.y * y) / n.z + rng.gen_range(-0.001..0.001);
            pts.push([x as f32, y as f32, z as f32]);
        }
        for _ in 0..2000 {
            pts.push([rng.gen_range(-0.5..0.5), rng.gen_range(-0.5..0.5), rng.gen_range(0.0..2.0)]);
        }
        let (pl, inl) = ransac(&pts, &RansacOptions::default(), Vector3::z(), &mut rng).unwrap();
        assert!((pl.normal() - n).norm() < 2e-3, "{:?}", pl);
        assert!((pl.d - d).abs() < 2e-3);
        assert!(inl.len() >= 4000 && inl.len() < 4200, "{}", inl.len());
        let t = pl.ray(&Vector3::new(0.0, 0.0, 2.0), &Vector3::new(0.0, 0.0, -1.0)).unwrap();
        assert!((t - (2.0 - 0.7 / n.z)).abs() < 3e-3);
    }
}
