//! Pictures of generated demos for a person: per demo a side-by-side MP4 (the three generated
//! views above their depth condition), and one contact sheet of every demo of a run (its first
//! and middle frames, three views each, one row per demo).

use crate::Result;
use data::vgep::DepthFrame;
use data::video::{RgbFrame, VideoCodec, VideoWriter};
use std::path::Path;

/// Depth (m) as colour, nearest-resized to `w`×`h`; `range` = (near, far), 0 = no depth (black).
pub fn depth_rgb(d: &DepthFrame, (w, h): (u32, u32), (near, far): (f32, f32)) -> RgbFrame {
    let mut f = RgbFrame::new(w, h);
    for y in 0..h as usize {
        let sy = (y * d.h / h as usize).min(d.h - 1);
        for x in 0..w as usize {
            let sx = (x * d.w / w as usize).min(d.w - 1);
            let z = d.metres[sy * d.w + sx];
            if z > 0.0 {
                let c = data::synth::preview::colormap((z - near) / (far - near).max(1e-6));
                f.data[(y * w as usize + x) * 3..][..3].copy_from_slice(&c);
            }
        }
    }
    f
}

/// The 2nd and 98th percentile of the valid depth of `frames` (near, far).
pub fn depth_range(frames: &[DepthFrame]) -> (f32, f32) {
    let mut v: Vec<f32> = frames.iter().flat_map(|d| d.metres.iter().copied().filter(|z| *z > 0.0)).collect();
    if v.is_empty() {
        return (0.0, 1.0);
    }
    v.sort_unstable_by(|a, b| a.total_cmp(b));
    let q = |p: f64| v[((v.len() - 1) as f64 * p) as usize];
    (q(0.02), q(0.98))
}

/// Paste `tiles` (equal sizes) into a `cols`-wide grid.
pub fn grid(tiles: &[RgbFrame], cols: usize) -> RgbFrame {
    let (w, h) = (tiles[0].width as usize, tiles[0].height as usize);
    let rows = tiles.len().div_ceil(cols);
    let mut out = RgbFrame::new((cols * w) as u32, (rows * h) as u32);
    for (k, t) in tiles.iter().enumerate() {
        let (r, c) = (k / cols, k % cols);
        for y in 0..h {
            let dst = ((r * h + y) * cols * w + c * w) * 3;
            out.data[dst..dst + 3 * w].copy_from_slice(&t.data[y * w * 3..(y + 1) * w * 3]);
        }
    }
    out
}

/// The side-by-side MP4: per frame the three generated views over their depth (`depth(t)`).
pub fn write_side_by_side(
    path: &Path,
    frames: &[[RgbFrame; 3]],
    depth: &mut dyn FnMut(usize) -> Result<[RgbFrame; 3]>,
    fps: u32,
) -> Result<()> {
    let (w, h) = (frames[0][0].width, frames[0][0].height);
    // Upscaled by an integer factor to at least 192 rows (for a person; the encoder wants ≥ 64).
    let s = 192u32.div_ceil(2 * h).max(1);
    let mut v = VideoWriter::create(path, VideoCodec::H264, 3 * w * s, 2 * h * s, fps)?;
    for (t, views) in frames.iter().enumerate() {
        let d = depth(t)?;
        let tiles: Vec<RgbFrame> = views.iter().chain(d.iter()).cloned().collect();
        v.push(&grid(&tiles, 3).upscaled(s))?;
    }
    v.finish()?;
    Ok(())
}

/// One row per demo: first frame and middle frame, three views each.
pub fn contact_sheet(rows: &[[RgbFrame; 6]]) -> Option<image::RgbImage> {
    let tiles: Vec<RgbFrame> = rows.iter().flat_map(|r| r.iter().cloned()).collect();
    if tiles.is_empty() {
        return None;
    }
    let g = grid(&tiles, 6);
    let s = 128u32.div_ceil(tiles[0].height).clamp(1, 4);
    let g = g.upscaled(s);
    image::RgbImage::from_raw(g.width, g.height, g.data)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_places_tiles_row_major() {
        let tile = |v: u8| RgbFrame { width: 2, height: 1, data: vec![v; 6] };
        let g = grid(&[tile(1), tile(2), tile(3)], 2);
        assert_eq!((g.width, g.height), (4, 2));
        assert_eq!(g.pixel(0, 0), [1; 3]);
        assert_eq!(g.pixel(2, 0), [2; 3]);
        assert_eq!(g.pixel(0, 1), [3; 3]);
        assert_eq!(g.pixel(2, 1), [0; 3]);
    }

    #[test]
    fn depth_colours_only_valid_pixels() {
        let d = DepthFrame { w: 2, h: 1, metres: vec![0.0, 1.0], canny: vec![0, 0] };
        let f = depth_rgb(&d, (2, 1), (0.5, 1.5));
        assert_eq!(f.pixel(0, 0), [0; 3]);
        assert_ne!(f.pixel(1, 0), [0; 3]);
    }
}
