"""The same designs and flights, to the last byte, under every BLAS kernel, BLAS thread count and SIMD path.

Each setting is a process of its own (numpy reads these variables when it is imported), running
``tests/fingerprint.py``; the fingerprints are SHA-256 digests of bytes, so equal means bit-identical.
OpenBLAS's Prescott, Sandybridge and Haswell kernels run on any x86-64 with AVX2; ``NPY_DISABLE_CPU_FEATURES
=X86_V3`` makes numpy take its SSE loops instead of its AVX2 ones (the nearest this host comes to a host
without them).  The whole matrix with every part: ``docs/architecture.md``, "Results that do not depend on
the machine".
"""
from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor

import pytest

HERE = pathlib.Path(__file__).parent
KERNELS = [{"OPENBLAS_CORETYPE": c, "OPENBLAS_NUM_THREADS": t} for c in ("Prescott", "Sandybridge", "Haswell")
           for t in ("1", "2")] + [{"NPY_DISABLE_CPU_FEATURES": "X86_V3", "OPENBLAS_NUM_THREADS": "1"}]
# Which parts fly under which settings: every setting designs and flies the in-process experiments; the
# 200-draw Monte Carlo and the previewing circle-track flight under the settings farthest apart (Prescott on one
# thread, Haswell on two, numpy's SSE loops), the two launches under Prescott on one thread; each against the
# host's own choice.
PLAN = [(k, "designs,experiments" + (",montecarlo,tracking" if i in (0, 5, 6) else "")
         + (",launch-setpoint,launch-circle" if i == 0 else "")) for i, k in enumerate(KERNELS)]
PLAN.append(({}, "designs,experiments,montecarlo,tracking,launch-setpoint,launch-circle"))


def _fingerprint(setting: dict, parts: str, cwd) -> dict:
    env = {k: v for k, v in os.environ.items()
           if k not in ("OPENBLAS_CORETYPE", "OPENBLAS_NUM_THREADS", "NPY_DISABLE_CPU_FEATURES", "OMP_NUM_THREADS")}
    env.update(setting)
    env["ADRC_SITL_CACHE"] = "off"        # each setting designs for itself (the launches included)
    out = subprocess.run([sys.executable, str(HERE / "fingerprint.py"), "--parts", parts], env=env, cwd=cwd,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, f"{setting}: {out.stderr[-2000:]}"
    return json.loads(out.stdout)


@pytest.fixture(scope="module")
def fingerprints(tmp_path_factory):
    cwd = tmp_path_factory.mktemp("fingerprints")
    with ThreadPoolExecutor(2) as pool:
        results = list(pool.map(lambda sp: _fingerprint(sp[0], sp[1], cwd), PLAN))
    return list(zip((s for s, _ in PLAN), results))


@pytest.mark.slow
def test_every_kernel_thread_count_and_simd_path_gives_the_same_bytes(fingerprints):
    reference = fingerprints[-1][1]            # the host's own choice (nothing set)
    assert set(reference) == {"designs", "experiments", "montecarlo", "tracking", "launch-setpoint",
                              "launch-circle"}
    for setting, fp in fingerprints[:-1]:
        for part, digest in fp.items():
            assert digest == reference[part], f"{part} differs under {setting}"
    covered = {p for _, fp in fingerprints[:-1] for p in fp}
    assert covered == set(reference)


def test_the_fingerprint_tells_a_different_design_apart():
    """The check can fail: a change of lambda in its 12th digit changes the designs' fingerprint."""
    sys.path.insert(0, str(HERE))
    try:
        import fingerprint
    finally:
        sys.path.remove(str(HERE))
    from companion.control.gpc import design_gpc
    a = design_gpc(0.005, 1000, 200, 1e-4, 0.4)
    b = design_gpc(0.005, 1000, 200, 1e-4 * (1 + 1e-12), 0.4)
    assert fingerprint._digest(a.h.tobytes()) != fingerprint._digest(b.h.tobytes())
    assert fingerprint._digest(a.h.tobytes()) == fingerprint._digest(design_gpc(0.005, 1000, 200, 1e-4, 0.4).h.tobytes())
