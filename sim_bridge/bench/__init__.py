"""``adrc-sitl bench``: speed of the control core, the SITL vehicle and the launcher.

Machines are noisy: every figure is the median of repeated runs, reported with
its ratio to real time.  Suites:

* ``core``: the 10 s set-point experiment with ADRC-GPC on all six channels,
  in-process (designs made once, then cached), and its parts per control period;
* ``vehicle``: :func:`sim_bridge.bench.vehicle.run` (lockstep throughput, real-time jitter);
* ``launch``: :func:`sim_bridge.bench.launch.run` (lockstep launch, setpoint latency);
* ``batch``: :func:`sim_bridge.bench.batch.bench_batch` (vehicle-steps per second of the batch simulator at
  N = 1 .. 10000 against the scalar runner, memory at N = 10000; on request).
"""
from __future__ import annotations

import argparse
import importlib
import statistics
import sys
import time

__all__ = ["add_arguments", "run", "median_time", "percentile", "SUITES", "DEFAULT_SUITES"]

SUITES = {
    "core": ("sim_bridge.bench.core", "bench_core"),
    "vehicle": ("sim_bridge.bench.vehicle", "run"),
    "launch": ("sim_bridge.bench.launch", "run"),
    "link": ("sim_bridge.bench.link", "grid"),
    "batch": ("sim_bridge.bench.batch", "bench_batch"),
}
DEFAULT_SUITES = ("core", "vehicle", "launch")   # link: about 3 minutes of real-time flights, on request; batch too


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--suite", choices=tuple(SUITES), action="append",
                   help=f"run only this suite (repeatable; default: {', '.join(DEFAULT_SUITES)})")
    p.add_argument("--repeat", type=int, default=15, help="repetitions per figure (default 15)")
    p.add_argument("--json", action="store_true", help="print the results as one JSON object")


def median_time(fn, repeat: int) -> float:
    """Median wall time of ``repeat`` calls of ``fn``, s."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def percentile(values, p: float) -> float:
    """The ``p`` quantile (0..1) of ``values`` as the nearest rank (NaN for none)."""
    v = sorted(values)
    return v[min(len(v) - 1, int(round(p * (len(v) - 1))))] if v else float("nan")


def _resolve(name: str):
    module, func = SUITES[name]
    return getattr(importlib.import_module(module), func)


def _flatten(prefix: str, obj, rows: list) -> None:
    if isinstance(obj, dict):
        for k, v in obj.items():
            _flatten(f"{prefix}.{k}" if prefix else k, v, rows)
    else:
        rows.append((prefix, obj))


def run(args) -> int:
    suites = args.suite or list(DEFAULT_SUITES)
    results = {}
    for name in suites:
        fn = _resolve(name)
        print(f"bench {name} ...", file=sys.stderr, flush=True)
        results[name] = fn(repeat=args.repeat)
    if args.json:
        from companion.runfolder import dumps
        print(dumps(results))
        return 0
    rows = []
    _flatten("", results, rows)
    width = max(len(k) for k, _ in rows)
    for k, v in rows:
        print(f"{k:<{width}s}  {v:.6g}" if isinstance(v, float) else f"{k:<{width}s}  {v}")
    return 0
