//! Planar frames (`3 × H × W` in [−1, 1], as the network reads and writes them) as RGB images,
//! and the three views side by side for videos a person watches.

use crate::video::RgbFrame;

/// Planar `3 × H × W` in [−1, 1] → RGB8.
pub fn to_rgb(planar: &[f32], (h, w): (usize, usize)) -> RgbFrame {
    let mut f = RgbFrame::new(w as u32, h as u32);
    for i in 0..h * w {
        for c in 0..3 {
            f.data[i * 3 + c] = ((planar[c * h * w + i].clamp(-1.0, 1.0) + 1.0) * 127.5).round() as u8;
        }
    }
    f
}

/// Frames as RGB images with the three views side by side (and the truth above, when given).
pub fn side_by_side(
    frames: &[[Vec<f32>; 3]],
    truth: Option<&[[Vec<f32>; 3]]>,
    (h, w): (usize, usize),
) -> Vec<RgbFrame> {
    let rows = 1 + truth.is_some() as usize;
    frames
        .iter()
        .enumerate()
        .map(|(f, views)| {
            let mut img = RgbFrame::new((3 * w) as u32, (rows * h) as u32);
            for (row, src) in std::iter::once(truth.map(|t| &t[f])).flatten().chain(std::iter::once(views)).enumerate()
            {
                for (v, planar) in src.iter().enumerate() {
                    let rgb = to_rgb(planar, (h, w));
                    for y in 0..h {
                        let (a, b) = (((row * h + y) * 3 * w + v * w) * 3, y * w * 3);
                        img.data[a..a + 3 * w].copy_from_slice(&rgb.data[b..b + 3 * w]);
                    }
                }
            }
            img
        })
        .collect()
}
