//! The learner's memory stays flat over many updates: `learner_bench` runs 200 updates of
//! 40 minibatch steps (8000 Adam steps) in a process of its own, and its peak resident set,
//! read from `/proc` while it runs, stays small. Each Adam step used to leave an autodiff
//! root behind (about 1.2 KB a step: some 90 MB here, and past 300 MB in a 10 M-step run).

use std::process::Command;
use std::time::Duration;

fn hwm_kb(pid: u32) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    line.trim_start_matches("VmHWM:").trim().trim_end_matches("kB").trim().parse().ok()
}

#[test]
fn memory_stays_flat_over_many_updates() {
    let run = |reps: &str| -> u64 {
        let mut child = Command::new(env!("CARGO_BIN_EXE_learner_bench"))
            .args(["--only-batch", "500", "--reps", reps])
            .stdout(std::process::Stdio::null())
            .spawn()
            .expect("learner_bench starts");
        let mut peak = 0;
        loop {
            if let Some(kb) = hwm_kb(child.id()) {
                peak = peak.max(kb);
            }
            if let Some(status) = child.try_wait().expect("waits") {
                assert!(status.success(), "learner_bench failed: {status}");
                return peak;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    };
    // 20 updates against 200: ten times the steps may not cost more than 8 MB more.
    let (short, long) = (run("20"), run("200"));
    assert!(long <= short + 8 * 1024, "peak resident set: {short} kB after 20 updates, {long} kB after 200");
}
