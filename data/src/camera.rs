//! AgiBot-World camera parameter JSONs (`parameters/<task>/<episode>/[parameters/]camera/`).
//!
//! - `<cam>_intrinsic_params.json`: `{"intrinsic": {"fx","fy","ppx","ppy", ...}}` for the stored
//!   640×480 video; other keys (distortion, `cx`/`cy` aliases) are tolerated.
//! - `<cam>_extrinsic_params.json`: one `{"extrinsic": {"rotation_matrix", "translation_vector"}}`,
//!   the camera mount (camera → mounting link).
//! - `<cam>_extrinsic_params_aligned.json`: a list with one such entry per video frame,
//!   camera-to-base (c2w), OpenCV axes.

use crate::atomic::{read_json, write_json};
use crate::error::{DataError, Result};
use crate::geom::{Intrinsics, Pose, pose_from_rt, pose_to_rt};
use serde_json::{Value, json};
use std::path::Path;

/// The three colour cameras used by the pipeline, in the order used everywhere (head, left, right).
pub const CAMERAS: [&str; 3] = ["head", "hand_left", "hand_right"];

fn num(v: &Value, path: &Path, field: &str) -> Result<f64> {
    v.as_f64().ok_or_else(|| DataError::invalid(path, format!("field `{field}` is not a number")))
}

/// Read `<cam>_intrinsic_params.json`. `width`/`height` are those of the stored video.
pub fn read_intrinsics(path: &Path, width: u32, height: u32) -> Result<Intrinsics> {
    let v: Value = read_json(path)?;
    let k = v.get("intrinsic").ok_or_else(|| DataError::missing(path, "intrinsic"))?;
    let get = |names: &[&str]| -> Result<f64> {
        for n in names {
            if let Some(x) = k.get(*n) {
                return num(x, path, &format!("intrinsic.{n}"));
            }
        }
        Err(DataError::missing(path, format!("intrinsic.{}", names[0])))
    };
    let out = Intrinsics {
        fx: get(&["fx"])?,
        fy: get(&["fy"])?,
        ppx: get(&["ppx", "cx"])?,
        ppy: get(&["ppy", "cy"])?,
        width,
        height,
    };
    crate::error::check_finite(path, "intrinsic", &[out.fx, out.fy, out.ppx, out.ppy])?;
    if out.fx <= 0.0 || out.fy <= 0.0 {
        return Err(DataError::invalid(path, "intrinsic fx/fy must be positive"));
    }
    Ok(out)
}

pub fn write_intrinsics(path: &Path, k: &Intrinsics) -> Result<()> {
    write_json(path, &json!({"intrinsic": {"fx": k.fx, "fy": k.fy, "ppx": k.ppx, "ppy": k.ppy}}))
}

fn extrinsic_value(p: &Pose) -> Value {
    let (r, t) = pose_to_rt(p);
    json!({"extrinsic": {"rotation_matrix": r, "translation_vector": t}})
}

fn parse_extrinsic(v: &Value, path: &Path, at: &str) -> Result<Pose> {
    let e = v.get("extrinsic").ok_or_else(|| DataError::missing(path, format!("{at}extrinsic")))?;
    let r =
        e.get("rotation_matrix").ok_or_else(|| DataError::missing(path, format!("{at}extrinsic.rotation_matrix")))?;
    let t = e
        .get("translation_vector")
        .ok_or_else(|| DataError::missing(path, format!("{at}extrinsic.translation_vector")))?;
    let bad = |f: &str| {
        DataError::invalid(
            path,
            format!(
                "`{at}extrinsic.{f}` must be numbers of shape {}",
                if f == "translation_vector" { "[3]" } else { "[3][3]" }
            ),
        )
    };
    let rows = r.as_array().filter(|a| a.len() == 3).ok_or_else(|| bad("rotation_matrix"))?;
    let mut rm = [[0.0; 3]; 3];
    for (i, row) in rows.iter().enumerate() {
        let row = row.as_array().filter(|a| a.len() == 3).ok_or_else(|| bad("rotation_matrix"))?;
        for (j, x) in row.iter().enumerate() {
            rm[i][j] = x.as_f64().ok_or_else(|| bad("rotation_matrix"))?;
        }
    }
    let tv = t.as_array().filter(|a| a.len() == 3).ok_or_else(|| bad("translation_vector"))?;
    let mut tt = [0.0; 3];
    for (i, x) in tv.iter().enumerate() {
        tt[i] = x.as_f64().ok_or_else(|| bad("translation_vector"))?;
    }
    let flat: Vec<f64> = rm.iter().flatten().chain(tt.iter()).copied().collect();
    crate::error::check_finite(path, &format!("{at}extrinsic"), &flat)?;
    Ok(pose_from_rt(rm, tt))
}

/// Read a single-entry extrinsic JSON (the mount file).
pub fn read_extrinsic(path: &Path) -> Result<Pose> {
    let v: Value = read_json(path)?;
    parse_extrinsic(&v, path, "")
}

pub fn write_extrinsic(path: &Path, p: &Pose) -> Result<()> {
    write_json(path, &extrinsic_value(p))
}

/// Read a per-frame aligned extrinsics list (camera-to-base, one entry per frame).
pub fn read_extrinsics_aligned(path: &Path) -> Result<Vec<Pose>> {
    let v: Value = read_json(path)?;
    let list =
        v.as_array().ok_or_else(|| DataError::invalid(path, "expected a JSON list with one extrinsic per frame"))?;
    list.iter().enumerate().map(|(i, e)| parse_extrinsic(e, path, &format!("[{i}]."))).collect()
}

pub fn write_extrinsics_aligned(path: &Path, poses: &[Pose]) -> Result<()> {
    write_json(path, &Value::Array(poses.iter().map(extrinsic_value).collect()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    #[test]
    fn round_trips_and_errors_name_the_field() {
        let dir = tempfile::tempdir().unwrap();
        let k = Intrinsics { fx: 322.32, fy: 429.34, ppx: 324.36, ppy: 239.19, width: 640, height: 480 };
        let kp = dir.path().join("head_intrinsic_params.json");
        write_intrinsics(&kp, &k).unwrap();
        assert_eq!(read_intrinsics(&kp, 640, 480).unwrap(), k);

        let poses: Vec<Pose> = (0..4)
            .map(|i| {
                Pose::from_parts(
                    Translation3::new(0.1 * i as f64, 0.2, 1.0),
                    UnitQuaternion::from_euler_angles(0.1, 0.2 * i as f64, 0.3),
                )
            })
            .collect();
        let ep = dir.path().join("head_extrinsic_params_aligned.json");
        write_extrinsics_aligned(&ep, &poses).unwrap();
        let back = read_extrinsics_aligned(&ep).unwrap();
        for (a, b) in poses.iter().zip(&back) {
            assert!((a.to_homogeneous() - b.to_homogeneous()).norm() < 1e-12);
        }

        std::fs::write(&kp, r#"{"intrinsic": {"fx": 1.0, "fy": 2.0, "ppx": 3.0}}"#).unwrap();
        let e = read_intrinsics(&kp, 640, 480).unwrap_err().to_string();
        assert!(e.contains("head_intrinsic_params.json") && e.contains("intrinsic.ppy"), "{e}");

        std::fs::write(&ep, r#"[{"extrinsic": {"rotation_matrix": [[1,0,0],[0,1,0],[0,0,1]]}}]"#).unwrap();
        let e = read_extrinsics_aligned(&ep).unwrap_err().to_string();
        assert!(e.contains("[0].extrinsic.translation_vector"), "{e}");
    }
}
