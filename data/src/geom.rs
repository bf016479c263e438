//! Camera geometry shared by every reader: pinhole intrinsics with resize/crop, rigid poses,
//! and the two quaternion orders found in the data (real: xyzw, sim: wxyz).

use nalgebra::{Isometry3, Matrix3, Matrix4, Point3, Quaternion, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// Pinhole intrinsics in pixels of an image of `width`×`height`. fx ≠ fy in AgiBot data.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub ppx: f64,
    pub ppy: f64,
    pub width: u32,
    pub height: u32,
}

impl Intrinsics {
    pub fn matrix(&self) -> Matrix3<f64> {
        Matrix3::new(self.fx, 0.0, self.ppx, 0.0, self.fy, self.ppy, 0.0, 0.0, 1.0)
    }
    /// Intrinsics after resizing the image to `w`×`h` (per-axis scale, pixel-centre convention:
    /// a pixel centre u maps to (u + 0.5)·s − 0.5).
    pub fn resized(&self, w: u32, h: u32) -> Intrinsics {
        let sx = w as f64 / self.width as f64;
        let sy = h as f64 / self.height as f64;
        Intrinsics {
            fx: self.fx * sx,
            fy: self.fy * sy,
            ppx: (self.ppx + 0.5) * sx - 0.5,
            ppy: (self.ppy + 0.5) * sy - 0.5,
            width: w,
            height: h,
        }
    }
    /// Intrinsics after cropping the window starting at (`x0`, `y0`) of size `w`×`h`.
    pub fn cropped(&self, x0: u32, y0: u32, w: u32, h: u32) -> Intrinsics {
        Intrinsics { ppx: self.ppx - x0 as f64, ppy: self.ppy - y0 as f64, width: w, height: h, ..*self }
    }
    /// Project a camera-frame point (OpenCV: x right, y down, z forward) to pixel coordinates.
    pub fn project(&self, p: &Point3<f64>) -> Option<(f64, f64)> {
        (p.z > 1e-9).then(|| (self.fx * p.x / p.z + self.ppx, self.fy * p.y / p.z + self.ppy))
    }
    /// Back-project pixel (u, v) at metric depth `z` to a camera-frame point.
    pub fn unproject(&self, u: f64, v: f64, z: f64) -> Point3<f64> {
        Point3::new((u - self.ppx) * z / self.fx, (v - self.ppy) * z / self.fy, z)
    }
}

/// A rigid transform `parent_from_child`; for cameras, camera-to-world (c2w) in OpenCV axes.
pub type Pose = Isometry3<f64>;

pub fn pose_from_rt(r: [[f64; 3]; 3], t: [f64; 3]) -> Pose {
    let m = Matrix3::new(r[0][0], r[0][1], r[0][2], r[1][0], r[1][1], r[1][2], r[2][0], r[2][1], r[2][2]);
    let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(&m));
    Isometry3::from_parts(Translation3::new(t[0], t[1], t[2]), rot)
}

pub fn pose_to_rt(p: &Pose) -> ([[f64; 3]; 3], [f64; 3]) {
    let m = p.rotation.to_rotation_matrix().into_inner();
    let r = [[m[(0, 0)], m[(0, 1)], m[(0, 2)]], [m[(1, 0)], m[(1, 1)], m[(1, 2)]], [m[(2, 0)], m[(2, 1)], m[(2, 2)]]];
    (r, [p.translation.x, p.translation.y, p.translation.z])
}

pub fn pose_matrix(p: &Pose) -> Matrix4<f64> {
    p.to_homogeneous()
}

/// Quaternion component order of a dataset's orientation arrays.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum QuatOrder {
    /// AgiBot-World real data.
    Xyzw,
    /// AgiBot-DigitalWorld / Genie Sim.
    Wxyz,
}

impl QuatOrder {
    pub fn to_quat(self, q: [f64; 4]) -> UnitQuaternion<f64> {
        let (w, x, y, z) = match self {
            QuatOrder::Xyzw => (q[3], q[0], q[1], q[2]),
            QuatOrder::Wxyz => (q[0], q[1], q[2], q[3]),
        };
        UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z))
    }
    pub fn from_quat(self, q: &UnitQuaternion<f64>) -> [f64; 4] {
        let (w, x, y, z) = (q.w, q.i, q.j, q.k);
        match self {
            QuatOrder::Xyzw => [x, y, z, w],
            QuatOrder::Wxyz => [w, x, y, z],
        }
    }
}

/// Pose from position + quaternion in the given order.
pub fn pose_from_pq(p: [f64; 3], q: [f64; 4], order: QuatOrder) -> Pose {
    Isometry3::from_parts(Translation3::from(Vector3::from(p)), order.to_quat(q))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resize_then_project_matches_scaled_pixel() {
        let k = Intrinsics { fx: 322.3, fy: 429.3, ppx: 324.4, ppy: 239.2, width: 640, height: 480 };
        let p = Point3::new(0.1, -0.05, 0.8);
        let (u, v) = k.project(&p).unwrap();
        let k2 = k.resized(320, 240);
        let (u2, v2) = k2.project(&p).unwrap();
        assert!(((u + 0.5) * 0.5 - 0.5 - u2).abs() < 1e-9);
        assert!(((v + 0.5) * 0.5 - 0.5 - v2).abs() < 1e-9);
        let kc = k.cropped(10, 20, 600, 400);
        let (u3, v3) = kc.project(&p).unwrap();
        assert!((u - 10.0 - u3).abs() < 1e-9 && (v - 20.0 - v3).abs() < 1e-9);
        let back = k.unproject(u, v, 0.8);
        assert!((back - p).norm() < 1e-12);
    }

    #[test]
    fn quaternion_orders_round_trip() {
        let q = UnitQuaternion::from_euler_angles(0.3, -0.2, 1.1);
        for o in [QuatOrder::Xyzw, QuatOrder::Wxyz] {
            let back = o.to_quat(o.from_quat(&q));
            assert!(back.angle_to(&q) < 1e-12);
        }
        assert_eq!(QuatOrder::Xyzw.from_quat(&UnitQuaternion::identity()), [0.0, 0.0, 0.0, 1.0]);
        assert_eq!(QuatOrder::Wxyz.from_quat(&UnitQuaternion::identity()), [1.0, 0.0, 0.0, 0.0]);
    }

    #[test]
    fn rt_round_trip() {
        let p =
            Isometry3::from_parts(Translation3::new(0.1, 0.2, 0.3), UnitQuaternion::from_euler_angles(0.4, 0.5, 0.6));
        let (r, t) = pose_to_rt(&p);
        let back = pose_from_rt(r, t);
        assert!((back.to_homogeneous() - p.to_homogeneous()).norm() < 1e-12);
    }
}
