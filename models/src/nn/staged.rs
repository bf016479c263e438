//! Gradient checkpointing per transformer block, as upstream VGGT trains (`torch.utils.checkpoint`
//! on every frame and global block): the blocks run untracked and keep only their inputs; each
//! block's output is a fresh leaf that the rest of the network uses. After `loss.backward()`,
//! [`Staged::backward`] walks the blocks from the last to the first: it runs each block again
//! with autodiff on its kept input, back-propagates the gradient its output leaf received, and
//! sends the input's gradient on into whatever produced that input (an earlier leaf, a reshape,
//! the embedding), every pass a top-level `backward()` whose gradients are added into the
//! loss's. Peak memory is then every block's input plus one block's activations, for one more
//! forward per block.
//!
//! Why not a custom backward op that recomputes inside the loss's backward: burn 0.21's
//! `backward()` ends by locking every autodiff graph (`GraphMutexClient::cleanup_orphaned_
//! entries`), the running one included, so a backward inside a backward never returns (tried).
//! burn's own `BalancedCheckpointing` recomputes memory-bound ops backend-wide and would bypass
//! the fused `Autodiff<Flex>` kernels. This works on every autodiff backend.

use super::Block;
use burn::module::{AutodiffModule, Module, ModuleVisitor, Param};
use burn::prelude::*;
use burn::tensor::backend::AutodiffBackend;

type Rope<B> = (Tensor<B, 4>, Tensor<B, 4>);

/// How the blocks of a forward run: [`Plain`] (the ordinary graph) or [`Staged`].
pub trait Runner<B: Backend> {
    fn block(&mut self, blk: &Block<B>, x: Tensor<B, 3>, rope: Option<&Rope<B>>) -> Tensor<B, 3>;
}

/// Every block in the ordinary autodiff graph (or without autodiff).
pub struct Plain;

impl<B: Backend> Runner<B> for Plain {
    fn block(&mut self, blk: &Block<B>, x: Tensor<B, 3>, rope: Option<&Rope<B>>) -> Tensor<B, 3> {
        blk.forward_rope(x, rope)
    }
}

/// One block run untracked: the module (its parameter leaves), the tables, the input as it was
/// given (tracked when something before it trains) and the output leaf handed on.
struct Step<B: AutodiffBackend> {
    block: Block<B>,
    rope: Option<Rope<B>>,
    input: Tensor<B, 3>,
    output: Tensor<B, 3>,
}

/// The blocks of one forward, for [`Staged::backward`].
pub struct Staged<B: AutodiffBackend> {
    steps: Vec<Step<B>>,
}

impl<B: AutodiffBackend> Default for Staged<B> {
    fn default() -> Self {
        Self { steps: vec![] }
    }
}

impl<B: AutodiffBackend> Runner<B> for Staged<B> {
    fn block(&mut self, blk: &Block<B>, x: Tensor<B, 3>, rope: Option<&Rope<B>>) -> Tensor<B, 3> {
        // Every kept input must be tracked for its gradient to go on (burn cannot tell a tracked
        // non-leaf from an untracked tensor): inputs after the first come from output leaves; the
        // first gets a zero leaf added (exact) in case nothing before it trains.
        let x = if self.steps.is_empty() {
            let zero = Tensor::<B, 3>::zeros([1, 1, 1], &x.device()).require_grad();
            x + zero
        } else {
            x
        };
        let inner_rope = rope.map(|(c, s)| (c.clone().inner(), s.clone().inner()));
        let y = blk.valid().forward_rope(x.clone().inner(), inner_rope.as_ref());
        let output = Tensor::from_inner(y).require_grad();
        self.steps.push(Step { block: blk.clone(), rope: rope.cloned(), input: x, output: output.clone() });
        output
    }
}

impl<B: AutodiffBackend> Staged<B> {
    /// Complete `grads` (from the loss's `backward()`) with the gradients of every recorded
    /// block and of everything before the first block, for the parameters of `model` (the
    /// module the forward ran; its parameters are where the passes' gradients are looked for).
    pub fn backward<M: Module<B>>(self, model: &M, grads: &mut B::Gradients) {
        let mut steps = self.steps;
        while let Some(st) = steps.pop() {
            let Some(g) = st.output.grad_remove(grads) else { continue };
            // The block again, with autodiff, from a fresh leaf holding its input.
            let x = Tensor::<B, 3>::from_inner(st.input.clone().inner()).require_grad();
            let y = st.block.forward_rope(x.clone(), st.rope.as_ref());
            let pass = (y * Tensor::from_inner(g)).sum().backward();
            // Looked up over the whole model: with a cast copy (bf16) the block's parameters are
            // not leaves and the gradients land on the masters.
            add_params(model, &pass, grads);
            // Into what produced the input: an earlier output leaf (possibly through reshapes)
            // or the embedding's graph.
            let Some(gx) = x.grad(&pass) else { continue };
            let pass = (st.input * Tensor::from_inner(gx)).sum().backward();
            for earlier in &steps {
                if let Some(g) = earlier.output.grad(&pass) {
                    add(&earlier.output, g, grads);
                }
            }
            add_params(model, &pass, grads);
        }
    }
}

/// `grads[t] += g`.
fn add<B: AutodiffBackend, const D: usize>(t: &Tensor<B, D>, g: Tensor<B::InnerBackend, D>, grads: &mut B::Gradients) {
    let sum = match t.grad_remove(grads) {
        Some(old) => old + g,
        None => g,
    };
    t.grad_replace(grads, sum);
}

/// Add the gradient `pass` holds for each parameter of `m` into `grads`.
fn add_params<B: AutodiffBackend, M: Module<B>>(m: &M, pass: &B::Gradients, grads: &mut B::Gradients) {
    struct Move<'a, B: AutodiffBackend> {
        pass: &'a B::Gradients,
        grads: &'a mut B::Gradients,
    }
    impl<B: AutodiffBackend> ModuleVisitor<B> for Move<'_, B> {
        fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<B, D>>) {
            let t = p.val();
            if let Some(g) = t.grad(self.pass) {
                add(&t, g, self.grads);
            }
        }
    }
    m.visit(&mut Move { pass, grads });
}
