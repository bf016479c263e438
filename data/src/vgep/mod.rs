//! Episodes as the video model sees them: colour of the three views, metric depth and its
//! Canny map, camera intrinsics and per-frame camera-to-world poses, end-effector poses and
//! gripper states — from
//! - an AgiBot-World episode annotated by `infer annotate` (`{view}_depth_ori/{t}.png` mm,
//!   `{view}_depth_canny/{t}.png`, `{view}_extrinsic.npy` w2c relative to the head: hand c2w =
//!   head_c2w · inv(w2c_hand), as the authors' loader with `use_ori_extrinsic: False`),
//! - a synthetic-world episode with its ground-truth depth of all views (optionally corrupted
//!   like a sensor: σ = 2 mm + 0.5 % of depth, 2 % of pixels dropped), Canny made from it with
//!   the annotation settings (no blur, thresholds 0 / 50),
//! - memory (an edited demo, assembled by `edit`).
//!
//! `window` turns frames of an episode into the network's pixel-space inputs: video in [−1, 1]
//! and the 15 condition channels (trajectory 3, rays 6, depth 3, Canny 3), with one crop per
//! view, intrinsics following the crop and the resize.

use crate::agibot::RawEpisode;
use crate::camera::CAMERAS;
use crate::conditions::depth_canny_annotate;
pub use crate::crop::{Crop, crop_resize, window_intrinsics};
use crate::depth::{DepthUnit, read_depth_png};
use crate::error::{DataError, Result};
use crate::geom::{Intrinsics, Pose, QuatOrder, pose_from_pq, pose_from_rt};
pub use crate::metrics::{psnr, ssim};
use crate::video::{RgbFrame, decode_each};
use nalgebra::{UnitQuaternion, Vector3};
use rand::SeedableRng;
use std::path::{Path, PathBuf};

/// `Gripper2EEFCvt`: the tool point 0.23 m along the flange z axis (the AgiBot gripper of the
/// released data).
pub const TOOL_OFFSET: f64 = 0.23;

/// The tool point along the flange z axis of an episode's robot, where the trajectory map draws
/// its marker: our synthetic G1's fingertip point for episodes written by `infer synth` (their
/// complete ground truth `truth_dir` holds our `robot.urdf`), the AgiBot gripper's 0.23 m
/// otherwise. Deviation: the release hard-codes 0.23 m, which puts the marker 8.7 cm beyond the
/// synthetic fingers.
pub fn tool_offset(truth_dir: Option<&Path>) -> f64 {
    match truth_dir {
        Some(d) if d.join("done").exists() && d.join("robot.urdf").exists() => crate::robot::g1::TCP_OFFSET,
        _ => TOOL_OFFSET,
    }
}
/// `EEF2CamLeft/Right`: the flange frame turned by ∓30° about z ("Link7 → hand"), the
/// released constant as written.
#[allow(clippy::approx_constant)]
pub const FLANGE_YAW: f64 = 0.5236;
/// Condition channels: trajectory 3, rays 6, depth 3, Canny 3.
pub const COND_CHANNELS: usize = 15;

/// Where an episode's depth comes from.
#[derive(Clone, Debug, PartialEq)]
pub enum DepthKind {
    /// The synthetic world's ground truth (`ground_truth/<task>/<episode>/depth/{view}/`).
    Truth,
    /// The same with sensor-like corruption, seeded per frame.
    Noisy { seed: u64 },
    /// `infer annotate` output under this root (`<root>/<task>/<episode>/{view}_depth_ori/`).
    Annotated(PathBuf),
}

impl DepthKind {
    /// The config / command-line spelling: `truth`, `noisy` (seeded by `seed`), or else the
    /// path of an annotation root.
    pub fn parse(s: &str, seed: u64) -> DepthKind {
        match s {
            "truth" => DepthKind::Truth,
            "noisy" => DepthKind::Noisy { seed },
            p => DepthKind::Annotated(PathBuf::from(p)),
        }
    }
}

enum Rgb {
    Videos([PathBuf; 3]),
    Memory(Vec<[RgbFrame; 3]>),
}

enum Depth {
    Files {
        dirs: [PathBuf; 3],
        padded: bool,
        unit: DepthUnit,
        noise: Option<u64>,
        canny: Option<[PathBuf; 3]>,
    },
    /// Metres and Canny (u8) per frame and view.
    Memory {
        depth: Vec<[Vec<f32>; 3]>,
        canny: Vec<[Vec<u8>; 3]>,
        w: usize,
        h: usize,
    },
}

pub struct Episode {
    pub name: String,
    pub n: usize,
    /// At the colour resolution.
    pub intrinsics: [Intrinsics; 3],
    pub c2w: Vec<[Pose; 3]>,
    /// Flange poses `state/end` [left, right] (world = robot base).
    pub ee: Vec<[Pose; 2]>,
    /// `state/effector/position`, 0 open … 120 closed.
    pub gripper: Vec<[f64; 2]>,
    /// The tool point along the flange z axis (m), see `tool_offset`.
    pub tool_offset: f64,
    rgb: Rgb,
    depth: Depth,
}

/// One view-frame of depth with its Canny map.
pub struct DepthFrame {
    pub w: usize,
    pub h: usize,
    pub metres: Vec<f32>,
    pub canny: Vec<u8>,
}

fn rows(path: &Path, a: &crate::h5::Array<f64>, width: usize) -> Result<Vec<Vec<f64>>> {
    let n = a.shape.first().copied().unwrap_or(0);
    if a.data.len() != n * width {
        return Err(DataError::invalid(path, format!("expected {width} values per frame, found shape {:?}", a.shape)));
    }
    Ok(a.data.chunks_exact(width).map(|c| c.to_vec()).collect())
}

/// Per frame: both end-effector poses, both gripper openings.
pub type ArmStreams = (Vec<[Pose; 2]>, Vec<[f64; 2]>);

/// End-effector poses and grippers from proprio arrays (`state/end/*`, `state/effector/position`).
pub fn arms(path: &Path, p: &crate::proprio::ProprioStats, n: usize) -> Result<ArmStreams> {
    let (pos, ori, eff) =
        (rows(path, &p.end_position, 6)?, rows(path, &p.end_orientation, 8)?, rows(path, &p.effector_position, 2)?);
    if pos.len() < n || ori.len() < n || eff.len() < n {
        return Err(DataError::invalid(path, format!("state/end or state/effector has fewer than {n} frames")));
    }
    let ee = (0..n)
        .map(|i| {
            [0, 1].map(|a| {
                pose_from_pq(
                    [pos[i][3 * a], pos[i][3 * a + 1], pos[i][3 * a + 2]],
                    [ori[i][4 * a], ori[i][4 * a + 1], ori[i][4 * a + 2], ori[i][4 * a + 3]],
                    QuatOrder::Xyzw,
                )
            })
        })
        .collect();
    Ok((ee, (0..n).map(|i| [eff[i][0], eff[i][1]]).collect()))
}

impl Episode {
    /// Open an AgiBot-World episode (raw-release layout) with depth from `kind`; `cache` decodes
    /// every colour frame once and keeps them (small synthetic episodes; real episodes decode the
    /// requested frames on demand).
    pub fn open(root: &Path, task: &str, episode: &str, kind: &DepthKind, cache: bool) -> Result<Episode> {
        let ep = RawEpisode::open(root, task, episode)?;
        let n = ep.n_frames;
        let (ee, gripper) = arms(&ep.paths.proprio, &ep.proprio, n)?;
        let mut c2w: Vec<[Pose; 3]> =
            (0..n).map(|i| [ep.extrinsics[0][i], ep.extrinsics[1][i], ep.extrinsics[2][i]]).collect();
        let depth = match kind {
            DepthKind::Truth | DepthKind::Noisy { .. } => {
                let t = root.join("ground_truth").join(task).join(episode);
                if !t.join("done").exists() {
                    return Err(DataError::invalid(
                        &t,
                        "no complete ground truth (depth `truth`/`noisy` needs an episode written by `infer synth`)",
                    ));
                }
                let noise = if let DepthKind::Noisy { seed } = kind { Some(*seed) } else { None };
                Depth::Files {
                    dirs: CAMERAS.map(|c| t.join("depth").join(c)),
                    padded: true,
                    unit: DepthUnit::TenthMillimetre,
                    noise,
                    canny: None,
                }
            }
            DepthKind::Annotated(ann) => {
                let d = ann.join(task).join(episode);
                for (v, cam) in CAMERAS.iter().enumerate().skip(1) {
                    let p = d.join(format!("{cam}_extrinsic.npy"));
                    let (shape, w2c) = crate::npy::read_f32(&p)?;
                    if shape.len() != 3 || shape[0] == 0 || shape[1] != 3 || shape[2] != 4 {
                        return Err(DataError::invalid(
                            &p,
                            format!("expected (T, 3, 4) w2c relative to the head, found {shape:?}"),
                        ));
                    }
                    // A partial annotation (`--max-frames`) covers the episode's first frames.
                    c2w.truncate(shape[0]);
                    for (i, row) in c2w.iter_mut().enumerate() {
                        let m = &w2c[12 * i..12 * i + 12];
                        let rel = pose_from_rt(
                            [[m[0], m[1], m[2]], [m[4], m[5], m[6]], [m[8], m[9], m[10]]].map(|r| r.map(|x| x as f64)),
                            [m[3] as f64, m[7] as f64, m[11] as f64],
                        );
                        row[v] = row[0] * rel.inverse();
                    }
                }
                Depth::Files {
                    dirs: CAMERAS.map(|c| d.join(format!("{c}_depth_ori"))),
                    padded: false,
                    unit: DepthUnit::Millimetre,
                    noise: None,
                    canny: Some(CAMERAS.map(|c| d.join(format!("{c}_depth_canny")))),
                }
            }
        };
        let rgb = if cache {
            let mut per_view: Vec<Vec<RgbFrame>> = vec![];
            for p in &ep.paths.videos {
                let mut v = vec![];
                decode_each(p, |_, f| {
                    v.push(f);
                    true
                })?;
                if v.len() < n {
                    return Err(DataError::invalid(p, format!("decoded {} frames, the episode has {n}", v.len())));
                }
                per_view.push(v);
            }
            Rgb::Memory(
                (0..n).map(|i| [per_view[0][i].clone(), per_view[1][i].clone(), per_view[2][i].clone()]).collect(),
            )
        } else {
            Rgb::Videos(ep.paths.videos.clone())
        };
        let n = c2w.len();
        let (mut ee, mut gripper) = (ee, gripper);
        ee.truncate(n);
        gripper.truncate(n);
        let tool_offset = tool_offset(Some(&root.join("ground_truth").join(task).join(episode)));
        Ok(Episode {
            name: format!("{task}/{episode}"),
            n,
            intrinsics: ep.intrinsics,
            c2w,
            ee,
            gripper,
            tool_offset,
            rgb,
            depth,
        })
    }

    /// An episode held in memory (an edited demo): `frames` may hold only the first frame(s).
    pub fn from_memory(
        name: &str,
        intrinsics: [Intrinsics; 3],
        c2w: Vec<[Pose; 3]>,
        (ee, tool_offset): (Vec<[Pose; 2]>, f64),
        gripper: Vec<[f64; 2]>,
        frames: Vec<[RgbFrame; 3]>,
        depth: Vec<[Vec<f32>; 3]>,
        canny: Vec<[Vec<u8>; 3]>,
        (w, h): (usize, usize),
    ) -> Result<Episode> {
        let n = depth.len();
        let p = PathBuf::from(name);
        if c2w.len() != n || ee.len() != n || gripper.len() != n || canny.len() != n {
            return Err(DataError::invalid(
                &p,
                format!(
                    "{n} depth frames but {} poses, {} end-effector poses, {} gripper states, {} Canny frames",
                    c2w.len(),
                    ee.len(),
                    gripper.len(),
                    canny.len()
                ),
            ));
        }
        if depth.iter().flatten().any(|d| d.len() != w * h) || canny.iter().flatten().any(|d| d.len() != w * h) {
            return Err(DataError::invalid(&p, format!("depth/Canny frames are not {w}×{h}")));
        }
        Ok(Episode {
            name: name.into(),
            n,
            intrinsics,
            c2w,
            ee,
            gripper,
            tool_offset,
            rgb: Rgb::Memory(frames),
            depth: Depth::Memory { depth, canny, w, h },
        })
    }

    /// Colour frames `idx` of the three views.
    pub fn rgb(&self, idx: &[usize]) -> Result<Vec<[RgbFrame; 3]>> {
        match &self.rgb {
            Rgb::Memory(v) => idx
                .iter()
                .map(|&i| {
                    v.get(i).cloned().ok_or_else(|| {
                        DataError::invalid(
                            Path::new(&self.name),
                            format!("colour frame {i} not held (have {})", v.len()),
                        )
                    })
                })
                .collect(),
            Rgb::Videos(paths) => {
                let views: Vec<Vec<RgbFrame>> =
                    paths.iter().map(|p| crate::video::read_frames(p, idx)).collect::<Result<_>>()?;
                Ok((0..idx.len()).map(|k| [views[0][k].clone(), views[1][k].clone(), views[2][k].clone()]).collect())
            }
        }
    }

    /// Depth (metres, 0 = none) and Canny of frame `i`, three views.
    pub fn depth(&self, i: usize) -> Result<[DepthFrame; 3]> {
        self.load_depth(i, true)
    }

    /// `depth` with the Canny maps left empty when `with_canny` is false.
    fn load_depth(&self, i: usize, with_canny: bool) -> Result<[DepthFrame; 3]> {
        match &self.depth {
            Depth::Memory { depth, canny, w, h } => {
                let (d, c) = (
                    depth.get(i).ok_or_else(|| {
                        DataError::invalid(Path::new(&self.name), format!("depth frame {i} of {}", depth.len()))
                    })?,
                    &canny[i],
                );
                Ok([0, 1, 2].map(|v| DepthFrame { w: *w, h: *h, metres: d[v].clone(), canny: c[v].clone() }))
            }
            Depth::Files { dirs, padded, unit, noise, canny } => {
                let name = |i: usize| if *padded { format!("{i:06}.png") } else { format!("{i}.png") };
                let mut out = vec![];
                for v in 0..3 {
                    let d = read_depth_png(&dirs[v].join(name(i)), *unit)?;
                    let (w, h) = (d.width as usize, d.height as usize);
                    let mut metres = d.metres;
                    if let Some(seed) = noise {
                        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(
                            seed.wrapping_mul(1_000_003).wrapping_add((i * 3 + v) as u64),
                        );
                        crate::depth::corrupt_depth(&mut metres, &mut rng);
                    }
                    let c = match canny {
                        _ if !with_canny => vec![],
                        Some(cd) => {
                            let p = cd[v].join(name(i));
                            let img = image::open(&p).map_err(|e| DataError::image(&p, e))?.to_luma8();
                            if (img.width() as usize, img.height() as usize) != (w, h) {
                                return Err(DataError::invalid(
                                    &p,
                                    format!("Canny is {}×{}, depth {w}×{h}", img.width(), img.height()),
                                ));
                            }
                            img.into_raw()
                        }
                        None => depth_canny_annotate(&metres, w, h),
                    };
                    out.push(DepthFrame { w, h, metres, canny: c });
                }
                Ok(out.try_into().map_err(|_| DataError::invalid(Path::new(&self.name), "three views"))?)
            }
        }
    }

    /// Tool poses (flange turned by ∓30°, then `tool_offset` along z) of frame `i` [left, right].
    pub fn tools(&self, i: usize) -> [Pose; 2] {
        [0, 1].map(|a| {
            let e = self.ee[i][a];
            let yaw = if a == 0 { -FLANGE_YAW } else { FLANGE_YAW };
            let turned =
                Pose::from_parts(e.translation, e.rotation * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw));
            turned * Pose::translation(0.0, 0.0, self.tool_offset)
        })
    }
}

mod planar;
mod window;
pub use planar::{side_by_side, to_rgb};
pub use window::{Enabled, Window, depth_range, view_frame, views_frame, window};
