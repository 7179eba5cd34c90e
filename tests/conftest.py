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
