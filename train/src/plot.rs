//! `metrics.png` from a run's `metrics.jsonl`: one panel per curve (training objective, then
//! each evaluation metric, real in orange and sim in blue), with titles and min/max labels in
//! `data::plot`'s built-in pixel font.

use data::plot::{line, text};
use image::{Rgb, RgbImage};
use std::path::Path;

const W: u32 = 360;
const H: u32 = 200;
const M: u32 = 28;

/// Draw one panel at (ox, oy) with the series `(colour, points)`.
fn panel(img: &mut RgbImage, ox: u32, oy: u32, title: &str, series: &[(Rgb<u8>, Vec<(f64, f64)>)]) {
    let grey = Rgb([120, 120, 120]);
    let pts: Vec<(f64, f64)> = series.iter().flat_map(|s| s.1.iter().copied()).filter(|p| p.1.is_finite()).collect();
    text(img, ox + M, oy + 6, title, Rgb([0, 0, 0]));
    let (x0, y0, x1, y1) = (ox + M, oy + 20, ox + W - 8, oy + H - 16);
    line(img, (x0 as f64, y1 as f64), (x1 as f64, y1 as f64), grey);
    line(img, (x0 as f64, y0 as f64), (x0 as f64, y1 as f64), grey);
    if pts.is_empty() {
        return;
    }
    let (xmin, xmax) = pts.iter().fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.0), b.max(p.0)));
    let (ymin, ymax) = pts.iter().fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.1), b.max(p.1)));
    let (xs, ys) = ((xmax - xmin).max(1e-12), (ymax - ymin).max(1e-12));
    let map = |p: (f64, f64)| {
        (x0 as f64 + (p.0 - xmin) / xs * (x1 - x0) as f64, y1 as f64 - (p.1 - ymin) / ys * (y1 - y0) as f64)
    };
    for (col, s) in series {
        for w in s.windows(2) {
            line(img, map(w[0]), map(w[1]), *col);
        }
        if s.len() == 1 {
            let (x, y) = map(s[0]);
            line(img, (x - 2.0, y), (x + 2.0, y), *col);
        }
    }
    text(img, ox + 2, y0, &format!("{ymax:.3}"), grey);
    text(img, ox + 2, y1 - 7, &format!("{ymin:.3}"), grey);
    text(img, x1 - 60, y1 + 4, &format!("STEP {xmax:.0}"), grey);
}

/// Render `metrics.jsonl` into `out` (PNG, written atomically).
pub fn plot_metrics(jsonl: &Path, out: &Path) -> Result<(), data::error::DataError> {
    let s = std::fs::read_to_string(jsonl).map_err(|e| data::error::DataError::io(jsonl, e))?;
    let mut loss = vec![];
    let names = ["abs_rel", "delta_1_25", "rmse_m", "rot_err_deg", "trans_err_m", "auc30"];
    let mut ev: Vec<[Vec<(f64, f64)>; 2]> = names.iter().map(|_| [vec![], vec![]]).collect();
    for (i, l) in s.lines().enumerate() {
        let v: serde_json::Value = serde_json::from_str(l)
            .map_err(|e| data::error::DataError::Invalid { path: jsonl.into(), msg: format!("line {}: {e}", i + 1) })?;
        let step = v["step"].as_f64().unwrap_or(0.0);
        match v["event"].as_str() {
            Some("step") => {
                if let Some(o) = v["terms"].get(0).and_then(|t| t.get(1)).and_then(|x| x.as_f64()) {
                    loss.push((step, o));
                }
            }
            Some("eval") => {
                let k = usize::from(v["set"].as_str() == Some("sim"));
                for (j, n) in names.iter().enumerate() {
                    if let Some(x) = v["metrics"][n].as_f64() {
                        ev[j][k].push((step, x));
                    }
                }
            }
            _ => {}
        }
    }
    let mut img = RgbImage::from_pixel(W * 2, H * 4, Rgb([255, 255, 255]));
    panel(&mut img, 0, 0, "TRAINING LOSS", &[(Rgb([0, 0, 0]), loss)]);
    let (orange, blue) = (Rgb([230, 120, 0]), Rgb([30, 90, 220]));
    let titles = ["DEPTH ABSREL", "DELTA < 1.25", "DEPTH RMSE M", "ROT ERR DEG", "TRANS ERR M", "AUC@30"];
    for (j, t) in titles.iter().enumerate() {
        let idx = j + 1;
        let (ox, oy) = ((idx as u32 % 2) * W, (idx as u32 / 2) * H);
        panel(&mut img, ox, oy, &format!("{t}  REAL/SIM"), &[(orange, ev[j][0].clone()), (blue, ev[j][1].clone())]);
    }
    data::atomic::write_with(out, |tmp| {
        img.save_with_format(tmp, image::ImageFormat::Png)
            .map_err(|e| data::error::DataError::Image { path: tmp.into(), msg: e.to_string() })
    })
}

/// Render a `train videogen` `metrics.jsonl` (loss; held-out PSNR and SSIM) into `out`.
pub fn plot_videogen_metrics(jsonl: &Path, out: &Path) -> Result<(), data::error::DataError> {
    let s = std::fs::read_to_string(jsonl).map_err(|e| data::error::DataError::io(jsonl, e))?;
    let (mut loss, mut psnr, mut ssim) = (vec![], vec![], vec![]);
    let mut by_sigma: Vec<Vec<(f64, f64)>> = vec![vec![]; 8];
    for (i, l) in s.lines().enumerate() {
        let v: serde_json::Value = serde_json::from_str(l)
            .map_err(|e| data::error::DataError::Invalid { path: jsonl.into(), msg: format!("line {}: {e}", i + 1) })?;
        let step = v["step"].as_f64().unwrap_or(0.0);
        match v["event"].as_str() {
            Some("step") => {
                loss.extend(v["loss"].as_f64().map(|x| (step, x)));
                for (b, s) in by_sigma.iter_mut().enumerate() {
                    s.extend(v["loss_by_sigma"].get(b).and_then(|x| x.as_f64()).map(|x| (step, x)));
                }
            }
            Some("eval") => {
                psnr.extend(v["psnr"].as_f64().map(|x| (step, x)));
                ssim.extend(v["ssim"].as_f64().map(|x| (step, x)));
            }
            _ => {}
        }
    }
    let mut img = RgbImage::from_pixel(W * 2, H * 2, Rgb([255, 255, 255]));
    panel(&mut img, 0, 0, "TRAINING LOSS", &[(Rgb([0, 0, 0]), loss)]);
    panel(&mut img, W, 0, "HELD-OUT PSNR DB", &[(Rgb([230, 120, 0]), psnr)]);
    panel(&mut img, 0, H, "HELD-OUT SSIM", &[(Rgb([30, 90, 220]), ssim)]);
    // σ buckets from low (light) to high (dark) noise.
    let series: Vec<(Rgb<u8>, Vec<(f64, f64)>)> = by_sigma
        .into_iter()
        .enumerate()
        .map(|(b, s)| (Rgb([(220 - 27 * b) as u8, (160 - 20 * b) as u8, 40]), s))
        .collect();
    panel(&mut img, W, H, "LOSS BY SIGMA BUCKET  LIGHT LOW  DARK HIGH", &series);
    data::atomic::write_with(out, |tmp| {
        img.save_with_format(tmp, image::ImageFormat::Png)
            .map_err(|e| data::error::DataError::Image { path: tmp.into(), msg: e.to_string() })
    })
}
