//! The multi-view Cosmos-Predict2 / GE-Sim video DiT (in progress: the input embeddings and the
//! 3-D RoPE tables).

pub mod dit;
pub mod embed;
pub mod import;
pub mod model;
pub mod rope;
