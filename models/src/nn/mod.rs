//! Building blocks shared by the networks. Field names follow the upstream PyTorch modules
//! (`norm1`, `attn.qkv`, `attn.proj`, `ls1`, `mlp.fc1`, …) so that weights load with tiny remaps.

pub mod attention;
pub mod block;
pub mod fast;
pub mod host;
pub mod host_fn;
pub mod mlp;
pub mod resize;
pub mod rope2d;
pub mod staged;
#[cfg(feature = "tch")]
pub(crate) mod tch;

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

/// Serialises [`init_seeded`]: burn's CPU backends keep one process-wide random generator
/// (`Backend::seed` replaces it, every random op draws from it), so two models built at once in
/// one process (parallel tests, two trainings) would interleave their draws.
static SEEDED: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Seed the backend with `seed`, build a model with `init` and draw every lazily initialised
/// parameter at once, while no other `init_seeded` runs: the same seed gives the same weights
/// whatever else the process does, provided its other random draws go through here too.
pub fn init_seeded<B: burn::prelude::Backend, M: burn::module::Module<B>>(
    device: &B::Device,
    seed: u64,
    init: impl FnOnce() -> M,
) -> M {
    let _guard = SEEDED.lock().unwrap_or_else(|e| e.into_inner());
    B::seed(device, seed);
    let m = init();
    materialize(&m);
    m
}
