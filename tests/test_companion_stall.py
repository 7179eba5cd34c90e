"""A companion stopped mid-flight (SIGSTOP 3 s, then SIGCONT): it answers no state of its backlog.

Real processes on loopback: ``adrc-sitl vehicle`` (its tlog records every set-point it receives, beside
the states it published) and ``adrc-sitl companion``.  PX4's rule is that a set-point is the offboard
signal only while it is fresh; a stalled sender's queue is history, and one set-point of it can throw a
vehicle.  On waking, the companion drains its socket unanswered (``companion.offboard.client``), the
vehicle refuses answers to states older than COM_OF_LOSS_T, and with ``--resume`` the mission continues
from where its clock stopped (the gap is in ``companion.json``).
"""
from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import time

import pytest
import yaml

from companion.offboard.record import read_flight_csv
from mavlink_defs.connection import free_udp_port
from mavlink_defs.tlog import read_tlog

T_MS = 5


def _start(argv, **kw):
    return subprocess.Popen([sys.executable, "-m", "companion.cli", *argv], text=True, **kw)


def _end(p):
    if p is not None and p.poll() is None:
        p.send_signal(signal.SIGCONT)
        p.terminate()
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def _wait_for(path, text: str, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.exists() and text in path.read_text():
            return
        time.sleep(0.02)
    raise AssertionError(f"{text!r} not in {path}: {path.read_text() if path.exists() else ''}")


def _fly_and_stall(tmp_path, mission: dict, lockstep: bool, resume: bool, stop_s: float = 3.0):
    mfile = tmp_path / "mission.yaml"
    mfile.write_text(yaml.safe_dump(mission))
    # Until COM_OF_LOSS_T passes the vehicle flies the last set-point (PX4's rule): at the circle's 0.5 m/s it
    # coasts v COM_OF_LOSS_T off the paused reference, then brakes (v^2 / 2 MPC_ACC_HOR) into its hold.
    cfg = tmp_path / "vehicle.yaml"
    cfg.write_text(yaml.safe_dump({"params": {"COM_OF_LOSS_T": 0.5}}))
    port = free_udp_port()
    err_v, err_c = tmp_path / "vehicle.err", tmp_path / "companion.err"
    vehicle = companion = None
    try:
        vehicle = _start(["vehicle", "--profile", mission["profile"], "--config", str(cfg),
                          "--lockstep" if lockstep else "--realtime",
                          "--offboard-url", f"udpout:127.0.0.1:{port}",
                          "--gcs-url", f"udpout:127.0.0.1:{free_udp_port()}", "--tlog", str(tmp_path / "v.tlog")],
                         stdout=subprocess.PIPE, stderr=open(err_v, "w"))
        assert vehicle.stdout.readline().startswith("READY"), err_v.read_text()
        companion = _start(["companion", "--connect", f"udpin:127.0.0.1:{port}", "--mission", str(mfile),
                            "--csv", str(tmp_path / "flight.csv"), "--result", str(tmp_path / "companion.json"),
                            "--feedback-timeout", "1"] + (["--resume", "--resume-timeout", "20"] if resume else []),
                           stdout=subprocess.DEVNULL, stderr=open(err_c, "w"))
        _wait_for(err_c, "mission starts", 30)
        time.sleep(0.6)
        companion.send_signal(signal.SIGSTOP)
        time.sleep(stop_s)
        companion.send_signal(signal.SIGCONT)
        code = companion.wait(120)
    finally:
        _end(companion)
        _end(vehicle)
    return code, err_c.read_text()


def _setpoint_ages(tlog) -> list[int]:
    """For every SET_ATTITUDE_TARGET the vehicle received: how far its stamp is behind the newest state the
    vehicle had published when it arrived (ms)."""
    newest, ages = None, []
    for _, m in read_tlog(tlog):
        if m.get_type() == "ODOMETRY":
            newest = m.time_usec // 1000
        elif m.get_type() == "SET_ATTITUDE_TARGET" and newest is not None:
            ages.append(newest - m.time_boot_ms)
    return ages


CIRCLE = {"name": "long-circle", "profile": "paper", "limits": None,     # from the paper profile's start (1, 1, 1)
          "control": {"attitude": {"gpc": {"lam": 1.0e-4}}},
          "segments": [{"type": "circle", "center": [0.0, 1.0, 1.0], "radius": 1.0, "omega": 0.5,
                        "duration": 60.0}]}


@pytest.mark.slow
def test_a_lockstep_companion_stopped_3_s_resumes_without_a_stale_set_point(tmp_path):
    code, err = _fly_and_stall(tmp_path, CIRCLE, lockstep=True, resume=True)
    ages = _setpoint_ages(tmp_path / "v.tlog")
    assert ages and max(ages) <= T_MS, sorted(ages)[-10:]          # no answer to a state older than one period
    assert "left unanswered" in err and "feedback back" in err, err[-3000:]
    result = json.loads((tmp_path / "companion.json").read_text())
    assert code == 0, err[-3000:]
    assert len(result["gaps"]) == 1 and result["gaps"][0]["vehicle_s"] > 1.0, result["gaps"]
    rows = read_flight_csv(tmp_path / "flight.csv")
    err_at = [math.dist(r[3:6], r[7:10]) for r in rows]
    tau = [r[0] for r in rows]
    stop = next(i for i in range(1, len(tau)) if rows[i][1] - rows[i - 1][1] > 2 * T_MS * 1000)
    assert tau[stop] - tau[stop - 1] < 0.02                       # the mission clock paused over the gap
    # At most 0.5 m/s x 0.5 s + (0.5 m/s)^2 / (2 x 1 m/s^2) = 0.375 m off when the companion takes over again.
    assert max(err_at[stop:]) <= err_at[stop - 1] + 0.5, (err_at[stop - 1], max(err_at[stop:]))


@pytest.mark.slow
@pytest.mark.parametrize("resume", [True, False])
def test_a_real_time_companion_stopped_3_s_never_answers_a_stale_state(tmp_path, resume):
    mission = dict(CIRCLE, segments=[dict(CIRCLE["segments"][0], duration=3.0)])
    code, err = _fly_and_stall(tmp_path, mission, lockstep=False, resume=resume)
    ages = _setpoint_ages(tmp_path / "v.tlog")
    assert ages and max(ages) <= 50, sorted(ages)[-10:]           # real time: at most a few periods in flight
    result = json.loads((tmp_path / "companion.json").read_text())
    if resume:
        assert code == 0, err[-3000:]
        assert len(result["gaps"]) == 1 and result["gaps"][0]["vehicle_s"] > 2.0, result["gaps"]
    else:
        assert code in (0, 3), err[-3000:]
        assert code == 3 and "feedback lost" in err, err[-3000:]
