"""The per-user store of GPC designs (companion.design_cache): a stored design is the fresh one bit for bit, a
damaged file is designed again, any input or code change is another key, and a launch's processes use it."""
from __future__ import annotations

import numpy as np
import pytest

from companion import design_cache
from companion.control import cascade
from companion.control.gpc import design_gpc

ARGS = (0.005, 1000, 200, 1e-4, 0.4)      # the paper's design (Table 1's GPC)


def _same(a, b) -> bool:
    return (a.h.tobytes() == b.h.tobytes() and a.preview_gains.tobytes() == b.preview_gains.tobytes()
            and a.feedforward_gains.tobytes() == b.feedforward_gains.tobytes()
            and np.float64(a.P).tobytes() == np.float64(b.P).tobytes()
            and np.array(a.T_poly).tobytes() == np.array(b.T_poly).tobytes()
            and np.array(a.Q_poly).tobytes() == np.array(b.Q_poly).tobytes()
            and (a.T, a.N, a.Nu, a.lam, a.alpha) == (b.T, b.N, b.Nu, b.lam, b.alpha))


def test_a_stored_design_is_the_fresh_design_bit_for_bit(tmp_path):
    store = design_cache.DesignStore(tmp_path)
    fresh = design_gpc(*ARGS)
    first = store.gpc(*ARGS, design_gpc)
    again = design_cache.DesignStore(tmp_path).gpc(*ARGS, lambda *a: pytest.fail("designed again"))
    assert store.misses == 1 and _same(first, fresh) and _same(again, fresh)
    assert len(list(tmp_path.glob("gpc-*.npz"))) == 1


def test_a_damaged_file_is_designed_again_and_replaced(tmp_path):
    store = design_cache.DesignStore(tmp_path)
    store.gpc(*ARGS, design_gpc)
    path = store.path(*ARGS)
    with np.load(path) as z:
        arrays = {k: z[k].copy() for k in z.files}
    arrays["h"][7] = np.nextafter(arrays["h"][7], 1.0)          # one bit of one gain
    with open(path, "wb") as f:
        np.savez(f, **arrays)
    s2 = design_cache.DesignStore(tmp_path)
    got = s2.gpc(*ARGS, design_gpc)
    assert s2.rejected == 1 and s2.misses == 1 and _same(got, design_gpc(*ARGS))
    path.write_bytes(b"not a numpy file")
    s3 = design_cache.DesignStore(tmp_path)
    assert _same(s3.gpc(*ARGS, design_gpc), design_gpc(*ARGS)) and s3.misses == 1
    assert design_cache.DesignStore(tmp_path).gpc(*ARGS, lambda *a: pytest.fail("designed again")) is not None


def test_every_input_and_the_code_are_in_the_key(tmp_path, monkeypatch):
    store = design_cache.DesignStore(tmp_path)
    lam = ARGS[3]
    keys = {store.path(*ARGS), store.path(0.005, 1000, 200, np.nextafter(lam, 1.0), 0.4),
            store.path(0.005, 1000, 199, lam, 0.4), store.path(0.005, 999, 200, lam, 0.4),
            store.path(0.005, 1000, 200, lam, 0.41), store.path(0.004, 1000, 200, lam, 0.4)}
    assert len(keys) == 6
    monkeypatch.setattr(design_cache, "_code_digest", lambda: b"another version of gpc.py")
    assert design_cache.DesignStore(tmp_path).path(*ARGS) != store.path(*ARGS)


def test_where_the_store_is_and_an_unwritable_one(tmp_path, monkeypatch):
    monkeypatch.setenv(design_cache.ENV, "off")
    assert design_cache.cache_dir() is None
    monkeypatch.setenv(design_cache.ENV, str(tmp_path / "c"))
    assert design_cache.cache_dir() == tmp_path / "c"
    monkeypatch.delenv(design_cache.ENV)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert design_cache.cache_dir() == tmp_path / "xdg" / "adrc-sitl"
    blocked = tmp_path / "file"
    blocked.write_text("a file where the folder would be")
    d = design_cache.DesignStore(blocked / "sub").gpc(*ARGS, design_gpc)     # no error: computed, not stored
    assert _same(d, design_gpc(*ARGS))


def test_enable_routes_the_cascades_designs_through_the_store(tmp_path, monkeypatch):
    monkeypatch.setenv(design_cache.ENV, str(tmp_path))
    monkeypatch.setattr(cascade, "DESIGN_STORE", None)
    cascade.cached_gpc_design.cache_clear()
    try:
        store = design_cache.enable()
        d = cascade.cached_gpc_design(0.005, 300, 30, 1e-3, 0.5)
        assert store.misses == 1 and store.path(0.005, 300, 30, 1e-3, 0.5).exists()
        assert _same(d, design_gpc(0.005, 300, 30, 1e-3, 0.5))
    finally:
        cascade.cached_gpc_design.cache_clear()


def test_a_launch_designs_once_and_flies_the_same_from_the_store(tmp_path):
    """Three launches of the paper set-point: the store off, then cold (both processes design and store), then
    warm (both read, nothing written): the same flight to the last bit."""
    import os
    import subprocess
    import sys
    flights, files = [], []
    store = tmp_path / "store"
    for setting in ("off", str(store), str(store)):
        env = dict(os.environ, **{design_cache.ENV: setting})
        out = subprocess.run([sys.executable, "-c", "import sys, fingerprint; sys.stdout.buffer.write("
                              "fingerprint.launch('setpoint'))"], env=env, capture_output=True, timeout=120,
                             cwd=os.path.dirname(__file__))
        assert out.returncode == 0, out.stderr[-2000:]
        flights.append(out.stdout)
        files.append({p.name: p.stat().st_mtime_ns for p in store.glob("gpc-*.npz")})
    assert flights[0] == flights[1] == flights[2] and len(flights[0]) > 10000
    assert files[0] == {} and 1 <= len(files[1]) <= 2 and files[2] == files[1]     # attitude and position loops
