//! Robot kinematics on `nalgebra`: a URDF-like model (joints with origins, axes and limits,
//! links with primitive shapes), forward kinematics, URDF emission and parsing, and a
//! damped-least-squares IK. `g1` builds the Genie G1 dual-arm robot from the kinematic table of
//! the OpenDriveLab `G1.urdf` (the one that reproduces AgiBot-World `state/end`), plus our own
//! primitive gripper and camera mounts.

pub mod g1;
pub mod ik;
pub mod urdf;

use crate::geom::Pose;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use std::collections::HashMap;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum JointKind {
    Revolute,
    Prismatic,
    Fixed,
}

#[derive(Clone, Debug, PartialEq)]
pub struct Joint {
    pub name: String,
    pub kind: JointKind,
    pub parent: String,
    pub child: String,
    pub xyz: [f64; 3],
    /// URDF fixed-axis roll, pitch, yaw: R = Rz(yaw)·Ry(pitch)·Rx(roll).
    pub rpy: [f64; 3],
    pub axis: [f64; 3],
    pub lower: f64,
    pub upper: f64,
}

impl Joint {
    pub fn origin(&self) -> Pose {
        Isometry3::from_parts(
            Translation3::new(self.xyz[0], self.xyz[1], self.xyz[2]),
            UnitQuaternion::from_euler_angles(self.rpy[0], self.rpy[1], self.rpy[2]),
        )
    }
    /// parent_from_child at joint value `q`.
    pub fn transform(&self, q: f64) -> Pose {
        let axis = nalgebra::Unit::new_normalize(Vector3::from(self.axis));
        let motion = match self.kind {
            JointKind::Fixed => Pose::identity(),
            JointKind::Revolute => {
                Isometry3::from_parts(Translation3::identity(), UnitQuaternion::from_axis_angle(&axis, q))
            }
            JointKind::Prismatic => {
                Isometry3::from_parts(Translation3::from(axis.into_inner() * q), UnitQuaternion::identity())
            }
        };
        self.origin() * motion
    }
}

#[derive(Clone, Debug, PartialEq)]
pub enum Geometry {
    Box {
        size: [f64; 3],
    },
    /// Along the local z axis, centred.
    Cylinder {
        radius: f64,
        length: f64,
    },
    Sphere {
        radius: f64,
    },
    /// A mesh file (STL, OBJ, DAE), `filename` as written in the URDF (`package://` or relative
    /// to the URDF's folder), scaled per axis. Loaded by the renderer that needs it.
    Mesh {
        filename: String,
        scale: [f64; 3],
    },
}

#[derive(Clone, Debug, PartialEq)]
pub struct Visual {
    pub origin_xyz: [f64; 3],
    pub origin_rpy: [f64; 3],
    pub geometry: Geometry,
    pub rgba: [f64; 4],
}

impl Visual {
    pub fn origin(&self) -> Pose {
        let (o, r) = (self.origin_xyz, self.origin_rpy);
        Isometry3::from_parts(Translation3::new(o[0], o[1], o[2]), UnitQuaternion::from_euler_angles(r[0], r[1], r[2]))
    }
}

#[derive(Clone, Debug, Default, PartialEq)]
pub struct Link {
    pub name: String,
    pub visuals: Vec<Visual>,
}

#[derive(Clone, Debug, PartialEq)]
pub struct Robot {
    pub name: String,
    pub root: String,
    pub links: Vec<Link>,
    pub joints: Vec<Joint>,
}

/// Joint values by joint name; absent joints are at 0.
pub type JointValues = HashMap<String, f64>;

impl Robot {
    pub fn joint(&self, name: &str) -> Option<&Joint> {
        self.joints.iter().find(|j| j.name == name)
    }
    /// `root_from_link` for every link reachable from the root.
    pub fn fk(&self, q: &JointValues) -> HashMap<String, Pose> {
        let mut out = HashMap::new();
        out.insert(self.root.clone(), Pose::identity());
        // Joints may be listed in any order: repeat until no new link is placed.
        let mut placed = true;
        while placed {
            placed = false;
            for j in &self.joints {
                if out.contains_key(&j.child) {
                    continue;
                }
                if let Some(p) = out.get(&j.parent).copied() {
                    let v = q.get(&j.name).copied().unwrap_or(0.0);
                    out.insert(j.child.clone(), p * j.transform(v));
                    placed = true;
                }
            }
        }
        out
    }
    /// `root_from_link` for one link, walking only its chain.
    pub fn link_pose(&self, q: &JointValues, link: &str) -> Option<Pose> {
        let mut pose = Pose::identity();
        let mut cur = link.to_string();
        while cur != self.root {
            let j = self.joints.iter().find(|j| j.child == cur)?;
            pose = j.transform(q.get(&j.name).copied().unwrap_or(0.0)) * pose;
            cur = j.parent.clone();
        }
        Some(pose)
    }
    /// The movable joints from the root to `link`, root first.
    pub fn chain(&self, link: &str) -> Vec<&Joint> {
        let mut out = vec![];
        let mut cur = link.to_string();
        while let Some(j) = self.joints.iter().find(|j| j.child == cur) {
            if j.kind != JointKind::Fixed {
                out.push(j);
            }
            cur = j.parent.clone();
        }
        out.reverse();
        out
    }
}
