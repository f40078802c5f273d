"""``dtppo.read_run`` on a run folder the real learner just wrote: every column and row of
``metrics.csv`` (checked against the file's own lines), ``meta.json`` and ``config.toml``."""

from __future__ import annotations

import json
import math
import os
import subprocess

import pytest

import dtppo
from dtppo.runs import metrics_frame, rows

from conftest import need


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory, learner_bin, actor_bin):
    learner, actor = learner_bin, actor_bin
    runs = tmp_path_factory.mktemp("runs")
    run_id = f"pytest-read-run-{os.getpid()}"
    out = subprocess.run(
        [str(learner), "run", "--task", "reacher", "--total-physics-steps", "48000", "--actors", "1", "--seed", "3",
         "--runs-dir", str(runs), "--run-id", run_id, "--actor-bin", str(actor), "--quiet"],
        capture_output=True, text=True, timeout=600, check=False,
    )
    assert out.returncode == 0, out.stderr
    return runs / run_id


def test_metrics_are_the_files_columns_and_rows(run_dir):
    run = dtppo.read_run(run_dir)
    lines = (run_dir / "metrics.csv").read_text().splitlines()
    header = lines[0].split(",")
    assert list(run["metrics"]) == header
    assert len(lines) == 1 + 3, "48 000 physics steps at b 2000, k 8: three updates"
    for i, line in enumerate(lines[1:]):
        for name, text in zip(header, line.split(",")):
            got = run["metrics"][name][i]
            if text == "":
                assert got is None
            elif name in ("update", "global_step", "physics_steps", "policy_version"):
                assert type(got) is int and got == int(text), name
            else:
                assert isinstance(got, (int, float)) and (got == float(text) or math.isnan(got) and text.lower() == "nan")
    assert run["metrics"]["update"] == [1, 2, 3]
    assert run["metrics"]["global_step"] == [2000, 4000, 6000]
    assert run["metrics"]["physics_steps"][-1] == 48000
    assert rows(run["metrics"])[1]["update"] == 2 and len(rows(run["metrics"])) == 3


def test_meta_config_and_the_other_files(run_dir):
    run = dtppo.read_run(run_dir)
    assert run["meta"] == json.loads((run_dir / "meta.json").read_text())
    assert run["config"]["seed"] == 3 and run["config"]["task"] == "reacher"
    assert run["batches"]["update"] == [1, 2, 3], "one actor: one share per update"
    assert run["rejections"] is not None and all(len(v) == 0 for v in run["rejections"].values())


def test_pandas_frame_holds_the_same_numbers(run_dir):
    need("pandas")
    frame = metrics_frame(run_dir)
    assert list(frame.columns) == list(dtppo.read_run(run_dir)["metrics"])
    assert frame["global_step"].tolist() == [2000, 4000, 6000]


def test_a_folder_that_is_no_run_is_refused(tmp_path):
    with pytest.raises(FileNotFoundError, match="meta.json"):
        dtppo.read_run(tmp_path)
