//! Shared pieces of the loss terms: NaN/Inf repair with the ±100 clamp, masked means, the
//! quantile outlier filter, strided subsampling.

use burn::prelude::*;
use burn::tensor::{Bool, Int};

/// Upstream `check_and_fix_inf_nan(x, hard_max=100)`: NaN and ±Inf become 0, then clamp ±100.
pub fn fix<B: Backend, const D: usize>(x: Tensor<B, D>) -> Tensor<B, D> {
    let bad = x.clone().is_nan().bool_or(x.clone().abs().equal_elem(f32::INFINITY));
    x.mask_fill(bad, 0.0).clamp(-100.0, 100.0)
}

/// Mean of `x` over `mask` (`mask` broadcast to `x`'s shape, positions outside contribute
/// neither value nor gradient); `count` = number of true elements (computed by the caller).
pub fn masked_mean<B: Backend, const D: usize>(
    x: Tensor<B, D>,
    mask: &Tensor<B, D, Bool>,
    count: usize,
) -> Tensor<B, 1> {
    if count == 0 {
        return (x * 0.0).mean();
    }
    x.mask_fill(mask.clone().bool_not(), 0.0).sum() / count as f64
}

/// Number of true elements of a bool tensor (host read).
pub fn count<B: Backend, const D: usize>(mask: &Tensor<B, D, Bool>) -> usize {
    mask.clone().int().sum().into_scalar().elem::<i64>() as usize
}

/// Python's `round` (half to even).
pub fn round_half_even(x: f64) -> f64 {
    let r = x.round();
    if (x - x.trunc()).abs() == 0.5 { 2.0 * (x / 2.0).round() } else { r }
}

/// Upstream `filter_by_quantile(loss[mask], q, min_elements=1000, hard_max=100)` followed by the
/// mean: values are clamped to 100; with more than 1000 masked values the threshold is the
/// k-th smallest, k = round(q·(n−1)) + 1 (capped at 100), and the mean runs over the values
/// below it when more than 1000 remain. Deviation: above 1e8 values upstream first draws a
/// random 1M subsample; here the threshold is always exact.
pub fn quantile_filtered_mean<B: Backend, const D: usize>(
    x: Tensor<B, D>,
    mask: &Tensor<B, D, Bool>,
    q: f64,
) -> Tensor<B, 1> {
    let n = count(mask);
    if n == 0 {
        return (x * 0.0).mean();
    }
    let x = x.clamp_max(100.0);
    if q <= 0.0 || n <= 1000 {
        return masked_mean(x, mask, n);
    }
    let vals: Vec<f32> = x.clone().detach().into_data().convert::<f32>().into_vec().expect("f32 values");
    let keep: Vec<bool> = mask.clone().into_data().convert::<bool>().into_vec().expect("bool mask");
    let mut sel: Vec<f32> = vals.iter().zip(&keep).filter(|(_, k)| **k).map(|(v, _)| *v).collect();
    let k = round_half_even(q * (n as f64 - 1.0)) as usize; // 0-based index of the k-th value
    let (_, thr, _) = sel.select_nth_unstable_by(k.min(n - 1), |a, b| a.total_cmp(b));
    let thr = thr.min(100.0);
    let below = mask.clone().bool_and(x.clone().lower_elem(thr));
    let nb = count(&below);
    if nb > 1000 { masked_mean(x, &below, nb) } else { masked_mean(x, mask, n) }
}

/// `x[:, ::step, ::step]` along dims 1 and 2 (with gradient).
pub fn subsample<B: Backend, const D: usize>(x: Tensor<B, D>, step: usize) -> Tensor<B, D> {
    if step == 1 {
        return x;
    }
    let dims = x.dims();
    let dev = x.device();
    let idx = |len: usize| {
        Tensor::<B, 1, Int>::from_ints((0..len).step_by(step).map(|i| i as i32).collect::<Vec<_>>().as_slice(), &dev)
    };
    x.select(1, idx(dims[1])).select(2, idx(dims[2]))
}

/// Bool-mask version of [`subsample`] (through an int tensor: Flex 0.21's bool `select`
/// returns a tensor its own `bool_not` rejects).
pub fn subsample_mask<B: Backend, const D: usize>(m: Tensor<B, D, Bool>, step: usize) -> Tensor<B, D, Bool> {
    if step == 1 {
        return m;
    }
    let dims = m.dims();
    let dev = m.device();
    let idx = |len: usize| {
        Tensor::<B, 1, Int>::from_ints((0..len).step_by(step).map(|i| i as i32).collect::<Vec<_>>().as_slice(), &dev)
    };
    m.int().select(1, idx(dims[1])).select(2, idx(dims[2])).equal_elem(1)
}
