"""What the tests need from outside Python: the workspace's binaries (the Rust reference
they compare with) and the Python packages. Nothing here skips: a missing binary or
package fails the test that needs it, saying what to build or install, and any skip
(a plugin's or a library's) is reported as a failure.
"""

from __future__ import annotations

import importlib
import os
import pathlib

import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]


def binary(names: tuple[str, ...], env: str) -> pathlib.Path:
    """A workspace binary: ``$env`` if set (``cargo test`` sets it), else the first of
    ``target/release/<name>`` that exists. Fails the test when none does."""
    if os.environ.get(env):
        candidates = [pathlib.Path(os.environ[env])]
    else:
        candidates = [REPO / "target" / "release" / n for n in names]
    for path in candidates:
        if path.is_file():
            return path
    pytest.fail(
        f"none of {[str(p) for p in candidates]} exists: build it with `cargo build --release --workspace --bins` "
        f"(or set {env}); `make test` does both",
        pytrace=False,
    )


def need(module: str, pip_name: str | None = None):
    """``import module``, failing the test (never skipping) with what to install."""
    try:
        return importlib.import_module(module)
    except ImportError as e:
        pytest.fail(f"`import {module}` failed ({e}): pip install {pip_name or module}", pytrace=False)


@pytest.fixture(scope="session")
def trajectory_bin() -> pathlib.Path:
    return binary(("dtppo-trajectory",), "DTPPO_TRAJECTORY")


@pytest.fixture(scope="session")
def learner_bin() -> pathlib.Path:
    return binary(("dtppo-learner", "learner"), "DTPPO_LEARNER")


@pytest.fixture(scope="session")
def actor_bin() -> pathlib.Path:
    return binary(("dtppo-actor", "actor"), "DTPPO_ACTOR")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    report = outcome.get_result()
    if report.skipped:
        report.outcome = "failed"
        report.longrepr = f"skipped, which these tests never do: {report.longrepr}"
