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
use data::frames::{FrameView, Variant, list_samples, read_frame};
use data::geom::Intrinsics;
use data::transform::View;
use nalgebra::{Matrix4, Vector4};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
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
        let from_real = if self.real_ratio < 0.0 { rng.gen_range(0..nr + ns) < nr } else { nr > 0 && (ns == 0 || rng.gen_bool(self.real_ratio.clamp(0.0, 1.0))) };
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
    let a = if aug.aspects[1] > aug.aspects[0] { rng.gen_range(aug.aspects[0]..=aug.aspects[1]) } else { aug.aspects[0] };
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

#[derive(Clone, Copy, Debug)]
pub(crate) struct Jitter {
    pub on: bool,
    pub b: f32,
    pub c: f32,
    pub s: f32,
    pub hue: f32,
    pub gray: bool,
    pub blur: Option<f32>,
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

fn luma(p: [f32; 3]) -> f32 {
    0.299 * p[0] + 0.587 * p[1] + 0.114 * p[2]
}

/// Colour jitter (torchvision order b, c, s, h), grayscale and a 5-tap Gaussian blur, on
/// `[3, H, W]` floats in [0, 1].
pub(crate) fn apply_colour(img: &mut [f32], w: usize, h: usize, j: &Jitter) {
    let n = w * h;
    let px = |img: &[f32], i: usize| [img[i], img[n + i], img[2 * n + i]];
    let set = |img: &mut [f32], i: usize, p: [f32; 3]| {
        for c in 0..3 {
            img[c * n + i] = p[c].clamp(0.0, 1.0);
        }
    };
    if j.on {
        for i in 0..n {
            let p = px(img, i);
            set(img, i, p.map(|v| v * j.b));
        }
        let mean = (0..n).map(|i| luma(px(img, i))).sum::<f32>() / n as f32;
        for i in 0..n {
            let p = px(img, i);
            set(img, i, p.map(|v| mean + (v - mean) * j.c));
        }
        for i in 0..n {
            let p = px(img, i);
            let g = luma(p);
            set(img, i, p.map(|v| g + (v - g) * j.s));
        }
        if j.hue != 0.0 {
            for i in 0..n {
                set(img, i, hue_shift(px(img, i), j.hue));
            }
        }
    }
    if j.gray {
        for i in 0..n {
            let g = luma(px(img, i));
            set(img, i, [g, g, g]);
        }
    }
    if let Some(sigma) = j.blur {
        let k: Vec<f32> = (-2i32..=2).map(|d| (-(d * d) as f32 / (2.0 * sigma * sigma)).exp()).collect();
        let ks: f32 = k.iter().sum();
        for c in 0..3 {
            let plane = &mut img[c * n..(c + 1) * n];
            let src = plane.to_vec();
            let mut tmp = vec![0f32; n];
            for y in 0..h {
                for x in 0..w {
                    tmp[y * w + x] = (-2i32..=2).map(|d| k[(d + 2) as usize] * src[y * w + (x as i32 + d).clamp(0, w as i32 - 1) as usize]).sum::<f32>() / ks;
                }
            }
            for y in 0..h {
                for x in 0..w {
                    plane[y * w + x] = (-2i32..=2).map(|d| k[(d + 2) as usize] * tmp[(y as i32 + d).clamp(0, h as i32 - 1) as usize * w + x]).sum::<f32>() / ks;
                }
            }
        }
    }
}

/// Rotate the hue by `shift` turns (HSV).
fn hue_shift(p: [f32; 3], shift: f32) -> [f32; 3] {
    let (mx, mn) = (p[0].max(p[1]).max(p[2]), p[0].min(p[1]).min(p[2]));
    let d = mx - mn;
    if d <= 0.0 {
        return p;
    }
    let mut hh = if mx == p[0] { ((p[1] - p[2]) / d).rem_euclid(6.0) } else if mx == p[1] { (p[2] - p[0]) / d + 2.0 } else { (p[0] - p[1]) / d + 4.0 } / 6.0;
    hh = (hh + shift).rem_euclid(1.0);
    let (s, v) = (d / mx, mx);
    let hi = (hh * 6.0).floor();
    let f = hh * 6.0 - hi;
    let (pp, q, t) = (v * (1.0 - s), v * (1.0 - s * f), v * (1.0 - s * (1.0 - f)));
    match hi as i32 % 6 {
        0 => [v, t, pp],
        1 => [q, v, pp],
        2 => [pp, v, t],
        3 => [pp, q, v],
        4 => [t, pp, v],
        _ => [v, pp, q],
    }
}

/// Load and augment one sample (S views of one frame folder at the batch size (h, w)) as a
/// batch of one (`train = false`: no augmentation, centred crop).
pub fn load_sample(src: &Source, idx: usize, views: usize, (h, w): (usize, usize), aug: &AugConfig, train: bool, rng: &mut impl Rng) -> data::error::Result<Batch> {
    let (task, ep, frame) = &src.samples[idx];
    let names: Vec<&str> = VIEWS[..views.min(3)].to_vec();
    let fv: Vec<FrameView> = read_frame(&src.root, src.variant, task, ep, *frame, &names)?;
    let shared = draw_jitter(rng, aug);
    let own = rng.gen_bool(aug.cojitter.clamp(0.0, 1.0));
    let c2w0 = data::geom::pose_matrix(&fv[0].c2w);
    let inv0 = c2w0.try_inverse().unwrap_or_else(Matrix4::identity);
    let mut s = Batch { b: 1, s: names.len(), h, w, images: vec![], depths: vec![], extrinsics: vec![], intrinsics: vec![], cam_points: vec![], world_points: vec![], point_masks: vec![], is_sim: vec![src.variant == Variant::Sim] };
    for v in fv {
        let (sx, sy) = if train { (rng.gen_range(aug.scales[0]..=aug.scales[1].max(aug.scales[0])).min(1.0), rng.gen_range(aug.scales[0]..=aug.scales[1].max(aug.scales[0])).min(1.0)) } else { (1.0, 1.0) };
        let mut depth = v.depth.clone();
        if src.variant == Variant::Real {
            let max = aug.real_depth_max_m as f32;
            let invalid = aug.real_depth_beyond == "invalid";
            depth.metres.iter_mut().for_each(|d| *d = if *d > max { if invalid { 0.0 } else { max } } else { d.max(0.0) });
        }
        let view = View { rgb: v.rgb.clone(), depth: Some(depth), intrinsics: v.intrinsics };
        let (x0, y0, cw, ch) = crop_window(&view.intrinsics, view.rgb.width, view.rgb.height, h as f64 / w as f64, sx, sy);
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
        let d = view.depth.expect("depth");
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

/// A generator for draw k of stream `seed` (batches: one stream per run).
pub fn rng_for(seed: u64, k: u64) -> ChaCha8Rng {
    let mut r = ChaCha8Rng::seed_from_u64(seed);
    r.set_stream(k);
    r
}

/// Training batch number `k`: `samples` samples of `views` views, all at one drawn size.
pub fn train_batch(mix: &Mixture, aug: &AugConfig, samples: usize, views: usize, seed: u64, k: u64) -> data::error::Result<Batch> {
    let mut rng = rng_for(seed, k);
    let hw = batch_shape(&mut rng, aug);
    let picks: Vec<(&Source, usize)> = (0..samples).map(|_| mix.pick(&mut rng)).collect();
    let loaded: data::error::Result<Vec<Batch>> = picks.into_iter().map(|(s, i)| load_sample(s, i, views, hw, aug, true, &mut rng)).collect();
    Ok(Batch::concat(loaded?))
}
