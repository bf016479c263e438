//! Data generation: reconstruction of source demonstrations (`recon`); spatial editing and the
//! end-to-end `infer` pipeline land here next.

pub mod recon;
