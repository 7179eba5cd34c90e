"""A scripted offboard client flies the realistic vehicle over UDP in lockstep: takeoff, hover, roll, offboard loss."""
from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink

from mavlink_defs.px4 import AutoSubMode, MainMode, custom_mode
from sim_bridge.harness import Client, Pilot, VehicleProcess, free_udp_port, odom_paper

LOITER = custom_mode(MainMode.AUTO, AutoSubMode.LOITER)
LAND = custom_mode(MainMode.AUTO, AutoSubMode.LAND)
OFFBOARD = custom_mode(MainMode.OFFBOARD)
ACCEPTED, ARMED = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_MODE_FLAG_SAFETY_ARMED
ODOMETRY = mavlink.MAVLINK_MSG_ID_ODOMETRY


@pytest.fixture
def realistic(tmp_path):
    cfg = tmp_path / "vehicle.yaml"
    cfg.write_text(
        "lockstep_timeout: 0.3\n"
        "freewheel_speed: 5.0\n"
        "params: {COM_OF_LOSS_T: 0.5, COM_FAIL_ACT_T: 1.0, COM_OBL_RC_ACT: 4, MPC_LAND_SPEED: 1.5,\n"
        "         COM_DISARM_LAND: 0.5}\n")
    po, pg = free_udp_port(), free_udp_port()
    off, gcs = Client(po), Client(pg)
    vp = VehicleProcess(["--profile", "realistic", "--lockstep", "--config", cfg,
                         "--offboard-url", f"udpout:127.0.0.1:{po}", "--gcs-url", f"udpout:127.0.0.1:{pg}"])
    try:
        yield vp, off, gcs
    finally:
        vp.stop()
        off.close()
        gcs.close()


def _hover(m):
    return (0.0, 0.0, 0.0, 0.5)   # level, yaw 0, thrust = MPC_THR_HOVER of the realistic profile


def test_takeoff_hover_roll_and_offboard_loss(realistic):
    vp, c, gcs = realistic
    assert c.wait("HEARTBEAT", 5) is not None
    assert c.set_interval(ODOMETRY, 5000).result == ACCEPTED     # ODOMETRY every control period
    p = Pilot(c)
    p.fly(_hover, periods=40)
    assert p.set_mode(_hover, MainMode.OFFBOARD).result == ACCEPTED
    assert p.arm(_hover).result == ACCEPTED
    # Built-in takeoff to MIS_TAKEOFF_ALT (2.5 m), then PX4 switches to Hold.
    takeoff = p.command(_hover, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
    assert takeoff.result == ACCEPTED
    hb = p.fly(_hover, until=lambda m: m.get_type() == "HEARTBEAT" and m.custom_mode == LOITER)
    assert hb is not None and hb.base_mode & ARMED
    assert any(m.text == "Takeoff complete" for m in p.of_type("STATUSTEXT"))
    p.fly(_hover, periods=400)                              # let Hold settle (2 s)
    x0, y0, z0, *_ = odom_paper(p.odom)
    assert 2.2 < z0 < 2.8

    # OFFBOARD while armed (a fresh set-point stream): hover thrust holds altitude.
    assert p.set_mode(_hover, MainMode.OFFBOARD).result == ACCEPTED
    p.fly(_hover, periods=400)                              # 2 s
    x1, y1, z1, *_ = odom_paper(p.odom)
    assert abs(z1 - z0) < 0.05 and abs(x1 - x0) < 0.02 and abs(y1 - y0) < 0.02

    # A positive NED roll tilts the thrust to the right: the vehicle moves East (+y NED).
    e0, n0 = p.odom.y, p.odom.x
    p.fly(lambda m: (0.1, 0.0, 0.0, 0.5 / math.cos(0.1)), periods=200)
    assert p.odom.y - e0 > 0.1
    assert abs(p.odom.x - n0) < 0.02
    att_target = p.of_type("ATTITUDE_TARGET")[-1]
    assert abs(att_target.q[1] - math.sin(0.05)) < 1e-3     # ATTITUDE_TARGET echoes the tracked roll

    # Offboard loss: stop answering.  After COM_OF_LOSS_T (0.5 s) the vehicle holds (failsafe, CRITICAL),
    # after COM_FAIL_ACT_T (1 s) it lands (COM_OBL_RC_ACT 4) and disarms COM_DISARM_LAND after landing.
    p.msgs.clear()
    hb = p.fly(lambda m: None, until=lambda m: m.get_type() == "HEARTBEAT" and not m.base_mode & ARMED,
               wall_timeout=20)
    assert hb is not None, "the vehicle did not land and disarm"
    beats = [(m.custom_mode, m.system_status) for m in p.of_type("HEARTBEAT")]
    critical, landing, on_ground = (mavlink.MAV_STATE_CRITICAL, mavlink.MAV_LANDED_STATE_LANDING,
                                    mavlink.MAV_LANDED_STATE_ON_GROUND)
    assert (LOITER, critical) in beats and (LAND, critical) in beats
    assert beats.index((LOITER, critical)) < beats.index((LAND, critical))
    assert hb.system_status == mavlink.MAV_STATE_STANDBY
    landed = [m.landed_state for m in p.of_type("EXTENDED_SYS_STATE")]
    assert landing in landed and landed[-1] == on_ground
    assert landed.index(landing) < len(landed) - 1 - landed[::-1].index(on_ground)
    texts = [m.text for m in p.of_type("STATUSTEXT")]
    assert any(t.startswith("Failsafe activated") for t in texts)
    assert "Failsafe: offboard lost, land" in texts
    assert "Disarmed by auto disarm on land" in texts
    assert abs(p.odom.z) < 0.05                              # on the ground (NED down = 0)
    # The GCS link saw the same events.
    assert gcs.wait("STATUSTEXT", 3) is not None


def test_takeoff_return_and_land_commands(realistic):
    """MAV_CMD_NAV_TAKEOFF / NAV_RETURN_TO_LAUNCH / NAV_LAND are flown by the built-in position loop."""
    vp, c, _ = realistic
    assert c.wait("HEARTBEAT", 5) is not None
    assert c.set_interval(ODOMETRY, 5000).result == ACCEPTED
    p = Pilot(c)
    p.fly(_hover, periods=20)
    assert p.set_mode(_hover, MainMode.AUTO, AutoSubMode.LOITER).result == ACCEPTED
    assert p.arm(_hover).result == ACCEPTED
    takeoff = p.command(_hover, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, 488.0 + 1.5)
    assert takeoff.result == ACCEPTED                                                    # 1.5 m up
    assert p.fly(_hover, until=lambda m: m.get_type() == "HEARTBEAT" and m.custom_mode == LOITER) is not None
    assert abs(odom_paper(p.odom)[2] - 1.5) < 0.2
    # Move away in OFFBOARD (tilt North), then return: RTL flies home and lands there.
    assert p.set_mode(_hover, MainMode.OFFBOARD).result == ACCEPTED
    p.fly(lambda m: (0.0, 0.15, 0.0, 0.5 / math.cos(0.15)), periods=200)   # paper pitch +0.15 (NED nose down): North
    assert p.odom.x > 0.2
    assert p.command(_hover, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH).result == ACCEPTED
    hb = p.fly(_hover, until=lambda m: m.get_type() == "HEARTBEAT" and m.custom_mode == LAND, wall_timeout=20)
    assert hb is not None and math.hypot(p.odom.x, p.odom.y) < 0.5
    hb = p.fly(_hover, until=lambda m: m.get_type() == "HEARTBEAT" and not m.base_mode & ARMED, wall_timeout=20)
    assert hb is not None and abs(p.odom.z) < 0.05
    assert mavlink.MAV_LANDED_STATE_ON_GROUND in [m.landed_state for m in p.of_type("EXTENDED_SYS_STATE")][-2:]
