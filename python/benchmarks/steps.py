"""Python-side steps per second: dtppo's environments (one, and batches stepped in Rust)
beside Gymnasium's MuJoCo ``Reacher-v5`` and PyBullet's Reacher, measured in one run on
one machine. Writes the table into ``docs/python.md`` between its bench markers and the
numbers as JSON (``make bench-python``; ``--out`` / ``--json`` to write elsewhere).

Each row is the median of ``--repeats`` timed windows of ``--seconds`` each after a warm-up,
the rows' windows taken in turn so that a change in the machine's load falls on all of them;
actions are drawn beforehand (uniform in [-1, 1]), so the rows time ``step`` (and the
resets it triggers) only.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import pathlib
import platform
import statistics
import sys
import time
import types

import gymnasium
import numpy as np

import dtppo

REPO = pathlib.Path(__file__).resolve().parents[2]
BEGIN = "<!-- python-bench:begin: written by `make bench-python` (python/benchmarks/steps.py); do not edit -->"
END = "<!-- python-bench:end -->"


class Single:
    """Times ``env.step`` of one environment (resetting at episode ends) in windows."""

    def __init__(self, env, n_act: int, limit: int | None = None, old_api: bool = False, native: bool = False):
        self.env, self.limit, self.old_api, self.native = env, limit, old_api, native
        self.actions = np.random.default_rng(0).uniform(-1, 1, (4096, n_act)).astype(np.float32)
        if native:
            env.reset(0)
        elif old_api:
            env.reset()
        else:
            env.reset(seed=0)
        self.t = 0

    def window(self, seconds: float) -> float:
        """Agent steps per second over one window of ``seconds``."""
        n, start = 0, time.perf_counter()
        while time.perf_counter() - start < seconds:
            out = self.env.step(self.actions[n % 4096])
            n += 1
            self.t += 1
            if self.native:
                continue  # the Rust stepper starts the next episode itself
            done = out[2] if self.old_api else (out[2] or out[3])
            if done or (self.limit is not None and self.t >= self.limit):
                self.env.reset()
                self.t = 0
        return n / (time.perf_counter() - start)


class Vector:
    """Times ``envs.step`` of a vector environment: environment steps (calls × n) per second."""

    def __init__(self, envs, n_envs: int, n_act: int):
        self.envs, self.n = envs, n_envs
        self.actions = np.random.default_rng(0).uniform(-1, 1, (64, n_envs, n_act)).astype(np.float32)
        envs.reset(seed=0)

    def window(self, seconds: float) -> float:
        n, start = 0, time.perf_counter()
        while time.perf_counter() - start < seconds:
            self.envs.step(self.actions[n % 64])
            n += 1
        return n * self.n / (time.perf_counter() - start)


def pybullet_reacher():
    """PyBullet's ``ReacherBulletEnv`` from the ``pybullet`` package. Its ``pybullet_envs``
    registers itself with the old ``gym`` on import, so the package's own ``__init__`` is
    bypassed and ``gym`` is served by Gymnasium (the classes only use ``gym.Env``,
    ``gym.spaces`` and ``gym.utils.seeding``). Old API: ``reset()`` returns the observation,
    ``step`` four values; no time limit (150 steps in pybullet_envs' registration)."""
    import gymnasium.spaces
    import gymnasium.utils
    import gymnasium.utils.seeding

    sys.modules.setdefault("gym", gymnasium)
    sys.modules.setdefault("gym.spaces", gymnasium.spaces)
    sys.modules.setdefault("gym.utils", gymnasium.utils)
    sys.modules.setdefault("gym.utils.seeding", gymnasium.utils.seeding)
    spec = importlib.util.find_spec("pybullet_envs")
    if spec is None:
        raise ImportError("pybullet is not installed: pip install pybullet")
    pkg = types.ModuleType("pybullet_envs")
    pkg.__path__ = list(spec.submodule_search_locations)
    sys.modules["pybullet_envs"] = pkg
    from pybullet_envs.gym_manipulator_envs import ReacherBulletEnv

    return ReacherBulletEnv()


def subjects() -> list[tuple[dict, object]]:
    """Every row's description and its timer."""
    out = []

    def add(what: str, dt_ms: float, physics_per_step: int, timer, n_envs: int = 1) -> None:
        out.append(({"what": what, "n_envs": n_envs, "dt_ms": dt_ms, "physics_steps_per_step": physics_per_step}, timer))

    add("dtppo/Reacher-v0, gymnasium.make", 16, 8, Single(gymnasium.make("dtppo/Reacher-v0", cycle_time_ms=16), 2))
    add("dtppo/Reacher-v0, dtppo.NativeEnv (no wrappers)", 16, 8,
        Single(dtppo.NativeEnv("reacher", cycle_time_ms=16), 2, native=True))
    for n, threads in ((16, 1), (16, 0), (64, 0)):
        v = gymnasium.make_vec("dtppo/Reacher-v0", num_envs=n, vectorization_mode="vector_entry_point",
                               cycle_time_ms=16, threads=threads)
        t = v.unwrapped.native.threads
        add(f"dtppo/Reacher-v0, make_vec (Rust, GIL released), {n} envs, {t} thread{'s' if t > 1 else ''}", 16, 8,
            Vector(v, n, 2), n)
    add("dtppo/DoublePendulum-v0, gymnasium.make", 16, 4,
        Single(gymnasium.make("dtppo/DoublePendulum-v0", cycle_time_ms=16), 1))

    e = gymnasium.make("Reacher-v5")
    frame_skip, timestep = e.unwrapped.frame_skip, float(e.unwrapped.model.opt.timestep)
    dt = frame_skip * timestep * 1000
    add("Gymnasium MuJoCo Reacher-v5, gymnasium.make", dt, frame_skip, Single(e, 2))
    add("Gymnasium MuJoCo Reacher-v5, make_vec sync, 16 envs", dt, frame_skip,
        Vector(gymnasium.make_vec("Reacher-v5", num_envs=16, vectorization_mode="sync"), 16, 2), 16)

    e = pybullet_reacher()
    e.reset()  # the scene is made by the first reset
    dt = e.scene.timestep * e.scene.frame_skip * 1000
    add("PyBullet ReacherBulletEnv (pybullet_envs)", round(dt, 2), e.scene.frame_skip,
        Single(e, 2, limit=150, old_api=True))
    return out


def measure(seconds: float, repeats: int) -> list[dict]:
    """``repeats + 1`` rounds of one window per row (the first round a warm-up); the median
    and the range of each row's windows."""
    rows = subjects()
    rates: list[list[float]] = [[] for _ in rows]
    for r in range(repeats + 1):
        for i, (_, timer) in enumerate(rows):
            rate = timer.window(seconds)
            if r > 0:
                rates[i].append(rate)
    out = []
    for (row, _), rs in zip(rows, rates):
        rate = statistics.median(rs)
        out.append({**row, "steps_per_s": rate, "physics_steps_per_s": rate * row["physics_steps_per_step"],
                    "windows": rs})
        print(f"{row['what']:72s} {rate:10.0f} steps/s", flush=True)
    return out


def cpu_name() -> str:
    try:
        for line in open("/proc/cpuinfo", encoding="utf-8"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def table(rows: list[dict], machine: str) -> str:
    single = rows[0]["steps_per_s"]
    out = [machine, "",
           "| environment | δt (ms) | physics steps per step | steps/s (median) | range of the windows "
           "| physics steps/s | × dtppo single |",
           "|---|---|---|---|---|---|---|"]
    for r in rows:
        lo, hi = min(r["windows"]), max(r["windows"])
        out.append(f"| {r['what']} | {r['dt_ms']:g} | {r['physics_steps_per_step']} | {r['steps_per_s']:,.0f} | "
                   f"{lo:,.0f}–{hi:,.0f} | {r['physics_steps_per_s']:,.0f} | {r['steps_per_s'] / single:.2f} |")
    return "\n".join(out)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=2.0)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--out", type=pathlib.Path, default=REPO / "docs" / "python.md")
    p.add_argument("--json", type=pathlib.Path, default=REPO / "bench" / "python.json")
    a = p.parse_args()
    load = os.getloadavg()[0]
    import mujoco
    import pybullet  # noqa: F401 - fail here, before measuring, when it is missing

    machine = (f"Measured by `make bench-python` ({cpu_name()} · {os.cpu_count()} cores · load average {load:.2f} "
               f"at the start · Python {platform.python_version()} · gymnasium {gymnasium.__version__} · "
               f"mujoco {mujoco.__version__} · pybullet 3.2.7 · median of {a.repeats} windows of {a.seconds:g} s):")
    rows = measure(a.seconds, a.repeats)
    machine = machine[:-2] + f" · load average {os.getloadavg()[0]:.2f} at the end):"
    a.json.parent.mkdir(parents=True, exist_ok=True)
    a.json.write_text(json.dumps({"machine": machine, "rows": rows}, indent=1) + "\n")
    text = a.out.read_text(encoding="utf-8")
    if BEGIN not in text or END not in text:
        raise SystemExit(f"{a.out} has no bench markers ({BEGIN} … {END})")
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    a.out.write_text(f"{head}{BEGIN}\n{table(rows, machine)}\n{END}{tail}", encoding="utf-8")
    print(f"wrote {a.out} and {a.json}")


if __name__ == "__main__":
    main()
