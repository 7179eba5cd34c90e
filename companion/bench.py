"""``adrc-sitl bench``: speed of the control core, the SITL vehicle and the launcher.

Machines are noisy: every figure is the median of repeated runs, reported with
its ratio to real time.  Suites:

* ``core``: the 10 s set-point experiment with ADRC-GPC on all six channels,
  in-process (designs made once, then cached), and its parts per control period;
* ``vehicle``: :func:`sim_bridge.bench.run` (lockstep throughput, real-time jitter);
* ``launch``: :func:`companion.bench_launch.run` (lockstep launch, setpoint latency).
"""
from __future__ import annotations

import argparse
import importlib
import statistics
import sys
import time

__all__ = ["add_arguments", "run", "bench_core", "SUITES"]

SUITES = {
    "core": ("companion.bench", "bench_core"),
    "vehicle": ("sim_bridge.bench", "run"),
    "launch": ("companion.bench_launch", "run"),
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--suite", choices=tuple(SUITES), action="append", help="run only this suite (repeatable)")
    p.add_argument("--repeat", type=int, default=15, help="repetitions per figure (default 15)")
    p.add_argument("--json", action="store_true", help="print the results as one JSON object")


def _median_time(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def bench_core(repeat: int = 15) -> dict:
    from companion.control.cascade import AttitudeController, PositionController
    from companion.experiment import load_experiment, run_experiment
    from sim_bridge.dynamics import QuadrotorDynamics

    cfg = load_experiment("setpoint")
    run_experiment(cfg, "adrc-gpc")  # designs the GPC laws once (cached)
    wall = _median_time(lambda: run_experiment(cfg, "adrc-gpc"), repeat)
    periods = int(round(cfg.duration / cfg.control.T))

    dyn = QuadrotorDynamics(cfg.vehicle, physics_dt=cfg.physics_dt)
    dyn.reset((1.0, 1.0, 1.0), (0.05, -0.05, 0.3))

    def physics():
        for _ in range(200):
            dyn.advance((9.8, 0.1, -0.1, 0.05), cfg.control.T)

    pos = PositionController(cfg.control.position, cfg.control.T)
    att = AttitudeController(cfg.control.attitude, cfg.control.T)
    pos.reset(1.0, 1.0, 1.0)
    att.reset(0.0, 0.0, 0.0)

    def control():
        for _ in range(200):
            _, p, t = pos.step((0.0, 0.0, 0.0), (1.0, 1.0, 1.0, 0.0))
            att.step((p, t, 1.0), (0.0, 0.0, 0.0))

    per_phys = _median_time(physics, repeat) / 200
    per_ctrl = _median_time(control, repeat) / 200
    return {
        "setpoint_adrc_gpc_10s": {"median_s": wall, "realtime_factor": cfg.duration / wall,
                                  "target_s": 0.050, "meets_target": wall <= 0.050},
        "physics_per_period_us": per_phys * 1e6,
        "control_both_loops_per_period_us": per_ctrl * 1e6,
        "periods": periods,
        "repeat": repeat,
    }


def _resolve(name: str):
    module, func = SUITES[name]
    try:
        return getattr(importlib.import_module(module), func)
    except (ModuleNotFoundError, AttributeError):
        return None


def _flatten(prefix: str, obj, rows: list) -> None:
    if isinstance(obj, dict):
        for k, v in obj.items():
            _flatten(f"{prefix}.{k}" if prefix else k, v, rows)
    else:
        rows.append((prefix, obj))


def run(args) -> int:
    suites = args.suite or list(SUITES)
    results = {}
    for name in suites:
        fn = _resolve(name)
        if fn is None:
            results[name] = {"skipped": "not available in this build"}
            continue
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
