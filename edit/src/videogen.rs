//! `infer videogen`: the video model over whole episodes — an edited demo written by
//! `infer edit` (first frame, edited depth and Canny, moved wrist cameras, edited end-effector
//! poses) or an AgiBot-World episode with its depth (for measuring against its true video).
//!
//! Output per demo, staged and renamed when complete (`<out>/<name>/`):
//! - `camera/{k}/{view}_color.jpg`, k = 0 … N − 1 (k = 0 is the input first frame), the layout
//!   the authors' generation script writes;
//! - `preview.mp4`: the three views side by side (AV1; upscaled to ≥ 64 rows for the encoder);
//! - `metrics.json` and `compare.png` when measured against an episode's true frames (PSNR,
//!   SSIM per view; ten frames spread over the episode, truth above generated, per view).
//!
//! Deviation: the trajectory maps use the demo's `state/effector/position` (0–120), the value
//! the model is trained on; the released script rescales `action/*_effector/position`·85 + 35.

use crate::{EditError, Result};
use data::camera::{CAMERAS, read_extrinsics_aligned, read_intrinsics};
use data::geom::Pose;
use data::proprio::ProprioStats;
use data::vgep::{Crop, Enabled, Episode, arms, psnr, ssim, to_rgb, view_frame, window};
use data::video::{RgbFrame, VideoCodec, write_video};
use std::path::{Path, PathBuf};

fn npz_array(path: &Path, descr: &str) -> Result<(Vec<usize>, Vec<u8>)> {
    let (d, shape, bytes) = crate::npz::read(path)?;
    if d != descr || shape.len() != 4 || shape[1] != 3 {
        return Err(EditError::Input(
            path.into(),
            format!("expected arr_0 of dtype {descr} and shape (T, 3, H, W), found {d} {shape:?}"),
        ));
    }
    Ok((shape, bytes))
}

/// Read an edited demo folder as the video model's episode.
pub fn open_demo(dir: &Path) -> Result<Episode> {
    let (shape, depth) = npz_array(&dir.join("depthmap.npz"), "<u2")?;
    let (cshape, canny) = npz_array(&dir.join("depthmap_canny.npz"), "|u1")?;
    if cshape != shape {
        return Err(EditError::Input(
            dir.join("depthmap_canny.npz"),
            format!("shape {cshape:?} differs from depthmap.npz {shape:?}"),
        ));
    }
    let (n, h, w) = (shape[0], shape[2], shape[3]);
    let plane = h * w;
    let depth: Vec<[Vec<f32>; 3]> = (0..n)
        .map(|t| {
            std::array::from_fn(|v| {
                (0..plane)
                    .map(|i| {
                        let k = 2 * ((t * 3 + v) * plane + i);
                        u16::from_le_bytes([depth[k], depth[k + 1]]) as f32 / 1000.0
                    })
                    .collect()
            })
        })
        .collect();
    let canny: Vec<[Vec<u8>; 3]> =
        (0..n).map(|t| std::array::from_fn(|v| canny[(t * 3 + v) * plane..(t * 3 + v + 1) * plane].to_vec())).collect();
    let mut first = vec![];
    let mut ks = vec![];
    for cam in CAMERAS {
        let p = dir.join(format!("{cam}_frame.png"));
        let img = image::open(&p).map_err(|e| data::DataError::image(&p, e))?.to_rgb8();
        let img = if (img.width() as usize, img.height() as usize) != (w, h) {
            image::imageops::resize(&img, w as u32, h as u32, image::imageops::FilterType::Triangle)
        } else {
            img
        };
        first.push(RgbFrame { width: w as u32, height: h as u32, data: img.into_raw() });
        ks.push(read_intrinsics(&dir.join(format!("{cam}_intrinsic_params.json")), w as u32, h as u32)?);
    }
    let mut views: Vec<Vec<Pose>> = vec![];
    for cam in CAMERAS {
        let p = dir.join(format!("{cam}_extrinsic_params_aligned.json"));
        let e = read_extrinsics_aligned(&p)?;
        views.push(match e.len() {
            1 => vec![e[0]; n],
            l if l >= n => e[..n].to_vec(),
            l => return Err(EditError::Input(p, format!("{l} poses for {n} frames"))),
        });
    }
    let c2w = (0..n).map(|t| [views[0][t], views[1][t], views[2][t]]).collect();
    let jp = dir.join("aligned_joints.h5");
    let prop = ProprioStats::read(&jp)?;
    let (ee, gripper) = arms(&jp, &prop, n)?;
    // The source robot's tool point, as `infer edit` recorded it (the authors' demos: 0.23 m).
    let meta: Option<serde_json::Value> = data::atomic::read_json(&dir.join("meta_info.json")).ok();
    let tool = meta.as_ref().and_then(|m| m["tool_offset_m"].as_f64()).unwrap_or(data::vgep::TOOL_OFFSET);
    let name = dir.file_name().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "demo".into());
    let first: [RgbFrame; 3] = first.try_into().map_err(|_| EditError::Failed("three views".into()))?;
    Ok(Episode::from_memory(
        &name,
        ks.try_into().map_err(|_| EditError::Failed("three views".into()))?,
        c2w,
        (ee, tool),
        gripper,
        vec![first],
        depth,
        canny,
        (w, h),
    )?)
}

/// The first frame of each view repeated over the whole episode (`[N][3 views]`, planar
/// [−1, 1] at `(h, w)`): the copy-the-memory baseline of `infer videogen --baseline first-frame`.
pub fn first_frame_repeated(ep: &Episode, (h, w): (usize, usize)) -> Result<Vec<[Vec<f32>; 3]>> {
    let crops: [Crop; 3] = std::array::from_fn(|v| Crop::full(&ep.intrinsics[v]));
    let off = Enabled { traj: false, rays: false, depth: false, canny: false };
    let win = window(ep, &[0], &crops, (h, w), off, &[0], None)?;
    let first: [Vec<f32>; 3] = std::array::from_fn(|v| view_frame(&win.video, 1, h * w, v, 0));
    Ok(vec![first; ep.n])
}

/// PSNR / SSIM of generated frames 1 … N − 1 against the episode's true frames (full frame at
/// the working size): (mean PSNR, mean SSIM, per-view PSNR).
pub fn measure(ep: &Episode, frames: &[[Vec<f32>; 3]], (h, w): (usize, usize)) -> Result<(f64, f64, [f64; 3])> {
    let n = frames.len();
    let crops: [Crop; 3] = std::array::from_fn(|v| Crop::full(&ep.intrinsics[v]));
    let off = Enabled { traj: false, rays: false, depth: false, canny: false };
    let (mut p, mut s, mut pv, mut k) = (0.0, 0.0, [0.0; 3], 0usize);
    for f0 in (1..n).step_by(32) {
        let idx: Vec<usize> = (f0..(f0 + 32).min(n)).collect();
        let t = idx.len();
        let win = window(ep, &idx, &crops, (h, w), off, &(0..t).collect::<Vec<_>>(), None)?;
        for (j, &f) in idx.iter().enumerate() {
            for v in 0..3 {
                let truth = view_frame(&win.video, t, h * w, v, j);
                let q = psnr(&frames[f][v], &truth);
                p += q;
                pv[v] += q;
                s += ssim(&frames[f][v], &truth, 3, h, w);
            }
            k += 1;
        }
    }
    let k = k.max(1) as f64;
    Ok((p / (3.0 * k), s / (3.0 * k), pv.map(|x| x / k)))
}

/// Truth above generated for each view, at `cols` frames spread over the episode (×4 nearest).
pub fn contact_sheet(
    ep: &Episode,
    frames: &[[Vec<f32>; 3]],
    (h, w): (usize, usize),
    cols: usize,
) -> Result<image::RgbImage> {
    let n = frames.len();
    let ks: Vec<usize> = (0..cols).map(|j| j * (n - 1) / (cols - 1).max(1)).collect();
    let crops: [Crop; 3] = std::array::from_fn(|v| Crop::full(&ep.intrinsics[v]));
    let off = Enabled { traj: false, rays: false, depth: false, canny: false };
    let t = ks.len();
    let win = window(ep, &ks, &crops, (h, w), off, &(0..t).collect::<Vec<_>>(), None)?;
    let mut img = image::RgbImage::from_pixel((cols * w) as u32, (6 * h) as u32, image::Rgb([255, 255, 255]));
    for (j, &k) in ks.iter().enumerate() {
        for v in 0..3 {
            let truth = view_frame(&win.video, t, h * w, v, j);
            for (r, src) in [(2 * v, &truth), (2 * v + 1, &frames[k][v])] {
                let f = to_rgb(src, (h, w));
                for y in 0..h {
                    for x in 0..w {
                        let i = (y * w + x) * 3;
                        img.put_pixel(
                            (j * w + x) as u32,
                            (r * h + y) as u32,
                            image::Rgb([f.data[i], f.data[i + 1], f.data[i + 2]]),
                        );
                    }
                }
            }
        }
    }
    Ok(image::imageops::resize(&img, img.width() * 4, img.height() * 4, image::imageops::FilterType::Nearest))
}

/// Write one generated demo (frames `[N][3 views]`, planar [−1, 1]) to `<out>/<name>/`.
pub fn write_generated(
    out: &Path,
    name: &str,
    frames: &[[Vec<f32>; 3]],
    size: (usize, usize),
    metrics: Option<(serde_json::Value, image::RgbImage)>,
) -> Result<PathBuf> {
    let dest = out.join(name);
    if dest.exists() {
        return Err(EditError::Input(dest, "already exists (remove it to generate again)".into()));
    }
    let staged = data::atomic::Staged::new(out, name)?;
    let stage = staged.path();
    let h = size.0;
    let s = 64u32.div_ceil(h as u32).max(1);
    for (k, views) in frames.iter().enumerate() {
        let d = stage.join("camera").join(k.to_string());
        std::fs::create_dir_all(&d).map_err(|e| data::DataError::io(&d, e))?;
        for (v, cam) in CAMERAS.iter().enumerate() {
            let f = to_rgb(&views[v], size);
            let p = d.join(format!("{cam}_color.jpg"));
            image::RgbImage::from_raw(f.width, f.height, f.data)
                .ok_or_else(|| EditError::Failed("frame size".into()))?
                .save(&p)
                .map_err(|e| data::DataError::image(&p, e))?;
        }
    }
    let preview: Vec<RgbFrame> = data::vgep::side_by_side(frames, None, size).iter().map(|f| f.upscaled(s)).collect();
    write_video(&stage.join("preview.mp4"), VideoCodec::Av1, 30, &preview)?;
    if let Some((m, sheet)) = metrics {
        data::atomic::write_json(&stage.join("metrics.json"), &m)?;
        let p = stage.join("compare.png");
        sheet.save(&p).map_err(|e| data::DataError::image(&p, e))?;
    }
    Ok(staged.commit(&dest, false)?)
}
