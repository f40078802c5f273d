//! Cross-process tests: the real `learner` and `actor` binaries over real iceoryx2.
mod e2e;
mod hosts;
mod learning;
mod protocol;
mod slurm;
mod stats;
mod sweep;
mod tasks;
mod tensorboard;

use std::path::PathBuf;
use std::process::Command;
use std::time::{Duration, Instant};

/// The learner binary under test.
pub const LEARNER: &str = env!("CARGO_BIN_EXE_dtppo-learner");
/// The actor binary under test.
pub const ACTOR: &str = env!("CARGO_BIN_EXE_dtppo-actor");

/// `learner run` of the binaries under test in scratch area `s`.
pub fn learner_run(s: &dtppo_tests::Scratch, extra: &[&str]) -> Command {
    dtppo_tests::learner_run_with(LEARNER, ACTOR, s, extra)
}

/// Starts `learner run` in `s` with `flags`, SIGKILLs the learner once `metrics.csv` has
/// `updates` rows, waits (within `limit`) until its orphaned actors have noticed and exited
/// by themselves, and returns the run's checkpoint states (`checkpoints/*.json`), oldest
/// first.
pub fn kill_after_updates(s: &dtppo_tests::Scratch, flags: &[&str], updates: usize, limit: Duration) -> Vec<PathBuf> {
    let mut c = learner_run(s, flags);
    c.stdout(std::process::Stdio::null()).stderr(std::process::Stdio::null());
    let mut g = dtppo_tests::Guard(c.spawn().expect("learner should start"));
    let metrics = s.run_dir().join("metrics.csv");
    let start = Instant::now();
    while std::fs::read_to_string(&metrics).map_or(0, |t| t.lines().count().saturating_sub(1)) < updates {
        assert!(start.elapsed() < limit && g.0.try_wait().expect("waitable").is_none(), "run ended early");
        std::thread::sleep(Duration::from_millis(2));
    }
    let kids = dtppo_tests::children(g.0.id());
    let _ = g.0.kill(); // SIGKILL
    let _ = g.0.wait();
    for pid in kids {
        let gone = || {
            !std::path::Path::new(&format!("/proc/{pid}")).exists()
                || std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|st| st.contains(") Z "))
        };
        while !gone() {
            assert!(start.elapsed() < limit, "actor {pid} outlived its learner");
            std::thread::sleep(Duration::from_millis(20));
        }
    }
    let mut states: Vec<PathBuf> = std::fs::read_dir(s.run_dir().join("checkpoints"))
        .expect("checkpoints folder")
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "json"))
        .collect();
    states.sort();
    states
}
mod robot;
mod structure;
