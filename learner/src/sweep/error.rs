//! Why a sweep stopped: the one error type of every sweep module, below all of them (each
//! file of `sweep/` returns it, none of them needs another's types to name it).

use std::path::{Path, PathBuf};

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

/// The `map_err` of a failed file operation: what was done, to which path.
pub(crate) fn io(what: &'static str, path: &Path) -> impl FnOnce(std::io::Error) -> SweepError {
    let path = path.to_owned();
    move |source| SweepError::Io { what, path, source }
}
