"""``dtppo.hparams`` is ``learner hparams``: the same b, m, γ, λ (and every other key of
its ``--json`` rows), to the last bit, for every task, scheme and cycle time tried, and
with other config keys given."""

from __future__ import annotations

import json
import subprocess

import pytest

import dtppo

SCHEMES = ["default", "dt-aware", "dt-aware-always-exp", "dt-aware-fixed-gamma"]


def cli(learner, **flags) -> list[dict]:
    args = [str(learner), "hparams", "--json"]
    for key, value in flags.items():
        args += [f"--{key.replace('_', '-')}", str(value)]
    out = subprocess.run(args, capture_output=True, text=True, timeout=120, check=False)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


@pytest.mark.parametrize(
    ("task", "dts"),
    [("reacher", [2, 4, 6, 8, 16, 32, 64, 128]), ("double-pendulum", [4, 8, 16, 32, 64]), ("ur-reacher-2", [10, 40, 80])],
)
def test_every_scheme_and_cycle_time_matches_the_cli(learner_bin, task, dts):
    for dt in dts:
        rows = cli(learner_bin, task=task, cycle_time_ms=dt)
        assert [r["scheme"] for r in rows] == SCHEMES
        for row in rows:
            got = dtppo.hparams(cycle_time_ms=dt, scheme=row["scheme"], task=task)
            assert got == row, f"{task} δt {dt} {row['scheme']}"


def test_other_config_keys_reach_the_rule_as_the_cli_flags_do(learner_bin):
    base = {"batch_size": 1000, "minibatch_size": 64, "gamma": 0.98, "gae_lambda": 0.9, "ref_cycle_time_ms": 8.0}
    rows = cli(learner_bin, task="reacher", cycle_time_ms=2, **base)
    for row in rows:
        assert dtppo.hparams(cycle_time_ms=2, scheme=row["scheme"], task="reacher", **base) == row
    # And they change the answer (the comparison above is not between defaults).
    assert dtppo.hparams(cycle_time_ms=2, **base) != dtppo.hparams(cycle_time_ms=2)


def test_eq_1_at_a_glance():
    # b and m scale with δt0/δt; γ = min(γ, γ^(δt/δt0)) only drops for δt > δt0.
    h = dtppo.hparams(cycle_time_ms=4, scheme="dt-aware", task="reacher")
    assert (h["batch_size"], h["minibatch_size"], h["gamma"], h["gae_lambda"]) == (8000, 200, 0.99, 0.95)
    h = dtppo.hparams(cycle_time_ms=32, scheme="dt-aware", task="reacher")
    assert (h["batch_size"], h["minibatch_size"], h["gamma"], h["gae_lambda"]) == (1000, 25, 0.99**2, 0.95**2)


def test_invalid_input_is_refused_with_the_cli_message(learner_bin):
    out = subprocess.run(
        [str(learner_bin), "hparams", "--cycle-time-ms", "5"], capture_output=True, text=True, timeout=120, check=False
    )
    assert out.returncode != 0
    with pytest.raises(ValueError) as e:
        dtppo.hparams(cycle_time_ms=5)
    assert "cycle_time_ms" in str(e.value) and str(e.value) in out.stderr
    with pytest.raises(ValueError, match="scheme"):
        dtppo.hparams(cycle_time_ms=16, scheme="dt-awful")
    with pytest.raises(ValueError, match="unknown task"):
        dtppo.hparams(cycle_time_ms=16, task="cartpole")
