//! The batch one PPO update trains on: b transitions, row-major, with their advantages and
//! value targets, and the check that every field holds b rows.

/// One batch of exactly b transitions, row-major, ready for an update.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Batch {
    /// Observations `[b * obs_dim]`.
    pub obs: Vec<f32>,
    /// Actions as sampled (unclipped) `[b * act_dim]`.
    pub actions: Vec<f32>,
    /// Behaviour-policy log-probabilities of `actions` `[b]`.
    pub log_probs: Vec<f32>,
    /// Raw GAE advantages, not normalised `[b]`.
    pub advantages: Vec<f32>,
    /// Value targets = advantage + V `[b]`.
    pub returns: Vec<f32>,
}

impl Batch {
    /// Number of transitions b (the length of `log_probs`).
    pub fn len(&self) -> usize {
        self.log_probs.len()
    }

    /// Whether the batch holds no transition.
    pub fn is_empty(&self) -> bool {
        self.log_probs.is_empty()
    }

    /// Checks that every field holds b rows of the given sizes; returns b.
    pub fn check(&self, obs_dim: usize, act_dim: usize) -> Result<usize, BatchError> {
        let b = self.len();
        if b == 0 {
            return Err(BatchError::Empty);
        }
        let fields = [
            ("obs", self.obs.len(), b * obs_dim),
            ("actions", self.actions.len(), b * act_dim),
            ("advantages", self.advantages.len(), b),
            ("returns", self.returns.len(), b),
        ];
        for (field, got, expected) in fields {
            if got != expected {
                return Err(BatchError::WrongLength { field, expected, got });
            }
        }
        Ok(b)
    }
}

/// Why a [`Batch`] cannot be used for an update.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum BatchError {
    /// The batch has no transition.
    #[error("the batch is empty")]
    Empty,
    /// A field's length does not match b rows (b = `log_probs.len()`).
    #[error("batch field `{field}` holds {got} floats, expected {expected}")]
    WrongLength {
        /// The field's name.
        field: &'static str,
        /// b × its row size.
        expected: usize,
        /// Its actual length.
        got: usize,
    },
}
