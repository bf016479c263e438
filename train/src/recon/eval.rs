//! Held-out evaluation of Metric-VGGT: depth AbsRel, δ < 1.25 and RMSE (metres) over valid
//! pixels; camera rotation (degrees) and translation (metres) errors of frames 1..S against
//! the truth (frame 0 is the reference for both); relative-pose AUC@30 over all frame pairs
//! (per pair the larger of the relative-rotation error and the translation-direction angle;
//! AUC = mean accuracy at the integer thresholds 1..30°).

use super::gt::Batch;
use nalgebra::{Matrix3, UnitQuaternion, Vector3};

#[derive(Clone, Debug, Default, serde::Serialize, serde::Deserialize, PartialEq)]
pub struct EvalMetrics {
    pub abs_rel: f64,
    pub delta_1_25: f64,
    pub rmse_m: f64,
    pub rot_err_deg: f64,
    pub trans_err_m: f64,
    pub auc30: f64,
    pub samples: usize,
}

/// Camera-from-world (R, t) of a pose encoding `[t, q xyzw, fov_h, fov_w]` (`quat_to_mat`
/// normalises the quaternion).
pub fn decode_pose(p: &[f32]) -> (Matrix3<f64>, Vector3<f64>) {
    let q =
        UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(p[6] as f64, p[3] as f64, p[4] as f64, p[5] as f64));
    (q.to_rotation_matrix().into_inner(), Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64))
}

fn rot_angle_deg(r: &Matrix3<f64>) -> f64 {
    ((r.trace() - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees()
}

fn angle_deg(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    let (na, nb) = (a.norm(), b.norm());
    if na < 1e-12 || nb < 1e-12 {
        return 0.0;
    }
    (a.dot(b) / (na * nb)).clamp(-1.0, 1.0).acos().to_degrees()
}

/// Accumulates metrics over batches.
#[derive(Default)]
pub struct Accumulator {
    abs_rel: f64,
    delta: f64,
    sq: f64,
    pixels: usize,
    rot: Vec<f64>,
    trans: Vec<f64>,
    pair_err: Vec<f64>,
    samples: usize,
}

impl Accumulator {
    /// `depth` `[B,S,H,W]` and `pose` `[B,S,9]` predictions for the true `batch`.
    pub fn add(&mut self, batch: &Batch, depth: &[f32], pose: &[f32]) {
        let (s, hw) = (batch.s, batch.pixels());
        for (i, (&p, &g)) in depth.iter().zip(&batch.depths).enumerate() {
            if !batch.point_masks[i] || g <= 0.0 {
                continue;
            }
            let (p, g) = (p as f64, g as f64);
            self.abs_rel += (p - g).abs() / g;
            self.delta += if (p / g).max(g / p) < 1.25 { 1.0 } else { 0.0 };
            self.sq += (p - g).powi(2);
            self.pixels += 1;
        }
        let _ = hw;
        for b in 0..batch.b {
            let cams: Vec<((Matrix3<f64>, Vector3<f64>), (Matrix3<f64>, Vector3<f64>))> = (0..s)
                .map(|i| {
                    let k = b * s + i;
                    let e = &batch.extrinsics[k * 12..][..12];
                    let rg = Matrix3::from_fn(|r, c| e[r * 4 + c] as f64);
                    let tg = Vector3::new(e[3] as f64, e[7] as f64, e[11] as f64);
                    (decode_pose(&pose[k * 9..][..9]), (rg, tg))
                })
                .collect();
            for ((rp, tp), (rg, tg)) in cams.iter().skip(1) {
                self.rot.push(rot_angle_deg(&(rp * rg.transpose())));
                self.trans.push((tp - tg).norm());
            }
            for i in 0..s {
                for j in i + 1..s {
                    // Relative pose j←i: R = R_j R_iᵀ, t = t_j − R t_i.
                    let rel = |(ri, ti): &(Matrix3<f64>, Vector3<f64>), (rj, tj): &(Matrix3<f64>, Vector3<f64>)| {
                        let r = rj * ri.transpose();
                        (r, tj - r * ti)
                    };
                    let (rp, tp) = rel(&cams[i].0, &cams[j].0);
                    let (rg, tg) = rel(&cams[i].1, &cams[j].1);
                    self.pair_err.push(rot_angle_deg(&(rp * rg.transpose())).max(angle_deg(&tp, &tg)));
                }
            }
            self.samples += 1;
        }
    }

    pub fn finish(&self) -> EvalMetrics {
        let n = self.pixels.max(1) as f64;
        let mean = |v: &[f64]| if v.is_empty() { 0.0 } else { v.iter().sum::<f64>() / v.len() as f64 };
        let auc30 = if self.pair_err.is_empty() {
            0.0
        } else {
            (1..=30)
                .map(|t| self.pair_err.iter().filter(|&&e| e < t as f64).count() as f64 / self.pair_err.len() as f64)
                .sum::<f64>()
                / 30.0
        };
        EvalMetrics {
            abs_rel: self.abs_rel / n,
            delta_1_25: self.delta / n,
            rmse_m: (self.sq / n).sqrt(),
            rot_err_deg: mean(&self.rot),
            trans_err_m: mean(&self.trans),
            auc30,
            samples: self.samples,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn batch() -> Batch {
        let (b, s, h, w) = (1, 3, 2, 2);
        let mut extrinsics = vec![];
        for i in 0..s {
            let r = nalgebra::Rotation3::from_euler_angles(0.0, 0.1 * i as f64, 0.0);
            let m = r.matrix();
            for row in 0..3 {
                extrinsics.extend([m[(row, 0)] as f32, m[(row, 1)] as f32, m[(row, 2)] as f32, 0.1 * (i * row) as f32]);
            }
        }
        Batch {
            b,
            s,
            h,
            w,
            images: vec![0.0; b * s * 3 * h * w],
            depths: vec![1.0; 12],
            extrinsics,
            intrinsics: vec![0.0; 27],
            cam_points: vec![0.0; 36],
            world_points: vec![0.0; 36],
            point_masks: vec![true; 12],
            is_sim: vec![false],
        }
    }

    fn encode(b: &Batch) -> Vec<f32> {
        (0..b.s)
            .flat_map(|i| {
                super::super::gt::pose_encoding(
                    &b.extrinsics[i * 12..][..12],
                    &[100.0, 0.0, 1.0, 0.0, 100.0, 1.0, 0.0, 0.0, 1.0],
                    2,
                    2,
                )
            })
            .collect()
    }

    #[test]
    fn perfect_predictions_score_perfectly_and_errors_show() {
        let b = batch();
        let mut a = Accumulator::default();
        a.add(&b, &b.depths.clone(), &encode(&b));
        let m = a.finish();
        assert!(m.abs_rel < 1e-9 && m.rmse_m < 1e-9 && (m.delta_1_25 - 1.0).abs() < 1e-12);
        assert!(m.rot_err_deg < 1e-3 && m.trans_err_m < 1e-6 && (m.auc30 - 1.0).abs() < 1e-12, "{m:?}");
        let mut a = Accumulator::default();
        let mut pose = encode(&b);
        pose[9] += 0.5; // frame 1 translation x off by 0.5 m
        a.add(&b, &b.depths.iter().map(|d| d * 1.5).collect::<Vec<_>>(), &pose);
        let m = a.finish();
        assert!((m.abs_rel - 0.5).abs() < 1e-6 && (m.rmse_m - 0.5).abs() < 1e-6 && m.delta_1_25 == 0.0);
        assert!((m.trans_err_m - 0.25).abs() < 1e-6 && m.auc30 < 1.0, "{m:?}");
    }
}
