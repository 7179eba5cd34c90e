"""Speed of ``adrc-sitl launch``: the 10 s set-point mission in lockstep, and setpoint latency in real time.

* lockstep: wall time of the flight (mission start to mission end, as the
  companion stamps them) for the paper's 10 s set-point experiment, its ratio
  to real time (target: 0.2 s or less, 50x) and to the in-process run of the
  same experiment measured between the launches (target: 4 or less), and the
  processes' start-up (launch to first mission step) reported separately;
* real time: how long the companion takes to answer each state, seen from
  both ends: inside the companion (datagram read to setpoint sent) and from
  the vehicle's own log (ODOMETRY sent to the matching SET_ATTITUDE_TARGET
  received; target: 2 ms at the 99th percentile).

Every figure is a median over the repeated runs.
"""
from __future__ import annotations

import argparse
import pathlib
import statistics
import tempfile

from sim_bridge.bench import median_time, percentile

__all__ = ["run", "bench_lockstep", "bench_command", "bench_realtime", "answer_latencies"]


def _args(mission: str, out: str, realtime: bool) -> argparse.Namespace:
    from sim_bridge.launch import add_arguments
    p = argparse.ArgumentParser()
    add_arguments(p)
    argv = ["--mission", mission, "--out", out, "--no-plots", "--gcs-url", "udpout:127.0.0.1:9"]
    if realtime:
        argv.append("--realtime")
    return p.parse_args(argv)


def _launch(mission: str, realtime: bool, root: str) -> dict:
    import io
    from companion.runfolder import make_run_dir
    from sim_bridge.launch import launch, plan_from_args
    from sim_bridge.launch.processes import spawn_mode
    plan = plan_from_args(_args(mission, root, realtime))
    spawn_mode()                        # ADRC_SITL_SPAWN checked before a run folder is made
    run_dir = make_run_dir(plan.out, plan.mission.name)
    return launch(plan, run_dir, err=io.StringIO())


def answer_latencies(vehicle_tlog) -> list[float]:
    """Per state: us from the vehicle sending ODOMETRY(t) to it receiving the setpoint stamped t."""
    sent: dict[int, int] = {}
    out = []
    from mavlink_defs.tlog import read_tlog
    for t, msg in read_tlog(vehicle_tlog):
        name = msg.get_type()
        if name == "ODOMETRY":
            sent.setdefault(msg.time_usec // 1000, t)
        elif name == "SET_ATTITUDE_TARGET":
            t0 = sent.pop(msg.time_boot_ms, None)
            if t0 is not None:
                out.append(float(t - t0))
    return out


def bench_lockstep(repeat: int = 5) -> dict:
    """The lockstep launch of the set-point mission, each run beside the in-process run of its experiment (a
    noisy host slows both alike: the ratio of the medians is the figure to compare)."""
    from sim_bridge.experiment import load_experiment, run_experiment
    exp = load_experiment("setpoint")
    run_experiment(exp, "adrc-gpc")           # designs the GPC laws once (cached), as the core suite does
    flights, startups, totals, inproc = [], [], [], []
    with tempfile.TemporaryDirectory() as root:
        for _ in range(repeat):
            s = _launch("setpoint", False, root)
            if not s["completed"]:
                raise RuntimeError(f"set-point launch failed: {s['outcome']}")
            t = s["timing"]
            flights.append(t["flight_wall_s"])
            startups.append(t["startup_s"])
            totals.append(t["total_wall_s"])
            inproc.append(median_time(lambda: run_experiment(exp, "adrc-gpc"), 3))
    flight = statistics.median(flights)
    inprocess = statistics.median(inproc)
    return {"flight_wall_s": flight, "realtime_factor": 10.0 / flight, "target_s": 0.2, "meets_target": flight <= 0.2,
            "inprocess_s": inprocess, "vs_inprocess": flight / inprocess, "vs_inprocess_target": 4.0,
            "startup_s": statistics.median(startups), "total_wall_s": statistics.median(totals), "runs": repeat}


def bench_realtime(repeat: int = 1) -> dict:
    inside_p50, inside_p99, wire_p50, wire_p99, wire_max = [], [], [], [], []
    with tempfile.TemporaryDirectory() as root:
        for _ in range(repeat):
            s = _launch("setpoint", True, root)
            if not s["completed"]:
                raise RuntimeError(f"real-time set-point launch failed: {s['outcome']}")
            lat = s["companion"]["latency_us"]
            inside_p50.append(lat["p50"])
            inside_p99.append(lat["p99"])
            wire = answer_latencies(pathlib.Path(s["run_dir"]) / "vehicle.tlog")
            wire_p50.append(percentile(wire, 0.5))
            wire_p99.append(percentile(wire, 0.99))
            wire_max.append(max(wire) if wire else float("nan"))
    p99 = statistics.median(wire_p99)
    return {"companion_p50_us": statistics.median(inside_p50), "companion_p99_us": statistics.median(inside_p99),
            "round_trip_p50_us": statistics.median(wire_p50), "round_trip_p99_us": p99,
            "round_trip_max_us": statistics.median(wire_max), "target_p99_us": 2000.0,
            "meets_target": p99 <= 2000.0, "runs": repeat}


def _command(root: str, store: str) -> tuple[float, float]:
    """One ``adrc-sitl launch --mission setpoint --no-plots --gcs-url none`` as a user types it: (wall s from the
    command to its exit, start-up s: to the first mission step, from the summary)."""
    import json
    import os
    import subprocess
    import sys
    import time
    env = dict(os.environ, ADRC_SITL_CACHE=store)
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "companion.cli", "launch", "--mission", "setpoint", "--no-plots",
                        "--gcs-url", "none", "--json", "--out", root], capture_output=True, text=True, env=env,
                       timeout=120)
    wall = time.perf_counter() - t0
    s = json.loads(p.stdout) if p.returncode == 0 else None
    if s is None or not s["completed"]:
        raise RuntimeError(f"set-point launch failed: {p.stderr[-500:]}")
    # The summary's clock starts once launch has imported itself: add that to the start-up a user waits.
    start = s["timing"]["startup_s"] + (wall - s["timing"]["total_wall_s"])
    return wall, start


def bench_command(repeat: int = 5) -> dict:
    """The whole command, median of ``repeat`` runs from a warm design store (every design read back), and of as
    many from a cold one (each run designs and stores); target 1.0 s, start-up 0.5 s."""
    import shutil
    warm, warm_start, cold, cold_start = [], [], [], []
    with tempfile.TemporaryDirectory() as root:
        store = str(pathlib.Path(root) / "designs")
        _command(root, store)                      # fills the store
        for _ in range(repeat):
            w, st = _command(root, store)
            warm.append(w)
            warm_start.append(st)
            shutil.rmtree(store, ignore_errors=True)
            w, st = _command(root, store)
            cold.append(w)
            cold_start.append(st)
    wall = statistics.median(warm)
    start = statistics.median(warm_start)
    return {"wall_s": wall, "startup_s": start, "cold_wall_s": statistics.median(cold),
            "cold_startup_s": statistics.median(cold_start), "target_s": 1.0, "target_startup_s": 0.5,
            "meets_target": wall <= 1.0 and start <= 0.5, "runs": repeat}


def run(repeat: int = 5) -> dict:
    """The ``launch`` suite of ``adrc-sitl bench``: lockstep runs capped at 5 (in this process, and as the
    command a user types), one 10 s real-time run."""
    n = max(1, min(repeat, 5))
    return {"lockstep_setpoint_10s": bench_lockstep(n), "command_setpoint_10s": bench_command(n),
            "realtime_setpoint": bench_realtime(1)}
