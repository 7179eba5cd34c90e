"""Frame, attitude and thrust conversions between the paper and MAVLink (docs/architecture.md, "Frames").

Paper frame: world x North, y West, z Up (NWU), body forward-left-up (FLU),
ZYX Euler angles (phi, theta, psi): R = Rz(psi) Ry(theta) Rx(phi), the
rotation behind eq. (1).  MAVLink: world NED, body FRD.  The two differ by a
rotation of pi about x on both sides, so

    (N, E, D) = (x, -y, -z),   roll = phi, pitch = -theta, yaw = -psi,
    (p, q, r)_FRD = (p, -q, -r)_FLU.

Quaternions are Hamilton, (w, x, y, z), rotating FRD body vectors into NED
(PX4's ``vehicle_attitude.q``; MAVLink's "from NED to FRD" frame change).

Geodetic: local NED about a home (lat, lon in degrees, alt AMSL in m) by the flat-earth
(equirectangular) map on the WGS-84 equatorial radius, good to centimetres within a few
kilometres of home; the vehicle publishes positions with it and reads mission items back with it.

Thrust: U1 (m/s^2) <-> normalized collective thrust U1 / U1_max with
U1_max = g / MPC_THR_HOVER (the sender scales; PX4 does not rescale).
"""
from __future__ import annotations

import math

__all__ = [
    "paper_to_ned", "ned_to_paper", "paper_euler_to_ned_euler", "ned_euler_to_paper_euler",
    "euler_to_quaternion", "quaternion_to_euler", "paper_euler_to_ned_quaternion",
    "ned_quaternion_to_paper_euler", "quaternion_norm", "thrust_to_normalized", "normalized_to_thrust",
    "euler_rates_to_body_rates_flu", "paper_rates_to_frd_body_rates", "frd_body_rates_to_paper_rates", "wrap_near", "nearest_euler",
    "quaternion_rotate", "quaternion_rotate_inverse", "ned_to_geodetic", "geodetic_to_ned", "EARTH_RADIUS",
]

EARTH_RADIUS = 6378137.0   # m, WGS-84 semi-major axis


def ned_to_geodetic(home, north: float, east: float, down: float) -> tuple[float, float, float]:
    """(lat, lon in degrees, alt AMSL in m) of local NED (north, east, down) about ``home`` (.lat, .lon, .alt)."""
    lat = home.lat + math.degrees(north / EARTH_RADIUS)
    lon = home.lon + math.degrees(east / (EARTH_RADIUS * math.cos(math.radians(home.lat))))
    return lat, lon, home.alt - down


def geodetic_to_ned(home, lat: float, lon: float, alt: float) -> tuple[float, float, float]:
    """The inverse of :func:`ned_to_geodetic`: local NED (m) of (lat, lon in degrees, alt AMSL in m)."""
    north = math.radians(lat - home.lat) * EARTH_RADIUS
    east = math.radians(lon - home.lon) * EARTH_RADIUS * math.cos(math.radians(home.lat))
    return north, east, home.alt - alt


def paper_to_ned(v):
    """A world vector (position, velocity, acceleration) from NWU to NED."""
    return (v[0], -v[1], -v[2])


ned_to_paper = paper_to_ned  # the map is its own inverse


def paper_euler_to_ned_euler(phi: float, theta: float, psi: float):
    return (phi, -theta, -psi)


ned_euler_to_paper_euler = paper_euler_to_ned_euler


def euler_to_quaternion(roll: float, pitch: float, yaw: float):
    """ZYX Euler angles to a unit quaternion (w, x, y, z)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy)


def quaternion_norm(q) -> float:
    return math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])


def quaternion_to_euler(q):
    """Unit quaternion (w, x, y, z) to ZYX Euler angles (roll, pitch, yaw); q is normalized first."""
    n = quaternion_norm(q)
    if not (n > 0 and math.isfinite(n)):
        raise ValueError(f"quaternion {tuple(q)} has no direction")
    w, x, y, z = q[0] / n, q[1] / n, q[2] / n, q[3] / n
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def paper_euler_to_ned_quaternion(phi: float, theta: float, psi: float):
    return euler_to_quaternion(*paper_euler_to_ned_euler(phi, theta, psi))


def ned_quaternion_to_paper_euler(q, near=None):
    """Paper-frame (phi, theta, psi) of a NED quaternion.

    A quaternion fixes the rotation, not the Euler angles: ZYX angles are
    unique only for |theta| < pi/2 and modulo 2 pi.  Eq. (1) integrates the
    angles themselves, so a paper run can pass theta = pi/2 (the set-point
    experiment reaches theta = 2 rad) or turn psi past pi.  With ``near`` (the
    previous angles) the triple equivalent to ``q`` closest to ``near`` is
    returned (:func:`nearest_euler`), which recovers the integrated angles
    from a stream of attitude samples.
    """
    e = ned_euler_to_paper_euler(*quaternion_to_euler(q))
    return e if near is None else nearest_euler(e, near)


def wrap_near(angle: float, ref: float) -> float:
    """``angle`` + 2 pi k closest to ``ref``."""
    return angle + 2 * math.pi * round((ref - angle) / (2 * math.pi))


def nearest_euler(euler, near):
    """The ZYX triple equivalent to ``euler`` (the same rotation) closest to ``near``.

    Candidates are (phi, theta, psi) and (phi + pi, pi - theta, psi + pi), each
    angle shifted by multiples of 2 pi toward ``near`` (:func:`wrap_near`, written out: this runs every
    control period).
    """
    phi, theta, psi = euler
    r1, r2, r3 = near
    tau, pi = 2 * math.pi, math.pi
    a1 = phi + tau * round((r1 - phi) / tau)
    a2 = theta + tau * round((r2 - theta) / tau)
    a3 = psi + tau * round((r3 - psi) / tau)
    b1, b2, b3 = phi + pi, pi - theta, psi + pi
    b1 = b1 + tau * round((r1 - b1) / tau)
    b2 = b2 + tau * round((r2 - b2) / tau)
    b3 = b3 + tau * round((r3 - b3) / tau)
    d1, d2, d3, e1, e2, e3 = b1 - r1, b2 - r2, b3 - r3, a1 - r1, a2 - r2, a3 - r3
    if d1 * d1 + d2 * d2 + d3 * d3 < e1 * e1 + e2 * e2 + e3 * e3:
        return (b1, b2, b3)
    return (a1, a2, a3)


def quaternion_rotate(q, v):
    """v rotated by the unit quaternion q = (w, x, y, z): q v q* (a body FRD vector into NED)."""
    w, x, y, z = q
    vx, vy, vz = v
    # t = 2 (q_vec x v); v' = v + w t + q_vec x t
    tx = 2 * (y * vz - z * vy)
    ty = 2 * (z * vx - x * vz)
    tz = 2 * (x * vy - y * vx)
    return (vx + w * tx + (y * tz - z * ty),
            vy + w * ty + (z * tx - x * tz),
            vz + w * tz + (x * ty - y * tx))


def quaternion_rotate_inverse(q, v):
    """v rotated by the conjugate of q: q* v q (a NED vector into body FRD)."""
    return quaternion_rotate((q[0], -q[1], -q[2], -q[3]), v)


def thrust_to_normalized(U1: float, hover_thrust: float, g: float = 9.8) -> float:
    """U1 (m/s^2) -> normalized thrust; hover_thrust is MPC_THR_HOVER."""
    return U1 * hover_thrust / g


def normalized_to_thrust(thrust: float, hover_thrust: float, g: float = 9.8) -> float:
    return thrust * g / hover_thrust


def euler_rates_to_body_rates_flu(phi, theta, dphi, dtheta, dpsi):
    """ZYX Euler-angle rates to body rates (p, q, r) in the paper's FLU body frame."""
    sphi, cphi = math.sin(phi), math.cos(phi)
    sth, cth = math.sin(theta), math.cos(theta)
    return (dphi - dpsi * sth,
            dtheta * cphi + dpsi * cth * sphi,
            -dtheta * sphi + dpsi * cth * cphi)


def frd_body_rates_to_paper_rates(phi, theta, p, q, r):
    """Body rates (p, q, r) FRD to the paper's ZYX Euler-angle rates (dphi, dtheta, dpsi) at (phi, theta)."""
    q, r = -q, -r                      # FRD -> FLU
    sphi, cphi = math.sin(phi), math.cos(phi)
    cth = math.cos(theta)
    w = q * sphi + r * cphi
    return p + w * math.tan(theta), q * cphi - r * sphi, w / cth


def paper_rates_to_frd_body_rates(phi, theta, dphi, dtheta, dpsi):
    p, q, r = euler_rates_to_body_rates_flu(phi, theta, dphi, dtheta, dpsi)
    return (p, -q, -r)
