"""``dtppo.actor`` before it joins a run: what it refuses, with the field, the value and what
is allowed (the runs themselves are audited in ``tests/tests/python.rs``)."""

from __future__ import annotations

import subprocess
import sys

import gymnasium
import numpy as np
import pytest

import dtppo.actor
from dtppo.actor import GymnasiumStepper

from conftest import REPO


def run_folder(tmp_path, config: str):
    """A run folder holding ``configs/<config>`` as its ``config.toml``, as the learner
    writes it before any actor attaches (no learner runs here)."""
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "config.toml").write_text((REPO / "configs" / config).read_text())
    return run_dir


def test_the_stepper_maps_the_policy_range_onto_the_action_space():
    env = gymnasium.make("Pendulum-v1")
    s = GymnasiumStepper(env, "Pendulum-v1")
    assert (s.obs_dim, s.act_dim) == (3, 1)
    obs = s.reset(7)
    assert obs.dtype == np.float32 and obs.shape == (3,)
    # The same seed gives the same first observation as the environment itself.
    assert np.array_equal(obs, np.asarray(gymnasium.make("Pendulum-v1").reset(seed=7)[0], np.float32))
    torques = []
    for a in (-5.0, -1.0, 0.0, 0.5, 1.0, 3.0):
        s.reset(7)
        inner = env.unwrapped
        s.step(np.array([a], np.float32))
        torques.append(float(inner.last_u))
    assert torques == pytest.approx([-2.0, -2.0, 0.0, 1.0, 2.0, 2.0]), "[-1, 1] is [low, high], clipped"


def test_a_discrete_action_space_is_refused_by_name():
    with pytest.raises(ValueError, match=r"CartPole-v1.*not a continuous Box"):
        GymnasiumStepper(gymnasium.make("CartPole-v1"), "CartPole-v1")


def test_an_environment_that_does_not_match_the_run_is_refused_with_what_differs(tmp_path):
    run_dir = run_folder(tmp_path, "pendulum.toml")
    spec = dtppo.actor.wait_for_spec(run_dir, 1.0)
    assert (spec.task, spec.env_id, spec.obs_dim, spec.act_dim, spec.episode_physics_steps) == (
        "gymnasium",
        "Pendulum-v1",
        3,
        1,
        200,
    )
    with pytest.raises(ValueError, match=r"physics_dt_ms = 50.*--physics-step-ms is 20"):
        dtppo.actor.run(run_dir, "Pendulum-v1", 20.0, wait_s=1.0)
    with pytest.raises(ValueError, match=r"env_id = \"Pendulum-v1\", the actor's --env is \"MountainCarContinuous-v0\""):
        dtppo.actor.run(run_dir, "MountainCarContinuous-v0", 50.0, wait_s=1.0)
    with pytest.raises(ValueError, match=r"send_malformed_copy = \"late\"; allowed: wire_version, config_hash, stale"):
        dtppo.actor.run(run_dir, "Pendulum-v1", 50.0, wait_s=1.0, send_malformed_copy="late")


def test_a_built_in_task_is_refused_and_the_cli_says_why(tmp_path):
    run_dir = run_folder(tmp_path, "reacher.toml")
    out = subprocess.run(
        [sys.executable, "-m", "dtppo.actor", "--run-dir", str(run_dir), "--env", "Pendulum-v1", "--physics-step-ms", "2"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2, out
    assert 'task = "reacher"' in out.stderr and "actor run" in out.stderr, out.stderr


def test_no_config_is_waited_for_and_then_refused(tmp_path):
    with pytest.raises(FileNotFoundError, match="start the learner first"):
        dtppo.actor.wait_for_spec(tmp_path / "nothing", 0.2)
