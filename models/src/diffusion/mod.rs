//! Diffusion schedules: the rectified-flow / flow-match scheduler of Cosmos-Predict2 as the
//! Real2Edit2Real pipeline configures it (`flow_match`).

pub mod flow_match;
pub mod sampler;

pub use flow_match::FlowMatch;
