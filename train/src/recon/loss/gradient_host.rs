//! The multi-scale `gradient_loss` (`"grad"`, `"grad+conf"`) as one host function
//! (`models::nn::host_fn`) on the CPU backends: the same sum as [`super::gradient::multi_scale`]
//! over frame groups, each scale's stride-`2^s` grid gathered once from the full-resolution
//! tensors (and its gradient scattered back).
//!
//! burn's autodiff writes each scale out as ~30 ops (subsampling selects, narrows, masks, the
//! clamp as a mask fill), each a graph node with its own backward; on tch that was about half
//! of the tiny recon step's loss phase (~13 ms of 20 forward). Here each pair of neighbours is
//! visited once forward and once backward.
//!
//! Per scale and group: `Σ_pairs min(|d₁ − d₀|·m₁·m₀, 100)` (× `c₁·γ` minus `α·ln c₁` with
//! confidence) over the horizontal and vertical pairs inside an image, divided by the number of
//! valid elements; 0 (`Σ pred·0`, NaN kept) when none is valid or the grid is under 2×2. `d` is
//! `pred − gt` where valid, else 0, as upstream's masked difference.

use burn::prelude::*;
use burn::tensor::Bool;
use models::nn::host_fn::{HostFn, host_fn};

/// The loss over frame groups of `[B, S, H, W, C]` predictions: `Σ_groups mean_scales(term)`.
#[derive(Debug)]
struct GradLoss {
    dims: [usize; 5],
    /// Frame ranges `(start, len)` along S; each is its own loss (its own divisor).
    groups: Vec<(usize, usize)>,
    scales: usize,
    conf: Option<(f32, f32)>,
}

/// One group at one scale, compacted: its images on the subsampled grid `[n, hs, ws, C]`, so
/// that every pair of neighbours is two contiguous runs (and the loops vectorise).
#[derive(Clone, Debug)]
struct Grid {
    /// Full-resolution pixel of each grid pixel.
    px: Vec<u32>,
    /// Masked difference, mask (0/1) and confidence (with its log), per element.
    d: Vec<f32>,
    m: Vec<f32>,
    conf: Vec<f32>,
    log_conf: Vec<f32>,
    /// Elements per row (`ws·C`) and rows (`n·hs`), rows per image.
    row: usize,
    rows: usize,
    hs: usize,
    /// Valid elements.
    div: usize,
}

/// `min(x, 100)` as burn's `clamp_max` (a mask fill where x > 100): NaN passes.
fn clamp100(x: f32) -> f32 {
    if x > 100.0 { 100.0 } else { x }
}

/// The sum of `it` over 8 interleaved f32 accumulators (vectorisable, unlike one chain).
fn lanes(it: impl Iterator<Item = f32>) -> f32 {
    let mut acc = [0f32; 8];
    for (k, x) in it.enumerate() {
        acc[k % 8] += x;
    }
    acc.iter().sum()
}

impl GradLoss {
    /// The grid of group `(start, len)` at scale `s`; `None` under 2×2 (the zero term).
    fn grid(&self, s: usize, (start, len): (usize, usize), i: &[&[f32]]) -> Option<Grid> {
        let [b, sn, h, w, c] = self.dims;
        let st = 1 << s;
        let (hs, ws) = (h.div_ceil(st), w.div_ceil(st));
        if hs < 2 || ws < 2 {
            return None;
        }
        // The confidence is input 3, present exactly when `self.conf` is.
        let (pred, gt, mask, conf) = (i[0], i[1], i[2], i.get(3).copied().unwrap_or_default());
        let n = b * len;
        let mut px = Vec::with_capacity(n * hs * ws);
        for bi in 0..b {
            for si in start..start + len {
                for y in (0..h).step_by(st) {
                    let row = ((bi * sn + si) * h + y) * w;
                    px.extend((0..w).step_by(st).map(|x| (row + x) as u32));
                }
            }
        }
        let ne = px.len() * c;
        let (mut d, mut m) = (Vec::with_capacity(ne), Vec::with_capacity(ne));
        let (mut cf, mut log_conf) = (Vec::new(), Vec::new());
        let mut div = 0;
        for &p in &px {
            let p = p as usize;
            let valid = mask[p] != 0.0;
            div += valid as usize * c;
            let (pp, gg) = (&pred[p * c..p * c + c], &gt[p * c..p * c + c]);
            d.extend(pp.iter().zip(gg).map(|(p, g)| if valid { p - g } else { 0.0 }));
            m.extend(std::iter::repeat_n(mask[p], c));
            if self.conf.is_some() {
                cf.extend(std::iter::repeat_n(conf[p], c));
                log_conf.extend(std::iter::repeat_n(conf[p].ln(), c));
            }
        }
        let conf = cf;
        Some(Grid { px, d, m, conf, log_conf, row: ws * c, rows: n * hs, hs, div })
    }

    /// Calls `f(j₀, j₁, len)` for the runs of pairs of a grid: elements `j₀..j₀+len` paired
    /// with `j₁..j₁+len` (right neighbours along each row, lower neighbours between rows).
    fn runs(&self, g: &Grid, mut f: impl FnMut(usize, usize, usize)) {
        let c = self.dims[4];
        for r in 0..g.rows {
            let j = r * g.row;
            f(j, j + c, g.row - c);
            if (r + 1) % g.hs != 0 {
                f(j, j + g.row, g.row);
            }
        }
    }

    /// `Σ pred·0` over the subsampled elements of a group (0, or NaN where a prediction is not
    /// finite), as the composition's early return.
    fn zero(&self, s: usize, (start, len): (usize, usize), pred: &[f32]) -> f32 {
        let [b, sn, h, w, c] = self.dims;
        let st = 1 << s;
        let mut z = 0f32;
        for bi in 0..b {
            for si in start..start + len {
                for y in (0..h).step_by(st) {
                    for x in (0..w).step_by(st) {
                        let px = ((bi * sn + si) * h + y) * w + x;
                        z += pred[px * c..px * c + c].iter().map(|p| p * 0.0).sum::<f32>();
                    }
                }
            }
        }
        z
    }

    /// The sum of one grid's terms.
    fn sum(&self, g: &Grid) -> f64 {
        let mut sum = 0f64;
        self.runs(g, |j0, j1, n| {
            let (d0, d1, m0, m1) = (&g.d[j0..j0 + n], &g.d[j1..j1 + n], &g.m[j0..j0 + n], &g.m[j1..j1 + n]);
            let a = d0
                .iter()
                .zip(d1)
                .zip(m0.iter().zip(m1))
                .map(|((d0, d1), (m0, m1))| clamp100((d1 - d0).abs() * m0 * m1));
            sum += match self.conf {
                None => lanes(a),
                Some((gamma, alpha)) => {
                    let (c1, l1) = (&g.conf[j1..j1 + n], &g.log_conf[j1..j1 + n]);
                    lanes(a.zip(c1.iter().zip(l1)).map(|(a, (c1, l1))| a * c1 * gamma - l1 * alpha))
                }
            } as f64;
        });
        sum
    }

    /// Adds `gs ×` one grid's gradient to `gd` (its elements) and, with confidence, `gc`.
    fn grad(&self, g: &Grid, gs: f32, gd: &mut [f32], mut gc: Option<&mut [f32]>) {
        let mut v = vec![0f32; g.row];
        self.runs(g, |j0, j1, n| {
            let (d0, d1, m0, m1) = (&g.d[j0..j0 + n], &g.d[j1..j1 + n], &g.m[j0..j0 + n], &g.m[j1..j1 + n]);
            let pairs = d0.iter().zip(d1).zip(m0.iter().zip(m1));
            for (v, ((d0, d1), (m0, m1))) in v.iter_mut().zip(pairs) {
                let (diff, wgt) = (d1 - d0, m0 * m1);
                let raw = diff.abs() * wgt;
                // d|x|/dx = sign(x), 0 at 0; the clamp passes the gradient where raw ≤ 100.
                let sign = (diff > 0.0) as i32 as f32 - (diff < 0.0) as i32 as f32;
                let pass = (raw <= 100.0 || raw.is_nan()) as i32 as f32;
                *v = gs * sign * wgt * pass;
            }
            if let Some((gamma, alpha)) = self.conf {
                let c1 = &g.conf[j1..j1 + n];
                if let Some(gc) = gc.as_deref_mut() {
                    let a = d0
                        .iter()
                        .zip(d1)
                        .zip(m0.iter().zip(m1))
                        .map(|((d0, d1), (m0, m1))| clamp100((d1 - d0).abs() * m0 * m1));
                    for ((gc, a), c1) in gc[j1..j1 + n].iter_mut().zip(a).zip(c1) {
                        *gc += gs * (a * gamma - alpha / c1);
                    }
                }
                v.iter_mut().zip(c1).for_each(|(v, c1)| *v *= c1 * gamma);
            }
            gd[j1..j1 + n].iter_mut().zip(&v).for_each(|(g, v)| *g += v);
            gd[j0..j0 + n].iter_mut().zip(&v).for_each(|(g, v)| *g -= v);
        });
    }
}

impl HostFn for GradLoss {
    /// Per group and scale, its grid (`None` for a zero term).
    type Saved = Vec<Option<Grid>>;

    fn forward(&self, i: &[&[f32]]) -> (Vec<f32>, Self::Saved) {
        let mut total = 0f64;
        let mut saved = Vec::new();
        for &g in &self.groups {
            let mut group = 0f64;
            for s in 0..self.scales {
                let grid = self.grid(s, g, i).filter(|grid| grid.div > 0);
                group += match &grid {
                    Some(grid) => self.sum(grid) / grid.div as f64,
                    None => self.zero(s, g, i[0]) as f64,
                };
                saved.push(grid);
            }
            total += group / self.scales as f64;
        }
        (vec![total as f32], saved)
    }

    fn backward(&self, grids: &Self::Saved, grad: &[f32], need: &[bool]) -> Vec<Option<Vec<f32>>> {
        let [b, s, h, w, c] = self.dims;
        let mut dp = vec![0f32; b * s * h * w * c];
        let mut dc = (need.get(3) == Some(&true)).then(|| vec![0f32; b * s * h * w]);
        for g in grids.iter().flatten() {
            let gs = grad[0] / self.scales as f32 / g.div as f32;
            let mut gd = vec![0f32; g.d.len()];
            let mut gc = dc.as_ref().map(|_| vec![0f32; g.d.len()]);
            self.grad(g, gs, &mut gd, gc.as_deref_mut());
            for (q, &p) in g.px.iter().enumerate() {
                let p = p as usize;
                dp[p * c..p * c + c].iter_mut().zip(&gd[q * c..q * c + c]).for_each(|(d, g)| *d += g);
                if let (Some(dc), Some(gc)) = (dc.as_mut(), gc.as_ref()) {
                    dc[p] += gc[q * c..q * c + c].iter().sum::<f32>();
                }
            }
        }
        let mut out = vec![need[0].then_some(dp), None, None, dc];
        out.truncate(need.len());
        out
    }
}

/// The multi-scale gradient loss of `[B, S, H, W, C]` `pred`/`gt` with `mask` `[B, S, H, W]`,
/// summed over the frame `groups` (each its own mean), as one host op or node where
/// `models::nn::host_fn` runs (Flex, tch on the CPU; f32); `None` elsewhere. With `conf`
/// (`[B, S, H, W]`, γ, α) the `"grad+conf"` term, else `"grad"` (no confidence input at all).
pub fn multi_scale_grad<B: Backend>(
    pred: &Tensor<B, 5>,
    gt: &Tensor<B, 5>,
    mask: &Tensor<B, 4, Bool>,
    conf: Option<(&Tensor<B, 4>, f64, f64)>,
    groups: Vec<(usize, usize)>,
    scales: usize,
) -> Option<Tensor<B, 1>> {
    let f = GradLoss { dims: pred.dims(), groups, scales, conf: conf.map(|(_, g, a)| (g as f32, a as f32)) };
    let [p, g, m] = host_inputs(pred, gt, mask);
    match conf {
        None => host_fn(f, [p, g, m]).ok(),
        Some((c, _, _)) => host_fn(f, [p, g, m, pixels(c.clone())]).ok(),
    }
}

/// `[pred, gt, mask (0/1)]` as the rank-1 inputs of the loss's host functions: pred/gt
/// `[B, S, H, W, C]`, mask `[B, S, H, W]`.
pub(super) fn host_inputs<B: Backend>(
    pred: &Tensor<B, 5>,
    gt: &Tensor<B, 5>,
    mask: &Tensor<B, 4, Bool>,
) -> [Tensor<B, 1>; 3] {
    let flat = |t: Tensor<B, 5>| t.reshape([pred.shape().num_elements()]);
    [flat(pred.clone()), flat(gt.clone()), pixels(mask.clone().float())]
}

/// A per-pixel map `[B, S, H, W]` as a rank-1 input.
pub(super) fn pixels<B: Backend>(t: Tensor<B, 4>) -> Tensor<B, 1> {
    let n = t.shape().num_elements();
    t.reshape([n])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::recon::loss::gradient::{GradKind, multi_scale};
    use burn::tensor::{Distribution, Tolerance};

    /// The build's training backend (host functions on Flex or LibTorch's CPU device).
    type A = models::backend::Train;

    /// Value and the gradients of pred and conf against the composition of burn ops, per group
    /// through `multi_scale`, for C = 1 and 3, with and without confidence, differences large
    /// enough that some pairs clamp at 100, odd sizes (the coarse grids end on a partial step)
    /// and a group whose mask is empty.
    #[test]
    fn equals_the_composition_with_gradients() {
        let dev = Default::default();
        for (c, with_conf) in [(1, None), (3, None), (1, Some((0.7, 0.3))), (3, Some((1.0, 0.2)))] {
            let dims = [2, 3, 9, 11, c];
            let r = |d: Distribution, shape: [usize; 5]| {
                Tensor::<models::backend::Inner, 5>::random(shape, d, &dev).into_data()
            };
            let (p0, g0) = (r(Distribution::Normal(0.0, 40.0), dims), r(Distribution::Normal(0.0, 40.0), dims));
            let conf0 =
                Tensor::<models::backend::Inner, 4>::random([2, 3, 9, 11], Distribution::Uniform(1.0, 3.0), &dev)
                    .into_data();
            // Frame 0 (the first group) has no valid pixel.
            let u = Tensor::<A, 4>::random([2, 3, 9, 11], Distribution::Uniform(0.0, 1.0), &dev);
            let m = Tensor::cat(vec![u.clone().narrow(1, 0, 1) + 10.0, u.narrow(1, 1, 2)], 1).lower_elem(0.7);
            let groups = vec![(0, 1), (1, 2)];
            let run = |host: bool| {
                let p = Tensor::<A, 5>::from_data(p0.clone(), &dev).require_grad();
                let g = Tensor::<A, 5>::from_data(g0.clone(), &dev);
                let cf = Tensor::<A, 4>::from_data(conf0.clone(), &dev).require_grad();
                let y = if host {
                    multi_scale_grad(&p, &g, &m, with_conf.map(|(ga, al)| (&cf, ga, al)), groups.clone(), 4)
                        .expect("the training backend")
                } else {
                    let kind = if with_conf.is_some() { GradKind::GradConf } else { GradKind::Grad };
                    let (ga, al) = with_conf.unwrap_or((1.0, 0.0));
                    let k = |len: usize| 2 * len;
                    let terms = groups.iter().map(|&(s0, len)| {
                        let p = p.clone().narrow(1, s0, len).reshape([k(len), 9, 11, c]);
                        let g = g.clone().narrow(1, s0, len).reshape([k(len), 9, 11, c]);
                        let mm = m.clone().narrow(1, s0, len).reshape([k(len), 9, 11]);
                        let cc = cf.clone().narrow(1, s0, len).reshape([k(len), 9, 11]);
                        multi_scale(kind, p, g, mm, cc, ga, al)
                    });
                    terms.reduce(|a, t| a + t).expect("two groups")
                };
                let gr = (y.clone() * 1.7).sum().backward();
                let dc = cf.grad(&gr).map(|d| d.into_data());
                (y.into_data(), p.grad(&gr).expect("dpred").into_data(), dc)
            };
            let ((y, dp, dc), (ye, dpe, dce)) = (run(true), run(false));
            let tol = Tolerance::rel_abs(1e-5, 1e-6);
            y.assert_approx_eq::<f32>(&ye, tol);
            dp.assert_approx_eq::<f32>(&dpe, tol);
            assert_eq!(dc.is_some(), dce.is_some());
            if let (Some(dc), Some(dce), Some(_)) = (dc, dce, with_conf) {
                dc.assert_approx_eq::<f32>(&dce, tol);
            }
        }
    }
}
