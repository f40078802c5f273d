"""stable-baselines3's PPO learns ``dtppo/Reacher-v0`` (δt = 16 ms): with SB3's defaults
(4 environments × 512 steps per rollout, minibatch 64, 10 epochs, lr 3e-4), a fixed seed
and a budget of ``BUDGET`` agent steps, the mean return of the policy as it acts in training
(sampled actions) over ``EPISODES`` evaluation episodes rises by more than ``MARGIN``.

The noise, measured at this budget with training seeds 1–4 and 100 evaluation episodes:
the untrained policy scores −22.9, −22.5, −23.3, −23.9 (σ = 1 actions pay for electricity and
miss the target) and the same untrained policy on another 100 evaluation seeds differs by
2.0, 1.8, 1.8, 0.1; after training the return rose by 23.4, 23.2, 24.5, 24.2 (to about +0.7).
``MARGIN`` = 10 is five times the evaluation noise and 13 below the smallest rise seen
(about 20 standard deviations of the rises over training seeds).
"""

from __future__ import annotations

import numpy as np

import gymnasium

import dtppo  # noqa: F401 - registers dtppo/Reacher-v0
from conftest import need

SEED = 1
BUDGET = 100_000
EPISODES = 100
MARGIN = 10.0


def mean_return(model, seed: int) -> float:
    """Mean undiscounted return of ``EPISODES`` episodes (reset seeds ``seed``, ``seed + 1``,
    …), actions sampled from the policy; all episodes stepped together in one batch."""
    envs = gymnasium.make_vec("dtppo/Reacher-v0", num_envs=EPISODES, vectorization_mode="vector_entry_point",
                              cycle_time_ms=16)
    obs, _ = envs.reset(seed=seed)
    total = np.zeros(EPISODES)
    ended = np.zeros(EPISODES, dtype=bool)
    while not ended.all():
        actions, _ = model.predict(obs, deterministic=False)
        obs, rewards, terminated, truncated, _ = envs.step(actions)
        total += np.where(ended, 0.0, rewards)
        ended |= terminated | truncated
    return float(total.mean())


def test_ppo_learns_the_reacher():
    need("torch")
    sb3 = need("stable_baselines3", "stable-baselines3")
    from stable_baselines3.common.env_util import make_vec_env

    import torch

    torch.set_num_threads(1)  # the same arithmetic on any machine size; 2 cores here anyway
    env = make_vec_env("dtppo/Reacher-v0", n_envs=4, seed=SEED, env_kwargs={"cycle_time_ms": 16})
    model = sb3.PPO("MlpPolicy", env, seed=SEED, n_steps=512, device="cpu", verbose=0)
    before = mean_return(model, 10_000)
    model.learn(total_timesteps=BUDGET)
    after = mean_return(model, 10_000)
    print(f"SB3 PPO on dtppo/Reacher-v0, seed {SEED}, {BUDGET} steps: return {before:.2f} → {after:.2f}")
    assert after - before > MARGIN, f"return {before:.2f} → {after:.2f} after {BUDGET} steps: rose less than {MARGIN}"
