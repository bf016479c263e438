//! The source demonstration: an AgiBot-World episode (raw-release layout, as `infer synth`
//! writes it) with depth for all three views from one of
//! - `truth`: the synthetic world's exact depth and camera poses (`ground_truth/`),
//! - `noisy`: the same with the real sensor's kind of corruption (Gaussian noise growing with
//!   depth, dropped pixels), seeded, for measuring robustness,
//! - a folder `<dir>/<view>/<i:06>.png` of 16-bit depth in mm, or `<i:06>.npy` float32 metres
//!   (any reconstruction; non-finite values are refused), with the episode's aligned extrinsics,
//! - Metric-VGGT run on every frame (`SourceDemo::reconstruct`).
//!
//! World = the robot base frame of AgiBot's "aligned" extrinsics (the frame of `state/end`).

use crate::{EditError, Result};
use data::agibot::RawEpisode;
use data::camera::CAMERAS;
use data::depth::{DepthUnit, read_depth_png};
use data::geom::{Intrinsics, Pose};
use data::proprio::ProprioStats;
use data::video::RgbFrame;
use rand::SeedableRng;
use rayon::prelude::*;
use std::path::{Path, PathBuf};

#[derive(Clone, Debug, PartialEq)]
pub enum DepthSource {
    Truth,
    Noisy { seed: u64 },
    Dir(PathBuf),
}

impl std::str::FromStr for DepthSource {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "truth" => Ok(DepthSource::Truth),
            "noisy" => Ok(DepthSource::Noisy { seed: 0 }),
            o => Ok(DepthSource::Dir(PathBuf::from(o))),
        }
    }
}

pub struct SourceDemo {
    pub name: String,
    pub n: usize,
    pub width: usize,
    pub height: usize,
    pub intrinsics: [Intrinsics; 3],
    /// Camera-to-world per frame, [head, hand_left, hand_right].
    pub c2w: Vec<[Pose; 3]>,
    /// Metres per frame and view, row-major, 0 = no measurement.
    pub depth: Vec<[Vec<f32>; 3]>,
    /// (N, 14) arm joints, left 7 then right 7.
    pub joints: Vec<[f64; 14]>,
    /// `state/effector/position`: gripper state 0 (open) … 120 (closed).
    pub gripper: Vec<[f64; 2]>,
    pub head: [f64; 2],
    pub waist: [f64; 2],
    /// Colour of frame 0 per view, at the working resolution.
    pub first_rgb: [RgbFrame; 3],
    pub proprio: ProprioStats,
    /// `action/effector/position` per frame (gripper command 0 … 1), where recorded.
    pub gripper_cmd: Vec<[f64; 2]>,
    pub task_segments: Vec<data::task_info::ActionSegment>,
    /// The synthetic world's ground truth folder, when there is one.
    pub truth_dir: Option<PathBuf>,
}

fn nearest_resize(f: &RgbFrame, w: usize, h: usize) -> RgbFrame {
    if f.width as usize == w && f.height as usize == h {
        return f.clone();
    }
    let mut out = RgbFrame::new(w as u32, h as u32);
    for y in 0..h {
        let sy = ((y as f64 + 0.5) * f.height as f64 / h as f64) as u32;
        for x in 0..w {
            let sx = ((x as f64 + 0.5) * f.width as f64 / w as f64) as u32;
            let p = f.pixel(sx.min(f.width - 1), sy.min(f.height - 1));
            out.data[(y * w + x) * 3..(y * w + x) * 3 + 3].copy_from_slice(&p);
        }
    }
    out
}

/// One view-frame of depth in metres: the PNG at `png` (16-bit, `unit`), or beside it the same
/// name with `.npy` (float32 (H, W) metres, as depth networks write it), which must be finite.
fn read_depth(png: &Path, unit: DepthUnit) -> Result<Vec<f32>> {
    let npy = png.with_extension("npy");
    if !png.exists() && npy.exists() {
        let (shape, v) = data::npy::read_f32(&npy)?;
        if shape.len() != 2 {
            return Err(EditError::Input(npy, format!("expected an (H, W) float32 array, found shape {shape:?}")));
        }
        if let Some(k) = v.iter().position(|z| !z.is_finite()) {
            return Err(EditError::Input(
                npy,
                format!(
                    "depth is not finite at row {}, column {} (NaN or inf; write 0 for no depth)",
                    k / shape[1],
                    k % shape[1]
                ),
            ));
        }
        return Ok(v);
    }
    Ok(read_depth_png(png, unit)?.metres)
}

/// Width and height of the depth at `png` (or its `.npy`).
fn depth_size(png: &Path, unit: DepthUnit) -> Result<(usize, usize)> {
    let npy = png.with_extension("npy");
    if !png.exists() && npy.exists() {
        let (shape, _) = data::npy::read_f32(&npy)?;
        return Ok((shape.get(1).copied().unwrap_or(0), shape.first().copied().unwrap_or(0)));
    }
    let d = read_depth_png(png, unit)?;
    Ok((d.width as usize, d.height as usize))
}

fn read_c2w(path: &Path, cam: &str, n: usize) -> Result<Vec<Pose>> {
    let v: serde_json::Value = data::atomic::read_json(path)?;
    let list = v[cam]["c2w"].as_array().ok_or_else(|| EditError::Input(path.into(), format!("missing `{cam}.c2w`")))?;
    if list.len() < n {
        return Err(EditError::Input(
            path.into(),
            format!("`{cam}.c2w` has {} entries, the episode {n} frames", list.len()),
        ));
    }
    list.iter()
        .take(n)
        .enumerate()
        .map(|(i, m)| {
            let r: Option<Vec<Vec<f64>>> = serde_json::from_value(m.clone()).ok();
            let r = r
                .filter(|r| r.len() == 4 && r.iter().all(|row| row.len() == 4))
                .ok_or_else(|| EditError::Input(path.into(), format!("`{cam}.c2w[{i}]` is not a 4×4 matrix")))?;
            Ok(data::geom::pose_from_rt(
                [[r[0][0], r[0][1], r[0][2]], [r[1][0], r[1][1], r[1][2]], [r[2][0], r[2][1], r[2][2]]],
                [r[0][3], r[1][3], r[2][3]],
            ))
        })
        .collect()
}

impl SourceDemo {
    /// Open episode `episode` of task `task` under an AgiBot-World `root`, with depth from `src`.
    /// `max_frames` truncates long episodes (for quick runs).
    pub fn open(
        root: &Path,
        task: &str,
        episode: &str,
        src: &DepthSource,
        max_frames: Option<usize>,
    ) -> Result<SourceDemo> {
        let ep = RawEpisode::open(root, task, episode)?;
        let n = max_frames.map_or(ep.n_frames, |m| m.min(ep.n_frames));
        let truth_dir = root.join("ground_truth").join(task).join(episode);
        let truth_dir = truth_dir.join("done").exists().then_some(truth_dir);
        let (depth_path, unit): (Box<dyn Fn(usize, &str) -> PathBuf + Sync>, DepthUnit) = match src {
            DepthSource::Truth | DepthSource::Noisy { .. } => {
                let t = truth_dir.clone().ok_or_else(|| EditError::Input(root.join("ground_truth").join(task).join(episode), "no complete ground truth here (depth `truth`/`noisy` needs an episode written by `infer synth`)".into()))?;
                (Box::new(move |i, cam| t.join(format!("depth/{cam}/{i:06}.png"))), DepthUnit::TenthMillimetre)
            }
            DepthSource::Dir(d) => {
                let d = d.clone();
                (Box::new(move |i, cam| d.join(format!("{cam}/{i:06}.png"))), DepthUnit::Millimetre)
            }
        };
        let depth: Vec<[Vec<f32>; 3]> = (0..n)
            .into_par_iter()
            .map(|i| -> Result<[Vec<f32>; 3]> {
                let mut out: Vec<Vec<f32>> = vec![];
                for cam in CAMERAS {
                    let p = depth_path(i, cam);
                    let metres = read_depth(&p, unit)?;
                    if let Some(first) = out.first()
                        && first.len() != metres.len()
                    {
                        return Err(EditError::Input(p, "depth size differs from the head view's".into()));
                    }
                    out.push(metres);
                }
                Ok(out.try_into().expect("three views"))
            })
            .collect::<Result<_>>()?;
        let (width, height) = depth_size(&depth_path(0, CAMERAS[0]), unit)?;
        let mut depth = depth;
        if let DepthSource::Noisy { seed } = src {
            depth.par_iter_mut().enumerate().for_each(|(i, views)| {
                let mut rng =
                    rand_chacha::ChaCha8Rng::seed_from_u64(seed.wrapping_mul(1_000_003).wrapping_add(i as u64));
                for v in views.iter_mut() {
                    data::depth::corrupt_depth(v, &mut rng);
                }
            });
        }
        let intrinsics = ep.intrinsics.map(|k| k.resized(width as u32, height as u32));
        let c2w: Vec<[Pose; 3]> = match (src, &truth_dir) {
            (DepthSource::Truth | DepthSource::Noisy { .. }, Some(t)) => {
                let cams: Vec<Vec<Pose>> =
                    CAMERAS.iter().map(|c| read_c2w(&t.join("cameras.json"), c, n)).collect::<Result<_>>()?;
                (0..n).map(|i| [cams[0][i], cams[1][i], cams[2][i]]).collect()
            }
            _ => (0..n).map(|i| [ep.extrinsics[0][i], ep.extrinsics[1][i], ep.extrinsics[2][i]]).collect(),
        };
        let first_rgb: Vec<RgbFrame> = (0..3)
            .map(|c| ep.frames(c, &[0]).map(|mut f| nearest_resize(&f.remove(0), width, height)))
            .collect::<std::result::Result<_, _>>()?;
        let first_rgb: [RgbFrame; 3] = first_rgb.try_into().map_err(|_| EditError::Failed("three views".into()))?;
        Self::assemble(&ep, n, width, height, intrinsics, c2w, depth, first_rgb, truth_dir)
    }

    /// Source from Metric-VGGT run on every frame's three views (crop mode, known intrinsics):
    /// depth below the `conf_percentile`-th confidence percentile of its view (or ≤ 0.1) is
    /// dropped, as released; VGGT's world (the head camera of each call) is lifted to the robot
    /// world with the head's aligned extrinsics of that frame.
    pub fn reconstruct<B: burn::prelude::Backend>(
        root: &Path,
        task: &str,
        episode: &str,
        model: &models::vggt::Vggt<B>,
        device: &B::Device,
        conf_percentile: f64,
        max_frames: Option<usize>,
        progress: &dyn Fn(usize, usize),
    ) -> Result<SourceDemo> {
        let ep = RawEpisode::open(root, task, episode)?;
        let n = max_frames.map_or(ep.n_frames, |m| m.min(ep.n_frames));
        let (mut depth, mut c2w) = (vec![], vec![]);
        let mut geometry: Option<(usize, usize, [Intrinsics; 3], [RgbFrame; 3])> = None;
        const BATCH: usize = 16;
        for f0 in (0..n).step_by(BATCH) {
            let idx: Vec<usize> = (f0..(f0 + BATCH).min(n)).collect();
            let views: Vec<Vec<RgbFrame>> =
                (0..3).map(|c| ep.frames(c, &idx)).collect::<std::result::Result<_, _>>()?;
            for (k, &i) in idx.iter().enumerate() {
                let imgs: Vec<RgbFrame> = (0..3).map(|c| views[c][k].clone()).collect();
                let r = crate::recon::reconstruct(model, &imgs, Some(&ep.intrinsics), device);
                let mut d3: Vec<Vec<f32>> = vec![];
                for c in 0..3 {
                    let mut d = r.depth[c].metres.clone();
                    let mut sorted = r.conf[c].clone();
                    sorted.sort_unstable_by(|a, b| a.total_cmp(b));
                    let thr = sorted[((sorted.len() - 1) as f64 * conf_percentile / 100.0).round() as usize].max(0.1);
                    for (z, &cf) in d.iter_mut().zip(&r.conf[c]) {
                        if cf < thr || !z.is_finite() {
                            *z = 0.0;
                        }
                    }
                    d3.push(d);
                }
                // Relative to the predicted head camera (VGGT is trained to put the first camera
                // at the origin, but nothing enforces it), then into the world by the head's
                // aligned pose.
                let head = ep.extrinsics[0][i];
                c2w.push(std::array::from_fn(|c| head * r.w2c[0] * r.w2c[c].inverse()));
                if geometry.is_none() {
                    let (w, h) = (r.depth[0].width as usize, r.depth[0].height as usize);
                    geometry = Some((
                        w,
                        h,
                        [r.intrinsics[0], r.intrinsics[1], r.intrinsics[2]],
                        [r.images[0].clone(), r.images[1].clone(), r.images[2].clone()],
                    ));
                }
                depth.push(d3.try_into().expect("three views"));
                progress(i + 1, n);
            }
        }
        let (width, height, intrinsics, first_rgb) = geometry.ok_or_else(|| EditError::Failed("no frames".into()))?;
        Self::assemble(&ep, n, width, height, intrinsics, c2w, depth, first_rgb, None)
    }

    /// Replace the head view's depth by the episode's own head sensor depth
    /// (`observations/…/depth/head_depth_<i>.png`), resampled onto this source's head grid
    /// through the two intrinsics (the same camera: z is unchanged), for the paper's setting —
    /// the sensor's head depth, Metric-VGGT for the wrist views without depth.
    pub fn with_sensor_head_depth(mut self, root: &Path) -> Result<SourceDemo> {
        let (task, ep_id) = self
            .name
            .split_once('_')
            .ok_or_else(|| EditError::Failed(format!("source name `{}` is not <task>_<episode>", self.name)))?;
        let ep = RawEpisode::open(root, task, ep_id)?;
        if !ep.has_depth {
            return Err(EditError::Input(ep.paths.depth_dir.clone(), "no head depth recorded for this episode".into()));
        }
        let (k0, k) = (ep.intrinsics[0], self.intrinsics[0]);
        let (w, h) = (self.width, self.height);
        let map: Vec<Option<usize>> = (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f64 + 0.5, (i / w) as f64 + 0.5);
                let sx = (x - k.ppx) / k.fx * k0.fx + k0.ppx;
                let sy = (y - k.ppy) / k.fy * k0.fy + k0.ppy;
                let inside = sx >= 0.0 && sy >= 0.0 && sx < k0.width as f64 && sy < k0.height as f64;
                inside.then(|| sy as usize * k0.width as usize + sx as usize)
            })
            .collect();
        let depths: Vec<Vec<f32>> = (0..self.n)
            .into_par_iter()
            .map(|i| -> Result<Vec<f32>> {
                let d = ep.head_depth(i)?;
                if (d.width, d.height) != (k0.width, k0.height) {
                    return Err(EditError::Input(
                        ep.paths.head_depth(i),
                        format!("{}×{} depth for {}×{} video", d.width, d.height, k0.width, k0.height),
                    ));
                }
                if let Some(j) = d.metres.iter().position(|z| !z.is_finite()) {
                    return Err(EditError::Input(ep.paths.head_depth(i), format!("pixel {j} is not finite")));
                }
                Ok(map.iter().map(|m| m.map_or(0.0, |j| d.metres[j])).collect())
            })
            .collect::<Result<_>>()?;
        for (views, d) in self.depth.iter_mut().zip(depths) {
            views[0] = d;
        }
        Ok(self)
    }

    fn assemble(
        ep: &RawEpisode,
        n: usize,
        width: usize,
        height: usize,
        intrinsics: [Intrinsics; 3],
        c2w: Vec<[Pose; 3]>,
        depth: Vec<[Vec<f32>; 3]>,
        first_rgb: [RgbFrame; 3],
        truth_dir: Option<PathBuf>,
    ) -> Result<SourceDemo> {
        let (task, episode) = (&ep.task_id, &ep.episode_id);
        let pp = &ep.paths.proprio;
        let jp = &ep.proprio.joint_position;
        if jp.row_len() != 14 {
            return Err(EditError::Input(
                pp.clone(),
                format!("state/joint/position has {} columns, expected 14", jp.row_len()),
            ));
        }
        let joints = (0..n).map(|i| std::array::from_fn(|k| jp.row(i)[k])).collect();
        let eff = &ep.proprio.effector_position;
        let gripper =
            (0..n).map(|i| if eff.row_len() >= 2 { [eff.row(i)[0], eff.row(i)[1]] } else { [0.0; 2] }).collect();
        let cmd = ep.proprio.action_effector_full(pp)?;
        let gripper_cmd =
            (0..n).map(|i| if cmd.row_len() >= 2 { [cmd.row(i)[0], cmd.row(i)[1]] } else { [0.0; 2] }).collect();
        let row2 = |a: &data::h5::Array<f64>| {
            if a.rows() > 0 && a.row_len() >= 2 { [a.row(0)[0], a.row(0)[1]] } else { [0.0; 2] }
        };
        Ok(SourceDemo {
            name: format!("{task}_{episode}"),
            n,
            width,
            height,
            intrinsics,
            c2w,
            depth,
            joints,
            gripper,
            head: row2(&ep.proprio.head_position),
            waist: row2(&ep.proprio.waist_position),
            first_rgb,
            proprio: ep.proprio.clone(),
            gripper_cmd,
            task_segments: ep.task.label_info.action_config.clone(),
            truth_dir,
        })
    }
}
