"""The companion's control step (frames, stamps, saturation, landing) and its CLI's bad-input paths.

Wire encodings are real: setpoints are packed by the companion's MAVLink encoder and decoded by
the vehicle's inbound gate and set-point handler; states are built by the vehicle's telemetry.
"""
from __future__ import annotations

import math
import socket
import threading
import time
from dataclasses import replace

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion import cli
from companion.mission import build_mission, load_mission
from companion.offboard import (COMPANION_COMPID, COMPANION_SYSID, TYPE_MASK_ATTITUDE, ControlStep, VehicleState,
                                attitude_setpoint, decode_odometry)
from companion.flightplan import plan_for
from mavlink_defs import dialect
from mavlink_defs.connection import free_udp_port as _free_port
from mavlink_defs.frames import euler_to_quaternion, paper_euler_to_ned_quaternion, quaternion_to_euler
from mavlink_defs.gate import InboundGate
from sim_bridge import telemetry
from sim_bridge.config import load_vehicle_config
from sim_bridge.estimator import EstimatorParams
from sim_bridge.vehicle import Vehicle

MOD = dialect.load()


def _companion_encoder():
    return MOD.MAVLink(None, COMPANION_SYSID, COMPANION_COMPID)


def _wire(msg, encoder, gate):
    """Pack with ``encoder`` and decode with ``gate``: exactly what crosses the UDP link."""
    buf = bytes(msg.pack(encoder))
    out = gate.feed(buf)
    assert len(out) == 1, gate.rejected
    return out[0]


@pytest.fixture(scope="module")
def paper_vehicle():
    return Vehicle(load_vehicle_config("paper"))


angles = st.floats(-1.4, 1.4, allow_nan=False)


@settings(max_examples=150, deadline=None)
@given(phi=angles, theta=angles, psi=st.floats(-math.pi + 1e-6, math.pi, allow_nan=False),
       u1_frac=st.floats(-1.0, 1.0, allow_nan=False))
def test_frame_round_trip_setpoint(paper_vehicle, phi, theta, psi, u1_frac):
    """Paper-frame attitude and thrust -> SET_ATTITUDE_TARGET -> what the vehicle decodes."""
    v = paper_vehicle
    hover, g = v.hover, v.g
    U1 = u1_frac * g / hover
    q, thrust = attitude_setpoint(phi, theta, psi, U1, hover, g)
    msg = MOD.MAVLink_set_attitude_target_message(1234, v.sysid, v.compid, TYPE_MASK_ATTITUDE, list(q), 0, 0, 0,
                                                  thrust)
    got = _wire(msg, _companion_encoder(), InboundGate(v.sysid, v.compid))
    v.on_setpoint(got)
    phi_v, theta_v, psi_v, U1_v = v.sp
    assert v.sp_stamp_ms == 1234
    assert phi_v == pytest.approx(phi, abs=2e-6)
    assert theta_v == pytest.approx(theta, abs=2e-6)
    assert math.remainder(psi_v - psi, 2 * math.pi) == pytest.approx(0.0, abs=2e-6)
    assert U1_v == pytest.approx(U1, abs=1e-6 * g / hover)


@settings(max_examples=100, deadline=None)
@given(pos=st.tuples(*[st.floats(-50, 50, allow_nan=False)] * 3),
       att=st.tuples(angles, angles, st.floats(-3.0, 3.0, allow_nan=False)),
       vel=st.tuples(*[st.floats(-5, 5, allow_nan=False)] * 3))
def test_odometry_decodes_to_the_paper_state(pos, att, vel):
    """The vehicle's ODOMETRY (NED pose, FRD twist) decodes to its paper-frame state (its estimator model off)."""
    cfg = load_vehicle_config("realistic")
    v = Vehicle(replace(cfg, conditions=replace(cfg.conditions, estimator=EstimatorParams())))
    v.dyn.s = [*pos, *att, *vel, 0.0, 0.0, 0.0]
    v.begin_period()
    vehicle_enc = MOD.MAVLink(None, v.sysid, v.compid)
    got = _wire(telemetry.odometry(v, MOD), vehicle_enc, InboundGate(COMPANION_SYSID, COMPANION_COMPID))
    s = decode_odometry(got)
    assert s.time_usec == v.t_us
    assert (s.x, s.y, s.z) == pytest.approx(pos, abs=1e-5 * 50)
    assert (s.phi, s.theta) == pytest.approx(att[:2], abs=1e-5)
    assert math.remainder(s.psi - att[2], 2 * math.pi) == pytest.approx(0.0, abs=1e-5)
    assert (s.vx, s.vy, s.vz) == pytest.approx(vel, abs=1e-4)


def _state(t_us, x, y, z, phi=0.0, theta=0.0, psi=0.0, vz=0.0):
    return VehicleState(t_us, x, y, z, phi, theta, psi, 0.0, 0.0, vz)


def _tilt(q):
    w, x, y, z = q
    return math.acos(max(-1.0, min(1.0, 1 - 2 * (x * x + y * y))))


def test_step_stamps_and_saturation():
    m = load_mission("square")
    c = ControlStep(plan_for(m), hover_thrust=0.5)
    lo, hi = m.limits.thrust
    c.start(_state(7_000_000, 0.0, 0.0, 0.0))
    assert c.mission_time(_state(7_000_000, 0, 0, 0)) == 0.0
    t = 7_000_000
    thrusts, tilts = [], []
    # A state far from the reference (0.8 m off, falling; within the take-off's 2 m divergence bound):
    # the loop saturates.
    for k in range(400):
        t += 5000
        res = c.step(_state(t + 3, 0.8, -0.8, 0.5, vz=-1.0))
        assert res.event is None
        assert res.setpoint.time_boot_ms == (t + 3) // 1000
        thrusts.append(res.setpoint.thrust)
        tilts.append(_tilt(res.setpoint.q))
    assert lo <= min(thrusts) and max(thrusts) <= hi
    assert max(thrusts) == pytest.approx(hi)
    assert max(tilts) <= m.limits.tilt_max + 1e-9
    assert max(tilts) == pytest.approx(m.limits.tilt_max, abs=1e-6)
    assert c.saturated_steps > 0 and c.clamped == 0
    assert c.samples == 400 and c.metrics()["peak_error"]["x"] == pytest.approx(0.8)


def test_unlimited_loop_is_the_paper_inversion():
    """limits: null flies eq. (4)-(6) as printed; the thrust on the wire is only guarded."""
    m = load_mission("setpoint")
    c = ControlStep(plan_for(m), hover_thrust=0.05)
    assert c.limits.unlimited and c.wire_range == (-1.0, 1.0)
    s0 = _state(0, 1.0, 1.0, 1.0)
    c.start(s0)
    res = c.step(s0)
    ref = ControlStep(plan_for(m), hover_thrust=0.05).position
    ref.reset(1.0, 1.0, 1.0)
    U1, phi_d, theta_d = ref.step((0.0, 0.0, 0.0), (1.0, 1.0, 1.0, 0.0))
    q, thrust = attitude_setpoint(phi_d, theta_d, 1.0, U1, 0.05)
    assert res.setpoint.q == pytest.approx(q) and res.setpoint.thrust == pytest.approx(thrust)


def test_neutral_setpoints():
    m = load_mission("square")
    c = ControlStep(plan_for(m), hover_thrust=0.5)
    s = _state(12_345_678, 0.0, 0.0, 0.0, psi=0.7)
    hover = c.neutral(s)
    idle = c.neutral(s, idle=True)
    assert hover.time_boot_ms == 12_345
    assert hover.thrust == pytest.approx(0.5) and idle.thrust == 0.0
    assert hover.q == pytest.approx(paper_euler_to_ned_quaternion(0.0, 0.0, 0.7))


def test_land_ends_on_the_ground():
    m = build_mission({"name": "hop", "segments": [{"type": "takeoff", "altitude": 1.0, "speed": 2.0, "settle": 0.5},
                                                   {"type": "land", "speed": 1.0, "timeout": 5.0}]}, "inline")
    c = ControlStep(plan_for(m), hover_thrust=0.5)
    t = 0
    c.start(_state(t, 0.0, 0.0, 0.0))
    events, z = [], 0.0
    for k in range(2000):
        t += 5000
        res = c.step(_state(t, 0.0, 0.0, z))
        if res.event:
            events.append((res.event, c.mission_time(_state(t, 0, 0, 0))))
            break
        # The vehicle follows the reference, stopped by the ground.
        z = max(c.last_row[5], 0.0)
    assert events and events[0][0] == "landed"
    # takeoff 0.5 s + settle 0.5 s, descent 1 s, then on the ground for the 0.5 s hold.
    assert events[0][1] == pytest.approx(2.5, abs=0.05)
    assert c.complete


def test_land_timeout_when_the_ground_is_not_reached():
    m = build_mission({"name": "stuck", "segments": [{"type": "land", "speed": 1.0, "timeout": 1.0}]}, "inline")
    c = ControlStep(plan_for(m), hover_thrust=0.5)
    c.start(_state(0, 0.0, 0.0, 0.0))
    ev = None
    for k in range(1, 1000):
        res = c.step(_state(k * 5000, 0.0, 0.0, 0.8))     # hovering: never lands
        if res.event:
            ev = (res.event, k * 0.005)
            break
    assert ev is not None and ev[0] == "land_timeout" and ev[1] == pytest.approx(1.0, abs=0.01)


def test_euler_branch_followed_through_the_quaternion():
    """|theta| > pi/2 comes back from a quaternion as (phi+pi, pi-theta, psi+pi); the loop sees the continuous one."""
    m = load_mission("setpoint")
    c = ControlStep(plan_for(m), hover_thrust=0.05)
    path = [(-0.1 * k, 0.25 * k, 0.9 + 0.02 * k) for k in range(10)] + \
           [(-1.0 + 0.1 * k, 2.25 - 0.25 * k, 1.1 - 0.02 * k) for k in range(10)]
    t = 0
    for k, (phi, theta, psi) in enumerate(path):
        wphi, wth, wpsi = quaternion_to_euler(euler_to_quaternion(phi, -theta, -psi))  # NED, principal branch
        s = VehicleState(t, 1.0, 1.0, 1.0, wphi, -wth, -wpsi)
        if k == 0:
            c.start(s)
        c.step(s)
        row = c.last_row
        assert (row[10], row[11], row[12]) == pytest.approx((phi, theta, psi), abs=1e-9)
        t += 5000


# --------------------------------------------------------------------------- CLI bad input

def _one_line_error(capsys, code, *words):
    out = capsys.readouterr()
    err_lines = [l for l in out.err.splitlines() if l.startswith("adrc-sitl companion: error:")]
    assert code == 2, out.err
    assert len(err_lines) == 1, out.err
    assert "Traceback" not in out.err
    for w in words:
        assert w in err_lines[0], err_lines[0]


@pytest.mark.parametrize("url", ["udpin:127.0.0.1", "tcp:127.0.0.1:5760", "udpin:127.0.0.1:99999", "nonsense",
                                 "udpout::14540"])
def test_bad_connect_url(capsys, url):
    code = cli.main(["companion", "--connect", url, "--mission", "setpoint"])
    _one_line_error(capsys, code, "--connect", url)


def test_bad_mission_and_params_files(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("segments:\n  - {type: circle, center: [0, 0, 1], radius: 0, omega: 1, duration: 5}\n")
    code = cli.main(["companion", "--mission", str(bad)])
    _one_line_error(capsys, code, str(bad), "segments[0].radius", "0")
    params = tmp_path / "params.yaml"
    params.write_text("position: {gpc: {N: 200, Nu: 20, lamda: 0.1}}\n")
    code = cli.main(["companion", "--mission", "setpoint", "--params", str(params)])
    _one_line_error(capsys, code, str(params), "position.gpc.lamda", "unknown key")
    params.write_text("position: {eso: {omega_o: -3}}\n")
    code = cli.main(["companion", "--mission", "setpoint", "--params", str(params)])
    _one_line_error(capsys, code, "position.eso.omega_o", "-3")
    code = cli.main(["companion", "--mission", "setpoint", "--feedback-timeout", "-1"])
    _one_line_error(capsys, code, "--feedback-timeout")


def test_vehicle_that_never_answers(capsys):
    port = _free_port()
    t0 = time.monotonic()
    code = cli.main(["companion", "--connect", f"udpin:127.0.0.1:{port}", "--mission", "setpoint",
                     "--heartbeat-timeout", "0.4"])
    assert time.monotonic() - t0 < 5.0
    _one_line_error(capsys, code, "no HEARTBEAT", f"127.0.0.1:{port}", "0.4 s")


def test_vehicle_that_is_not_a_multicopter(capsys):
    port = _free_port()
    stop = threading.Event()

    def fixed_wing():
        enc = MOD.MAVLink(None, 1, 1)
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            while not stop.is_set():
                s.sendto(bytes(MOD.MAVLink_heartbeat_message(1, 12, 1, 0, 3, 3).pack(enc)), ("127.0.0.1", port))
                time.sleep(0.05)
        finally:
            s.close()

    code = _companion_beside(fixed_wing, stop, port)
    _one_line_error(capsys, code, "MAV_TYPE 1", "not a multicopter")


def _companion_beside(peer, stop: threading.Event, port: int) -> int:
    """``adrc-sitl companion`` on ``port`` (the set-point mission) while ``peer`` runs on a thread; its exit code."""
    th = threading.Thread(target=peer, daemon=True)
    th.start()
    try:
        return cli.main(["companion", "--connect", f"udpin:127.0.0.1:{port}", "--mission", "setpoint",
                         "--heartbeat-timeout", "5"])
    finally:
        stop.set()
        th.join(2)


def test_an_autopilot_that_streams_is_asked_for_its_heartbeat_once(capsys):
    """PX4 streams on an onboard link from boot; its HEARTBEAT is 1 Hz.  This stand-in never sends one on its own:
    the companion finds it only by asking (MAV_CMD_REQUEST_MESSAGE), and asks once."""
    port = _free_port()
    stop = threading.Event()
    requests = []

    def autopilot():
        enc = MOD.MAVLink(None, 1, 1)
        gate = InboundGate(1, 1, module=MOD)
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.settimeout(0.02)
        try:
            while not stop.is_set():
                s.sendto(bytes(MOD.MAVLink_attitude_message(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0).pack(enc)),
                         ("127.0.0.1", port))
                try:
                    data, addr = s.recvfrom(2048)
                except socket.timeout:
                    continue
                for m in gate.feed(data, addr):
                    if m.get_type() == "COMMAND_LONG" and m.command == MOD.MAV_CMD_REQUEST_MESSAGE:
                        requests.append((m.target_system, m.target_component, int(m.param1)))
                        s.sendto(bytes(MOD.MAVLink_heartbeat_message(1, 12, 1, 0, 3, 3).pack(enc)), addr)
        finally:
            s.close()

    t0 = time.monotonic()
    code = _companion_beside(autopilot, stop, port)
    assert time.monotonic() - t0 < 4.0
    _one_line_error(capsys, code, "MAV_TYPE 1", "not a multicopter")
    assert requests == [(1, 1, MOD.MAVLINK_MSG_ID_HEARTBEAT)], requests


@pytest.mark.parametrize("flag", ["--tlog", "--csv", "--result"])
def test_unwritable_output_path_is_bad_input_before_any_socket(tmp_path, flag):
    import subprocess
    import sys
    p = subprocess.run([sys.executable, "-m", "companion.offboard", "--connect", "udpin:127.0.0.1:9",
                        "--mission", "setpoint", flag, str(tmp_path / "missing" / "out.file")],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2
    assert "does not exist" in p.stderr and flag in p.stderr and "Traceback" not in p.stderr


def test_a_read_only_output_file_is_bad_input_and_left_untouched(tmp_path):
    import os
    import subprocess
    import sys
    f = tmp_path / "old.tlog"
    f.write_bytes(b"keep")
    f.chmod(0o444)
    if os.access(f, os.W_OK):
        pytest.skip("running as a user who can write read-only files")
    p = subprocess.run([sys.executable, "-m", "companion.offboard", "--connect", "udpin:127.0.0.1:9",
                        "--mission", "setpoint", "--tlog", str(f)], capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "not writable" in p.stderr and "Traceback" not in p.stderr
    assert f.read_bytes() == b"keep"


# --------------------------------------------------------------------------- acceptance: honest outcomes

def _fly(mission: dict, state_at, hover=0.5, periods=None):
    """Run the control step over ``state_at(tau) -> VehicleState fields`` until the mission ends."""
    m = build_mission(mission, "inline")
    c = ControlStep(plan_for(m), hover_thrust=hover)
    c.start(_state(0, *state_at(0.0)[:3]))
    for k in range(1, periods or 100_000):
        t = k * 5000
        x, y, z, *rest = state_at(t * 1e-6)
        res = c.step(VehicleState(t, x, y, z, *(rest + [0.0] * (3 - len(rest)))))
        if res.event:
            return c, res.event
    return c, None


HOP = [{"type": "takeoff", "altitude": 1.0, "speed": 1.0, "settle": 1.0},
       {"type": "hold", "duration": 4.0}]


def test_a_takeoff_that_never_leaves_the_ground_fails():
    c, ev = _fly({"name": "hop", "segments": HOP}, lambda t: (0.0, 0.0, 0.0))
    assert ev == "complete"      # flown to the end (1 m below the hold: inside its 2 m divergence bound)
    assert c.outcomes[0]["type"] == "takeoff" and not c.outcomes[0]["criteria"]["reach"]["passed"]
    assert c.outcomes[0]["criteria"]["reach"]["measured"] == pytest.approx(1.0, abs=1e-6)
    assert c.failure().startswith("segment 1/2 takeoff: reach 1 > 0.3")


def _tracking(t, dz=0.0, tilt=0.0):
    """A vehicle that follows the hop's reference exactly (plus a z offset and a roll)."""
    return (0.0, 0.0, min(t, 1.0) + dz, tilt, 0.0, 0.0)


def test_a_vehicle_that_follows_the_mission_passes_every_criterion():
    c, ev = _fly({"name": "hop", "segments": HOP}, _tracking)
    assert ev == "complete" and c.failure() == ""
    assert [o["type"] for o in c.outcomes] == ["takeoff", "hold"] and all(o["passed"] for o in c.outcomes)
    assert set(c.outcomes[1]["criteria"]) == {"max_error", "settle_error", "settle_yaw", "tilt_pp", "max_tilt",
                                              "clearance"}


def test_ground_contact_in_the_air_fails():
    def dips(t):
        return _tracking(t, dz=-0.99 if 3.0 < t < 3.2 else 0.0)
    c, ev = _fly({"name": "hop", "segments": HOP}, dips)
    assert ev == "complete"
    crit = c.outcomes[1]["criteria"]
    assert not crit["clearance"]["passed"] and crit["clearance"]["measured"] == pytest.approx(0.01, abs=1e-6)
    assert "clearance 0.01 < 0.05" in c.failure()


def test_a_limit_cycle_in_a_hold_fails():
    def swings(t):
        return _tracking(t, tilt=0.1 * math.sin(2 * math.pi * t) if t > 2.0 else 0.0)
    c, ev = _fly({"name": "hop", "segments": HOP}, swings)
    crit = c.outcomes[1]["criteria"]
    # The tilt is the angle from the vertical, |roll| here: it swings 0 .. 0.1 rad.
    assert not crit["tilt_pp"]["passed"] and crit["tilt_pp"]["measured"] == pytest.approx(0.1, abs=0.005)
    assert crit["settle_error"]["passed"]          # position fine: only the oscillation fails


def test_divergence_ends_the_flight_at_once():
    def runs_away(t):
        return (0.0, 0.0, min(t, 1.0) + max(0.0, t - 2.5) * 5.0)
    c, ev = _fly({"name": "hop", "segments": HOP}, runs_away)
    assert ev == "diverged"
    crit = c.outcomes[-1]["criteria"]
    assert not crit["max_error"]["passed"] and 2.0 < crit["max_error"]["measured"] < 2.1
    assert c.mission_time(_state(int(c.last_row[1]), 0, 0, 0)) < 3.0


def test_a_segments_accept_key_overrides_its_defaults():
    segs = [HOP[0], dict(HOP[1], accept={"tilt_pp": 0.5, "settle_error": None})]
    c, _ = _fly({"name": "hop", "segments": segs}, lambda t: _tracking(t, tilt=0.1 * math.sin(2 * math.pi * t)))
    crit = c.outcomes[1]["criteria"]
    assert crit["tilt_pp"]["limit"] == 0.5 and crit["tilt_pp"]["passed"] and "settle_error" not in crit
    with pytest.raises(Exception, match=r"segments\[1\]\.accept\.tilt_ppp: unknown key"):
        build_mission({"segments": [HOP[0], dict(HOP[1], accept={"tilt_ppp": 1})]}, "inline")


def test_segments_after_a_divergence_are_listed_as_not_flown():
    segs = HOP + [{"type": "land", "speed": 1.0}]
    c, ev = _fly({"name": "hop", "segments": segs},
                 lambda t: (0.0, 0.0, min(t, 1.0) + max(0.0, t - 2.5) * 5.0))
    assert ev == "diverged"
    assert [(o["type"], o["passed"], o.get("flown", True)) for o in c.outcomes] == [
        ("takeoff", True, True), ("hold", False, True), ("land", False, False)]


def test_a_non_finite_position_is_no_state_and_a_non_finite_command_diverges():
    m = MOD.MAVLink_odometry_message(1, 1, 8, 1.0, float("nan"), -1.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
                                     0.0, 0.0, 0.0, [float("nan")] * 21, [float("nan")] * 21, 0, 0, 0)
    with pytest.raises(ValueError, match="not finite"):
        decode_odometry(m)
    from companion.acceptance import Acceptance, SegmentMonitor
    mon = SegmentMonitor(Acceptance(max_error=1.0), None, None)
    assert mon.add(0.0, 0.5, 0.0, 0.0, 0.0, 1.0)
    assert not mon.add(0.005, float("nan"), 0.0, 0.0, 0.0, 1.0)     # NaN is divergence, not "fine"
    assert mon.max_error == math.inf


def test_yaw_error_is_taken_the_short_way_round():
    segs = [{"type": "yaw", "psi": -3.1, "duration": 4.0}]
    c, ev = _fly({"name": "turn", "segments": segs}, lambda t: (0.0, 0.0, 1.0, 0.0, 0.0, 3.1 if t < 0.01 else -3.1 + 2 * math.pi))
    assert ev == "complete"
    crit = c.outcomes[0]["criteria"]
    assert crit["settle_yaw"]["passed"] and crit["settle_yaw"]["measured"] < 1e-9


def test_steps_after_a_divergence_repeat_the_end_and_judge_nothing_again():
    c, ev = _fly({"name": "hop", "segments": HOP}, lambda t: (0.0, 0.0, min(t, 1.0) + max(0.0, t - 2.5) * 5.0))
    assert ev == "diverged"
    judged = list(c.outcomes)
    for k in range(5):
        res = c.step(_state(10_000_000 + k * 5000, 0.0, 0.0, 50.0))
        assert res.event == "diverged"
    assert c.outcomes == judged


def test_usage_errors_are_one_line_exit_2_and_write_nothing(tmp_path, capsys):
    """Every usage error of every command: one line on stderr naming the option and what is allowed (argparse's
    usage block only with --help), exit 2, nothing written; a mission naming an unknown profile and a udpin port
    held by another socket (bound with SO_REUSEADDR, as pymavlink's and MAVProxy's udpin are) too."""
    moon = tmp_path / "moon.yaml"
    moon.write_text("name: m\nprofile: moon\nsegments: [{type: hold, duration: 1}]\n")
    key = tmp_path / "k.key"
    held = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    held.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    held.bind(("127.0.0.1", 0))
    out = tmp_path / "runs"
    cases = [(["launch", "--instance", "abc", "--out", str(out)], "--instance"),
             (["launch", "--instance", "254", "--out", str(out)], "--instance"),
             (["launch", "--controller", "bogus", "--out", str(out)], "--controller"),
             (["launch", "--profile", "bogus", "--out", str(out)], "--profile"),
             (["launch", "--signing-key", str(key), "--no-signing", "--out", str(out)], "--no-signing"),
             (["launch", "--mission", str(moon), "--out", str(out)], "profile: value 'moon' not allowed"),
             (["companion", "--controller", "bogus"], "--controller"),
             (["companion", "--connect", "udpin:127.0.0.1:0", "--mission", str(moon)], "value 'moon' not allowed"),
             (["companion", "--connect", f"udpin:127.0.0.1:{held.getsockname()[1]}", "--mission", "setpoint"],
              "Address already in use"),
             (["vehicle", "--instance", "254"], "--instance"),
             (["montecarlo", "--vehicles", "x"], "--vehicles"),
             (["reproduce", "--table", "7"], "--table"),
             (["bogus"], "COMMAND")]
    try:
        for argv, words in cases:
            code = cli.main(argv)
            err = capsys.readouterr().err
            lines = [ln for ln in err.splitlines() if ln.strip()]
            assert code == 2 and len(lines) == 1 and words in lines[0] and "Traceback" not in err, (argv, err)
    finally:
        held.close()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["moon.yaml"]          # nothing written
