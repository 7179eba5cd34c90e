"""adrc-sitl montecarlo: 1000 vehicles of the +-20 % set on both profiles, checked against scalar re-runs;
the command's output, run folder and errors; the same results on a Dask scheduler with two workers."""
from __future__ import annotations

import io
import json
import os
import math
import re
import subprocess
import sys
import time

import numpy as np
import pytest

from companion.cli import main
from companion.metrics import AXES
from sim_bridge.batch import case_for, fly_scalar
from sim_bridge.montecarlo import BatchJob, _progress_bar, draw_vehicles, simulate, summarize
from sim_bridge.robustness import perturbations

VEHICLES, SPREAD, SEED = 200, 0.2, 2026
LAWS = ("adrc-gpc", "adrc", "pid")


def _monte_carlo(profile: str):
    case = case_for("setpoint", profile)
    pa = draw_vehicles(VEHICLES, SPREAD, SEED)
    results = {law: simulate(BatchJob(case, law), pa, SEED, VEHICLES) for law in LAWS}
    return case, pa, results, {law: summarize(r, pa, case.criteria.tolerance) for law, r in results.items()}


@pytest.fixture(scope="module")
def paper():
    return _monte_carlo("paper")


@pytest.fixture(scope="module")
def realistic():
    return _monte_carlo("realistic")


def _rerun(case, results, law: str, draws: list[int]):
    """Fly ``draws`` again one by one with the scalar objects: the batch's verdicts and IAE."""
    vehicles = perturbations(VEHICLES, SPREAD, SEED)
    r = results[law]
    for i in draws:
        one = fly_scalar(case, law, vehicles[i], [SEED, i])
        assert (one.stable, one.settled, one.diverged, one.on_ground) == \
            (r.stable[i], r.settled[i], r.diverged[i], r.on_ground[i]), (law, i)
        for k, a in enumerate(AXES):
            want = one.iae[a]
            assert (math.isinf(want) and r.iae[i, k] == want) or \
                abs(r.iae[i, k] - want) <= 1e-9 * max(1.0, abs(want)), (law, i, a, r.iae[i, k], want)
        assert np.array_equal(r.final_state[i], one.final_state), (law, i)


def _checked(case, results, report, law: str, unstable: int = 4, worst: int = 2) -> list[int]:
    r = results[law]
    bad = [int(i) for i in np.nonzero(~r.stable)[0][:unstable]]
    total = np.where(r.stable, r.iae.sum(axis=1), -np.inf)
    top = [int(i) for i in np.argsort(-total)[:worst]]
    _rerun(case, results, law, bad + top)
    assert report[law]["stable_count"] == int(r.stable.sum())
    n_bad = int((~r.stable).sum())
    assert all(not w["stable"] for w in report[law]["worst"][:n_bad])     # the unstable draws come first
    return bad


# Figures of chaotic flights (a transient that tumbles some vehicles) are held to the band measured over five
# seeds (2026-2030, 1000 vehicles each, the same on every machine: docs/architecture.md), not to one seed's value.

def test_paper_profile_adrc_gpc_loses_the_draws_the_wire_cannot_carry(paper):
    case, _, results, report = paper
    _checked(case, results, report, "adrc-gpc")
    # Measured, wire model: 92.2-93.5 % stable (65-78 of 1000 diverge: the first GPC move asks more thrust
    # than g / MPC_THR_HOVER, the companion's max_error of 10 m ends the flight); every stable draw settles;
    # IAE x p50 0.4397 on every seed.
    c = report["adrc-gpc"]
    assert 0.88 <= c["stable"] <= 0.97
    assert c["stable_count"] + c["diverged_count"] == VEHICLES and c["settled_count"] == c["stable_count"]
    assert abs(c["iae"]["x"]["p50"] - 0.4397) < 1e-3


def test_paper_profile_adrc_and_pid(paper):
    case, _, results, report = paper
    _checked(case, results, report, "adrc")
    # Measured, wire model: ADRC and PID 1000 of 1000 stable and settled on each of the five seeds (none
    # diverges); ADRC's IAE x max over the stable draws 1.22-1.91 m s (a heavy tail: not held here).
    _checked(case, results, report, "pid")
    for law in ("adrc", "pid"):
        assert report[law]["stable"] >= 0.99 and report[law]["settled"] >= 0.99
        assert report[law]["diverged_count"] <= 2


def test_realistic_profile_every_adrc_gpc_vehicle_is_stable(realistic):
    case, _, results, report = realistic
    _checked(case, results, report, "adrc-gpc")
    assert report["adrc-gpc"]["stable_count"] == VEHICLES       # measured: 1000 of 1000 on each of five seeds
    assert report["adrc-gpc"]["ground_count"] == 0
    # ADRC and PID fly the airframe's ADRC / PID entries, which are not its tuned design: most lose the vehicle
    # (ground contacts), so the report says so.  No ADRC-GPC vehicle settles within 0.05 rad in yaw by 10 s
    # (the 1 rad yaw step against about 0.3 rad/s^2 of yaw authority).
    assert report["adrc-gpc"]["settled_axis"]["psi"] == 0.0
    for law in ("adrc", "pid"):
        _checked(case, results, report, law, unstable=2, worst=1)
        assert report[law]["stable"] < 0.5


def test_the_paper_model_is_the_paper_runner_without_the_wire(paper):
    """--model paper flies run_experiment's loops (no float32, no thrust range, no max_error): the wire's lost
    draws fly (measured: 1000 of 1000 stable over each of the five seeds)."""
    _, pa, results, _ = paper                 # the wire model's 200 draws
    wire = results["adrc-gpc"]
    paper = simulate(BatchJob(case_for("setpoint", "paper", model="paper"), "adrc-gpc"), pa, SEED, VEHICLES)
    assert paper.stable.mean() >= 0.99 and wire.diverged.sum() >= 5
    lost = np.flatnonzero(wire.diverged)
    assert paper.stable[lost].all()


def test_mission_mode_gives_the_batch_verdict_draw_by_draw(paper, capsys):
    """montecarlo --mission flies the whole mission once per draw as launch does; on the paper set-point its
    verdicts and IAE are the batch's (wire model), draw by draw: the stable and the diverged draws of the
    first 200 (seed 2026) that a test can afford to fly whole."""
    from sim_bridge.montecarlo import MissionJob
    _, pa, results, _ = paper
    batch = results["adrc-gpc"]
    lost = [int(i) for i in np.flatnonzero(batch.diverged)]
    assert len(lost) >= 10                            # measured 19 of 200
    picked = lost[:4] + [int(i) for i in np.flatnonzero(batch.stable)[:4]]
    for i in picked:
        one = MissionJob("setpoint", "adrc-gpc")(pa[:, i:i + 1], SEED, i)
        assert (one.stable[0], one.diverged[0], one.on_ground[0]) == \
            (batch.stable[i], batch.diverged[i], batch.on_ground[i]), i
        assert one.completed[0] == bool(batch.stable[i])
        if batch.stable[i]:
            assert np.abs(one.iae[0] - batch.iae[i]).max() <= 1e-9 * np.abs(batch.iae[i]).max()
    assert main(["montecarlo", "--mission", "setpoint", "--vehicles", "2", "--controller", "pid", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert (report["mode"], report["mission"], report["model"], report["experiment"]) == \
        ("mission", "setpoint", "wire", "setpoint")
    c = report["controllers"]["pid"]
    assert c["completed_count"] == 2 and c["stable_count"] == 2


def test_json_report_keys_and_run_folder(tmp_path, capsys):
    out = tmp_path / "runs"
    rc = main(["montecarlo", "--vehicles", "12", "--duration", "0.5", "--json", "--out", str(out)])
    assert rc == 0
    report = json.loads(capsys.readouterr().out)
    assert set(report) == {"mode", "mission", "model", "experiment", "profile", "vehicles", "spread", "tau_spread",
                           "seed", "duration", "periods", "criteria", "perturbed", "controllers", "run"}
    assert (report["mode"], report["mission"], report["model"]) == ("batch", None, "wire")
    assert list(report["controllers"]) == list(LAWS)
    for law in LAWS:
        c = report["controllers"][law]
        assert set(c) == {"stable", "settled", "settled_axis", "stable_count", "settled_count", "diverged_count",
                          "ground_count", "iae", "worst"}
        assert set(c["settled_axis"]) == set(AXES)
        assert set(c["iae"]) == set(AXES) and set(c["iae"]["x"]) == {"p50", "p95", "max"}
        assert set(c["worst"][0]) == {"draw", "stable", "settled", "diverged", "on_ground", "m", "kf", "Jx", "Jy",
                                      "Jz", "iae"}
    assert report["run"]["backend"] == "embedded" and set(report["run"]["timing"]) == set(LAWS)
    (folder,) = list(out.iterdir())
    assert re.fullmatch(r"\d{8}T\d{6}-montecarlo-setpoint-paper", folder.name)
    assert sorted(p.name for p in folder.iterdir()) == ["draws.csv", "iae_histogram.png", "summary.json"]
    assert json.loads((folder / "summary.json").read_text())["controllers"] == report["controllers"]
    rows = (folder / "draws.csv").read_text().splitlines()
    assert len(rows) == 1 + 12 * 3 and rows[0].startswith("draw,law,m,kf,Jx,Jy,Jz,stable,settled")


def test_table_and_errors(tmp_path, capsys):
    assert main(["montecarlo", "--vehicles", "8", "--duration", "0.5", "--controller", "adrc-gpc"]) == 0
    text = capsys.readouterr().out
    assert "ADRC-GPC" in text and "IAE x p50/p95/max" in text and "worst draws, ADRC-GPC:" in text
    blocker = tmp_path / "file"
    blocker.write_text("x")
    for argv, what in ((["--out", str(blocker / "runs")], "--out"), (["--vehicles", "0"], "--vehicles"),
                       (["--spread", "1.5"], "--spread"), (["--workers", "2", "--scheduler", "tcp://x:1"], "exclude"),
                       (["--experiment", "nope"], "nope"), (["--scheduler", "nonsense"], "--scheduler nonsense"),
                       (["--model", "bogus"], "--model"), (["--mission", "nope"], "nope"),
                       (["--mission", "setpoint", "--experiment", "setpoint"], "exclude"),
                       (["--mission", "setpoint", "--model", "paper"], "--model"),
                       (["--mission", "setpoint", "--duration", "1"], "--duration")):
        assert main(["montecarlo", *(["--duration", "0.1"] if "--mission" not in argv else []), *argv]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and what in err, err
    assert [p.name for p in tmp_path.iterdir()] == ["file"]            # nothing written


def test_progress_bar_draws_in_place():
    s = io.StringIO()
    bar = _progress_bar(s, "adrc")
    bar(500, 1000)
    bar(1000, 1000)
    assert s.getvalue().count("\r") == 2 and s.getvalue().endswith("\n") and "1000/1000 vehicles" in s.getvalue()


def _spawn(cmd, procs: list) -> subprocess.Popen:
    """Start ``cmd``, kept in ``procs`` to be ended by PID."""
    p = subprocess.Popen(cmd, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
    procs.append(p)
    return p


def _start(cmd, pattern: str, procs: list, timeout: float = 30.0) -> str:
    """Start ``cmd`` (kept in ``procs`` to be ended by PID) and wait for ``pattern`` in its stderr."""
    return _wait_for(_spawn(cmd, procs), cmd, pattern, timeout)


def _wait_for(p: subprocess.Popen, cmd, pattern: str, timeout: float = 30.0) -> str:
    """The first group of ``pattern`` in ``p``'s stderr."""
    deadline = time.monotonic() + timeout
    seen = []
    while time.monotonic() < deadline:
        line = p.stderr.readline()
        if not line:
            if p.poll() is not None:
                break
            continue
        seen.append(line)
        m = re.search(pattern, line)
        if m:
            return m.group(1)
    raise AssertionError(f"{cmd[2]} did not start: {''.join(seen)[-2000:]}")


def _drain(p) -> None:
    import threading
    threading.Thread(target=lambda: [None for _ in p.stderr], daemon=True).start()


def test_scheduler_with_two_workers_gives_the_embedded_results(tmp_path, capsys):
    pytest.importorskip("distributed")
    args = ["montecarlo", "--vehicles", "60", "--duration", "1.0", "--experiment", "disturbance", "--json",
            "--chunk", "16"]
    procs: list[subprocess.Popen] = []
    env_python = sys.executable
    try:
        address = _start([env_python, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port", "0",
                          "--no-dashboard"], r"Scheduler at:\s+(tcp://\S+)", procs)
        _drain(procs[0])
        worker = [env_python, "-m", "distributed.cli.dask_worker", address, "--nthreads", "1", "--no-nanny",
                  "--no-dashboard", "--host", "127.0.0.1"]
        workers = [_spawn(worker, procs) for _ in range(2)]          # both start at once
        for w in workers:
            _wait_for(w, worker, r"(Registered to)")
            _drain(w)
        assert main([*args, "--scheduler", address]) == 0
        remote = json.loads(capsys.readouterr().out)
    finally:
        # Workers first, each to its end: a worker whose scheduler went first keeps trying to reach it and
        # outlives SIGTERM (10 s of this test went to waiting for that).
        for p in reversed(procs):
            p.terminate()
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
    assert remote["run"]["backend"] == "scheduler" and remote["run"]["workers"] == 2
    assert main([*args[:-2], "--chunk", "60"]) == 0          # embedded, one chunk
    local = json.loads(capsys.readouterr().out)
    remote.pop("run"), local.pop("run")
    assert remote == local


def test_local_cluster_gives_the_embedded_results(capsys):
    pytest.importorskip("distributed")
    args = ["montecarlo", "--vehicles", "24", "--duration", "0.5", "--controller", "adrc-gpc", "--json"]
    env = dict(os.environ)
    assert main([*args, "--workers", "2", "--chunk", "5"]) == 0
    # Dask's nanny sets the BLAS thread variables in this process to spawn its workers; they are put back (a
    # later child would inherit them).
    assert dict(os.environ) == env
    cluster = json.loads(capsys.readouterr().out)
    assert main(args) == 0
    local = json.loads(capsys.readouterr().out)
    assert cluster["run"]["backend"] == "local-cluster" and cluster["run"]["workers"] == 2
    cluster.pop("run"), local.pop("run")
    assert cluster == local
