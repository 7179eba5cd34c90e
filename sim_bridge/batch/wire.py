"""The MAVLink link of :class:`sim_bridge.experiment.Wire`, element by element for N vehicles at once.

Between the measurement and the attitude loop a lockstep ``launch`` puts ODOMETRY and
SET_ATTITUDE_TARGET (the module docstring of :mod:`sim_bridge.experiment`); these functions are the
conversions of :mod:`mavlink_defs.frames` and :mod:`companion.offboard.step` that :func:`sim_bridge.experiment.wire_link` makes for
one vehicle, written with the same operations in the same order on arrays, so that vehicle i of a batch
sees the bits its scalar run sees: float32 fields (numpy's float32 cast rounds to nearest even, as
``struct.pack('<f')`` does), the C library's trigonometry (:mod:`companion.control.portable`), Python's
``round`` as ``np.rint`` (both half to even).
"""
from __future__ import annotations

import math

import numpy as np

from companion.control import portable

__all__ = ["f32", "euler_to_quaternion", "quaternion_to_euler", "nearest_euler", "wrap_near", "odometry_pose",
           "setpoint"]

_TAU = 2 * math.pi


def f32(x) -> np.ndarray:
    """``x`` as a MAVLink float32 field carries it (back in float64)."""
    with np.errstate(over="ignore"):
        return np.asarray(x, float).astype(np.float32).astype(float)


def euler_to_quaternion(roll, pitch, yaw):
    """:func:`mavlink_defs.frames.euler_to_quaternion` element by element: (4, N)."""
    cr, sr = portable.cos(roll / 2), portable.sin(roll / 2)
    cp, sp = portable.cos(pitch / 2), portable.sin(pitch / 2)
    cy, sy = portable.cos(yaw / 2), portable.sin(yaw / 2)
    return np.stack([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])


def _norm(q):
    return np.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])


def quaternion_to_euler(q):
    """:func:`mavlink_defs.frames.quaternion_to_euler` (q normalized first): roll, pitch, yaw (N,) each."""
    n = _norm(q)
    w, x, y, z = q[0] / n, q[1] / n, q[2] / n, q[3] / n
    roll = portable.libm(math.atan2, 2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = portable.libm(math.asin, np.maximum(-1.0, np.minimum(1.0, 2 * (w * y - z * x))))
    yaw = portable.libm(math.atan2, 2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def wrap_near(angle, ref):
    """:func:`mavlink_defs.frames.wrap_near`: ``angle`` + 2 pi k closest to ``ref``."""
    return angle + _TAU * np.rint((ref - angle) / _TAU)


def nearest_euler(phi, theta, psi, r1, r2, r3):
    """:func:`mavlink_defs.frames.nearest_euler` element by element."""
    a1, a2, a3 = wrap_near(phi, r1), wrap_near(theta, r2), wrap_near(psi, r3)
    b1, b2, b3 = wrap_near(phi + math.pi, r1), wrap_near(math.pi - theta, r2), wrap_near(psi + math.pi, r3)
    d1, d2, d3, e1, e2, e3 = b1 - r1, b2 - r2, b3 - r3, a1 - r1, a2 - r2, a3 - r3
    take_b = d1 * d1 + d2 * d2 + d3 * d3 < e1 * e1 + e2 * e2 + e3 * e3
    return np.where(take_b, b1, a1), np.where(take_b, b2, a2), np.where(take_b, b3, a3)


def odometry_pose(meas, near):
    """The pose (6, N) the companion decodes from the ODOMETRY of the measured pose ``meas`` (6, N): NED
    position and quaternion as float32, decoded (:func:`companion.offboard.step.decode_odometry`) to ZYX
    angles, the triple nearest ``near`` (the previous decoded angles, (3, N)) unless it is None."""
    x, y, z = f32(meas[0]), f32(-meas[1]), f32(-meas[2])
    q = f32(euler_to_quaternion(meas[3], -meas[4], -meas[5]))
    n = _norm(q)
    roll, pitch, yaw = quaternion_to_euler(q / n)
    phi, theta, psi = roll, -pitch, -yaw
    if near is not None:
        phi, theta, psi = nearest_euler(phi, theta, psi, near[0], near[1], near[2])
    return np.stack([x, -y, -z, phi, theta, psi])


def setpoint(phi_d, theta_d, psi_d, U1, psi_meas, hover_read: float, hover: float, gravity: float, g: float,
             thrust_range: tuple[float, float]):
    """SET_ATTITUDE_TARGET as sent (:func:`sim_bridge.experiment.setpoint_fields`) and as the vehicle decodes it
    (:func:`sim_bridge.experiment.vehicle_reference`): (phi_d, theta_d, psi_d, U1) the attitude loop tracks."""
    q = f32(euler_to_quaternion(phi_d, -theta_d, -psi_d))
    lo, hi = thrust_range
    thrust = f32(np.minimum(np.maximum(U1 * hover_read / gravity, lo), hi))
    roll, pitch, yaw = quaternion_to_euler(q)
    return roll, -pitch, wrap_near(-yaw, psi_meas), thrust * g / hover
