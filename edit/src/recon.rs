//! Stage 1 on a source demonstration: Metric-VGGT reconstruction of one multi-view frame (or a
//! list of frames of an episode) with the reference's crop-mode preprocessing, written as depth
//! (16-bit PNG in mm and `.npy` in metres), confidence (`.npy`), camera poses (JSON, w2c and c2w)
//! and a confidence-filtered coloured point cloud (binary PLY).
//!
//! World frame: the first image's camera (VGGT's convention), OpenCV axes, metres.

use burn::prelude::*;
use data::depth::{DepthMap, DepthUnit, write_depth_png};
use data::geom::{Intrinsics, Pose};
use data::video::RgbFrame;
use models::vggt::Vggt;
use models::vggt::pose::{pose_encoding_to_extri_intri, unproject_depth};
use nalgebra::{Matrix3, Rotation3, Translation3, UnitQuaternion};
use std::path::Path;

/// VGGT's input width in crop mode.
pub const TARGET_WIDTH: usize = 518;

#[derive(Clone, Debug)]
pub struct ReconOptions {
    /// Points whose confidence is below this percentile (0–100) of the frame's confidences are dropped.
    pub conf_percentile: f64,
}

pub struct Recon {
    pub images: Vec<RgbFrame>,
    pub depth: Vec<DepthMap>,
    pub conf: Vec<Vec<f32>>,
    /// Camera-from-world (world = first camera).
    pub w2c: Vec<Pose>,
    pub intrinsics: Vec<Intrinsics>,
    /// World points per pixel (from depth and cameras), row-major, per image.
    pub points: Vec<Vec<[f32; 3]>>,
}

/// Crop mode: width 518, height `round(h·518/w / 14)·14`, antialiased bicubic (PIL BICUBIC),
/// rounded to 8 bits as PIL does, then centre-cropped to 518 rows if taller. Returns the images
/// and the per-image (scaled-then-cropped) geometry for known intrinsics.
pub fn preprocess(frames: &[RgbFrame]) -> Vec<(RgbFrame, usize, usize, usize)> {
    frames
        .iter()
        .map(|f| {
            let (w, h) = (f.width as usize, f.height as usize);
            let new_h = ((h as f64 * TARGET_WIDTH as f64 / w as f64 / 14.0).round() as usize) * 14;
            // On the host in f32 (whatever the compute dtype of the network): rows, then columns.
            let wy = models::nn::resize::bicubic_aa_weights(new_h, h);
            let wx = models::nn::resize::bicubic_aa_weights(TARGET_WIDTH, w);
            let mut tmp = vec![0f32; new_h * w * 3];
            for (o, row) in wy.chunks_exact(h).enumerate() {
                for (i, &k) in row.iter().enumerate().filter(|(_, k)| **k != 0.0) {
                    for p in 0..w * 3 {
                        tmp[o * w * 3 + p] += k * f.data[i * w * 3 + p] as f32;
                    }
                }
            }
            let mut v = vec![0f32; new_h * TARGET_WIDTH * 3];
            for y in 0..new_h {
                for (o, row) in wx.chunks_exact(w).enumerate() {
                    for (i, &k) in row.iter().enumerate().filter(|(_, k)| **k != 0.0) {
                        for c in 0..3 {
                            v[(y * TARGET_WIDTH + o) * 3 + c] += k * tmp[(y * w + i) * 3 + c];
                        }
                    }
                }
            }
            let full: Vec<u8> = v.iter().map(|p| p.round().clamp(0.0, 255.0) as u8).collect();
            let (crop_y, out_h) =
                if new_h > TARGET_WIDTH { ((new_h - TARGET_WIDTH) / 2, TARGET_WIDTH) } else { (0, new_h) };
            let data = full[crop_y * TARGET_WIDTH * 3..(crop_y + out_h) * TARGET_WIDTH * 3].to_vec();
            (RgbFrame { width: TARGET_WIDTH as u32, height: out_h as u32, data }, new_h, crop_y, out_h)
        })
        .collect()
}

fn pose_from_3x4(m: &[f32]) -> Pose {
    let r = Matrix3::new(
        m[0] as f64,
        m[1] as f64,
        m[2] as f64,
        m[4] as f64,
        m[5] as f64,
        m[6] as f64,
        m[8] as f64,
        m[9] as f64,
        m[10] as f64,
    );
    Pose::from_parts(
        Translation3::new(m[3] as f64, m[7] as f64, m[11] as f64),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(&r)),
    )
}

/// Reconstruct one scene (all images seen together). `known`: the images' own intrinsics at
/// their original size, used instead of the predicted ones for unprojection, as the authors do
/// with AgiBot's calibrated cameras.
pub fn reconstruct<B: Backend>(
    model: &Vggt<B>,
    frames: &[RgbFrame],
    known: Option<&[Intrinsics]>,
    device: &B::Device,
) -> Recon {
    let pre = preprocess(frames);
    let (h, w) = (pre[0].0.height as usize, pre[0].0.width as usize);
    let s = pre.len();
    let mut flat = Vec::with_capacity(s * 3 * h * w);
    for (img, ..) in &pre {
        for c in 0..3 {
            flat.extend(img.data.chunks_exact(3).map(|p| p[c] as f32 / 255.0));
        }
    }
    let x = Tensor::<B, 1>::from_floats(flat.as_slice(), device).reshape([1, s, 3, h, w]);
    let out = model.forward(x);
    let enc = out.pose_enc_list.last().expect("the camera head is built").clone();
    let (extr, intr_pred) = pose_encoding_to_extri_intri(enc, h, w);
    let intr = match known {
        Some(ks) => {
            let v: Vec<f32> = ks
                .iter()
                .zip(&pre)
                .flat_map(|(k, (_, new_h, crop_y, out_h))| {
                    let k = k.resized(w as u32, *new_h as u32).cropped(0, *crop_y as u32, w as u32, *out_h as u32);
                    [k.fx, 0.0, k.ppx, 0.0, k.fy, k.ppy, 0.0, 0.0, 1.0].map(|x| x as f32)
                })
                .collect();
            Tensor::<B, 1>::from_floats(v.as_slice(), device).reshape([1, s, 3, 3])
        }
        None => intr_pred,
    };
    let depth = out.depth.expect("the depth head is built").reshape([1, s, h, w]);
    let points = unproject_depth(depth.clone(), extr.clone(), intr.clone());
    // Outputs leave as f32 whatever the compute dtype (bf16 runs).
    fn host<B: Backend, const D: usize>(t: Tensor<B, D>) -> Vec<f32> {
        t.cast(burn::tensor::FloatDType::F32).into_data().to_vec().expect("f32 after cast")
    }
    let dv = host(depth);
    let cv = host(out.depth_conf.expect("depth head"));
    let ev = host(extr);
    let iv = host(intr);
    let pv = host(points);
    let n = h * w;
    Recon {
        images: pre.into_iter().map(|p| p.0).collect(),
        depth: (0..s)
            .map(|i| DepthMap { width: w as u32, height: h as u32, metres: dv[i * n..(i + 1) * n].to_vec() })
            .collect(),
        conf: (0..s).map(|i| cv[i * n..(i + 1) * n].to_vec()).collect(),
        w2c: (0..s).map(|i| pose_from_3x4(&ev[i * 12..(i + 1) * 12])).collect(),
        intrinsics: (0..s)
            .map(|i| {
                let k = &iv[i * 9..(i + 1) * 9];
                Intrinsics {
                    fx: k[0] as f64,
                    fy: k[4] as f64,
                    ppx: k[2] as f64,
                    ppy: k[5] as f64,
                    width: w as u32,
                    height: h as u32,
                }
            })
            .collect(),
        points: (0..s)
            .map(|i| pv[i * n * 3..(i + 1) * n * 3].chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect())
            .collect(),
    }
}

/// Value at percentile `p` (0–100) of `v`.
pub fn percentile(v: &[f32], p: f64) -> f32 {
    let mut s: Vec<f32> = v.iter().copied().filter(|x| x.is_finite()).collect();
    if s.is_empty() {
        return f32::INFINITY;
    }
    s.sort_by(|a, b| a.total_cmp(b));
    s[(((p / 100.0) * (s.len() - 1) as f64).round() as usize).min(s.len() - 1)]
}

/// Write everything for one scene into `dir`; returns the number of points kept in the PLY.
pub fn write_recon(dir: &Path, r: &Recon, names: &[String], opt: &ReconOptions) -> data::Result<usize> {
    let mut cams = serde_json::Map::new();
    let mut ply_pts: Vec<([f32; 3], [u8; 3])> = vec![];
    for (i, name) in names.iter().enumerate() {
        let d = &r.depth[i];
        write_depth_png(&dir.join(format!("depth/{name}.png")), d, DepthUnit::Millimetre)?;
        data::npy::write_f32(
            &dir.join(format!("depth/{name}.npy")),
            &[d.height as usize, d.width as usize],
            &d.metres,
        )?;
        data::npy::write_f32(
            &dir.join(format!("conf/{name}.npy")),
            &[d.height as usize, d.width as usize],
            &r.conf[i],
        )?;
        let img = image::RgbImage::from_raw(r.images[i].width, r.images[i].height, r.images[i].data.clone())
            .expect("frame size");
        let ip = dir.join(format!("images/{name}.png"));
        data::atomic::write_with(&ip, |tmp| {
            img.save_with_format(tmp, image::ImageFormat::Png).map_err(|e| data::DataError::image(&ip, e))
        })?;
        let m = |p: &Pose| -> Vec<Vec<f64>> {
            let h = p.to_homogeneous();
            (0..4).map(|a| (0..4).map(|b| h[(a, b)]).collect()).collect()
        };
        cams.insert(
            name.clone(),
            serde_json::json!({"w2c": m(&r.w2c[i]), "c2w": m(&r.w2c[i].inverse()), "intrinsics": r.intrinsics[i]}),
        );
        let th = percentile(&r.conf[i], opt.conf_percentile);
        for (k, p) in r.points[i].iter().enumerate() {
            if r.conf[i][k] >= th && d.metres[k] > 0.0 && p.iter().all(|c| c.is_finite()) {
                let c = &r.images[i].data[k * 3..k * 3 + 3];
                ply_pts.push((*p, [c[0], c[1], c[2]]));
            }
        }
    }
    cams.insert(
        "world_frame".into(),
        serde_json::json!("camera of the first image (OpenCV: x right, y down, z forward), metres"),
    );
    data::atomic::write_json(&dir.join("cameras.json"), &cams)?;
    let mut ply = format!("ply\nformat binary_little_endian 1.0\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n", ply_pts.len()).into_bytes();
    for (p, c) in &ply_pts {
        for v in p {
            ply.extend(v.to_le_bytes());
        }
        ply.extend(c);
    }
    data::atomic::write_bytes(&dir.join("points.ply"), &ply)?;
    Ok(ply_pts.len())
}
