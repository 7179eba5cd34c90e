"""Telemetry streams: content, frames, SET_MESSAGE_INTERVAL, ground truth vs estimate, the .tlog."""
from __future__ import annotations

import math
import subprocess
import sys
import time
from collections import defaultdict

import pytest
from pymavlink.dialects.v20 import common as mavlink

from mavlink_defs import frames
from sim_bridge.harness import Client, VehicleProcess, free_udp_port

ODOMETRY, ATTITUDE = mavlink.MAVLINK_MSG_ID_ODOMETRY, mavlink.MAVLINK_MSG_ID_ATTITUDE
SIM_STATE = mavlink.MAVLINK_MSG_ID_SIM_STATE
ACCEPTED = mavlink.MAV_RESULT_ACCEPTED


@pytest.fixture(scope="module")
def paper(tmp_path_factory):
    d = tmp_path_factory.mktemp("streams")
    cfg = d / "vehicle.yaml"
    cfg.write_text("conditions: {noise: {position_power: 1.0e-6, attitude_power: 1.0e-7}}\n"
                   "home: {lat: 40.0, lon: -3.5, alt: 650.0}\n")
    tlog = d / "vehicle.tlog"
    po, pg = free_udp_port(), free_udp_port()
    off, gcs = Client(po), Client(pg)
    vp = VehicleProcess(["--profile", "paper", "--realtime", "--config", cfg, "--seed", "7", "--tlog", tlog,
                         "--offboard-url", f"udpout:127.0.0.1:{po}", "--gcs-url", f"udpout:127.0.0.1:{pg}"])
    try:
        assert off.wait("HEARTBEAT", 5) and gcs.wait("HEARTBEAT", 5)
        yield vp, off, gcs, tlog
    finally:
        vp.stop()
        off.close()
        gcs.close()


def _collect(c, seconds, types):
    out = defaultdict(list)
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        m = c.recv(0.1)
        if m is not None and m.get_type() in types:
            out[m.get_type()].append(m)
    return out


def test_odometry_frames_and_content(paper):
    _, off, _, _ = paper
    m = off.wait("ODOMETRY", 3)
    assert (m.frame_id, m.child_frame_id) == (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD)
    assert m.time_usec % 5000 == 0                                    # simulation time, control-period grid
    # The paper profile starts (frozen while disarmed) at (1, 1, 1) in the paper frame = (1, -1, -1) NED.
    assert (m.x, m.y, m.z) == pytest.approx((1.0, -1.0, -1.0), abs=0.02)
    assert frames.quaternion_norm(m.q) == pytest.approx(1.0, abs=1e-6)
    assert math.isnan(m.pose_covariance[0])


def test_set_message_interval_changes_the_measured_rate(paper):
    _, off, _, _ = paper
    assert off.set_interval(ODOMETRY, 5000).result == ACCEPTED                # 200 Hz
    assert off.set_interval(ATTITUDE, 50000).result == ACCEPTED               # 20 Hz (default 100)
    time.sleep(0.1)
    got = _collect(off, 1.0, {"ODOMETRY", "ATTITUDE"})
    odo, att = got["ODOMETRY"], got["ATTITUDE"]
    # Wall-clock counts depend on the host's load; their ratio is the ratio of the rates (200 / 20 Hz).
    assert len(odo) >= 50 and 7 <= len(odo) / max(len(att), 1) <= 13
    # ... and exactly the requested spacing in simulation time.
    odo, att = odo[2:], att[2:]          # skip what was queued before the change
    assert {b.time_usec - a.time_usec for a, b in zip(odo, odo[1:])} == {5000}
    assert {b.time_boot_ms - a.time_boot_ms for a, b in zip(att, att[1:])} == {50}
    off.command(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, ATTITUDE)
    mi = off.wait("MESSAGE_INTERVAL", 2, lambda m: m.message_id == ATTITUDE)
    assert mi is not None and mi.interval_us == 50000
    assert off.set_interval(ATTITUDE, -1).result == ACCEPTED                   # stop
    time.sleep(0.1)
    assert not _collect(off, 0.5, {"ATTITUDE"})["ATTITUDE"]
    assert off.set_interval(ATTITUDE, 0).result == ACCEPTED                    # back to the default 100 Hz
    time.sleep(0.1)
    both = _collect(off, 0.5, {"ATTITUDE", "ODOMETRY"})
    assert 0.35 <= len(both["ATTITUDE"]) / max(len(both["ODOMETRY"]), 1) <= 0.65   # 100 Hz beside 200 Hz
    assert off.set_interval(mavlink.MAVLINK_MSG_ID_HEARTBEAT, 2e6).result == mavlink.MAV_RESULT_DENIED  # 1 Hz


def test_ground_truth_and_noisy_estimates(paper):
    _, off, gcs, _ = paper
    assert gcs.set_interval(SIM_STATE, 20000).result == ACCEPTED              # SIM_STATE is off until asked for
    got = _collect(gcs, 0.6, {"SIM_STATE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "HOME_POSITION",
                              "ADRC_ESO_STATE", "SYS_STATUS", "BATTERY_STATUS", "EXTENDED_SYS_STATE",
                              "ATTITUDE_QUATERNION"})
    for t in ("SIM_STATE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "ADRC_ESO_STATE", "ATTITUDE_QUATERNION"):
        assert got[t], t
    # Ground truth is exactly the initial state; the estimates carry the configured noise.
    truth = got["SIM_STATE"][-1]
    assert truth.q1 == 1.0 and truth.roll == 0.0
    lat = 40.0 + math.degrees(1.0 / 6378137.0)                         # 1 m North of home
    assert truth.lat_int == round(lat * 1e7) and truth.lat == pytest.approx(lat, abs=1e-5)  # float32 degrees
    assert truth.alt == pytest.approx(651.0, abs=1e-4)
    xs = [m.x for m in got["LOCAL_POSITION_NED"]]
    assert all(abs(x - 1.0) < 0.1 for x in xs) and len(set(xs)) > 1 and any(x != 1.0 for x in xs)
    g = got["GLOBAL_POSITION_INT"][-1]
    assert abs(g.relative_alt - 1000) < 100 and abs(g.lat - round((40.0 + math.degrees(1 / 6378137.0)) * 1e7)) < 20
    eso = got["ADRC_ESO_STATE"][-1]
    assert eso.controller == 0 and len(eso.z1) == 3


def test_tlog_is_readable_by_mavlogdump(paper):
    _, _, _, tlog = paper
    time.sleep(0.3)
    out = subprocess.run([sys.executable, "-m", "pymavlink.tools.mavlogdump", "--types", "HEARTBEAT", str(tlog)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr[-500:]
    lines = [ln for ln in out.stdout.splitlines() if "HEARTBEAT" in ln]
    assert lines and "autopilot : 12" in lines[0]


def test_odometry_twist_is_in_the_body_frame():
    """child_frame_id MAV_FRAME_BODY_FRD: the velocity is rotated into the body (PX4, MAVLink ODOMETRY)."""
    from sim_bridge.telemetry import _ned_to_body
    nose_east = frames.euler_to_quaternion(0.0, 0.0, math.pi / 2)
    assert _ned_to_body(nose_east, 0.0, 1.0, 0.0) == pytest.approx((1.0, 0.0, 0.0), abs=1e-12)
    right_down = frames.euler_to_quaternion(0.3, 0.0, 0.0)
    assert _ned_to_body(right_down, 0.0, 0.0, 1.0) == pytest.approx((0.0, math.sin(0.3), math.cos(0.3)), abs=1e-12)


# PX4's default rates (Hz) of the streams a ground station and MAVSDK read, on each link (sim_bridge.telemetry).
PX4_STREAMS = {"GPS_RAW_INT": (10.0, 1.0), "SYSTEM_TIME": (1.0, 1.0), "VFR_HUD": (10.0, 4.0),
               "ALTITUDE": (10.0, 1.0), "EXTENDED_SYS_STATE": (5.0, 1.0), "ESTIMATOR_STATUS": (1.0, 0.5),
               "MISSION_CURRENT": (1.0, 1.0)}


def _sim_time(m) -> float:
    return m.time_usec / 1e6 if hasattr(m, "time_usec") else m.time_boot_ms / 1e3


def test_px4_streams_at_their_default_rates(paper):
    """The streams PX4 sends, each link at PX4's default rate, spaced on the vehicle's clock; content checks."""
    _, off, gcs, _ = paper
    for link, col in ((off, 0), (gcs, 1)):
        link.drain()           # what queued (and overflowed) while other tests ran
        got = _collect(link, 2.5, set(PX4_STREAMS))
        for name, rates in PX4_STREAMS.items():
            msgs = got[name]
            want = rates[col]
            assert len(msgs) >= max(1, int(2.5 * want * 0.6)), (name, len(msgs))
            # Spacing on the vehicle's clock, for every stream fast enough to show two in 2.5 s (not the GCS
            # link's 0.5 Hz ESTIMATOR_STATUS: its count is checked above, its spacing on the offboard link).
            if want >= 1.0 and name in ("GPS_RAW_INT", "SYSTEM_TIME", "ALTITUDE", "ESTIMATOR_STATUS"):
                assert len(msgs) >= 2, (name, len(msgs))
                gaps = {round(_sim_time(b) - _sim_time(a), 4) for a, b in zip(msgs, msgs[1:])}
                assert gaps == {round(1.0 / want, 4)}, (name, gaps)
    gps = got["GPS_RAW_INT"][-1]
    assert gps.fix_type == mavlink.GPS_FIX_TYPE_3D_FIX and gps.satellites_visible >= 6
    assert gps.lat == pytest.approx(40.0 * 1e7 + math.degrees(1.0 / frames.EARTH_RADIUS) * 1e7, abs=300)
    alt = got["ALTITUDE"][-1]
    assert alt.altitude_amsl == pytest.approx(651.0, abs=0.05) and alt.altitude_local == pytest.approx(1.0, abs=0.05)
    hud = got["VFR_HUD"][-1]
    assert hud.alt == pytest.approx(651.0, abs=0.05) and hud.throttle == 0          # disarmed
    st = got["SYSTEM_TIME"][-1]
    assert abs(st.time_unix_usec / 1e6 - time.time()) < 60
    mc = got["MISSION_CURRENT"][-1]
    assert (mc.total, mc.mission_state) == (0xFFFF, mavlink.MISSION_STATE_NO_MISSION)   # UINT16_MAX: no mission
    # Each of them can be asked for at another rate, and stopped.
    off.drain()
    assert off.set_interval(mavlink.MAVLINK_MSG_ID_VFR_HUD, 100000).result == ACCEPTED     # 10 Hz -> ...
    assert off.set_interval(mavlink.MAVLINK_MSG_ID_GPS_RAW_INT, -1).result == ACCEPTED
    time.sleep(0.1)
    got = _collect(off, 1.0, {"VFR_HUD", "GPS_RAW_INT"})
    assert not got["GPS_RAW_INT"] and got["VFR_HUD"]
    for msgid in (mavlink.MAVLINK_MSG_ID_VFR_HUD, mavlink.MAVLINK_MSG_ID_GPS_RAW_INT):
        assert off.set_interval(msgid, 0).result == ACCEPTED
