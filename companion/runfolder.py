"""Run folders: one directory per run with CSV time series, PNG figures and a JSON summary.

A run folder is created under a root (default ``./runs``) as
``<UTC timestamp>-<label>``; files are written into it atomically (a
temporary name, then a rename) so that a reader never sees half a file.
"""
from __future__ import annotations

import datetime as _dt
import json
import math
import os
import tempfile
import pathlib
from typing import Iterable, Sequence

import numpy as np

__all__ = ["check_writable", "make_run_dir", "write_csv", "write_json", "atomic_write_text", "json_safe", "dumps"]


def check_writable(flag: str, path) -> None:
    """A file a command will write: its folder must exist and accept files (the file is not created).

    Raises :class:`companion.cli.UsageError` naming the flag and the path; ``path`` None passes.
    """
    from companion.cli import UsageError
    if not path:
        return
    p = pathlib.Path(path)
    if p.is_dir():
        raise UsageError(f"{flag} {path}: is a directory; give a file name")
    parent = p.parent if str(p.parent) else pathlib.Path(".")
    if not parent.is_dir():
        raise UsageError(f"{flag} {path}: folder {parent} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise UsageError(f"{flag} {path}: folder {parent} is not writable")
    if p.exists() and not os.access(p, os.W_OK):
        raise UsageError(f"{flag} {path}: the file exists and is not writable")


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
        except OSError as exc:
            from companion.cli import UsageError
            raise UsageError(f"--out {root}: cannot create a run folder: {exc.strerror or exc}") from None
    raise RuntimeError(f"cannot create a run folder under {root}")


def atomic_write_text(path: pathlib.Path, text: str, mode: int = 0o644, check=None) -> pathlib.Path:
    """Write ``text`` to ``path`` all at once: a temporary file beside it (created with ``mode``), then
    ``check(temporary path)`` if given (raise to refuse it), then a rename; on any failure the temporary
    file is removed and ``path`` is unchanged."""
    path = pathlib.Path(path)
    parent = path.parent if str(path.parent) else pathlib.Path(".")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=parent)
    try:
        os.fchmod(fd, mode)
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        if check is not None:
            check(tmp)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return path


def write_csv(path: pathlib.Path, names: Sequence[str], data: np.ndarray | Iterable[Sequence[float]]) -> pathlib.Path:
    """A header line and one row per sample, full float precision."""
    path = pathlib.Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    arr = np.asarray(data, dtype=float)
    np.savetxt(tmp, arr, delimiter=",", header=",".join(names), comments="", fmt="%.9g")
    os.replace(tmp, path)
    return path


def json_safe(obj):
    """``obj`` with every non-finite float (NaN, inf) replaced by None, so strict JSON parsers read it."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    return obj


def dumps(obj, **kw) -> str:
    """Strict JSON text (non-finite numbers as null)."""
    return json.dumps(json_safe(obj), allow_nan=False, **kw)


def write_json(path: pathlib.Path, obj) -> pathlib.Path:
    return atomic_write_text(path, dumps(obj, indent=2) + "\n")
