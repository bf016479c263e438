//! `infer annotate`: the authors' annotation of AgiBot-World episodes for video-model training
//! (`preprocess_agibot_dataset.process_single_video`): Metric-VGGT on every frame's three views
//! (crop mode), written as `<out>/<task>/<episode>/{view}_depth_ori/{t}.png` (uint16 mm,
//! `depth·1000` truncated), `{view}_depth_canny/{t}.png` (the annotation Canny: no blur, 0/50) and
//! `{view}_extrinsic.npy` (T, 3, 4) float32 w2c relative to the head camera. The episode is
//! assembled under `.staging/` and renamed when complete; a complete one is kept.

use crate::{EditError, Result};
use burn::prelude::*;
use data::agibot::RawEpisode;
use data::camera::CAMERAS;
use image::{GrayImage, ImageBuffer, Luma};
use std::path::{Path, PathBuf};

/// Annotate one episode; returns its folder. `progress(done, total)` per frame.
pub fn annotate<B: Backend>(
    root: &Path,
    task: &str,
    episode: &str,
    model: &models::vggt::Vggt<B>,
    device: &B::Device,
    out: &Path,
    max_frames: Option<usize>,
    progress: &dyn Fn(usize, usize),
) -> Result<PathBuf> {
    let dest = out.join(task).join(episode);
    if dest.join(format!("{}_extrinsic.npy", CAMERAS[0])).exists() {
        return Ok(dest);
    }
    let ep = RawEpisode::open(root, task, episode)?;
    let n = max_frames.map_or(ep.n_frames, |m| m.min(ep.n_frames));
    let staged = data::atomic::Staged::new(out, &format!("{task}_{episode}"))?;
    let stage = staged.path();
    let io = |p: &Path, e: std::io::Error| EditError::from(data::error::DataError::io(p, e));
    let mut extr: [Vec<f32>; 3] = Default::default();
    const BATCH: usize = 16;
    for f0 in (0..n).step_by(BATCH) {
        let idx: Vec<usize> = (f0..(f0 + BATCH).min(n)).collect();
        let views: Vec<Vec<data::video::RgbFrame>> =
            (0..3).map(|c| ep.frames(c, &idx)).collect::<std::result::Result<_, _>>()?;
        for (k, &t) in idx.iter().enumerate() {
            let imgs: Vec<data::video::RgbFrame> = (0..3).map(|c| views[c][k].clone()).collect();
            let r = crate::recon::reconstruct(model, &imgs, None, device);
            let head_c2w = r.w2c[0].inverse();
            for (c, cam) in CAMERAS.iter().enumerate() {
                let d = &r.depth[c];
                let mm: Vec<u16> = d
                    .metres
                    .iter()
                    .map(|z| if z.is_finite() && *z > 0.0 { (z * 1000.0).min(65535.0) as u16 } else { 0 })
                    .collect();
                let p = stage.join(format!("{cam}_depth_ori/{t}.png"));
                std::fs::create_dir_all(p.parent().expect("an output file path has a parent folder"))
                    .map_err(|e| io(&p, e))?;
                let img: ImageBuffer<Luma<u16>, Vec<u16>> = ImageBuffer::from_raw(d.width, d.height, mm)
                    .ok_or_else(|| EditError::Failed("depth size".into()))?;
                img.save(&p).map_err(|e| data::error::DataError::image(&p, e))?;
                let canny = data::conditions::depth_canny_annotate(&d.metres, d.width as usize, d.height as usize);
                let p = stage.join(format!("{cam}_depth_canny/{t}.png"));
                std::fs::create_dir_all(p.parent().expect("an output file path has a parent folder"))
                    .map_err(|e| io(&p, e))?;
                GrayImage::from_raw(d.width, d.height, canny)
                    .ok_or_else(|| EditError::Failed("canny size".into()))?
                    .save(&p)
                    .map_err(|e| data::error::DataError::image(&p, e))?;
                // w2c of this view relative to the head camera.
                let m = (r.w2c[c] * head_c2w).to_homogeneous();
                extr[c].extend((0..3).flat_map(|i| (0..4).map(move |j| m[(i, j)] as f32)));
            }
            progress(t + 1, n);
        }
    }
    for (c, cam) in CAMERAS.iter().enumerate() {
        let mut bytes = crate::npz::header("<f4", &[n, 3, 4]);
        bytes.extend(extr[c].iter().flat_map(|v| v.to_le_bytes()));
        let p = stage.join(format!("{cam}_extrinsic.npy"));
        std::fs::write(&p, bytes).map_err(|e| io(&p, e))?;
    }
    Ok(staged.commit(&dest, true)?)
}
