//! dtppo learner: PPO with burn over δt-scaled batches received from actors over
//! iceoryx2, weights broadcast back, metrics and checkpoints in a run folder.
pub mod checkpoint;
pub mod cli;
mod fused;
pub mod gae;
pub mod intake;
pub mod metrics;
pub mod plot;
pub mod ppo;
pub mod report;
pub mod resume;
pub mod sweep;
pub mod tensorboard;
pub mod train;
