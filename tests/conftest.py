"""The suite runs on two worker processes (pytest-xdist, ``-n auto`` in pyproject.toml), one file per worker at a
time (``--dist loadfile``, so a module's expensive fixtures are computed once).  Every test opens its own ports
(port 0 or instance offsets of its own) and ends the processes it starts, so two files run side by side; more
workers than two would load the real-time flights' hosts beyond what their timing checks assume."""
from __future__ import annotations

import os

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
