//! `train videogen`: the multi-view Cosmos DiT with condition dropout (the loop lands with its
//! own issue; the config schema, run-folder plumbing and condition dropout are here).

pub mod config;
pub mod dropout;
pub mod objective;
