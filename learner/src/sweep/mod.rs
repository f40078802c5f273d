//! `learner sweep`: a grid of independent training runs from a spec, run in parallel,
//! resumable, aggregated into `summary.csv` and drawn as the paper's figures.
//!
//! Layout: `<out>/<name>-<preset>/` holds `sweep.json` (resolved plan, spec, git hash),
//! `runs/<run id>/` (ordinary run folders plus `learner.log` and a `done` marker),
//! `runs.csv`, `summary.csv`, `curves.csv` and `figure.{png,svg}`.

pub mod aggregate;
pub mod launch;
pub mod schedule;
pub mod spec;
pub mod state;
pub mod status;

use std::path::{Path, PathBuf};

pub use schedule::{Launcher, SweepOptions, run_sweep};

/// Why a sweep stopped.
#[derive(Debug, thiserror::Error)]
pub enum SweepError {
    /// File I/O.
    #[error("{what} {path}: {source}")]
    Io {
        /// What was being done.
        what: &'static str,
        /// The path involved.
        path: PathBuf,
        /// Underlying error.
        source: std::io::Error,
    },
    /// The spec did not parse or fit the schema (the message names the key).
    #[error("invalid sweep spec {origin}: {message}")]
    Spec {
        /// File name.
        origin: String,
        /// Parser message.
        message: String,
    },
    /// A spec value is out of its allowed range.
    #[error("invalid value for `{field}`: {value}; allowed: {allowed}")]
    Invalid {
        /// Spec field.
        field: String,
        /// Value given.
        value: String,
        /// What is allowed.
        allowed: String,
    },
    /// A cell's run config was refused.
    #[error("cell {cell}: {source}")]
    Config {
        /// Cell index.
        cell: usize,
        /// The config error.
        source: common::config::ConfigError,
    },
    /// A run's `metrics.csv` could not be read.
    #[error("{path}: {message}")]
    Metrics {
        /// File.
        path: PathBuf,
        /// What was wrong.
        message: String,
    },
    /// A run of the sweep failed.
    #[error("run {run_id}: {message}")]
    Job {
        /// The run.
        run_id: String,
        /// What went wrong.
        message: String,
    },
    /// A Slurm command failed or answered something unexpected.
    #[error("slurm: {0}")]
    Slurm(String),
    /// Drawing a figure failed.
    #[error("figure {path}: {message}")]
    Plot {
        /// Output file.
        path: PathBuf,
        /// What plotters said.
        message: String,
    },
}

/// Name of the completion marker written into a run folder after a successful exit.
pub const DONE_MARKER: &str = "done";

/// Whether the run folder holds a finished run: the final `checkpoint.json` and the
/// sweep's `done` marker.
pub fn is_done(run_dir: &Path) -> bool {
    run_dir.join(DONE_MARKER).is_file() && run_dir.join("checkpoint.json").is_file()
}

/// What a run's wall time depends on, from its resolved config.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct RunCost {
    /// Task (sets the cost of one physics step).
    pub task: common::config::Task,
    /// Physics steps per action, k.
    pub action_repeat: usize,
    /// b_δt.
    pub batch_size: usize,
    /// m_δt.
    pub minibatch_size: usize,
    /// PPO epochs per update.
    pub epochs: usize,
}

/// Seconds a run is expected to take on one job (for the ETA before any run finished and
/// for `--dry-run`). Fitted to Fig. 1's quick runs on the 2-core development machine
/// (2 actors, Reacher, b 2000 / m 50, δt 2–64 ms, within 10 %) and to the learner's
/// per-minibatch cost at m 50 and m 400: start-up, physics (both actors together),
/// one policy evaluation per agent step, a fixed cost per update (assemble, publish) and
/// per minibatch step (Adam, host copies), and one per sample-epoch (forward and backward).
pub fn estimate_s(physics_steps: u64, c: &RunCost) -> f64 {
    use common::config::Task;
    let physics_us = match c.task {
        Task::DoublePendulum => 2.6,
        Task::Reacher | Task::UrReacher2 => 1.9,
    };
    let physics = physics_steps as f64;
    let agent = physics / c.action_repeat.max(1) as f64;
    let updates = (agent / c.batch_size.max(1) as f64).ceil();
    let sample_epochs = agent * c.epochs as f64;
    let minibatch_steps = sample_epochs / c.minibatch_size.max(1) as f64;
    1.0 + 1e-6 * (physics * physics_us + agent * 1.2 + updates * 3000.0 + minibatch_steps * 33.0 + sample_epochs * 0.98)
}

/// Wall-time speed-up of `jobs` runs at a time over one: runs alternate between collecting
/// (actors busy) and updating (learner busy), so two jobs on two cores overlap the phases;
/// measured 1.78× for `--jobs 2` on the 2-core machine. Capped at the cores.
pub fn jobs_speedup(jobs: usize) -> f64 {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let j = jobs.clamp(1, cores.max(1));
    if j == 1 { 1.0 } else { 0.89 * j as f64 }
}

/// Wall time of runs lasting `est` seconds on `slots` workers that each take the longest
/// run left (longest-processing-time first; within 4/3 of the best schedule).
pub fn makespan_s(est: &[f64], slots: usize) -> f64 {
    let mut v: Vec<f64> = est.to_vec();
    v.sort_by(|a, b| b.total_cmp(a));
    let mut load = std::collections::BinaryHeap::new();
    for _ in 0..slots.max(1).min(v.len().max(1)) {
        load.push(std::cmp::Reverse(0u64));
    }
    // Milliseconds as integers: the heap needs a total order.
    for e in v {
        let std::cmp::Reverse(l) = load.pop().unwrap_or(std::cmp::Reverse(0));
        load.push(std::cmp::Reverse(l + (e * 1000.0).round() as u64));
    }
    load.into_iter().map(|std::cmp::Reverse(l)| l).max().unwrap_or(0) as f64 / 1000.0
}

/// `1h02m`, `3m05s`, `12s`.
pub fn fmt_duration(s: f64) -> String {
    if !s.is_finite() {
        return "?".into();
    }
    let s = s.max(0.0).round() as u64;
    if s >= 3600 {
        format!("{}h{:02}m", s / 3600, (s % 3600) / 60)
    } else if s >= 60 {
        format!("{}m{:02}s", s / 60, s % 60)
    } else {
        format!("{s}s")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::config::Task;

    fn reacher(action_repeat: usize, batch_size: usize, minibatch_size: usize) -> RunCost {
        RunCost { task: Task::Reacher, action_repeat, batch_size, minibatch_size, epochs: 10 }
    }

    #[test]
    fn estimate_counts_the_learner() {
        // Same physics, 8× the agent steps and updates: the learner-bound δt = 2 ms run
        // costs several times the δt = 16 ms one (62.8 s against 12.5 s measured).
        let (dt2, dt16) = (estimate_s(3_000_000, &reacher(1, 2000, 50)), estimate_s(3_000_000, &reacher(8, 2000, 50)));
        assert!(dt2 > 4.0 * dt16, "{dt2} vs {dt16}");
        // Smaller minibatches mean more Adam steps for the same samples.
        assert!(estimate_s(3_000_000, &reacher(1, 2000, 13)) > 1.5 * dt2);
        // More epochs, more time; the pendulum's physics step costs more.
        assert!(estimate_s(3_000_000, &RunCost { epochs: 20, ..reacher(1, 2000, 50) }) > 1.5 * dt2);
        let pendulum = RunCost { task: Task::DoublePendulum, ..reacher(8, 2000, 50) };
        assert!(estimate_s(3_000_000, &pendulum) > dt16);
        assert!(jobs_speedup(1) == 1.0 && jobs_speedup(64) <= 64.0 && jobs_speedup(2) <= 2.0);
    }
}
