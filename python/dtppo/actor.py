"""``python -m dtppo.actor``: your own Gymnasium environment as one actor of a running
``learner run --no-actors``.

The actor is the Rust actor's own loop (``actor::run::run_with``): the same iceoryx2
services, the rollout layout written in place into loaned samples, the same header, config
hash and version checks, the same weights broadcast and the same ``sent/`` record. Only the
environment is Python: each physics step calls ``env.step`` once. The run's config says
what the environment is (``task = "gymnasium"``, ``env_id``, ``obs_dim``, ``act_dim``,
``physics_dt_ms``), the action repeat k = ``cycle_time_ms`` / ``physics_dt_ms`` and the time
limit (``episode_s``); the actor refuses an environment that does not match it.

    learner run --config configs/pendulum.toml --no-actors --run-id pend
    python -m dtppo.actor --run-dir runs/pend --env Pendulum-v1 --physics-step-ms 50

Actions: the policy's range [-1, 1] (clipped there) is the action space's ``[low, high]``,
as the built-in tasks map it onto their torque or force. Observations go to the policy as
float32. The time limit is the run's: the environment is made with ``max_episode_steps``
set to it, so its own ``truncated`` and the actor's fall on the same step.
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time
from collections.abc import Callable
from typing import Any

import gymnasium
import numpy as np

from dtppo._native import TaskSpec, run_actor, run_spec


class GymnasiumStepper:
    """One Gymnasium environment as the actor steps it: ``reset(seed)`` gives the first
    observation, ``step(action)`` one physics step's ``(observation, reward, terminated)``,
    observations flattened to float32, actions mapped from [-1, 1] onto the action space."""

    def __init__(self, env: gymnasium.Env, env_id: str) -> None:
        space = env.action_space
        if not isinstance(space, gymnasium.spaces.Box):
            raise ValueError(f"--env {env_id}: action space {space} is not a continuous Box; allowed: a gymnasium.spaces.Box")
        low, high = np.asarray(space.low, np.float64).ravel(), np.asarray(space.high, np.float64).ravel()
        if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
            raise ValueError(f"--env {env_id}: action bounds {space.low} .. {space.high} are not finite; allowed: a bounded Box")
        obs_space = env.observation_space
        if not isinstance(obs_space, gymnasium.spaces.Box):
            raise ValueError(f"--env {env_id}: observation space {obs_space} is not a Box; allowed: a gymnasium.spaces.Box")
        self.env = env
        self.obs_dim = int(np.prod(obs_space.shape))
        self.act_dim = int(low.size)
        self._shape, self._dtype = space.shape, space.dtype
        self._mid, self._half = (high + low) / 2.0, (high - low) / 2.0

    def reset(self, seed: int) -> np.ndarray:
        obs, _ = self.env.reset(seed=seed)
        return np.asarray(obs, np.float32).ravel()

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool]:
        a = self._mid + self._half * np.clip(action.astype(np.float64), -1.0, 1.0)
        obs, reward, terminated, _truncated, _ = self.env.step(a.reshape(self._shape).astype(self._dtype))
        return np.asarray(obs, np.float32).ravel(), float(reward), bool(terminated)


def wait_for_spec(run_dir: pathlib.Path, timeout_s: float) -> TaskSpec:
    """The run's task as resolved from ``run_dir/config.toml``, waiting up to ``timeout_s``
    for the learner to write it."""
    deadline = time.monotonic() + timeout_s
    config = run_dir / "config.toml"
    while not config.exists():
        if time.monotonic() > deadline:
            raise FileNotFoundError(f"no {config} after {timeout_s} s: start the learner first (learner run --no-actors)")
        time.sleep(0.05)
    return run_spec(str(run_dir))


def run(
    run_dir: str | pathlib.Path,
    env: str | Callable[..., gymnasium.Env],
    physics_step_ms: float,
    actor_id: int = 0,
    learner_timeout_s: float = 120.0,
    run_id: str | None = None,
    wait_s: float = 60.0,
    send_malformed_copy: str | None = None,
    **env_kwargs: Any,
) -> str:
    """Joins the run in ``run_dir`` as actor ``actor_id`` with ``env`` (a Gymnasium id, or a
    callable taking ``max_episode_steps`` and ``env_kwargs`` that returns a ``gymnasium.Env``)
    and steps it until the learner stops the run: returns ``"stopped"``, or ``"interrupted"``
    on SIGINT/SIGTERM. Raises ``ValueError`` when the environment does not match the run's
    config, and whatever the environment raised. ``send_malformed_copy`` (``wire_version``,
    ``config_hash`` or ``stale``) also sends a copy of the first share wrong in that field:
    a test of the learner's checks, which must refuse it under that reason."""
    run_dir = pathlib.Path(run_dir)
    spec = wait_for_spec(run_dir, wait_s)
    env_id = env if isinstance(env, str) else getattr(env, "__name__", repr(env))
    if isinstance(env, str):
        made = gymnasium.make(env, max_episode_steps=spec.episode_physics_steps, **env_kwargs)
    else:
        made = env(max_episode_steps=spec.episode_physics_steps, **env_kwargs)
    stepper = GymnasiumStepper(made, env_id)
    try:
        return run_actor(
            stepper,
            str(run_dir),
            actor_id,
            env_id=env_id,
            obs_dim=stepper.obs_dim,
            act_dim=stepper.act_dim,
            physics_step_ms=float(physics_step_ms),
            learner_timeout_s=float(learner_timeout_s),
            run_id=run_id,
            send_malformed_copy=send_malformed_copy,
        )
    finally:
        made.close()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m dtppo.actor", description=__doc__.split("\n\n")[0])
    p.add_argument("--run-dir", required=True, type=pathlib.Path, help="the run folder (the learner writes config.toml there)")
    p.add_argument("--env", required=True, help="a Gymnasium environment id with a continuous Box action space")
    p.add_argument("--physics-step-ms", required=True, type=float, help="the environment's own step (the run's physics_dt_ms)")
    p.add_argument("--actor-id", type=int, default=0, help="0-based actor id, below the config's actors [default: 0]")
    p.add_argument("--run-id", default=None, help="run id (shared-memory prefix) [default: the run folder's name]")
    p.add_argument("--learner-timeout-s", type=float, default=120.0, help="give up when no new weights arrive for this long")
    p.add_argument("--wait-s", type=float, default=60.0, help="how long to wait for the run's config.toml")
    p.add_argument(
        "--send-malformed-copy",
        choices=["wire_version", "config_hash", "stale"],
        help="also send a copy of the first share wrong in this field (a test of the learner's checks)",
    )
    a = p.parse_args(argv)
    try:
        how = run(
            a.run_dir, a.env, a.physics_step_ms, a.actor_id, a.learner_timeout_s, a.run_id, a.wait_s, a.send_malformed_copy
        )
    except (ValueError, FileNotFoundError, RuntimeError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 130 if how == "interrupted" else 0


if __name__ == "__main__":
    sys.exit(main())
