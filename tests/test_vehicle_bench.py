"""Benchmarks of the vehicle over real UDP (pytest-benchmark; the figures are in extra_info).

With ``--benchmark-disable`` (the default suite) each runs once on a short run, as a smoke test;
``pytest tests/test_vehicle_bench.py --benchmark-enable`` or ``python -m sim_bridge.bench.vehicle`` measures.
"""
from __future__ import annotations

from sim_bridge.bench.vehicle import bench_lockstep, bench_realtime_jitter


def test_bench_lockstep_speed(benchmark):
    full = not benchmark.disabled
    res = benchmark.pedantic(bench_lockstep, kwargs={"periods": 6000 if full else 600, "repeats": 3 if full else 1},
                             rounds=1, iterations=1)
    benchmark.extra_info.update(res)
    assert res["periods_per_s_median"] > 0 and len(res["periods_per_s_all"]) == (3 if full else 1)


def test_bench_realtime_odometry_jitter(benchmark):
    full = not benchmark.disabled
    res = benchmark.pedantic(bench_realtime_jitter, kwargs={"seconds": 10.0 if full else 1.0}, rounds=1, iterations=1)
    benchmark.extra_info.update(res)
    assert res["samples"] > 50 and 4.0 < res["period_median_ms"] < 6.0
