"""A mission flown in one process (vehicle + the companion's control step, no sockets) flies as a lockstep launch."""
from __future__ import annotations

import argparse
import json
import pathlib
import subprocess
import sys

import pytest

from companion.flightplan import load_flight_plan
from mavlink_defs.connection import free_udp_port
from sim_bridge.config import load_vehicle_config
from sim_bridge.inprocess import fly_mission
from sim_bridge.launch import add_arguments, plan_from_args


def test_the_realistic_square_in_process_with_the_airframes_design_and_with_the_papers_laws():
    cfg = load_vehicle_config("realistic")
    gpc = fly_mission(load_flight_plan("square"), cfg, max_time=120)
    assert gpc.event == "landed" and gpc.completed and gpc.control.failure() == ""
    assert [o["type"] for o in gpc.control.outcomes] == ["takeoff", "waypoints", "yaw", "land"]
    assert len(gpc.truth) >= gpc.control.samples       # the vehicle's truth covers every armed period
    # The paper's laws (the airframe's design not applied): an honest failure (they diverge in the square).
    paper = fly_mission(load_flight_plan("square", profile="paper"), cfg, max_time=120)
    assert not paper.completed and paper.control.failure().startswith("segment 2/4 waypoints: ")


@pytest.mark.slow
def test_in_process_equals_a_lockstep_launch_of_the_same_plan(tmp_path):
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    plan = plan_from_args(parser.parse_args(["--mission", "disturbance"]))
    here = fly_mission(plan.flight, plan.vehicle)
    assert here.event == "complete" and here.completed
    p = subprocess.run([sys.executable, "-m", "companion.cli", "launch", "--mission", "disturbance", "--json",
                        "--no-plots", "--out", str(tmp_path), "--gcs-url", f"udpout:127.0.0.1:{free_udp_port()}"],
                       capture_output=True, text=True, timeout=180)
    assert p.returncode == 0, p.stderr[-2000:]
    s = json.loads(p.stdout)
    m = here.control.metrics()
    assert s["samples"] == m["samples"] == 2000
    # The same messages, packed and parsed the same way, in the same order.  They agree to 1e-6 relative; the
    # difference of about 1e-7 is MPC_THR_HOVER, which the companion reads as a float32 PARAM_VALUE (0.05 becomes
    # 0.0500000007): with hover_as_read the in-process flight is the launch to the last digit (tests/test_wire.py).
    for a, v in m["iae"].items():
        assert s["iae_estimate"][a] == pytest.approx(v, rel=1e-6), a
    assert [o["type"] for o in s["segments"]] == [o["type"] for o in here.control.outcomes] == ["experiment"]
    assert s["segments"][0]["passed"] and here.control.outcomes[0]["passed"]


def test_a_relative_experiment_flies_from_the_hover_point_in_the_experiments_conditions():
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    plan = plan_from_args(parser.parse_args(["--mission", "realistic-disturbance"]))
    cond = plan.vehicle.conditions
    assert cond.initial_position == (0.0, 0.0, 0.0)                           # on the ground, not at (1, 1, 1)
    assert cond.noise.position_power == 5e-8 and cond.disturbance.kind == "paper" and cond.perturbation.m == 0.1
    from companion.mission import Pose, Timeline
    tl = Timeline(plan.mission, Pose(0.0, 0.0, 0.0, 0.0), plan.experiment)
    # The experiment's step (1, 1, 1) -> (0, 0, 0), psi 0 -> 1, shifted to start at the hover point (0, 0, 2).
    assert tl.at(tl.t0[1] + 0.1)[1] == pytest.approx((-1.0, -1.0, 1.0, 1.0))


def test_the_realistic_setpoint_experiment_in_process_with_pid():
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    plan = plan_from_args(parser.parse_args(["--mission", "realistic-setpoint", "--controller", "pid"]))
    f = fly_mission(plan.flight, plan.vehicle, max_time=120)
    assert f.event == "landed" and f.completed, f.control.failure()
    assert [o["type"] for o in f.control.outcomes] == ["takeoff", "experiment", "land"]


def _step_mission(tmp_path, limits=None) -> pathlib.Path:
    """Take off, then 1 m in x, y, z and 1 rad of yaw at once, a 15 s hold judged over its last 3 s, land."""
    import yaml
    m = {"name": "step-no-limits", "profile": "realistic", "segments": [
        {"type": "takeoff", "altitude": 2.0, "speed": 1.0, "settle": 3.0},
        {"type": "step", "position": [1.0, 1.0, 3.0], "psi": 1.0, "duration": 15.0,
         "accept": {"settle_error": 0.05, "settle_yaw": 0.05, "tilt_pp": 0.02}},
        {"type": "land", "speed": 0.5, "timeout": 10.0}]}
    if limits is not None:
        m["limits"] = limits
    p = tmp_path / f"step-{len(str(limits))}.yaml"
    p.write_text(yaml.safe_dump(m))
    return p


def test_a_mission_without_limits_flies_with_the_airframes(tmp_path):
    """No ``limits`` block: the realistic airframe's (companion/airframes/limits.yaml: thrust 0..0.8, tilt 0.2 rad,
    yaw set-point shaped) and the hold criteria met; the generic limits (``limits: {}``) miss them (measured:
    yaw 0.276 rad off, tilt peak to peak 0.0225 rad)."""
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    flights = {}
    for name, limits in (("airframe", None), ("generic", {})):
        plan = plan_from_args(parser.parse_args(["--mission", str(_step_mission(tmp_path, limits))]))
        flights[name] = (plan, fly_mission(plan.flight, plan.vehicle, max_time=120))
    plan, f = flights["airframe"]
    lim = plan.mission.limits
    assert (lim.thrust, lim.tilt_max, lim.yaw_rate, lim.yaw_accel) == ((0.0, 0.8), 0.2, 0.5, 0.1)
    assert f.event == "landed" and f.completed, f.control.failure()
    assert plan.blocks()["mission"]["limits"]["tilt_max"] == 0.2      # the run plan carries them to both processes
    plan, f = flights["generic"]
    assert plan.mission.limits.tilt_max == 0.6 and plan.mission.limits.yaw_rate is None
    assert not f.completed and "segment 2/3 step" in f.control.failure()
