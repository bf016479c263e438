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
}

/// Per-pixel minimum z of the points (the released `scatter_min` splat).
pub fn splat(buf: &mut [f32], cam: &Projector, points: &[[f32; 3]]) {
    for p in points {
        if let Some((i, z)) = cam.project(p)
            && z < buf[i]
        {
            buf[i] = z;
        }
    }
}

/// Surfel splat: point k covers a square of its footprint `size[k]` (m) at its depth, at most
/// 5×5 pixels (a (2r+1)² square for a footprint of at least 2r+1 px); under 3 px, one pixel.
pub fn splat_sized(buf: &mut [f32], cam: &Projector, points: &[[f32; 3]], size: &[f32]) {
    let (w, h) = (cam.width as i64, cam.height as i64);
    for (p, &s) in points.iter().zip(size) {
        let Some((i, z)) = cam.project(p) else { continue };
        let r = ((cam.fx.max(cam.fy) * s / z - 1.0) / 2.0).floor().clamp(0.0, 2.0) as i64;
        if r == 0 {
            if z < buf[i] {
                buf[i] = z;
            }
            continue;
        }
        let (x, y) = ((i as i64) % w, (i as i64) / w);
        for yy in (y - r).max(0)..=(y + r).min(h - 1) {
            for xx in (x - r).max(0)..=(x + r).min(w - 1) {
                let j = (yy * w + xx) as usize;
                if z < buf[j] {
                    buf[j] = z;
                }
            }
        }
    }
}

#[inline]
fn neighbours(w: usize, h: usize, i: usize, mut f: impl FnMut(usize)) {
    let (x, y) = (i % w, i / w);
    for dy in -1i64..=1 {
        for dx in -1i64..=1 {
            if dx == 0 && dy == 0 {
                continue;
            }
            let (nx, ny) = (x as i64 + dx, y as i64 + dy);
            if nx >= 0 && ny >= 0 && (nx as usize) < w && (ny as usize) < h {
                f(ny as usize * w + nx as usize);
            }
        }
    }
}

/// The released fill: every empty pixel becomes min(3 m, min of its 3×3 neighbours), empty
/// neighbours counting as 3 m (so one pass fills every hole).
pub fn fill_released(d: &mut [f32], w: usize, h: usize) {
    let src = d.to_vec();
    for i in 0..w * h {
        if src[i].is_finite() {
            continue;
        }
        let mut m = FAR_DEFAULT;
        neighbours(w, h, i, |j| m = m.min(if src[j].is_finite() { src[j] } else { FAR_DEFAULT }));
        d[i] = m;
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
    let mut holes: Vec<usize> = (0..w * h).filter(|&i| !d[i].is_finite()).collect();
    let mut vals = Vec::with_capacity(8);
    for _ in 0..iters {
        if holes.is_empty() {
            break;
        }
        let mut updates = vec![];
        holes.retain(|&i| {
            vals.clear();
            neighbours(w, h, i, |j| {
                if d[j].is_finite() {
                    vals.push(d[j]);
                }
            });
            if vals.len() >= 3 {
                updates.push((i, median(&mut vals)));
                false
            } else {
                true
            }
        });
        if updates.is_empty() {
            break;
        }
        filled += updates.len();
        for (i, v) in updates {
            d[i] = v;
        }
    }
    for i in holes {
        d[i] = FAR_DEFAULT;
    }
    filled
}

/// See-through repair: a pixel the sparse foreground `fg` missed, but whose 8-neighbourhood is
/// mostly foreground (≥ 5 samples) nearer than the background behind it, takes the median of
/// those foreground samples; otherwise the background would show through the object.
pub fn repair_see_through(fg: &mut [f32], bg: &[f32], w: usize, h: usize, passes: usize) {
    let mut vals = Vec::with_capacity(8);
    let Some((x0, x1, y0, y1)) = finite_bbox(fg, w, h, 1) else { return };
    for _ in 0..passes {
        let src = fg.to_vec();
        let mut changed = false;
        for i in (y0..=y1).flat_map(|y| (x0..=x1).map(move |x| y * w + x)) {
            if src[i].is_finite() {
                continue;
            }
            // ≥ 5 of 8 neighbours need at least one of the 4 direct ones.
            let (x, y) = (i % w, i / w);
            if !((x > 0 && src[i - 1].is_finite())
                || (x + 1 < w && src[i + 1].is_finite())
                || (y > 0 && src[i - w].is_finite())
                || (y + 1 < h && src[i + w].is_finite()))
            {
                continue;
            }
            vals.clear();
            neighbours(w, h, i, |j| {
                if src[j].is_finite() && src[j] < bg[i] - 0.01 {
                    vals.push(src[j]);
                }
            });
            if vals.len() >= 5 {
                fg[i] = median(&mut vals);
                changed = true;
            }
        }
        if !changed {
            break;
        }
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
    let mut n = 0;
    for i in 0..w * h {
        let z = src[i];
        if z <= 0.0 || !z.is_finite() {
            continue;
        }
        // Fast path: a pixel within `rel` of its 4 neighbours is on a smooth surface.
        let (x, y) = (i % w, i / w);
        let near = |j: usize| (src[j] - z).abs() <= rel * z;
        if x > 0 && x + 1 < w && y > 0 && y + 1 < h && near(i - 1) && near(i + 1) && near(i - w) && near(i + w) {
            continue;
        }
        vals.clear();
        vals.push(z);
        neighbours(w, h, i, |j| {
            if src[j] > 0.0 && src[j].is_finite() {
                vals.push(src[j]);
            }
        });
        let m = median(&mut vals);
        if (z - m).abs() > rel * z {
            d[i] = 0.0;
            n += 1;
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
