//! `dtppo-python`: the Python package's benchmark (`make bench-python`). Makes
//! `target/python-bench-venv` (Gymnasium with MuJoCo, PyBullet; pinned, from PyPI) on first
//! use, installs `./python` into it and runs `python/benchmarks/steps.py` with the given
//! arguments, which writes the table of `docs/python.md`.
//!
//! ```sh
//! dtppo-python bench                 # from the workspace root
//! dtppo-python bench --seconds 1 --repeats 3
//! ```

use std::process::{Command, ExitCode};

use dtppo_tests::python::{BENCH_REQUIREMENTS, install_package, venv};
use dtppo_tests::repo_root;

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.first().map(String::as_str) != Some("bench") {
        eprintln!("usage: dtppo-python bench [steps.py arguments]");
        return ExitCode::from(2);
    }
    let py = venv("python-bench-venv", &BENCH_REQUIREMENTS);
    let took = install_package(&py);
    eprintln!("pip install ./python: {:.1} s", took.as_secs_f64());
    let script = repo_root().join("python").join("benchmarks").join("steps.py");
    match Command::new(&py).arg(script).args(&args[1..]).current_dir(repo_root()).status() {
        Ok(s) if s.success() => ExitCode::SUCCESS,
        Ok(s) => {
            eprintln!("dtppo-python: steps.py failed ({s})");
            ExitCode::FAILURE
        }
        Err(e) => {
            eprintln!("dtppo-python: cannot run {}: {e}", py.display());
            ExitCode::FAILURE
        }
    }
}
