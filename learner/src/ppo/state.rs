//! The learner's PPO state as data, for checkpoints: parameters (with their burn
//! parameter id, which keys the optimiser state), Adam's moments and step counts
//! (burn's own optimiser record bytes) and the minibatch-shuffle random stream.

use serde::{Deserialize, Serialize};

/// Everything [`super::Ppo`] needs to continue bit for bit ([`super::Ppo::state`] takes it,
/// [`super::Ppo::restore`] puts it back).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PpoState {
    /// The policy's flat weights (`common::policy` layout), for readers of checkpoints.
    pub policy: Vec<f32>,
    /// All parameters (policy and value) in the learner's own layout.
    pub params: Vec<f32>,
    /// burn's id of the parameter tensor.
    pub param_id: u64,
    /// burn's optimiser record (burnpack bytes).
    pub optimizer: Vec<u8>,
    /// ChaCha8 seed of the shuffle stream.
    pub rng_seed: [u8; 32],
    /// ChaCha8 stream number.
    pub rng_stream: u64,
    /// ChaCha8 word position (as a decimal string: JSON has no u128).
    pub rng_word_pos: String,
}
