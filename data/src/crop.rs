//! Crop windows with the intrinsics that follow them, and the bilinear crop-and-resize the
//! video model's samples use (the released `gen_crop_config` draw included).

use crate::geom::Intrinsics;
use rand::Rng;

/// A crop window on the colour image of one view (pixels).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Crop {
    pub x0: u32,
    pub y0: u32,
    pub w: u32,
    pub h: u32,
}

impl Crop {
    pub fn full(k: &Intrinsics) -> Crop {
        Crop { x0: 0, y0: 0, w: k.width, h: k.height }
    }
    /// The released `gen_crop_config`: start ≤ 1/8 of the side, size ≥ 7/8 (within the image).
    pub fn random(k: &Intrinsics, rng: &mut impl Rng) -> Crop {
        let (w, h) = (k.width, k.height);
        let y0 = rng.gen_range(0..=h / 8);
        let x0 = rng.gen_range(0..=w / 8);
        let ch = rng.gen_range((7 * h / 8).min(h - y0)..=h - y0);
        let cw = rng.gen_range((7 * w / 8).min(w - x0)..=w - x0);
        Crop { x0, y0, w: cw, h: ch }
    }
}

/// Bilinear crop-and-resize (half-pixel centres, no antialiasing) of a `c`-channel interleaved
/// image `w`×`h`; the crop is given in a frame of `ref_w`×`ref_h` (the colour image) and scaled
/// to this image's size. Returns planar `c × oh × ow`.
pub fn crop_resize(
    img: &[f32],
    c: usize,
    (w, h): (usize, usize),
    crop: &Crop,
    (ref_w, ref_h): (u32, u32),
    (ow, oh): (usize, usize),
) -> Vec<f32> {
    let (sx, sy) = (w as f64 / ref_w as f64, h as f64 / ref_h as f64);
    let (x0, y0, cw, ch) = (crop.x0 as f64 * sx, crop.y0 as f64 * sy, crop.w as f64 * sx, crop.h as f64 * sy);
    let taps = |o: usize, n_out: usize, start: f64, len: f64, n_in: usize| {
        let s = (start + (o as f64 + 0.5) * len / n_out as f64 - 0.5).clamp(0.0, (n_in - 1) as f64);
        let i0 = s.floor() as usize;
        (i0, (i0 + 1).min(n_in - 1), (s - i0 as f64) as f32)
    };
    let xs: Vec<_> = (0..ow).map(|o| taps(o, ow, x0, cw, w)).collect();
    let ys: Vec<_> = (0..oh).map(|o| taps(o, oh, y0, ch, h)).collect();
    let mut out = vec![0f32; c * oh * ow];
    for (oy, &(y0, y1, ly)) in ys.iter().enumerate() {
        for (ox, &(x0, x1, lx)) in xs.iter().enumerate() {
            for k in 0..c {
                let at = |x: usize, y: usize| img[(y * w + x) * c + k];
                let top = at(x0, y0) * (1.0 - lx) + at(x1, y0) * lx;
                let bot = at(x0, y1) * (1.0 - lx) + at(x1, y1) * lx;
                out[(k * oh + oy) * ow + ox] = top * (1.0 - ly) + bot * ly;
            }
        }
    }
    out
}

/// Intrinsics of view `v` after `crop` and the resize to `w`×`h`.
pub fn window_intrinsics(k: &Intrinsics, crop: &Crop, (w, h): (usize, usize)) -> Intrinsics {
    k.cropped(crop.x0, crop.y0, crop.w, crop.h).resized(w as u32, h as u32)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crop_resize_identity_and_shift() {
        let (w, h) = (8, 6);
        let img: Vec<f32> = (0..w * h).map(|i| i as f32).collect();
        let k = Intrinsics { fx: 10.0, fy: 10.0, ppx: 4.0, ppy: 3.0, width: w as u32, height: h as u32 };
        assert_eq!(crop_resize(&img, 1, (w, h), &Crop::full(&k), (8, 6), (w, h)), img);
        let c = Crop { x0: 2, y0: 1, w: 4, h: 3 };
        let r = crop_resize(&img, 1, (w, h), &c, (8, 6), (4, 3));
        assert_eq!(r[0], img[w + 2]);
        // The intrinsics follow: the principal point moves with the crop.
        let kc = window_intrinsics(&k, &c, (4, 3));
        assert_eq!((kc.ppx, kc.ppy, kc.width), (2.0, 2.0, 4));
    }
}
