"""reproduce --wire: the in-process runner flown as a lockstep launch flies it (sim_bridge.experiment.Wire).

Three levels: the wire's conversions; the runner over the wire against the in-process mission flight (the
vehicle and the companion's control step, messages packed and parsed) to the last bit; and against real lockstep
launches (two processes, sockets), whose IAE is computed from the flight record's reference (written with 9
significant digits) and the vehicle's truth: the bound there is that rounding, 2000 samples x T x 5e-10 m.
The launches are the three paper missions at seed 1 (about 12 s in all); over the wire the circle's transient
there asks for more thrust than the wire's range carries.
"""
from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from sim_bridge.experiment import (Wire, companion_pose, f32, load_experiment, odometry_pose, paper_wire,
                                   run_experiment, setpoint_fields, vehicle_reference)
from sim_bridge.inprocess import fly_mission
from companion.experiment import experiment_path as experiment_file
from companion.mission import mission_path as mission_file
from sim_bridge.launch import add_arguments, plan_from_args

MISSIONS = ("setpoint", "disturbance", "circle")
TABLE_OF = {"setpoint": "2", "disturbance": "3", "circle": "4"}
CSV_BOUND = 2000 * 0.005 * 5e-10     # m s (or rad s): the reference's %.9g rounding over a 10 s run


def test_the_paper_profiles_wire():
    w = paper_wire()
    assert w == Wire(hover=0.05, thrust_range=(-1.0, 1.0))
    assert w.hover_read == float(np.float32(0.05)) != 0.05           # PARAM_VALUE is float32


def test_the_wire_rounds_to_float32_and_keeps_the_pose():
    assert f32(0.1, 1.0) == (float(np.float32(0.1)), 1.0)
    meas = (0.3, -0.2, 1.1, 0.2, -0.3, 2.9)
    odom = odometry_pose(meas, 5000)
    assert (odom.x, odom.y, odom.z) == f32(0.3, 0.2, -1.1)            # NED, float32
    pose = companion_pose(odom, near=(0.2, -0.3, 2.9))
    np.testing.assert_allclose(pose, meas, atol=1e-6)
    # Past pi the quaternion's yaw is -pi + ...; the companion keeps the turn nearest the previous one.
    far = companion_pose(odometry_pose((0, 0, 0, 0, 0, 3.3)), near=(0, 0, 3.2))
    assert far[5] == pytest.approx(3.3, abs=1e-6)


def test_the_set_point_over_the_wire():
    w = paper_wire()
    q, thrust = setpoint_fields(0.1, -0.2, 1.0, 9.8, w)
    assert thrust == f32(9.8 * w.hover_read / 9.8)[0] and q == f32(*q)
    phi, theta, psi, U1 = vehicle_reference(q, thrust, 1.0 + 2 * math.pi, w, 9.8)
    assert (phi, theta) == pytest.approx((0.1, -0.2), abs=1e-6) and psi == pytest.approx(1.0 + 2 * math.pi, abs=1e-6)
    assert U1 == pytest.approx(9.8, rel=1e-7)
    _, lo = setpoint_fields(0.0, 0.0, 0.0, -1e6, w)
    _, hi = setpoint_fields(0.0, 0.0, 0.0, 1e6, w)
    assert (lo, hi) == (-1.0, 1.0)                                       # |U1| <= g / MPC_THR_HOVER
    assert vehicle_reference(q, hi, 0.0, w, 9.8)[3] == pytest.approx(9.8 / 0.05)


def _plan(mission, *more):
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    return plan_from_args(parser.parse_args(["--mission", mission, *more]))


@pytest.mark.parametrize("mission", MISSIONS)
@pytest.mark.parametrize("controller", ["pid", "adrc", "adrc-gpc"])
def test_over_the_wire_is_the_in_process_mission_flight_to_the_last_bit(mission, controller):
    plan = _plan(mission, "--controller", controller)
    flight = fly_mission(plan.flight, plan.vehicle, hover_as_read=True)
    assert flight.event == "complete"
    run = run_experiment(load_experiment(mission), controller, wire=paper_wire())
    truth = np.asarray([s for _, s in flight.truth])[:len(run.state)]
    assert len(run.state) == 2000 and np.array_equal(truth[:, :6], run.state[:, :6])


def test_the_wire_changes_the_figures_the_companions_start_and_the_thrust_range():
    exp = load_experiment("circle")
    wired = run_experiment(exp, "adrc-gpc", seed=12, wire=paper_wire())
    plain = run_experiment(exp, "adrc-gpc", seed=12)
    top = 9.8 / paper_wire().hover                           # the vehicle scales by its own value
    assert (wired.command[:, 0].min(), wired.command[:, 0].max()) == (-top, top)    # both ends of the range
    assert np.abs(plain.command[:, 0]).max() > 1e3           # eq. (4) near theta = pi/2, unlimited in-process
    assert abs(wired.iae["y"] - plain.iae["y"]) > 5e-3


def _launch(tmp_path, mission, seed):
    p = subprocess.run([sys.executable, "-m", "companion.cli", "launch", "--mission", mission, "--seed", str(seed),
                        "--json", "--no-plots", "--gcs-url", "none", "--out", str(tmp_path / f"{mission}-{seed}")],
                       capture_output=True, text=True, timeout=180)
    assert p.returncode == 0, p.stderr[-2000:]
    return json.loads(p.stdout)


@pytest.fixture(scope="module")
def launches(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("launch")
    return {(m, s): _launch(tmp, m, s) for m, s in [(m, 1) for m in MISSIONS]}


@pytest.fixture(scope="module")
def reproduced(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce")
    p = subprocess.run([sys.executable, "-m", "companion.cli", "reproduce", "--wire", "--seed", "1", "--json",
                        "--no-plots", "--out", str(out)], capture_output=True, text=True, timeout=180)
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout)


@pytest.mark.slow
@pytest.mark.parametrize("mission", MISSIONS)
def test_launch_and_reproduce_wire_agree(launches, reproduced, mission):
    s = launches[(mission, 1)]
    assert s["completed"] and s["lockstep"] and s["samples"] == 2000 and s["controller"] == "adrc-gpc"
    cells = reproduced["tables"][TABLE_OF[mission]]["ADRC-GPC"]
    assert reproduced["wire"] == {"hover": 0.05, "thrust_range": [-1.0, 1.0]}
    for a, v in s["iae"].items():
        assert cells[a]["seeds"] == 1
        assert cells[a]["ours"] == pytest.approx(v, rel=1e-6), a
        assert abs(cells[a]["ours"] - v) <= CSV_BOUND, a


@pytest.mark.slow
def test_launch_and_the_wire_agree_where_the_thrust_range_limits(launches):
    s = launches[("circle", 1)]
    assert s["completed"] and s["seed"] == 1
    run = run_experiment(load_experiment("circle"), "adrc-gpc", seed=1, wire=paper_wire())
    assert run.command[:, 0].max() == 9.8 / paper_wire().hover    # the range was reached (in-process |U1| <= 121)
    for a, v in s["iae"].items():
        assert abs(run.iae[a] - v) <= CSV_BOUND, a


def _mission_of(tmp_path, mission: str, change) -> str:
    """A copy of shipped ``mission`` flying a copy of its experiment changed by ``change(experiment dict)``."""
    import yaml
    exp = yaml.safe_load(open(experiment_file(mission)))
    change(exp)
    (tmp_path / "experiment.yaml").write_text(yaml.safe_dump(exp))
    m = yaml.safe_load(open(mission_file(mission)))
    m["experiment"] = str(tmp_path / "experiment.yaml")
    (tmp_path / "mission.yaml").write_text(yaml.safe_dump(m))
    return str(tmp_path / "mission.yaml")


def test_the_vehicle_flies_the_previous_default_as_the_in_process_runner(tmp_path):
    """``conditions.noise.convention: per-period`` (the default holds each sample Ts = 0.1 s), with the GPC on z1
    and ZOH ESOs as it needs (the previous default), is flown by the vehicle too: a mission of that experiment is
    the in-process run over the wire to the last bit."""
    def previous(exp):
        exp["conditions"]["noise"] = dict(exp["conditions"]["noise"], convention="per-period", sample_time=0.005)
        exp["readings"] = {"pid": "printed", "feedback": "estimate", "eso": "zoh-current"}
    plan = _plan(_mission_of(tmp_path, "disturbance", previous))
    flight = fly_mission(plan.flight, plan.vehicle, hover_as_read=True)
    assert flight.event == "complete"
    run = run_experiment(load_experiment(str(tmp_path / "experiment.yaml")), "adrc-gpc", wire=paper_wire())
    truth = np.asarray([s for _, s in flight.truth])[:len(run.state)]
    assert np.array_equal(truth[:, :6], run.state[:, :6])
    default = run_experiment(load_experiment("disturbance"), "adrc-gpc", wire=paper_wire())
    assert not np.array_equal(default.state[:, :6], run.state[:, :6])      # the reading changed the flight


def test_the_companion_flies_eq4_at_the_measured_angles_as_the_in_process_runner(tmp_path):
    """``readings.angles: measured-bounded`` is the position loop's ``thrust_angles``: the companion's loop
    divides U_z by its decoded attitude as the in-process run over the wire does, to the last bit."""
    path = _mission_of(tmp_path, "setpoint", lambda exp: exp.update(readings={"angles": "measured-bounded"}))
    plan = _plan(path)
    assert plan.flight.control.position.thrust_angles == "measured-bounded"
    flight = fly_mission(plan.flight, plan.vehicle, hover_as_read=True)
    assert flight.event == "complete"
    run = run_experiment(load_experiment(str(tmp_path / "experiment.yaml")), "adrc-gpc", wire=paper_wire())
    truth = np.asarray([s for _, s in flight.truth])[:len(run.state)]
    assert len(run.state) == 2000 and np.array_equal(truth[:, :6], run.state[:, :6])
    default = run_experiment(load_experiment("setpoint"), "adrc-gpc", wire=paper_wire())
    assert not np.array_equal(default.command[:, 0], run.command[:, 0])      # the reading did act


def test_a_flight_plan_flies_the_experiments_controller_readings(tmp_path):
    path = _mission_of(tmp_path, "setpoint", lambda exp: exp.update(
        readings={"pid": "printed", "feedback": "estimate", "eso": "zoh-current"}))
    for plan, kp, feedback, eso in ((_plan(path), 4.0, "estimate", "zoh-current"),
                                    (_plan("setpoint"), 40.0, "measurement", "euler")):
        c = plan.flight.control
        assert c.position.pid.z.kp == kp
        assert c.position.gpc.feedback == c.attitude.gpc.feedback == feedback
        assert c.position.eso.discretization == c.attitude.eso.discretization == eso
    # The airframe's design replaces the paper's values the readings read (realistic: z1, ZOH ESOs, P_z = 4).
    c = _plan("realistic-setpoint").flight.control
    assert (c.position.pid.z.kp, c.attitude.gpc.feedback, c.attitude.eso.discretization) == (4.0, "estimate",
                                                                                               "zoh-current")


def test_the_vehicle_flies_the_attitude_gpc_on_the_planned_output(tmp_path):
    """The attitude GPC's feedback has no vehicle parameter: the vehicle keeps the plan's (eq. (28)'s y by
    default), and a mission fed z1 flies the in-process run of its experiment to the last bit."""
    from sim_bridge.vehicle import Vehicle
    plan = _plan("setpoint")
    assert Vehicle(plan.vehicle, plan.flight.control).params.attitude_params().gpc.feedback == "measurement"
    path = _mission_of(tmp_path, "setpoint", lambda exp: exp.update(readings={"feedback": "estimate",
                                                                              "eso": "zoh-current"}))
    z1 = _plan(path)
    assert Vehicle(z1.vehicle, z1.flight.control).params.attitude_params().gpc.feedback == "estimate"
    flight = fly_mission(z1.flight, z1.vehicle, hover_as_read=True)
    run = run_experiment(load_experiment(str(tmp_path / "experiment.yaml")), "adrc-gpc", wire=paper_wire())
    truth = np.asarray([s for _, s in flight.truth])[:len(run.state)]
    assert np.array_equal(truth[:, :6], run.state[:, :6])
