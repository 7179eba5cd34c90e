"""PX4's x500 with PX4's own inner loops: the airframe file, the inner loops' laws and their linear model, the
vehicle that flies them, and the position design made against them (tune auto --airframe --inner-loop);
identification is tests/test_identify.py."""
from __future__ import annotations

import dataclasses
import json
import math
import pathlib

import numpy as np
import pytest
import yaml

from companion.airframe import load_airframe
from companion.cli import main
from companion.control.px4 import Allocator, Px4InnerParams
from companion.control.schema import ConfigError
from companion.flightplan import load_flight_plan
from companion.offboard.record import ROW_NAMES
from companion.tuning.inner import channel_response, px4_channels
from sim_bridge.config import load_vehicle_config
from sim_bridge.inprocess import fly_mission
from sim_bridge.rotorcraft import RotorcraftDynamics
from sim_bridge.vehicle import Vehicle
from x500_sweep import sweep

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_the_x500_airframe_hovers_where_its_rotors_carry_its_weight():
    a = load_airframe("x500")
    h = a.hover_throttle(9.8)
    thrust = len(a.rotors) * a.motor_constant * a.rotor_speed(h) ** 2
    assert thrust == pytest.approx(a.mass * 9.8, rel=1e-12)
    assert 0.70 < h < 0.75            # 769 rad/s of 150..1000 (PX4's SIM_GZ_EC_MIN..MAX)
    assert load_vehicle_config("x500").profile.inner_loop == "px4"
    assert Vehicle(load_vehicle_config("x500")).hover == pytest.approx(h, abs=1e-4)


def test_the_allocators_mix_is_px4s_for_the_x500_parameters():
    # PX4's normalized mix for 4001_gz_x500's CA_ROTORn_PX/PY/KM (roll +-0.43773, pitch +-0.70711, yaw 0.909/1).
    mix = Allocator(load_airframe("x500").allocator_effectiveness).mix
    np.testing.assert_allclose(np.abs(mix[:, 0]), 0.43773, atol=5e-6)
    np.testing.assert_allclose(np.abs(mix[:, 1]), 0.70711, atol=5e-6)
    np.testing.assert_allclose(mix[:, 2], [0.90909, 1.0, -0.90909, -1.0], atol=5e-6)
    np.testing.assert_allclose(mix[:, 3], 1.0)


def test_allocation_gives_up_yaw_before_roll_at_full_thrust():
    al = Allocator(load_airframe("x500").allocator_effectiveness)
    u = al.allocate((0.2, 0.0, 0.5), 0.95)
    assert max(u) <= 1.0 and min(u) >= 0.0
    got = al.achieved(u)
    assert got[0] == pytest.approx(0.2, abs=1e-6)          # roll kept
    assert got[2] < 0.5 and al.sat_pos[2] and not al.sat_pos[0]


@pytest.mark.parametrize("change, key", [
    ({"rotors": [{"x": 0.1, "y": 0.1}] * 3}, "rotors"),
    ({"rotors": [{"x": 0.1, "y": 0.1, "direction": "ccw"}, {"x": -0.1, "y": -0.1, "direction": "ccw"},
                 {"x": 0.1, "y": -0.1, "direction": "ccw"}, {"x": -0.1, "y": 0.1, "direction": "ccw"}]}, "rotors"),
    ({"allocation": [{"px": 0.1, "py": 0.1, "km": 0.05}]}, "allocation"),
    ({"min_rotor_speed": 2000.0}, "min_rotor_speed"),
    ({"inertia": [0.02, 0.0, 0.04]}, "inertia"),
])
def test_a_broken_airframe_file_is_one_line_naming_the_key(tmp_path, change, key):
    data = yaml.safe_load(open(load_airframe.__globals__["FRAME_DIR"] / "x500.yaml"))
    data.update(change)
    p = tmp_path / "bad.yaml"
    p.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError) as e:
        load_airframe(str(p))
    assert key in str(e.value) and "\n" not in str(e.value) and str(p) in str(e.value)


@pytest.mark.parametrize("w", [1.0, 4.0, 10.0])
def test_the_linear_model_of_px4s_loops_is_the_vehicles_own_response(w):
    """The model tune auto --inner-loop px4 designs against, within 0.1 dB and 3 deg of a sine sweep of the
    vehicle (nonlinear rotors, quaternion attitude law, filters at 1 kHz) up to 10 rad/s."""
    measured = sweep(w)
    for H, ch in zip(measured, px4_channels(load_airframe("x500"))[:2]):
        Hm = channel_response(ch, [w])[0]
        assert abs(20 * math.log10(abs(H) / abs(Hm))) < 0.1
        assert abs(math.degrees(np.angle(H / Hm))) < 3.0


def test_halved_rate_gains_slow_the_vehicles_tilt_as_the_model_says():
    slow = Px4InnerParams(mc_rollrate_k=0.5, mc_pitchrate_k=0.5)
    fast, half = sweep(4.0), sweep(4.0, slow)
    # Halved rate gains: more lag at 4 rad/s and a resonance (|H| 0.95 against 0.83), as the model predicts.
    assert np.angle(half[0]) < np.angle(fast[0]) - math.radians(3)
    assert abs(half[0]) > abs(fast[0]) + 0.05
    Hm = channel_response(px4_channels(load_airframe("x500"), slow)[0], [4.0])[0]
    assert abs(math.degrees(np.angle(half[0] / Hm))) < 3.0


def test_rate_gains_set_over_the_parameter_protocol_reach_the_rate_loop():
    v = Vehicle(load_vehicle_config("x500"))
    assert v.set_param("MC_ROLLRATE_P", 0.075) is None
    assert v.inner.ctl.gains[0][0] == pytest.approx(0.075)
    assert v.set_param("MC_ROLLRATE_P", 5.0) is not None                 # out of range: refused, unchanged
    assert v.inner.ctl.gains[0][0] == pytest.approx(0.075)


@pytest.fixture(scope="module")
def step_flights():
    out = {}
    for law in ("adrc-gpc", "adrc"):
        fp = load_flight_plan("x500-step", controller=law)
        out[law] = fly_mission(fp, load_vehicle_config("x500"), max_time=120)
    return out


@pytest.mark.parametrize("law", ["adrc-gpc", "adrc"])
def test_the_x500_flies_the_step_mission_to_its_hold_criteria(step_flights, law):
    f = step_flights[law]
    assert f.event == "landed" and not f.control.failure(), f.control.failure()
    assert all(o["passed"] for o in f.control.outcomes)


def test_the_x500s_descent_never_commands_free_fall(step_flights):
    """The airframe's limits (MPC_THR_MIN 0.12) floor the thrust: on the 1 m descent the companion's thrust
    set-point never goes below it."""
    f = step_flights["adrc-gpc"]
    seg, thr = ROW_NAMES.index("segment"), ROW_NAMES.index("thrust")
    thrust = np.array([r[thr] for r in f.control.rows if r[seg] == 2])      # the third segment, 0-based
    assert thrust.size > 100
    assert thrust.min() >= 0.12 - 1e-6


def test_tune_auto_against_px4s_inner_loops_writes_the_shipped_x500_design(tmp_path, capsys):
    """The four steps of the shipped file's header: ADRC-GPC, then ADRC (closest to the bounds, exit 1: none
    meets them) and PID (meets them) on the same templates, then ADRC-GPC again for wind (spec x500-wind), each
    over the previous step's file; the fourth leaves ADRC's observer as it was designed.  Then the header's one
    setting: GPC's limits in its QP."""
    out = tmp_path / "x500.yaml"
    common = ["--spec", "x500", "--airframe", "x500", "--inner-loop", "px4", "--out", str(out)]
    assert main(["tune", "auto", "--loop", "position", *common,
                 "--params", str(ROOT / "companion/airframes/realistic.yaml")]) == 0
    assert main(["tune", "auto", "--loop", "position", "--law", "adrc", *common, "--params", str(out)]) == 1
    assert main(["tune", "auto", "--loop", "position", "--law", "pid", *common, "--params", str(out)]) == 0
    adrc = yaml.safe_load(out.read_text())["position"]["adrc"]
    wind = ["--spec", "x500-wind"] + common[2:]
    assert main(["tune", "auto", "--loop", "position", *wind, "--params", str(out)]) == 0
    got = yaml.safe_load(out.read_text())["position"]
    assert got["adrc"] == adrc and got["gpc"]["constraints"] == "none"
    got["gpc"]["constraints"] = "qp"
    shipped = yaml.safe_load(open(ROOT / "companion/airframes/x500.yaml"))["position"]
    assert got == shipped


def test_the_realistic_design_misses_stability_against_px4s_inner_loops(capsys):
    """The design of the paper's airframe with its own attitude loop, checked against PX4's loops on the x500:
    it misses robust stability (the flight limit-cycles); the shipped x500 design meets every bound."""
    def check(params):
        rc = main(["tune", "qft", "--loop", "position", "--spec", "x500", "--airframe", "x500", "--inner-loop",
                   "px4", "--params", params, "--json"])
        return rc, json.loads(capsys.readouterr().out)["met"]
    assert check(str(ROOT / "companion/airframes/realistic.yaml")) == (1, False)
    assert check(str(ROOT / "companion/airframes/x500.yaml")) == (0, True)


def test_the_links_latency_joins_the_templates(capsys, x500_speed_design):
    """tune qft --latency 0.02: every channel of PX4's loops also spans 20 ms more of delay.  The x500 design's
    first step (objective speed), which meets every bound without it, then misses robust stability at 3.5 rad/s
    (by 0.03 dB); the shipped design meets them, with the rotors' time constant spread +-50 % too.  Without an
    inner loop's channels it is one line, exit 2."""
    late = ["--loop", "position", "--airframe", "x500", "--inner-loop", "px4", "--latency", "0.02", "--json"]
    assert main(["tune", "qft", "--spec", "x500", *late, "--params", str(x500_speed_design)]) == 1
    worst = json.loads(capsys.readouterr().out)["worst"]
    assert worst["spec"] == "stability" and worst["omega"] == 3.5 and -0.1 < worst["margin_db"] < 0, worst
    shipped = str(ROOT / "companion/airframes/x500.yaml")
    assert main(["tune", "qft", "--spec", "x500", *late, "--tau-spread", "0.5", "--params", shipped]) == 0
    assert json.loads(capsys.readouterr().out)["met"]
    assert main(["tune", "qft", "--loop", "position", "--latency", "0.02"]) == 2
    err = capsys.readouterr().err
    assert "--latency" in err and err.count("\n") == 1
    assert main(["tune", "qft", "--spec", "x500", *late[:6], "--latency", "-1"]) == 2
    capsys.readouterr()


def test_the_rotors_time_constant_spreads_over_the_templates(capsys):
    """--tau-spread S: PX4's channels three times, the rotors' time constant at 1 - S, 1 and 1 + S (the templates'
    plants their union, as montecarlo --tau-spread draws them); any other inner loop refuses it, one line."""
    from companion.airframe import load_airframe
    from companion.tuning.inner import px4_channels
    frame = load_airframe("x500")
    plain, spread = px4_channels(frame), px4_channels(frame, tau_spread=0.5)
    assert len(spread) == 3 * len(plain) and spread[3:6] == plain
    thrust = [ch for ch in spread if ch.name == "thrust"]
    tau = 0.5 * (frame.time_constant_up + frame.time_constant_down)
    assert [ch.den[0] for ch in thrust] == pytest.approx([0.5 * tau, tau, 1.5 * tau])
    assert main(["tune", "qft", "--loop", "position", "--airframe", "x500", "--inner-loop", "own",
                 "--tau-spread", "0.5"]) == 2
    err = capsys.readouterr().err
    assert "--tau-spread" in err and err.count("\n") == 1


def test_an_inner_loop_needs_an_airframe_and_a_known_name(capsys):
    assert main(["tune", "auto", "--loop", "position", "--inner-loop", "px4", "--out", "/tmp/never.yaml"]) == 2
    assert "--airframe" in capsys.readouterr().err
    assert main(["tune", "auto", "--loop", "position", "--airframe", "x500", "--inner-loop", "ardupilot",
                 "--out", "/tmp/never.yaml"]) == 2
    assert "allowed own, attitude, px4" in capsys.readouterr().err


def test_montecarlo_draws_x500s_with_their_rotors_time_constants(capsys):
    """montecarlo --mission on the x500 draws mass, inertia and the rotors' time constants (--tau-spread), each
    draw flown as launch flies it; the batch simulator (eq. (1)-(2)) refuses a rotor airframe."""
    from sim_bridge.montecarlo import draw_motor_tau
    taus = draw_motor_tau(200, 0.5, 2026)
    assert min(taus) < -0.45 and max(taus) > 0.45 and draw_motor_tau(3, 0.5, 2026) == taus[:3]
    assert main(["montecarlo", "--mission", "x500-step", "--controller", "adrc-gpc", "--vehicles", "1",
                 "--tau-spread", "0.5", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["perturbed"][-1] == "motor_tau" and rep["controllers"]["adrc-gpc"]["completed"] == 1.0
    for argv in (["montecarlo", "--profile", "x500", "--vehicles", "1"],
                 ["montecarlo", "--mission", "step", "--tau-spread", "0.5", "--vehicles", "1"]):
        assert main(argv) == 2
        assert "eq. (1)-(2)" in capsys.readouterr().err


def test_a_thrust_range_in_m_per_s2_is_converted_once_with_the_vehicles_hover(tmp_path):
    from companion.flightplan import load_flight_plan as load
    from companion.offboard.step import ControlStep
    m = tmp_path / "m.yaml"
    m.write_text(yaml.safe_dump({"name": "m", "profile": "x500", "limits": {"thrust_accel": [1.6, 12.0], "tilt_max": 0.5},
                                 "segments": [{"type": "hold", "duration": 1.0}]}))
    step = ControlStep(load(str(m)), 0.7284)
    assert step.wire_range == pytest.approx((1.6 * 0.7284 / 9.8, 12.0 * 0.7284 / 9.8))
    assert step.limits.u1_min == pytest.approx(1.6) and step.limits.u1_max == pytest.approx(12.0)
    with pytest.raises(ConfigError, match="thrust_accel"):
        ControlStep(load(str(m)), 0.9)                 # 12 m/s^2 is more than this vehicle's full thrust
    m.write_text(yaml.safe_dump({"name": "m", "limits": {"thrust": [0.1, 0.9], "thrust_accel": [1.0, 12.0]},
                                 "segments": [{"type": "hold", "duration": 1.0}]}))
    with pytest.raises(ConfigError, match="give one"):
        load(str(m))


def test_the_papers_attitude_law_flies_a_rotor_airframe_too():
    """inner_loop: own on the x500: the attitude law of ATT_CTRL (the paper's laws) commands angular accelerations,
    turned into the nominal airframe's torques and split over its rotors.  With the realistic airframe's cascade
    (an attitude design that stays within the rotors' authority) the step mission completes."""
    cfg = load_vehicle_config("x500")
    cfg = dataclasses.replace(cfg, profile=dataclasses.replace(cfg.profile, inner_loop="own"))
    plan = load_flight_plan("x500-step", params=str(ROOT / "companion/airframes/realistic.yaml"))
    f = fly_mission(plan, cfg, max_time=120)
    assert f.event == "landed" and not f.control.failure(), f.control.failure()
    assert Vehicle(cfg).inner is None


def test_any_rotor_geometry_flies_a_plus_quad_and_a_hexa(tmp_path):
    """An airframe file gives any multirotor: a + quad and an X hexa hover at their derived command, and the
    allocator's mix moves the rotors of each axis the right way."""
    base = yaml.safe_load(open(load_airframe.__globals__["FRAME_DIR"] / "x500.yaml"))
    base.pop("allocation")
    plus = [{"x": 0.25, "y": 0.0, "direction": "ccw"}, {"x": -0.25, "y": 0.0, "direction": "ccw"},
            {"x": 0.0, "y": 0.25, "direction": "cw"}, {"x": 0.0, "y": -0.25, "direction": "cw"}]
    hexa = [{"x": 0.3 * math.cos(math.radians(30 + 60 * i)), "y": 0.3 * math.sin(math.radians(30 + 60 * i)),
             "direction": "ccw" if i % 2 else "cw"} for i in range(6)]
    for name, rotors in (("plus", plus), ("hexa", hexa)):
        p = tmp_path / f"{name}.yaml"
        p.write_text(yaml.safe_dump(dict(base, name=name, rotors=rotors)))
        a = load_airframe(str(p))
        al = Allocator(a.allocator_effectiveness)
        u = np.asarray(al.allocate((0.1, 0.0, 0.0), 0.5))
        ys = np.array([r.y for r in a.rotors])
        assert np.all(u[ys > 0.01] < 0.5) and np.all(u[ys < -0.01] > 0.5)    # roll right: right rotors slow
        dyn = RotorcraftDynamics(a, 9.8, 0.001)
        dyn.reset((0.0, 0.0, 5.0))
        h = a.hover_throttle(9.8)
        dyn.w = [a.rotor_speed(h)] * len(a.rotors)
        dyn.advance(1.0, [h] * len(a.rotors))
        assert abs(dyn.s[2] - 5.0) < 1e-6 and max(abs(v) for v in dyn.s[3:6]) < 1e-9


def test_body_drag_slows_the_rigid_body():
    a = dataclasses.replace(load_airframe("x500"), drag=(0.4, 0.4, 0.2))
    dyn = RotorcraftDynamics(a, 9.8, 0.001)
    (ax, ay, az), _, _ = dyn._deriv([2.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
                                    a.mass * 9.8)
    assert ax == pytest.approx(-0.4 * 2.0 / a.mass) and ay == 0.0 and az == pytest.approx(0.0, abs=1e-12)


def test_the_written_out_derivative_is_the_drag_force_and_rotation_to_the_bit():
    """The physics' derivative on scalars (the hot path) against the same Newton-Euler formed from
    RotorcraftDynamics._drag_force and frames.quaternion_rotate: equal bit for bit over random states, winds
    and rotor speeds."""
    import random
    rnd = random.Random(7)
    a = dataclasses.replace(load_airframe("x500"), drag=(0.1, 0.2, 0.3), quadratic_drag=(0.01, 0.02, 0.03))
    dyn = RotorcraftDynamics(a, 9.8, 0.001)
    for _ in range(2000):
        v = [rnd.uniform(-20, 20) for _ in range(3)]
        q = [rnd.uniform(-1, 1) for _ in range(4)]
        n = math.sqrt(sum(c * c for c in q))
        q = [c / n for c in q]
        om = [rnd.uniform(-5, 5) for _ in range(3)]
        tx, ty, tz, thrust = (rnd.uniform(-2, 2) for _ in range(4))
        dyn.air = tuple(rnd.uniform(-10, 10) for _ in range(3))
        dyn._rotor_speed_sum = rnd.uniform(0, 4000)
        (ax, ay, az), _, _ = dyn._deriv(v, q, om, tx, ty, tz, thrust)
        qw, qx, qy, qz = q
        zx, zy, zz = 2 * (qx * qz + qw * qy), 2 * (qy * qz - qw * qx), 1 - 2 * (qx * qx + qy * qy)
        f = dyn._drag_force(v, q)
        m = a.mass
        assert (ax, ay, az) == (-thrust * zx / m + f[0] / m, -thrust * zy / m + f[1] / m,
                                -thrust * zz / m + 9.8 + f[2] / m)
