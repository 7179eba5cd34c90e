"""The ``batch`` benchmark suite: vehicle-steps per second of the batch simulator against the scalar runner.

One vehicle-step is one control period (T = 5 ms) of one vehicle: both loops (eq. (3)-(6) and the
attitude loop, ADRC-GPC on all six channels) and eq. (1) by RK4 over five physics steps.  Flown: the
paper's set-point experiment on the paper profile, vehicles drawn within +-20 % (m, kf, J), for N = 1,
100, 1000 and 10000 at once (:func:`sim_bridge.batch.fly_batch`), the same draws split over two
processes at N = 1000 (two cores), and the scalar in-process runner
(:func:`sim_bridge.experiment.run_experiment`) in the same run.  ``memory_mb_n10000`` is the peak of
the memory numpy and Python allocate while flying 10000 vehicles (tracemalloc).

Keys (stable): ``vehicle_steps_per_s`` (``n1``, ``n100``, ``n1000``, ``n10000``),
``two_processes_vehicle_steps_per_s_n1000``, ``scalar_vehicle_steps_per_s``, ``speedup_n1000`` (batch
at N = 1000 over the scalar runner), ``two_processes_speedup_n1000``, ``memory_mb_n10000``,
``target_vehicle_steps_per_s_n1000``, ``meets_target`` (the better of one and two processes at
N = 1000), ``target_speedup``, ``meets_speedup`` (likewise), ``periods``, ``repeat``.
"""
from __future__ import annotations

import dataclasses
import multiprocessing
import time
import tracemalloc

from sim_bridge.bench import median_time

__all__ = ["bench_batch"]

SIZES = (1, 100, 1000, 10000)
TARGET_STEPS_PER_S = 1.0e6
TARGET_SPEEDUP = 20.0


def _setup(duration: float):
    from sim_bridge.batch import case_for
    from sim_bridge.montecarlo import draw_vehicles
    return case_for("setpoint", "paper", duration=duration), draw_vehicles(max(SIZES), 0.2, 2026)


def _half(args):
    """One process's share at N = 1000 (the second core): fly it, return its wall time."""
    start, stop, duration = args
    from sim_bridge.montecarlo import fly_chunk
    case, pa = _setup(duration)
    fly_chunk(case, "adrc-gpc", pa[:, start:start + 2], 2026, start)          # warm (designs, imports)
    t0 = time.perf_counter()
    fly_chunk(case, "adrc-gpc", pa[:, start:stop], 2026, start)
    return time.perf_counter() - t0


def bench_batch(repeat: int = 15) -> dict:
    from sim_bridge.batch import fly_batch
    from sim_bridge.experiment import run_experiment
    from sim_bridge.montecarlo import noise_seeds
    repeat = max(1, min(repeat, 3))           # the figures are long runs already
    duration = 1.0
    case, pa = _setup(duration)
    periods = case.periods
    fly_batch(case, "adrc-gpc", pa[:, :2], noise_seeds(2026, 0, 2))      # designs made once
    rates = {}
    for n in SIZES:
        sub, seeds = pa[:, :n], noise_seeds(2026, 0, n)
        wall = median_time(lambda sub=sub, seeds=seeds: fly_batch(case, "adrc-gpc", sub, seeds),
                           repeat if n < 10000 else 1)
        rates[f"n{n}"] = n * periods / wall
    tracemalloc.start()
    fly_batch(case, "adrc-gpc", pa[:, :10000], noise_seeds(2026, 0, 10000))
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()

    ctx = multiprocessing.get_context("fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn")
    with ctx.Pool(2) as pool:
        walls = [max(pool.map(_half, [(0, 500, duration), (500, 1000, duration)])) for _ in range(repeat)]
    two = 1000 * periods / sorted(walls)[len(walls) // 2]

    exp = case.experiment
    exp = dataclasses.replace(exp, spec=dataclasses.replace(exp.spec, duration=duration))
    run_experiment(exp, "adrc-gpc")
    scalar = periods / median_time(lambda: run_experiment(exp, "adrc-gpc"), max(repeat, 5))
    best = max(rates["n1000"], two)
    return {
        "vehicle_steps_per_s": rates,
        "two_processes_vehicle_steps_per_s_n1000": two,
        "scalar_vehicle_steps_per_s": scalar,
        "speedup_n1000": rates["n1000"] / scalar,
        "two_processes_speedup_n1000": two / scalar,
        "memory_mb_n10000": peak / 1e6,
        "target_vehicle_steps_per_s_n1000": TARGET_STEPS_PER_S,
        "meets_target": best >= TARGET_STEPS_PER_S,
        "target_speedup": TARGET_SPEEDUP,
        "meets_speedup": best / scalar >= TARGET_SPEEDUP,
        "periods": periods,
        "repeat": repeat,
    }
