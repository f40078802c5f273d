//! Helpers for the cross-process tests: unique run folders, spawning the real binaries,
//! killing them on drop, and reading a run folder's CSV files.

pub mod bench_report;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

/// The repository root (for `configs/`).
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("tests/ should sit in the repository root").to_owned()
}

/// A unique run id and temporary runs folder, removed on drop.
pub struct Scratch {
    /// Unique run id (also the shared-memory prefix).
    pub run_id: String,
    /// Folder the run folder goes into.
    pub runs_dir: PathBuf,
}

static COUNTER: AtomicUsize = AtomicUsize::new(0);

impl Scratch {
    /// A fresh scratch area named after `test`.
    pub fn new(test: &str) -> Scratch {
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let run_id = format!("t-{test}-{}-{n}", std::process::id());
        let runs_dir = std::env::temp_dir().join(format!("dtppo-tests-{run_id}"));
        std::fs::create_dir_all(&runs_dir).expect("temp dir should be creatable");
        Scratch { run_id, runs_dir }
    }

    /// The run folder the learner writes.
    pub fn run_dir(&self) -> PathBuf {
        self.runs_dir.join(&self.run_id)
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.runs_dir);
    }
}

/// A child process killed when dropped.
pub struct Guard(pub Child);

impl Drop for Guard {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// `learner run` with the test's run id, runs folder, actor binary and extra flags.
pub fn learner_run_with(learner: &str, actor: &str, s: &Scratch, extra: &[&str]) -> Command {
    let mut c = Command::new(learner);
    c.current_dir(repo_root())
        .args(["run", "--quiet", "--run-id", &s.run_id, "--actor-timeout-s", "60"])
        .arg("--runs-dir")
        .arg(&s.runs_dir)
        .arg("--actor-bin")
        .arg(actor)
        .args(extra)
        .stdin(Stdio::null());
    c
}

/// Runs a command to completion with a generous safety limit (not a timing assertion:
/// it only keeps a hung child from hanging the suite).
pub fn run_bounded(mut c: Command, limit: Duration) -> Output {
    let child = c.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().expect("binary should start");
    let mut g = Guard(child);
    let start = Instant::now();
    loop {
        match g.0.try_wait().expect("child should be waitable") {
            Some(_) => break,
            None if start.elapsed() > limit => {
                let _ = g.0.kill();
                break;
            }
            None => std::thread::sleep(Duration::from_millis(20)),
        }
    }
    let child = std::mem::replace(&mut g.0, Command::new("true").spawn().expect("true should run"));
    std::mem::forget(g);
    child.wait_with_output().expect("output should be readable")
}

/// A CSV file as a header and rows of fields.
pub struct Csv {
    /// Column names.
    pub header: Vec<String>,
    /// Rows.
    pub rows: Vec<Vec<String>>,
}

impl Csv {
    /// Reads `path`.
    pub fn read(path: &Path) -> Csv {
        let text =
            std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{} should be readable: {e}", path.display()));
        let mut lines = text.lines();
        let header = lines.next().unwrap_or_default().split(',').map(str::to_owned).collect();
        let rows = lines.filter(|l| !l.is_empty()).map(|l| l.split(',').map(str::to_owned).collect()).collect();
        Csv { header, rows }
    }

    /// Column `name` parsed as f64.
    pub fn col(&self, name: &str) -> Vec<f64> {
        let i =
            self.header.iter().position(|h| h == name).unwrap_or_else(|| panic!("column {name} in {:?}", self.header));
        self.rows.iter().map(|r| r[i].parse::<f64>().unwrap_or(f64::NAN)).collect()
    }
}

/// `meta.json` of a run folder.
pub fn meta(run_dir: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(run_dir.join("meta.json")).expect("meta.json should exist");
    serde_json::from_str(&text).expect("meta.json should parse")
}

/// Child pids of `pid` (Linux `/proc`).
pub fn children(pid: u32) -> Vec<u32> {
    std::fs::read_to_string(format!("/proc/{pid}/task/{pid}/children"))
        .unwrap_or_default()
        .split_whitespace()
        .filter_map(|p| p.parse().ok())
        .collect()
}

/// The value after flag `name` in `args`, for the small helper binaries.
pub fn arg(args: &[String], name: &str) -> Option<String> {
    args.iter().position(|a| a == name).and_then(|i| args.get(i + 1).cloned())
}
