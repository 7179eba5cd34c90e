"""The suite runs on two worker processes (pytest-xdist, ``-n auto`` in pyproject.toml), one file per worker at a
time (``--dist loadfile``, so a module's expensive fixtures are computed once).  Every test opens its own ports
(port 0 or instance offsets of its own) and ends the processes it starts, so two files run side by side; more
workers than two would load the real-time flights' hosts beyond what their timing checks assume."""
from __future__ import annotations

import os
import pathlib

import pytest

WORKERS = 2


def pytest_xdist_auto_num_workers(config):
    try:
        cpus = len(os.sched_getaffinity(0))
    except AttributeError:          # not on Linux
        cpus = os.cpu_count() or 1
    return max(1, min(WORKERS, cpus))


def pytest_configure(config):
    """The launches' design store (companion.design_cache) in a folder of this run, not the user's own cache; the
    workers inherit it from the controller."""
    import tempfile
    from companion.design_cache import ENV
    if ENV not in os.environ and not hasattr(config, "workerinput"):
        os.environ[ENV] = config._design_cache = tempfile.mkdtemp(prefix="adrc-sitl-designs-")


def pytest_unconfigure(config):
    import shutil
    folder = getattr(config, "_design_cache", None)
    if folder:
        shutil.rmtree(folder, ignore_errors=True)


@pytest.fixture
def x500_speed_design(tmp_path):
    """The x500 design's first step (objective speed: omega_o 1 rad/s, Nu 5, alpha 0.44, the limits clipped after
    the law; companion/airframes/x500.yaml's header), as a parameter file over the shipped one."""
    import yaml
    d = yaml.safe_load((pathlib.Path(__file__).resolve().parents[1] / "companion/airframes/x500.yaml").read_text())
    d["position"]["eso"]["omega_o"] = 1.0
    d["position"]["gpc"].update({"Nu": 5, "alpha": 0.44, "constraints": "none"})
    path = tmp_path / "speed.yaml"
    path.write_text(yaml.safe_dump(d))
    return path
