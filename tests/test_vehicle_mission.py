"""AUTO_MISSION and offboard position / velocity set-points flown by the whole vehicle in-process (no sockets).

The vehicle (sim_bridge.vehicle.Vehicle, with its profile's airframe design) gets its mission through
the mission protocol's messages and flies it with its built-in position loop on the true physics:
the items are reached in order, the landing is detected and the vehicle disarms, on the ground
profile and on the paper's profile without ground; a mission can be restarted at an item, also after
it finished; position and velocity set-points arrive where they say.
"""
from __future__ import annotations

import math
import statistics

import pytest
from pymavlink.dialects.v20 import common as C

from companion.config import airframe_layers, resolve_control
from mavlink_defs import dialect
from mavlink_defs.px4 import AutoSubMode, MainMode
from sim_bridge.config import load_vehicle_config
from sim_bridge.vehicle import Vehicle

mod = dialect.load()
GCS = (255, 190)
R_EARTH = 6378137.0


def wire(msg, src=GCS):
    enc, dec = mod.MAVLink(None, *src), mod.MAVLink(None)
    return dec.decode(bytearray(msg.pack(enc)))


def vehicle(profile: str) -> Vehicle:
    cfg = load_vehicle_config(profile)
    return Vehicle(cfg, resolve_control(airframe_layers(profile, cfg.attitude)))


def item(v, seq, command, north=0.0, east=0.0, z=3.0, p1=0.0, p2=0.0, p4=math.nan, here=False):
    h = v.cfg.home
    lat = h.lat + math.degrees(north / R_EARTH)
    lon = h.lon + math.degrees(east / (R_EARTH * math.cos(math.radians(h.lat))))
    x, y = (0, 0) if here else (round(lat * 1e7), round(lon * 1e7))
    return mod.MAVLink_mission_item_int_message(1, 1, seq, C.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, command, 0, 1,
                                                p1, p2, 0.0, p4, x, y, z, 0)


def upload(v, items):
    ms = v.missions
    out = ms.handle(wire(mod.MAVLink_mission_count_message(1, 1, len(items), 0)), 0.0)
    for it in items:
        assert out and out[-1].get_type() == "MISSION_REQUEST_INT" and out[-1].seq == it.seq
        out = ms.handle(wire(it), 0.0)
    assert out[-1].get_type() == "MISSION_ACK" and out[-1].type == C.MAV_MISSION_ACCEPTED


def fly(v, seconds, until=None):
    reached = []
    for _ in range(int(round(seconds / v.T))):
        v.begin_period()
        v.step()
        new = list(v.mission_reached)
        v.mission_reached.clear()
        reached += new
        if until is not None and until(v, new, reached):
            break
    return reached


def arm(v):
    assert v.command(C.MAV_CMD_COMPONENT_ARM_DISARM, (1, 0, 0, 0, 0, 0, 0)) == C.MAV_RESULT_ACCEPTED


@pytest.mark.parametrize("profile", ["realistic", "paper"])
def test_a_mission_is_flown_item_by_item_and_ends_landed_and_disarmed(profile):
    v = vehicle(profile)
    items = [item(v, 0, C.MAV_CMD_NAV_TAKEOFF, z=3.0, here=True),
             item(v, 1, C.MAV_CMD_NAV_WAYPOINT, 3.0, 0.0, 3.0, p2=0.3),
             item(v, 2, C.MAV_CMD_DO_CHANGE_SPEED, p2=1.0, here=True),
             item(v, 3, C.MAV_CMD_NAV_WAYPOINT, 3.0, -2.0, 3.0, p1=1.0, p2=0.3, p4=-90.0),
             item(v, 4, C.MAV_CMD_NAV_LAND, here=True)]
    upload(v, items)
    assert v.request_mode(int(MainMode.AUTO), int(AutoSubMode.MISSION)) == C.MAV_RESULT_ACCEPTED
    arm(v)
    t = {}

    def note(v, new, reached):
        for seq in new:
            t.setdefault(seq, v.t_us / 1e6)
            if seq in (1, 3):
                n, e = (3.0, 0.0) if seq == 1 else (3.0, -2.0)
                # x North, y West in the paper frame
                assert math.hypot(v.dyn.s[0] - n, v.dyn.s[1] + e) < 0.35, (seq, v.dyn.s[:3])
        return not v.armed
    reached = fly(v, 90.0, note)
    assert reached == [0, 1, 2, 3, 4], reached
    assert not v.armed, "auto-disarm after the mission's landing"
    assert abs(v.dyn.s[2]) < 0.05                                               # at the home altitude
    assert v.dyn.s[5] == pytest.approx(math.pi / 2, abs=math.radians(13))      # yaw -90 deg NED = +pi/2 paper
    assert t[3] - t[2] >= 1.0                                                  # the hold time


def test_mission_without_takeoff_on_the_ground_climbs_first_and_can_restart_after_it_finished():
    v = vehicle("realistic")
    upload(v, [item(v, 0, C.MAV_CMD_NAV_WAYPOINT, 1.0, 0.0, 2.0, p2=0.3),
               item(v, 1, C.MAV_CMD_NAV_LOITER_TIME, 1.0, 0.0, 2.0, p1=0.5)])
    v.request_mode(int(MainMode.AUTO), int(AutoSubMode.MISSION))
    arm(v)
    assert fly(v, 30.0, lambda v, new, r: 1 in new) == [0, 1]
    assert v.mission_state() == C.MISSION_STATE_COMPLETE
    assert v.dyn.s[2] > 1.5 and v.armed                      # holds in the air once finished
    # Setting the current item after the mission finished flies it again from there.
    assert v.command(C.MAV_CMD_DO_SET_MISSION_CURRENT, (0, 0, 0, 0, 0, 0, 0)) == C.MAV_RESULT_ACCEPTED
    assert fly(v, 30.0, lambda v, new, r: 1 in new) == [0, 1]


def test_mission_mode_needs_a_mission_in_the_air():
    v = vehicle("realistic")
    arm(v)
    assert v.command(C.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, math.nan)) == C.MAV_RESULT_ACCEPTED
    fly(v, 4.0)
    assert v.request_mode(int(MainMode.AUTO), int(AutoSubMode.MISSION)) == C.MAV_RESULT_TEMPORARILY_REJECTED


def _position_target(v, mask, pos=(0, 0, 0), vel=(0, 0, 0), yaw=0.0, frame=C.MAV_FRAME_LOCAL_NED):
    return mod.MAVLink_set_position_target_local_ned_message(v.t_us // 1000, 1, 1, frame, mask, *pos, *vel,
                                                              0, 0, 0, yaw, 0)


POSITION, VELOCITY = 0b100111111000, 0b100111000111      # position (velocity) and yaw


def test_offboard_position_and_velocity_set_points():
    v = vehicle("realistic")
    arm(v)
    v.command(C.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, math.nan))
    fly(v, 4.0)

    def hold(mask, seconds, **kw):
        for _ in range(int(round(seconds / v.T))):
            v.on_position_target(wire(_position_target(v, mask, **kw)))
            v.begin_period()
            v.step()
    hold(POSITION, 0.1, pos=(0.0, 0.0, -2.5))
    assert v.request_mode(int(MainMode.OFFBOARD), 0) == C.MAV_RESULT_ACCEPTED
    hold(POSITION, 12.0, pos=(3.0, -2.0, -4.0), yaw=0.5)
    s = v.dyn.s
    assert math.dist((s[0], -s[1], -s[2]), (3.0, -2.0, -4.0)) < 0.1       # NED (3, -2, -4)
    assert -s[5] == pytest.approx(0.5, abs=0.02)
    hold(VELOCITY, 4.0, vel=(1.0, 0.5, 0.0), yaw=0.5)
    vn, ve = v.dyn.s[6], -v.dyn.s[7]
    assert (vn, ve) == (pytest.approx(1.0, abs=0.15), pytest.approx(0.5, abs=0.15))
    hold(VELOCITY, 6.0, vel=(0.0, 0.0, 0.0), yaw=0.5)
    assert math.hypot(v.dyn.s[6], v.dyn.s[7]) < 0.1          # stopped (the loop rings down slowly: 6 cm/s at 6 s)


def _trajectory_circle(profile: str, omega: float, with_accel: bool, radius: float = 1.0) -> float:
    """The median distance to a circle flown with a trajectory set-point every period (position and velocity, and
    its acceleration or not, as MAVSDK's set_position_velocity[_acceleration]_ned sends them), over the second lap."""
    v = vehicle(profile)
    arm(v)
    v.command(C.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, math.nan))
    fly(v, 6.0)
    n0, e0, d0 = v.dyn.s[0], -v.dyn.s[1], -2.5
    mask = 0b100000000000 if with_accel else 0b100111000000            # yaw given, its rate ignored

    def send(t):
        th = omega * t
        pos = (n0 + radius * math.sin(th), e0 + radius * (1 - math.cos(th)), d0)
        vel = (radius * omega * math.cos(th), radius * omega * math.sin(th), 0.0)
        acc = (-radius * omega ** 2 * math.sin(th), radius * omega ** 2 * math.cos(th), 0.0)
        v.on_position_target(wire(mod.MAVLink_set_position_target_local_ned_message(
            v.t_us // 1000, 1, 1, C.MAV_FRAME_LOCAL_NED, mask, *pos, *vel, *acc, 0.0, 0)))
        return pos
    for _ in range(20):
        send(0.0)
        v.begin_period()
        v.step()
    assert v.request_mode(int(MainMode.OFFBOARD), 0) == C.MAV_RESULT_ACCEPTED
    lap = 2 * math.pi / omega
    errors = []
    for k in range(int(round(2 * lap / v.T))):
        t = k * v.T
        n, e, _ = send(t)
        v.begin_period()
        v.step()
        if t > lap:
            errors.append(math.hypot(v.dyn.s[0] - n, -v.dyn.s[1] - e))
    return statistics.median(errors)


def test_a_trajectory_set_points_acceleration_is_followed_and_fed_forward():
    """SET_POSITION_TARGET_LOCAL_NED with position, velocity and acceleration (MAVSDK's
    set_position_velocity_acceleration_ned), a 1 m circle, realistic profile: at 0.5 rad/s the acceleration fed
    forward takes the error from about 16 mm to about 4 mm; at 1 rad/s (1 m/s^2 per axis at its peak, the
    profile's MPC_ACC_HOR) the shaper follows the given acceleration and the vehicle stays within about 35 mm,
    where without it the shaper falls behind (1.1 m, README)."""
    slow_without, slow_with = _trajectory_circle("realistic", 0.5, False), _trajectory_circle("realistic", 0.5, True)
    assert slow_with < 0.008 and slow_without > 2 * slow_with, (slow_without, slow_with)
    assert _trajectory_circle("realistic", 1.0, True) < 0.06
