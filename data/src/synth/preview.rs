//! `preview.png`: a contact sheet of an episode (rows: frames; columns: the three views as
//! colour, depth and instance ids) so that a person can check a generated episode at a glance.

use super::raster::Render;
use crate::error::{DataError, Result};
use image::{Rgb, RgbImage};
use std::path::Path;

/// A perceptual-ish blue→green→yellow→red ramp for t in [0, 1].
pub fn colormap(t: f32) -> [u8; 3] {
    let t = t.clamp(0.0, 1.0);
    let stops =
        [[48.0, 18.0, 59.0], [40.0, 150.0, 235.0], [100.0, 235.0, 90.0], [245.0, 200.0, 40.0], [180.0, 20.0, 10.0]];
    let x = t * 4.0;
    let i = (x.floor() as usize).min(3);
    let f = x - i as f32;
    let c = |k: usize| (stops[i][k] * (1.0 - f) + stops[i + 1][k] * f) as u8;
    [c(0), c(1), c(2)]
}

fn id_colour(id: u16) -> [u8; 3] {
    if id == 0 {
        return [0, 0, 0];
    }
    let h = (id as u32).wrapping_mul(2_654_435_761);
    [(h >> 24) as u8 | 0x40, (h >> 16) as u8 | 0x40, (h >> 8) as u8 | 0x40]
}

/// Build the sheet from (frame index, renders) pairs, each tile downscaled by `step`.
pub fn sheet(rows: &[(usize, [Render; 3])], step: u32) -> RgbImage {
    let Some((_, first)) = rows.first() else { return RgbImage::new(1, 1) };
    let (w, h) = (first[0].depth.width / step, first[0].depth.height / step);
    let mut img = RgbImage::new(w * 9, h * rows.len() as u32);
    for (r, (_, renders)) in rows.iter().enumerate() {
        for (c, rd) in renders.iter().enumerate() {
            let valid: Vec<f32> = rd.depth.metres.iter().copied().filter(|d| *d > 0.0).collect();
            let (lo, hi) = valid.iter().fold((f32::INFINITY, 0.0f32), |(a, b), d| (a.min(*d), b.max(*d)));
            for y in 0..h {
                for x in 0..w {
                    let (sx, sy) = (x * step, y * step);
                    let i = (sy * rd.depth.width + sx) as usize;
                    let oy = r as u32 * h + y;
                    img.put_pixel(c as u32 * w + x, oy, Rgb(rd.rgb.pixel(sx, sy)));
                    let d = rd.depth.metres[i];
                    let dc = if d > 0.0 { colormap((d - lo) / (hi - lo).max(1e-6)) } else { [0, 0, 0] };
                    img.put_pixel((3 + c as u32) * w + x, oy, Rgb(dc));
                    img.put_pixel((6 + c as u32) * w + x, oy, Rgb(id_colour(rd.instance[i])));
                }
            }
        }
    }
    img
}

pub fn write_sheet(path: &Path, rows: &[(usize, [Render; 3])], step: u32) -> Result<()> {
    let img = sheet(rows, step);
    crate::atomic::write_with(path, |tmp| {
        img.save_with_format(tmp, image::ImageFormat::Png).map_err(|e| DataError::image(path, e))
    })
}
