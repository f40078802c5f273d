//! The tasks the actors can run: their names and observation and action sizes (below both
//! the run configuration and the wire, which numbers them).

use serde::{Deserialize, Serialize};

/// A task the actors can run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Hash)]
#[serde(rename_all = "kebab-case")]
pub enum Task {
    /// Planar two-link arm reaching a random target (physics step 2 ms).
    Reacher,
    /// Inverted double pendulum on a cart (physics step 4 ms).
    DoublePendulum,
    /// A real (or emulated) UR5 reaching with joints 1 and 2 over RTDE (robot cycle 10 ms).
    // kebab-case alone would spell it `ur-reacher2`; the preset and `name()` say `ur-reacher-2`.
    #[serde(rename = "ur-reacher-2")]
    UrReacher2,
    /// A Gymnasium environment stepped by a Python actor (`python -m dtppo.actor`): the run
    /// config names it (`env_id`) and gives its sizes (`obs_dim`, `act_dim`).
    Gymnasium,
}

impl Task {
    /// Every task.
    pub const ALL: [Task; 4] = [Task::Reacher, Task::DoublePendulum, Task::UrReacher2, Task::Gymnasium];

    /// The name used in configs and flags.
    pub fn name(self) -> &'static str {
        match self {
            Task::Reacher => "reacher",
            Task::DoublePendulum => "double-pendulum",
            Task::UrReacher2 => "ur-reacher-2",
            Task::Gymnasium => "gymnasium",
        }
    }

    /// Observation and action sizes of a built-in task; `None` for a Gymnasium task, whose
    /// sizes are the run config's `obs_dim` and `act_dim`.
    pub fn dims(self) -> Option<(usize, usize)> {
        match self {
            Task::Reacher => Some((9, 2)),
            Task::DoublePendulum => Some((9, 1)),
            Task::UrReacher2 => Some((8, 2)),
            Task::Gymnasium => None,
        }
    }
}
