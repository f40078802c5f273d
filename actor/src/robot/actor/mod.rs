//! The robot actor: joins a running learner like any actor (same iceoryx2 services,
//! same shares, same config hash) but steps a real or emulated UR5 in real time.
//!
//! It runs its own loop rather than the [`crate::env::Env`] trait with
//! [`crate::rollout::Repeated`]: the reset is a 2 s motion during which new weights are
//! taken, which `Repeated` (reset inside `step`) cannot overlap, and every robot cycle
//! must re-send the command and check the safety layer on the newest state.
//!
//! One agent step = k = δt / 10 ms robot cycles, paced by the wall clock. Each robot
//! cycle reads the newest state, applies the safety layer to the held action, re-sends
//! the command (fresh heartbeat) and adds that cycle's precision reward. Learning never
//! stalls an episode: a share is collected until the first episode end after it has
//! `share` transitions; exactly the first `share` are sent (the surplus of the last
//! episode is discarded, as in the paper's code), and the next weights are awaited
//! during the reset motion with the arm stopped.
//!
//! - [`config`]: the actor's settings and errors, and the check that the learner's run
//!   is this task.
//! - [`arm`]: the connected arm (RTDE session, control program, faults) and the reset
//!   motion.
//! - [`session`]: the loop: shares of whole episodes, weights during the reset, recovery.

mod arm;
mod config;
mod session;

pub use config::{RobotArgs, RobotConfig, RobotError, RobotExit, check_task};
pub use session::{EpisodeReport, run_robot};
