"""Offboard set-points as PX4 takes them: attitude, body rates, position, velocity, acceleration.

Follows PX4 ``src/modules/mavlink/mavlink_receiver.cpp`` (``handle_message_set_attitude_target``,
``handle_message_set_position_target_local_ned``) and the offboard mode's use of them
(docs.px4.io, flight_modes/offboard), without I/O:

* SET_ATTITUDE_TARGET: with the attitude (type_mask bit 7 clear) the quaternion and thrust are
  flown and the body rates ignored, as PX4 does; with the attitude ignored all three body rates
  (FRD, rad/s) and the thrust are flown (the attitude reference integrates the rates, the
  vehicle's attitude loop tracks it).
* SET_POSITION_TARGET_LOCAL_NED, in MAV_FRAME_LOCAL_NED (velocity and acceleration also in
  MAV_FRAME_BODY_NED, rotated by the yaw): position; position with velocity, and optionally with
  acceleration, a trajectory set-point (the velocity and the acceleration fed forward as PX4's
  position controller takes them, and the point advanced by them between set-points:
  :func:`trajectory_point`); velocity (the position reference moves at that
  velocity, held within :data:`LEASH` of the vehicle so that it cannot run away);
  acceleration alone (eq. (4)-(6) directly, no position feedback).  Yaw (rad, NED) or yaw rate
  (rad/s) as given, else the heading is kept.  Each of the position, velocity and acceleration
  triples is given whole or ignored whole; force (bit 9) is not supported.

:func:`check_attitude_target` and :func:`check_position_target` are the refusals (a reason
naming the message and the mask); the link turns them into a STATUSTEXT.  Force (type_mask bit 9:
afx, afy, afz are a force) is refused with an acceleration given, ignored without one (as PX4).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from mavlink_defs import adrc_sitl as mavlink

from companion.control.portable import add_up
from mavlink_defs.px4 import ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET

__all__ = ["PositionTarget", "check_attitude_target", "check_position_target", "position_target",
           "trajectory_point", "velocity_reference", "LEASH", "RATES_ONLY", "TRAJECTORY_AGE_MAX"]

LEASH = 1.0          # m: how far a velocity set-point's moving reference may lead the vehicle
TRAJECTORY_AGE_MAX = 0.2   # s: how long a trajectory set-point's point moves on by its velocity after it arrived

_ATT_IGNORE = mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
_RATE_IGNORE = (mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
                | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE)
RATES_ONLY = _ATT_IGNORE    # SET_ATTITUDE_TARGET type_mask of a body-rate set-point (rates and thrust)

_POS, _VEL, _ACC = 0b111, 0b111 << 3, 0b111 << 6
_FORCE, _YAW, _YAW_RATE = 1 << 9, 1 << 10, 1 << 11
_LOCAL, _BODY = mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_NED


def check_attitude_target(msg, reverse_thrust: bool, thrust_body_z) -> str | None:
    """Why a SET_ATTITUDE_TARGET cannot be flown (None: it can); ``thrust_body_z(msg)`` reads thrust_body[2]."""
    mask = msg.type_mask
    thrust_body = mask & ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET
    if mask & mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE and not thrust_body:
        return f"type_mask 0x{mask:02x}: thrust ignored"
    if mask & _ATT_IGNORE:
        if mask & _RATE_IGNORE:
            return f"type_mask 0x{mask:02x}: a body rate ignored"
        rates = (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate)
        if not all(math.isfinite(w) for w in rates):
            return "body rates not finite"
    else:
        q = msg.q
        n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
        if not abs(n - 1.0) <= 1e-3:         # (NaN fails too)
            return f"quaternion not normalized (|q| = {n:.4g})"
    thrust = -thrust_body_z(msg) if thrust_body else msg.thrust
    lo = -1.0 if reverse_thrust else 0.0
    if not (lo <= thrust <= 1.0):
        return f"thrust {thrust:.4g} out of range [{lo:g}, 1]"
    return None


def _acceleration_kept(mask: int) -> bool:
    """Whether a target's acceleration is flown: given, and alone (an acceleration set-point) or beside a position
    and its velocity (a trajectory's feed-forward); beside a velocity alone or a position alone it is not kept."""
    return not mask & _ACC and bool(mask & _POS) == bool(mask & _VEL)


def check_position_target(msg) -> str | None:
    """Why a SET_POSITION_TARGET_LOCAL_NED cannot be flown (None: it can)."""
    mask = msg.type_mask
    groups = (mask & _POS, mask & _VEL, mask & _ACC)
    whole = all(g in (0, full) for g, full in zip(groups, (_POS, _VEL, _ACC)))
    if not whole or (mask & _FORCE and not groups[2]) or groups == (_POS, _VEL, _ACC):
        return f"type_mask 0x{mask:04x} unsupported"
    frame = msg.coordinate_frame
    if frame not in (_LOCAL, _BODY):
        return f"frame {frame} unsupported (LOCAL_NED 1, BODY_NED 8)"
    if frame == _BODY and not groups[0]:
        return "position in MAV_FRAME_BODY_NED unsupported"
    used = []
    if not groups[0]:
        used += ["x", "y", "z"]
    if not groups[1]:
        used += ["vx", "vy", "vz"]          # alone, or beside a position: its feed-forward
    if _acceleration_kept(mask):
        used += ["afx", "afy", "afz"]
    if not mask & _YAW:
        used.append("yaw")
    elif not mask & _YAW_RATE:
        used.append("yaw_rate")
    for name in used:
        if not math.isfinite(getattr(msg, name)):
            return f"{name} not finite"
    return None


@dataclass(frozen=True, slots=True)
class PositionTarget:
    """A checked SET_POSITION_TARGET_LOCAL_NED in the paper frame (x North, y West, z Up; psi about z up).

    One of pos, vel, acc is set (what the loop flies), or pos and vel together, with or without acc: a
    trajectory set-point, the velocity and the acceleration the position's feed-forward (PX4's position
    controller adds them); psi or dpsi when given.  An acceleration beside a velocity alone, or beside a
    position alone, is not kept (the loop flies the velocity, or the position).
    """

    pos: tuple[float, float, float] | None = None
    vel: tuple[float, float, float] | None = None
    acc: tuple[float, float, float] | None = None
    psi: float | None = None
    dpsi: float | None = None

    @property
    def kind(self) -> str:
        return "position" if self.pos is not None else "velocity" if self.vel is not None else "acceleration"


def position_target(msg, yaw_ned: float) -> PositionTarget:
    """The target of a SET_POSITION_TARGET_LOCAL_NED that :func:`check_position_target` passed; ``yaw_ned``
    (the vehicle's yaw) rotates MAV_FRAME_BODY_NED vectors."""
    mask = msg.type_mask
    body = msg.coordinate_frame == _BODY
    c, s = math.cos(yaw_ned), math.sin(yaw_ned)

    def paper(n, e, d):
        if body:
            n, e = c * n - s * e, s * n + c * e
        return (float(n), -float(e), -float(d))

    pos = vel = acc = None
    if not mask & _POS:
        pos = paper(msg.x, msg.y, msg.z)
    if not mask & _VEL:
        vel = paper(msg.vx, msg.vy, msg.vz)
    if _acceleration_kept(mask):
        acc = paper(msg.afx, msg.afy, msg.afz)
    psi = -float(msg.yaw) if not mask & _YAW else None
    dpsi = -float(msg.yaw_rate) if psi is None and not mask & _YAW_RATE else None
    return PositionTarget(pos, vel, acc, psi, dpsi)


def trajectory_point(pos, vel, age: float, acc=None) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """(point, velocity) of a trajectory set-point (a position with its velocity, and its acceleration when
    given) ``age`` seconds after it arrived: the point it describes moves at its velocity, which changes at its
    acceleration, so between two set-points of a stream (MAVSDK's ``set_position_velocity_ned`` or
    ``set_position_velocity_acceleration_ned`` sent at each state, whose gaps a loaded host stretches) the
    reference moves on with it instead of holding the last one and jumping at the next.  For at most
    :data:`TRAJECTORY_AGE_MAX` (a stream of 5 Hz or more): a set-point older than that holds there, with the
    velocity it had then, as PX4 holds the last set-point."""
    t = min(max(float(age), 0.0), TRAJECTORY_AGE_MAX)
    if acc is None:
        return (pos[0] + vel[0] * t, pos[1] + vel[1] * t, pos[2] + vel[2] * t), tuple(vel)
    h = 0.5 * t * t
    return ((pos[0] + vel[0] * t + acc[0] * h, pos[1] + vel[1] * t + acc[1] * h, pos[2] + vel[2] * t + acc[2] * h),
            (vel[0] + acc[0] * t, vel[1] + acc[1] * t, vel[2] + acc[2] * t))


def velocity_reference(ref: tuple[float, float, float], vel, meas, T: float) -> tuple[float, float, float]:
    """The position reference one period later at velocity ``vel``, kept within LEASH of the vehicle ``meas``."""
    nxt = [r + v * T for r, v in zip(ref, vel)]
    d = math.sqrt(add_up((a - m) ** 2 for a, m in zip(nxt, meas)))
    if d > LEASH:
        nxt = [m + (a - m) * LEASH / d for a, m in zip(nxt, meas)]
    return (nxt[0], nxt[1], nxt[2])
