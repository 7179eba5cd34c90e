"""The suite runs on two worker processes (pytest-xdist, ``-n auto`` in pyproject.toml), one file per worker at a
time (``--dist loadfile``, so a module's expensive fixtures are computed once).  Every test opens its own ports
(port 0 or instance offsets of its own) and ends the processes it starts, so two files run side by side; more
workers than two would load the real-time flights' hosts beyond what their timing checks assume."""
from __future__ import annotations

import os

WORKERS = 2
# The longest files first (their test time in a full run, longest first), so that the two workers do not end
# with one of them idle while the other runs a long file begun late: files go to the workers in this order
# (``--no-loadscope-reorder`` in pyproject.toml; by default xdist orders files by their number of tests, which
# put the few long tests of these files last).
LONGEST_FIRST = ("test_missiontest.py", "test_x500.py", "test_airframes.py", "test_montecarlo.py",
                 "test_launch.py", "test_px4_tools.py", "test_readme_differences.py", "test_machine_independence.py",
                 "test_identify.py", "test_fuzz.py", "test_netem.py", "test_experiments.py", "test_companion_stall.py",
                 "test_feedforward.py", "test_signing.py", "test_wire.py")


def pytest_xdist_auto_num_workers(config):
    try:
        cpus = len(os.sched_getaffinity(0))
    except AttributeError:          # not on Linux
        cpus = os.cpu_count() or 1
    return max(1, min(WORKERS, cpus))


def pytest_collection_modifyitems(session, config, items):
    """Files in :data:`LONGEST_FIRST`'s order, then the others as collected; tests keep their order in a file."""
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    order = {id(item): i for i, item in enumerate(items)}
    items.sort(key=lambda item: (rank.get(item.path.name, len(rank)), order[id(item)]))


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
