//! URDF emission and parsing (joints with origins/axes/limits, links with primitive visuals;
//! mesh visuals are kept by file name; the editing renderer loads STL/OBJ/DAE).

use super::{Geometry, Joint, JointKind, Link, Robot, Visual};
use crate::error::{DataError, Result};
use std::fmt::Write;
use std::path::Path;

fn v3(v: [f64; 3]) -> String {
    format!("{} {} {}", v[0], v[1], v[2])
}

/// Serialize a robot as URDF XML.
pub fn to_urdf(r: &Robot) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "<?xml version=\"1.0\"?>\n<robot name=\"{}\">", r.name);
    for l in &r.links {
        let _ = writeln!(s, "  <link name=\"{}\">", l.name);
        for v in &l.visuals {
            let g = match &v.geometry {
                Geometry::Box { size } => format!("<box size=\"{}\"/>", v3(*size)),
                Geometry::Cylinder { radius, length } => format!("<cylinder radius=\"{radius}\" length=\"{length}\"/>"),
                Geometry::Sphere { radius } => format!("<sphere radius=\"{radius}\"/>"),
                Geometry::Mesh { filename, scale } => {
                    format!("<mesh filename=\"{filename}\" scale=\"{}\"/>", v3(*scale))
                }
            };
            let c = v.rgba;
            for tag in ["visual", "collision"] {
                let _ = writeln!(
                    s,
                    "    <{tag}>\n      <origin xyz=\"{}\" rpy=\"{}\"/>\n      <geometry>{g}</geometry>",
                    v3(v.origin_xyz),
                    v3(v.origin_rpy)
                );
                if tag == "visual" {
                    let _ = writeln!(
                        s,
                        "      <material name=\"\"><color rgba=\"{} {} {} {}\"/></material>",
                        c[0], c[1], c[2], c[3]
                    );
                }
                let _ = writeln!(s, "    </{tag}>");
            }
        }
        let _ = writeln!(s, "  </link>");
    }
    for j in &r.joints {
        let kind = match j.kind {
            JointKind::Revolute => "revolute",
            JointKind::Prismatic => "prismatic",
            JointKind::Fixed => "fixed",
        };
        let _ = writeln!(s, "  <joint name=\"{}\" type=\"{kind}\">", j.name);
        let _ = writeln!(s, "    <parent link=\"{}\"/>\n    <child link=\"{}\"/>", j.parent, j.child);
        let _ = writeln!(s, "    <origin xyz=\"{}\" rpy=\"{}\"/>", v3(j.xyz), v3(j.rpy));
        if j.kind != JointKind::Fixed {
            let _ = writeln!(
                s,
                "    <axis xyz=\"{}\"/>\n    <limit lower=\"{}\" upper=\"{}\" effort=\"100\" velocity=\"3\"/>",
                v3(j.axis),
                j.lower,
                j.upper
            );
        }
        let _ = writeln!(s, "  </joint>");
    }
    s.push_str("</robot>\n");
    s
}

fn parse_v3(path: &Path, what: &str, s: Option<&str>, default: [f64; 3]) -> Result<[f64; 3]> {
    let Some(s) = s else { return Ok(default) };
    let v: Vec<f64> = s
        .split_whitespace()
        .map(|x| x.parse::<f64>())
        .collect::<std::result::Result<_, _>>()
        .map_err(|_| DataError::invalid(path, format!("{what}: `{s}` is not three numbers")))?;
    if v.len() != 3 {
        return Err(DataError::invalid(path, format!("{what}: `{s}` is not three numbers")));
    }
    Ok([v[0], v[1], v[2]])
}

fn attr_f(path: &Path, n: roxmltree::Node, a: &str, what: &str) -> Result<f64> {
    n.attribute(a)
        .ok_or_else(|| DataError::missing(path, format!("{what}@{a}")))?
        .parse()
        .map_err(|_| DataError::invalid(path, format!("{what}@{a} is not a number")))
}

/// Parse URDF XML. `path` is used in error messages only.
pub fn parse_urdf(xml: &str, path: &Path) -> Result<Robot> {
    let doc = roxmltree::Document::parse(xml).map_err(|e| DataError::invalid(path, format!("not valid XML: {e}")))?;
    let root = doc.root_element();
    if root.tag_name().name() != "robot" {
        return Err(DataError::invalid(path, "root element is not <robot>"));
    }
    let mut links = vec![];
    for l in root.children().filter(|n| n.has_tag_name("link")) {
        let name = l.attribute("name").ok_or_else(|| DataError::missing(path, "link@name"))?.to_string();
        let mut visuals = vec![];
        for v in l.children().filter(|n| n.has_tag_name("visual")) {
            let what = format!("link {name} visual");
            let o = v.children().find(|n| n.has_tag_name("origin"));
            let g = v
                .children()
                .find(|n| n.has_tag_name("geometry"))
                .and_then(|g| g.children().find(|n| n.is_element()))
                .ok_or_else(|| DataError::missing(path, format!("{what}/geometry")))?;
            let geometry = match g.tag_name().name() {
                "box" => {
                    Geometry::Box { size: parse_v3(path, &format!("{what} box size"), g.attribute("size"), [0.0; 3])? }
                }
                "cylinder" => Geometry::Cylinder {
                    radius: attr_f(path, g, "radius", &what)?,
                    length: attr_f(path, g, "length", &what)?,
                },
                "sphere" => Geometry::Sphere { radius: attr_f(path, g, "radius", &what)? },
                "mesh" => Geometry::Mesh {
                    filename: g
                        .attribute("filename")
                        .ok_or_else(|| DataError::missing(path, format!("{what} mesh@filename")))?
                        .to_string(),
                    scale: parse_v3(path, &format!("{what} mesh scale"), g.attribute("scale"), [1.0; 3])?,
                },
                other => return Err(DataError::invalid(path, format!("{what}: geometry `{other}` is not supported"))),
            };
            let rgba = v
                .descendants()
                .find(|n| n.has_tag_name("color"))
                .and_then(|c| c.attribute("rgba"))
                .map(|s| s.split_whitespace().filter_map(|x| x.parse().ok()).collect::<Vec<f64>>())
                .filter(|c| c.len() == 4)
                .map(|c| [c[0], c[1], c[2], c[3]])
                .unwrap_or([0.7, 0.7, 0.7, 1.0]);
            visuals.push(Visual {
                origin_xyz: parse_v3(
                    path,
                    &format!("{what} origin xyz"),
                    o.and_then(|o| o.attribute("xyz")),
                    [0.0; 3],
                )?,
                origin_rpy: parse_v3(
                    path,
                    &format!("{what} origin rpy"),
                    o.and_then(|o| o.attribute("rpy")),
                    [0.0; 3],
                )?,
                geometry,
                rgba,
            });
        }
        links.push(Link { name, visuals });
    }
    let mut joints = vec![];
    for j in root.children().filter(|n| n.has_tag_name("joint")) {
        let name = j.attribute("name").ok_or_else(|| DataError::missing(path, "joint@name"))?.to_string();
        let kind = match j.attribute("type") {
            Some("revolute") | Some("continuous") => JointKind::Revolute,
            Some("prismatic") => JointKind::Prismatic,
            Some("fixed") => JointKind::Fixed,
            other => return Err(DataError::invalid(path, format!("joint {name}: type {other:?} is not supported"))),
        };
        let link_of = |tag: &str| -> Result<String> {
            j.children()
                .find(|n| n.has_tag_name(tag))
                .and_then(|n| n.attribute("link"))
                .map(str::to_string)
                .ok_or_else(|| DataError::missing(path, format!("joint {name}/{tag}@link")))
        };
        let o = j.children().find(|n| n.has_tag_name("origin"));
        let lim = j.children().find(|n| n.has_tag_name("limit"));
        let (lower, upper) = match (kind, lim, j.attribute("type")) {
            (_, _, Some("continuous")) => (-f64::INFINITY, f64::INFINITY),
            (JointKind::Fixed, _, _) => (0.0, 0.0),
            (_, Some(l), _) => (
                attr_f(path, l, "lower", &format!("joint {name} limit"))?,
                attr_f(path, l, "upper", &format!("joint {name} limit"))?,
            ),
            (_, None, _) => return Err(DataError::missing(path, format!("joint {name}/limit"))),
        };
        joints.push(Joint {
            name: name.clone(),
            kind,
            parent: link_of("parent")?,
            child: link_of("child")?,
            xyz: parse_v3(path, &format!("joint {name} origin xyz"), o.and_then(|o| o.attribute("xyz")), [0.0; 3])?,
            rpy: parse_v3(path, &format!("joint {name} origin rpy"), o.and_then(|o| o.attribute("rpy")), [0.0; 3])?,
            axis: parse_v3(
                path,
                &format!("joint {name} axis"),
                j.children().find(|n| n.has_tag_name("axis")).and_then(|a| a.attribute("xyz")),
                [1.0, 0.0, 0.0],
            )?,
            lower,
            upper,
        });
    }
    let children: std::collections::HashSet<&str> = joints.iter().map(|j| j.child.as_str()).collect();
    let root_link = links
        .iter()
        .find(|l| !children.contains(l.name.as_str()))
        .map(|l| l.name.clone())
        .ok_or_else(|| DataError::invalid(path, "no root link"))?;
    Ok(Robot { name: root.attribute("name").unwrap_or("robot").to_string(), root: root_link, links, joints })
}

pub fn read_urdf(path: &Path) -> Result<Robot> {
    let s = std::fs::read_to_string(path).map_err(|e| DataError::io(path, e))?;
    parse_urdf(&s, path)
}

pub fn write_urdf(path: &Path, r: &Robot) -> Result<()> {
    crate::atomic::write_bytes(path, to_urdf(r).as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::g1;

    #[test]
    fn emitted_urdf_parses_back_to_the_same_robot_and_fk() {
        let r = g1::robot();
        let back = parse_urdf(&to_urdf(&r), Path::new("g1.urdf")).unwrap();
        assert_eq!(back.joints.len(), r.joints.len());
        assert_eq!(back.links.len(), r.links.len());
        assert_eq!(back.root, "base_link");
        let mut q = g1::joint_values(&[0.3; 14], [0.1, 0.2], [0.4, 0.2], [30.0, 90.0]);
        q.insert(g1::LEFT_JOINTS[3].into(), -1.0);
        for link in [g1::LEFT_FLANGE, g1::RIGHT_FLANGE, g1::CAMERA_LINKS[0], "right_finger_b_link"] {
            let a = r.link_pose(&q, link).unwrap();
            let b = back.link_pose(&q, link).unwrap();
            assert!((a.to_homogeneous() - b.to_homogeneous()).norm() < 1e-9, "{link}");
        }
        // FK of the parsed URDF reproduces the spec's reference flange positions.
        let l = [-1.0610, 0.6017, 0.2783, -1.2697, 0.7225, 1.4796, -0.1850];
        let rr = [1.0736, -0.6105, -0.2793, 1.2836, -0.7302, -1.4487, 0.1876];
        let arms: Vec<f64> = l.iter().chain(rr.iter()).copied().collect();
        let q = g1::joint_values(&arms, [0.0, 0.4363], [0.5061, 0.27], [0.0, 0.0]);
        for (link, want) in [(g1::LEFT_FLANGE, [0.6010, 0.3058, 0.7494]), (g1::RIGHT_FLANGE, [0.6068, -0.3039, 0.7536])]
        {
            let got = back.link_pose(&q, link).unwrap().translation.vector;
            assert!((0..3).all(|k| (got[k] - want[k]).abs() < 2e-3), "{link}: {got:?}");
        }
        let e = parse_urdf("<robot><link name=\"a\"/><joint name=\"j\" type=\"revolute\"><parent link=\"a\"/><limit lower=\"-1\" upper=\"1\"/></joint></robot>", Path::new("bad.urdf")).unwrap_err().to_string();
        assert!(e.contains("bad.urdf") && e.contains("child"), "{e}");
    }
}
