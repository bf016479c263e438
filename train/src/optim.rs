//! AdamW with PyTorch's exact update, parameter groups by name prefix, global-norm clipping and
//! a cosine schedule — written here rather than taken from `burn::optim` because burn 0.21
//! differs from `torch.optim.AdamW` in ways that silently change results
//! (`shared/specs/burn-backends.md` §3.6–3.7): ε 1e-5 and weight decay 1e-4 by default, clipping
//! per tensor instead of over all parameters, no parameter groups, cosine annealing that
//! restarts after `num_iters`, and composed schedulers that multiply. State is keyed by the
//! parameter's path (`aggregator.frame_blocks.0.attn.qkv.weight`), so a checkpoint reloads into
//! any freshly built model, and is saved as safetensors.
//!
//! Update (torch.optim.AdamW, `amsgrad=False`), per parameter with gradient g at step t:
//! `p ← p·(1 − lr·wd)`, `m ← β₁m + (1−β₁)g`, `v ← β₂v + (1−β₂)g²`,
//! `p ← p − (lr/(1−β₁ᵗ))·m / (√v/√(1−β₂ᵗ) + ε)`.

use burn::module::{AutodiffModule, ModuleMapper, ModuleVisitor, Param, ParamId};
use burn::optim::GradientsParams;
use burn::prelude::*;
use burn::tensor::backend::AutodiffBackend;
use models::nn::host::AdamStep;
use std::collections::BTreeMap;

/// One parameter group: parameters whose path starts with `prefix` (empty = every parameter
/// not claimed by an earlier group) are scheduled from base LR `lr`; `frozen` ones are not
/// updated at all (no weight decay either).
#[derive(Clone, Debug, PartialEq)]
pub struct Group {
    pub prefix: String,
    pub lr: f64,
    pub frozen: bool,
}

#[derive(Clone, Debug, PartialEq)]
pub struct AdamWConfig {
    pub betas: [f64; 2],
    pub eps: f64,
    pub weight_decay: f64,
    /// Global L2 norm over all gradients (`torch.nn.utils.clip_grad_norm_`); 0 = off.
    pub clip_grad_norm: f64,
    pub groups: Vec<Group>,
}

/// Moments of one parameter, flattened.
pub struct Moments<B: Backend> {
    pub m: Tensor<B, 1>,
    pub v: Tensor<B, 1>,
}

pub struct AdamW<B: AutodiffBackend> {
    pub cfg: AdamWConfig,
    /// Optimizer steps taken (t of the bias correction).
    pub step: u64,
    pub state: BTreeMap<String, Moments<B::InnerBackend>>,
}

/// Paths of every float parameter, in visiting order, with their ids.
struct Paths {
    stack: Vec<String>,
    out: Vec<(String, ParamId)>,
}

impl<B: Backend> ModuleVisitor<B> for Paths {
    fn enter_module(&mut self, name: &str, _ty: &str) {
        self.stack.push(name.to_string());
    }
    fn exit_module(&mut self, _name: &str, _ty: &str) {
        self.stack.pop();
    }
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<B, D>>) {
        self.out.push((self.stack.join("."), param.id));
    }
}

/// `(path, id)` of every float parameter of `m`.
pub fn param_paths<B: Backend, M: Module<B>>(m: &M) -> Vec<(String, ParamId)> {
    let mut p = Paths { stack: vec![], out: vec![] };
    m.visit(&mut p);
    p.out
}

struct SqNorm<'a, B: AutodiffBackend> {
    grads: &'a GradientsParams,
    total: Option<Tensor<B::InnerBackend, 1>>,
}

impl<B: AutodiffBackend> ModuleVisitor<B> for SqNorm<'_, B> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<B, D>>) {
        if let Some(g) = self.grads.get::<B::InnerBackend, D>(param.id) {
            let s = g.powf_scalar(2.0).sum();
            self.total = Some(match self.total.take() {
                None => s,
                Some(t) => t + s,
            });
        }
    }
}

/// Global L2 norm of the gradients of `m`'s parameters (host value).
pub fn grad_norm<B: AutodiffBackend, M: AutodiffModule<B>>(m: &M, grads: &GradientsParams) -> f64 {
    let mut v = SqNorm::<B> { grads, total: None };
    m.visit(&mut v);
    v.total.map_or(0.0, |t| t.into_scalar().elem::<f64>().sqrt())
}

struct Update<'a, B: AutodiffBackend> {
    opt: &'a mut AdamW<B>,
    grads: &'a mut GradientsParams,
    sched: &'a Schedule,
    clip_scale: f64,
    stack: Vec<String>,
}

impl<B: AutodiffBackend> ModuleMapper<B> for Update<'_, B> {
    fn enter_module(&mut self, name: &str, _ty: &str) {
        self.stack.push(name.to_string());
    }
    fn exit_module(&mut self, _name: &str, _ty: &str) {
        self.stack.pop();
    }
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<B, D>>) -> Param<Tensor<B, D>> {
        let path = self.stack.join(".");
        let Some(g) = self.grads.remove::<B::InnerBackend, D>(param.id) else { return param };
        let cfg = &self.opt.cfg;
        let Some(group) = cfg.groups.iter().find(|gr| gr.prefix.is_empty() || path.starts_with(&gr.prefix)) else {
            return param;
        };
        if group.frozen {
            return param;
        }
        let lr = self.sched.lr(group.lr, self.opt.step - 1);
        let k = AdamStep::new(self.opt.step as i32, lr, cfg.betas, cfg.eps, cfg.weight_decay, self.clip_scale);
        let n = g.shape().num_elements();
        let g = g.reshape([n]);
        let dev = g.device();
        let st = self
            .opt
            .state
            .remove(&path)
            .unwrap_or_else(|| Moments { m: Tensor::zeros([n], &dev), v: Tensor::zeros([n], &dev) });
        let mut moments = None;
        let param = param.map(|p| {
            // One pass on the host kernel where it applies (f32 on Flex or tch's CPU), else the
            // same f32 operations as tensor ops.
            let (new, m, v) = models::nn::host::adamw(p.inner(), g, st.m, st.v, &k)
                .unwrap_or_else(|(p, g, m, v)| adamw_ops(p, g, m, v, &k));
            moments = Some(Moments { m, v });
            Tensor::from_inner(new).require_grad()
        });
        self.opt.state.insert(path, moments.expect("Param::map ran its closure"));
        param
    }
}

/// `(p', m', v')` of one AdamW step as tensor ops (`k`'s constants; `g` and the moments `[n]`).
fn adamw_ops<B: Backend, const D: usize>(
    p: Tensor<B, D>,
    g: Tensor<B, 1>,
    m: Tensor<B, 1>,
    v: Tensor<B, 1>,
    k: &AdamStep,
) -> (Tensor<B, D>, Tensor<B, 1>, Tensor<B, 1>) {
    let g = g * k.clip;
    let m = m * k.b1 + g.clone() * k.one_b1;
    let v = v * k.b2 + g.clone() * g * k.one_b2;
    let denom = v.clone().sqrt() / k.sqrt_bc2 + k.eps;
    let delta = (m.clone() / denom) * k.lr_bc1;
    let dims = p.dims();
    (p * k.decay - delta.reshape(dims), m, v)
}

impl<B: AutodiffBackend> AdamW<B> {
    pub fn new(cfg: AdamWConfig) -> Self {
        AdamW { cfg, step: 0, state: BTreeMap::new() }
    }

    /// One optimizer step, each group at its scheduled LR. Returns the global gradient norm
    /// before clipping.
    pub fn step<M: AutodiffModule<B>>(&mut self, sched: &Schedule, model: M, mut grads: GradientsParams) -> (M, f64) {
        let norm = grad_norm::<B, M>(&model, &grads);
        let c = self.cfg.clip_grad_norm;
        // torch: clip_coef = max_norm / (total_norm + 1e-6), applied when < 1.
        let clip_scale = if c > 0.0 { (c / (norm + 1e-6)).min(1.0) } else { 1.0 };
        self.step += 1;
        let mut u = Update { opt: self, grads: &mut grads, sched, clip_scale, stack: vec![] };
        let model = model.map(&mut u);
        (model, norm)
    }
}

/// Cosine annealing of every group from its base LR to `min_lr` over `total` optimizer steps
/// (PyTorch `CosineAnnealingLR` in closed form, `eta_min` shared by the groups, never
/// restarting), after an optional linear warm-up of `warmup` steps (`base·(t+1)/warmup`).
#[derive(Clone, Debug, PartialEq)]
pub struct Schedule {
    pub total: u64,
    pub warmup: u64,
    pub min_lr: f64,
}

impl Schedule {
    /// LR of a group with base `base` at optimizer step `t` (from 0).
    pub fn lr(&self, base: f64, t: u64) -> f64 {
        if self.warmup > 0 && t < self.warmup {
            return base * (t + 1) as f64 / self.warmup as f64;
        }
        let span = self.total.saturating_sub(self.warmup).max(1) as f64;
        let x = ((t - self.warmup) as f64).min(span);
        self.min_lr + (base - self.min_lr) * 0.5 * (1.0 + (std::f64::consts::PI * x / span).cos())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::{Distribution, TensorData};
    use models::backend::Train;

    type Inner = <Train as AutodiffBackend>::InnerBackend;

    /// The one-pass host update (the default backend's f32 tensors take it) gives the same
    /// parameter and moments as the op chain, below and above the size at which the kernel goes
    /// parallel: bit for bit on Flex, within rounding on tch (libtorch's vectorised division by
    /// a scalar).
    #[test]
    fn the_host_update_equals_the_op_chain() {
        let dev = Default::default();
        let k = AdamStep::new(4, 3e-4, [0.9, 0.95], 1e-8, 0.05, 0.8);
        for n in [7, 70_001] {
            let r = |lo: f64| Tensor::<Inner, 1>::random([n], Distribution::Uniform(lo, 1.0), &dev);
            let (p, g, m, v) = (r(-1.0).reshape([1, n]), r(-1.0), r(-1.0), r(0.0));
            let (pk, mk, vk) = models::nn::host::adamw(p.clone(), g.clone(), m.clone(), v.clone(), &k)
                .unwrap_or_else(|_| panic!("f32 tensors of the default backend take the host update"));
            let (po, mo, vo) = adamw_ops(p, g, m, v, &k);
            let d = |t: Tensor<Inner, 1>| -> TensorData { t.into_data() };
            assert_eq!(pk.dims(), [1, n]);
            let pairs = [(d(pk.reshape([n])), d(po.reshape([n]))), (d(mk), d(mo)), (d(vk), d(vo))];
            for (name, (got, want)) in ["p'", "m'", "v'"].into_iter().zip(pairs) {
                if models::nn::host::is_flex::<Inner>() {
                    assert_eq!(got, want, "{name} ({n})");
                } else {
                    got.assert_approx_eq::<f32>(&want, burn::tensor::Tolerance::rel_abs(1e-6, 1e-7));
                }
            }
        }
    }
}
