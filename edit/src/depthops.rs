//! Depth images from points and their repair: z-buffer point splatting (`project`, re-exported
//! here), the released 3×3 min-fill with a 3 m cap, our edge-aware median fill (default), see-through repair of sparse
//! foreground, and the flying-pixel filter applied to source depth before unprojection.
//! Depth buffers are row-major metres with `+inf` for "no sample".

pub use crate::project::{Projector, splat, splat_sized};

/// The released last-resort depth for pixels nothing covers (m).
pub const FAR_DEFAULT: f32 = 3.0;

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
    use data::geom::{Intrinsics, Pose};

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
