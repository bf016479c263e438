//! The Genie G1 (AgiBot A2D) robot: the kinematic chain of the OpenDriveLab `G1.urdf` (numbers
//! as facts from `shared/specs/agibot-data.md` §4.2), our own primitive link shapes, a simple
//! two-finger gripper on each flange, and the three colour cameras on their measured mounts.
//! Data mapping: `state/joint/position[:, 0..7]` → left joints 1–7, `[:, 7..14]` → right;
//! `state/head/position` = [yaw, pitch]; `state/waist/position` = [pitch, lift].

// The kinematic numbers are the URDF's as quoted (1.5708, 3.14, …), not π rounded by us.
#![allow(clippy::approx_constant)]

use super::{Geometry, Joint, JointKind, JointValues, Link, Robot, Visual};
use crate::geom::Pose;
use nalgebra::{Matrix3, Rotation3, Translation3, UnitQuaternion};

pub const WAIST_LIFT: &str = "idx01_waist_lift_joint";
pub const WAIST_PITCH: &str = "idx02_waist_pitch_joint";
pub const HEAD_YAW: &str = "idx03_head_yaw_joint";
pub const HEAD_PITCH: &str = "idx04_head_pitch_joint";
pub const LEFT_JOINTS: [&str; 7] = [
    "idx05_left_arm_joint1",
    "idx06_left_arm_joint2",
    "idx07_left_arm_joint3",
    "idx08_left_arm_joint4",
    "idx09_left_arm_joint5",
    "idx10_left_arm_joint6",
    "idx11_left_arm_joint7",
];
pub const RIGHT_JOINTS: [&str; 7] = [
    "idx12_right_arm_joint1",
    "idx13_right_arm_joint2",
    "idx14_right_arm_joint3",
    "idx15_right_arm_joint4",
    "idx16_right_arm_joint5",
    "idx17_right_arm_joint6",
    "idx18_right_arm_joint7",
];
pub const LEFT_FLANGE: &str = "arm_left_link7";
pub const RIGHT_FLANGE: &str = "arm_right_link7";
/// Finger joints of our gripper (prismatic, opening per finger in metres).
pub const LEFT_FINGERS: [&str; 2] = ["left_finger_a_joint", "left_finger_b_joint"];
pub const RIGHT_FINGERS: [&str; 2] = ["right_finger_a_joint", "right_finger_b_joint"];
/// Max opening of one finger from the centre line.
pub const FINGER_OPEN: f64 = 0.06;
/// Tool centre point along the flange z axis (between the finger tips), m.
pub const TCP_OFFSET: f64 = 0.143;
/// Camera links (OpenCV optical frames) in view order head, hand_left, hand_right.
pub const CAMERA_LINKS: [&str; 3] = ["head_camera_link", "hand_left_camera_link", "hand_right_camera_link"];

const PI: f64 = std::f64::consts::PI;

fn j(name: &str, kind: JointKind, parent: &str, child: &str, xyz: [f64; 3], rpy: [f64; 3], lim: (f64, f64)) -> Joint {
    Joint {
        name: name.into(),
        kind,
        parent: parent.into(),
        child: child.into(),
        xyz,
        rpy,
        axis: [0.0, 0.0, 1.0],
        lower: lim.0,
        upper: lim.1,
    }
}

fn rpy_of(m: Matrix3<f64>) -> [f64; 3] {
    let r = Rotation3::from_matrix(&m);
    let (a, b, c) = r.euler_angles();
    [a, b, c]
}

/// Camera mounts (mount link → camera optical frame), from the measured AgiBot extrinsics:
/// head on `head_pitch_link`, wrists on the flanges with a ~26° tilt about the flange x axis.
pub fn camera_mounts() -> [(&'static str, &'static str, Pose); 3] {
    let head_r = Matrix3::new(0.007, 0.007, 1.0, 0.018, 1.0, -0.007, -1.0, 0.018, 0.007);
    let head = Pose::from_parts(
        Translation3::new(0.094, -0.0545, -0.0161),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(&head_r)),
    );
    let tilt = UnitQuaternion::from_euler_angles(-26f64.to_radians(), 0.0, 0.0);
    let left = Pose::from_parts(Translation3::new(-0.005, -0.068, 0.051), tilt);
    let right = Pose::from_parts(Translation3::new(-0.007, -0.063, 0.047), tilt);
    [
        ("head_pitch_link", CAMERA_LINKS[0], head),
        ("arm_left_link7", CAMERA_LINKS[1], left),
        ("arm_right_link7", CAMERA_LINKS[2], right),
    ]
}

fn cyl(r: f64, len: f64, z: f64, rgba: [f64; 4]) -> Visual {
    Visual {
        origin_xyz: [0.0, 0.0, z],
        origin_rpy: [0.0; 3],
        geometry: Geometry::Cylinder { radius: r, length: len },
        rgba,
    }
}
fn cyl_y(r: f64, len: f64, y: f64, rgba: [f64; 4]) -> Visual {
    Visual {
        origin_xyz: [0.0, y, 0.0],
        origin_rpy: [PI / 2.0, 0.0, 0.0],
        geometry: Geometry::Cylinder { radius: r, length: len },
        rgba,
    }
}
fn bx(size: [f64; 3], xyz: [f64; 3], rgba: [f64; 4]) -> Visual {
    Visual { origin_xyz: xyz, origin_rpy: [0.0; 3], geometry: Geometry::Box { size }, rgba }
}

/// The G1 with gripper and cameras.
pub fn robot() -> Robot {
    use JointKind::*;
    let mut joints = vec![
        j(WAIST_LIFT, Prismatic, "base_link", "waist_lift_link", [0.0, 0.0, 0.3485], [0.0; 3], (0.0, 0.55)),
        j(
            WAIST_PITCH,
            Revolute,
            "waist_lift_link",
            "waist_pitch_link",
            [0.131, 0.0, 0.0],
            [-1.5708, 0.0, 0.0],
            (0.0, 1.5708),
        ),
        j(
            HEAD_YAW,
            Revolute,
            "waist_pitch_link",
            "head_yaw_link",
            [0.0, -0.441, 0.0],
            [1.5708, 0.0, 0.0],
            (-1.5708, 1.5708),
        ),
        j(
            HEAD_PITCH,
            Revolute,
            "head_yaw_link",
            "head_pitch_link",
            [0.050238, 0.0, 0.060065],
            [-1.5708, 0.0, 0.0],
            (-0.3488, 0.5236),
        ),
        j(
            "idx99_arm_base_joint",
            Fixed,
            "waist_pitch_link",
            "arm_base_link",
            [0.0, -0.305, 0.0],
            [1.5708, 0.0, 0.0],
            (0.0, 0.0),
        ),
        j(
            "arm_left_base_joint",
            Fixed,
            "arm_base_link",
            "arm_left_base_link",
            [0.0, 0.025, 0.0],
            [-1.5708, 0.0, 0.0],
            (0.0, 0.0),
        ),
        j(
            "arm_right_base_joint",
            Fixed,
            "arm_base_link",
            "arm_right_base_link",
            [0.0, -0.025, 0.0],
            [-1.5707927, -2.65e-6, 3.1415927],
            (0.0, 0.0),
        ),
    ];
    let lims =
        [(-3.14, 3.14), (-2.09, 2.09), (-3.14, 3.14), (-1.48, 1.48), (-3.14, 3.14), (-1.74, 1.74), (-3.14, 3.14)];
    for (side, names) in [("left", LEFT_JOINTS), ("right", RIGHT_JOINTS)] {
        let (j1z, j2rpy, j3rpy) = if side == "left" {
            (0.1859, [-1.5708, 0.0, 1.5708], [-1.5707927, 1.5707927, 3.1415927])
        } else {
            (0.188, [-1.5708, 0.0, -1.5708], [-1.5707927, -1.5707927, 3.1415927])
        };
        let origins: [([f64; 3], [f64; 3]); 7] = [
            ([0.0, 0.0, j1z], [0.0; 3]),
            ([0.0; 3], j2rpy),
            ([0.0, -0.305, 0.0], j3rpy),
            ([0.0; 3], [-1.5708, 0.0, 3.1415853]),
            ([0.0, -0.1975, 0.0], [-1.5708, 0.0, -3.1415853]),
            ([0.0; 3], [-1.5708, 0.0, 0.0]),
            ([0.0, -0.1805, 0.0], [1.5708, 0.0, 0.0]),
        ];
        for (k, (xyz, rpy)) in origins.iter().enumerate() {
            let parent = if k == 0 { format!("arm_{side}_base_link") } else { format!("arm_{side}_link{k}") };
            joints.push(j(names[k], Revolute, &parent, &format!("arm_{side}_link{}", k + 1), *xyz, *rpy, lims[k]));
        }
        let yaw = if side == "left" { -0.5236 } else { 0.5236 };
        joints.push(j(
            &format!("{side}_hand_joint"),
            Fixed,
            &format!("arm_{side}_link7"),
            &format!("hand_{side}_base_link"),
            [0.0; 3],
            [0.0, 0.0, yaw],
            (0.0, 0.0),
        ));
        let fingers = if side == "left" { LEFT_FINGERS } else { RIGHT_FINGERS };
        for (f, sign) in fingers.iter().zip([1.0, -1.0]) {
            let mut fj = j(
                f,
                Prismatic,
                &format!("hand_{side}_base_link"),
                &f.replace("_joint", "_link"),
                [0.0, 0.0, 0.09],
                [0.0; 3],
                (0.0, FINGER_OPEN),
            );
            fj.axis = [0.0, sign, 0.0];
            joints.push(fj);
        }
    }
    for (parent, child, mount) in camera_mounts() {
        let t = mount.translation.vector;
        joints.push(j(
            &format!("{child}_joint"),
            Fixed,
            parent,
            child,
            [t.x, t.y, t.z],
            rpy_of(mount.rotation.to_rotation_matrix().into_inner()),
            (0.0, 0.0),
        ));
    }

    let grey = [0.72, 0.73, 0.75, 1.0];
    let dark = [0.18, 0.19, 0.21, 1.0];
    let white = [0.9, 0.9, 0.88, 1.0];
    let mut links: Vec<Link> = vec![
        Link { name: "base_link".into(), visuals: vec![bx([0.5, 0.5, 0.3], [-0.05, 0.0, 0.15], dark)] },
        Link { name: "waist_lift_link".into(), visuals: vec![bx([0.16, 0.22, 0.5], [0.05, 0.0, -0.1], grey)] },
        Link { name: "waist_pitch_link".into(), visuals: vec![bx([0.2, 0.16, 0.2], [0.0, -0.22, 0.0], white)] },
        Link { name: "head_yaw_link".into(), visuals: vec![] },
        Link { name: "head_pitch_link".into(), visuals: vec![bx([0.12, 0.16, 0.08], [0.02, 0.0, 0.0], dark)] },
        Link { name: "arm_base_link".into(), visuals: vec![] },
    ];
    for side in ["left", "right"] {
        links.push(Link { name: format!("arm_{side}_base_link"), visuals: vec![cyl(0.055, 0.12, 0.09, grey)] });
        links.push(Link { name: format!("arm_{side}_link1"), visuals: vec![] });
        links.push(Link { name: format!("arm_{side}_link2"), visuals: vec![cyl_y(0.05, 0.305, -0.1525, white)] });
        links.push(Link { name: format!("arm_{side}_link3"), visuals: vec![] });
        links.push(Link { name: format!("arm_{side}_link4"), visuals: vec![cyl_y(0.045, 0.1975, -0.099, white)] });
        links.push(Link { name: format!("arm_{side}_link5"), visuals: vec![] });
        links.push(Link { name: format!("arm_{side}_link6"), visuals: vec![cyl_y(0.04, 0.1805, -0.09, grey)] });
        links.push(Link { name: format!("arm_{side}_link7"), visuals: vec![cyl(0.04, 0.03, 0.015, dark)] });
        links.push(Link {
            name: format!("hand_{side}_base_link"),
            visuals: vec![bx([0.045, 0.07, 0.04], [0.0, 0.0, 0.065], dark)],
        });
        links.push(Link {
            name: format!("{side}_finger_a_link"),
            visuals: vec![bx([0.016, 0.01, 0.07], [0.0, 0.005, 0.035], grey)],
        });
        links.push(Link {
            name: format!("{side}_finger_b_link"),
            visuals: vec![bx([0.016, 0.01, 0.07], [0.0, -0.005, 0.035], grey)],
        });
    }
    for c in CAMERA_LINKS {
        links.push(Link { name: c.into(), visuals: vec![] });
    }
    Robot { name: "r2e2r_g1_synthetic".into(), root: "base_link".into(), links, joints }
}

/// Joint values from the AgiBot-World arrays of one frame.
pub fn joint_values(arms: &[f64], head: [f64; 2], waist: [f64; 2], gripper: [f64; 2]) -> JointValues {
    let mut q = JointValues::new();
    for k in 0..7 {
        q.insert(LEFT_JOINTS[k].into(), arms[k]);
        q.insert(RIGHT_JOINTS[k].into(), arms[7 + k]);
    }
    q.insert(HEAD_YAW.into(), head[0]);
    q.insert(HEAD_PITCH.into(), head[1]);
    q.insert(WAIST_PITCH.into(), waist[0]);
    q.insert(WAIST_LIFT.into(), waist[1]);
    for (fingers, g) in [(LEFT_FINGERS, gripper[0]), (RIGHT_FINGERS, gripper[1])] {
        let open = finger_opening(g);
        for f in fingers {
            q.insert(f.into(), open);
        }
    }
    q
}

/// Share of `FINGER_OPEN` the fingers travel over the state range 0 … 120: our gripper closes
/// to 0.6 × its opening, so holding a synthetic mug reads as the release's grippers
/// do when they hold an object (75–120 for the synthetic mugs' 3.5–4.5 cm radii; 0 ≈ open …
/// ~120 ≈ closed).
pub const FINGER_STROKE: f64 = 0.4;

/// Finger opening (m) for a gripper state 0 (open) … 120 (closed, the release's units).
pub fn finger_opening(gripper_state: f64) -> f64 {
    FINGER_OPEN * (1.0 - FINGER_STROKE * (gripper_state / 120.0).clamp(0.0, 1.0))
}

/// The gripper state (0 … 120) at which the fingers are `opening` (m) apart from the centre.
pub fn gripper_state(opening: f64) -> f64 {
    (120.0 * (1.0 - opening / FINGER_OPEN) / FINGER_STROKE).clamp(0.0, 120.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Flange positions from the spec (GE-Sim-V2 demo frame 0, FK of the OpenDriveLab URDF).
    #[test]
    fn gripper_states_use_the_release_range() {
        for s in [0.0, 30.0, 75.0, 120.0] {
            assert!((gripper_state(finger_opening(s)) - s).abs() < 1e-9);
        }
        assert_eq!(finger_opening(0.0), FINGER_OPEN);
        // Holding the synthetic mugs (radius 3.5–4.5 cm) reads like the release's held objects.
        let (wide, narrow) = (gripper_state(0.045), gripper_state(0.035));
        assert!((74.0..80.0).contains(&wide) && narrow == 120.0, "{wide} {narrow}");
    }

    #[test]
    fn fk_matches_reference_flange_positions() {
        let l = [-1.0610, 0.6017, 0.2783, -1.2697, 0.7225, 1.4796, -0.1850];
        let r = [1.0736, -0.6105, -0.2793, 1.2836, -0.7302, -1.4487, 0.1876];
        let arms: Vec<f64> = l.iter().chain(r.iter()).copied().collect();
        let q = joint_values(&arms, [0.0, 0.4363], [0.5061, 0.27], [0.0, 0.0]);
        let rob = robot();
        let lp = rob.link_pose(&q, LEFT_FLANGE).unwrap().translation.vector;
        let rp = rob.link_pose(&q, RIGHT_FLANGE).unwrap().translation.vector;
        // The reference is quoted to 4 decimals; inputs too, so allow 2 mm.
        for (got, want) in [(lp, [0.6010, 0.3058, 0.7494]), (rp, [0.6068, -0.3039, 0.7536])] {
            for k in 0..3 {
                assert!((got[k] - want[k]).abs() < 2e-3, "got {got:?} want {want:?}");
            }
        }
        let all = rob.fk(&q);
        assert!((all[LEFT_FLANGE].translation.vector - lp).norm() < 1e-12);
    }
}
