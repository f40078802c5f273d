//! `run_actor`: a Python environment as one actor of a running `learner run --no-actors`.
//! The loop is the Rust actor's own ([`actor::run::run_with`]): services, the rollout
//! layout written in place, header, config hash and version checks, weights, `sent/`
//! record. Only the physics step is Python: [`PyEnv`] calls the stepper `dtppo.actor`
//! builds (`reset(seed)`, `step(action)`) once per physics step, taking the GIL for the
//! call and leaving it free in between.

use std::panic::AssertUnwindSafe;
use std::path::PathBuf;
use std::sync::{Arc, Mutex, PoisonError};
use std::time::Duration;

use actor::env::{Env, PhysicsStep, Spec};
use actor::run::{ActorArgs, ActorExit, Malformed, load_run_config, run_with};
use common::config::Resolved;
use common::task::Task;
use numpy::{PyArray1, PyReadonlyArray1};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use rand::RngCore;

use crate::config::TaskSpec;

/// What unwinds out of the actor's loop when the Python environment raised: the error
/// itself waits in [`PyEnv::failed`] and is raised again by [`run_actor`].
struct PythonRaised;

/// The Python stepper behind the actor's [`Env`] trait.
struct PyEnv {
    stepper: Py<PyAny>,
    spec: Spec,
    /// The action held for the next physics step, as the policy gave it.
    action: Vec<f32>,
    obs: Vec<f32>,
    /// The first error the environment raised.
    failed: Arc<Mutex<Option<PyErr>>>,
}

impl PyEnv {
    /// `r`'s value; on a Python error keeps the error and unwinds out of the actor's loop
    /// (the trait has no error path; [`run_actor`] catches the unwind and raises the error).
    fn or_unwind<T>(&self, r: PyResult<T>) -> T {
        match r {
            Ok(v) => v,
            Err(e) => {
                *self.failed.lock().unwrap_or_else(PoisonError::into_inner) = Some(e);
                std::panic::resume_unwind(Box::new(PythonRaised))
            }
        }
    }
}

/// Copies an observation the stepper returned into `out`, refusing one of another size.
fn copy_obs(obs: &Bound<'_, PyAny>, out: &mut [f32]) -> PyResult<()> {
    let obs: PyReadonlyArray1<'_, f32> = obs.extract()?;
    let obs = obs.as_slice()?;
    if obs.len() != out.len() {
        return Err(PyValueError::new_err(format!(
            "the environment returned {} observations; the run's obs_dim is {}",
            obs.len(),
            out.len()
        )));
    }
    out.copy_from_slice(obs);
    Ok(())
}

impl Env for PyEnv {
    fn spec(&self) -> Spec {
        self.spec
    }

    fn reset(&mut self, rng: &mut rand_chacha::ChaCha8Rng) {
        let seed = rng.next_u64() >> 1; // below 2^63, any seed Gymnasium takes
        let r = Python::attach(|py| copy_obs(&self.stepper.bind(py).call_method1("reset", (seed,))?, &mut self.obs));
        self.or_unwind(r);
    }

    fn set_action(&mut self, action: &[f32]) {
        self.action.copy_from_slice(&action[..self.spec.act_dim]);
    }

    fn step(&mut self) -> PhysicsStep {
        let r = Python::attach(|py| {
            let a = PyArray1::from_slice(py, &self.action);
            let (obs, reward, terminated): (Bound<'_, PyAny>, f64, bool) =
                self.stepper.bind(py).call_method1("step", (a,))?.extract()?;
            copy_obs(&obs, &mut self.obs)?;
            Ok(PhysicsStep { reward: reward as f32, terminated })
        });
        self.or_unwind(r)
    }

    fn observe(&self, out: &mut [f32]) {
        out[..self.spec.obs_dim].copy_from_slice(&self.obs);
    }
}

/// What differs between the environment a Python actor brings and the run's config.
fn check_env(r: &Resolved, env_id: &str, obs_dim: usize, act_dim: usize, physics_step_ms: f64) -> PyResult<()> {
    let c = &r.config;
    let mut diffs = Vec::new();
    if c.task != Task::Gymnasium {
        diffs.push(format!(
            "task = \"{}\" (a Python actor serves task = \"gymnasium\"; the built-in tasks' actor is `actor run`)",
            c.task.name()
        ));
    } else {
        if c.env_id.as_deref() != Some(env_id) {
            diffs.push(format!("env_id = {:?}, the actor's --env is {env_id:?}", c.env_id.as_deref().unwrap_or("")));
        }
        if c.physics_dt_ms != physics_step_ms {
            diffs.push(format!(
                "physics_dt_ms = {}, the actor's --physics-step-ms is {physics_step_ms}",
                c.physics_dt_ms
            ));
        }
        if (r.obs_dim, r.act_dim) != (obs_dim, act_dim) {
            diffs.push(format!(
                "obs_dim = {}, act_dim = {}; the environment has {obs_dim} observations and {act_dim} actions",
                r.obs_dim, r.act_dim
            ));
        }
    }
    if diffs.is_empty() {
        Ok(())
    } else {
        Err(PyValueError::new_err(format!("the run's config does not match this actor: {}", diffs.join("; "))))
    }
}

/// The task of the run in `run_dir` (its `config.toml`) as resolved: what `dtppo.actor`
/// makes its environment for.
#[pyfunction]
pub fn run_spec(run_dir: PathBuf) -> PyResult<TaskSpec> {
    let r = load_run_config(&run_dir).map_err(|e| PyValueError::new_err(e.to_string()))?;
    Ok(TaskSpec::from(&r))
}

/// Joins the run in `run_dir` as actor `actor_id`, stepping `stepper` (`reset(seed)` →
/// observation, `step(action)` → `(observation, reward, terminated)`), until the learner
/// stops the run (`"stopped"`) or SIGINT/SIGTERM (`"interrupted"`). The GIL is free except
/// inside the stepper's calls. `send_malformed_copy` (a refusal reason: `wire_version`,
/// `config_hash`, `stale`) also sends a copy of the first share wrong in that field, for
/// tests of the learner's checks.
#[pyfunction]
#[pyo3(signature = (stepper, run_dir, actor_id, *, env_id, obs_dim, act_dim, physics_step_ms, learner_timeout_s = 120.0, run_id = None, send_malformed_copy = None))]
#[allow(clippy::too_many_arguments)]
pub fn run_actor(
    py: Python<'_>,
    stepper: Py<PyAny>,
    run_dir: PathBuf,
    actor_id: usize,
    env_id: &str,
    obs_dim: usize,
    act_dim: usize,
    physics_step_ms: f64,
    learner_timeout_s: f64,
    run_id: Option<String>,
    send_malformed_copy: Option<String>,
) -> PyResult<&'static str> {
    let r = load_run_config(&run_dir).map_err(|e| PyValueError::new_err(e.to_string()))?;
    check_env(&r, env_id, obs_dim, act_dim, physics_step_ms)?;
    let malformed_copy = match send_malformed_copy.as_deref() {
        None => None,
        Some(name) => Some(Malformed::parse(name).ok_or_else(|| {
            let allowed: Vec<&str> = Malformed::ALL.iter().map(|(n, _)| *n).collect();
            PyValueError::new_err(format!("send_malformed_copy = {name:?}; allowed: {}", allowed.join(", ")))
        })?),
    };
    if !(learner_timeout_s.is_finite() && learner_timeout_s > 0.0) {
        return Err(PyValueError::new_err(format!("learner_timeout_s = {learner_timeout_s}; allowed: a number > 0")));
    }
    let run_id = match run_id {
        Some(id) => id,
        None => run_dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default(),
    };
    let args = ActorArgs {
        run_dir,
        run_id,
        actor_id,
        learner_timeout: Duration::from_secs_f64(learner_timeout_s),
        replay_until: 0,
        exit_with_parent: false,
        malformed_copy,
    };
    let failed = Arc::new(Mutex::new(None));
    let env = PyEnv {
        stepper,
        spec: Spec { obs_dim, act_dim, physics_dt_s: (physics_step_ms / 1000.0) as f32 },
        action: vec![0.0; act_dim],
        obs: vec![0.0; obs_dim],
        failed: Arc::clone(&failed),
    };
    let out = py.detach(|| std::panic::catch_unwind(AssertUnwindSafe(|| run_with(&args, &r, Box::new(env)))));
    match out {
        Ok(Ok(ActorExit::Stopped)) => Ok("stopped"),
        Ok(Ok(ActorExit::Interrupted)) => Ok("interrupted"),
        Ok(Err(e)) => Err(PyRuntimeError::new_err(e.to_string())),
        Err(payload) if payload.is::<PythonRaised>() => {
            let e = failed.lock().unwrap_or_else(PoisonError::into_inner).take();
            Err(e.unwrap_or_else(|| PyRuntimeError::new_err("the environment failed")))
        }
        Err(payload) => std::panic::resume_unwind(payload),
    }
}
