//! Multi-scale gradient terms: upstream `gradient_loss` (finite differences of the masked
//! error, 4 scales) and `normal_loss` (surface normals from 4 neighbour cross products,
//! 3 scales), each optionally confidence-weighted.

use super::util::{count, fix, subsample, subsample_mask};
use burn::prelude::*;
use burn::tensor::{Bool, TensorData};

/// `(pred, gt, mask, conf)` with pred/gt `[N, H, W, C]`, mask/conf `[N, H, W]`.
///
/// The finite differences run on the flattened tensors: the right neighbour of element `i` is
/// `i + C`, the lower one `i + W·C`, so both operands of each difference are contiguous
/// (narrowing the W or H axis of the 4-D tensor made strided views, which Flex's elementwise
/// ops walk element by element). Pairs that wrap across a row or an image get weight 0, which
/// leaves exactly upstream's `[:, :, 1:] − [:, :, :-1]` and `[:, 1:] − [:, :-1]` terms.
pub fn gradient_loss<B: Backend>(
    pred: Tensor<B, 4>,
    gt: Tensor<B, 4>,
    mask: Tensor<B, 3, Bool>,
    conf: Option<Tensor<B, 3>>,
    gamma: f64,
    alpha: f64,
) -> Tensor<B, 1> {
    let [n, h, w, c] = pred.dims();
    let m = mask.unsqueeze_dim::<4>(3).expand([n, h, w, c]);
    let divisor = count(&m);
    if divisor == 0 || h < 2 || w < 2 {
        return (pred * 0.0).sum();
    }
    let len = n * h * w * c;
    let dev = pred.device();
    let diff = (pred - gt).mask_fill(m.clone().bool_not(), 0.0).reshape([len]);
    let mf = m.float().reshape([len]);
    let cf = conf.map(|conf| conf.unsqueeze_dim::<4>(3).expand([n, h, w, c]).reshape([len]));
    // One axis: the pairs (i, i + step) that stay inside a row (x) or an image (y). `keep` is 0
    // where i sits in the last column (x) or row (y): a `[W]` or `[H]` pattern broadcast over
    // the other axes on the device (was a host loop over every element and an upload).
    let axis = |step: usize, pattern_shape: [usize; 4]| {
        let k = len - step;
        let pair = |t: &Tensor<B, 1>| (t.clone().narrow(0, step, k), t.clone().narrow(0, 0, k));
        let m = pattern_shape.iter().product::<usize>();
        let pattern: Vec<f32> = (0..m).map(|i| if i + 1 < m { 1.0 } else { 0.0 }).collect();
        let keep = Tensor::<B, 4>::from_data(TensorData::new(pattern, pattern_shape), &dev)
            .expand([n, h, w, c])
            .reshape([len])
            .narrow(0, 0, k);
        let ((d1, d0), (m1, m0)) = (pair(&diff), pair(&mf));
        let mut g = ((d1 - d0).abs() * (m1 * m0 * keep.clone())).clamp_max(100.0);
        if let Some(cf) = &cf {
            // The log term is not masked, as upstream (only the wrapped pairs drop out).
            let c1 = cf.clone().narrow(0, step, k);
            g = (g * c1.clone() * gamma - c1.log() * alpha) * keep;
        }
        g.sum()
    };
    let gx = axis(c, [1, 1, w, 1]);
    let gy = axis(w * c, [1, h, 1, 1]);
    (gx + gy) / divisor as f64
}

/// Cross product along the last axis.
fn cross<B: Backend>(a: Tensor<B, 4>, b: Tensor<B, 4>) -> Tensor<B, 4> {
    let c = |t: &Tensor<B, 4>, i: usize| t.clone().narrow(3, i, 1);
    Tensor::cat(
        vec![
            c(&a, 1) * c(&b, 2) - c(&a, 2) * c(&b, 1),
            c(&a, 2) * c(&b, 0) - c(&a, 0) * c(&b, 2),
            c(&a, 0) * c(&b, 1) - c(&a, 1) * c(&b, 0),
        ],
        3,
    )
}

/// Upstream `point_map_to_normal`: normals `[4·N, H, W, 3]` (up×left, left×down, down×right,
/// right×up, unit length with eps) and validity `[4·N, H, W]` (the three pixels valid).
fn normals<B: Backend>(p: Tensor<B, 4>, mask: Tensor<B, 3, Bool>, eps: f64) -> (Tensor<B, 4>, Tensor<B, 3, Bool>) {
    let [n, h, w, c] = p.dims();
    let dev = p.device();
    let pad = |t: Tensor<B, 4>| {
        let zr = Tensor::<B, 4>::zeros([n, 1, w, c], &dev);
        let t = Tensor::cat(vec![zr.clone(), t, zr], 1);
        let zc = Tensor::<B, 4>::zeros([n, h + 2, 1, c], &dev);
        Tensor::cat(vec![zc.clone(), t, zc], 2)
    };
    let pts = pad(p);
    let at = |dy: usize, dx: usize| pts.clone().narrow(1, dy, h).narrow(2, dx, w);
    let center = at(1, 1);
    let (up, left, down, right) =
        (at(0, 1) - center.clone(), at(1, 0) - center.clone(), at(2, 1) - center.clone(), at(1, 2) - center);
    let nrm = Tensor::cat(
        vec![cross(up.clone(), left.clone()), cross(left, down.clone()), cross(down, right.clone()), cross(right, up)],
        0,
    );
    // F.normalize: x / max(‖x‖, eps), written as sqrt(max(‖x‖², eps²)) so that the gradient
    // at ‖x‖ = 0 is 0 (as torch's) rather than NaN.
    let len = nrm.clone().powf_scalar(2.0).sum_dim(3).clamp_min(eps * eps).sqrt();
    let nrm = nrm / len;
    let mp = {
        let m = mask.int().unsqueeze_dim::<4>(3);
        let zr = Tensor::zeros([n, 1, w, 1], &dev);
        let m = Tensor::cat(vec![zr.clone(), m, zr], 1);
        let zc = Tensor::zeros([n, h + 2, 1, 1], &dev);
        Tensor::cat(vec![zc.clone(), m, zc], 2).equal_elem(1)
    };
    let mat = |dy: usize, dx: usize| mp.clone().narrow(1, dy, h).narrow(2, dx, w);
    let cm = mat(1, 1);
    let (mu, ml, md, mr) = (mat(0, 1), mat(1, 0), mat(2, 1), mat(1, 2));
    let v = Tensor::cat(
        vec![
            mu.clone().bool_and(cm.clone()).bool_and(ml.clone()),
            ml.bool_and(cm.clone()).bool_and(md.clone()),
            md.bool_and(cm.clone()).bool_and(mr.clone()),
            mr.bool_and(cm).bool_and(mu),
        ],
        0,
    );
    (nrm, v.squeeze_dim::<3>(3))
}

/// Upstream `normal_loss` (cos_eps 1e-8): 1 − cos between predicted and true normals where
/// both are valid; 0 with fewer than 10 valid normals.
pub fn normal_loss<B: Backend>(
    pred: Tensor<B, 4>,
    gt: Tensor<B, 4>,
    mask: Tensor<B, 3, Bool>,
    conf: Option<Tensor<B, 3>>,
    gamma: f64,
    alpha: f64,
) -> Tensor<B, 1> {
    let eps = 1e-8;
    let (pn, valid) = normals(pred.clone(), mask.clone(), eps);
    let (gn, _) = normals(gt, mask, eps);
    let nv = count(&valid);
    if nv < 10 {
        return (pred * 0.0).sum();
    }
    let dot = (pn * gn).sum_dim(3).squeeze_dim::<3>(3);
    let (lo, hi) = ((-1.0f32 + 1e-8) as f64, (1.0f32 - 1e-8) as f64);
    let mut loss = fix(dot.clamp(lo, hi).neg() + 1.0);
    if let Some(conf) = conf {
        let c = Tensor::cat(vec![conf.clone(), conf.clone(), conf.clone(), conf], 0);
        loss = loss * c.clone() * gamma - c.log() * alpha;
    }
    loss.mask_fill(valid.bool_not(), 0.0).sum() / nv as f64
}

/// Which gradient term, from upstream's `gradient_loss_fn` strings.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GradKind {
    None,
    /// `"grad"`
    Grad,
    /// `"grad+conf"`
    GradConf,
    /// `"normal"`
    Normal,
    /// `"normal+conf"`
    NormalConf,
}

/// Upstream `gradient_loss_multi_scale_wrapper`: mean over 4 (grad) or 3 (normal) scales of
/// the term on `[:, ::2^s, ::2^s]`.
pub fn multi_scale<B: Backend>(
    kind: GradKind,
    pred: Tensor<B, 4>,
    gt: Tensor<B, 4>,
    mask: Tensor<B, 3, Bool>,
    conf: Tensor<B, 3>,
    gamma: f64,
    alpha: f64,
) -> Tensor<B, 1> {
    let (scales, normal, with_conf) = match kind {
        GradKind::None => return (pred * 0.0).sum(),
        GradKind::Grad => (4, false, false),
        GradKind::GradConf => (4, false, true),
        GradKind::Normal => (3, true, false),
        GradKind::NormalConf => (3, true, true),
    };
    let mut total: Option<Tensor<B, 1>> = None;
    for s in 0..scales {
        let step = 1 << s;
        let (p, g, m) =
            (subsample(pred.clone(), step), subsample(gt.clone(), step), subsample_mask(mask.clone(), step));
        let c = with_conf.then(|| subsample(conf.clone(), step));
        let t = if normal { normal_loss(p, g, m, c, gamma, alpha) } else { gradient_loss(p, g, m, c, gamma, alpha) };
        total = Some(match total {
            None => t,
            Some(a) => a + t,
        });
    }
    total.expect("≥ 1 scale") / scales as f64
}
