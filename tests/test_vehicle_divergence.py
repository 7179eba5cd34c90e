"""A parameter set that makes the loop diverge: refused where it can be known, survived where it cannot."""
from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import common as mavlink

from mavlink_defs.px4 import MainMode, custom_mode
from sim_bridge.harness import Client, Pilot, VehicleProcess, free_udp_port

TERMINATION = custom_mode(MainMode.TERMINATION)
ACCEPTED, INT32 = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_PARAM_TYPE_INT32
ODOMETRY = mavlink.MAVLINK_MSG_ID_ODOMETRY


@pytest.fixture
def paper_vehicle():
    po, pg = free_udp_port(), free_udp_port()
    off, gcs = Client(po), Client(pg)
    vp = VehicleProcess(["--profile", "paper", "--lockstep", "--offboard-url", f"udpout:127.0.0.1:{po}",
                         "--gcs-url", f"udpout:127.0.0.1:{pg}"])
    try:
        yield vp, off
    finally:
        vp.stop()
        off.close()
        gcs.close()


def _hover(m):
    return (0.0, 0.0, 0.0, 0.05)   # level, thrust = MPC_THR_HOVER of the paper profile


def test_unstable_observer_is_refused_and_a_diverging_loop_terminates_the_flight(paper_vehicle):
    vp, c = paper_vehicle
    assert c.wait("HEARTBEAT", 5) is not None
    assert c.set_interval(ODOMETRY, 5000).result == ACCEPTED
    # Forward-Euler ESO: stable only for omega_o T < 2; the vehicle refuses what it can know is unstable.
    assert c.param_set("ATT_ESO_DISC", 1, param_type=INT32).param_value != 0
    refused = c.param_set("ATT_ESO_WO", 1000.0)
    assert refused.param_value == pytest.approx(37.5)
    # With omega_o = 37.5 the Euler observer is stable, but it lags too much for the attitude GPC gain
    # (5e4): the closed loop diverges within a few periods.  The vehicle terminates the flight and lives on.
    p = Pilot(c)
    p.fly(_hover, periods=20)
    assert p.set_mode(_hover, MainMode.OFFBOARD).result == ACCEPTED
    assert p.arm(_hover).result == ACCEPTED
    hb = p.fly(lambda m: (0.1, 0.0, 0.0, 0.05),
               until=lambda m: m.get_type() == "HEARTBEAT" and m.custom_mode == TERMINATION, wall_timeout=20)
    assert hb is not None
    texts = [m.text for m in p.of_type("STATUSTEXT")]
    assert any("diverged" in t for t in texts), texts
    assert vp.proc.poll() is None                      # still running
    assert c.param_get("MPC_THR_HOVER") is not None    # and still answering


def test_huge_message_interval_is_denied_and_get_interval_still_answers(paper_vehicle):
    vp, c = paper_vehicle
    assert c.wait("HEARTBEAT", 5) is not None
    assert c.set_interval(ODOMETRY, 3e9).result != ACCEPTED
    assert c.command(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, ODOMETRY).result == ACCEPTED
    assert c.wait("MESSAGE_INTERVAL", 3) is not None
    assert vp.proc.poll() is None


def test_int32_parameter_whose_bytes_read_as_inf_is_answered(paper_vehicle):
    vp, c = paper_vehicle
    assert c.wait("HEARTBEAT", 5) is not None
    before = c.param_get("ATT_GPC_N")
    reply = c.param_set("ATT_GPC_N", 2139095040, param_type=INT32)   # the bit pattern of +Inf as float32
    assert reply is not None and reply.param_value == before.param_value   # refused (out of range), not dropped
    assert vp.proc.poll() is None


def test_a_failsafe_hold_entered_at_speed_brakes_and_holds(tmp_path):
    """The companion leaves the vehicle tilted and fast, then stops: the offboard-loss hold brakes the reference
    from the vehicle's velocity to the braking point (MPC_ACC_HOR) and holds there, within the tilt limit
    MPC_TILTMAX_AIR on every profile.  (Chasing the point the hold began at, the paper profile's unlimited
    loop reached 1800 m/s.)"""
    import math
    profile = "paper"
    cfg = tmp_path / "v.yaml"
    cfg.write_text("lockstep_timeout: 0.2\nfreewheel_speed: 10.0\n")
    po, pg = free_udp_port(), free_udp_port()
    off, gcs = Client(po), Client(pg)
    vp = VehicleProcess(["--profile", profile, "--lockstep", "--config", cfg, "--offboard-url", f"udpout:127.0.0.1:{po}",
                         "--gcs-url", f"udpout:127.0.0.1:{pg}"])
    try:
        assert off.wait("HEARTBEAT", 5) is not None
        hover = off.param_get("MPC_THR_HOVER").param_value
        assert off.set_interval(ODOMETRY, 5000).result == ACCEPTED
        p = Pilot(off)
        level = lambda m: (0.0, 0.0, 0.0, hover)
        p.fly(level, periods=30)
        assert p.set_mode(level, MainMode.OFFBOARD).result == ACCEPTED and p.arm(level).result == ACCEPTED
        tilt = 0.4
        p.fly(lambda m: (tilt, tilt, 0.0, 1.1 * hover / math.cos(tilt) ** 2), periods=400)   # 2 s: speed builds up
        fast = math.dist((0, 0, 0), (p.odom.vx, p.odom.vy, p.odom.vz))
        assert fast > 5.0, fast
        t0, speeds = p.odom.time_usec, []
        while p.odom.time_usec - t0 < 40_000_000:              # stop answering: lockstep timeout, then the hold
            assert p.fly(lambda m: None, until=lambda m: m.get_type() == "ODOMETRY", wall_timeout=5) is not None
            speeds.append(math.dist((0, 0, 0), (p.odom.vx, p.odom.vy, p.odom.vz)))
        texts = [m.text for m in p.msgs if m.get_type() == "STATUSTEXT"]
        assert any("position hold" in t for t in texts), texts
        assert not any("termination" in t.lower() for t in texts), texts
        assert max(speeds) < 40.0 and max(speeds[-200:]) < 0.05, (max(speeds), speeds[-1])
    finally:
        vp.stop()
        off.close()
        gcs.close()
