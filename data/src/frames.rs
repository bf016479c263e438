//! The Metric-VGGT frame-folder format: `ROOT/<task>/<episode>/<frame>/`, one folder per sample.
//!
//! | | real (`agibot_world`) | sim (`agibot_sim`) |
//! |---|---|---|
//! | image | `{view}_color.jpg` | `{view}.jpg` |
//! | depth | `{view}_depth.png` uint16: head mm, **wrists 0.1 mm** | `{view}_depth.png` uint16 mm, every view |
//! | intrinsics | `{view}_intrinsic.json` `{"intrinsic":{fx,fy,ppx,ppy}}` | `{view}_intrinsic.pt` 3×3 with `K[1,2]` stored as `H − cy` (Isaac) |
//! | extrinsics | `{view}_extrinsic.json`: list indexed by the frame number, camera-to-world, OpenCV | `{view}_extrinsic.pt`: (F,4,4) stack indexed by frame, Isaac camera axes (OpenCV = Isaac · diag(1,−1,−1,1)) |
//!
//! The per-episode extrinsic list is written into every frame folder, as the readers index it by
//! `int(frame folder name)`.

use crate::camera::{read_extrinsics_aligned, write_extrinsics_aligned};
use crate::depth::{DepthMap, DepthUnit, read_depth_png, write_depth_png};
use crate::error::{DataError, Result};
use crate::geom::{Intrinsics, Pose};
use crate::torch_pt::{PtTensor, read_pt, write_pt};
use crate::video::RgbFrame;
use nalgebra::{Matrix3, Matrix4, Rotation3, Translation3, UnitQuaternion};
use std::path::{Path, PathBuf};

#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Variant {
    Real,
    Sim,
}

/// One view of one sample.
#[derive(Clone, Debug)]
pub struct FrameView {
    pub view: String,
    pub rgb: RgbFrame,
    /// Metres, 0 = invalid.
    pub depth: DepthMap,
    pub intrinsics: Intrinsics,
    /// Camera-to-world, OpenCV axes.
    pub c2w: Pose,
}

pub fn depth_unit(variant: Variant, view: &str) -> DepthUnit {
    match (variant, view) {
        (Variant::Real, "head") | (Variant::Sim, _) => DepthUnit::Millimetre,
        (Variant::Real, _) => DepthUnit::TenthMillimetre,
    }
}

fn image_name(variant: Variant, view: &str) -> String {
    match variant {
        Variant::Real => format!("{view}_color.jpg"),
        Variant::Sim => format!("{view}.jpg"),
    }
}

/// OpenCV ↔ Isaac camera axes (the same flip both ways).
fn flip_yz(p: &Pose) -> Pose {
    let m = p.to_homogeneous() * Matrix4::from_diagonal(&nalgebra::Vector4::new(1.0, -1.0, -1.0, 1.0));
    let r = Matrix3::from_fn(|i, j| m[(i, j)]);
    Pose::from_parts(
        Translation3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r)),
    )
}

pub fn frame_dir(root: &Path, task: &str, episode: &str, frame: usize) -> PathBuf {
    root.join(task).join(episode).join(frame.to_string())
}

/// Write an episode: `frames[k] = (frame number, views)`; `poses[view][f]` are the c2w poses of
/// every frame number f of the episode (so the per-frame lists can be indexed by frame number).
pub fn write_episode(
    root: &Path,
    variant: Variant,
    task: &str,
    episode: &str,
    frames: &[(usize, Vec<FrameView>)],
    poses: &[(String, Vec<Pose>)],
) -> Result<()> {
    let ep_dir = root.join(task).join(episode);
    crate::atomic::build_dir(&ep_dir, |tmp| {
        for (f, views) in frames {
            let dir = tmp.join(f.to_string());
            for v in views {
                let img = image::RgbImage::from_raw(v.rgb.width, v.rgb.height, v.rgb.data.clone())
                    .ok_or_else(|| DataError::image(&dir, "frame size"))?;
                let ip = dir.join(image_name(variant, &v.view));
                crate::atomic::ensure_parent(&ip)?;
                let mut buf = std::io::Cursor::new(vec![]);
                image::codecs::jpeg::JpegEncoder::new_with_quality(&mut buf, 95)
                    .encode_image(&img)
                    .map_err(|e| DataError::image(&ip, e))?;
                crate::atomic::write_bytes(&ip, buf.get_ref())?;
                write_depth_png(&dir.join(format!("{}_depth.png", v.view)), &v.depth, depth_unit(variant, &v.view))?;
                let list = &poses
                    .iter()
                    .find(|(n, _)| *n == v.view)
                    .ok_or_else(|| DataError::invalid(&dir, format!("no poses for view {}", v.view)))?
                    .1;
                if list.len() <= *f {
                    return Err(DataError::invalid(
                        &dir,
                        format!("view {}: {} poses but frame {f}", v.view, list.len()),
                    ));
                }
                match variant {
                    Variant::Real => {
                        crate::camera::write_intrinsics(
                            &dir.join(format!("{}_intrinsic.json", v.view)),
                            &v.intrinsics,
                        )?;
                        write_extrinsics_aligned(&dir.join(format!("{}_extrinsic.json", v.view)), list)?;
                    }
                    Variant::Sim => {
                        let k = v.intrinsics;
                        let kd = vec![k.fx, 0.0, k.ppx, 0.0, k.fy, k.height as f64 - k.ppy, 0.0, 0.0, 1.0];
                        write_pt(
                            &dir.join(format!("{}_intrinsic.pt", v.view)),
                            &PtTensor { shape: vec![3, 3], data: kd },
                        )?;
                        let data = list
                            .iter()
                            .flat_map(|p| flip_yz(p).to_homogeneous().transpose().as_slice().to_vec())
                            .collect();
                        write_pt(
                            &dir.join(format!("{}_extrinsic.pt", v.view)),
                            &PtTensor { shape: vec![list.len(), 4, 4], data },
                        )?;
                    }
                }
            }
        }
        Ok(())
    })
}

/// Read one sample's views.
pub fn read_frame(
    root: &Path,
    variant: Variant,
    task: &str,
    episode: &str,
    frame: usize,
    views: &[&str],
) -> Result<Vec<FrameView>> {
    let dir = frame_dir(root, task, episode, frame);
    views
        .iter()
        .map(|view| {
            let ip = dir.join(image_name(variant, view));
            let img = image::open(&ip).map_err(|e| DataError::image(&ip, e))?.to_rgb8();
            let (w, h) = img.dimensions();
            let rgb = RgbFrame { width: w, height: h, data: img.into_raw() };
            let depth = read_depth_png(&dir.join(format!("{view}_depth.png")), depth_unit(variant, view))?;
            let (intrinsics, c2w) = match variant {
                Variant::Real => {
                    let k = crate::camera::read_intrinsics(&dir.join(format!("{view}_intrinsic.json")), w, h)?;
                    let ep = dir.join(format!("{view}_extrinsic.json"));
                    let list = read_extrinsics_aligned(&ep)?;
                    let p = *list.get(frame).ok_or_else(|| DataError::LengthMismatch {
                        path: ep.clone(),
                        field: "extrinsic list".into(),
                        got: list.len(),
                        reference: format!("frame number {frame} + 1"),
                        expected: frame + 1,
                    })?;
                    (k, p)
                }
                Variant::Sim => {
                    let kp = dir.join(format!("{view}_intrinsic.pt"));
                    let k = read_pt(&kp)?;
                    if k.shape != [3, 3] {
                        return Err(DataError::Shape {
                            path: kp,
                            field: "K".into(),
                            expected: "(3,3)".into(),
                            got: k.shape,
                        });
                    }
                    let intr = Intrinsics {
                        fx: k.data[0],
                        fy: k.data[4],
                        ppx: k.data[2],
                        ppy: h as f64 - k.data[5],
                        width: w,
                        height: h,
                    };
                    let ep = dir.join(format!("{view}_extrinsic.pt"));
                    let e = read_pt(&ep)?;
                    if e.shape.len() != 3 || e.shape[1..] != [4, 4] || e.shape[0] <= frame {
                        return Err(DataError::Shape {
                            path: ep,
                            field: "extrinsics".into(),
                            expected: format!("(F>{frame},4,4)"),
                            got: e.shape,
                        });
                    }
                    let m = Matrix4::from_row_slice(&e.data[frame * 16..frame * 16 + 16]);
                    let r = Matrix3::from_fn(|i, j| m[(i, j)]);
                    let isaac = Pose::from_parts(
                        Translation3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]),
                        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(&r)),
                    );
                    (intr, flip_yz(&isaac))
                }
            };
            Ok(FrameView { view: view.to_string(), rgb, depth, intrinsics, c2w })
        })
        .collect()
}

/// All (task, episode, frame) samples under `root`, sorted.
pub fn list_samples(root: &Path) -> Result<Vec<(String, String, usize)>> {
    let mut out = vec![];
    let dirs = |p: &Path| -> Result<Vec<(String, PathBuf)>> {
        let mut v: Vec<(String, PathBuf)> = std::fs::read_dir(p)
            .map_err(|e| DataError::io(p, e))?
            .filter_map(|e| e.ok())
            .filter(|e| e.path().is_dir() && !e.file_name().to_string_lossy().starts_with('.'))
            .map(|e| (e.file_name().to_string_lossy().into_owned(), e.path()))
            .collect();
        v.sort();
        Ok(v)
    };
    for (t, tp) in dirs(root)? {
        for (e, ep) in dirs(&tp)? {
            let mut frames: Vec<usize> = dirs(&ep)?.into_iter().filter_map(|(f, _)| f.parse().ok()).collect();
            frames.sort();
            out.extend(frames.into_iter().map(|f| (t.clone(), e.clone(), f)));
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn view(name: &str, seed: u32) -> FrameView {
        let (w, h) = (40u32, 30u32);
        let mut rgb = RgbFrame::new(w, h);
        for (i, p) in rgb.data.iter_mut().enumerate() {
            *p = ((i as u32 / 3 + seed * 7) % 200) as u8;
        }
        let mut depth = DepthMap::new(w, h);
        for (i, d) in depth.metres.iter_mut().enumerate() {
            *d = 0.3 + 0.001 * (i as f32);
        }
        depth.metres[5] = 0.0;
        FrameView {
            view: name.into(),
            rgb,
            depth,
            intrinsics: Intrinsics { fx: 30.1, fy: 40.2, ppx: 19.7, ppy: 14.2, width: w, height: h },
            c2w: Pose::identity(),
        }
    }

    #[test]
    fn real_and_sim_variants_round_trip() {
        let d = tempfile::tempdir().unwrap();
        let poses: Vec<Pose> = (0..8)
            .map(|i| {
                Pose::from_parts(
                    Translation3::new(0.1 * i as f64, 0.0, 1.0),
                    UnitQuaternion::from_euler_angles(0.1, 0.2 * i as f64, -0.3),
                )
            })
            .collect();
        for variant in [Variant::Real, Variant::Sim] {
            let names = ["head", "hand_left", "hand_right"];
            let frames: Vec<(usize, Vec<FrameView>)> = [2usize, 7]
                .iter()
                .map(|&f| {
                    (
                        f,
                        names
                            .iter()
                            .enumerate()
                            .map(|(k, n)| FrameView { c2w: poses[f], ..view(n, k as u32) })
                            .collect(),
                    )
                })
                .collect();
            let all: Vec<(String, Vec<Pose>)> = names.iter().map(|n| (n.to_string(), poses.clone())).collect();
            let root = d.path().join(format!("{variant:?}"));
            write_episode(&root, variant, "task_1", "ep_9", &frames, &all).unwrap();
            assert_eq!(
                list_samples(&root).unwrap(),
                vec![("task_1".into(), "ep_9".into(), 2), ("task_1".into(), "ep_9".into(), 7)]
            );
            let back = read_frame(&root, variant, "task_1", "ep_9", 7, &names).unwrap();
            for (b, want) in back.iter().zip(&frames[1].1) {
                assert!((b.c2w.to_homogeneous() - want.c2w.to_homogeneous()).norm() < 1e-5, "{variant:?} {}", b.view);
                assert!(
                    (b.intrinsics.fx - want.intrinsics.fx).abs() < 1e-4
                        && (b.intrinsics.ppy - want.intrinsics.ppy).abs() < 1e-4
                );
                let q = 0.5 / depth_unit(variant, &b.view).counts_per_metre() + 1e-6;
                assert!(
                    b.depth.metres.iter().zip(&want.depth.metres).all(|(x, y)| (x - y).abs() <= q),
                    "{variant:?} {}",
                    b.view
                );
                let err: f64 =
                    b.rgb.data.iter().zip(&want.rgb.data).map(|(x, y)| (*x as f64 - *y as f64).abs()).sum::<f64>()
                        / b.rgb.data.len() as f64;
                assert!(err < 4.0, "jpeg error {err}");
            }
        }
        // Wrist depth is stored in 0.1 mm in the real variant: 0.3 m = 3000 counts.
        let raw = image::open(d.path().join("Real/task_1/ep_9/2/hand_left_depth.png")).unwrap().to_luma16();
        assert_eq!(raw.get_pixel(0, 0)[0], 3000);
        let raw = image::open(d.path().join("Real/task_1/ep_9/2/head_depth.png")).unwrap().to_luma16();
        assert_eq!(raw.get_pixel(0, 0)[0], 300);
    }
}
