"""Reads a folder of dtppo runs the way `tensorboard --logdir LOGDIR` does and checks that
every run folder under it (each folder holding a metrics.csv) shows as a TensorBoard run
`<folder>/tb`, with one scalar series per metrics.csv column whose steps are the rows'
`physics_steps`, each step once, and whose values are the float32 of the CSV fields.

Usage: check.py LOGDIR. Prints `ok <runs> runs <rows> rows <values> values` or exits 1 with
what differs. Used by tests/tests/tensorboard.rs with the `tensorboard` package from PyPI.
"""

import collections
import csv
import math
import os
import sys

import numpy as np
from tensorboard.backend.event_processing import event_file_loader
from tensorboard.backend.event_processing import event_multiplexer


def fail(msg):
    print(f"FAIL {msg}")
    sys.exit(1)


def same(a, b):
    return (math.isnan(a) and math.isnan(b)) or a == b


def main(logdir):
    run_dirs = sorted(
        os.path.relpath(d, logdir) for d, _, files in os.walk(logdir) if "metrics.csv" in files
    )
    if not run_dirs:
        fail(f"no metrics.csv under {logdir}")
    # Everything kept (size 0) and nothing purged: a step written twice would show twice.
    mux = event_multiplexer.EventMultiplexer(
        size_guidance={"scalars": 0}, purge_orphaned_data=False
    )
    mux.AddRunsFromDirectory(logdir)
    mux.Reload()
    runs = mux.Runs()
    want = {os.path.normpath(os.path.join(d, "tb")) for d in run_dirs}
    got = {os.path.normpath(r) for r in runs}
    if got != want:
        fail(f"TensorBoard runs {sorted(got)}, run folders {sorted(want)}")
    total_rows = total_values = 0
    for d in run_dirs:
        run = next(r for r in runs if os.path.normpath(r) == os.path.normpath(os.path.join(d, "tb")))
        with open(os.path.join(logdir, d, "metrics.csv"), newline="") as f:
            reader = csv.reader(f)
            columns = next(reader)
            rows = list(reader)
        if not rows:
            fail(f"{d}: metrics.csv has no rows")
        steps = [int(r[columns.index("physics_steps")]) for r in rows]
        tags = set(runs[run]["scalars"])
        if tags != set(columns):
            fail(f"{d}: tags {sorted(tags ^ set(columns))} are not both tags and metrics.csv columns")
        for i, col in enumerate(columns):
            events = mux.Scalars(run, col)
            if [e.step for e in events] != steps:
                fail(f"{d}: {col}: steps {[e.step for e in events]} != physics_steps {steps}")
            for e, r in zip(events, rows):
                want_value = float(np.float32(float(r[i])))
                if not same(e.value, want_value):
                    fail(f"{d}: {col} at step {e.step}: {e.value!r} != float32({r[i]}) = {want_value!r}")
                total_values += 1
        # Each file on its own: it opens with the file version, and across the run's files
        # no step is there twice.
        tb = os.path.join(logdir, d, "tb")
        seen = collections.Counter()
        for name in sorted(os.listdir(tb)):
            if "tfevents" not in name:
                continue
            events = list(event_file_loader.EventFileLoader(os.path.join(tb, name)).Load())
            if not events or events[0].file_version != "brain.Event:2":
                fail(f"{d}: {name} does not open with file_version brain.Event:2")
            seen.update(e.step for e in events if e.HasField("summary"))
        twice = sorted(s for s, n in seen.items() if n > 1)
        if twice or sorted(seen) != steps:
            fail(f"{d}: steps in the event files {sorted(seen)} (twice: {twice}), rows {steps}")
        total_rows += len(rows)
    print(f"ok {len(run_dirs)} runs {total_rows} rows {total_values} values")


if __name__ == "__main__":
    if len(sys.argv) != 2:
        fail("usage: check.py LOGDIR")
    main(sys.argv[1])
