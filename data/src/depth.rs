//! 16-bit depth PNGs. Units differ by source (`DepthUnit`): AgiBot-World head depth and every
//! DigitalWorld view are millimetres; the Metric-VGGT real frame folders store wrists in 0.1 mm.
//! On read, 0 means "no measurement". On write, negative values become 0 and NaN/inf is refused
//! with the file named, so bad numbers are caught where they appear.

use crate::error::{DataError, Result};
use image::{ImageBuffer, Luma};
use rand::Rng;
use std::path::Path;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DepthUnit {
    /// 1 count = 1 mm (÷1000 → m).
    Millimetre,
    /// 1 count = 0.1 mm (÷10000 → m).
    TenthMillimetre,
}

impl DepthUnit {
    pub fn counts_per_metre(self) -> f32 {
        match self {
            DepthUnit::Millimetre => 1000.0,
            DepthUnit::TenthMillimetre => 10000.0,
        }
    }
}

/// A metric depth map, row-major, metres; 0 = invalid.
#[derive(Clone, Debug, PartialEq)]
pub struct DepthMap {
    pub width: u32,
    pub height: u32,
    pub metres: Vec<f32>,
}

impl DepthMap {
    pub fn new(width: u32, height: u32) -> Self {
        DepthMap { width, height, metres: vec![0.0; (width * height) as usize] }
    }
    pub fn at(&self, x: u32, y: u32) -> f32 {
        self.metres[(y * self.width + x) as usize]
    }
}

/// Read a 16-bit single-channel PNG as metres.
pub fn read_depth_png(path: &Path, unit: DepthUnit) -> Result<DepthMap> {
    let img = image::open(path).map_err(|e| DataError::image(path, e))?;
    let img = match img {
        image::DynamicImage::ImageLuma16(b) => b,
        other => {
            return Err(DataError::image(
                path,
                format!("expected a 16-bit single-channel depth PNG, found {:?}", other.color()),
            ));
        }
    };
    let s = unit.counts_per_metre();
    let (w, h) = img.dimensions();
    Ok(DepthMap { width: w, height: h, metres: img.into_raw().into_iter().map(|v| v as f32 / s).collect() })
}

/// Write metres as a 16-bit PNG (rounded to the unit, clamped to 65535 counts) atomically.
/// Non-finite values are an error naming the file; negative values are written as 0 (invalid).
pub fn write_depth_png(path: &Path, d: &DepthMap, unit: DepthUnit) -> Result<()> {
    if let Some(i) = d.metres.iter().position(|v| !v.is_finite()) {
        return Err(DataError::NonFinite { path: path.into(), field: "depth".into(), index: i });
    }
    let s = unit.counts_per_metre();
    let raw: Vec<u16> = d.metres.iter().map(|&m| (m.max(0.0) * s).round().min(65535.0) as u16).collect();
    let buf: ImageBuffer<Luma<u16>, Vec<u16>> = ImageBuffer::from_raw(d.width, d.height, raw)
        .ok_or_else(|| DataError::image(path, "depth buffer size does not match width×height"))?;
    crate::atomic::write_with(path, |tmp| {
        buf.save_with_format(tmp, image::ImageFormat::Png).map_err(|e| DataError::image(path, e))
    })
}

/// Sensor-like corruption: σ = 2 mm + 0.5 % of depth, 2 % of pixels dropped.
pub fn corrupt_depth(d: &mut [f32], rng: &mut impl Rng) {
    let unit = rand_distr::Normal::new(0.0f32, 1.0).expect("N(0, 1) is a valid normal");
    for z in d.iter_mut() {
        if *z <= 0.0 {
            continue;
        }
        if rng.gen_bool(0.02) {
            *z = 0.0;
        } else {
            *z += (0.002 + 0.005 * *z) * rand_distr::Distribution::sample(&unit, rng);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn png_round_trip_in_both_units_and_nan_refused() {
        let dir = tempfile::tempdir().unwrap();
        let mut d = DepthMap::new(7, 5);
        for (i, v) in d.metres.iter_mut().enumerate() {
            *v = 0.3 + 0.0137 * i as f32;
        }
        d.metres[3] = 0.0;
        for unit in [DepthUnit::Millimetre, DepthUnit::TenthMillimetre] {
            let p = dir.path().join("d.png");
            write_depth_png(&p, &d, unit).unwrap();
            let back = read_depth_png(&p, unit).unwrap();
            let q = 0.5 / unit.counts_per_metre() + 1e-6;
            assert_eq!((back.width, back.height), (7, 5));
            for (a, b) in d.metres.iter().zip(&back.metres) {
                assert!((a - b).abs() <= q, "{a} vs {b}");
            }
            assert_eq!(back.metres[3], 0.0);
        }
        d.metres[9] = f32::NAN;
        let p = dir.path().join("nan.png");
        let e = write_depth_png(&p, &d, DepthUnit::Millimetre).unwrap_err().to_string();
        assert!(e.contains("nan.png") && e.contains("non-finite"), "{e}");
        assert!(!p.exists(), "nothing half-written");
    }
}
