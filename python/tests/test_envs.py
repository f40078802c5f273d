"""The Gymnasium environments are the Rust actor's: every observation, reward and flag of a
seeded trajectory, across episode ends, equals what ``dtppo-trajectory`` (the actor's
``env::make`` + ``Repeated``, seeded as ``actor eval`` seeds it) prints, bit for bit; and
Gymnasium's own checker passes."""

from __future__ import annotations

import json
import subprocess

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import dtppo

# (env id, task, dynamics, δt in ms, agent steps): δt 64 ms on the Reacher ends every
# episode with a partial repeat (1200 = 37·32 + 16 physics steps); the pendulum falls
# under random actions, so its episodes end by termination.
CASES = [
    ("dtppo/Reacher-v0", "reacher", "geometry", 16, 320),
    ("dtppo/Reacher-v0", "reacher", "pybullet", 6, 820),
    ("dtppo/Reacher-v0", "reacher", "geometry", 64, 90),
    ("dtppo/DoublePendulum-v0", "double-pendulum", "geometry", 16, 400),
    ("dtppo/DoublePendulum-v0", "double-pendulum", "pybullet", 8, 400),
]


def bits(a) -> list[str]:
    return [f"{int(x):08x}" for x in np.asarray(a, dtype=np.float32).view(np.uint32)]


def rust_trajectory(binary, task, dynamics, dt, seed, actions) -> list[dict]:
    stdin = "".join(" ".join(bits(a)) + "\n" for a in actions)
    out = subprocess.run(
        [binary, "--task", task, "--cycle-time-ms", str(dt), "--dynamics", dynamics, "--seed", str(seed)],
        input=stdin, capture_output=True, text=True, timeout=300, check=False,
    )
    assert out.returncode == 0, out.stderr
    return [json.loads(line) for line in out.stdout.splitlines()]


@pytest.mark.parametrize(("env_id", "task", "dynamics", "dt", "steps"), CASES)
def test_trajectory_is_the_rust_actors_bit_for_bit(trajectory_bin, env_id, task, dynamics, dt, steps):
    seed = 1000 + dt
    env = gymnasium.make(env_id, cycle_time_ms=dt, dynamics=dynamics)
    n_act = env.action_space.shape[0]
    # Beyond ±1 too: the environment clips the torque or force but charges the cost on the raw action.
    actions = np.random.default_rng(seed).uniform(-1.5, 1.5, (steps, n_act)).astype(np.float32)
    rust = rust_trajectory(trajectory_bin, task, dynamics, dt, seed, actions)
    assert len(rust) == steps + 1

    obs, _ = env.reset(seed=seed)
    assert bits(obs) == rust[0]["reset"], "first observation"
    ends = 0
    for t, (a, r) in enumerate(zip(actions, rust[1:]), start=1):
        obs, reward, terminated, truncated, info = env.step(a)
        assert obs.dtype == np.float32
        assert bits(obs) == r["obs"], f"observation at step {t}"
        assert bits([reward]) == [r["reward"]], f"reward at step {t}"
        assert (terminated, truncated) == (r["terminated"], r["truncated"]), f"flags at step {t}"
        assert info["physics_steps"] == r["physics_steps"], f"physics steps at step {t}"
        if terminated or truncated:
            ends += 1
            obs, _ = env.reset()
            assert bits(obs) == r["next_obs"], f"the next episode's first observation after step {t}"
    assert ends >= 2, f"only {ends} episode ends in {steps} steps: the case does not cross episodes"


@pytest.mark.parametrize("env_id", ["dtppo/Reacher-v0", "dtppo/DoublePendulum-v0"])
@pytest.mark.parametrize("dynamics", ["geometry", "pybullet"])
def test_gymnasium_check_env_passes(env_id, dynamics):
    check_env(gymnasium.make(env_id, cycle_time_ms=16, dynamics=dynamics).unwrapped)


@pytest.mark.parametrize(
    ("env_id", "dt", "k", "limit"),
    [("dtppo/Reacher-v0", 16, 8, 150), ("dtppo/Reacher-v0", 64, 32, 38), ("dtppo/DoublePendulum-v0", 8, 2, 2000)],
)
def test_action_repeat_and_time_limit_are_the_configs(env_id, dt, k, limit):
    env = gymnasium.make(env_id, cycle_time_ms=dt).unwrapped
    assert (env.action_repeat, env.max_episode_steps) == (k, limit)
    if env_id != "dtppo/Reacher-v0":
        return  # the pendulum falls before its time limit; the Reacher never terminates
    env.reset(seed=0)
    taken = []
    truncated = False
    while not truncated:
        _, _, terminated, truncated, info = env.step(np.zeros(env.action_space.shape, np.float32))
        taken.append(info["physics_steps"])
        assert not terminated
    assert len(taken) == limit and taken[0] == k
    assert sum(taken) == env.native.task_spec.episode_physics_steps


def test_a_cycle_time_that_is_no_multiple_of_the_physics_step_is_refused():
    with pytest.raises(ValueError, match="cycle_time_ms"):
        gymnasium.make("dtppo/Reacher-v0", cycle_time_ms=5)


def test_rewards_are_summed_over_the_repeat():
    # k agent steps of δt = physics step hold the same action as one step of k physics steps.
    fine = dtppo.ReacherEnv(cycle_time_ms=2)
    coarse = dtppo.ReacherEnv(cycle_time_ms=16)
    fine.reset(seed=5)
    coarse.reset(seed=5)
    a = np.array([0.7, -0.3], np.float32)
    for _ in range(3):
        total = np.float32(0)
        for _ in range(8):
            obs_f, r, *_ = fine.step(a)
            total = np.float32(total + np.float32(r))
        obs_c, r_c, *_ = coarse.step(a)
        assert bits([total]) == bits([r_c])
        assert bits(obs_f) == bits(obs_c)
