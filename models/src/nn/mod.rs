//! Building blocks shared by the networks. Field names follow the upstream PyTorch modules
//! (`norm1`, `attn.qkv`, `attn.proj`, `ls1`, `mlp.fc1`, …) so that weights load with tiny remaps.

pub mod attention;
pub mod block;
pub mod fast;
pub mod host_attention;
pub mod host_conv;
pub mod host_attention_grad;
pub mod host_gelu;
pub mod mlp;
pub mod resize;
pub mod rope2d;

pub use attention::{Attention, AttentionConfig};
pub use block::{Block, BlockConfig, LayerScale};
pub use mlp::{Mlp, MlpConfig};
