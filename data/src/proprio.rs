//! `proprio_stats/<task>/<episode>/proprio_stats.h5` of the AgiBot-World raw release: every
//! dataset of the release schema (float64 payloads, empty float32 `(0,)` arrays for missing
//! signals, int64 `index` arrays for sparse action streams, int64 `timestamp` in ns).

use crate::error::{DataError, Result};
use crate::h5::{Array, H5File, H5Tree, H5Value};
use std::path::Path;

/// One action stream as stored: `values` has N rows, or M rows listed by `index`.
#[derive(Clone, Debug, PartialEq)]
pub struct ActionStream {
    pub values: Array<f64>,
    pub index: Vec<i64>,
}

#[derive(Clone, Debug, PartialEq)]
pub struct ProprioStats {
    /// Unix epoch nanoseconds, one per frame.
    pub timestamp: Vec<i64>,
    /// (N,14) rad: `[:, :7]` left joint1..7, `[:, 7:]` right.
    pub joint_position: Array<f64>,
    /// (N,14) motor steps, or empty.
    pub joint_current_value: Array<f64>,
    /// (N,2): left, right gripper, 0 ≈ open … ≈120 closed.
    pub effector_position: Array<f64>,
    /// (N,2,3) flange xyz in `base_link`, m.
    pub end_position: Array<f64>,
    /// (N,2,4) flange quaternion xyzw.
    pub end_orientation: Array<f64>,
    /// (N,2) [yaw, pitch] rad.
    pub head_position: Array<f64>,
    /// (N,2) [pitch rad, lift m].
    pub waist_position: Array<f64>,
    /// (N,3) or empty.
    pub robot_position: Array<f64>,
    /// (N,4) xyzw or empty.
    pub robot_orientation: Array<f64>,
    pub action_joint: ActionStream,
    /// Gripper command, 0 open … 1 closed.
    pub action_effector: ActionStream,
    pub action_end_position: ActionStream,
    /// Shares `action/end/index` with `action_end_position`.
    pub action_end_orientation: Array<f64>,
    pub action_head: ActionStream,
    pub action_waist: ActionStream,
    /// (N,2) [v_x m/s, yaw rate rad/s].
    pub action_robot_velocity: ActionStream,
}

/// Datasets the release keeps as empty float32 `(0,)` arrays.
const EMPTY: &[&str] = &[
    "state/joint/effort",
    "state/joint/velocity",
    "state/effector/force",
    "state/end/angular",
    "state/end/velocity",
    "state/end/wrench",
    "state/head/effort",
    "state/head/velocity",
    "state/waist/effort",
    "state/waist/velocity",
    "state/robot/orientation_drift",
    "state/robot/position_drift",
    "action/joint/effort",
    "action/joint/velocity",
    "action/effector/force",
    "action/robot/angular",
    "action/robot/orientation",
    "action/robot/position",
];

fn arr(a: &Array<f64>) -> H5Value {
    if a.is_empty() { H5Value::EmptyF32 } else { H5Value::F64(a.clone()) }
}
fn idx(v: &[i64]) -> H5Value {
    H5Value::I64(Array::new(vec![v.len()], v.to_vec()))
}

impl ProprioStats {
    pub fn len(&self) -> usize {
        self.joint_position.rows()
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    pub fn write(&self, path: &Path) -> Result<()> {
        self.to_tree().write(path)
    }

    /// The datasets `write` writes (so callers can add their own before writing).
    pub fn to_tree(&self) -> H5Tree {
        let mut t = H5Tree::default();
        t.insert("timestamp", idx(&self.timestamp));
        t.insert("state/joint/position", arr(&self.joint_position));
        t.insert("state/joint/current_value", arr(&self.joint_current_value));
        t.insert("state/effector/position", arr(&self.effector_position));
        t.insert("state/end/position", arr(&self.end_position));
        t.insert("state/end/orientation", arr(&self.end_orientation));
        t.insert("state/head/position", arr(&self.head_position));
        t.insert("state/waist/position", arr(&self.waist_position));
        t.insert("state/robot/position", arr(&self.robot_position));
        t.insert("state/robot/orientation", arr(&self.robot_orientation));
        for (name, s) in [
            ("joint", &self.action_joint),
            ("effector", &self.action_effector),
            ("head", &self.action_head),
            ("waist", &self.action_waist),
        ] {
            t.insert(&format!("action/{name}/position"), arr(&s.values));
            t.insert(&format!("action/{name}/index"), idx(&s.index));
        }
        t.insert("action/end/position", arr(&self.action_end_position.values));
        t.insert("action/end/orientation", arr(&self.action_end_orientation));
        t.insert("action/end/index", idx(&self.action_end_position.index));
        t.insert("action/robot/velocity", arr(&self.action_robot_velocity.values));
        t.insert("action/robot/index", idx(&self.action_robot_velocity.index));
        for e in EMPTY {
            t.insert(e, H5Value::EmptyF32);
        }
        t
    }

    /// Read and validate every dataset; all state arrays must have N = `len(state/joint/position)` rows.
    pub fn read(path: &Path) -> Result<ProprioStats> {
        let f = H5File::open(path)?;
        let jp = f.f64_shaped("state/joint/position", &[None, Some(14)])?;
        let n = jp.rows();
        let rows = |name: &str, tail: &[usize], optional: bool| -> Result<Array<f64>> {
            let a = f.f64(name)?;
            if optional && a.is_empty() {
                return Ok(a);
            }
            let mut want: Vec<Option<usize>> = vec![Some(n)];
            want.extend(tail.iter().map(|&x| Some(x)));
            let a = f.f64_shaped(name, &want).map_err(|e| match e {
                DataError::Shape { got, .. } if got.len() == want.len() && got[1..] == *tail => {
                    DataError::LengthMismatch {
                        path: path.into(),
                        field: name.into(),
                        got: got[0],
                        reference: "state/joint/position".into(),
                        expected: n,
                    }
                }
                e => e,
            })?;
            Ok(a)
        };
        let ts = f.i64("timestamp")?;
        if ts.data.len() != n {
            return Err(DataError::LengthMismatch {
                path: path.into(),
                field: "timestamp".into(),
                got: ts.data.len(),
                reference: "state/joint/position".into(),
                expected: n,
            });
        }
        let eff_w = f.shape("state/effector/position")?.get(1).copied().unwrap_or(2);
        if eff_w != 2 && eff_w != 12 {
            return Err(DataError::Shape {
                path: path.into(),
                field: "state/effector/position".into(),
                expected: "(N,2) gripper or (N,12) dexterous hand".into(),
                got: f.shape("state/effector/position")?,
            });
        }
        let stream = |name: &str, tail: &[usize], index_name: &str| -> Result<ActionStream> {
            let values = f.f64(name)?;
            let index = if f.has(index_name) { f.i64(index_name)?.data } else { vec![] };
            if !values.is_empty() {
                let ok_tail = values.shape[1..] == *tail;
                if !ok_tail {
                    return Err(DataError::Shape {
                        path: path.into(),
                        field: name.into(),
                        expected: format!("(N,{})", tail.iter().map(|x| x.to_string()).collect::<Vec<_>>().join(",")),
                        got: values.shape,
                    });
                }
                crate::error::check_finite(path, name, &values.data)?;
                if values.rows() > n {
                    return Err(DataError::LengthMismatch {
                        path: path.into(),
                        field: name.into(),
                        got: values.rows(),
                        reference: "state/joint/position".into(),
                        expected: n,
                    });
                }
            }
            Ok(ActionStream { values, index })
        };
        let out = ProprioStats {
            timestamp: ts.data,
            joint_position: jp,
            joint_current_value: rows("state/joint/current_value", &[14], true)?,
            effector_position: rows("state/effector/position", &[eff_w], false)?,
            end_position: rows("state/end/position", &[2, 3], false)?,
            end_orientation: rows("state/end/orientation", &[2, 4], false)?,
            head_position: rows("state/head/position", &[2], false)?,
            waist_position: rows("state/waist/position", &[2], false)?,
            robot_position: rows("state/robot/position", &[3], true)?,
            robot_orientation: rows("state/robot/orientation", &[4], true)?,
            action_joint: stream("action/joint/position", &[14], "action/joint/index")?,
            action_effector: stream("action/effector/position", &[eff_w], "action/effector/index")?,
            action_end_position: stream("action/end/position", &[2, 3], "action/end/index")?,
            action_end_orientation: stream("action/end/orientation", &[2, 4], "action/end/index")?.values,
            action_head: stream("action/head/position", &[2], "action/head/index")?,
            action_waist: stream("action/waist/position", &[2], "action/waist/index")?,
            action_robot_velocity: stream("action/robot/velocity", &[2], "action/robot/index")?,
        };
        Ok(out)
    }

    /// Resolve an action stream to N rows (the upstream converters' rule): N rows are used as
    /// they are; M < N rows listed by `index` are scattered onto a copy of `state` (zeros where
    /// there is no state counterpart); an empty stream becomes `state` (or zeros).
    /// `fallback_index` is used when the stream's own index is empty (`action/end/index`).
    pub fn resolve(
        &self,
        path: &Path,
        field: &str,
        s: &Array<f64>,
        index: &[i64],
        fallback_index: &[i64],
        state: Option<&Array<f64>>,
        width: usize,
    ) -> Result<Array<f64>> {
        let n = self.len();
        let base = match state {
            Some(st) if !st.is_empty() => st.clone(),
            _ => Array::new(vec![n, width], vec![0.0; n * width]),
        };
        if s.is_empty() {
            return Ok(base);
        }
        if s.rows() == n {
            return Ok(s.clone());
        }
        let index = if index.len() == s.rows() { index } else { fallback_index };
        if index.len() != s.rows() {
            return Err(DataError::LengthMismatch {
                path: path.into(),
                field: field.into(),
                got: s.rows(),
                reference: format!("{field} index"),
                expected: index.len(),
            });
        }
        let mut out = base;
        let w = out.row_len();
        for (k, &i) in index.iter().enumerate() {
            if i < 0 || i as usize >= n {
                return Err(DataError::invalid(path, format!("{field} index {i} outside 0..{n}")));
            }
            out.data[i as usize * w..(i as usize + 1) * w].copy_from_slice(s.row(k));
        }
        Ok(out)
    }

    /// Joint command resolved to (N,14).
    pub fn action_joint_full(&self, path: &Path) -> Result<Array<f64>> {
        self.resolve(
            path,
            "action/joint/position",
            &self.action_joint.values,
            &self.action_joint.index,
            &[],
            Some(&self.joint_position),
            14,
        )
    }
    /// End-effector command positions resolved to (N,2,3) (falls back on `action/joint/index`).
    pub fn action_end_position_full(&self, path: &Path) -> Result<Array<f64>> {
        let mut a = self.resolve(
            path,
            "action/end/position",
            &self.action_end_position.values,
            &self.action_end_position.index,
            &self.action_joint.index,
            Some(&self.end_position),
            6,
        )?;
        a.shape = vec![self.len(), 2, 3];
        Ok(a)
    }
    /// Gripper command resolved to (N,2), 0 open … 1 closed.
    pub fn action_effector_full(&self, path: &Path) -> Result<Array<f64>> {
        let w = self.effector_position.row_len();
        self.resolve(
            path,
            "action/effector/position",
            &self.action_effector.values,
            &self.action_effector.index,
            &[],
            None,
            w,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny(n: usize) -> ProprioStats {
        let rows = |w: usize, base: f64| Array::new(vec![n, w], (0..n * w).map(|i| base + i as f64 * 0.01).collect());
        let full = |a: Array<f64>| ActionStream { values: a, index: (0..n as i64).collect() };
        let mut end = rows(6, 0.5);
        end.shape = vec![n, 2, 3];
        let mut ori = rows(8, 0.1);
        ori.shape = vec![n, 2, 4];
        ProprioStats {
            timestamp: (0..n as i64).map(|t| t * 33_333_333).collect(),
            joint_position: rows(14, 0.0),
            joint_current_value: Array::new(vec![0], vec![]),
            effector_position: rows(2, 10.0),
            end_position: end.clone(),
            end_orientation: ori.clone(),
            head_position: rows(2, 0.2),
            waist_position: rows(2, 0.3),
            robot_position: Array::new(vec![0], vec![]),
            robot_orientation: Array::new(vec![0], vec![]),
            action_joint: full(rows(14, 1.0)),
            action_effector: full(rows(2, 0.0)),
            action_end_position: full(end),
            action_end_orientation: ori,
            action_head: full(rows(2, 0.2)),
            action_waist: full(rows(2, 0.3)),
            action_robot_velocity: full(rows(2, 0.0)),
        }
    }

    #[test]
    fn write_read_round_trip_with_every_release_dataset() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("proprio_stats.h5");
        let s = tiny(7);
        s.write(&p).unwrap();
        let back = ProprioStats::read(&p).unwrap();
        assert_eq!(back, s);
        let f = H5File::open(&p).unwrap();
        for e in EMPTY {
            assert_eq!(f.shape(e).unwrap(), vec![0], "{e}");
        }
        assert_eq!(f.shape("state/end/orientation").unwrap(), vec![7, 2, 4]);
    }

    #[test]
    fn short_action_streams_are_scattered_and_end_index_falls_back_on_joint_index() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("proprio_stats.h5");
        let mut s = tiny(6);
        // Joint commands only at frames 1 and 4.
        s.action_joint = ActionStream {
            values: Array::new(vec![2, 14], (0..28).map(|i| 100.0 + i as f64).collect()),
            index: vec![1, 4],
        };
        // End commands at the same frames, with an empty action/end/index.
        s.action_end_position = ActionStream { values: Array::new(vec![2, 2, 3], vec![9.0; 12]), index: vec![] };
        s.write(&p).unwrap();
        let r = ProprioStats::read(&p).unwrap();
        let j = r.action_joint_full(&p).unwrap();
        assert_eq!(j.shape, vec![6, 14]);
        assert_eq!(j.row(0), s.joint_position.row(0), "unlisted rows come from the state");
        assert_eq!(j.row(1)[0], 100.0);
        assert_eq!(j.row(4)[13], 127.0);
        let e = r.action_end_position_full(&p).unwrap();
        assert_eq!(e.shape, vec![6, 2, 3]);
        assert_eq!(e.row(4), &[9.0; 6]);
        assert_eq!(e.row(2), s.end_position.row(2));
    }

    #[test]
    fn bad_files_name_the_dataset() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("proprio_stats.h5");
        let mut s = tiny(5);
        s.joint_position.data[17] = f64::NAN;
        s.write(&p).unwrap();
        let e = ProprioStats::read(&p).unwrap_err().to_string();
        assert!(
            e.contains("proprio_stats.h5") && e.contains("state/joint/position") && e.contains("non-finite"),
            "{e}"
        );

        let mut s = tiny(5);
        s.head_position = Array::new(vec![4, 2], vec![0.0; 8]);
        s.write(&p).unwrap();
        let e = ProprioStats::read(&p).unwrap_err().to_string();
        assert!(e.contains("state/head/position") && e.contains('4') && e.contains('5'), "{e}");

        let mut s = tiny(5);
        s.action_joint = ActionStream { values: Array::new(vec![6, 14], vec![0.0; 84]), index: vec![] };
        s.write(&p).unwrap();
        let e = ProprioStats::read(&p).unwrap_err().to_string();
        assert!(
            e.contains("action/joint/position") && e.contains('6'),
            "an action longer than the state is corrupt: {e}"
        );
    }
}
