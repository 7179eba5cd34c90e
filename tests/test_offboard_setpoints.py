"""Offboard set-points (sim_bridge.vehicle.offboard) as PX4's mavlink receiver takes them.

SET_POSITION_TARGET_LOCAL_NED: the type_masks flown, the ones refused (with the mask named), the
frames (LOCAL_NED; BODY_NED rotated by the yaw), NED -> paper (x N, y W, z Up); the velocity
reference's leash.  SET_ATTITUDE_TARGET: attitude, body rates, thrust.  Pure and fast.
"""
from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as C

from mavlink_defs import dialect
from mavlink_defs.px4 import ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET as THRUST_BODY
from sim_bridge.vehicle.offboard import (LEASH, RATES_ONLY, TRAJECTORY_AGE_MAX, PositionTarget, check_attitude_target,
                                         check_position_target, position_target, trajectory_point,
                                         velocity_reference)

mod = dialect.load()
NAN, INF = float("nan"), float("inf")

# POSITION_TARGET_TYPEMASK
POS = C.POSITION_TARGET_TYPEMASK_X_IGNORE | C.POSITION_TARGET_TYPEMASK_Y_IGNORE | C.POSITION_TARGET_TYPEMASK_Z_IGNORE
VEL = (C.POSITION_TARGET_TYPEMASK_VX_IGNORE | C.POSITION_TARGET_TYPEMASK_VY_IGNORE
       | C.POSITION_TARGET_TYPEMASK_VZ_IGNORE)
ACC = (C.POSITION_TARGET_TYPEMASK_AX_IGNORE | C.POSITION_TARGET_TYPEMASK_AY_IGNORE
       | C.POSITION_TARGET_TYPEMASK_AZ_IGNORE)
FORCE = C.POSITION_TARGET_TYPEMASK_FORCE_SET
YAW = C.POSITION_TARGET_TYPEMASK_YAW_IGNORE
YAW_RATE = C.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
LOCAL, BODY = C.MAV_FRAME_LOCAL_NED, C.MAV_FRAME_BODY_NED

# ATTITUDE_TARGET_TYPEMASK
ROLL_RATE = C.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
PITCH_RATE = C.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
YAW_RATE_ATT = C.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
THROTTLE = C.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
ATTITUDE = C.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE


def pt(mask, frame=LOCAL, pos=(1.0, 2.0, 3.0), vel=(0.4, 0.5, 0.6), acc=(0.7, 0.8, 0.9), yaw=0.5, yaw_rate=0.2):
    return mod.MAVLink_set_position_target_local_ned_message(1000, 1, 1, frame, mask, *pos, *vel, *acc, yaw, yaw_rate)


def att(mask, q=(1.0, 0.0, 0.0, 0.0), rates=(0.1, -0.2, 0.3), thrust=0.5):
    return mod.MAVLink_set_attitude_target_message(1000, 1, 1, mask, list(q), *rates, thrust)


def no_body_thrust(msg):
    raise AssertionError("thrust_body read without THRUST_BODY_SET")


def body_thrust(z):
    return lambda msg: z


def names_mask(reason: str, mask: int) -> bool:
    r = reason.lower()
    return "type_mask" in r and (f"{mask:x}" in r or str(mask) in r)


# ------------------------------------------------------------------------------- position: accepted
@pytest.mark.parametrize("mask, kinds", [
    (VEL | ACC | YAW_RATE, ["pos"]),                  # position and yaw
    (POS | ACC | YAW | YAW_RATE, ["vel"]),            # velocity
    (POS | VEL | YAW | YAW_RATE, ["acc"]),            # acceleration
    (ACC | YAW | YAW_RATE, ["pos", "vel"]),           # position + velocity: the position flown, its velocity fed forward
    (YAW_RATE, ["pos", "vel", "acc"]),                # a trajectory with its acceleration, both fed forward
    (0, ["pos", "vel", "acc"]),                       # everything given: the yaw, not its rate
    (POS | YAW_RATE, ["vel"]),                        # velocity and an acceleration: the acceleration not kept
    (VEL | YAW_RATE, ["pos"]),                        # position and an acceleration: the acceleration not kept
    (POS | ACC | YAW, ["vel"]),                       # velocity and yaw rate
])
def test_supported_type_masks_are_accepted(mask, kinds):
    msg = pt(mask)
    assert check_position_target(msg) is None
    tgt = position_target(msg, 0.0)
    assert isinstance(tgt, PositionTarget)
    given = {k: getattr(tgt, k) for k in ("pos", "vel", "acc") if getattr(tgt, k) is not None}
    assert list(given) == kinds
    assert tgt.kind == {"pos": "position", "vel": "velocity", "acc": "acceleration"}[kinds[0]]


def test_ned_is_turned_to_the_paper_frame():
    tgt = position_target(pt(VEL | ACC | YAW_RATE, pos=(1.0, 2.0, 3.0), yaw=0.5), 0.0)
    assert tgt.pos == pytest.approx((1.0, -2.0, -3.0))
    assert tgt.psi == pytest.approx(-0.5) and tgt.dpsi is None
    tgt = position_target(pt(POS | ACC | YAW | YAW_RATE, vel=(1.0, 2.0, 3.0)), 0.0)
    assert tgt.vel == pytest.approx((1.0, -2.0, -3.0))
    assert tgt.psi is None and tgt.dpsi is None       # the heading is kept
    tgt = position_target(pt(POS | VEL | YAW | YAW_RATE, acc=(1.0, 2.0, 3.0)), 0.0)
    assert tgt.acc == pytest.approx((1.0, -2.0, -3.0))


def test_yaw_and_yaw_rate():
    tgt = position_target(pt(POS | ACC | YAW, yaw_rate=0.3), 0.0)
    assert tgt.psi is None and tgt.dpsi == pytest.approx(-0.3)
    tgt = position_target(pt(VEL | ACC, yaw=1.2, yaw_rate=0.3), 0.0)
    assert tgt.psi == pytest.approx(-1.2)             # the yaw wins
    assert tgt.dpsi is None


def test_local_ned_is_not_rotated_by_the_yaw():
    for yaw in (0.0, 1.0, -2.5):
        assert position_target(pt(VEL | ACC | YAW | YAW_RATE), yaw).pos == pytest.approx((1.0, -2.0, -3.0))
        assert position_target(pt(POS | ACC | YAW | YAW_RATE), yaw).vel == pytest.approx((0.4, -0.5, -0.6))


@pytest.mark.parametrize("yaw_ned", [0.0, math.pi / 2, -math.pi / 2, 0.7, math.pi])
def test_body_ned_velocity_and_acceleration_are_rotated_by_the_yaw(yaw_ned):
    fwd, right, down = 1.0, 0.5, -0.25
    n = fwd * math.cos(yaw_ned) - right * math.sin(yaw_ned)
    e = fwd * math.sin(yaw_ned) + right * math.cos(yaw_ned)
    msg = pt(POS | ACC | YAW | YAW_RATE, frame=BODY, vel=(fwd, right, down))
    assert check_position_target(msg) is None
    assert position_target(msg, yaw_ned).vel == pytest.approx((n, -e, -down), abs=1e-12)
    msg = pt(POS | VEL | YAW | YAW_RATE, frame=BODY, acc=(fwd, right, down))
    assert check_position_target(msg) is None
    assert position_target(msg, yaw_ned).acc == pytest.approx((n, -e, -down), abs=1e-12)


def test_body_ned_forward_when_facing_east_is_west_negative():
    # Facing east (NED yaw +90 deg), forward is east: paper y = -1.
    tgt = position_target(pt(POS | ACC | YAW | YAW_RATE, frame=BODY, vel=(1.0, 0.0, 0.0)), math.pi / 2)
    assert tgt.vel == pytest.approx((0.0, -1.0, 0.0), abs=1e-12)


# -------------------------------------------------------------------------------- position: refused
@pytest.mark.parametrize("mask", [
    C.POSITION_TARGET_TYPEMASK_X_IGNORE | VEL | ACC | YAW | YAW_RATE,                  # y, z of a position
    C.POSITION_TARGET_TYPEMASK_Z_IGNORE | VEL | ACC | YAW | YAW_RATE,                  # x, y only
    POS | C.POSITION_TARGET_TYPEMASK_VZ_IGNORE | ACC | YAW | YAW_RATE,                 # vx, vy only
    POS | VEL | C.POSITION_TARGET_TYPEMASK_AX_IGNORE | YAW | YAW_RATE,                 # ay, az only
    POS | VEL | FORCE | YAW | YAW_RATE,                                                 # a force, not an acceleration
    POS | VEL | ACC | YAW | YAW_RATE,                                                   # nothing given
    POS | VEL | ACC | YAW_RATE,                                                         # a yaw alone
    0xFFFF,
])
def test_unsupported_type_masks_are_refused_naming_the_mask(mask):
    reason = check_position_target(pt(mask))
    assert reason is not None
    assert names_mask(reason, mask), reason


def test_position_in_body_ned_is_refused():
    reason = check_position_target(pt(VEL | ACC | YAW | YAW_RATE, frame=BODY))
    assert reason is not None and "BODY_NED" in reason


@pytest.mark.parametrize("frame", [C.MAV_FRAME_GLOBAL_INT, C.MAV_FRAME_LOCAL_ENU, C.MAV_FRAME_LOCAL_OFFSET_NED,
                                   C.MAV_FRAME_BODY_FRD, 0])
def test_other_frames_are_refused(frame):
    reason = check_position_target(pt(POS | ACC | YAW | YAW_RATE, frame=frame))
    assert reason is not None and str(frame) in reason


@pytest.mark.parametrize("mask, field, kw", [
    (VEL | ACC | YAW | YAW_RATE, "x", dict(pos=(NAN, 0.0, 0.0))),
    (VEL | ACC | YAW | YAW_RATE, "z", dict(pos=(0.0, 0.0, -INF))),
    (POS | ACC | YAW | YAW_RATE, "vy", dict(vel=(0.0, INF, 0.0))),
    (POS | VEL | YAW | YAW_RATE, "afz", dict(acc=(0.0, 0.0, NAN))),
    (YAW_RATE, "afx", dict(acc=(INF, 0.0, 0.0))),
    (VEL | ACC | YAW_RATE, "yaw", dict(yaw=NAN)),
    (POS | ACC | YAW, "yaw_rate", dict(yaw_rate=INF)),
])
def test_non_finite_used_fields_are_refused(mask, field, kw):
    reason = check_position_target(pt(mask, **kw))
    assert reason is not None and field in reason and "finite" in reason


def test_non_finite_ignored_fields_are_fine():
    # QGroundControl and MAVSDK send NaN in the fields they do not use.
    msg = pt(VEL | ACC | YAW | YAW_RATE, vel=(NAN,) * 3, acc=(NAN,) * 3, yaw=NAN, yaw_rate=NAN)
    assert check_position_target(msg) is None
    assert position_target(msg, 0.0).pos == pytest.approx((1.0, -2.0, -3.0))
    msg = pt(POS | ACC | YAW | YAW_RATE, pos=(NAN,) * 3, acc=(NAN,) * 3, yaw=NAN, yaw_rate=NAN)
    assert check_position_target(msg) is None


# -------------------------------------------------------------------------------- velocity reference
def test_a_trajectory_set_points_point_moves_on_by_its_velocity_and_a_stale_one_holds():
    pos, vel = (1.0, -2.0, -3.0), (0.5, -1.0, 0.25)
    assert trajectory_point(pos, vel, 0.0) == (pos, vel)
    point, v = trajectory_point(pos, vel, 0.1)
    assert point == pytest.approx((1.05, -2.1, -2.975)) and v == vel
    held = trajectory_point(pos, vel, TRAJECTORY_AGE_MAX)
    assert trajectory_point(pos, vel, 5.0) == held
    assert held[0] == pytest.approx(tuple(p + u * TRAJECTORY_AGE_MAX for p, u in zip(pos, vel)))
    assert trajectory_point(pos, vel, -0.01) == (pos, vel)   # a stamp ahead of the clock: where it was sent


def test_a_trajectory_set_points_acceleration_moves_its_point_and_its_velocity():
    pos, vel, acc = (1.0, -2.0, -3.0), (0.5, -1.0, 0.25), (2.0, 0.0, -1.0)
    point, v = trajectory_point(pos, vel, 0.1, acc)
    assert point == pytest.approx((1.06, -2.1, -2.98)) and v == pytest.approx((0.7, -1.0, 0.15))
    assert trajectory_point(pos, vel, 5.0, acc) == trajectory_point(pos, vel, TRAJECTORY_AGE_MAX, acc)
    assert trajectory_point(pos, vel, 0.0, acc) == (pos, vel)


def test_velocity_reference_moves_at_the_velocity():
    ref = velocity_reference((0.0, 0.0, 1.0), (1.0, -2.0, 0.5), (0.0, 0.0, 1.0), 0.01)
    assert ref == pytest.approx((0.01, -0.02, 1.005))


def test_velocity_reference_stays_within_leash_of_the_vehicle():
    meas = (3.0, -1.0, 2.0)
    ref = meas
    vel = (2.0, 1.0, -0.5)
    for _ in range(2000):                    # 20 s at 2.3 m/s against a vehicle that does not move
        ref = velocity_reference(ref, vel, meas, 0.01)
        assert math.dist(ref, meas) <= LEASH + 1e-9
    assert math.dist(ref, meas) == pytest.approx(LEASH)
    # ... straight ahead along the velocity.
    d = [r - m for r, m in zip(ref, meas)]
    nv = math.sqrt(sum(v * v for v in vel))
    assert d == pytest.approx([LEASH * v / nv for v in vel], abs=1e-6)


def test_velocity_reference_follows_a_vehicle_that_keeps_up():
    ref = meas = (0.0, 0.0, 0.0)
    for _ in range(500):
        ref = velocity_reference(ref, (1.0, 0.0, 0.0), meas, 0.01)
        meas = (ref[0] - 0.2, ref[1], ref[2])          # 20 cm behind
    assert ref[0] == pytest.approx(5.0)


# ------------------------------------------------------------------------------------ attitude target
def test_attitude_with_rates_given_is_accepted_and_the_rates_ignored():
    q = (math.cos(0.2), 0.0, 0.0, math.sin(0.2))
    assert check_attitude_target(att(0, q=q), False, no_body_thrust) is None
    assert check_attitude_target(att(0, q=q, rates=(NAN, INF, NAN)), False, no_body_thrust) is None
    assert check_attitude_target(att(ROLL_RATE | PITCH_RATE | YAW_RATE_ATT, q=q), False, no_body_thrust) is None


def test_rates_only_is_accepted():
    assert RATES_ONLY == ATTITUDE == 128
    assert check_attitude_target(att(ATTITUDE, q=(0.0, 0.0, 0.0, 0.0)), False, no_body_thrust) is None
    assert check_attitude_target(att(ATTITUDE, q=(NAN,) * 4), False, no_body_thrust) is None


@pytest.mark.parametrize("rate", [ROLL_RATE, PITCH_RATE, YAW_RATE_ATT, ROLL_RATE | PITCH_RATE | YAW_RATE_ATT])
def test_a_rate_ignored_with_the_attitude_ignored_is_refused(rate):
    mask = ATTITUDE | rate
    reason = check_attitude_target(att(mask), False, no_body_thrust)
    assert reason is not None and names_mask(reason, mask), reason


def test_non_finite_rates_with_the_attitude_ignored_are_refused():
    reason = check_attitude_target(att(ATTITUDE, rates=(0.0, NAN, 0.0)), False, no_body_thrust)
    assert reason is not None and "finite" in reason


@pytest.mark.parametrize("mask", [THROTTLE, THROTTLE | ATTITUDE, THROTTLE | ROLL_RATE | PITCH_RATE | YAW_RATE_ATT])
def test_thrust_ignored_is_refused(mask):
    reason = check_attitude_target(att(mask), False, no_body_thrust)
    assert reason is not None and names_mask(reason, mask) and "thrust" in reason


def test_thrust_body_stands_in_for_the_thrust():
    assert check_attitude_target(att(THROTTLE | THRUST_BODY, thrust=NAN), False, body_thrust(-0.6)) is None
    assert check_attitude_target(att(THRUST_BODY | ATTITUDE, thrust=5.0), False, body_thrust(-0.6)) is None
    reason = check_attitude_target(att(THRUST_BODY, thrust=0.5), False, body_thrust(0.2))    # pushing down
    assert reason is not None and "thrust" in reason
    assert check_attitude_target(att(THRUST_BODY, thrust=0.5), True, body_thrust(0.2)) is None


@pytest.mark.parametrize("q", [(1.0, 1.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0), (0.5, 0.5, 0.5, 0.49), (1.01, 0, 0, 0)])
def test_an_unnormalized_quaternion_is_refused(q):
    reason = check_attitude_target(att(0, q=q), False, no_body_thrust)
    assert reason is not None and "quaternion" in reason


def test_a_nearly_normalized_quaternion_is_accepted():
    q = (0.5, 0.5, 0.5, 0.5 + 1e-4)
    assert check_attitude_target(att(0, q=q), False, no_body_thrust) is None


@pytest.mark.parametrize("thrust, reverse, ok", [
    (0.0, False, True), (1.0, False, True), (0.5, False, True),
    (-0.01, False, False), (1.01, False, False), (NAN, False, False), (INF, False, False),
    (-1.0, True, True), (-0.5, True, True), (-1.01, True, False), (1.01, True, False), (NAN, True, False),
])
def test_thrust_range(thrust, reverse, ok):
    for mask in (0, ATTITUDE):
        reason = check_attitude_target(att(mask, thrust=thrust), reverse, no_body_thrust)
        assert (reason is None) == ok, reason
        if not ok:
            assert "thrust" in reason


@pytest.mark.parametrize("q", [(NAN, 0.0, 0.0, 0.0), (1.0, NAN, 0.0, 0.0), (NAN,) * 4, (INF, 0.0, 0.0, 0.0)])
def test_a_non_finite_quaternion_is_refused(q):
    reason = check_attitude_target(att(0, q=q), False, no_body_thrust)
    assert reason is not None and "quaternion" in reason
