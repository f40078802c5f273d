"""A run folder (``runs/<id>/``, written by ``learner run``) as plain Python structures.

``read_run(path)`` gives a dict::

    {"path": "runs/<id>",
     "meta": {...},                 # meta.json as parsed
     "config": {...},               # config.toml (None if absent)
     "metrics": {"update": [1, 2, ...], "charts/episodic_return": [...], ...},
     "batches": {...}, "rejections": {...}}   # the other CSVs, likewise (None if absent)

Every CSV is a dict of columns, each a list: ``int`` where the field is a whole number,
``float`` where it is a number (``NaN`` included), ``None`` where it is empty, else the text.
``rows(columns)`` turns one into a list of dicts; ``metrics_frame(path)`` gives
``metrics.csv`` as a pandas DataFrame when pandas is installed.
"""

from __future__ import annotations

import csv
import json
import os
import tomllib
from typing import Any

Columns = dict[str, list[Any]]


def _value(text: str) -> Any:
    if text == "":
        return None
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


def read_csv(path: str | os.PathLike[str]) -> Columns:
    """A CSV file with a header row as ``{column: [value, ...]}`` in file order."""
    with open(path, newline="", encoding="utf-8") as f:
        reader = csv.reader(f)
        header = next(reader, None)
        if header is None:
            raise ValueError(f"{os.fspath(path)}: empty file, expected a header row")
        cols: Columns = {name: [] for name in header}
        for line, row in enumerate(reader, start=2):
            if len(row) != len(header):
                raise ValueError(f"{os.fspath(path)}:{line}: {len(row)} fields, the header has {len(header)}")
            for name, text in zip(header, row):
                cols[name].append(_value(text))
    return cols


def rows(columns: Columns) -> list[dict[str, Any]]:
    """``{column: [values]}`` as a list of ``{column: value}``, one per row."""
    names = list(columns)
    n = len(columns[names[0]]) if names else 0
    return [{name: columns[name][i] for name in names} for i in range(n)]


def read_run(path: str | os.PathLike[str]) -> dict[str, Any]:
    """``meta.json``, ``config.toml``, ``metrics.csv``, ``batches.csv`` and ``rejections.csv``
    of a run folder. ``meta.json`` and ``metrics.csv`` must exist."""
    root = os.fspath(path)
    for required in ("meta.json", "metrics.csv"):
        if not os.path.isfile(os.path.join(root, required)):
            raise FileNotFoundError(f"{root} is not a run folder: it has no {required}")
    with open(os.path.join(root, "meta.json"), encoding="utf-8") as f:
        meta = json.load(f)
    config = None
    if os.path.isfile(os.path.join(root, "config.toml")):
        with open(os.path.join(root, "config.toml"), "rb") as f:
            config = tomllib.load(f)

    def optional(name: str) -> Columns | None:
        p = os.path.join(root, name)
        return read_csv(p) if os.path.isfile(p) else None

    return {
        "path": root,
        "meta": meta,
        "config": config,
        "metrics": read_csv(os.path.join(root, "metrics.csv")),
        "batches": optional("batches.csv"),
        "rejections": optional("rejections.csv"),
    }


def metrics_frame(path: str | os.PathLike[str]):
    """``metrics.csv`` of a run folder as a ``pandas.DataFrame`` (needs pandas)."""
    try:
        import pandas
    except ImportError as e:  # pragma: no cover - depends on the installation
        raise ImportError("metrics_frame needs pandas: pip install pandas") from e
    return pandas.DataFrame(read_run(path)["metrics"])
