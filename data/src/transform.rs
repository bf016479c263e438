//! Resize and crop of a view (colour, optional depth, intrinsics) that keeps the intrinsics
//! consistent. Colour uses bilinear sampling (pixel-centre convention, like
//! `align_corners=False`); depth uses nearest neighbour so that no depth is invented across edges
//! (the Metric-VGGT loaders resize depth with nearest too).

use crate::depth::DepthMap;
use crate::geom::Intrinsics;
use crate::video::RgbFrame;

#[derive(Clone, Debug)]
pub struct View {
    pub rgb: RgbFrame,
    pub depth: Option<DepthMap>,
    pub intrinsics: Intrinsics,
}

fn src_coord(i: u32, scale: f64) -> f64 {
    (i as f64 + 0.5) / scale - 0.5
}

pub fn resize_rgb(f: &RgbFrame, w: u32, h: u32) -> RgbFrame {
    let (sx, sy) = (w as f64 / f.width as f64, h as f64 / f.height as f64);
    let mut out = RgbFrame::new(w, h);
    for y in 0..h {
        let fy = src_coord(y, sy).clamp(0.0, (f.height - 1) as f64);
        let (y0, ty) = (fy.floor() as u32, fy - fy.floor());
        let y1 = (y0 + 1).min(f.height - 1);
        for x in 0..w {
            let fx = src_coord(x, sx).clamp(0.0, (f.width - 1) as f64);
            let (x0, tx) = (fx.floor() as u32, fx - fx.floor());
            let x1 = (x0 + 1).min(f.width - 1);
            let (a, b, c, d) = (f.pixel(x0, y0), f.pixel(x1, y0), f.pixel(x0, y1), f.pixel(x1, y1));
            let o = ((y * w + x) * 3) as usize;
            for k in 0..3 {
                let top = a[k] as f64 * (1.0 - tx) + b[k] as f64 * tx;
                let bot = c[k] as f64 * (1.0 - tx) + d[k] as f64 * tx;
                out.data[o + k] = (top * (1.0 - ty) + bot * ty).round() as u8;
            }
        }
    }
    out
}

pub fn resize_depth_nearest(d: &DepthMap, w: u32, h: u32) -> DepthMap {
    let (sx, sy) = (w as f64 / d.width as f64, h as f64 / d.height as f64);
    let mut out = DepthMap::new(w, h);
    for y in 0..h {
        let yy = (src_coord(y, sy).round().max(0.0) as u32).min(d.height - 1);
        for x in 0..w {
            let xx = (src_coord(x, sx).round().max(0.0) as u32).min(d.width - 1);
            out.metres[(y * w + x) as usize] = d.at(xx, yy);
        }
    }
    out
}

impl View {
    pub fn resized(&self, w: u32, h: u32) -> View {
        View {
            rgb: resize_rgb(&self.rgb, w, h),
            depth: self.depth.as_ref().map(|d| resize_depth_nearest(d, w, h)),
            intrinsics: self.intrinsics.resized(w, h),
        }
    }
    /// Crop the window at (x0, y0) of size w×h (must lie inside the image).
    pub fn cropped(&self, x0: u32, y0: u32, w: u32, h: u32) -> View {
        assert!(x0 + w <= self.rgb.width && y0 + h <= self.rgb.height, "crop window outside the image");
        let mut rgb = RgbFrame::new(w, h);
        for y in 0..h {
            let s = (((y0 + y) * self.rgb.width + x0) * 3) as usize;
            rgb.data[(y * w * 3) as usize..((y + 1) * w * 3) as usize]
                .copy_from_slice(&self.rgb.data[s..s + (w * 3) as usize]);
        }
        let depth = self.depth.as_ref().map(|d| {
            let mut o = DepthMap::new(w, h);
            for y in 0..h {
                for x in 0..w {
                    o.metres[(y * w + x) as usize] = d.at(x0 + x, y0 + y);
                }
            }
            o
        });
        View { rgb, depth, intrinsics: self.intrinsics.cropped(x0, y0, w, h) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point3;

    #[test]
    fn resize_and_crop_keep_projection_consistent() {
        let k = Intrinsics { fx: 322.3, fy: 429.3, ppx: 324.4, ppy: 239.2, width: 640, height: 480 };
        // A frame whose colour encodes the pixel column, and a depth map encoding the row.
        let mut rgb = RgbFrame::new(640, 480);
        let mut depth = DepthMap::new(640, 480);
        for y in 0..480u32 {
            for x in 0..640u32 {
                let i = ((y * 640 + x) * 3) as usize;
                rgb.data[i] = (x / 4) as u8;
                depth.metres[(y * 640 + x) as usize] = 1.0 + y as f32 * 0.001;
            }
        }
        let v = View { rgb, depth: Some(depth), intrinsics: k };
        let p = Point3::new(0.12, -0.07, 0.9);
        let (u, w) = k.project(&p).unwrap();
        let r = v.resized(518, 392);
        let (u2, w2) = r.intrinsics.project(&p).unwrap();
        // The pixel that sees p after resizing shows (about) the column that saw it before.
        let col = r.rgb.pixel(u2.round() as u32, w2.round() as u32)[0] as f64 * 4.0;
        assert!((col - u).abs() < 6.0, "{col} vs {u}");
        let row = (r.depth.as_ref().unwrap().at(u2.round() as u32, w2.round() as u32) - 1.0) as f64 / 0.001;
        assert!((row - w).abs() < 2.0, "{row} vs {w}");
        let c = r.cropped(10, 49, 498, 294);
        assert_eq!((c.rgb.width, c.rgb.height, c.intrinsics.width, c.intrinsics.height), (498, 294, 498, 294));
        let (u3, w3) = c.intrinsics.project(&p).unwrap();
        assert_eq!(
            c.rgb.pixel(u3.round() as u32, w3.round() as u32),
            r.rgb.pixel(u2.round() as u32, w2.round() as u32)
        );
    }
}
