//! `Env`: one simulated task behind the actor's own [`Repeated`] (action repeat k with
//! summed rewards, the time limit, `terminated`/`truncated` kept apart), so a Python
//! episode is the Rust actor's episode bit for bit. `dtppo.envs` wraps it as a
//! `gymnasium.Env`.

use actor::env::Env as _;
use actor::rollout::Repeated;
use common::config::Resolved;
use numpy::{PyArray1, PyReadonlyArray1};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::config::{TaskSpec, Value, resolve};

/// The actor's stepper of one environment (boxed as `actor::task::make` returns it).
pub type Stepper = Repeated<Box<dyn actor::env::Env>>;

/// A task's environment as the actor builds it for `r`, its first episode drawn from `seed`:
/// `Repeated::new(make(task, physics step, dynamics), k, time limit, ChaCha8Rng(seed))`.
pub fn stepper(r: &Resolved, seed: u64) -> PyResult<Stepper> {
    let env = actor::task::make(r.config.task, r.config.physics_dt_ms as f32 / 1000.0, r.config.dynamics)
        .map_err(|e| PyValueError::new_err(e.to_string()))?;
    Ok(Repeated::new(env, r.action_repeat, r.episode_physics_steps, ChaCha8Rng::seed_from_u64(seed)))
}

/// What one agent step returned: the observation (the episode's last one when it ended),
/// the reward summed over the physics steps taken, the two end flags and the physics steps.
pub type StepResult<'py> = (Bound<'py, PyArray1<f32>>, f32, bool, bool, u32);

/// One environment of a task at a cycle time (`dtppo._native.Env(task, **config)`).
///
/// `reset(seed)` starts the episode the actor seeded `seed` starts with; `step(action)`
/// is one `Repeated::step`. When an episode ends the next one is already drawn from the
/// same random stream (as in the actor), and `obs()` is its first observation.
#[pyclass(module = "dtppo._native")]
pub struct Env {
    resolved: Resolved,
    // A Mutex makes the class `Sync`, which pyo3 requires; it is never contended (pyo3
    // already serialises `&mut self` calls).
    stepper: std::sync::Mutex<Stepper>,
    final_obs: Vec<f32>,
}

impl Env {
    fn lock(&self) -> std::sync::MutexGuard<'_, Stepper> {
        self.stepper.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
    }
}

#[pymethods]
impl Env {
    /// `task` and any config keys (`cycle_time_ms`, `dynamics`, …) resolved as `learner run`
    /// resolves them; the first episode is seeded 0 until `reset` is called.
    #[new]
    #[pyo3(signature = (task, **config))]
    fn new(task: &str, config: Option<std::collections::HashMap<String, Value>>) -> PyResult<Env> {
        let resolved = resolve(task, config.unwrap_or_default().into_iter().collect())?;
        let stepper = stepper(&resolved, 0)?;
        let final_obs = vec![0.0; resolved.obs_dim];
        Ok(Env { resolved, stepper: std::sync::Mutex::new(stepper), final_obs })
    }

    /// Starts a new episode: the first episode of the random stream seeded `seed`.
    fn reset<'py>(&mut self, py: Python<'py>, seed: u64) -> PyResult<Bound<'py, PyArray1<f32>>> {
        let s = stepper(&self.resolved, seed)?;
        let obs = PyArray1::from_slice(py, s.obs());
        *self.lock() = s;
        Ok(obs)
    }

    /// The current observation (after an episode ended: the next episode's first).
    fn obs<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f32>> {
        PyArray1::from_slice(py, self.lock().obs())
    }

    /// Holds `action` (float32, unclipped: the environment clips the torque or force and
    /// charges the electricity cost on the action as given) for k physics steps.
    fn step<'py>(&mut self, py: Python<'py>, action: PyReadonlyArray1<'py, f32>) -> PyResult<StepResult<'py>> {
        let action = action.as_slice()?;
        let act_dim = self.resolved.act_dim;
        if action.len() != act_dim {
            return Err(PyValueError::new_err(format!("action has {} values; the task takes {act_dim}", action.len())));
        }
        let mut final_obs = std::mem::take(&mut self.final_obs);
        let (step, end) = self.lock().step(action, &mut final_obs);
        let obs = if end.is_some() { PyArray1::from_slice(py, &final_obs) } else { self.obs(py) };
        self.final_obs = final_obs;
        Ok((obs, step.reward, step.terminated, step.truncated, step.physics_steps))
    }

    /// The task as resolved: sizes, action repeat, time limit, cycle time, dynamics.
    #[getter]
    fn task_spec(&self) -> TaskSpec {
        TaskSpec::from(&self.resolved)
    }

    /// Episodes ended because the physics produced a non-finite value.
    #[getter]
    fn nonfinite_resets(&self) -> u64 {
        self.lock().nonfinite_resets()
    }

    /// The physics step in seconds as the environment holds it (a check that the env is
    /// the one the config asked for).
    #[getter]
    fn physics_dt_s(&self) -> f32 {
        self.lock().env().physics_dt()
    }
}
