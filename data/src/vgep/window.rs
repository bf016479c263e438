//! `window`: frames of an episode as the network's pixel-space inputs (video in [−1, 1] and the
//! 15 condition channels), and the planar-buffer accessors of its output.

use super::{COND_CHANNELS, Crop, Episode};
use crate::conditions::{action_map_sized, normalize_global, ray_map};
use crate::crop::{crop_resize, window_intrinsics};
use crate::error::{DataError, Result};
use crate::geom::Intrinsics;
use std::path::Path;

/// Which conditions to compute (the rest stay zero, as the authors' `--no_*` switches).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Enabled {
    pub traj: bool,
    pub rays: bool,
    pub depth: bool,
    pub canny: bool,
}

impl Enabled {
    pub const ALL: Enabled = Enabled { traj: true, rays: true, depth: true, canny: true };
}

/// Pixel-space network inputs of a window: `video` (V, 3, T, H, W) in [−1, 1] (frames whose
/// colour is not held are zero) and `cond` (V, 15, T, H, W).
pub struct Window {
    pub t: usize,
    pub h: usize,
    pub w: usize,
    pub video: Vec<f32>,
    pub cond: Vec<f32>,
}

/// Build the inputs of frames `idx` (repeats allowed) at `h`×`w`; `colour` lists the positions
/// in `idx` whose colour is read. Depth is min–max normalised over the whole window (all views
/// and frames), as the released loader does per training sample, or over `range` (the
/// released inference normalises over the whole episode: see `depth_range`).
pub fn window(
    ep: &Episode,
    idx: &[usize],
    crops: &[Crop; 3],
    (h, w): (usize, usize),
    on: Enabled,
    colour: &[usize],
    range: Option<(f32, f32)>,
) -> Result<Window> {
    let t = idx.len();
    let plane = h * w;
    let mut video = vec![0f32; 3 * 3 * t * plane];
    let mut cond = vec![0f32; 3 * COND_CHANNELS * t * plane];
    let at = |v: usize, c: usize, f: usize| ((v * COND_CHANNELS + c) * t + f) * plane;
    if !colour.is_empty() {
        let frames = ep.rgb(&colour.iter().map(|&p| idx[p]).collect::<Vec<_>>())?;
        for (k, &p) in colour.iter().enumerate() {
            for v in 0..3 {
                let f = &frames[k][v];
                let img: Vec<f32> = f.data.iter().map(|&x| x as f32 / 127.5 - 1.0).collect();
                let r = crop_resize(
                    &img,
                    3,
                    (f.width as usize, f.height as usize),
                    &crops[v],
                    (ep.intrinsics[v].width, ep.intrinsics[v].height),
                    (w, h),
                );
                for c in 0..3 {
                    let dst = ((v * 3 + c) * t + p) * plane;
                    video[dst..dst + plane].copy_from_slice(&r[c * plane..(c + 1) * plane]);
                }
            }
        }
    }
    let ks: Vec<Intrinsics> = (0..3).map(|v| window_intrinsics(&ep.intrinsics[v], &crops[v], (w, h))).collect();
    let radius = 50.0 * w as f64 / 512.0;
    let line = (8.0 * w as f64 / 512.0).max(1.0);
    let mut depth_all: Vec<f32> = Vec::with_capacity(3 * t * plane);
    for (f, &i) in idx.iter().enumerate() {
        if i >= ep.n {
            return Err(DataError::invalid(Path::new(&ep.name), format!("frame {i} out of range 0..{}", ep.n)));
        }
        let d = if on.depth || on.canny { Some(ep.load_depth(i, on.canny)?) } else { None };
        for v in 0..3 {
            if on.traj {
                let m =
                    action_map_sized(&ks[v], &ep.c2w[i][v], &ep.tools(i), &[[0.0; 3]; 2], ep.gripper[i], radius, line);
                for c in 0..3 {
                    let dst = at(v, c, f);
                    for p in 0..plane {
                        cond[dst + p] = m[p * 3 + c] as f32 / 127.5 - 1.0;
                    }
                }
            }
            if on.rays {
                let (o, dir) = ray_map(&ks[v], &ep.c2w[i][v]);
                for c in 0..3 {
                    let (so, sd) = (at(v, 3 + c, f), at(v, 6 + c, f));
                    for p in 0..plane {
                        cond[so + p] = o[p][c];
                        cond[sd + p] = dir[p][c];
                    }
                }
            }
            if let Some(d) = &d {
                let df = &d[v];
                if on.canny {
                    let img: Vec<f32> = df.canny.iter().map(|&x| x as f32 / 255.0).collect();
                    let r = crop_resize(
                        &img,
                        1,
                        (df.w, df.h),
                        &crops[v],
                        (ep.intrinsics[v].width, ep.intrinsics[v].height),
                        (w, h),
                    );
                    for c in 0..3 {
                        let dst = at(v, 12 + c, f);
                        for p in 0..plane {
                            cond[dst + p] = (r[p] - 0.5) / 0.5;
                        }
                    }
                }
                if on.depth {
                    depth_all.extend(crop_resize(
                        &df.metres,
                        1,
                        (df.w, df.h),
                        &crops[v],
                        (ep.intrinsics[v].width, ep.intrinsics[v].height),
                        (w, h),
                    ));
                }
            }
        }
    }
    if on.depth {
        match range {
            None => normalize_global(&mut depth_all),
            Some((lo, hi)) => {
                let span = (hi - lo).max(f32::MIN_POSITIVE);
                depth_all.iter_mut().for_each(|v| *v = ((*v - lo) / span - 0.5) / 0.5);
            }
        }
        // depth_all is (T, V, H, W) in push order.
        for f in 0..t {
            for v in 0..3 {
                let src = &depth_all[(f * 3 + v) * plane..(f * 3 + v + 1) * plane];
                for c in 0..3 {
                    let dst = at(v, 9 + c, f);
                    cond[dst..dst + plane].copy_from_slice(src);
                }
            }
        }
    }
    Ok(Window { t, h, w, video, cond })
}

/// View `v`, frame `f` of a planar `(V, 3, T, H, W)` buffer of `t` frames of `plane` pixels:
/// `3 × H × W`.
pub fn view_frame(buf: &[f32], t: usize, plane: usize, v: usize, f: usize) -> Vec<f32> {
    (0..3).flat_map(|c| buf[((v * 3 + c) * t + f) * plane..((v * 3 + c) * t + f + 1) * plane].iter().copied()).collect()
}

/// All three views of frame `f` of such a buffer.
pub fn views_frame(buf: &[f32], t: usize, plane: usize, f: usize) -> [Vec<f32>; 3] {
    std::array::from_fn(|v| view_frame(buf, t, plane, v, f))
}

/// Min and max depth over frames `idx` of all views (at the stored resolution).
pub fn depth_range(ep: &Episode, idx: &[usize]) -> Result<(f32, f32)> {
    let mut r = (f32::INFINITY, f32::NEG_INFINITY);
    for &i in idx {
        for d in ep.load_depth(i, false)? {
            for &z in &d.metres {
                r = (r.0.min(z), r.1.max(z));
            }
        }
    }
    Ok(r)
}
