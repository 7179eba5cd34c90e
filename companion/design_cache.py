"""GPC designs stored once per user, so that a process starts without designing again.

The vehicle and the companion (``adrc-sitl vehicle``, ``adrc-sitl companion``, so every ``launch``) call
:func:`enable` at start: from then on :func:`companion.control.cascade.cached_gpc_design` reads a design from
this store before it computes one, and stores what it computes.  The paper's N = 1000, Nu = 200 design costs
about 0.1 s in each process (companion.control.portable's fixed-order arithmetic); read back, about 1 ms.

- **Key**: SHA-256 over the bytes of the code that computes a design (``companion/control/gpc.py`` and
  ``portable.py``), numpy's version and the inputs (T, N, Nu, lambda, alpha as exact hexadecimal floats): any
  change of either gives another file, never a stale design.
- **File**: ``gpc-<key>.npz`` (numpy's format, no pickle): the design's arrays and a SHA-256 of their bytes.  On
  load the digest is computed again; a file that does not match (torn, altered) is designed again and
  replaced.  A stored design is the fresh design bit for bit (``tests/test_design_cache.py``).
- **Where**: ``$ADRC_SITL_CACHE`` (a folder, or ``off``), else ``$XDG_CACHE_HOME/adrc-sitl``, else
  ``~/.cache/adrc-sitl``.  A folder that cannot be written is no error: designs are computed, not stored.
"""
from __future__ import annotations

import hashlib
import os
import pathlib
import tempfile

import numpy as np

__all__ = ["DesignStore", "enable", "cache_dir", "ENV"]

ENV = "ADRC_SITL_CACHE"
_ARRAYS = ("h", "T_poly", "Q_poly", "preview_gains", "feedforward_gains")     # feedforward_gains: empty for None


def cache_dir() -> pathlib.Path | None:
    """The store's folder (None: caching is off)."""
    given = os.environ.get(ENV)
    if given is not None:
        return None if given.strip().lower() in ("off", "0", "no", "") else pathlib.Path(given)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return pathlib.Path(base) / "adrc-sitl"


def _code_digest() -> bytes:
    from companion.control import gpc, portable
    h = hashlib.sha256(np.__version__.encode())
    for mod in (gpc, portable):
        h.update(pathlib.Path(mod.__file__).read_bytes())
    return h.digest()


def _digest(arrays: dict) -> str:
    h = hashlib.sha256()
    for name in _ARRAYS:
        h.update(name.encode())
        h.update(np.ascontiguousarray(arrays[name], dtype=np.float64).tobytes())
    h.update(np.float64(arrays["P"]).tobytes())
    return h.hexdigest()


class DesignStore:
    """GPC designs in a folder (see the module docstring); :meth:`gpc` is what cached_gpc_design calls."""

    def __init__(self, folder: pathlib.Path):
        self.folder = pathlib.Path(folder)
        self._code = _code_digest()
        self.hits = self.misses = self.rejected = 0

    def path(self, T: float, N: int, Nu: int, lam: float, alpha: float) -> pathlib.Path:
        h = hashlib.sha256(self._code)
        h.update(f"gpc {float(T).hex()} {int(N)} {int(Nu)} {float(lam).hex()} {float(alpha).hex()}".encode())
        return self.folder / f"gpc-{h.hexdigest()}.npz"

    def _load(self, path: pathlib.Path, T, N, Nu, lam, alpha):
        from companion.control.gpc import GPCDesign
        try:
            with np.load(path, allow_pickle=False) as z:
                arrays = {k: z[k] for k in (*_ARRAYS, "P")}
                digest = str(z["digest"])
        except (OSError, ValueError, KeyError, EOFError):
            return None
        if digest != _digest(arrays):
            self.rejected += 1
            return None
        return GPCDesign(T=float(T), N=int(N), Nu=int(Nu), lam=float(lam), alpha=float(alpha), h=arrays["h"],
                         T_poly=tuple(float(v) for v in arrays["T_poly"]), P=float(arrays["P"]),
                         Q_poly=tuple(float(v) for v in arrays["Q_poly"]), preview_gains=arrays["preview_gains"],
                         feedforward_gains=arrays["feedforward_gains"] if arrays["feedforward_gains"].size else None)

    def _store(self, path: pathlib.Path, d) -> None:
        arrays = {"h": np.asarray(d.h, dtype=np.float64), "T_poly": np.asarray(d.T_poly, dtype=np.float64),
                  "Q_poly": np.asarray(d.Q_poly, dtype=np.float64),
                  "preview_gains": np.asarray(d.preview_gains, dtype=np.float64),
                  "feedforward_gains": np.asarray(() if d.feedforward_gains is None else d.feedforward_gains,
                                                  dtype=np.float64), "P": np.float64(d.P)}
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=self.folder, prefix=".gpc-", suffix=".npz")
            with os.fdopen(fd, "wb") as f:
                np.savez(f, digest=np.array(_digest(arrays)), **arrays)
            os.replace(tmp, path)          # atomic: a reader sees the whole file or none
        except OSError:
            try:
                os.unlink(tmp)
            except (OSError, UnboundLocalError):
                pass

    def gpc(self, T: float, N: int, Nu: int, lam: float, alpha: float, design):
        """The stored design of these inputs, or ``design(...)``'s, stored."""
        path = self.path(T, N, Nu, lam, alpha)
        got = self._load(path, T, N, Nu, lam, alpha) if path.exists() else None
        if got is not None:
            self.hits += 1
            return got
        self.misses += 1
        d = design(T, N, Nu, lam, alpha)
        self._store(path, d)
        return d


def enable() -> DesignStore | None:
    """Use the per-user store in this process (see :func:`cache_dir`); None when caching is off."""
    from companion.control import cascade
    folder = cache_dir()
    cascade.DESIGN_STORE = DesignStore(folder) if folder is not None else None
    return cascade.DESIGN_STORE
