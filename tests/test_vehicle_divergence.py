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
