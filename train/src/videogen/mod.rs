//! `train videogen`: the multi-view Cosmos DiT trained as the authors' trainer does (data,
//! codec, objective, dropout, loop) and the long-episode generation `infer videogen` runs.

pub mod codec;
pub mod config;
pub mod data;
pub mod dropout;
pub mod generate;
pub mod load;
pub mod objective;
pub mod trainer;
