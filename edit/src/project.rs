//! Projection of world points into a camera and their z-buffer splats: the released one-pixel
//! `scatter_min` and our surfels, batched so that the projection vectorises.

use crate::cloud::Affine32;
use data::geom::{Intrinsics, Pose};

/// Points projected per batch by `Projector::project_batch`.
const BATCH: usize = 16;

/// No pixel (a point behind the camera or outside the image) in `Projector::project_batch`.
const NO_PIXEL: u32 = u32::MAX;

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

    /// Pixel index and z of a world point (rounded to the nearest pixel, as released): the
    /// definition `project_batch` computes lane-parallel.
    #[inline]
    pub fn project(&self, p: &[f32; 3]) -> Option<(usize, f32)> {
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
        Some((v as usize * self.width + u as usize, z))
    }

    /// `project` of up to `BATCH` points without branches (the points that miss the image
    /// are scattered through any splat; a branch per point mispredicts), as structure of arrays
    /// so that the arithmetic vectorises: column, row (or `NO_PIXEL`) and z. Same arithmetic in
    /// the same order as `project`, so the same pixels and depths. Lanes past `pts.len()`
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
        // u, v ∈ [0, 2³¹) where ok: truncation is the cast `project` makes.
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn batched_projection_is_the_scalar_one() {
        // Points in front, behind, beside and at the image border; 1003 of them, so the last
        // batch is partial.
        let k = Intrinsics { fx: 300.0, fy: 280.0, ppx: 160.0, ppy: 120.0, width: 320, height: 240 };
        let cam = Projector::new(&k, &Pose::translation(0.1, -0.2, -0.5));
        let mut state = 1u32;
        let mut rnd = || {
            state = state.wrapping_mul(1664525).wrapping_add(1013904223);
            (state >> 8) as f32 / (1 << 24) as f32
        };
        let pts: Vec<[f32; 3]> = (0..1003).map(|_| [rnd() * 2.0 - 1.0, rnd() * 2.0 - 1.0, rnd() * 3.0 - 1.0]).collect();
        let (mut col, mut row, mut zs) = ([0u32; BATCH], [0u32; BATCH], [0f32; BATCH]);
        let (mut hits, mut misses) = (0, 0);
        for chunk in pts.chunks(BATCH) {
            cam.project_batch(chunk, &mut col, &mut row, &mut zs);
            for (k, p) in chunk.iter().enumerate() {
                let got = (row[k] != NO_PIXEL).then(|| (row[k] as usize * 320 + col[k] as usize, zs[k]));
                assert_eq!(got, cam.project(p), "{p:?}");
                if got.is_some() {
                    hits += 1;
                } else {
                    misses += 1;
                }
            }
        }
        assert!(hits > 100 && misses > 100, "{hits} {misses}");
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
}
