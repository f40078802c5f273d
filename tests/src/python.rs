//! The Python package's environments under `target/`: a virtual environment with pinned
//! packages from PyPI (made on first use, CI included, then reused), the `dtppo` package
//! built from `python/` by `pip install ./python` (maturin, from PyPI in pip's build
//! isolation, compiles the extension with cargo), and pytest. Used by the `python` test
//! binary (`tests/tests/python.rs`) and by `dtppo-python` (`make bench-python`).

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use crate::{python_venv, repo_root, run_bounded};

/// What `python/tests` needs: the build front end, Gymnasium, stable-baselines3 (and the
/// torch it pulls in, several GB), pandas for `metrics_frame`, pytest.
pub const TEST_REQUIREMENTS: [&str; 7] = [
    "maturin==1.16.0",
    "gymnasium==1.4.0",
    "numpy==2.4.6",
    "pytest==9.2.0",
    "pandas==3.1.1",
    "stable-baselines3==2.9.2",
    "torch==2.16.0",
];

/// What `python/benchmarks/steps.py` needs: Gymnasium's MuJoCo tasks and PyBullet.
pub const BENCH_REQUIREMENTS: [&str; 5] =
    ["maturin==1.16.0", "gymnasium[mujoco]==1.4.0", "numpy==2.4.6", "mujoco==4.2.0", "pybullet==3.2.7"];

/// Python code that succeeds when every `name==version` of `requirements` is installed.
fn ready_check(requirements: &[&str]) -> String {
    let mut code = String::from("import importlib.metadata as m\n");
    for r in requirements {
        let (name, version) = r.split_once("==").expect("requirements should be pinned name==version");
        let name = name.split('[').next().unwrap_or(name);
        code.push_str(&format!("assert m.version({name:?}) == {version:?}, {name:?}\n"));
    }
    code
}

/// The Python of `target/<name>` with `requirements` installed.
pub fn venv(name: &str, requirements: &[&str]) -> PathBuf {
    python_venv(name, requirements, &ready_check(requirements))
}

/// `pip install ./python` into the environment of `py` (a fresh build of the extension
/// each time, incremental in `target/`); returns how long it took. Panics with pip's
/// output when it fails.
pub fn install_package(py: &Path) -> Duration {
    const LIMIT: Duration = Duration::from_secs(1800);
    let start = Instant::now();
    let mut c = Command::new(py);
    c.args(["-m", "pip", "install", "--disable-pip-version-check", "--quiet", "--force-reinstall", "--no-deps"])
        .arg(repo_root().join("python"))
        .current_dir(repo_root());
    let out = run_bounded(c, LIMIT);
    assert!(
        out.status.success(),
        "pip install ./python failed (it needs cargo on PATH and maturin from PyPI):\n{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    start.elapsed()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_ready_check_names_every_pinned_package() {
        let code = ready_check(&["gymnasium[mujoco]==1.4.0", "torch==2.16.0"]);
        assert!(code.contains("m.version(\"gymnasium\") == \"1.4.0\""), "{code}");
        assert!(code.contains("m.version(\"torch\") == \"2.16.0\""), "{code}");
    }
}
