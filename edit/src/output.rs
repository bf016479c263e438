//! One generated demo in the authors' folder format (so their video-generation scripts can read
//! it), assembled under `<out>/.staging/<name>/` and renamed to `<out>/<name>/` when complete:
//!
//! | file | content |
//! |---|---|
//! | `{view}_frame.png` | the source's first frame (the video model renders the motion) |
//! | `head_extrinsic_params_aligned.json` | `[c2w]` of the static head camera (world) |
//! | `hand_{left,right}_extrinsic_params_aligned.json` | per-frame c2w of the moved wrist cameras |
//! | `{view}_intrinsic_params.json` | intrinsics at the depth resolution (AgiBot format) |
//! | `aligned_joints.h5` | edited `state/end` (xyzw), `state/joint/position`, gripper from the source frame of each output frame, `action/{left,right}_effector/position` |
//! | `meta_info.json` | stage starts in the output timeline, object centres, translations, rotation angles, plan statistics |
//! | `depthmap.npz` | `arr_0` (T, 3, H, W) uint16 mm (deflated unless `options.npz = "stored"`) |
//! | `depthmap_canny.npz` | `arr_0` (T, 3, H, W) uint8 (editing Canny) |
//! | `rgb_truth.npz` | only for `Job::truth_views`: `arr_0` (T, 3, H, W, 3) uint8, each frame's edited state rendered by the synthetic world |
//! | `depth_preview.mp4`, `canny_preview.mp4` | three views side by side, AV1, half size above 256 rows (optional) |
//! | `first_frame.ply` | the edited first frame's points, coloured by height (optional) |
//!
//! Deviation: `timestamp` holds the source timestamps of the output frames (released: empty).

use crate::compose::Composed;
use crate::npz::NpzWriter;
use crate::plan::Plan;
use crate::robot::RobotModel;
use crate::source::SourceDemo;
use crate::{EditError, Result};
use data::camera::{CAMERAS, write_extrinsics_aligned, write_intrinsics};
use data::geom::{Pose, QuatOrder};
use data::h5::{Array, H5Value};
use data::proprio::{ActionStream, ProprioStats};
use data::video::{RgbFrame, VideoCodec, VideoWriter};
use std::path::{Path, PathBuf};

/// The edited demo's true views (`Job::truth_views`).
pub const TRUTH_VIEWS: &str = "rgb_truth.npz";

pub struct DemoWriter {
    pub name: String,
    staged: data::atomic::Staged,
    dest: PathBuf,
    depth: NpzWriter,
    canny: NpzWriter,
    truth: Option<NpzWriter>,
    videos: Option<[VideoWriter; 2]>,
    w: usize,
    h: usize,
    pushed: usize,
    pub c2w: Vec<[Pose; 3]>,
}

/// Preview downscale: half size for images taller than 256 px (the encoder needs ≥ 64 px).
fn preview_step(h: usize) -> usize {
    if h > 256 { 2 } else { 1 }
}

fn half_sheet(views: &[Vec<[u8; 3]>; 3], w: usize, h: usize) -> RgbFrame {
    let st = preview_step(h);
    let (hw, hh) = (w / st / 2 * 2, h / st / 2 * 2);
    let mut f = RgbFrame::new((3 * hw) as u32, hh as u32);
    for (c, v) in views.iter().enumerate() {
        for y in 0..hh {
            for x in 0..hw {
                let p = v[(st * y).min(h - 1) * w + (st * x).min(w - 1)];
                let i = (y * 3 * hw + c * hw + x) * 3;
                f.data[i..i + 3].copy_from_slice(&p);
            }
        }
    }
    f
}

impl DemoWriter {
    pub fn create(
        out: &Path,
        name: &str,
        n: usize,
        (w, h): (usize, usize),
        opt: &crate::config::Options,
        truth_views: bool,
    ) -> Result<DemoWriter> {
        let staged = data::atomic::Staged::new(out, name)?;
        let stage = staged.path();
        let depth = NpzWriter::create(&stage.join("depthmap.npz"), "<u2", &[n, 3, h, w], opt.npz)?;
        let canny = NpzWriter::create(&stage.join("depthmap_canny.npz"), "|u1", &[n, 3, h, w], opt.npz)?;
        let truth = if truth_views {
            Some(NpzWriter::create(&stage.join(TRUTH_VIEWS), "|u1", &[n, 3, h, w, 3], opt.npz)?)
        } else {
            None
        };
        let videos = if opt.previews {
            let st = preview_step(h);
            let (vw, vh) = (3 * (w / st / 2 * 2), h / st / 2 * 2);
            Some([
                VideoWriter::create(&stage.join("depth_preview.mp4"), VideoCodec::Av1, vw as u32, vh as u32, 30)?,
                VideoWriter::create(&stage.join("canny_preview.mp4"), VideoCodec::Av1, vw as u32, vh as u32, 30)?,
            ])
        } else {
            None
        };
        Ok(DemoWriter {
            name: name.into(),
            staged,
            dest: out.join(name),
            depth,
            canny,
            truth,
            videos,
            w,
            h,
            pushed: 0,
            c2w: vec![],
        })
    }

    /// The staging folder (files written there move with the demo).
    pub fn stage(&self) -> &Path {
        self.staged.path()
    }

    /// Append one frame (in output order).
    pub fn push(&mut self, f: &Composed, canny: &[Vec<u8>; 3]) -> Result<()> {
        for c in 0..3 {
            if let Some(i) = f.depth[c].iter().position(|v| !v.is_finite()) {
                return Err(EditError::Failed(format!(
                    "{}: frame {} view {} has non-finite depth at pixel {i}",
                    self.name, self.pushed, CAMERAS[c]
                )));
            }
            let mm: Vec<u16> = f.depth[c].iter().map(|&z| mm_u16(z)).collect();
            self.depth.write_u16(&mm)?;
        }
        for c in canny {
            self.canny.write_u8(c)?;
        }
        if let Some(v) = &mut self.videos {
            let dv: [Vec<[u8; 3]>; 3] = std::array::from_fn(|c| {
                f.depth[c].iter().map(|&z| data::synth::preview::colormap((z - 0.2) / 1.6)).collect()
            });
            let cv: [Vec<[u8; 3]>; 3] = std::array::from_fn(|c| canny[c].iter().map(|&e| [e; 3]).collect());
            v[0].push(&half_sheet(&dv, self.w, self.h))?;
            v[1].push(&half_sheet(&cv, self.w, self.h))?;
        }
        self.c2w.push(f.c2w);
        self.pushed += 1;
        Ok(())
    }

    /// Append the true views of the frame just pushed.
    pub fn push_truth(&mut self, views: &[RgbFrame; 3]) -> Result<()> {
        let t = self.truth.as_mut().ok_or_else(|| EditError::Failed("no truth views requested".into()))?;
        for v in views {
            if (v.width as usize, v.height as usize) != (self.w, self.h) {
                return Err(EditError::Failed(format!("{}: true view of {}×{}", self.name, v.width, v.height)));
            }
            t.write_u8(&v.data)?;
        }
        Ok(())
    }

    /// Write everything else and move the demo into place.
    pub fn finish(
        self,
        src: &SourceDemo,
        robot: &RobotModel,
        plan: &Plan,
        meta: serde_json::Value,
        first: Option<&Composed>,
        first_rgb: &[RgbFrame; 3],
    ) -> Result<PathBuf> {
        let st = self.staged.path().to_path_buf();
        let st = &st;
        if self.pushed != plan.frames.len() {
            return Err(EditError::Failed(format!(
                "{}: {} frames written, plan has {}",
                self.name,
                self.pushed,
                plan.frames.len()
            )));
        }
        self.depth.finish()?;
        self.canny.finish()?;
        if let Some(t) = self.truth {
            t.finish()?;
        }
        if let Some([a, b]) = self.videos {
            a.finish()?;
            b.finish()?;
        }
        for (c, cam) in CAMERAS.iter().enumerate() {
            let p = st.join(format!("{cam}_frame.png"));
            let img = image::RgbImage::from_raw(first_rgb[c].width, first_rgb[c].height, first_rgb[c].data.clone())
                .ok_or_else(|| EditError::Failed("frame size".into()))?;
            img.save(&p).map_err(|e| data::error::DataError::image(&p, e))?;
            write_intrinsics(&st.join(format!("{cam}_intrinsic_params.json")), &src.intrinsics[c])?;
        }
        write_extrinsics_aligned(&st.join("head_extrinsic_params_aligned.json"), &[self.c2w[0][0]])?;
        for (c, cam) in [(1, "hand_left"), (2, "hand_right")] {
            write_extrinsics_aligned(
                &st.join(format!("{cam}_extrinsic_params_aligned.json")),
                &self.c2w.iter().map(|p| p[c]).collect::<Vec<_>>(),
            )?;
        }
        joints_h5(&st.join("aligned_joints.h5"), src, robot, plan)?;
        data::atomic::write_json(&st.join("meta_info.json"), &meta)?;
        if let Some(f) = first {
            let mut pts = vec![];
            let mut col = vec![];
            for c in 0..3 {
                let un = crate::cloud::Unprojector::new(&src.intrinsics[c], &f.c2w[c]);
                for (i, &z) in f.depth[c].iter().enumerate().step_by(2) {
                    if z > 0.0 && z < crate::depthops::FAR_DEFAULT {
                        let p = un.at(i, z);
                        pts.push(p);
                        col.push(data::synth::preview::colormap((p[2] - 0.5) / 0.6));
                    }
                }
            }
            crate::cloud::write_ply(&st.join("first_frame.ply"), &pts, &col)?;
        }
        Ok(self.staged.commit(&self.dest, false)?)
    }
}

/// `aligned_joints.h5`: the source's datasets with the edited joints, end-effector poses and
/// the grippers of each output frame's source frame.
fn joints_h5(path: &Path, src: &SourceDemo, robot: &RobotModel, plan: &Plan) -> Result<()> {
    let n = plan.frames.len();
    let (mut jp, mut ep, mut eo, mut eff, mut cmd, mut ts) = (vec![], vec![], vec![], vec![], vec![], vec![]);
    for f in &plan.frames {
        jp.extend_from_slice(&f.joints);
        let q = robot.values(&f.joints, src.head, src.waist, src.gripper[f.src]);
        for a in 0..2 {
            let e = robot.ee_pose(&q, a);
            ep.extend_from_slice(e.translation.vector.as_slice());
            eo.extend_from_slice(&QuatOrder::Xyzw.from_quat(&e.rotation));
        }
        eff.extend_from_slice(&src.gripper[f.src]);
        cmd.extend_from_slice(&src.gripper_cmd[f.src]);
        ts.push(src.proprio.timestamp.get(f.src).copied().unwrap_or(0));
    }
    let next = |k: usize| (k + 1).min(n - 1);
    let rows = |w: usize, v: &dyn Fn(usize) -> Vec<f64>| Array::new(vec![n, w], (0..n).flat_map(v).collect());
    let full = |a: Array<f64>| ActionStream { values: a, index: (0..n as i64).collect() };
    let joints = Array::new(vec![n, 14], jp.clone());
    let p = ProprioStats {
        timestamp: ts,
        joint_position: joints.clone(),
        joint_current_value: joints,
        effector_position: Array::new(vec![n, 2], eff),
        end_position: Array::new(vec![n, 2, 3], ep.clone()),
        end_orientation: Array::new(vec![n, 2, 4], eo.clone()),
        head_position: rows(2, &|_| src.head.to_vec()),
        waist_position: rows(2, &|_| src.waist.to_vec()),
        robot_position: rows(3, &|_| vec![0.0; 3]),
        robot_orientation: rows(4, &|_| vec![0.0; 4]),
        action_joint: full(rows(14, &|k| jp[14 * next(k)..14 * next(k) + 14].to_vec())),
        action_effector: full(Array::new(vec![n, 2], cmd.clone())),
        action_end_position: full(Array::new(
            vec![n, 2, 3],
            (0..n).flat_map(|k| ep[6 * next(k)..6 * next(k) + 6].to_vec()).collect(),
        )),
        action_end_orientation: Array::new(
            vec![n, 2, 4],
            (0..n).flat_map(|k| eo[8 * next(k)..8 * next(k) + 8].to_vec()).collect(),
        ),
        action_head: full(rows(2, &|_| src.head.to_vec())),
        action_waist: full(rows(2, &|_| src.waist.to_vec())),
        action_robot_velocity: full(rows(2, &|_| vec![0.0; 2])),
    };
    let mut t = p.to_tree();
    t.insert(
        "action/left_effector/position",
        H5Value::F64(Array::new(vec![n], cmd.iter().step_by(2).copied().collect())),
    );
    t.insert(
        "action/right_effector/position",
        H5Value::F64(Array::new(vec![n], cmd.iter().skip(1).step_by(2).copied().collect())),
    );
    data::atomic::write_with(path, |tmp| t.write(tmp))?;
    Ok(())
}

/// Finite depth (m) → mm as `(z·1000).round().clamp(0, 65535) as u16` (half away from zero),
/// without the libm `roundf` call the baseline target makes: truncation plus the fraction test
/// (subtracting the integer part is exact).
#[inline]
fn mm_u16(z: f32) -> u16 {
    let m = z * 1000.0;
    if m <= 0.0 {
        return 0;
    }
    if m >= 65535.0 {
        return 65535;
    }
    let t = m as u32;
    (t + ((m - t as f32) >= 0.5) as u32) as u16
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn millimetres_round_as_the_libm_formula() {
        let mut zs: Vec<f32> = (0..200_000).map(|i| i as f32 * 3.3e-4 - 1.0).collect();
        zs.extend([0.0, -0.0, 0.0005, 0.0015, 0.0004999, 65.5345, 65.535, 65.5355, 70.0, 1e-9, f32::NAN]);
        zs.extend((0..1000).map(|i| (i as f32 + 0.5) / 1000.0));
        for z in zs {
            assert_eq!(mm_u16(z), (z * 1000.0).round().clamp(0.0, 65535.0) as u16, "{z}");
        }
    }
}
