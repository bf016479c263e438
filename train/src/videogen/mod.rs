//! `train videogen`: the multi-view Cosmos DiT trained as the authors' trainer does (data,
//! objective, dropout, loop). The codec, the model spec and generation (which validation runs)
//! are `models::vae::codec` and `models::videogen`.

pub mod config;
pub mod data;
pub mod dropout;
pub mod objective;
pub mod trainer;
pub mod validate;
