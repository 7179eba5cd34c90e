"""Benchmark of the control core (pytest-benchmark; with --benchmark-disable it runs once as a smoke test)."""
from sim_bridge.experiment import load_experiment, run_experiment


def test_bench_setpoint_experiment_adrc_gpc(benchmark):
    cfg = load_experiment("setpoint")
    run_experiment(cfg, "adrc-gpc")  # GPC designs are made once and cached
    res = benchmark(run_experiment, cfg, "adrc-gpc")
    assert abs(res.iae["x"] - 0.4397) < 1e-3


def test_bench_command_core_suite_runs():
    from sim_bridge.bench.core import bench_core
    r = bench_core(repeat=1)
    assert r["setpoint_adrc_gpc_10s"]["median_s"] > 0 and r["periods"] == 2000
    assert r["x500_inner_loops_and_physics_per_period_us"] > 0
