//! The conditions of video generation, computed from edited depth, cameras and poses:
//! - Canny of depth, OpenCV semantics (min–max to 0…255 truncated to u8, optional 5×5 σ=1
//!   Gaussian blur, 3×3 Sobel, L1 magnitude, OpenCV's non-maximum suppression, hysteresis):
//!   the editing variant blurs with high threshold 10, the annotation variant does not, with 50;
//! - ray maps: camera origin and unit direction through pixel centres (u+0.5, v+0.5), world
//!   frame, 6 channels — not Plücker;
//! - trajectory/action maps: grey 50 canvas, per arm a filled circle of radius 50 px coloured by
//!   matplotlib Greens (left) / Reds (right) at gripper/120 at the tool point (+0.23 m along the
//!   end effector's z for A2D), and three 8-px lines to the 0.1 m axis points;
//! - global depth normalisation over a clip and its views → [−1, 1];
//! - resizing to the latent grid (`resize_conditions`): memory frames bilinear per frame, future
//!   frames trilinear in time and space, `align_corners = False` (torch's `interpolate`).

use crate::geom::{Intrinsics, Pose};
use nalgebra::{Point3, Vector3};

/// Depth → u8 as `cv2.normalize(NORM_MINMAX, 0, 255)` then `astype(uint8)`; invalid (≤ 0 or
/// non-finite) pixels are 0 before normalising, as released.
pub fn depth_to_u8(d: &[f32]) -> Vec<u8> {
    let v: Vec<f32> = d.iter().map(|&z| if z > 0.0 && z.is_finite() { z } else { 0.0 }).collect();
    let (lo, hi) = v.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(l, h), &z| (l.min(z), h.max(z)));
    let span = hi - lo;
    v.iter().map(|&z| if span > 0.0 { ((z - lo) / span * 255.0) as u8 } else { 0 }).collect()
}

fn reflect101(i: i64, n: i64) -> usize {
    if n == 1 {
        return 0;
    }
    let mut i = i;
    while i < 0 || i >= n {
        i = if i < 0 { -i } else { 2 * (n - 1) - i };
    }
    i as usize
}

/// `cv2.GaussianBlur(img, (5, 5), 1)` (separable, BORDER_REFLECT_101, rounded).
pub fn gaussian5(img: &[u8], w: usize, h: usize) -> Vec<u8> {
    let g: Vec<f32> = (-2..=2).map(|i: i32| (-(i * i) as f32 / 2.0).exp()).collect();
    let s: f32 = g.iter().sum();
    let g: Vec<f32> = g.iter().map(|x| x / s).collect();
    let mut tmp = vec![0f32; w * h];
    for (row, t) in img.chunks_exact(w).zip(tmp.chunks_exact_mut(w)) {
        // Interior by windows (vectorised), the two columns at each border reflected.
        if w >= 5 {
            for (o, win) in t[2..w - 2].iter_mut().zip(row.windows(5)) {
                *o = g[0] * win[0] as f32
                    + g[1] * win[1] as f32
                    + g[2] * win[2] as f32
                    + g[3] * win[3] as f32
                    + g[4] * win[4] as f32;
            }
        }
        for x in (0..w).filter(|&x| x < 2 || x + 2 >= w) {
            t[x] = (0..5).map(|k| g[k] * row[reflect101(x as i64 + k as i64 - 2, w as i64)] as f32).sum();
        }
    }
    let mut out = vec![0u8; w * h];
    for (y, o) in out.chunks_exact_mut(w).enumerate() {
        let r: [&[f32]; 5] = std::array::from_fn(|k| {
            let j = reflect101(y as i64 + k as i64 - 2, h as i64) * w;
            &tmp[j..j + w]
        });
        for (x, o) in o.iter_mut().enumerate() {
            let v = g[0] * r[0][x] + g[1] * r[1][x] + g[2] * r[2][x] + g[3] * r[3][x] + g[4] * r[4][x];
            *o = (v + 0.5).clamp(0.0, 255.0) as u8;
        }
    }
    out
}

/// `cv2.Canny(img, low, high)` with aperture 3 and L1 gradient; 255 on edges.
pub fn canny(img: &[u8], w: usize, h: usize, low: f32, high: f32) -> Vec<u8> {
    let (low, high) = if low > high { (high, low) } else { (low, high) };
    let px = |x: i64, y: i64| img[y.clamp(0, h as i64 - 1) as usize * w + x.clamp(0, w as i64 - 1) as usize] as i32;
    let mut dx = vec![0i32; w * h];
    let mut dy = vec![0i32; w * h];
    let mut mag = vec![0i32; w * h];
    for y in 0..h {
        let (i0, i1) = (y * w, (y + 1) * w);
        if y > 0 && y + 1 < h && w > 2 {
            // Interior of the row by slices (the clamped reads below are for the border).
            let (u, c, d) = (&img[i0 - w..i0], &img[i0..i1], &img[i1..i1 + w]);
            let a = |r: &[u8], x: usize| r[x] as i32;
            for x in 1..w - 1 {
                let gx = a(u, x + 1) + 2 * a(c, x + 1) + a(d, x + 1) - a(u, x - 1) - 2 * a(c, x - 1) - a(d, x - 1);
                let gy = a(d, x - 1) + 2 * a(d, x) + a(d, x + 1) - a(u, x - 1) - 2 * a(u, x) - a(u, x + 1);
                dx[i0 + x] = gx;
                dy[i0 + x] = gy;
                mag[i0 + x] = gx.abs() + gy.abs();
            }
        }
        let border = y == 0 || y + 1 == h || w <= 2;
        for x in (0..w).filter(|&x| border || x == 0 || x + 1 == w) {
            let (x, y) = (x as i64, y as i64);
            let gx = px(x + 1, y - 1) + 2 * px(x + 1, y) + px(x + 1, y + 1)
                - px(x - 1, y - 1)
                - 2 * px(x - 1, y)
                - px(x - 1, y + 1);
            let gy = px(x - 1, y + 1) + 2 * px(x, y + 1) + px(x + 1, y + 1)
                - px(x - 1, y - 1)
                - 2 * px(x, y - 1)
                - px(x + 1, y - 1);
            let i = y as usize * w + x as usize;
            dx[i] = gx;
            dy[i] = gy;
            mag[i] = gx.abs() + gy.abs();
        }
    }
    let m = |x: i64, y: i64| {
        if x < 0 || y < 0 || x >= w as i64 || y >= h as i64 { 0 } else { mag[y as usize * w + x as usize] }
    };
    // 0 none, 1 weak, 2 strong.
    let mut state = vec![0u8; w * h];
    let tan22 = (22.5f64).to_radians().tan();
    let tan67 = (67.5f64).to_radians().tan();
    let mut stack = vec![];
    for y in 0..h as i64 {
        for x in 0..w as i64 {
            let i = y as usize * w + x as usize;
            let v = mag[i];
            if v as f32 <= low {
                continue;
            }
            let (ax, ay) = (dx[i].abs() as f64, dy[i].abs() as f64);
            let keep = if ay < ax * tan22 {
                v > m(x - 1, y) && v >= m(x + 1, y)
            } else if ay > ax * tan67 {
                v > m(x, y - 1) && v >= m(x, y + 1)
            } else {
                let s = if (dx[i] ^ dy[i]) < 0 { -1 } else { 1 };
                v > m(x - s, y - 1) && v > m(x + s, y + 1)
            };
            if keep {
                if v as f32 > high {
                    state[i] = 2;
                    stack.push(i);
                } else {
                    state[i] = 1;
                }
            }
        }
    }
    while let Some(i) = stack.pop() {
        let (x, y) = ((i % w) as i64, (i / w) as i64);
        for ny in y - 1..=y + 1 {
            for nx in x - 1..=x + 1 {
                if nx < 0 || ny < 0 || nx >= w as i64 || ny >= h as i64 {
                    continue;
                }
                let j = ny as usize * w + nx as usize;
                if state[j] == 1 {
                    state[j] = 2;
                    stack.push(j);
                }
            }
        }
    }
    state.into_iter().map(|s| if s == 2 { 255 } else { 0 }).collect()
}

/// The editing variant (`vis_utils.depth_canny`): blur, then Canny(0, `high`).
pub fn depth_canny_edit(d: &[f32], w: usize, h: usize, high: f32) -> Vec<u8> {
    canny(&gaussian5(&depth_to_u8(d), w, h), w, h, 0.0, high)
}

/// The annotation variant (`preprocess_agibot_dataset.depth_canny`): no blur, Canny(0, 50).
pub fn depth_canny_annotate(d: &[f32], w: usize, h: usize) -> Vec<u8> {
    canny(&depth_to_u8(d), w, h, 0.0, 50.0)
}

/// Ray origins and unit directions per pixel (row-major, H·W each).
pub fn ray_map(k: &Intrinsics, c2w: &Pose) -> (Vec<[f32; 3]>, Vec<[f32; 3]>) {
    let (w, h) = (k.width as usize, k.height as usize);
    let o = c2w.translation.vector;
    let r = c2w.rotation.to_rotation_matrix();
    let mut os = Vec::with_capacity(w * h);
    let mut ds = Vec::with_capacity(w * h);
    for v in 0..h {
        for u in 0..w {
            let d =
                (r * Vector3::new((u as f64 + 0.5 - k.ppx) / k.fx, (v as f64 + 0.5 - k.ppy) / k.fy, 1.0)).normalize();
            os.push([o.x as f32, o.y as f32, o.z as f32]);
            ds.push([d.x as f32, d.y as f32, d.z as f32]);
        }
    }
    (os, ds)
}

/// Min–max over every value given (all views and frames of a clip) → [0, 1] → [−1, 1].
pub fn normalize_global(values: &mut [f32]) {
    let (lo, hi) = values.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(l, h), &v| (l.min(v), h.max(v)));
    let span = (hi - lo).max(f32::MIN_POSITIVE);
    for v in values.iter_mut() {
        *v = ((*v - lo) / span - 0.5) / 0.5;
    }
}

/// Linear resampling weights along one axis as torch's `interpolate(align_corners=False)` for
/// linear modes: source = max(0, (dst + 0.5)·in/out − 0.5), neighbours ⌊source⌋ and the next
/// (clamped), no antialiasing.
fn linear_taps(n_in: usize, n_out: usize) -> Vec<(usize, usize, f32)> {
    let scale = n_in as f64 / n_out as f64;
    (0..n_out)
        .map(|o| {
            let s = ((o as f64 + 0.5) * scale - 0.5).max(0.0);
            let i0 = (s.floor() as usize).min(n_in - 1);
            let i1 = (i0 + 1).min(n_in - 1);
            (i0, i1, (s - i0 as f64) as f32)
        })
        .collect()
}

/// Resample axis `axis` of a C-order array of `shape` to `n_out` entries (linear).
pub fn resize_axis(data: &[f32], shape: &[usize], axis: usize, n_out: usize) -> (Vec<f32>, Vec<usize>) {
    let n_in = shape[axis];
    let outer: usize = shape[..axis].iter().product();
    let inner: usize = shape[axis + 1..].iter().product();
    let taps = linear_taps(n_in, n_out);
    let mut out = vec![0f32; outer * n_out * inner];
    for o in 0..outer {
        for (k, &(i0, i1, l)) in taps.iter().enumerate() {
            let (a, b) = ((o * n_in + i0) * inner, (o * n_in + i1) * inner);
            let dst = (o * n_out + k) * inner;
            for j in 0..inner {
                out[dst + j] = data[a + j] * (1.0 - l) + data[b + j] * l;
            }
        }
    }
    let mut s = shape.to_vec();
    s[axis] = n_out;
    (out, s)
}

/// The authors' `resize_traj_and_ray` on `(B, C, V, T, H, W)`: the first `n_mem` frames are
/// resized bilinearly to `h`×`w` one by one, the remaining frames trilinearly to `t_future`×`h`×`w`;
/// the two are concatenated in time.
pub fn resize_conditions(
    data: &[f32],
    shape: [usize; 6],
    n_mem: usize,
    t_future: usize,
    h: usize,
    w: usize,
) -> (Vec<f32>, [usize; 6]) {
    let [b, c, v, t, hi, wi] = shape;
    let outer = b * c * v;
    let frame = hi * wi;
    let mut out = Vec::with_capacity(outer * (n_mem + t_future) * h * w);
    for o in 0..outer {
        let clip = &data[o * t * frame..(o + 1) * t * frame];
        let (m, _) = resize_axis(&clip[..n_mem * frame], &[n_mem, hi, wi], 1, h);
        let (m, _) = resize_axis(&m, &[n_mem, h, wi], 2, w);
        let (f, _) = resize_axis(&clip[n_mem * frame..], &[t - n_mem, hi, wi], 0, t_future);
        let (f, _) = resize_axis(&f, &[t_future, hi, wi], 1, h);
        let (f, _) = resize_axis(&f, &[t_future, h, wi], 2, w);
        out.extend_from_slice(&m);
        out.extend_from_slice(&f);
    }
    (out, [b, c, v, n_mem + t_future, h, w])
}

const GREENS: [u32; 9] = [0xf7fcf5, 0xe5f5e0, 0xc7e9c0, 0xa1d99b, 0x74c476, 0x41ab5d, 0x238b45, 0x006d2c, 0x00441b];
const REDS: [u32; 9] = [0xfff5f0, 0xfee0d2, 0xfcbba1, 0xfc9272, 0xfb6a4a, 0xef3b2c, 0xcb181d, 0xa50f15, 0x67000d];

/// matplotlib's `Greens`/`Reds` (256-entry LUT of the 9 ColorBrewer anchors) at `x`, 0…255.
pub fn colormap(left: bool, x: f64) -> [u8; 3] {
    let anchors = if left { &GREENS } else { &REDS };
    let idx = ((x * 256.0).floor() as i64).clamp(0, 255) as f64 / 255.0;
    let f = idx * 8.0;
    let (i, t) = ((f.floor() as usize).min(7), f - f.floor().min(7.0));
    let c = |a: u32, s: u32| ((a >> s) & 0xff) as f64;
    std::array::from_fn(|k| {
        let s = 16 - 8 * k as u32;
        (c(anchors[i], s) * (1.0 - t) + c(anchors[i + 1], s) * t) as u8
    })
}

const AXIS_COLOURS: [[[u8; 3]; 3]; 2] =
    [[[0, 0, 255], [255, 255, 0], [0, 255, 255]], [[255, 0, 255], [255, 0, 0], [0, 255, 0]]];

fn disc(img: &mut [u8], w: usize, h: usize, cx: f64, cy: f64, r: f64, col: [u8; 3]) {
    let (x0, x1) = ((cx - r).floor().max(0.0) as usize, ((cx + r).ceil() as i64).clamp(0, w as i64 - 1) as usize);
    let (y0, y1) = ((cy - r).floor().max(0.0) as usize, ((cy + r).ceil() as i64).clamp(0, h as i64 - 1) as usize);
    for y in y0..=y1 {
        for x in x0..=x1 {
            if (x as f64 - cx).powi(2) + (y as f64 - cy).powi(2) <= r * r {
                img[(y * w + x) * 3..(y * w + x) * 3 + 3].copy_from_slice(&col);
            }
        }
    }
}

fn thick_line(img: &mut [u8], w: usize, h: usize, a: (f64, f64), b: (f64, f64), thickness: f64, col: [u8; 3]) {
    let r = thickness / 2.0;
    let (x0, x1) = ((a.0.min(b.0) - r).floor().max(0.0) as i64, ((a.0.max(b.0) + r).ceil()).min(w as f64 - 1.0) as i64);
    let (y0, y1) = ((a.1.min(b.1) - r).floor().max(0.0) as i64, ((a.1.max(b.1) + r).ceil()).min(h as f64 - 1.0) as i64);
    let (vx, vy) = (b.0 - a.0, b.1 - a.1);
    let l2 = (vx * vx + vy * vy).max(1e-12);
    for y in y0..=y1 {
        for x in x0..=x1 {
            let t = (((x as f64 - a.0) * vx + (y as f64 - a.1) * vy) / l2).clamp(0.0, 1.0);
            let (px, py) = (a.0 + t * vx - x as f64, a.1 + t * vy - y as f64);
            if px * px + py * py <= r * r {
                let i = (y as usize * w + x as usize) * 3;
                img[i..i + 3].copy_from_slice(&col);
            }
        }
    }
}

/// One view's action map (RGB, H·W·3) for end-effector poses `ee` (world, [left, right]) with
/// tool offsets `tcp` and gripper states 0…120.
pub fn action_map(k: &Intrinsics, c2w: &Pose, ee: &[Pose; 2], tcp: &[[f64; 3]; 2], gripper: [f64; 2]) -> Vec<u8> {
    action_map_sized(k, c2w, ee, tcp, gripper, 50.0, 8.0)
}

/// `action_map` with another disc radius and line width (the released 50 / 8 px belong to
/// 384×512 maps; smaller maps scale both with the width).
pub fn action_map_sized(
    k: &Intrinsics,
    c2w: &Pose,
    ee: &[Pose; 2],
    tcp: &[[f64; 3]; 2],
    gripper: [f64; 2],
    radius: f64,
    width: f64,
) -> Vec<u8> {
    let (w, h) = (k.width as usize, k.height as usize);
    let mut img = vec![50u8; w * h * 3];
    let w2c = c2w.inverse();
    for a in 0..2 {
        let tool = ee[a] * Pose::translation(tcp[a][0], tcp[a][1], tcp[a][2]);
        let proj = |p: Point3<f64>| k.project(&(w2c * (tool * p)));
        let Some(o) = proj(Point3::origin()) else { continue };
        if o.0 < 0.0 || o.1 < 0.0 || o.0 >= w as f64 || o.1 >= h as f64 {
            continue;
        }
        disc(&mut img, w, h, o.0, o.1, radius, colormap(a == 0, gripper[a] / 120.0));
        for (ax, col) in AXIS_COLOURS[a].iter().enumerate() {
            let mut p = Point3::origin();
            p[ax] = 0.1;
            if let Some(e) = proj(p) {
                thick_line(&mut img, w, h, o, e, width, *col);
            }
        }
    }
    img
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blur_matches_the_direct_reflected_formula_at_every_pixel() {
        // The windowed fast path against the plain reflected definition, small sizes included.
        let g: Vec<f32> = (-2..=2).map(|i: i32| (-(i * i) as f32 / 2.0).exp()).collect();
        let sum: f32 = g.iter().sum();
        let g: Vec<f32> = g.iter().map(|x| x / sum).collect();
        let mut state = 9u32;
        for (w, h) in [(9, 6), (3, 4), (2, 2), (17, 1)] {
            let img: Vec<u8> = (0..w * h)
                .map(|_| {
                    state = state.wrapping_mul(1664525).wrapping_add(1013904223);
                    (state >> 24) as u8
                })
                .collect();
            let at = |x: i64, y: i64| img[reflect101(y, h as i64) * w + reflect101(x, w as i64)] as f32;
            let tmp: Vec<f32> = (0..w * h)
                .map(|i| (0..5).map(|k| g[k] * at((i % w) as i64 + k as i64 - 2, (i / w) as i64)).sum())
                .collect();
            let blurred = gaussian5(&img, w, h);
            for i in 0..w * h {
                let (x, y) = ((i % w) as i64, (i / w) as i64);
                let t = |k: usize| tmp[reflect101(y + k as i64 - 2, h as i64) * w + x as usize];
                let v = g[0] * t(0) + g[1] * t(1) + g[2] * t(2) + g[3] * t(3) + g[4] * t(4);
                assert_eq!(blurred[i], (v + 0.5).clamp(0.0, 255.0) as u8, "{w}×{h} at {i}");
            }
        }
    }

    #[test]
    fn canny_finds_a_step_and_ignores_flat_regions() {
        let (w, h) = (32, 16);
        let d: Vec<f32> = (0..w * h).map(|i| if i % w < 16 { 1.0 } else { 2.0 }).collect();
        let e = depth_canny_edit(&d, w, h, 10.0);
        let cols: std::collections::BTreeSet<usize> = (0..w * h).filter(|&i| e[i] == 255).map(|i| i % w).collect();
        assert!(!cols.is_empty() && cols.iter().all(|c| (14..=17).contains(c)), "{cols:?}");
        // One pixel wide after non-maximum suppression, on every row.
        for y in 0..h {
            assert_eq!((0..w).filter(|x| e[y * w + x] == 255).count(), 1, "row {y}");
        }
        let flat = depth_canny_annotate(&vec![1.5; w * h], w, h);
        assert!(flat.iter().all(|v| *v == 0));
        assert_eq!(depth_to_u8(&[1.0, 2.0, 0.0, f32::NAN]), vec![127, 255, 0, 0]);
    }

    #[test]
    fn colormaps_and_action_maps() {
        assert_eq!(colormap(true, 0.0), [0xf7, 0xfc, 0xf5]);
        assert_eq!(colormap(false, 1.0), [0x67, 0x00, 0x0d]);
        let k = Intrinsics { fx: 200.0, fy: 200.0, ppx: 160.0, ppy: 120.0, width: 320, height: 240 };
        // EE 1 m in front of the camera, tool along its z.
        let ee = [Pose::translation(0.0, 0.0, 0.77), Pose::translation(5.0, 0.0, 0.77)];
        let img = action_map(&k, &Pose::identity(), &ee, &[[0.0, 0.0, 0.23]; 2], [120.0, 0.0]);
        let at = |x: usize, y: usize| [img[(y * 320 + x) * 3], img[(y * 320 + x) * 3 + 1], img[(y * 320 + x) * 3 + 2]];
        assert_eq!(at(0, 0), [50, 50, 50]);
        // The +x axis line (blue for the left arm) runs 20 px to the right of the centre.
        assert_eq!(at(175, 120), [0, 0, 255]);
        // Disc coloured by the closed gripper, away from the lines.
        assert_eq!(at(160, 160), colormap(true, 1.0));
    }
}
