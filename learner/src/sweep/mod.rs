//! `learner sweep`: a grid of independent training runs from a spec, run in parallel,
//! resumable, aggregated into `summary.csv` and drawn as the paper's figures.
//!
//! Layout: `<out>/<name>-<preset>/` holds `sweep.json` (resolved plan, spec, git hash),
//! `runs/<run id>/` (ordinary run folders plus `learner.log` and a `done` marker),
//! `runs.csv`, `summary.csv`, `curves.csv` and `figure.{png,svg}`.
//!
//! The files import one way, from the top down: `status`, `schedule` → `launch/{local,
//! slurm}` → `launch/mod` → `aggregate` → `state` → `spec` → `cost`, `error`. This file only
//! declares them and re-exports the names callers outside `sweep/` use; no file below it
//! imports it.

pub mod aggregate;
pub mod cost;
pub mod error;
pub mod launch;
pub mod schedule;
pub mod spec;
pub mod state;
pub mod status;

pub use cost::{RunCost, estimate_s, fmt_duration, jobs_speedup, makespan_s};
pub use error::SweepError;
pub use schedule::{Launcher, SweepOptions, run_sweep};
pub use state::{DONE_MARKER, is_done};
