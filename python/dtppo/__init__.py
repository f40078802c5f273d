"""dtppo for Python: the Rust actor's environments as Gymnasium environments, Eq. (1) and
run folders.

Importing the package registers ``dtppo/Reacher-v0`` and ``dtppo/DoublePendulum-v0``::

    import gymnasium, dtppo
    env = gymnasium.make("dtppo/Reacher-v0", cycle_time_ms=16, dynamics="geometry")
    envs = gymnasium.make_vec("dtppo/Reacher-v0", num_envs=16, cycle_time_ms=4)
    dtppo.hparams(cycle_time_ms=4, scheme="dt-aware", task="reacher")
    run = dtppo.read_run("runs/<id>")
"""

from dtppo._native import Env as NativeEnv, VecEnv as NativeVecEnv, hparams
from dtppo.envs import DoublePendulumEnv, DtppoEnv, ReacherEnv, register_envs
from dtppo.runs import read_run
from dtppo.vector import DoublePendulumVectorEnv, DtppoVectorEnv, ReacherVectorEnv

__all__ = [
    "DoublePendulumEnv",
    "DoublePendulumVectorEnv",
    "DtppoEnv",
    "DtppoVectorEnv",
    "NativeEnv",
    "NativeVecEnv",
    "ReacherEnv",
    "ReacherVectorEnv",
    "hparams",
    "read_run",
]

register_envs()
