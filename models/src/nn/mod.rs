//! Building blocks shared by the networks. Field names follow the upstream PyTorch modules
//! (`norm1`, `attn.qkv`, `attn.proj`, `ls1`, `mlp.fc1`, …) so that weights load with tiny remaps.

pub mod attention;
pub mod block;
pub mod fast;
pub mod host_attention;
pub mod host_conv;
pub mod host_conv_grad;
pub mod host_attention_grad;
pub mod host_gelu;
pub mod mlp;
pub mod resize;
pub mod rope2d;

pub use attention::{Attention, AttentionConfig};
pub use block::{Block, BlockConfig, LayerScale};
pub use mlp::{Mlp, MlpConfig};

/// Initialise every lazily initialised parameter of `m` now. burn 0.21 initialises a
/// parameter on its first use, and a clone taken before that initialises its own copy with
/// different random values; call this before cloning a freshly built model.
pub fn materialize<B: burn::prelude::Backend, M: burn::module::Module<B>>(m: &M) {
    struct Touch;
    impl<B: burn::prelude::Backend> burn::module::ModuleVisitor<B> for Touch {
        fn visit_float<const D: usize>(&mut self, p: &burn::module::Param<burn::prelude::Tensor<B, D>>) {
            let _ = p.val();
        }
    }
    m.visit(&mut Touch);
}
