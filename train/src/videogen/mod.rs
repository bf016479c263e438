//! `train videogen`: the multi-view Cosmos DiT with condition dropout (the loop lands with its
//! own issue; the config schema and run-folder plumbing are here).

pub mod config;
