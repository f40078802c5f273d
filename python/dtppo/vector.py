"""Batches of one task as ``gymnasium.vector.VectorEnv``: ``dtppo._native.VecEnv`` steps
every environment in Rust with the GIL released. Episodes reset in the step that ends them
(``AutoresetMode.SAME_STEP``): the returned observation is the new episode's first, the
ended episode's last one is in ``info["final_obs"]`` (``info["_final_obs"]`` marks which).

``reset(seed=s)`` seeds environment i with ``s + i`` (a list gives each its own); each is
then the single environment ``reset(seed=s + i)`` would give, bit for bit.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium.vector import AutoresetMode

from dtppo._native import VecEnv as NativeVecEnv


class DtppoVectorEnv(gymnasium.vector.VectorEnv):
    """``num_envs`` environments of ``task`` at ``cycle_time_ms`` (other config keys too)."""

    metadata: dict[str, Any] = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(
        self, task: str, num_envs: int = 1, cycle_time_ms: float = 16.0, dynamics: str = "geometry", **config: Any
    ) -> None:
        config.pop("max_episode_steps", None)  # make_vec may pass the spec's; the tasks end episodes themselves
        self._native = NativeVecEnv(task, num_envs, cycle_time_ms=float(cycle_time_ms), dynamics=dynamics, **config)
        self.num_envs = num_envs
        spec = self._native.task_spec
        n_obs, n_act = spec.obs_dim, spec.act_dim
        self.single_observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (n_obs,), np.float32)
        self.single_action_space = gymnasium.spaces.Box(-1.0, 1.0, (n_act,), np.float32)
        self.observation_space = gymnasium.vector.utils.batch_space(self.single_observation_space, num_envs)
        self.action_space = gymnasium.vector.utils.batch_space(self.single_action_space, num_envs)

    @property
    def native(self) -> NativeVecEnv:
        """The Rust batch underneath."""
        return self._native

    def reset(self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None):
        if seed is None:
            rng = np.random.default_rng()
            seeds = [int(s) for s in rng.integers(0, 2**63, self.num_envs)]
        elif isinstance(seed, int):
            seeds = [seed + i for i in range(self.num_envs)]
        else:
            seeds = [int(s) for s in seed]
        return self._native.reset(seeds), {}

    def step(self, actions):
        a = np.ascontiguousarray(actions, dtype=np.float32).reshape(self.num_envs, -1)
        obs, rewards, terminated, truncated, final_obs, physics_steps = self._native.step(a)
        ended = terminated | truncated
        info: dict[str, Any] = {"physics_steps": physics_steps}
        if ended.any():
            finals = np.full(self.num_envs, None, dtype=object)
            for i in np.flatnonzero(ended):
                finals[i] = final_obs[i]
            info["final_obs"] = finals
            info["_final_obs"] = ended
        return obs, rewards.astype(np.float64), terminated, truncated, info


class ReacherVectorEnv(DtppoVectorEnv):
    """``num_envs`` Reachers (``gymnasium.make_vec("dtppo/Reacher-v0", num_envs=…)``)."""

    def __init__(self, num_envs: int = 1, cycle_time_ms: float = 16.0, dynamics: str = "geometry", **config: Any):
        super().__init__("reacher", num_envs, cycle_time_ms, dynamics, **config)


class DoublePendulumVectorEnv(DtppoVectorEnv):
    """``num_envs`` inverted double pendulums (``gymnasium.make_vec("dtppo/DoublePendulum-v0", …)``)."""

    def __init__(self, num_envs: int = 1, cycle_time_ms: float = 16.0, dynamics: str = "geometry", **config: Any):
        super().__init__("double-pendulum", num_envs, cycle_time_ms, dynamics, **config)
