//! The learner's PPO state as data, for checkpoints: parameters (with their burn
//! parameter id, which keys the optimiser state), Adam's moments and step counts
//! (burn's own optimiser record bytes) and the minibatch-shuffle random stream.

use burn::module::{Param, ParamId};
use burn::tensor::{Tensor, TensorData};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::{ActorCritic, Ppo};

/// Everything [`Ppo`] needs to continue bit for bit.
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

impl Ppo {
    /// The state to checkpoint.
    pub fn state(&self) -> PpoState {
        let params = self.model.params.val().into_data().try_into_vec::<f32>().expect("parameters should be f32");
        let optimizer = self.optim.into_bytes().map(|b| b.to_vec()).unwrap_or_default();
        PpoState {
            policy: self.policy_flat(),
            params,
            param_id: self.model.params.id.val(),
            optimizer,
            rng_seed: self.rng.get_seed(),
            rng_stream: self.rng.get_stream(),
            rng_word_pos: self.rng.get_word_pos().to_string(),
        }
    }

    /// Restores a checkpointed state into a learner built with the same config.
    pub fn restore(&mut self, s: &PpoState) -> Result<(), String> {
        if s.params.len() != self.layout.len {
            return Err(format!("checkpoint has {} parameters, this learner {}", s.params.len(), self.layout.len));
        }
        let t = Tensor::from_data(TensorData::new(s.params.clone(), [s.params.len()]), &self.device);
        self.model = ActorCritic { params: Param::initialized(ParamId::from(s.param_id), t.require_grad()) };
        self.optim = self
            .optim
            .clone()
            .from_bytes(burn::tensor::Bytes::from_bytes_vec(s.optimizer.clone()))
            .map_err(|e| format!("optimiser state: {e:?}"))?;
        let pos: u128 = s.rng_word_pos.parse().map_err(|e| format!("rng position {:?}: {e}", s.rng_word_pos))?;
        let mut rng = ChaCha8Rng::from_seed(s.rng_seed);
        rng.set_stream(s.rng_stream);
        rng.set_word_pos(pos);
        self.rng = rng;
        Ok(())
    }
}
