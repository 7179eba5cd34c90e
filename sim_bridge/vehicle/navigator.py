"""The auto behaviours' position references (takeoff, land, return, hold) for the built-in position loop.

PX4's navigator (``src/modules/navigator``) turns the active mode into position set-points that
the multicopter position controller flies; this vehicle's position loop is the paper's
(:class:`companion.control.cascade.PositionController`, driven by :mod:`.core`).  A
:class:`Reference` is the set-point the loop tracks, moved once per control period by
:func:`advance`:

* HOLD (``loiter.cpp``; also MISSION, which has no items here, and the manual modes): stay at the
  measured position and yaw the behaviour started at;
* TAKEOFF (``takeoff.cpp``): climb at MPC_TKO_SPEED to the NAV_TAKEOFF altitude or
  MIS_TAKEOFF_ALT above home;
* LAND (``land.cpp``): descend at MPC_LAND_SPEED (without ground: down to the home altitude);
* RTL (``rtl.cpp``): fly home horizontally at MPC_XY_CRUISE, at the current altitude.

Completion (:func:`update`): a takeoff within 15 cm of its altitude switches to AUTO_LOITER, as
Commander.cpp does when the navigator reports the takeoff finished ("Transition mode to loiter or
auto-mission after takeoff is completed", COM_TAKEOFF_ACT 0); a return within 30 cm of home, the
vehicle slower than 0.3 m/s there (PX4 descends once the return point is reached and the vehicle
holds it, not while it passes through), switches to AUTO_LAND (PX4's RTL lands as its last phase; this vehicle reports that phase as LAND).
Between auto behaviours the reference carries over (bumpless); from OFFBOARD or the ground a new
one starts at the measured state.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Mapping

from mavlink_defs import adrc_sitl as mavlink

from mavlink_defs.px4 import AutoSubMode, MainMode
from . import commander
from .commander import LAND, OFFBOARD, RTL, TAKEOFF, TERMINATE, Event, Status

__all__ = ["Reference", "TAKEOFF_REACHED", "HOME_REACHED", "enter", "advance", "update", "move_toward"]

TAKEOFF_REACHED = 0.15     # m below the takeoff altitude: takeoff complete
HOME_REACHED = 0.3         # m from home (horizontally): return complete ...
HOME_STOPPED = 0.3         # m/s horizontal speed: ... once the vehicle has stopped there

_AUTO, _SUB_TAKEOFF, _SUB_RTL = int(MainMode.AUTO), int(AutoSubMode.TAKEOFF), int(AutoSubMode.RTL)


@dataclass(frozen=True, slots=True)
class Reference:
    """The position (paper frame, m) and yaw (rad) the position loop tracks in behaviour ``kind``."""

    kind: str
    x: float
    y: float
    z: float
    psi: float
    alt: float | None = None    # takeoff altitude above home, m


def enter(ref: Reference | None, kind: str, meas, takeoff_alt: float | None,
          mis_takeoff_alt: float) -> Reference | None:
    """The reference when behaviour ``kind`` starts, with the measured state ``meas`` (x, y, z, phi, theta, psi).

    None for OFFBOARD and TERMINATE (nothing for the navigator to fly).
    """
    if kind in (OFFBOARD, TERMINATE):
        return None
    alt = None
    if kind == TAKEOFF:
        alt = mis_takeoff_alt if takeoff_alt is None else takeoff_alt
    if ref is None:
        x, y, z, _, _, psi = meas
        return Reference(kind, x, y, z, psi, alt)
    return replace(ref, kind=kind, alt=alt if alt is not None else ref.alt)


def braking_point(ref: Reference, velocity, accel: float) -> Reference:
    """A hold entered in motion holds where the vehicle stops braking at ``accel`` (m/s^2) on each axis from
    ``velocity`` (x, y, z; m/s), as PX4's hold sets its position set-point at the braking point."""
    vx, vy, vz = velocity
    stop = [v * abs(v) / (2.0 * accel) for v in (vx, vy, vz)]
    return replace(ref, x=ref.x + stop[0], y=ref.y + stop[1], z=ref.z + stop[2])


def advance(ref: Reference, T: float, params: Mapping[str, float], ground: bool) -> Reference:
    """The reference one control period T later."""
    kind = ref.kind
    if kind == TAKEOFF:
        return replace(ref, z=min(ref.z + params["MPC_TKO_SPEED"] * T, ref.alt))
    if kind == LAND:
        floor = -math.inf if ground else 0.0
        return replace(ref, z=max(ref.z - params["MPC_LAND_SPEED"] * T, floor))
    if kind == RTL:
        dx, dy = -ref.x, -ref.y
        d = math.hypot(dx, dy)
        v = params["MPC_XY_CRUISE"] * T
        if d <= v:
            return replace(ref, x=0.0, y=0.0)
        return replace(ref, x=ref.x + dx / d * v, y=ref.y + dy / d * v)
    return ref


def _toward(v: float, target: float, step: float) -> float:
    d = target - v
    return target if abs(d) <= step else v + math.copysign(step, d)


def move_toward(ref: Reference, tx: float, ty: float, tz: float, psi: float | None, v_xy: float,
                params: Mapping[str, float], T: float) -> tuple[Reference, bool]:
    """The reference one period closer to (tx, ty, tz): a straight line at ``v_xy`` horizontally,
    MPC_Z_V_AUTO_UP / _DN vertically (PX4's auto modes bound the velocity of the approach the same way);
    the yaw becomes ``psi`` (None: kept) at once, for the vehicle's reference shaping to turn to.  True once
    the reference is there."""
    dx, dy = tx - ref.x, ty - ref.y
    d = math.hypot(dx, dy)
    step = v_xy * T
    if d <= step:
        x, y = tx, ty
    else:
        x, y = ref.x + dx / d * step, ref.y + dy / d * step
    vz = params["MPC_Z_V_AUTO_UP"] if tz > ref.z else params["MPC_Z_V_AUTO_DN"]
    z = _toward(ref.z, tz, vz * T)
    at = x == tx and y == ty and z == tz
    return replace(ref, x=x, y=y, z=z, psi=ref.psi if psi is None else psi), at


def update(s: Status, ref: Reference | None, x: float, y: float, z: float, vx: float = 0.0,
           vy: float = 0.0) -> tuple[Status, tuple[Event, ...]]:
    """The mode change a completed takeoff or return causes, for the true position (x, y, z) and horizontal
    velocity (vx, vy): a return completes at home with the vehicle stopped, not passing through it."""
    if ref is None or s.main != _AUTO:
        return s, ()
    if ref.kind == TAKEOFF and s.sub == _SUB_TAKEOFF and z >= ref.alt - TAKEOFF_REACHED:
        return (commander.set_mode(s, MainMode.AUTO, AutoSubMode.LOITER),
                (Event(mavlink.MAV_SEVERITY_INFO, "Takeoff complete"),))
    if ref.kind == RTL and s.sub == _SUB_RTL and math.hypot(x, y) < HOME_REACHED and \
            math.hypot(vx, vy) < HOME_STOPPED:
        return commander.set_mode(s, MainMode.AUTO, AutoSubMode.LAND), ()
    return s, ()
