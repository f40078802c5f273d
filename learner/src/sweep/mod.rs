//! `learner sweep`: a grid of independent training runs from a spec, run in parallel,
//! resumable, aggregated into `summary.csv` and drawn as the paper's figures.
//!
//! Layout: `<out>/<name>-<preset>/` holds `sweep.json` (resolved plan, spec, git hash),
//! `runs/<run id>/` (ordinary run folders plus `learner.log` and a `done` marker),
//! `runs.csv`, `summary.csv`, `curves.csv` and `figure.{png,svg}`.

pub mod aggregate;
pub mod schedule;
pub mod spec;

use std::path::{Path, PathBuf};

pub use schedule::{SweepOptions, run_sweep};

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

/// Seconds a run is expected to take on one job (for the ETA before any run finished and
/// for `--dry-run`): fitted to Reacher runs on the 2-core development machine
/// (1 M physics steps: ≈ 4 s at δt = 16 ms, ≈ 13 s at 2 ms).
pub fn estimate_s(physics_steps: u64, cycle_time_ms: f64) -> f64 {
    physics_steps as f64 / 1e6 * (2.7 + 20.6 / cycle_time_ms.max(0.1))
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
