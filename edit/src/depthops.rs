//! Depth images from points and their repair: z-buffer point splatting, the released 3×3
//! min-fill with a 3 m cap, our edge-aware median fill (default), see-through repair of sparse
//! foreground, and the flying-pixel filter applied to source depth before unprojection.
//! Depth buffers are row-major metres with `+inf` for "no sample".

use crate::cloud::Affine32;
use data::geom::{Intrinsics, Pose};

/// The released last-resort depth for pixels nothing covers (m).
pub const FAR_DEFAULT: f32 = 3.0;

/// A camera for fast projection: the w2c transform in f32 and the intrinsics.
#[derive(Clone, Copy, Debug)]
pub struct Projector {
    w2c: Affine32,
    fx: f32,
    fy: f32,
    cx: f32,
    cy: f32,
    pub width: usize,
    pub height: usize,
}

impl Projector {
    pub fn new(k: &Intrinsics, c2w: &Pose) -> Self {
        Projector {
            w2c: Affine32::new(&c2w.inverse()),
            fx: k.fx as f32,
            fy: k.fy as f32,
            cx: k.ppx as f32,
            cy: k.ppy as f32,
            width: k.width as usize,
            height: k.height as usize,
        }
    }
    /// Whether a world sphere may be seen (conservative test against the four side planes and
    /// the image plane's back).
    pub fn sphere_visible(&self, c: &[f32; 3], r: f32) -> bool {
        let [x, y, z] = self.w2c.apply(c);
        if z < -r {
            return false;
        }
        let (wf, hf) = (self.width as f32, self.height as f32);
        // Inside ⇔ n·p ≥ 0 for the planes u ≥ −0.5, u < W − 0.5, v ≥ −0.5, v < H − 0.5.
        let planes = [
            (self.fx, 0.0, self.cx + 0.5),
            (-self.fx, 0.0, wf - 0.5 - self.cx),
            (0.0, self.fy, self.cy + 0.5),
            (0.0, -self.fy, hf - 0.5 - self.cy),
        ];
        planes.iter().all(|(a, b, cz)| (a * x + b * y + cz * z) / (a * a + b * b + cz * cz).sqrt() >= -r)
    }

    /// Pixel index and z of a world point (rounded to the nearest pixel, as released).
    #[inline]
    pub fn project(&self, p: &[f32; 3]) -> Option<(usize, f32)> {
        self.project_xy(p).map(|(x, y, z)| (y * self.width + x, z))
    }

    /// Pixel column, row and z of a world point (`project` without the flattening).
    #[inline]
    pub fn project_xy(&self, p: &[f32; 3]) -> Option<(usize, usize, f32)> {
        let [x, y, z] = self.w2c.apply(p);
        if z <= 1e-6 {
            return None;
        }
        let iz = 1.0 / z;
        // Round half away from zero (torch.round differs only at exact .5) via floor(x + 0.5),
        // which for the non-negative coordinates kept is a truncating cast.
        let u = self.fx * x * iz + self.cx + 0.5;
        let v = self.fy * y * iz + self.cy + 0.5;
        if !(u >= 0.0 && v >= 0.0 && u < self.width as f32 && v < self.height as f32) {
            return None;
        }
        Some((u as usize, v as usize, z))
    }
}

/// Points projected per batch by `Projector::project_batch`.
const BATCH: usize = 16;

/// No pixel (a point behind the camera or outside the image) in `Projector::project_batch`.
const NO_PIXEL: u32 = u32::MAX;

impl Projector {
    /// `project_xy` of up to `BATCH` points without branches (the points that miss the image
    /// are scattered through any splat; a branch per point mispredicts), as structure of arrays
    /// so that the arithmetic vectorises: column, row (or `NO_PIXEL`) and z. Same arithmetic in
    /// the same order as `project_xy`, so the same pixels and depths. Lanes past `pts.len()`
    /// hold garbage.
    #[inline]
    fn project_batch(&self, pts: &[[f32; 3]], col: &mut [u32; BATCH], row: &mut [u32; BATCH], zs: &mut [f32; BATCH]) {
        let (wf, hf) = (self.width as f32, self.height as f32);
        let (mut px, mut py, mut pz) = ([0f32; BATCH], [0f32; BATCH], [0f32; BATCH]);
        for (k, p) in pts.iter().enumerate() {
            (px[k], py[k], pz[k]) = (p[0], p[1], p[2]);
        }
        let (r, t) = (&self.w2c.r, &self.w2c.t);
        let (mut us, mut vs, mut oks) = ([0f32; BATCH], [0f32; BATCH], [false; BATCH]);
        for k in 0..BATCH {
            let (a, b, c) = (px[k], py[k], pz[k]);
            let x = r[0][0] * a + r[0][1] * b + r[0][2] * c + t[0];
            let y = r[1][0] * a + r[1][1] * b + r[1][2] * c + t[1];
            let z = r[2][0] * a + r[2][1] * b + r[2][2] * c + t[2];
            let iz = 1.0 / z;
            let u = self.fx * x * iz + self.cx + 0.5;
            let v = self.fy * y * iz + self.cy + 0.5;
            let ok = (z > 1e-6) & (u >= 0.0) & (v >= 0.0) & (u < wf) & (v < hf);
            (us[k], vs[k], oks[k]) = (u, v, ok);
            zs[k] = z;
        }
        // u, v ∈ [0, 2³¹) where ok: truncation is the cast `project_xy` makes.
        let (cu, cv) = (truncate(&us), truncate(&vs));
        for k in 0..BATCH {
            col[k] = cu[k] as u32;
            row[k] = if oks[k] { cv[k] as u32 } else { NO_PIXEL };
        }
    }
}

/// f32 → i32 toward zero, four lanes at a time (SSE2's `cvttps2dq`; Rust's saturating `as`
/// does not vectorise); only in-range lanes are read, out-of-range ones may hold anything.
#[cfg(target_arch = "x86_64")]
#[inline]
fn truncate(v: &[f32; BATCH]) -> [i32; BATCH] {
    use std::arch::x86_64::{__m128i, _mm_cvttps_epi32, _mm_loadu_ps, _mm_storeu_si128};
    let mut out = [0i32; BATCH];
    for (o, i) in out.chunks_exact_mut(4).zip(v.chunks_exact(4)) {
        // SAFETY: SSE2 is part of x86_64; the pointers are to 4 f32 / 4 i32, unaligned access.
        unsafe { _mm_storeu_si128(o.as_mut_ptr() as *mut __m128i, _mm_cvttps_epi32(_mm_loadu_ps(i.as_ptr()))) };
    }
    out
}

#[cfg(not(target_arch = "x86_64"))]
#[inline]
fn truncate(v: &[f32; BATCH]) -> [i32; BATCH] {
    v.map(|x| x as i32)
}

/// Per-pixel minimum z of the points (the released `scatter_min` splat).
pub fn splat(buf: &mut [f32], cam: &Projector, points: &[[f32; 3]]) {
    let (mut col, mut row, mut zs) = ([0u32; BATCH], [0u32; BATCH], [0f32; BATCH]);
    let w = cam.width;
    for chunk in points.chunks(BATCH) {
        cam.project_batch(chunk, &mut col, &mut row, &mut zs);
        for k in 0..chunk.len() {
            if row[k] != NO_PIXEL {
                // z is finite and > 0 here: min equals the released "replace when nearer".
                let b = &mut buf[row[k] as usize * w + col[k] as usize];
                *b = b.min(zs[k]);
            }
        }
    }
}

/// Surfel splat: point k covers a square of its footprint `size[k]` (m) at its depth, at most
/// 5×5 pixels (a (2r+1)² square for a footprint of at least 2r+1 px); under 3 px, one pixel.
pub fn splat_sized(buf: &mut [f32], cam: &Projector, points: &[[f32; 3]], size: &[f32]) {
    let (w, h) = (cam.width, cam.height);
    let f = cam.fx.max(cam.fy);
    let (mut col, mut row, mut zs) = ([0u32; BATCH], [0u32; BATCH], [0f32; BATCH]);
    for (chunk, sizes) in points.chunks(BATCH).zip(size.chunks(BATCH)) {
        cam.project_batch(chunk, &mut col, &mut row, &mut zs);
        for (k, &s) in sizes.iter().enumerate() {
            if row[k] == NO_PIXEL {
                continue;
            }
            let (x, y, z) = (col[k] as usize, row[k] as usize, zs[k]);
            // floor(·).clamp(0, 2) as a truncation after the clamp (equal for every input, and
            // no libm call on the baseline target).
            let r = ((f * s / z - 1.0) / 2.0).clamp(0.0, 2.0) as usize;
            if r == 0 {
                let b = &mut buf[y * w + x];
                *b = b.min(z);
                continue;
            }
            let (xa, xb) = (x.saturating_sub(r), (x + r).min(w - 1));
            for yy in y.saturating_sub(r)..=(y + r).min(h - 1) {
                for v in &mut buf[yy * w + xa..=yy * w + xb] {
                    *v = v.min(z);
                }
            }
        }
    }
}

/// Calls `f` with the index of every in-image 8-neighbour of pixel (x, y) (any order: the
/// callers take minima and medians).
#[inline]
fn neighbours(w: usize, h: usize, x: usize, y: usize, mut f: impl FnMut(usize)) {
    let i = y * w + x;
    if x > 0 && y > 0 && x + 1 < w && y + 1 < h {
        for j in [i - w - 1, i - w, i - w + 1, i - 1, i + 1, i + w - 1, i + w, i + w + 1] {
            f(j);
        }
        return;
    }
    for ny in y.saturating_sub(1)..=(y + 1).min(h - 1) {
        for nx in x.saturating_sub(1)..=(x + 1).min(w - 1) {
            if nx != x || ny != y {
                f(ny * w + nx);
            }
        }
    }
}

/// The released fill: every empty pixel becomes min(3 m, min of its 3×3 neighbours), empty
/// neighbours counting as 3 m (so one pass fills every hole).
pub fn fill_released(d: &mut [f32], w: usize, h: usize) {
    let src = d.to_vec();
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            if src[i].is_finite() {
                continue;
            }
            let mut m = FAR_DEFAULT;
            neighbours(w, h, x, y, |j| m = m.min(if src[j].is_finite() { src[j] } else { FAR_DEFAULT }));
            d[i] = m;
        }
    }
}

fn median(v: &mut [f32]) -> f32 {
    v.sort_unstable_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

/// Edge-aware fill: empty pixels with at least 3 valid 8-neighbours take their median, repeated
/// up to `iters` passes (holes close from their rims without smearing the nearer side of an edge
/// across them); what is left gets `FAR_DEFAULT`. Returns the number of pixels filled.
pub fn fill_median(d: &mut [f32], w: usize, h: usize, iters: usize) -> usize {
    let mut filled = 0;
    // Pass 1 tries every hole; a later pass only the holes next to a pixel the previous pass
    // filled (any other hole has the same neighbours as when it failed, and fails again).
    let mut cand: Vec<usize> = (0..w * h).filter(|&i| !d[i].is_finite()).collect();
    let mut queued = vec![0u32; w * h];
    let mut vals = Vec::with_capacity(8);
    let mut updates: Vec<(usize, f32)> = vec![];
    for pass in 1..=iters as u32 {
        if cand.is_empty() {
            break;
        }
        updates.clear();
        for &i in &cand {
            vals.clear();
            neighbours(w, h, i % w, i / w, |j| {
                if d[j].is_finite() {
                    vals.push(d[j]);
                }
            });
            if vals.len() >= 3 {
                updates.push((i, median(&mut vals)));
            }
        }
        if updates.is_empty() {
            break;
        }
        filled += updates.len();
        for &(i, v) in &updates {
            d[i] = v;
        }
        cand.clear();
        for &(i, _) in &updates {
            neighbours(w, h, i % w, i / w, |j| {
                if !d[j].is_finite() && queued[j] != pass {
                    queued[j] = pass;
                    cand.push(j);
                }
            });
        }
    }
    for v in d.iter_mut().filter(|v| !v.is_finite()) {
        *v = FAR_DEFAULT;
    }
    filled
}

/// See-through repair: a pixel the sparse foreground `fg` missed, but whose 8-neighbourhood is
/// mostly foreground (≥ 5 samples) nearer than the background behind it, takes the median of
/// those foreground samples; otherwise the background would show through the object.
pub fn repair_see_through(fg: &mut [f32], bg: &[f32], w: usize, h: usize, passes: usize) {
    let mut vals = Vec::with_capacity(8);
    let Some((x0, x1, y0, y1)) = finite_bbox(fg, w, h, 1) else { return };
    // Pass 1 scans the box; a later pass only the empty neighbours of the pixels the previous
    // pass set (any other pixel has the same neighbours as when it failed, and fails again).
    let mut cand: Vec<usize> = vec![];
    let mut set: Vec<usize> = vec![];
    for pass in 0..passes {
        let src = fg.to_vec();
        let mut try_pixel = |i: usize, set: &mut Vec<usize>| {
            let (x, y) = (i % w, i / w);
            vals.clear();
            neighbours(w, h, x, y, |j| {
                if src[j].is_finite() && src[j] < bg[i] - 0.01 {
                    vals.push(src[j]);
                }
            });
            if vals.len() >= 5 {
                fg[i] = median(&mut vals);
                set.push(i);
            }
        };
        set.clear();
        if pass == 0 {
            for y in y0..=y1 {
                for x in x0..=x1 {
                    let i = y * w + x;
                    // Empty, with one of the 4 direct neighbours (≥ 5 of 8 need one of them).
                    if !src[i].is_finite()
                        && ((x > 0 && src[i - 1].is_finite())
                            || (x + 1 < w && src[i + 1].is_finite())
                            || (y > 0 && src[i - w].is_finite())
                            || (y + 1 < h && src[i + w].is_finite()))
                    {
                        try_pixel(i, &mut set);
                    }
                }
            }
        } else {
            for &i in &cand {
                try_pixel(i, &mut set);
            }
        }
        if set.is_empty() {
            break;
        }
        cand.clear();
        for &i in &set {
            neighbours(w, h, i % w, i / w, |j| {
                if !fg[j].is_finite() {
                    cand.push(j);
                }
            });
        }
        cand.sort_unstable();
        cand.dedup();
    }
}

/// Bounding box (x0, x1, y0, y1) of the finite pixels, grown by `r` and clipped.
pub fn finite_bbox(d: &[f32], w: usize, h: usize, r: usize) -> Option<(usize, usize, usize, usize)> {
    let (mut x0, mut x1, mut y0, mut y1) = (usize::MAX, 0, usize::MAX, 0);
    for y in 0..h {
        let row = &d[y * w..(y + 1) * w];
        let Some(a) = row.iter().position(|v| v.is_finite()) else { continue };
        let b = row.iter().rposition(|v| v.is_finite()).expect("a exists");
        x0 = x0.min(a);
        x1 = x1.max(b);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    (x0 != usize::MAX).then(|| (x0.saturating_sub(r), (x1 + r).min(w - 1), y0.saturating_sub(r), (y1 + r).min(h - 1)))
}

/// Flying-pixel filter for source depth: a pixel farther than `rel` (fraction of its depth) from
/// the median of its 3×3 neighbourhood lies between surfaces and is dropped (set to 0).
pub fn drop_flying(d: &mut [f32], w: usize, h: usize, rel: f32) -> usize {
    let src = d.to_vec();
    let mut vals = Vec::with_capacity(9);
    let mut smooth = vec![false; w];
    let mut n = 0;
    for y in 0..h {
        let row = &src[y * w..(y + 1) * w];
        // Fast path, a whole row at once: a pixel within `rel` of its 4 neighbours is on a
        // smooth surface (non-short-circuit `&` keeps the loop branch-free).
        smooth.fill(false);
        if y > 0 && y + 1 < h && w > 2 {
            let (up, down) = (&src[(y - 1) * w..y * w], &src[(y + 1) * w..(y + 2) * w]);
            for x in 1..w - 1 {
                let (z, t) = (row[x], rel * row[x]);
                smooth[x] = ((row[x - 1] - z).abs() <= t)
                    & ((row[x + 1] - z).abs() <= t)
                    & ((up[x] - z).abs() <= t)
                    & ((down[x] - z).abs() <= t);
            }
        }
        for x in 0..w {
            let z = row[x];
            if z <= 0.0 || !z.is_finite() || smooth[x] {
                continue;
            }
            vals.clear();
            vals.push(z);
            neighbours(w, h, x, y, |j| {
                if src[j] > 0.0 && src[j].is_finite() {
                    vals.push(src[j]);
                }
            });
            let m = median(&mut vals);
            if (z - m).abs() > rel * z {
                d[y * w + x] = 0.0;
                n += 1;
            }
        }
    }
    n
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn released_fill_is_one_capped_min_dilation() {
        let inf = f32::INFINITY;
        let mut d = vec![1.0, inf, 2.0, inf, inf, inf, 5.0, inf, inf];
        fill_released(&mut d, 3, 3);
        assert_eq!(d, vec![1.0, 1.0, 2.0, 1.0, 1.0, 2.0, 5.0, 3.0, 3.0]);
    }

    #[test]
    fn median_fill_closes_holes_without_crossing_an_edge() {
        // Left half at 1 m, right half at 2 m, a 2-px wide hole column at the edge on the far side.
        let (w, h) = (10, 10);
        let mut d: Vec<f32> = (0..w * h).map(|i| if i % w < 5 { 1.0 } else { 2.0 }).collect();
        for y in 2..8 {
            d[y * w + 5] = f32::INFINITY;
            d[y * w + 6] = f32::INFINITY;
        }
        let n = fill_median(&mut d, w, h, 10);
        assert_eq!(n, 12);
        // Column 6 (two far neighbours columns away from the edge) stays far.
        assert!((2..8).all(|y| d[y * w + 6] == 2.0));
        let mut r = d.clone();
        r[0] = f32::INFINITY;
        fill_released(&mut r, w, h);
        assert_eq!(r[0], 1.0);
    }

    #[test]
    fn surfels_cover_their_footprint() {
        let k = Intrinsics { fx: 100.0, fy: 100.0, ppx: 10.0, ppy: 10.0, width: 21, height: 21 };
        let cam = Projector::new(&k, &Pose::identity());
        let mut b = vec![f32::INFINITY; 21 * 21];
        // 5 cm at 1 m with f = 100: 5 px, splatted as 5×5.
        splat_sized(&mut b, &cam, &[[0.0, 0.0, 1.0], [0.001, 0.0, 2.0]], &[0.05, 0.001]);
        assert_eq!(b.iter().filter(|v| v.is_finite()).count(), 25);
        assert_eq!(b[10 * 21 + 10], 1.0);
    }

    #[test]
    fn splat_keeps_the_nearest_point_and_see_through_is_repaired() {
        let k = Intrinsics { fx: 10.0, fy: 10.0, ppx: 2.0, ppy: 2.0, width: 5, height: 5 };
        let cam = Projector::new(&k, &Pose::identity());
        let mut b = vec![f32::INFINITY; 25];
        splat(&mut b, &cam, &[[0.0, 0.0, 2.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0], [10.0, 0.0, 1.0]]);
        assert_eq!(b[12], 1.0);
        assert_eq!(b.iter().filter(|v| v.is_finite()).count(), 1);
        // A 3×3 foreground patch at 1 m with its centre missing, background at 2 m.
        let mut fg = vec![f32::INFINITY; 25];
        for y in 1..4 {
            for x in 1..4 {
                fg[y * 5 + x] = 1.0;
            }
        }
        fg[12] = f32::INFINITY;
        repair_see_through(&mut fg, &[2.0; 25], 5, 5, 2);
        assert_eq!(fg[12], 1.0);
        assert!(!fg[0].is_finite());
    }

    #[test]
    fn flying_pixels_between_surfaces_are_dropped() {
        let (w, h) = (5, 3);
        let mut d: Vec<f32> = (0..w * h).map(|i| if i % w < 2 { 1.0 } else { 2.0 }).collect();
        d[w + 2] = 1.5;
        let n = drop_flying(&mut d, w, h, 0.03);
        assert_eq!(d[w + 2], 0.0);
        assert!(n >= 1 && d[w] == 1.0 && d[w + 4] == 2.0);
    }
}
