//! Confidence-weighted regression (depth and point maps): upstream VGGT's `regression_loss` and
//! the authors' released `conf_loss` (Metric-VGGT), which differ in the frame split, the
//! quantile filter and which gradient term they use.

use super::gradient::{GradKind, multi_scale};
use super::gradient_host::multi_scale_grad;
use super::regression_host::released_values;
use super::util::{count, fix, masked_mean, quantile_filtered_mean};
use burn::prelude::*;
use burn::tensor::Bool;

/// ‖gt − pred‖₂ over the last axis; `[B, S, H, W, C]` → `[B, S, H, W]`. For C = 1 the absolute
/// difference; otherwise `sqrt(max(Σd², 1e-24))`, whose gradient at 0 is 0 like torch's norm.
pub fn distance<B: Backend>(pred: Tensor<B, 5>, gt: Tensor<B, 5>) -> Tensor<B, 4> {
    let d = gt - pred;
    if d.dims()[4] == 1 {
        d.abs().squeeze_dim::<4>(4)
    } else {
        d.powf_scalar(2.0).sum_dim(4).clamp_min(1e-24).sqrt().squeeze_dim::<4>(4)
    }
}

/// The three outputs of a regression term.
pub struct RegTerms<B: Backend> {
    pub conf: Tensor<B, 1>,
    pub reg: Tensor<B, 1>,
    pub grad: Tensor<B, 1>,
}

/// Settings of one regression term.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RegConfig {
    pub gamma: f64,
    pub alpha: f64,
    pub gradient: GradKind,
    /// Quantile of the outlier filter (upstream 0.98); ≤ 0 disables it.
    pub valid_range: f64,
}

/// Upstream `regression_loss` (`compute_depth_loss` / `compute_point_loss` without the < 100
/// guard, which the caller applies): pred/gt `[B, S, H, W, C]`, mask/conf `[B, S, H, W]`.
pub fn regression_loss<B: Backend>(
    pred: Tensor<B, 5>,
    gt: Tensor<B, 5>,
    mask: Tensor<B, 4, Bool>,
    conf: Tensor<B, 4>,
    cfg: &RegConfig,
) -> RegTerms<B> {
    let [b, s, h, w, c] = pred.dims();
    let reg = fix(distance(pred.clone(), gt.clone()));
    let conf_l = fix(reg.clone() * conf.clone() * cfg.gamma - conf.clone().log() * cfg.alpha);
    let host = host_grad(cfg, &pred, &gt, &mask, &conf);
    let grad = host.unwrap_or_else(|| {
        multi_scale(
            cfg.gradient,
            pred.reshape([b * s, h, w, c]),
            gt.reshape([b * s, h, w, c]),
            mask.clone().reshape([b * s, h, w]),
            conf.reshape([b * s, h, w]),
            cfg.gamma,
            cfg.alpha,
        )
    });
    RegTerms {
        conf: quantile_filtered_mean(conf_l, &mask, cfg.valid_range),
        reg: quantile_filtered_mean(reg, &mask, cfg.valid_range),
        grad,
    }
}

/// Upstream `compute_{depth,point}_loss`: zero (with a graph) when fewer than 100 pixels are valid.
pub fn upstream_term<B: Backend>(
    pred: Tensor<B, 5>,
    gt: Tensor<B, 5>,
    mask: Tensor<B, 4, Bool>,
    conf: Tensor<B, 4>,
    cfg: &RegConfig,
) -> RegTerms<B> {
    if count(&mask) < 100 {
        let z = (pred * 0.0).mean();
        return RegTerms { conf: z.clone(), reg: z.clone(), grad: z };
    }
    regression_loss(pred, gt, mask, conf, cfg)
}

/// The authors' released `conf_loss` (Metric-VGGT `metric_depth_loss` / `metric_point_loss`):
/// no normalisation, no quantile filter, the mean of the first frame's terms plus the mean of
/// the other frames' terms, and the 4-scale gradient loss without confidence, also split by
/// frame and summed. `mask` must already hold the sample selection (sim only for points).
pub fn released_term<B: Backend>(
    pred: Tensor<B, 5>,
    gt: Tensor<B, 5>,
    mask: Tensor<B, 4, Bool>,
    conf: Tensor<B, 4>,
    gamma: f64,
    alpha: f64,
    gradient: bool,
) -> RegTerms<B> {
    let s = pred.dims()[1];
    let groups: Vec<(usize, usize)> = [(0, 1), (1, s.saturating_sub(1))].into_iter().filter(|g| g.1 > 0).collect();
    let grad = match gradient {
        true => released_grad(&pred, &gt, &mask, groups.clone()),
        false => (pred.clone() * 0.0).mean(),
    };
    let (conf, reg) = released_values(&pred, &gt, &mask, &conf, groups.clone(), gamma, alpha)
        .unwrap_or_else(|| released_values_ops(pred, gt, mask, conf, groups, gamma, alpha));
    RegTerms { conf, reg, grad }
}

/// The released term's `(conf, reg)` values as burn ops (where `regression_host` does not run,
/// and its reference in tests).
pub(crate) fn released_values_ops<B: Backend>(
    pred: Tensor<B, 5>,
    gt: Tensor<B, 5>,
    mask: Tensor<B, 4, Bool>,
    conf: Tensor<B, 4>,
    groups: Vec<(usize, usize)>,
    gamma: f64,
    alpha: f64,
) -> (Tensor<B, 1>, Tensor<B, 1>) {
    let reg = fix(distance(pred, gt));
    let conf_l = fix(reg.clone() * conf.clone() * gamma - conf.log() * alpha);
    let terms = groups.into_iter().map(|(start, len)| {
        let m = mask.clone().narrow(1, start, len);
        let n = count(&m);
        (
            masked_mean(conf_l.clone().narrow(1, start, len), &m, n),
            masked_mean(reg.clone().narrow(1, start, len), &m, n),
        )
    });
    terms.reduce(|(c0, r0), (c, r)| (c0 + c, r0 + r)).expect("S ≥ 1")
}

/// The released term's 4-scale gradient loss without confidence, one per frame group, summed.
fn released_grad<B: Backend>(
    pred: &Tensor<B, 5>,
    gt: &Tensor<B, 5>,
    mask: &Tensor<B, 4, Bool>,
    groups: Vec<(usize, usize)>,
) -> Tensor<B, 1> {
    let [b, _, h, w, c] = pred.dims();
    if let Some(g) = multi_scale_grad(pred, gt, mask, None, groups.clone(), 4) {
        return g;
    }
    let terms = groups.into_iter().map(|(start, len)| {
        let m = mask.clone().narrow(1, start, len);
        if count(&m) == 0 {
            return (pred.clone() * 0.0).mean();
        }
        let k = b * len;
        let p = pred.clone().narrow(1, start, len).reshape([k, h, w, c]);
        let t = gt.clone().narrow(1, start, len).reshape([k, h, w, c]);
        multi_scale(GradKind::Grad, p, t, m.reshape([k, h, w]), Tensor::ones([k, h, w], &pred.device()), 1.0, 0.0)
    });
    terms.reduce(|a, t| a + t).expect("S ≥ 1")
}

/// `multi_scale` on the host (`gradient_host`) for the `"grad"` kinds where it runs.
fn host_grad<B: Backend>(
    cfg: &RegConfig,
    pred: &Tensor<B, 5>,
    gt: &Tensor<B, 5>,
    mask: &Tensor<B, 4, Bool>,
    conf: &Tensor<B, 4>,
) -> Option<Tensor<B, 1>> {
    let conf = match cfg.gradient {
        GradKind::Grad => None,
        GradKind::GradConf => Some((conf, cfg.gamma, cfg.alpha)),
        _ => return None,
    };
    multi_scale_grad(pred, gt, mask, conf, vec![(0, pred.dims()[1])], 4)
}
