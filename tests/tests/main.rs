//! Cross-process tests: the real `learner` and `actor` binaries over real iceoryx2.
mod e2e;
mod learning;
mod protocol;
mod slurm;
mod stats;
mod sweep;
mod tasks;
mod tensorboard;

use std::process::Command;

/// The learner binary under test.
pub const LEARNER: &str = env!("CARGO_BIN_EXE_dtppo-learner");
/// The actor binary under test.
pub const ACTOR: &str = env!("CARGO_BIN_EXE_dtppo-actor");

/// `learner run` of the binaries under test in scratch area `s`.
pub fn learner_run(s: &dtppo_tests::Scratch, extra: &[&str]) -> Command {
    dtppo_tests::learner_run_with(LEARNER, ACTOR, s, extra)
}
mod robot;
mod structure;
