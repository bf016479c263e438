//! Building blocks shared by the networks. Field names follow the upstream PyTorch modules
//! (`norm1`, `attn.qkv`, `attn.proj`, `ls1`, `mlp.fc1`, …) so that weights load with tiny remaps.

pub mod attention;
pub mod block;
pub mod fast;
pub mod host;
pub mod mlp;
pub mod resize;
pub mod rope2d;
#[cfg(feature = "tch")]
mod tch_sdpa;

pub use attention::{Attention, AttentionConfig};
pub use block::{Block, BlockConfig, LayerScale};
pub use mlp::{Mlp, MlpConfig};

/// `t` in the float dtype `dtype` (a no-op when it already is): constants built inside a
/// forward (normalisation, position tables, resize weights) follow the activations, so a bf16
/// copy of a model runs while the default dtype stays f32 (mixed-precision training).
pub fn cast_like<B: burn::prelude::Backend, const D: usize>(
    t: burn::prelude::Tensor<B, D>,
    dtype: burn::tensor::DType,
) -> burn::prelude::Tensor<B, D> {
    use burn::tensor::{DType, FloatDType};
    let f = match dtype {
        DType::F64 => FloatDType::F64,
        DType::F16 => FloatDType::F16,
        DType::BF16 => FloatDType::BF16,
        _ => FloatDType::F32,
    };
    if t.dtype() == dtype { t } else { t.cast(f) }
}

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
