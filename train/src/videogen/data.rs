//! Training samples of the video model, as the authors' `AgiBotWorld` dataset draws them:
//! - frame window (`get_frame_indexes`): stride `sep` ∈ U{min_sep … max_sep}, end ∈
//!   U[chunk·sep, N], indices `end − n·sep … end` by `sep` clipped to [1, N − 1]; the future is
//!   the last `chunk`; the memory is `n_previous − 1` sorted distinct random positions among the
//!   earlier candidates plus the candidate right before the future;
//! - one random crop per view (start ≤ 1/8, size ≥ 7/8), the same for video and conditions,
//!   intrinsics following the crop and the resize;
//! - trajectory and ray maps from the cropped intrinsics, depth normalised over the sample,
//!   Canny from the annotation (or, for synthetic ground truth, made with the annotation
//!   settings);
//! - colour jitter (0.3, 0.3, 0.3, 0.1) with probability `colour_jitter`, the same for all views
//!   and frames of a sample.
//!
//! Episodes: every valid one under `data.roots`, sorted by (root, task, episode); the last
//! `val_episodes` are held out.

use super::config::VideogenConfig;
use crate::augment::{Jitter, apply_colour};
use data::vgep::{COND_CHANNELS, Crop, DepthKind, Enabled, Episode, window};
use rand::Rng;
use rand::seq::SliceRandom;
use std::path::Path;
use std::sync::Arc;

/// Open the episodes of the config: (training, held-out).
pub fn episodes(cfg: &VideogenConfig) -> data::Result<(Vec<Arc<Episode>>, Vec<Arc<Episode>>)> {
    let mut all = vec![];
    for root in &cfg.data.roots {
        let root = Path::new(root);
        let idx = data::index::DatasetIndex::scan(root)?;
        let mut eps: Vec<_> = idx.episodes().map(|e| (e.task_id.clone(), e.episode_id.clone())).collect();
        eps.sort();
        if eps.is_empty() {
            let why: Vec<String> = idx
                .entries
                .iter()
                .filter_map(|e| e.error.as_ref().map(|m| format!("{}/{}: {m}", e.task_id, e.episode_id)))
                .take(3)
                .collect();
            return Err(data::DataError::invalid(
                root,
                format!(
                    "no valid episodes (observations/, parameters/, proprio_stats/, task_info/){}",
                    if why.is_empty() { String::new() } else { format!("; {}", why.join("; ")) }
                ),
            ));
        }
        for (t, e) in eps {
            all.push(Arc::new(Episode::open(
                root,
                &t,
                &e,
                &DepthKind::parse(&cfg.data.depth, cfg.run.seed),
                cfg.data.cache_frames,
            )?));
        }
    }
    let k = cfg.data.val_episodes.min(all.len().saturating_sub(1));
    let val = all.split_off(all.len() - k);
    Ok((all, val))
}

/// Frame indices of one sample (memory first, then the future chunk).
pub fn frame_indexes(
    n: usize,
    chunk: usize,
    n_prev: usize,
    window_len: usize,
    (min_sep, max_sep): (usize, usize),
    rng: &mut impl Rng,
) -> Vec<usize> {
    let sep = rng.gen_range(min_sep.max(1)..=max_sep.max(min_sep).max(1));
    let end = rng.gen_range((chunk * sep).min(n)..=n) as i64;
    let len = window_len.max(chunk + n_prev);
    let cand: Vec<usize> = (0..len).map(|k| (end - ((len - k) * sep) as i64).clamp(1, n as i64 - 1) as usize).collect();
    let fut = &cand[len - chunk..];
    let before = len - chunk - 1;
    let mut pos: Vec<usize> = (0..before).collect();
    pos.shuffle(rng);
    let mut mem: Vec<usize> = pos.into_iter().take(n_prev.saturating_sub(1)).collect();
    mem.sort();
    let mut out: Vec<usize> = mem.iter().map(|&p| cand[p]).collect();
    if n_prev > 0 {
        out.push(cand[before]);
    }
    out.extend_from_slice(fut);
    out
}

/// The pixel-space inputs of B samples: `video` `[B·V, 3, T, H, W]`, `cond` `[B·V, 15, T, H, W]`.
#[derive(Clone, Debug)]
pub struct Batch {
    pub samples: usize,
    pub t: usize,
    pub h: usize,
    pub w: usize,
    pub video: Vec<f32>,
    pub cond: Vec<f32>,
}

impl Batch {
    pub fn concat(v: Vec<Batch>) -> Batch {
        let (t, h, w) = (v[0].t, v[0].h, v[0].w);
        Batch {
            samples: v.iter().map(|b| b.samples).sum(),
            t,
            h,
            w,
            video: v.iter().flat_map(|b| b.video.iter().copied()).collect(),
            cond: v.iter().flat_map(|b| b.cond.iter().copied()).collect(),
        }
    }
}

/// The jitter of `ColorJitter(0.3, 0.3, 0.3, 0.1)`.
fn draw_jitter(p: f64, rng: &mut impl Rng) -> Jitter {
    Jitter {
        on: rng.gen_bool(p.clamp(0.0, 1.0)),
        b: rng.gen_range(0.7..1.3),
        c: rng.gen_range(0.7..1.3),
        s: rng.gen_range(0.7..1.3),
        hue: rng.gen_range(-0.1..0.1),
        gray: false,
        blur: None,
    }
}

/// One sample of `ep`; `train` draws the crop and the jitter, otherwise full frames.
pub fn sample(
    ep: &Episode,
    idx: &[usize],
    cfg: &VideogenConfig,
    train: bool,
    rng: &mut impl Rng,
) -> data::Result<Batch> {
    let (h, w) = (cfg.data.sample_size[0], cfg.data.sample_size[1]);
    let crops: [Crop; 3] = std::array::from_fn(|v| {
        if train && cfg.data.random_crop { Crop::random(&ep.intrinsics[v], rng) } else { Crop::full(&ep.intrinsics[v]) }
    });
    let c = &cfg.conditions;
    let on = Enabled { traj: c.traj, rays: c.rays, depth: c.depth, canny: c.canny };
    let t = idx.len();
    let mut win = window(ep, idx, &crops, (h, w), on, &(0..t).collect::<Vec<_>>(), None)?;
    let j = draw_jitter(if train { cfg.data.colour_jitter } else { 0.0 }, rng);
    if j.on {
        let plane = h * w;
        let mut img = vec![0f32; 3 * plane];
        for v in 0..3 {
            for f in 0..t {
                for ch in 0..3 {
                    let src = ((v * 3 + ch) * t + f) * plane;
                    img[ch * plane..(ch + 1) * plane]
                        .iter_mut()
                        .zip(&win.video[src..src + plane])
                        .for_each(|(d, s)| *d = (s + 1.0) / 2.0);
                }
                apply_colour(&mut img, w, h, &j);
                for ch in 0..3 {
                    let dst = ((v * 3 + ch) * t + f) * plane;
                    win.video[dst..dst + plane]
                        .iter_mut()
                        .zip(&img[ch * plane..(ch + 1) * plane])
                        .for_each(|(d, s)| *d = s * 2.0 - 1.0);
                }
            }
        }
    }
    debug_assert_eq!(win.cond.len(), 3 * COND_CHANNELS * t * h * w);
    Ok(Batch { samples: 1, t, h, w, video: win.video, cond: win.cond })
}

/// A training batch: `batch_size` samples from episodes drawn uniformly.
pub fn train_batch(eps: &[Arc<Episode>], cfg: &VideogenConfig, rng: &mut impl Rng) -> data::Result<Batch> {
    let d = &cfg.data;
    let mut v = vec![];
    for _ in 0..d.batch_size.max(1) {
        let ep = &eps[rng.gen_range(0..eps.len())];
        let idx = frame_indexes(ep.n, d.chunk, d.n_previous, d.sample_n_frames, (d.min_sep, d.max_sep), rng);
        v.push(sample(ep, &idx, cfg, true, rng)?);
    }
    Ok(Batch::concat(v))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn frame_windows_follow_the_released_sampling() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for _ in 0..500 {
            let idx = frame_indexes(300, 25, 4, 360, (1, 3), &mut rng);
            assert_eq!(idx.len(), 29);
            assert!(idx.iter().all(|&i| (1..300).contains(&i)));
            // Memory sorted and before the future; the future strided by one sep.
            assert!(idx[..4].windows(2).all(|p| p[0] <= p[1]) && idx[3] <= idx[4]);
            let sep = idx[28] as i64 - idx[27] as i64;
            assert!((1..=3).contains(&sep));
            assert!(idx[4..].windows(2).all(|p| p[1] as i64 - p[0] as i64 == sep || p[0] == 1 || p[1] == 299));
        }
        // Unclipped windows: the memory frame right before the future is one sep earlier.
        let mut seen = 0;
        for _ in 0..200 {
            let idx = frame_indexes(5000, 4, 2, 20, (2, 2), &mut rng);
            if idx[0] > 1 {
                assert_eq!(idx[2] - idx[1], 2);
                assert_eq!(idx[5] - idx[2], 6);
                seen += 1;
            }
        }
        assert!(seen > 150);
    }
}
