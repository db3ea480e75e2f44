//! Parameter counting without batch-norm buffers.

use burn::module::{Module, ModuleVisitor, Param};
use burn::prelude::*;

/// The number of trainable parameters of `module`: burn's [`Module::num_params`] also counts
/// the batch norms' running mean and variance (they are visited like parameters); this
/// skips them, giving the number PyTorch's `sum(p.numel() for p in m.parameters())` gives.
pub fn num_trainable_params<M: Module>(module: &M) -> usize {
    let mut counter = Counter::default();
    module.visit(&mut counter);
    counter.count
}

#[derive(Default)]
struct Counter {
    path: Vec<String>,
    count: usize,
}

impl ModuleVisitor for Counter {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.path.push(name.to_owned());
    }

    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }

    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let buffer = matches!(
            self.path.last().map(String::as_str),
            Some("running_mean" | "running_var")
        );
        if !buffer {
            self.count += param.lazy_shape().num_elements();
        }
    }
}
