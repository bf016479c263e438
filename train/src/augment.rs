//! Colour augmentation shared by both training loops: torchvision-ordered colour jitter
//! (brightness, contrast, saturation, hue), grayscale and a 5-tap Gaussian blur, on planar
//! `[3, H, W]` floats in [0, 1]. Each loop draws its own parameters (`Jitter`).

#[derive(Clone, Copy, Debug)]
pub struct Jitter {
    pub on: bool,
    pub b: f32,
    pub c: f32,
    pub s: f32,
    pub hue: f32,
    pub gray: bool,
    pub blur: Option<f32>,
}

fn luma(p: [f32; 3]) -> f32 {
    0.299 * p[0] + 0.587 * p[1] + 0.114 * p[2]
}

/// Colour jitter (torchvision order b, c, s, h), grayscale and a 5-tap Gaussian blur, on
/// `[3, H, W]` floats in [0, 1].
pub fn apply_colour(img: &mut [f32], w: usize, h: usize, j: &Jitter) {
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
                    tmp[y * w + x] = (-2i32..=2)
                        .map(|d| k[(d + 2) as usize] * src[y * w + (x as i32 + d).clamp(0, w as i32 - 1) as usize])
                        .sum::<f32>()
                        / ks;
                }
            }
            for y in 0..h {
                for x in 0..w {
                    plane[y * w + x] = (-2i32..=2)
                        .map(|d| k[(d + 2) as usize] * tmp[(y as i32 + d).clamp(0, h as i32 - 1) as usize * w + x])
                        .sum::<f32>()
                        / ks;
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
    let mut hh = if mx == p[0] {
        ((p[1] - p[2]) / d).rem_euclid(6.0)
    } else if mx == p[1] {
        (p[2] - p[0]) / d + 2.0
    } else {
        (p[0] - p[1]) / d + 4.0
    } / 6.0;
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
