//! Training samples for Metric-VGGT from frame folders (`data::frames`), real and sim mixed:
//! per batch an aspect ratio (`H = ⌊base·a/14⌋·14`, `W = base`), per sample S views of one
//! frame folder, per view a random crop scale around the principal point, resize (bilinear
//! colour, nearest depth) with intrinsics kept consistent, colour jitter (shared across the
//! views unless a co-jitter draw says otherwise), grayscale and blur; then the cameras
//! re-based on the first view and the depth unprojected to camera and world points.
//!
//! Every random draw of batch k comes from a generator seeded with (seed, k), so batches do
//! not depend on the number of worker threads and a resumed run draws the same batches.
//!
//! Deviations from upstream `process_one_image`: no lanczos/safe-bound rescale and no 90°
//! rotation (`landscape_check`); the crop keeps the principal point as centred as the image
//! allows.

use super::gt::Batch;
use crate::augment::{Jitter, apply_colour};
use crate::run::rng_for;
use data::frames::{FrameView, Variant, list_samples, read_frame};
use data::geom::Intrinsics;
use data::transform::View;
use nalgebra::{Matrix4, Vector4};
use rand::Rng;
use std::path::{Path, PathBuf};

pub const VIEWS: [&str; 3] = ["head", "hand_left", "hand_right"];

#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AugConfig {
    pub aspects: [f64; 2],
    pub scales: [f64; 2],
    pub base_width: usize,
    /// Probability of colour jitter (brightness/contrast/saturation 0.5, hue 0.1).
    pub jitter_p: f64,
    /// Probability that each view gets its own jitter (released `cojitter_ratio` 0.5).
    pub cojitter: f64,
    pub grayscale_p: f64,
    pub blur_p: f64,
    /// Real depth beyond this many metres: clipped to it and kept valid (`clip`, as released:
    /// its `depth > 6 → 0` runs after the clip and never fires) or marked invalid (`invalid`).
    pub real_depth_max_m: f64,
    pub real_depth_beyond: String,
}

/// One frame-folder root.
#[derive(Clone, Debug)]
pub struct Source {
    pub root: PathBuf,
    pub variant: Variant,
    pub samples: Vec<(String, String, usize)>,
}

impl Source {
    pub fn open(root: &Path, variant: Variant) -> data::error::Result<Self> {
        Ok(Source { root: root.into(), variant, samples: list_samples(root)? })
    }
}

/// Real and sim sources with a mixing rule.
#[derive(Clone, Debug)]
pub struct Mixture {
    pub real: Vec<Source>,
    pub sim: Vec<Source>,
    /// Fraction of real samples; negative = proportional to the number of frames (released).
    pub real_ratio: f64,
}

impl Mixture {
    fn count(v: &[Source]) -> usize {
        v.iter().map(|s| s.samples.len()).sum()
    }
    pub fn len(&self) -> usize {
        Self::count(&self.real) + Self::count(&self.sim)
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// (source, sample index) drawn by the mixing rule.
    pub fn pick(&self, rng: &mut impl Rng) -> (&Source, usize) {
        let (nr, ns) = (Self::count(&self.real), Self::count(&self.sim));
        assert!(nr + ns > 0, "no training samples");
        let from_real = if self.real_ratio < 0.0 {
            rng.gen_range(0..nr + ns) < nr
        } else {
            nr > 0 && (ns == 0 || rng.gen_bool(self.real_ratio.clamp(0.0, 1.0)))
        };
        let (set, n) = if from_real { (&self.real, nr) } else { (&self.sim, ns) };
        let mut k = rng.gen_range(0..n);
        for s in set {
            if k < s.samples.len() {
                return (s, k);
            }
            k -= s.samples.len();
        }
        unreachable!("index within the set")
    }
}

/// Per-batch target size.
pub fn batch_shape(rng: &mut impl Rng, aug: &AugConfig) -> (usize, usize) {
    let a =
        if aug.aspects[1] > aug.aspects[0] { rng.gen_range(aug.aspects[0]..=aug.aspects[1]) } else { aug.aspects[0] };
    let a = (a * 100.0).round() / 100.0;
    let h = ((aug.base_width as f64 * a / 14.0).floor() as usize * 14).max(14);
    (h, aug.base_width)
}

/// A crop window of the target aspect around the principal point, scaled by `s` per axis.
fn crop_window(k: &Intrinsics, w: u32, h: u32, target_aspect: f64, sx: f64, sy: f64) -> (u32, u32, u32, u32) {
    let (mut cw, mut ch) = (w as f64 * sx, h as f64 * sy);
    if cw / ch > 1.0 / target_aspect {
        cw = ch / target_aspect;
    } else {
        ch = cw * target_aspect;
    }
    let (cw, ch) = (cw.round().clamp(1.0, w as f64) as u32, ch.round().clamp(1.0, h as f64) as u32);
    let x0 = (k.ppx - cw as f64 / 2.0).round().clamp(0.0, (w - cw) as f64) as u32;
    let y0 = (k.ppy - ch as f64 / 2.0).round().clamp(0.0, (h - ch) as f64) as u32;
    (x0, y0, cw, ch)
}

fn draw_jitter(rng: &mut impl Rng, aug: &AugConfig) -> Jitter {
    Jitter {
        on: rng.gen_bool(aug.jitter_p.clamp(0.0, 1.0)),
        b: rng.gen_range(0.5..1.5),
        c: rng.gen_range(0.5..1.5),
        s: rng.gen_range(0.5..1.5),
        hue: rng.gen_range(-0.1..0.1),
        gray: rng.gen_bool(aug.grayscale_p.clamp(0.0, 1.0)),
        blur: rng.gen_bool(aug.blur_p.clamp(0.0, 1.0)).then(|| rng.gen_range(0.1..1.0)),
    }
}

/// Load and augment one sample (S views of one frame folder at the batch size (h, w)) as a
/// batch of one (`train = false`: no augmentation, centred crop).
pub fn load_sample(
    src: &Source,
    idx: usize,
    views: usize,
    (h, w): (usize, usize),
    aug: &AugConfig,
    train: bool,
    rng: &mut impl Rng,
) -> data::error::Result<Batch> {
    let (task, ep, frame) = &src.samples[idx];
    let names: Vec<&str> = VIEWS[..views.min(3)].to_vec();
    let fv: Vec<FrameView> = read_frame(&src.root, src.variant, task, ep, *frame, &names)?;
    let shared = draw_jitter(rng, aug);
    let own = rng.gen_bool(aug.cojitter.clamp(0.0, 1.0));
    let c2w0 = data::geom::pose_matrix(&fv[0].c2w);
    let inv0 = c2w0.try_inverse().unwrap_or_else(Matrix4::identity);
    let mut s = Batch {
        b: 1,
        s: names.len(),
        h,
        w,
        images: vec![],
        depths: vec![],
        extrinsics: vec![],
        intrinsics: vec![],
        cam_points: vec![],
        world_points: vec![],
        point_masks: vec![],
        is_sim: vec![src.variant == Variant::Sim],
    };
    for v in fv {
        let (sx, sy) = if train {
            (
                rng.gen_range(aug.scales[0]..=aug.scales[1].max(aug.scales[0])).min(1.0),
                rng.gen_range(aug.scales[0]..=aug.scales[1].max(aug.scales[0])).min(1.0),
            )
        } else {
            (1.0, 1.0)
        };
        let mut depth = v.depth.clone();
        if src.variant == Variant::Real {
            let max = aug.real_depth_max_m as f32;
            let invalid = aug.real_depth_beyond == "invalid";
            depth
                .metres
                .iter_mut()
                .for_each(|d| *d = if *d > max { if invalid { 0.0 } else { max } } else { d.max(0.0) });
        }
        let view = View { rgb: v.rgb.clone(), depth: Some(depth), intrinsics: v.intrinsics };
        let (x0, y0, cw, ch) =
            crop_window(&view.intrinsics, view.rgb.width, view.rgb.height, h as f64 / w as f64, sx, sy);
        let view = view.cropped(x0, y0, cw, ch).resized(w as u32, h as u32);
        let n = w * h;
        let mut img = vec![0f32; 3 * n];
        for i in 0..n {
            for c in 0..3 {
                img[c * n + i] = view.rgb.data[i * 3 + c] as f32 / 255.0;
            }
        }
        if train {
            let j = if own { draw_jitter(rng, aug) } else { shared };
            apply_colour(&mut img, w, h, &j);
        }
        s.images.extend(img);
        let k = view.intrinsics;
        s.intrinsics.extend([k.fx, 0.0, k.ppx, 0.0, k.fy, k.ppy, 0.0, 0.0, 1.0].map(|x| x as f32));
        // Camera i → camera 0, then w2c_i = inverse (so view 0 is the identity).
        let rel = inv0 * data::geom::pose_matrix(&v.c2w);
        let w2c = rel.try_inverse().unwrap_or_else(Matrix4::identity);
        for r in 0..3 {
            for c in 0..4 {
                s.extrinsics.push(w2c[(r, c)] as f32);
            }
        }
        let d = view.depth.expect("frame-folder samples carry depth");
        for y in 0..h {
            for x in 0..w {
                let z = d.metres[y * w + x] as f64;
                let valid = z > 1e-8;
                let cp = Vector4::new((x as f64 - k.ppx) * z / k.fx, (y as f64 - k.ppy) * z / k.fy, z, 1.0);
                let wp = rel * cp;
                s.depths.push(z as f32);
                s.point_masks.push(valid);
                s.cam_points.extend([cp.x, cp.y, cp.z].map(|x| x as f32));
                s.world_points.extend([wp.x, wp.y, wp.z].map(|x| x as f32));
            }
        }
    }
    Ok(s)
}

/// Training batch number `k`: `samples` samples of `views` views, all at one drawn size.
pub fn train_batch(
    mix: &Mixture,
    aug: &AugConfig,
    samples: usize,
    views: usize,
    seed: u64,
    k: u64,
) -> data::error::Result<Batch> {
    let mut rng = rng_for(seed, k);
    let hw = batch_shape(&mut rng, aug);
    let picks: Vec<(&Source, usize)> = (0..samples).map(|_| mix.pick(&mut rng)).collect();
    let loaded: data::error::Result<Vec<Batch>> =
        picks.into_iter().map(|(s, i)| load_sample(s, i, views, hw, aug, true, &mut rng)).collect();
    Ok(Batch::concat(loaded?))
}
