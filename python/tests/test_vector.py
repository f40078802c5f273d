"""The batched environments: each of them is the single environment seeded alike, bit for
bit, through same-step resets; and a batched step runs without the GIL."""

from __future__ import annotations

import sys
import threading
import time

import gymnasium
import numpy as np
import pytest

import dtppo


def bits(a) -> np.ndarray:
    return np.asarray(a, dtype=np.float32).view(np.uint32)


@pytest.mark.parametrize("threads", [1, 3])
@pytest.mark.parametrize(("env_id", "dt"), [("dtppo/Reacher-v0", 32), ("dtppo/DoublePendulum-v0", 16)])
def test_each_environment_of_a_batch_is_the_single_environment(env_id, dt, threads):
    # 5 environments on 3 threads: chunks of 2, 2 and 1.
    n, steps, seed = 5, 200, 77
    envs = gymnasium.make_vec(
        env_id, num_envs=n, vectorization_mode="vector_entry_point", cycle_time_ms=dt, threads=threads
    )
    assert isinstance(envs.unwrapped, dtppo.DtppoVectorEnv) and envs.unwrapped.native.threads == threads
    singles = [gymnasium.make(env_id, cycle_time_ms=dt) for _ in range(n)]
    obs, _ = envs.reset(seed=seed)
    for i, e in enumerate(singles):
        o, _ = e.reset(seed=seed + i)
        assert (bits(o) == bits(obs[i])).all()
    actions = np.random.default_rng(seed).uniform(-1, 1, (steps, n, envs.single_action_space.shape[0])).astype(np.float32)
    resets = 0
    for t in range(steps):
        obs, rewards, terminated, truncated, info = envs.step(actions[t])
        for i, e in enumerate(singles):
            o, r, te, tr, inf = e.step(actions[t, i])
            assert bits([r]) == bits([rewards[i]]), f"env {i} reward at step {t}"
            assert (te, tr) == (terminated[i], truncated[i])
            assert info["physics_steps"][i] == inf["physics_steps"]
            if te or tr:
                resets += 1
                assert info["_final_obs"][i]
                assert (bits(info["final_obs"][i]) == bits(o)).all(), f"env {i} final observation at step {t}"
                o, _ = e.reset()
            else:
                assert "_final_obs" not in info or not info["_final_obs"][i]
            assert (bits(obs[i]) == bits(o)).all(), f"env {i} observation at step {t}"
    assert resets >= n, "the case should cross episode ends"


def test_a_batched_step_releases_the_gil():
    # A Python thread records timestamps while the main thread is inside one long batched
    # step (on one thread, leaving the other core to the recorder). Holding the GIL there
    # would leave the recorder at most one switch interval of the call (before the call took
    # the GIL back); released, it records all along.
    envs = dtppo.NativeVecEnv("reacher", 2048, threads=1, cycle_time_ms=64)
    actions = np.zeros((2048, 2), np.float32)
    stamps: list[float] = []
    stop = False

    def recorder():
        while not stop:
            stamps.append(time.perf_counter())

    old = sys.getswitchinterval()
    sys.setswitchinterval(0.001)
    t = threading.Thread(target=recorder)
    t.start()
    try:
        time.sleep(0.05)
        n0, s0 = len(stamps), time.perf_counter()
        time.sleep(0.3)
        solo_rate = (len(stamps) - n0) / (time.perf_counter() - s0)
        t0 = time.perf_counter()
        envs.step(actions)
        t1 = time.perf_counter()
    finally:
        stop = True
        t.join()
        sys.setswitchinterval(old)
    took = t1 - t0
    during = sum(1 for x in stamps if t0 <= x <= t1)
    assert took > 0.1, f"the step took {took:.3f} s: too short to tell"
    assert during > 0.2 * solo_rate * took, (
        f"{during} stamps during a {took:.3f} s step against {solo_rate * took:.0f} when alone: the GIL was held"
    )
    print(f"GIL: {during} stamps during a {took:.3f} s step, {solo_rate * took:.0f} when alone")


def test_the_batch_checks_its_inputs():
    envs = dtppo.NativeVecEnv("reacher", 3, cycle_time_ms=16)
    with pytest.raises(ValueError, match="shape"):
        envs.step(np.zeros((2, 2), np.float32))
    with pytest.raises(ValueError, match="seeds"):
        envs.reset([1, 2])
    with pytest.raises(ValueError, match="n_envs"):
        dtppo.NativeVecEnv("reacher", 0)
