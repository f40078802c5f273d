//! `VecEnv`: `n_envs` copies of one task stepped together in Rust with the GIL released
//! (`Python::detach`), each the actor's own [`Repeated`]; episodes reset in the same step
//! (Gymnasium's `SAME_STEP` autoreset), their last observations returned beside.
//! `dtppo.vector` wraps it as a `gymnasium.vector.VectorEnv`.

use actor::rollout::AgentStep;
use common::config::Resolved;
use numpy::{PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray2};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

use crate::config::{TaskSpec, Value, resolve};
use crate::env::{Stepper, stepper};

/// What one batched step returned: observations `[n, obs]` (a reset environment's first
/// observation of its new episode), rewards `[n]`, terminated `[n]`, truncated `[n]`,
/// the ended episodes' last observations `[n, obs]` (zeros where none ended) and the
/// physics steps taken `[n]`.
pub type VecStepResult<'py> = (
    Bound<'py, PyArray2<f32>>,
    Bound<'py, PyArray1<f32>>,
    Bound<'py, PyArray1<bool>>,
    Bound<'py, PyArray1<bool>>,
    Bound<'py, PyArray2<f32>>,
    Bound<'py, PyArray1<u32>>,
);

/// `n_envs` environments of one task (`dtppo._native.VecEnv(task, n_envs, threads=0, **config)`),
/// stepped on `threads` threads (0: one per core, at most one per environment).
#[pyclass(module = "dtppo._native")]
pub struct VecEnv {
    resolved: Resolved,
    threads: usize,
    // A Mutex makes the class `Sync` (pyo3 requires it); never contended.
    steppers: std::sync::Mutex<Vec<Stepper>>,
}

impl VecEnv {
    fn lock(&self) -> std::sync::MutexGuard<'_, Vec<Stepper>> {
        self.steppers.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    fn observations<'py>(&self, py: Python<'py>, steppers: &[Stepper]) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let flat: Vec<f32> = steppers.iter().flat_map(|s| s.obs().iter().copied()).collect();
        PyArray1::from_vec(py, flat).reshape([steppers.len(), self.resolved.obs_dim])
    }
}

#[pymethods]
impl VecEnv {
    /// `n_envs` environments of `task` with config keys resolved as `learner run` does;
    /// environment i's first episode is seeded i until `reset` is called.
    #[new]
    #[pyo3(signature = (task, n_envs, threads = 0, **config))]
    fn new(
        task: &str,
        n_envs: usize,
        threads: usize,
        config: Option<std::collections::HashMap<String, Value>>,
    ) -> PyResult<VecEnv> {
        if n_envs == 0 {
            return Err(PyValueError::new_err("n_envs = 0; allowed: at least 1"));
        }
        let resolved = resolve(task, config.unwrap_or_default().into_iter().collect())?;
        let steppers = (0..n_envs as u64).map(|i| stepper(&resolved, i)).collect::<PyResult<Vec<_>>>()?;
        let cores = std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get);
        let threads = if threads == 0 { cores } else { threads }.min(n_envs);
        Ok(VecEnv { resolved, threads, steppers: std::sync::Mutex::new(steppers) })
    }

    /// Starts environment i on the first episode of the random stream seeded `seeds[i]`.
    fn reset<'py>(&mut self, py: Python<'py>, seeds: Vec<u64>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let n = self.lock().len();
        if seeds.len() != n {
            return Err(PyValueError::new_err(format!("{} seeds for {n} environments", seeds.len())));
        }
        let fresh = seeds.iter().map(|&s| stepper(&self.resolved, s)).collect::<PyResult<Vec<_>>>()?;
        *self.lock() = fresh;
        let steppers = self.lock();
        self.observations(py, &steppers)
    }

    /// Steps every environment with its row of `actions` (`[n, act]` float32), without the GIL.
    fn step<'py>(&mut self, py: Python<'py>, actions: PyReadonlyArray2<'py, f32>) -> PyResult<VecStepResult<'py>> {
        let (obs_dim, act_dim) = (self.resolved.obs_dim, self.resolved.act_dim);
        let mut steppers = self.lock();
        let n = steppers.len();
        let shape = actions.as_array().shape().to_vec();
        if shape != [n, act_dim] {
            return Err(PyValueError::new_err(format!("actions of shape {shape:?}; expected [{n}, {act_dim}]")));
        }
        // A copy: without the GIL, Python code could write to the array while it is read.
        let actions = actions.as_slice()?.to_vec();
        let none = AgentStep { reward: 0.0, physics_steps: 0, terminated: false, truncated: false };
        let mut steps = vec![none; n];
        let mut final_obs = vec![0f32; n * obs_dim];
        let envs: &mut [Stepper] = &mut steppers;
        let threads = self.threads;
        py.detach(|| step_all(envs, &actions, &mut steps, &mut final_obs, (act_dim, obs_dim), threads));
        Ok((
            self.observations(py, &steppers)?,
            PyArray1::from_iter(py, steps.iter().map(|s| s.reward)),
            PyArray1::from_iter(py, steps.iter().map(|s| s.terminated)),
            PyArray1::from_iter(py, steps.iter().map(|s| s.truncated)),
            PyArray1::from_vec(py, final_obs).reshape([n, obs_dim])?,
            PyArray1::from_iter(py, steps.iter().map(|s| s.physics_steps)),
        ))
    }

    /// Number of environments.
    #[getter]
    fn n_envs(&self) -> usize {
        self.lock().len()
    }

    /// Threads a step runs on.
    #[getter]
    fn threads(&self) -> usize {
        self.threads
    }

    /// The task as resolved: sizes, action repeat, time limit, cycle time, dynamics.
    #[getter]
    fn task_spec(&self) -> TaskSpec {
        TaskSpec::from(&self.resolved)
    }
}

/// Steps `envs[i]` with row i of `actions` into `steps[i]` and row i of `final_obs`, the
/// environments split into `threads` contiguous chunks, each stepped on its own thread (the
/// environments are independent, so the split changes no bit).
fn step_all(
    envs: &mut [Stepper],
    actions: &[f32],
    steps: &mut [AgentStep],
    final_obs: &mut [f32],
    (act_dim, obs_dim): (usize, usize),
    threads: usize,
) {
    let chunk = envs.len().div_ceil(threads.max(1));
    let step_chunk = |envs: &mut [Stepper], actions: &[f32], steps: &mut [AgentStep], final_obs: &mut [f32]| {
        for (i, (s, out)) in envs.iter_mut().zip(steps.iter_mut()).enumerate() {
            *out = s.step(&actions[i * act_dim..(i + 1) * act_dim], &mut final_obs[i * obs_dim..]).0;
        }
    };
    std::thread::scope(|scope| {
        let mut parts = envs
            .chunks_mut(chunk)
            .zip(actions.chunks(chunk * act_dim))
            .zip(steps.chunks_mut(chunk))
            .zip(final_obs.chunks_mut(chunk * obs_dim))
            .map(|(((e, a), st), f)| (e, a, st, f))
            .collect::<Vec<_>>();
        // The last chunk runs on this thread.
        let last = parts.pop();
        for (e, a, st, f) in parts {
            scope.spawn(move || step_chunk(e, a, st, f));
        }
        if let Some((e, a, st, f)) = last {
            step_chunk(e, a, st, f);
        }
    });
}
