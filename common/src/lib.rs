//! What the dtppo actor and learner must agree on: configuration and its validation,
//! the δt-aware hyper-parameter rule, the shared-memory wire types and service
//! settings, and the policy network's flat layout with its forward pass; and what every
//! dtppo process shares besides: the hash, the atomic file write and (feature `binary`)
//! the binaries' `main`.
pub mod atomic;
pub mod audit;
#[cfg(feature = "binary")]
pub mod binary;
pub mod config;
pub mod hash;
pub mod hparams;
pub mod kernel;
pub mod policy;
pub mod task;
pub mod weights_log;
pub mod wire;
