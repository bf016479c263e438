//! Gradient checkpointing of the DiT's blocks (`model.gradient_checkpointing`): the same
//! [`Staged`] walk as VGGT's (`crate::nn::staged`), with the time embedding, the adaLN
//! modulation and the text context as shared inputs of every block, gathered over all blocks
//! and sent once through their graph (the time embedder, the view embedding).

use super::dit::{CosmosBlock, Taps};
use crate::nn::staged::{Plain, Staged};
use burn::module::AutodiffModule;
use burn::prelude::*;
use burn::tensor::backend::AutodiffBackend;

/// What every block takes besides its input tokens.
pub struct BlockInputs<'a, B: Backend> {
    pub et: &'a Tensor<B, 3>,
    pub temb: &'a Tensor<B, 3>,
    pub rope: (&'a Tensor<B, 2>, &'a Tensor<B, 2>),
    pub text: &'a Tensor<B, 3>,
    pub heads: usize,
    pub views: usize,
    pub cross_view: bool,
}

impl<B: Backend> BlockInputs<'_, B> {
    fn run(&self, blk: &CosmosBlock<B>, x: Tensor<B, 3>) -> (Tensor<B, 3>, Taps<B>) {
        let (et, temb, text) = (self.et.clone(), self.temb.clone(), self.text);
        blk.forward(x, et, temb, self.rope, text, self.heads, self.views, self.cross_view)
    }
}

/// How the DiT's blocks run: [`Plain`] or [`Staged`].
pub trait DitRunner<B: Backend> {
    /// The tensor the blocks and the head use for a shared input.
    fn share(&mut self, t: Tensor<B, 3>) -> Tensor<B, 3>;
    /// One block; the taps only where they are kept (not when checkpointing: they would hold
    /// two activations per block).
    fn block(&mut self, blk: &CosmosBlock<B>, x: Tensor<B, 3>, a: &BlockInputs<B>) -> (Tensor<B, 3>, Option<Taps<B>>);
}

impl<B: Backend> DitRunner<B> for Plain {
    fn share(&mut self, t: Tensor<B, 3>) -> Tensor<B, 3> {
        t
    }
    fn block(&mut self, blk: &CosmosBlock<B>, x: Tensor<B, 3>, a: &BlockInputs<B>) -> (Tensor<B, 3>, Option<Taps<B>>) {
        let (h, taps) = a.run(blk, x);
        (h, Some(taps))
    }
}

impl<B: AutodiffBackend> DitRunner<B> for Staged<B> {
    fn share(&mut self, t: Tensor<B, 3>) -> Tensor<B, 3> {
        Staged::share(self, t)
    }
    fn block(&mut self, blk: &CosmosBlock<B>, x: Tensor<B, 3>, a: &BlockInputs<B>) -> (Tensor<B, 3>, Option<Taps<B>>) {
        let inner = |t: &Tensor<B, 3>| t.clone().inner();
        let (et, temb, text) = (inner(a.et), inner(a.temb), inner(a.text));
        let (cos, sin) = (a.rope.0.clone().inner(), a.rope.1.clone().inner());
        let (heads, views, cross_view) = (a.heads, a.views, a.cross_view);
        let valid = blk.valid();
        let untracked = |x| {
            let i = BlockInputs { et: &et, temb: &temb, rope: (&cos, &sin), text: &text, heads, views, cross_view };
            i.run(&valid, x).0
        };
        let (b, et, temb, text) = (blk.clone(), a.et.clone(), a.temb.clone(), a.text.clone());
        let (cos, sin) = (a.rope.0.clone(), a.rope.1.clone());
        let recompute = Box::new(move |x| {
            let i = BlockInputs { et: &et, temb: &temb, rope: (&cos, &sin), text: &text, heads, views, cross_view };
            i.run(&b, x).0
        });
        (self.run(x, untracked, recompute), None)
    }
}
