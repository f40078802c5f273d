//! The Python package's tests, run by `cargo test` and so by `make test` and CI: a virtual
//! environment under `target/python-venv` with pinned packages from PyPI (made on first use,
//! then reused; stable-baselines3's torch makes it several GB), `pip install ./python`
//! (maturin builds the extension into `target/`), then pytest (`python/tests`) with the
//! paths of this build's binaries, and the Python actor (`python -m dtppo.actor`) as an
//! actor of the real learner, audited from outside as the cross-process tests audit the
//! Rust actors. Its own test binary, so that cargo runs it after the cross-process tests
//! rather than beside them. It never skips: a package that cannot be installed or a binary
//! that is missing fails it, saying what to install.

use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use dtppo_tests::python::{TEST_REQUIREMENTS, install_package, venv};
use dtppo_tests::{
    Csv, Guard, Scratch, check_run, check_run_expecting, check_run_tolerating, log_file, meta, repo_root, run_bounded,
    tail, wait_exit,
};

const LEARNER: &str = env!("CARGO_BIN_EXE_dtppo-learner");
const LIMIT: Duration = Duration::from_secs(600);

/// The test environment's Python with this tree's package installed (made once for the
/// binary's tests), and how long making it and installing the package took.
fn python() -> &'static (PathBuf, Duration, Duration) {
    static PY: OnceLock<(PathBuf, Duration, Duration)> = OnceLock::new();
    PY.get_or_init(|| {
        let start = Instant::now();
        let py = venv("python-venv", &TEST_REQUIREMENTS);
        let made = start.elapsed();
        let built = install_package(&py);
        (py, made, built)
    })
}

/// `learner run` of Pendulum-v1 (`configs/pendulum.toml`) in `s`, waiting for Python actors.
/// The test environment is made first: making it can take longer than the learner waits
/// for its first shares (cargo runs these tests side by side, and one of them makes it).
fn pendulum_learner(s: &Scratch, extra: &[&str]) -> Guard {
    python();
    let mut c = Command::new(LEARNER);
    c.current_dir(repo_root())
        .args(["run", "--config", "configs/pendulum.toml", "--no-actors", "--quiet", "--run-id", &s.run_id])
        .arg("--runs-dir")
        .arg(&s.runs_dir)
        .args(extra)
        .stdout(Stdio::null())
        .stderr(log_file(&s.runs_dir.join("learner.log")));
    Guard(c.spawn().expect("learner should start"))
}

/// `python -m dtppo.actor` stepping Pendulum-v1 as actor `id` of the run in `s`.
fn python_actor(s: &Scratch, id: usize, extra: &[&str]) -> Guard {
    let mut c = Command::new(&python().0);
    c.current_dir(repo_root())
        .args(["-m", "dtppo.actor", "--env", "Pendulum-v1", "--physics-step-ms", "50", "--run-id", &s.run_id])
        .args(["--actor-id", &id.to_string(), "--run-dir"])
        .arg(s.run_dir())
        .args(extra)
        .stdout(Stdio::null())
        .stderr(log_file(&actor_log(s, id)));
    Guard(c.spawn().expect("python actor should start"))
}

fn actor_log(s: &Scratch, id: usize) -> PathBuf {
    s.runs_dir.join(format!("py-actor-{id}.log"))
}

/// Waits for the learner and then every actor to exit, each successfully.
fn finish(s: &Scratch, mut learner: Guard, actors: &mut [Guard], start: Instant) {
    let st = wait_exit(&mut learner, start + LIMIT, "the learner did not finish");
    assert!(st.success(), "learner: {}", tail(&s.runs_dir.join("learner.log"), 20));
    for (id, a) in actors.iter_mut().enumerate() {
        let st = wait_exit(a, start + LIMIT, "a Python actor did not stop after the learner");
        assert!(st.success(), "python actor {id} exited with {st}: {}", tail(&actor_log(s, id), 20));
    }
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

#[test]
fn pendulum_from_python_learns_with_the_rust_learner_at_two_cycle_times() {
    // δt0 = 50 ms (k 1, one actor) and δt = 100 ms (k 2, two actors; Eq. (1) halves b).
    for (dt, actors) in [(50usize, 1usize), (100, 2)] {
        let s = Scratch::new(&format!("pendulum-{dt}"));
        let learner = pendulum_learner(&s, &["--cycle-time-ms", &dt.to_string(), "--actors", &actors.to_string()]);
        let start = Instant::now();
        let mut a: Vec<Guard> = (0..actors).map(|id| python_actor(&s, id, &[])).collect();
        finish(&s, learner, &mut a, start);
        // Every share trained on is one a Python actor recorded sending, bit for bit.
        check_run(&s, actors);
        let m = meta(&s.run_dir());
        assert_eq!(m["resolved"]["action_repeat"].as_u64(), Some(dt as u64 / 50), "k = δt / physics step");
        let ret = Csv::read(&s.run_dir().join("metrics.csv")).col("charts/episodic_return");
        let (first, last) = (mean(&ret[..3]), mean(&ret[ret.len() - 10..]));
        eprintln!("pendulum δt {dt} ms: return {first:.0} in updates 1-3, {last:.0} in the last 10");
        // A random policy scores about −1250; swinging up and balancing, above −400.
        assert!(last - first > 500.0, "δt {dt}: return {first:.0} → {last:.0}: {ret:?}");
    }
}

#[test]
fn a_malformed_copy_from_a_python_actor_is_refused_under_its_reason() {
    let s = Scratch::new("pendulum-rogue");
    let learner = pendulum_learner(&s, &["--actors", "3", "--total-physics-steps", "10000"]);
    let start = Instant::now();
    let reasons = ["wire_version", "config_hash", "stale"];
    let mut a: Vec<Guard> =
        reasons.iter().enumerate().map(|(id, r)| python_actor(&s, id, &["--send-malformed-copy", r])).collect();
    finish(&s, learner, &mut a, start);
    // Each refused under its own reason; only the real shares were trained on.
    let audit = check_run_expecting(&s, 3, &reasons.map(|r| (r, 1.0)));
    assert_eq!((audit.incarnations, audit.stopped), (3, 3), "{audit:?}");
    let log = std::fs::read_to_string(s.runs_dir.join("learner.log")).expect("learner log");
    assert_eq!(log.matches("rejected a rollout").count(), 3, "{log}");
}

#[test]
fn a_killed_python_actor_is_replaced_and_no_batch_is_short_or_stale() {
    let s = Scratch::new("pendulum-kill");
    let mut learner = pendulum_learner(&s, &[]);
    let start = Instant::now();
    let mut first = python_actor(&s, 0, &[]);
    let metrics = s.run_dir().join("metrics.csv");
    while std::fs::read_to_string(&metrics).map_or(0, |t| t.lines().count().saturating_sub(1)) < 5 {
        assert!(start.elapsed() < LIMIT && learner.0.try_wait().expect("waitable").is_none(), "run ended early");
        std::thread::sleep(Duration::from_millis(5));
    }
    first.0.kill().expect("SIGKILL the python actor");
    let _ = first.0.wait();
    // Its successor attaches to the same run as actor 0 and the run goes on.
    let mut next = [python_actor(&s, 0, &[])];
    finish(&s, learner, &mut next, start);
    // The successor's first share can be refused as stale or duplicate when its killed
    // predecessor's share for that version had already arrived.
    let a = check_run_tolerating(&s, 1, &[], &["stale", "duplicate"]);
    assert_eq!((a.incarnations, a.stopped), (2, 1), "the killed process and its successor: {a:?}");
}

#[test]
fn the_python_package_passes_its_tests() {
    let (py, made, built) = python();
    let mut c = Command::new(py);
    c.args(["-m", "pytest", "python/tests", "-q", "-rA", "-p", "no:cacheprovider"])
        .current_dir(repo_root())
        .env("DTPPO_TRAJECTORY", env!("CARGO_BIN_EXE_dtppo-trajectory"))
        .env("DTPPO_LEARNER", env!("CARGO_BIN_EXE_dtppo-learner"))
        .env("DTPPO_ACTOR", env!("CARGO_BIN_EXE_dtppo-actor"));
    let tested = Instant::now();
    let out = run_bounded(c, Duration::from_secs(1800));
    let (stdout, stderr) = (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "pytest python/tests failed ({}):\n{stdout}\n{stderr}", out.status);
    let summary = stdout.lines().rev().find(|l| l.contains(" passed")).unwrap_or_default();
    assert!(!summary.contains("skipped") && !summary.is_empty(), "pytest ran no test or skipped one:\n{stdout}");
    eprintln!(
        "python: venv {:.1} s, pip install ./python {:.1} s, pytest {:.1} s: {summary}",
        made.as_secs_f64(),
        built.as_secs_f64(),
        tested.elapsed().as_secs_f64()
    );
}
