//! The multi-view Cosmos-Predict2 / GE-Sim video DiT (in progress: the 3-D RoPE tables).

pub mod rope;
