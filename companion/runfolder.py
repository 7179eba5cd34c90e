"""Run folders: one directory per run with CSV time series, PNG figures and a JSON summary.

A run folder is created under a root (default ``./runs``) as
``<UTC timestamp>-<label>``; files are written into it atomically (a
temporary name, then a rename) so that a reader never sees half a file.
"""
from __future__ import annotations

import datetime as _dt
import json
import os
import pathlib
from typing import Iterable, Sequence

import numpy as np

__all__ = ["make_run_dir", "write_csv", "write_json", "atomic_write_text"]


def make_run_dir(root: str | os.PathLike = "runs", label: str = "run") -> pathlib.Path:
    root = pathlib.Path(root)
    stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%dT%H%M%S")
    safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in label) or "run"
    for i in range(1000):
        d = root / (f"{stamp}-{safe}" if i == 0 else f"{stamp}-{safe}-{i}")
        try:
            d.mkdir(parents=True, exist_ok=False)
            return d
        except FileExistsError:
            continue
    raise RuntimeError(f"cannot create a run folder under {root}")


def atomic_write_text(path: pathlib.Path, text: str) -> pathlib.Path:
    path = pathlib.Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)
    return path


def write_csv(path: pathlib.Path, names: Sequence[str], data: np.ndarray | Iterable[Sequence[float]]) -> pathlib.Path:
    """A header line and one row per sample, full float precision."""
    path = pathlib.Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    arr = np.asarray(data, dtype=float)
    np.savetxt(tmp, arr, delimiter=",", header=",".join(names), comments="", fmt="%.9g")
    os.replace(tmp, path)
    return path


def write_json(path: pathlib.Path, obj) -> pathlib.Path:
    return atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=False, allow_nan=True) + "\n")
