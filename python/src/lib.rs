//! `dtppo._native`, the Rust half of the `dtppo` Python package: the actor's environments
//! ([`env::Env`], [`vec_env::VecEnv`]) and Eq. (1) ([`hparams`]), each computed by the
//! workspace's own code (`actor`, `common`), never re-implemented here.

mod actor;
mod config;
mod env;
mod vec_env;

use std::collections::HashMap;

use pyo3::prelude::*;
use pyo3::types::PyDict;

use config::{Value, resolve};

/// b, m, γ, λ of `task` at `cycle_time_ms` under `scheme`: `learner hparams --json`'s row
/// for that scheme (same keys, same values), from the task's config with any other config
/// keys given (`batch_size`, `gamma`, `ref_cycle_time_ms`, …) applied first.
#[pyfunction]
#[pyo3(signature = (cycle_time_ms, scheme = "dt-aware", task = "reacher", **config))]
fn hparams<'py>(
    py: Python<'py>,
    cycle_time_ms: f64,
    scheme: &str,
    task: &str,
    config: Option<HashMap<String, Value>>,
) -> PyResult<Bound<'py, PyDict>> {
    let mut overrides: Vec<(String, Value)> = config.unwrap_or_default().into_iter().collect();
    overrides.push(("cycle_time_ms".to_owned(), Value::Float(cycle_time_ms)));
    overrides.push(("scheme".to_owned(), Value::Str(scheme.to_owned())));
    let r = resolve(task, overrides)?;
    let (c, h) = (&r.config, &r.hp);
    let d = PyDict::new(py);
    d.set_item("task", c.task.name())?;
    d.set_item("cycle_time_ms", c.cycle_time_ms)?;
    d.set_item("ref_cycle_time_ms", c.ref_cycle_time_ms)?;
    d.set_item("protocol", c.protocol.name())?;
    d.set_item("dynamics", c.dynamics.name())?;
    d.set_item("truncation", format!("{:?}", c.truncation).to_lowercase())?;
    d.set_item("scheme", c.scheme.name())?;
    d.set_item("batch_size", h.batch_size)?;
    d.set_item("minibatch_size", h.minibatch_size)?;
    d.set_item("num_minibatches", h.num_minibatches)?;
    d.set_item("gamma", h.gamma)?;
    d.set_item("gae_lambda", h.gae_lambda)?;
    Ok(d)
}

/// The module: `Env`, `VecEnv`, `TaskSpec`, `hparams`.
#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<env::Env>()?;
    m.add_class::<vec_env::VecEnv>()?;
    m.add_class::<config::TaskSpec>()?;
    m.add_function(wrap_pyfunction!(hparams, m)?)?;
    m.add_function(wrap_pyfunction!(actor::run_actor, m)?)?;
    m.add_function(wrap_pyfunction!(actor::run_spec, m)?)?;
    Ok(())
}
