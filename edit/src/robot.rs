//! The robot as the editor sees it: its URDF (or the built-in G1), the joints of each 7-DoF arm,
//! the IK link, the arm links that are removed from the source cloud and re-rendered at the new
//! joints, the gripper links, and every link's triangles in its own frame (URDF primitives
//! tessellated, meshes loaded from STL, OBJ or COLLADA).
//!
//! Two namings are built in: `g1`, the Genie G1 of the AgiBot-World release (`idx05_left_arm_joint1`
//! …, flange `arm_left_link7`; our synthetic world uses it), and `a2d`, the authors' A2D naming
//! (`Joint1_l…Joint7_l`, IK chain `base_link_l → left_base_link`, links `Link1_l…Link7_l`), which
//! needs their URDF (`A2D_fixed_hw.urdf`, not public) given by `urdf = …`.

use crate::EditError;
use data::geom::Pose;
use data::robot::{Geometry, JointValues, Robot, g1};
use nalgebra::Point3;
use serde::Deserialize;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

pub type Tri = [Point3<f64>; 3];

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotConfig {
    /// `g1` or `a2d`: the naming of joints and links.
    #[serde(default = "default_preset")]
    pub preset: String,
    /// URDF file; without it the built-in G1 is used (preset `g1` only).
    #[serde(default)]
    pub urdf: Option<PathBuf>,
}

fn default_preset() -> String {
    "g1".into()
}

impl Default for RobotConfig {
    fn default() -> Self {
        RobotConfig { preset: default_preset(), urdf: None }
    }
}

/// Names of one arm's parts.
#[derive(Clone, Debug)]
pub struct ArmNames {
    pub joints: Vec<String>,
    /// The link whose pose `state/end` records and IK solves for.
    pub ee_link: String,
    /// Links removed from the source cloud and re-rendered (the moving arm, not the gripper).
    pub arm_links: Vec<String>,
    /// Gripper links: their points move rigidly with the end effector.
    pub gripper_links: Vec<String>,
    /// Prismatic finger joints, opened by `finger_opening(gripper_state)` (empty if none).
    pub finger_joints: Vec<String>,
    /// Tool centre point in the IK link's frame (m).
    pub tcp: [f64; 3],
}

pub struct RobotModel {
    pub robot: Robot,
    pub preset: String,
    /// [left, right].
    pub arms: [ArmNames; 2],
    /// [yaw, pitch] and [pitch, lift] joint names (AgiBot `state/head`, `state/waist` order).
    pub head_joints: [String; 2],
    pub waist_joints: [String; 2],
    /// Link → triangles in the link frame (all visuals).
    pub link_tris: HashMap<String, Vec<Tri>>,
}

fn names(prefix: &str, range: std::ops::RangeInclusive<usize>, suffix: &str) -> Vec<String> {
    range.map(|k| format!("{prefix}{k}{suffix}")).collect()
}

impl RobotModel {
    pub fn load(cfg: &RobotConfig, base_dir: &Path) -> Result<RobotModel, EditError> {
        let (robot, urdf_dir) = match &cfg.urdf {
            Some(p) => {
                let p = if p.is_absolute() { p.clone() } else { base_dir.join(p) };
                (data::robot::urdf::read_urdf(&p)?, p.parent().map(Path::to_path_buf))
            }
            None if cfg.preset == "g1" => (g1::robot(), None),
            None => {
                return Err(EditError::Config(format!(
                    "robot.preset = \"{}\" needs robot.urdf (only the G1 is built in)",
                    cfg.preset
                )));
            }
        };
        Self::from_robot(robot, &cfg.preset, urdf_dir.as_deref())
    }

    pub fn from_robot(robot: Robot, preset: &str, urdf_dir: Option<&Path>) -> Result<RobotModel, EditError> {
        let (arms, head_joints, waist_joints) = match preset {
            "g1" => {
                let arm = |side: &str, joints: [&str; 7], ee: &str, fingers: [&str; 2]| ArmNames {
                    joints: joints.iter().map(|s| s.to_string()).collect(),
                    ee_link: ee.into(),
                    arm_links: names(&format!("arm_{side}_link"), 1..=7, ""),
                    gripper_links: vec![
                        format!("hand_{side}_base_link"),
                        format!("{side}_finger_a_link"),
                        format!("{side}_finger_b_link"),
                    ],
                    finger_joints: fingers.iter().map(|s| s.to_string()).collect(),
                    tcp: [0.0, 0.0, g1::TCP_OFFSET],
                };
                (
                    [
                        arm("left", g1::LEFT_JOINTS, g1::LEFT_FLANGE, g1::LEFT_FINGERS),
                        arm("right", g1::RIGHT_JOINTS, g1::RIGHT_FLANGE, g1::RIGHT_FINGERS),
                    ],
                    [g1::HEAD_YAW.to_string(), g1::HEAD_PITCH.to_string()],
                    [g1::WAIST_PITCH.to_string(), g1::WAIST_LIFT.to_string()],
                )
            }
            "a2d" => {
                let arm = |s: &str, side: &str, hand: &str| ArmNames {
                    joints: names("Joint", 1..=7, &format!("_{s}")),
                    ee_link: format!("{side}_base_link"),
                    arm_links: names("Link", 1..=7, &format!("_{s}")),
                    gripper_links: [
                        "Left_00_Link",
                        "Left_01_Link",
                        "Left_2_Link",
                        "Left_Pad_Link",
                        "Left_Support_Link",
                        "Right_00_Link",
                        "Right_01_Link",
                        "Right_2_Link",
                        "Right_Pad_Link",
                        "Right_Support_Link",
                        "base_link",
                    ]
                    .iter()
                    .map(|l| format!("{hand}_{l}"))
                    .collect(),
                    finger_joints: vec![],
                    // The authors' `Gripper2EEFCvt`: the tip 0.23 m along the gripper base's z.
                    tcp: [0.0, 0.0, 0.23],
                };
                (
                    [arm("l", "left", "left"), arm("r", "right", "right")],
                    ["joint_head_yaw".to_string(), "joint_head_pitch".to_string()],
                    ["joint_body_pitch".to_string(), "joint_lift_body".to_string()],
                )
            }
            o => return Err(EditError::Config(format!("robot.preset `{o}` is not known (g1, a2d)"))),
        };
        for arm in &arms {
            for j in &arm.joints {
                if robot.joint(j).is_none() {
                    return Err(EditError::Config(format!(
                        "robot `{}` has no joint `{j}` (preset {preset})",
                        robot.name
                    )));
                }
            }
            if robot.link_pose(&JointValues::new(), &arm.ee_link).is_none() {
                return Err(EditError::Config(format!(
                    "robot `{}` has no link `{}` reachable from the root (preset {preset})",
                    robot.name, arm.ee_link
                )));
            }
        }
        let link_tris = link_triangles(&robot, urdf_dir)?;
        Ok(RobotModel { robot, preset: preset.into(), arms, head_joints, waist_joints, link_tris })
    }

    /// Joint values of one frame: 14 arm joints (left 7, right 7), head [yaw, pitch], waist
    /// [pitch, lift], gripper states [left, right] in 0 (open) … 120 (closed).
    pub fn values(&self, arms: &[f64; 14], head: [f64; 2], waist: [f64; 2], gripper: [f64; 2]) -> JointValues {
        let mut q = JointValues::new();
        for (a, arm) in self.arms.iter().enumerate() {
            for (k, j) in arm.joints.iter().enumerate() {
                q.insert(j.clone(), arms[7 * a + k]);
            }
            for f in &arm.finger_joints {
                q.insert(f.clone(), g1::finger_opening(gripper[a]));
            }
        }
        for k in 0..2 {
            q.insert(self.head_joints[k].clone(), head[k]);
            q.insert(self.waist_joints[k].clone(), waist[k]);
        }
        q
    }

    /// World pose of arm `a`'s IK link.
    pub fn ee_pose(&self, q: &JointValues, a: usize) -> Pose {
        self.robot.link_pose(q, &self.arms[a].ee_link).expect("checked at load")
    }

    /// The 7 joint values of arm `a` from a joint map.
    pub fn arm_q(&self, q: &JointValues, a: usize) -> [f64; 7] {
        std::array::from_fn(|k| q.get(&self.arms[a].joints[k]).copied().unwrap_or(0.0))
    }

    /// World-frame triangles of `links` at joint values `q`, each tagged with its link's index in
    /// `links`.
    pub fn posed_triangles(&self, q: &JointValues, links: &[String]) -> Vec<(Tri, u16)> {
        let fk = self.robot.fk(q);
        let mut out = vec![];
        for (i, l) in links.iter().enumerate() {
            let (Some(p), Some(tris)) = (fk.get(l), self.link_tris.get(l)) else { continue };
            out.extend(tris.iter().map(|t| (t.map(|v| p * v), i as u16)));
        }
        out
    }
}

/// Every link's visuals as triangles in the link frame (primitives tessellated, meshes loaded
/// once per file and scaled).
pub fn link_triangles(robot: &Robot, urdf_dir: Option<&Path>) -> Result<HashMap<String, Vec<Tri>>, EditError> {
    let mut link_tris = HashMap::new();
    let mut cache: HashMap<PathBuf, Vec<Tri>> = HashMap::new();
    for link in &robot.links {
        let mut tris = vec![];
        for v in &link.visuals {
            let local: Vec<Tri> = match &v.geometry {
                Geometry::Box { size } => data::synth::mesh::cuboid(*size),
                Geometry::Cylinder { radius, length } => {
                    data::synth::mesh::cylinder(*radius, *length, 16, (true, true))
                }
                Geometry::Sphere { radius } => data::synth::mesh::sphere(*radius, 8),
                Geometry::Mesh { filename, scale } => {
                    let path = resolve_mesh(filename, urdf_dir);
                    if !cache.contains_key(&path) {
                        cache.insert(path.clone(), load_mesh(&path)?);
                    }
                    cache[&path]
                        .iter()
                        .map(|t| t.map(|p| Point3::new(p.x * scale[0], p.y * scale[1], p.z * scale[2])))
                        .collect()
                }
            };
            let o = v.origin();
            tris.extend(local.into_iter().map(|t| t.map(|p| o * p)));
        }
        link_tris.insert(link.name.clone(), tris);
    }
    Ok(link_tris)
}

fn resolve_mesh(filename: &str, urdf_dir: Option<&Path>) -> PathBuf {
    let f = filename.strip_prefix("file://").unwrap_or(filename);
    if let Some(rest) = f.strip_prefix("package://") {
        // package://<pkg>/<path>: look beside the URDF, then one level up (ROS package layout).
        let rel = rest.split_once('/').map(|(_, r)| r).unwrap_or(rest);
        if let Some(d) = urdf_dir {
            for cand in [d.join(rel), d.join("..").join(rel), d.join(rest)] {
                if cand.exists() {
                    return cand;
                }
            }
            return d.join(rel);
        }
        return PathBuf::from(rel);
    }
    let p = PathBuf::from(f);
    match urdf_dir {
        Some(d) if p.is_relative() => d.join(p),
        _ => p,
    }
}

/// Triangles of a mesh file (STL, OBJ, DAE), in the file's units.
pub fn load_mesh(path: &Path) -> Result<Vec<Tri>, EditError> {
    let scene = mesh_loader::Loader::default()
        .merge_meshes(true)
        .load(path)
        .map_err(|e| EditError::Mesh(path.into(), e.to_string()))?;
    let mut out = vec![];
    for m in &scene.meshes {
        for f in &m.faces {
            let v = |i: u32| m.vertices.get(i as usize).map(|p| Point3::new(p[0] as f64, p[1] as f64, p[2] as f64));
            match (v(f[0]), v(f[1]), v(f[2])) {
                (Some(a), Some(b), Some(c)) => out.push([a, b, c]),
                _ => {
                    return Err(EditError::Mesh(
                        path.into(),
                        format!("face {f:?} indexes past {} vertices", m.vertices.len()),
                    ));
                }
            }
        }
    }
    if out.is_empty() {
        return Err(EditError::Mesh(path.into(), "no triangles".into()));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a2d_naming_drives_the_same_kinematics() {
        // The G1 renamed to the authors' A2D names gives the same FK through the a2d preset.
        let mut xml = data::robot::urdf::to_urdf(&g1::robot());
        for side in ["left", "right"] {
            let s = &side[..1];
            for k in (1..=7).rev() {
                xml = xml.replace(
                    &format!("idx{:02}_{side}_arm_joint{k}", if side == "left" { 4 + k } else { 11 + k }),
                    &format!("Joint{k}_{s}"),
                );
                xml = xml.replace(&format!("arm_{side}_link{k}\""), &format!("Link{k}_{s}\""));
            }
            xml = xml.replace(&format!("hand_{side}_base_link"), &format!("{side}_base_link"));
        }
        for (a, b) in [
            (g1::HEAD_YAW, "joint_head_yaw"),
            (g1::HEAD_PITCH, "joint_head_pitch"),
            (g1::WAIST_PITCH, "joint_body_pitch"),
            (g1::WAIST_LIFT, "joint_lift_body"),
        ] {
            xml = xml.replace(a, b);
        }
        let a2d_robot = data::robot::urdf::parse_urdf(&xml, Path::new("a2d.urdf")).unwrap();
        let mut a2d = RobotModel::from_robot(a2d_robot, "a2d", None).unwrap();
        a2d.arms[0].ee_link = "Link7_l".into();
        a2d.arms[1].ee_link = "Link7_r".into();
        let g = RobotModel::from_robot(g1::robot(), "g1", None).unwrap();
        let arms: [f64; 14] = std::array::from_fn(|k| 0.1 * k as f64 - 0.6);
        let (qa, qg) =
            (a2d.values(&arms, [0.0, 0.4], [0.5, 0.27], [0.0; 2]), g.values(&arms, [0.0, 0.4], [0.5, 0.27], [0.0; 2]));
        for a in 0..2 {
            let d = (a2d.ee_pose(&qa, a).to_homogeneous() - g.ee_pose(&qg, a).to_homogeneous()).norm();
            assert!(d < 1e-12, "arm {a}: {d}");
            assert_eq!(a2d.arm_q(&qa, a), g.arm_q(&qg, a));
        }
        assert!(!a2d.posed_triangles(&qa, &a2d.arms[1].arm_links).is_empty());
        // Wrong preset for the robot: a clear error naming the joint.
        let e = RobotModel::from_robot(g1::robot(), "a2d", None).err().unwrap().to_string();
        assert!(e.contains("Joint1_l"), "{e}");
    }

    #[test]
    fn meshes_load_from_stl_obj_and_dae_with_scale_and_origin() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("t.obj"), "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\n").unwrap();
        // ASCII STL, one triangle.
        std::fs::write(dir.path().join("t.stl"), "solid t\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 2 0 0\nvertex 0 2 0\nendloop\nendfacet\nendsolid t\n").unwrap();
        let urdf = r#"<robot name="m"><link name="a"><visual><origin xyz="0 0 1" rpy="0 0 0"/><geometry><mesh filename="package://pkg/t.obj" scale="0.5 0.5 0.5"/></geometry></visual></link>
<link name="b"><visual><geometry><mesh filename="t.stl"/></geometry></visual></link>
<joint name="j" type="fixed"><parent link="a"/><child link="b"/></joint></robot>"#;
        std::fs::write(dir.path().join("m.urdf"), urdf).unwrap();
        let robot = data::robot::urdf::read_urdf(&dir.path().join("m.urdf")).unwrap();
        let tris = link_triangles(&robot, Some(dir.path())).unwrap();
        // OBJ: two faces, scaled by 0.5 and lifted by the visual origin.
        assert_eq!(tris["a"].len(), 2);
        assert_eq!(tris["a"][0][1], Point3::new(0.5, 0.0, 1.0));
        assert_eq!(tris["b"][0][1], Point3::new(2.0, 0.0, 0.0));
        // COLLADA (one triangle).
        let dae = r##"<?xml version="1.0"?>
<COLLADA xmlns="http://www.collada.org/2005/11/COLLADASchema" version="1.4.1">
<library_geometries><geometry id="g"><mesh>
<source id="p"><float_array id="pa" count="9">0 0 0 3 0 0 0 3 0</float_array>
<technique_common><accessor source="#pa" count="3" stride="3"><param name="X" type="float"/><param name="Y" type="float"/><param name="Z" type="float"/></accessor></technique_common></source>
<vertices id="v"><input semantic="POSITION" source="#p"/></vertices>
<triangles count="1"><input semantic="VERTEX" source="#v" offset="0"/><p>0 1 2</p></triangles>
</mesh></geometry></library_geometries>
<library_visual_scenes><visual_scene id="s"><node><instance_geometry url="#g"/></node></visual_scene></library_visual_scenes>
<scene><instance_visual_scene url="#s"/></scene>
</COLLADA>"##;
        std::fs::write(dir.path().join("t.dae"), dae).unwrap();
        let t = load_mesh(&dir.path().join("t.dae")).unwrap();
        assert_eq!(t.len(), 1);
        assert!(t[0].iter().any(|p| (p.x - 3.0).abs() < 1e-6));
        let e = load_mesh(&dir.path().join("missing.stl")).unwrap_err().to_string();
        assert!(e.contains("missing.stl"), "{e}");
    }
}
