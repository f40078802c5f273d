//! Environments the actor steps: the [`Env`] trait (one fixed physics step at a time) and its
//! rapier scenes. Action repeat and time limits live in the actor's rollout code, not here; rapier's
//! glam types stay inside this module.

mod bullet;
mod chain;
pub mod double_pendulum;
pub mod reacher;
mod world;

/// Reference control step both tasks' per-step rewards and costs are calibrated for, s (the
/// paper's δt0 = 16 ms): a reward per reference step is scaled by physics step / REFERENCE_DT.
pub(crate) const REFERENCE_DT: f32 = 0.016;

/// Outcome of one physics step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PhysicsStep {
    /// Reward earned over this physics step.
    pub reward: f32,
    /// Whether the task reached a terminal state (not a time-limit cut-off, which lives outside).
    pub terminated: bool,
}

/// What an environment fixes for its whole life: the lengths of its vectors and its physics step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Spec {
    /// Length of the observation vector.
    pub obs_dim: usize,
    /// Length of the action vector.
    pub act_dim: usize,
    /// Physics step, s.
    pub physics_dt_s: f32,
}

/// A task stepped at its own fixed physics step. Action repeat and time limits live outside (in the
/// actor's rollout code), not here.
pub trait Env: Send {
    /// The lengths of the observation and action vectors and the physics step, in one value
    /// (each task states them once; the three methods below read them).
    fn spec(&self) -> Spec;
    /// Length of the observation vector.
    fn obs_dim(&self) -> usize {
        self.spec().obs_dim
    }
    /// Length of the action vector.
    fn act_dim(&self) -> usize {
        self.spec().act_dim
    }
    /// Physics step in seconds.
    fn physics_dt(&self) -> f32 {
        self.spec().physics_dt_s
    }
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

#[cfg(test)]
mod tests {
    use common::config::actor_seed;
    use common::task::Task;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    use crate::rollout::Repeated;
    use crate::task::make;

    #[test]
    fn two_actors_of_a_run_start_from_different_observations() {
        // As `run::run` seeds each actor's environment: from `actor_seed(run seed, actor id)`.
        for (task, dt) in [(Task::Reacher, 0.002), (Task::DoublePendulum, 0.004)] {
            let first = |actor: usize| {
                let env = make(task, dt, common::config::Dynamics::Geometry).expect("simulated task");
                let stepper = Repeated::new(env, 8, 1200, ChaCha8Rng::seed_from_u64(actor_seed(1, actor)));
                stepper.obs().to_vec()
            };
            assert_eq!(first(0), first(0), "{task:?}: an actor's seed is reproducible");
            assert_ne!(first(0), first(1), "{task:?}: actors 0 and 1 start alike");
        }
    }
}
