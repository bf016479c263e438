//! What both episode writers share: the render → encode → ground-truth pass over all frames
//! (staging and the final move are `atomic::Staged`).

use super::raster::Render;
use super::{EpisodeWorld, truth};
use crate::error::Result;
use crate::video::{VideoCodec, VideoWriter};
use std::path::{Path, PathBuf};

/// Render every frame; encode the three views into `videos` (view order); write per-frame
/// ground truth into `gt` plus whatever `extra(t, renders)` writes (on worker threads); then write
/// `gt/preview.png` from frames 0, N/2 and N−1.
pub fn render_episode(
    w: &EpisodeWorld,
    n: usize,
    videos: &[PathBuf; 3],
    codec: VideoCodec,
    gt: &Path,
    extra: &(dyn Fn(usize, &[Render; 3]) -> Result<()> + Sync),
    progress: &dyn Fn(usize),
) -> Result<()> {
    let k = w.intrinsics[0];
    let mut writers =
        videos.iter().map(|p| VideoWriter::create(p, codec, k.width, k.height, 30)).collect::<Result<Vec<_>>>()?;
    let par = |t: usize, r: &[Render; 3]| -> Result<()> {
        extra(t, r)?;
        truth::write_frame(gt, t, r)
    };
    let keep = [0, n / 2, n - 1];
    let mut rows = vec![];
    let mut seq = |t: usize, r: [Render; 3]| -> Result<()> {
        for (c, wr) in writers.iter_mut().enumerate() {
            wr.push(&r[c].rgb)?;
        }
        if keep.contains(&t) {
            rows.push((t, r));
        }
        Ok(())
    };
    truth::for_each_frame(w, n, &par, &mut seq, progress)?;
    for wr in writers {
        wr.finish()?;
    }
    super::preview::write_sheet(&gt.join("preview.png"), &rows, (k.width / 160).max(1))
}
