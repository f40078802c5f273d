//! The Python package's tests (`python/tests`, pytest), run by `cargo test` and so by
//! `make test` and CI: a virtual environment under `target/python-venv` with pinned packages
//! from PyPI (made on first use, then reused; stable-baselines3's torch makes it several
//! GB), `pip install ./python` (maturin builds the extension into `target/`), then pytest
//! with the paths of this build's binaries. Its own test binary, so that cargo runs it
//! after the cross-process tests rather than beside them. It never skips: a package that
//! cannot be installed or a binary that is missing fails it, saying what to install.

use std::process::Command;
use std::time::{Duration, Instant};

use dtppo_tests::python::{TEST_REQUIREMENTS, install_package, venv};
use dtppo_tests::{repo_root, run_bounded};

#[test]
fn the_python_package_passes_its_tests() {
    let start = Instant::now();
    let py = venv("python-venv", &TEST_REQUIREMENTS);
    let made = start.elapsed();
    let built = install_package(&py);
    let mut c = Command::new(&py);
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
