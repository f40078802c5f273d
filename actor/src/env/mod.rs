//! Environments the actor steps: the [`Env`] trait (one fixed physics step at a time) and its
//! rapier scenes. Action repeat and time limits live in the actor's rollout code, not here; rapier's
//! glam types stay inside this module.

pub mod reacher;

/// Outcome of one physics step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PhysicsStep {
    /// Reward earned over this physics step.
    pub reward: f32,
    /// Whether the task reached a terminal state (not a time-limit cut-off, which lives outside).
    pub terminated: bool,
}

/// A task stepped at its own fixed physics step. Action repeat and time limits live outside (in the
/// actor's rollout code), not here.
pub trait Env: Send {
    /// Length of the observation vector.
    fn obs_dim(&self) -> usize;
    /// Length of the action vector.
    fn act_dim(&self) -> usize;
    /// Physics step in seconds.
    fn physics_dt(&self) -> f32;
    /// Starts a new episode (random target/joint angles from rng); afterwards observe() gives the
    /// first observation.
    fn reset(&mut self, rng: &mut rand_chacha::ChaCha8Rng);
    /// Sets the action (unclipped policy output) to be held for the following physics steps. Must
    /// reset previous user forces/torques (rapier user forces persist across steps).
    fn set_action(&mut self, action: &[f32]);
    /// Advances the physics by exactly one physics step with the held action and returns that
    /// step's reward.
    fn step(&mut self) -> PhysicsStep;
    /// Writes the current observation into out[..obs_dim()].
    fn observe(&self, out: &mut [f32]);
}
