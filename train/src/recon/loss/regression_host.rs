//! The released `conf_loss` value terms ([`super::regression::released_term`]'s `conf` and
//! `reg`) as one host function (`models::nn::host_fn`) on the CPU backends, one pass over the
//! pixels forward and one backward, where burn's autodiff writes them out as ~25 ops (the
//! distance, two NaN repairs with their clamps as mask fills, the log, per-group narrows and
//! masked means).
//!
//! Per pixel: `reg = fix(‖gt − pred‖)` (`|·|` for C = 1, else `sqrt(max(Σd², 1e-24))`) and
//! `conf_l = fix(reg·conf·γ − α·ln conf)`, `fix` = non-finite → 0, then clamp to ±100. Output
//! `[Σ_groups mean_valid(conf_l), Σ_groups mean_valid(reg)]`, a group with no valid pixel
//! adding `mean(x·0)` (0, NaN kept) as `masked_mean`.

use super::gradient_host::{host_inputs, pixels};
use burn::prelude::*;
use burn::tensor::Bool;
use models::nn::host_fn::{HostFn, host_fn};

#[derive(Debug)]
struct Released {
    dims: [usize; 5],
    groups: Vec<(usize, usize)>,
    gamma: f32,
    alpha: f32,
}

/// Per pixel: the distance, `reg`, and the two pass-through flags of the `fix` clamps.
#[derive(Clone, Debug)]
struct Saved {
    /// `gt − pred` per element, and the confidence per pixel.
    d: Vec<f32>,
    conf: Vec<f32>,
    dist: Vec<f32>,
    reg: Vec<f32>,
    /// `reg` passed its `fix` (finite, ≤ 100) and `conf_l` passed its own.
    pass: Vec<(bool, bool)>,
    /// Per pixel: 1 / (its group's valid count) where valid, else 0 (the mean's weight).
    weight: Vec<f32>,
}

/// Upstream `check_and_fix_inf_nan` with the ±100 clamp, and whether the gradient passes.
fn fix(x: f32) -> (f32, bool) {
    if !x.is_finite() {
        (0.0, false)
    } else if x > 100.0 {
        (100.0, false)
    } else if x < -100.0 {
        (-100.0, false)
    } else {
        (x, true)
    }
}

impl Released {
    /// The pixel ranges `[start, end)` of every `(b, group)`: frames are contiguous per sample.
    fn spans(&self, g: (usize, usize)) -> impl Iterator<Item = std::ops::Range<usize>> + '_ {
        let [b, s, h, w, _] = self.dims;
        (0..b).map(move |bi| (bi * s + g.0) * h * w..(bi * s + g.0 + g.1) * h * w)
    }
}

impl HostFn for Released {
    type Saved = Saved;

    fn forward(&self, i: &[&[f32]]) -> (Vec<f32>, Saved) {
        let (pred, gt, mask, conf) = (i[0], i[1], i[2], i[3]);
        let c = self.dims[4];
        let np = mask.len();
        let d: Vec<f32> = gt.iter().zip(pred).map(|(g, p)| g - p).collect();
        let dist: Vec<f32> = match c {
            1 => d.iter().map(|d| d.abs()).collect(),
            _ => d.chunks_exact(c).map(|e| e.iter().map(|x| x * x).sum::<f32>().max(1e-24).sqrt()).collect(),
        };
        let (mut reg, mut pass, mut cl) = (vec![0f32; np], vec![(false, false); np], vec![0f32; np]);
        for p in 0..np {
            let (r, pr) = fix(dist[p]);
            let (l, pc) = fix(r * conf[p] * self.gamma - conf[p].ln() * self.alpha);
            (reg[p], cl[p], pass[p]) = (r, l, (pr, pc));
        }
        let mut weight = vec![0f32; np];
        let (mut out_c, mut out_r) = (0f64, 0f64);
        for &g in &self.groups {
            let n: usize = self.spans(g).map(|r| mask[r].iter().filter(|&&m| m != 0.0).count()).sum();
            let (mut sc, mut sr) = (0f64, 0f64);
            for r in self.spans(g) {
                for p in r {
                    if n == 0 {
                        (sc, sr) = (sc + (cl[p] * 0.0) as f64, sr + (reg[p] * 0.0) as f64);
                    } else if mask[p] != 0.0 {
                        (sc, sr) = (sc + cl[p] as f64, sr + reg[p] as f64);
                        weight[p] = 1.0 / n as f32;
                    }
                }
            }
            let div = if n == 0 { (self.dims[0] * g.1 * self.dims[2] * self.dims[3]) as f64 } else { n as f64 };
            (out_c, out_r) = (out_c + sc / div, out_r + sr / div);
        }
        (vec![out_c as f32, out_r as f32], Saved { d, conf: conf.to_vec(), dist, reg, pass, weight })
    }

    fn backward(&self, sv: &Saved, grad: &[f32], need: &[bool]) -> Vec<Option<Vec<f32>>> {
        let c = self.dims[4];
        let conf_in = need[3];
        let (gc, gr) = (grad[0], grad[1]);
        let np = sv.reg.len();
        let mut dp = vec![0f32; np * c];
        let mut dc = vec![0f32; if conf_in { np } else { 0 }];
        let conf = &sv.conf;
        for p in 0..np {
            let wgt = sv.weight[p];
            if wgt == 0.0 {
                continue;
            }
            let (pr, pc) = sv.pass[p];
            let k = conf[p];
            // d out / d conf_l = gc·w, d out / d reg = gr·w (+ through conf_l: gc·w·k·γ).
            let dl = if pc { gc * wgt } else { 0.0 };
            if conf_in {
                dc[p] = dl * (sv.reg[p] * self.gamma - self.alpha / k);
            }
            let dreg = if pr { gr * wgt + dl * k * self.gamma } else { 0.0 };
            let e = &sv.d[p * c..p * c + c];
            let de = &mut dp[p * c..p * c + c];
            if c == 1 {
                // dist = |gt − pred|: d dist / d pred = −sign(d), 0 at 0.
                de[0] = -dreg * ((e[0] > 0.0) as i32 - (e[0] < 0.0) as i32) as f32;
            } else if e.iter().map(|x| x * x).sum::<f32>() >= 1e-24 {
                // dist = sqrt(Σd²): d dist / d pred_k = −d_k / dist (0 below the 1e-24 floor).
                de.iter_mut().zip(e).for_each(|(g, x)| *g = -dreg * x / sv.dist[p]);
            }
        }
        vec![need[0].then_some(dp), None, None, conf_in.then_some(dc)]
    }
}

/// `(Σ_groups masked mean of conf_l, Σ_groups masked mean of reg)` of the released term on the
/// host where `models::nn::host_fn` runs (Flex, tch on the CPU; f32); `None` elsewhere.
/// Deviation (docs/deviations.md): a pixel whose distance or `conf_l` is not finite gets
/// gradient 0 (upstream's and burn's composition can give it NaN: for a non-finite prediction,
/// the repair's zero times the distance's NaN derivative).
pub fn released_values<B: Backend>(
    pred: &Tensor<B, 5>,
    gt: &Tensor<B, 5>,
    mask: &Tensor<B, 4, Bool>,
    conf: &Tensor<B, 4>,
    groups: Vec<(usize, usize)>,
    gamma: f64,
    alpha: f64,
) -> Option<(Tensor<B, 1>, Tensor<B, 1>)> {
    let f = Released { dims: pred.dims(), groups, gamma: gamma as f32, alpha: alpha as f32 };
    let [p, g, m] = host_inputs(pred, gt, mask);
    let out = host_fn(f, [p, g, m, pixels(conf.clone())]).ok()?;
    Some((out.clone().narrow(0, 0, 1), out.narrow(0, 1, 1)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::recon::loss::regression::released_values_ops;
    use burn::tensor::{Distribution, Tolerance};

    /// The build's training backend (host functions on Flex or LibTorch's CPU device).
    type A = models::backend::Train;

    /// Both values and the gradients of pred and conf against the composition of burn ops, for
    /// C = 1 and 3, distances past the ±100 clamp, confidences whose `conf_l` passes it, a zero
    /// distance (the norm's floor) and a group with no valid pixel.
    #[test]
    fn equals_the_composition_with_gradients() {
        let dev = Default::default();
        for c in [1, 3] {
            let dims = [2, 3, 5, 6, c];
            let r = |d: Distribution| Tensor::<models::backend::Inner, 5>::random(dims, d, &dev).into_data();
            let p0 = r(Distribution::Normal(0.0, 60.0));
            // Pixels 30 and 31 (sample 0, frame 1) are valid; 30's ground truth equals its
            // prediction (distance 0), 31's is 1e-13 away (under the norm's 1e-24 floor for
            // C = 3); frame 0 (the first group) has no valid pixel.
            let mut g0 = r(Distribution::Normal(0.0, 60.0)).into_vec::<f32>().expect("f32");
            let mut pv = p0.into_vec::<f32>().expect("f32");
            g0[30 * c..31 * c].copy_from_slice(&pv[30 * c..31 * c]);
            pv[31 * c..32 * c].fill(0.0);
            g0[31 * c..32 * c].fill(1e-13);
            let (p0, g0) = (burn::tensor::TensorData::new(pv, dims), burn::tensor::TensorData::new(g0, dims));
            let conf0 =
                Tensor::<models::backend::Inner, 4>::random([2, 3, 5, 6], Distribution::Uniform(0.5, 4.0), &dev)
                    .into_data();
            let u = Tensor::<models::backend::Inner, 4>::random([2, 3, 5, 6], Distribution::Uniform(0.0, 1.0), &dev);
            let m: Vec<bool> = u
                .into_data()
                .iter::<f32>()
                .enumerate()
                .map(|(i, u)| i == 30 || i == 31 || (i % 90 >= 30 && u < 0.8))
                .collect();
            let mask = Tensor::<A, 4, Bool>::from_data(burn::tensor::TensorData::new(m, [2, 3, 5, 6]), &dev);
            let run = |host: bool| {
                let p = Tensor::<A, 5>::from_data(p0.clone(), &dev).require_grad();
                let g = Tensor::<A, 5>::from_data(g0.clone(), &dev);
                let cf = Tensor::<A, 4>::from_data(conf0.clone(), &dev).require_grad();
                let groups = vec![(0, 1), (1, 2)];
                let (vc, vr) = if host {
                    released_values(&p, &g, &mask, &cf, groups, 0.9, 0.2).expect("the training backend")
                } else {
                    released_values_ops(p.clone(), g, mask.clone(), cf.clone(), groups, 0.9, 0.2)
                };
                let gr = (vc.clone() * 1.3 + vr.clone() * 0.7).sum().backward();
                let v = Tensor::cat(vec![vc, vr], 0).into_data();
                (v, p.grad(&gr).expect("dpred").into_data(), cf.grad(&gr).expect("dconf").into_data())
            };
            let ((v, dp, dc), (ve, dpe, dce)) = (run(true), run(false));
            let tol = Tolerance::rel_abs(1e-5, 1e-6);
            v.assert_approx_eq::<f32>(&ve, tol);
            dp.assert_approx_eq::<f32>(&dpe, tol);
            dc.assert_approx_eq::<f32>(&dce, tol);
        }
    }
}
