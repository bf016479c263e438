//! Exponential moving average of a module's weights (diffusion practice: sample from the EMA,
//! not from the last iterate). Parameters are matched by their module path, so the average
//! can live on the inner (non-autodiff) backend beside the trained module.

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::prelude::*;
use std::collections::HashMap;

/// The decay used at update `t` (from 0): min(decay, (1 + t)/(10 + t)), so early averages are
/// not dominated by the random initialisation.
pub fn decay_at(decay: f64, t: u64) -> f64 {
    decay.min((1.0 + t as f64) / (10.0 + t as f64))
}

struct Collect<B: Backend> {
    stack: Vec<String>,
    out: HashMap<String, Tensor<B, 1>>,
}

impl<B: Backend> ModuleVisitor<B> for Collect<B> {
    fn enter_module(&mut self, name: &str, _ty: &str) {
        self.stack.push(name.to_string());
    }
    fn exit_module(&mut self, _name: &str, _ty: &str) {
        self.stack.pop();
    }
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<B, D>>) {
        let t = param.val();
        let n = t.dims().iter().product::<usize>();
        self.out.insert(self.stack.join("."), t.reshape([n]));
    }
}

struct Blend<B: Backend> {
    stack: Vec<String>,
    from: HashMap<String, Tensor<B, 1>>,
    decay: f64,
    missing: Vec<String>,
}

impl<B: Backend> ModuleMapper<B> for Blend<B> {
    fn enter_module(&mut self, name: &str, _ty: &str) {
        self.stack.push(name.to_string());
    }
    fn exit_module(&mut self, _name: &str, _ty: &str) {
        self.stack.pop();
    }
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<B, D>>) -> Param<Tensor<B, D>> {
        let path = self.stack.join(".");
        let Some(new) = self.from.remove(&path) else {
            self.missing.push(path);
            return param;
        };
        let d = self.decay;
        param.map(|avg| {
            let dims = avg.dims();
            (avg * d + new.reshape(dims) * (1.0 - d)).detach()
        })
    }
}

/// `avg ← d·avg + (1 − d)·model`, parameter by parameter (paths must match).
///
/// # Panics
/// When the two modules do not have the same parameter paths (a programming error).
pub fn update<B: Backend, M: Module<B>>(avg: M, model: &M, decay: f64) -> M {
    let mut c = Collect { stack: vec![], out: HashMap::new() };
    model.visit(&mut c);
    let mut b = Blend { stack: vec![], from: c.out, decay, missing: vec![] };
    let out = avg.map(&mut b);
    assert!(
        b.missing.is_empty() && b.from.is_empty(),
        "EMA and model differ: {:?} / {:?}",
        b.missing,
        b.from.keys().collect::<Vec<_>>()
    );
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    // The build's CPU backend (Flex by default, LibTorch in a tch build).
    use burn::nn::{Linear, LinearConfig};
    use models::backend::Inner as Flex;

    #[test]
    fn the_average_moves_by_one_minus_decay_towards_the_model() {
        let dev = Default::default();
        let a: Linear<Flex> = LinearConfig::new(3, 2).init(&dev);
        let b: Linear<Flex> = LinearConfig::new(3, 2).init(&dev);
        let (wa, wb) = (a.weight.val(), b.weight.val());
        let avg = update(a, &b, 0.9);
        let want = wa * 0.9 + wb * 0.1;
        let err = (avg.weight.val() - want).abs().max().into_scalar();
        assert!(err < 1e-7, "{err}");
        assert!((decay_at(0.999, 0) - 0.1).abs() < 1e-12 && decay_at(0.999, 1_000_000) == 0.999);
    }
}
