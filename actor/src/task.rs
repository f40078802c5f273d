//! Builds the environment of a configured task.

use common::config::Dynamics;
use common::task::Task;

use crate::env::{Env, PhysicsStep, Spec, double_pendulum::DoublePendulum, reacher::Reacher};

/// Why an environment could not be built.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    /// The task has no environment in this build yet.
    #[error("task `{0}` has no environment yet; allowed: reacher, double-pendulum")]
    Unsupported(&'static str),
    /// The task is a Gymnasium environment, which a Python actor steps.
    #[error(
        "task `gymnasium` is stepped by a Python actor: start the learner with --no-actors and then \
         `python -m dtppo.actor --run-dir <run folder> --env <id> --physics-step-ms <ms>` (docs/python.md)"
    )]
    Gymnasium,
}

/// The environment of `task` stepped at `physics_dt_s` seconds, with the mechanical model
/// `dynamics` (see [`Dynamics`]).
pub fn make(task: Task, physics_dt_s: f32, dynamics: Dynamics) -> Result<Box<dyn Env>, EnvError> {
    match task {
        Task::Reacher => Ok(Box::new(Reacher::with_dynamics(physics_dt_s, dynamics))),
        Task::DoublePendulum => Ok(Box::new(DoublePendulum::with_dynamics(physics_dt_s, dynamics))),
        Task::UrReacher2 => Err(EnvError::Unsupported(task.name())),
        Task::Gymnasium => Err(EnvError::Gymnasium),
    }
}

impl<E: Env + ?Sized> Env for Box<E> {
    fn spec(&self) -> Spec {
        (**self).spec()
    }
    fn reset(&mut self, rng: &mut rand_chacha::ChaCha8Rng) {
        (**self).reset(rng)
    }
    fn set_action(&mut self, action: &[f32]) {
        (**self).set_action(action)
    }
    fn step(&mut self) -> PhysicsStep {
        (**self).step()
    }
    fn observe(&self, out: &mut [f32]) {
        (**self).observe(out)
    }
}
