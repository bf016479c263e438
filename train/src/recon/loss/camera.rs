//! Camera losses on the `absT_quaR_FoV` pose encoding (T 0..3, quaternion 3..7, FoV 7..9):
//! upstream VGGT's `compute_camera_loss` (over the refinement iterations) and the authors'
//! released `camera_loss` (over frames, on the last iteration, sim samples only).

use super::util::fix;
use burn::prelude::*;

/// T, R and FL parts and their weighted sum.
pub struct CameraTerms<B: Backend> {
    pub camera: Tensor<B, 1>,
    pub t: Tensor<B, 1>,
    pub r: Tensor<B, 1>,
    pub fl: Tensor<B, 1>,
}

#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    /// Stage decay of upstream's loss (0.6).
    pub gamma: f64,
    pub weight_trans: f64,
    pub weight_rot: f64,
    pub weight_focal: f64,
}

/// Means of |pred − gt| of each part over the selected sequences (`sel` `[B]`, 1/0) × S ×
/// components; T clamped at 100 after the NaN repair, as upstream.
fn parts<B: Backend>(pred: Tensor<B, 3>, gt: Tensor<B, 3>, sel: &Tensor<B, 3>, n_sel: usize) -> [Tensor<B, 1>; 3] {
    let s = pred.dims()[1];
    let d = (pred - gt).abs();
    let part = |a: usize, len: usize| {
        let x = fix(d.clone().narrow(2, a, len)).clamp_max(100.0) * sel.clone();
        x.sum() / (n_sel * s * len) as f64
    };
    [part(0, 3), part(3, 4), part(7, 2)]
}

fn selection<B: Backend>(valid: &[bool], device: &B::Device) -> (Tensor<B, 3>, usize) {
    let v: Vec<f32> = valid.iter().map(|&b| if b { 1.0 } else { 0.0 }).collect();
    (
        Tensor::<B, 1>::from_floats(v.as_slice(), device).reshape([valid.len(), 1, 1]),
        valid.iter().filter(|&&b| b).count(),
    )
}

/// Upstream `compute_camera_loss`: stage i of n weighted `gamma^(n−1−i)`, each part averaged
/// over stages; `valid[b]` = frame 0 of sequence b has more than 100 valid pixels.
pub fn upstream_camera<B: Backend>(
    pred_list: &[Tensor<B, 3>],
    gt: Tensor<B, 3>,
    valid: &[bool],
    cfg: &CameraConfig,
) -> CameraTerms<B> {
    let n = pred_list.len();
    let dev = gt.device();
    let (sel, n_sel) = selection::<B>(valid, &dev);
    let zero = || (pred_list[0].clone() * 0.0).mean();
    let (mut t, mut r, mut fl) = (zero(), zero(), zero());
    if n_sel > 0 {
        for (i, p) in pred_list.iter().enumerate() {
            let w = cfg.gamma.powi((n - 1 - i) as i32);
            let [a, b, c] = parts(p.clone(), gt.clone(), &sel, n_sel);
            t = t + a * w;
            r = r + b * w;
            fl = fl + c * w;
        }
    }
    let (t, r, fl) = (t / n as f64, r / n as f64, fl / n as f64);
    CameraTerms {
        camera: t.clone() * cfg.weight_trans + r.clone() * cfg.weight_rot + fl.clone() * cfg.weight_focal,
        t,
        r,
        fl,
    }
}

/// The authors' released `camera_loss` on the final pose encoding `[B, S, 9]`: the loop runs
/// over frames with `frame_weights[i]` (released: `[0.2, 1, 1]` for 3 frames, otherwise
/// `0.6^(S−1−i)`), each frame's parts averaged over the selected samples (`sim[b]`), summed and
/// divided by S; `camera = T + R + 0.5·FL`. No sim sample: zero.
pub fn released_camera<B: Backend>(
    pred: Tensor<B, 3>,
    gt: Tensor<B, 3>,
    sim: &[bool],
    frame_weights: &[f64],
) -> CameraTerms<B> {
    let s = pred.dims()[1];
    let dev = gt.device();
    let (sel, n_sel) = selection::<B>(sim, &dev);
    let zero = || (pred.clone() * 0.0).mean();
    let (mut t, mut r, mut fl) = (zero(), zero(), zero());
    if n_sel > 0 {
        for i in 0..s {
            let w = if frame_weights.len() == s { frame_weights[i] } else { 0.6f64.powi((s - 1 - i) as i32) };
            let [a, b, c] = parts(pred.clone().narrow(1, i, 1), gt.clone().narrow(1, i, 1), &sel, n_sel);
            t = t + a * w;
            r = r + b * w;
            fl = fl + c * w;
        }
    }
    let (t, r, fl) = (t / s as f64, r / s as f64, fl / s as f64);
    CameraTerms { camera: t.clone() + r.clone() + fl.clone() * 0.5, t, r, fl }
}
