//! Our parameter paths in upstream (`state_dict`) naming, with upstream shapes, read without
//! initialising any parameter (`Param::lazy_shape`): the basis of the key-list test against
//! `vggt-1b-keys.txt` and of exporting weights with upstream names.

use burn::module::{Module, ModuleVisitor, Param};
use burn::prelude::*;

/// Reverse of `import::KEYS` plus the norm renames the PyTorch adapter does on import.
pub fn upstream_name(path: &str, parent_type: &str) -> String {
    let mut p = path.to_string();
    let is_norm = parent_type.contains("LayerNorm");
    if is_norm {
        if let Some(s) = p.strip_suffix(".gamma") {
            p = format!("{s}.weight");
        } else if let Some(s) = p.strip_suffix(".beta") {
            p = format!("{s}.bias");
        }
    }
    p = p.replace("pose_ln_modulation.", "poseLN_modulation.1.");
    for k in ["0", "1", "3"] {
        p = p.replace(&format!("resize_layers.l{k}."), &format!("resize_layers.{k}."));
    }
    for k in ["0", "2"] {
        p = p.replace(&format!("output_conv2_{k}."), &format!("output_conv2.{k}."));
    }
    p.replace("res_conf_unit1.", "resConfUnit1.").replace("res_conf_unit2.", "resConfUnit2.")
}

struct ShapeCollector {
    path: Vec<String>,
    types: Vec<String>,
    out: Vec<(String, Vec<usize>)>,
}

impl<B: Backend> ModuleVisitor<B> for ShapeCollector {
    fn enter_module(&mut self, name: &str, container_type: &str) {
        self.path.push(name.to_string());
        self.types.push(container_type.to_string());
    }
    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
        self.types.pop();
    }
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<B, D>>) {
        // `enter_module(name, container_type)` names the type that holds `name`, so the last
        // entry is the type owning this parameter.
        let parent = self.types.last().cloned().unwrap_or_default();
        let mut shape: Vec<usize> = param.lazy_shape().to_vec();
        // burn stores Linear weights [in, out]; PyTorch [out, in].
        if parent.contains("Linear") && self.path.last().is_some_and(|n| n == "weight") && shape.len() == 2 {
            shape.swap(0, 1);
        }
        self.out.push((upstream_name(&self.path.join("."), &parent), shape));
    }
}

/// (upstream name, upstream shape) of every float parameter, in visiting order.
pub fn upstream_param_shapes<B: Backend, M: Module<B>>(m: &M) -> Vec<(String, Vec<usize>)> {
    let mut c = ShapeCollector { path: vec![], types: vec![], out: vec![] };
    m.visit(&mut c);
    c.out
}
