//! Gradient checkpointing per transformer block, as upstream VGGT trains (`torch.utils.checkpoint`
//! on every frame and global block) and as the video DiT's 28 blocks need at the paper's sizes:
//! the blocks run untracked and keep only their inputs; each block's output is a fresh leaf that
//! the rest of the network uses. After `loss.backward()`, [`Staged::backward`] walks the blocks
//! from the last to the first: it runs each block again with autodiff on its kept input,
//! back-propagates the gradient its output leaf received, and sends the input's gradient on into
//! whatever produced that input (an earlier leaf, a reshape, the embedding), every pass a
//! top-level `backward()` whose gradients are added into the loss's. Peak memory is then every
//! block's input plus one block's activations, for one more forward per block.
//!
//! Inputs every block shares (the DiT's time embedding and modulation, its text context) go in
//! through [`Staged::share`]: the blocks and the head see one leaf holding the value, its
//! gradient is gathered over all passes, and one last pass sends it through the graph that made
//! it (a graph is consumed by its first backward, so it cannot be walked once per block).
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
type Inner<B> = <B as AutodiffBackend>::InnerBackend;

/// How the VGGT blocks of a forward run: [`Plain`] (the ordinary graph) or [`Staged`].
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

/// The block's forward with autodiff, from its input (it holds the module and every other input).
pub type Recompute<B> = Box<dyn Fn(Tensor<B, 3>) -> Tensor<B, 3>>;

/// One block run untracked: how to run it again, its input as it was given (tracked when
/// something before it trains) and the output leaf handed on.
struct Step<B: AutodiffBackend> {
    recompute: Recompute<B>,
    input: Tensor<B, 3>,
    output: Tensor<B, 3>,
}

/// The blocks of one forward, for [`Staged::backward`].
pub struct Staged<B: AutodiffBackend> {
    steps: Vec<Step<B>>,
    /// (the value as computed, the leaf the blocks use) of every shared input.
    shared: Vec<(Tensor<B, 3>, Tensor<B, 3>)>,
}

impl<B: AutodiffBackend> Default for Staged<B> {
    fn default() -> Self {
        Self { steps: vec![], shared: vec![] }
    }
}

impl<B: AutodiffBackend> Runner<B> for Staged<B> {
    fn block(&mut self, blk: &Block<B>, x: Tensor<B, 3>, rope: Option<&Rope<B>>) -> Tensor<B, 3> {
        let inner_rope = rope.map(|(c, s)| (c.clone().inner(), s.clone().inner()));
        let valid = blk.valid();
        let (b, r) = (blk.clone(), rope.cloned());
        self.run(x, |x| valid.forward_rope(x, inner_rope.as_ref()), Box::new(move |x| b.forward_rope(x, r.as_ref())))
    }
}

impl<B: AutodiffBackend> Staged<B> {
    /// The leaf that stands for `t` in every block (see the module docs).
    pub fn share(&mut self, t: Tensor<B, 3>) -> Tensor<B, 3> {
        let leaf = Tensor::<B, 3>::from_inner(t.clone().inner()).require_grad();
        self.shared.push((t, leaf.clone()));
        leaf
    }

    /// Run one block: `untracked` computes its output without autodiff, `recompute` is the same
    /// forward with autodiff for the backward; returns the output leaf.
    pub fn run(
        &mut self,
        x: Tensor<B, 3>,
        untracked: impl FnOnce(Tensor<Inner<B>, 3>) -> Tensor<Inner<B>, 3>,
        recompute: Recompute<B>,
    ) -> Tensor<B, 3> {
        // Every kept input must be tracked for its gradient to go on (burn cannot tell a tracked
        // non-leaf from an untracked tensor): inputs after the first come from output leaves; the
        // first gets a zero leaf added (exact) in case nothing before it trains.
        let input = if self.steps.is_empty() {
            let dev = x.device();
            x + zero_leaf::<B, 3>(&dev)
        } else {
            x
        };
        let output = Tensor::from_inner(untracked(input.clone().inner())).require_grad();
        self.steps.push(Step { recompute, input, output: output.clone() });
        output
    }

    /// Complete `grads` (from the loss's `backward()`) with the gradients of every recorded
    /// block, of the shared inputs' graphs and of everything before the first block, for the
    /// parameters of `model` (the module the forward ran; its parameters are where the passes'
    /// gradients are looked for).
    pub fn backward<M: Module<B>>(self, model: &M, grads: &mut B::Gradients) {
        let Staged { mut steps, shared } = self;
        // The first block's input gradient, when it must go through its graph together with the
        // shared inputs' (the two may share nodes, and each graph can be walked once).
        let mut first = None;
        while let Some(st) = steps.pop() {
            let Some(g) = st.output.grad_remove(grads) else { continue };
            // The block again, with autodiff, from a fresh leaf holding its input.
            let x = Tensor::<B, 3>::from_inner(st.input.clone().inner()).require_grad();
            let pass = ((st.recompute)(x.clone()) * Tensor::from_inner(g)).sum().backward();
            // Looked up over the whole model: with a cast copy (bf16) the block's parameters are
            // not leaves and the gradients land on the masters.
            add_params(model, &pass, grads);
            for (_, leaf) in &shared {
                if let Some(g) = leaf.grad(&pass) {
                    add(leaf, g, grads);
                }
            }
            let Some(gx) = x.grad(&pass) else { continue };
            if steps.is_empty() && !shared.is_empty() {
                first = Some((st.input, gx));
                continue;
            }
            // Into what produced the input: an earlier output leaf (possibly through reshapes)
            // or the embedding's graph.
            let pass = (st.input * Tensor::from_inner(gx)).sum().backward();
            for earlier in &steps {
                if let Some(g) = earlier.output.grad(&pass) {
                    add(&earlier.output, g, grads);
                }
            }
            add_params(model, &pass, grads);
        }
        if shared.is_empty() {
            return;
        }
        // One pass through the graphs of the shared inputs (and the first block's input): the
        // zero leaf keeps the sum tracked when none of them is (a constant text context).
        let dev = shared[0].0.device();
        let mut total = zero_leaf::<B, 1>(&dev).sum();
        for (value, leaf) in shared {
            if let Some(g) = leaf.grad_remove(grads) {
                total = total + (value * Tensor::from_inner(g)).sum();
            }
        }
        if let Some((input, gx)) = first {
            total = total + (input * Tensor::from_inner(gx)).sum();
        }
        add_params(model, &total.backward(), grads);
    }
}

/// A tracked zero of shape `[1; D]`.
fn zero_leaf<B: AutodiffBackend, const D: usize>(dev: &B::Device) -> Tensor<B, D> {
    Tensor::<B, D>::zeros([1; D], dev).require_grad()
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
