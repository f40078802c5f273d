"""The simulated tasks as ``gymnasium.Env`` subclasses, each one ``dtppo._native.Env``: the
Rust actor's environment and its action repeat (k = δt / physics step, rewards summed over
the repeat, the time limit, ``terminated`` and ``truncated`` kept apart).

Seeding: ``reset(seed=s)`` starts the episode the Rust actor seeded ``s`` starts with
(``Repeated::new(…, ChaCha8Rng::seed_from_u64(s))``); after an episode ends, ``reset()``
returns the next episode of the same random stream, as the actor continues. A ``reset()``
in the middle of an episode starts a fresh stream seeded from ``self.np_random``.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np

from dtppo._native import Env as NativeEnv

#: Gymnasium ids and the task each names.
ENV_IDS = {"dtppo/Reacher-v0": "reacher", "dtppo/DoublePendulum-v0": "double-pendulum"}


class DtppoEnv(gymnasium.Env):
    """One environment of ``task`` at ``cycle_time_ms`` (any other config key too, e.g.
    ``dynamics="pybullet"``), resolved as ``learner run`` resolves it.

    ``info`` holds ``physics_steps`` (the physics steps the agent step took: k, or fewer in
    the episode's last one).
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(
        self,
        task: str,
        cycle_time_ms: float = 16.0,
        dynamics: str = "geometry",
        render_mode: str | None = None,
        **config: Any,
    ) -> None:
        if render_mode is not None:
            # TypeError, as for an environment whose constructor takes no render_mode (SB3's
            # make_vec_env asks for "rgb_array" and falls back on exactly that).
            raise TypeError(f"render_mode {render_mode!r}: these environments do not render (`actor render` does)")
        self.render_mode = render_mode
        self._native = NativeEnv(task, cycle_time_ms=float(cycle_time_ms), dynamics=dynamics, **config)
        spec = self._native.task_spec
        n_obs, n_act = spec.obs_dim, spec.act_dim
        self.observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (n_obs,), np.float32)
        # The policy's range; the environment clips the torque or force itself and charges
        # the electricity cost on the action as given, as the Rust actor does.
        self.action_space = gymnasium.spaces.Box(-1.0, 1.0, (n_act,), np.float32)
        self._episode_over = False
        self._started = False

    @property
    def action_repeat(self) -> int:
        """Physics steps per agent step, k = δt / physics step."""
        return self._native.task_spec.action_repeat

    @property
    def max_episode_steps(self) -> int:
        """The time limit in agent steps (the last one may be a partial repeat)."""
        return self._native.task_spec.max_episode_steps

    @property
    def native(self) -> NativeEnv:
        """The Rust environment underneath."""
        return self._native

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if seed is not None:
            obs = self._native.reset(int(seed) & 0xFFFF_FFFF_FFFF_FFFF)
        elif self._episode_over:
            # The actor's next episode, already drawn from the same stream.
            obs = self._native.obs()
        else:
            obs = self._native.reset(int(self.np_random.integers(0, 2**63)))
        self._episode_over = False
        self._started = True
        return obs, {}

    def step(self, action):
        a = np.ascontiguousarray(action, dtype=np.float32).reshape(-1)
        obs, reward, terminated, truncated, physics_steps = self._native.step(a)
        self._episode_over = terminated or truncated
        return obs, float(reward), terminated, truncated, {"physics_steps": physics_steps}


class ReacherEnv(DtppoEnv):
    """The Reacher (``dtppo/Reacher-v0``): a planar two-link arm, physics step 2 ms, 2.4 s episodes."""

    def __init__(
        self, cycle_time_ms: float = 16.0, dynamics: str = "geometry", render_mode: str | None = None, **config: Any
    ) -> None:
        super().__init__("reacher", cycle_time_ms, dynamics, render_mode, **config)


class DoublePendulumEnv(DtppoEnv):
    """The inverted double pendulum (``dtppo/DoublePendulum-v0``), physics step 4 ms, at most 16 s."""

    def __init__(
        self, cycle_time_ms: float = 16.0, dynamics: str = "geometry", render_mode: str | None = None, **config: Any
    ) -> None:
        super().__init__("double-pendulum", cycle_time_ms, dynamics, render_mode, **config)


def register_envs() -> None:
    """Registers ``dtppo/Reacher-v0`` and ``dtppo/DoublePendulum-v0`` (idempotent).

    No ``max_episode_steps``: the environments end their episodes themselves, at the
    time limit in physics steps, as the actor does.
    """
    classes = {"reacher": ("ReacherEnv", "ReacherVectorEnv"), "double-pendulum": ("DoublePendulumEnv", "DoublePendulumVectorEnv")}
    for env_id, task in ENV_IDS.items():
        if env_id in gymnasium.registry:
            continue
        single, vector = classes[task]
        gymnasium.register(
            id=env_id,
            entry_point=f"dtppo.envs:{single}",
            vector_entry_point=f"dtppo.vector:{vector}",
        )
