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
}

impl Task {
    /// Every task.
    pub const ALL: [Task; 3] = [Task::Reacher, Task::DoublePendulum, Task::UrReacher2];

    /// The name used in configs and flags.
    pub fn name(self) -> &'static str {
        match self {
            Task::Reacher => "reacher",
            Task::DoublePendulum => "double-pendulum",
            Task::UrReacher2 => "ur-reacher-2",
        }
    }

    /// Observation size.
    pub fn obs_dim(self) -> usize {
        match self {
            Task::Reacher | Task::DoublePendulum => 9,
            Task::UrReacher2 => 8,
        }
    }

    /// Action size.
    pub fn act_dim(self) -> usize {
        match self {
            Task::Reacher | Task::UrReacher2 => 2,
            Task::DoublePendulum => 1,
        }
    }
}
