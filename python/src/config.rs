//! The task configs the Python side starts from (`configs/*.toml`, compiled in) and their
//! resolution with keyword overrides: the same `RunConfig::resolve` as `learner run` and
//! `learner hparams`, so b, m, γ, λ, the action repeat and the time limit are derived in
//! one place.

use common::config::{Overrides, Resolved, RunConfig};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

/// The committed config of each task, by task name.
const TASK_CONFIGS: [(&str, &str); 3] = [
    ("reacher", include_str!("../../configs/reacher.toml")),
    ("double-pendulum", include_str!("../../configs/double_pendulum.toml")),
    ("ur-reacher-2", include_str!("../../configs/ur_reacher_2.toml")),
];

/// A config value given from Python: the TOML types a config key can take.
#[derive(Debug, Clone, FromPyObject)]
pub enum Value {
    /// A whole number (checked before `Float`: Python's `int` also converts to `f64`).
    Int(i64),
    /// A number.
    Float(f64),
    /// A name (`scheme`, `dynamics`, …).
    Str(String),
}

impl From<Value> for toml::Value {
    fn from(v: Value) -> toml::Value {
        match v {
            Value::Int(i) => toml::Value::Integer(i),
            Value::Float(f) => toml::Value::Float(f),
            Value::Str(s) => toml::Value::String(s),
        }
    }
}

/// `configs/<task>.toml` with `overrides` applied (config keys, as `learner run`'s flags),
/// validated and resolved. Errors name the field, the value and what is allowed.
pub fn resolve(task: &str, overrides: Vec<(String, Value)>) -> PyResult<Resolved> {
    let Some((_, text)) = TASK_CONFIGS.iter().find(|(name, _)| *name == task) else {
        let names: Vec<&str> = TASK_CONFIGS.iter().map(|(n, _)| *n).collect();
        return Err(PyValueError::new_err(format!("unknown task `{task}`; allowed: {}", names.join(", "))));
    };
    let mut o = Overrides::default();
    for (key, value) in overrides {
        o.set(&key, Some(toml::Value::from(value)));
    }
    RunConfig::from_toml_str(text, &format!("configs/{}.toml", task.replace('-', "_")), &o)
        .and_then(|c| c.resolve())
        .map_err(|e| PyValueError::new_err(e.to_string()))
}

/// What a resolved task is, as both `Env` and `VecEnv` report it (`native.task_spec`): the
/// sizes, the action repeat k, the time limit and the config it came from.
#[pyclass(module = "dtppo._native", frozen, get_all)]
#[derive(Debug, Clone)]
pub struct TaskSpec {
    /// Observation size.
    pub obs_dim: usize,
    /// Action size.
    pub act_dim: usize,
    /// Physics steps per agent step, k = δt / physics step.
    pub action_repeat: usize,
    /// The time limit in physics steps.
    pub episode_physics_steps: usize,
    /// The time limit in agent steps (the last one may be a partial repeat).
    pub max_episode_steps: usize,
    /// Cycle time δt in milliseconds.
    pub cycle_time_ms: f64,
    /// Physics step in milliseconds.
    pub physics_dt_ms: f64,
    /// The task's name.
    pub task: &'static str,
    /// The mechanical model: `geometry` or `pybullet`.
    pub dynamics: &'static str,
    /// The Gymnasium id of a `gymnasium` task (`None` for a built-in one).
    pub env_id: Option<String>,
}

impl From<&Resolved> for TaskSpec {
    fn from(r: &Resolved) -> TaskSpec {
        TaskSpec {
            obs_dim: r.obs_dim,
            act_dim: r.act_dim,
            action_repeat: r.action_repeat,
            episode_physics_steps: r.episode_physics_steps,
            max_episode_steps: r.episode_physics_steps.div_ceil(r.action_repeat),
            cycle_time_ms: r.config.cycle_time_ms,
            physics_dt_ms: r.config.physics_dt_ms,
            task: r.config.task.name(),
            dynamics: r.config.dynamics.name(),
            env_id: r.config.env_id.clone(),
        }
    }
}

#[pymethods]
impl TaskSpec {
    fn __repr__(&self) -> String {
        format!("{self:?}")
    }
}
