"""AUTO_MISSION: the stored mission flown item by item with the built-in position loop.

Follows PX4's navigator (``src/modules/navigator/mission.cpp``, ``mission_block.cpp``) for a
multicopter, without I/O: :func:`legs` turns the stored items (:mod:`.mission_protocol`) into
paper-frame targets about home; :func:`advance` moves the position loop's reference
(:class:`.navigator.Reference`) one control period towards the current target and says which
items were reached.

* NAV_TAKEOFF: climb at MPC_TKO_SPEED to the item's altitude above home, where the vehicle is;
  reached within 15 cm of it (at once, without a step down, when the vehicle is higher already).  A mission started on the ground whose first item is not a
  take-off climbs to MIS_TAKEOFF_ALT (or the first item's altitude, if higher) first, as PX4 does.
* NAV_WAYPOINT, NAV_LOITER_TIME: fly a straight line at MPC_XY_CRUISE (or the DO_CHANGE_SPEED
  speed) horizontally, at most MPC_Z_V_AUTO_UP / _DN vertically; reached once the reference is
  at the target and the vehicle is within the acceptance radius (param2, or NAV_ACC_RAD) and
  NAV_MC_ALT_RAD of it and, with a yaw (param4, degrees), heading within MIS_YAW_ERR of it;
  then hold for param1 s.  NaN keeps the heading (PX4's MPC_YAW_MODE 0 would face the next
  waypoint: not done here).  NAV_LOITER_UNLIM holds there for ever.
* NAV_LAND: fly to the item's position (if it has one) at the current altitude, then descend at
  MPC_LAND_SPEED; reached when the land detector reports landed (auto-disarm follows; without
  ground, when the vehicle is within the land detector's 2 cm of the home altitude).
* NAV_RETURN_TO_LAUNCH: reached at once; the vehicle switches to AUTO_RTL.
* DO_CHANGE_SPEED (param2 m/s; -1 no change, -2 back to MPC_XY_CRUISE) and payload commands:
  reached at once.

After the last item the vehicle holds where it is, in AUTO_MISSION, with the mission complete.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Mapping, Sequence

from mavlink_defs import adrc_sitl as mavlink

from mavlink_defs import frames

from . import navigator
from .land_detector import CONTACT_Z
from .mission_protocol import NAV_COMMANDS, Item

__all__ = ["Leg", "Run", "legs", "start", "advance", "TAKEOFF_REACHED"]

TAKEOFF_REACHED = 0.15      # m below the take-off altitude: reached
TAKEOFF, GOTO, LAND, RTL, SPEED, SKIP = "takeoff", "goto", "land", "rtl", "speed", "skip"
C = mavlink


@dataclass(frozen=True, slots=True)
class Leg:
    """One item as flown: target in the paper frame about home (m; z up, 0 at home), what to do there."""

    seq: int
    kind: str
    x: float | None = None     # None: where the vehicle is
    y: float | None = None
    z: float | None = None
    hold_s: float = 0.0        # math.inf: NAV_LOITER_UNLIM
    radius: float | None = None
    psi: float | None = None   # paper-frame yaw, rad (None: keep)
    speed: float | None = None


@dataclass(frozen=True, slots=True)
class Run:
    """Where a mission flight is: the leg, its phase ("go", "hold", "descend", "done") and since when."""

    version: int
    index: int
    phase: str = "go"
    hold_until_us: int = 0
    speed: float | None = None
    implicit_takeoff: float | None = None   # the altitude of a take-off PX4 inserts before the first item
    landing: bool = False      # descending in a land item, or landed by one (the land detector's "landing")


def _leg(it: Item, home) -> Leg:
    x = y = None
    if it.has_position:
        n, e, _ = frames.geodetic_to_ned(home, it.lat, it.lon, home.alt)
        x, y = n, -e
    z = (it.z if it.relative_alt else it.z - home.alt) if math.isfinite(it.z) else None
    cmd = it.command
    if cmd == C.MAV_CMD_NAV_TAKEOFF:
        return Leg(it.seq, TAKEOFF, None, None, z)
    if cmd == C.MAV_CMD_NAV_LAND:
        return Leg(it.seq, LAND, x, y, None)
    if cmd == C.MAV_CMD_NAV_RETURN_TO_LAUNCH:
        return Leg(it.seq, RTL)
    if cmd == C.MAV_CMD_DO_CHANGE_SPEED:
        # param2: > 0 a speed; -2 back to the default (speed 0 here); -1 (or anything else) no change (None).
        speed = it.param2 if it.param2 > 0 else (0.0 if it.param2 == -2 else None)
        return Leg(it.seq, SPEED, speed=speed)
    if cmd in NAV_COMMANDS:
        hold = math.inf if cmd == C.MAV_CMD_NAV_LOITER_UNLIM else (it.param1 if it.param1 > 0 else 0.0)
        radius = it.param2 if cmd == C.MAV_CMD_NAV_WAYPOINT and it.param2 > 0 else None
        psi = -math.radians(it.param4) if math.isfinite(it.param4) else None   # NED yaw -> paper psi
        return Leg(it.seq, GOTO, x, y, z, hold, radius, psi)
    return Leg(it.seq, SKIP)


def legs(items: Sequence[Item], home) -> tuple[Leg, ...]:
    """The legs of the stored mission items (``home``: .lat, .lon, .alt)."""
    return tuple(_leg(it, home) for it in items)


def start(version: int, index: int, plan: Sequence[Leg], landed: bool, params: Mapping[str, float]) -> Run:
    """A mission flight from item ``index``; on the ground without a take-off first, one is inserted."""
    takeoff = None
    if landed and index < len(plan) and plan[index].kind != TAKEOFF:
        first_z = 0.0
        for lg in plan[index:]:
            if lg.kind in (TAKEOFF, LAND, RTL):
                break
            if lg.kind == GOTO and lg.z is not None:
                first_z = lg.z
                break
        takeoff = max(params["MIS_TAKEOFF_ALT"], first_z)
    return Run(version, index, implicit_takeoff=takeoff)


def advance(run: Run, ref, plan: Sequence[Leg], pos, t_us: int, T: float, params: Mapping[str, float],
            landed: bool, ground: bool, psi: float | None = None):
    """One control period of the mission: (run, reference, items reached this period, "rtl" or None).

    ``pos`` is the estimated position (x, y, z) and ``psi`` the estimated yaw (None: not judged) the
    acceptance is judged on.
    """
    reached: list[int] = []
    if run.implicit_takeoff is not None:
        alt = run.implicit_takeoff
        ref = replace(ref, z=min(ref.z + params["MPC_TKO_SPEED"] * T, alt))
        if pos[2] >= alt - TAKEOFF_REACHED:
            run = replace(run, implicit_takeoff=None)
        return run, ref, (), None
    # Items that complete at once (speed changes, payload, return) do so in the same period.
    while run.phase != "done":
        if run.index >= len(plan):
            return replace(run, phase="done"), ref, tuple(reached), None
        leg = plan[run.index]
        if leg.kind in (SPEED, SKIP):
            reached.append(leg.seq)
            speed = run.speed
            if leg.kind == SPEED and leg.speed is not None:
                speed = leg.speed or None          # 0: back to MPC_XY_CRUISE
            run = replace(run, index=run.index + 1, phase="go", speed=speed, landing=False)
            continue
        if leg.kind == RTL:
            reached.append(leg.seq)
            return replace(run, index=run.index + 1, phase="done"), ref, tuple(reached), "rtl"
        break
    if run.phase == "done":
        return run, ref, tuple(reached), None
    v_xy = run.speed or params["MPC_XY_CRUISE"]
    done_leg = False
    if leg.kind == TAKEOFF:
        if ref.z < leg.z:
            ref = replace(ref, z=min(ref.z + params["MPC_TKO_SPEED"] * T, leg.z))
        done_leg = ref.z >= leg.z and pos[2] >= leg.z - TAKEOFF_REACHED
    elif leg.kind == LAND:
        if run.phase == "go":
            tx = ref.x if leg.x is None else leg.x
            ty = ref.y if leg.y is None else leg.y
            ref, at = navigator.move_toward(ref, tx, ty, ref.z, None, v_xy, params, T)
            if at and math.hypot(pos[0] - tx, pos[1] - ty) <= params["NAV_ACC_RAD"]:
                run = replace(run, phase="descend", landing=True)
        else:
            floor = -math.inf if ground else 0.0
            ref = replace(ref, z=max(ref.z - params["MPC_LAND_SPEED"] * T, floor))
            done_leg = landed if ground else (ref.z <= 0.0 and pos[2] <= CONTACT_Z)
    else:   # GOTO
        tx = ref.x if leg.x is None else leg.x
        ty = ref.y if leg.y is None else leg.y
        tz = ref.z if leg.z is None else leg.z
        if run.phase == "go":
            ref, at = navigator.move_toward(ref, tx, ty, tz, leg.psi, v_xy, params, T)
            radius = leg.radius or params["NAV_ACC_RAD"]
            heading_ok = leg.psi is None or psi is None or \
                abs((psi - leg.psi + math.pi) % (2 * math.pi) - math.pi) <= math.radians(params["MIS_YAW_ERR"])
            if at and heading_ok and math.hypot(pos[0] - tx, pos[1] - ty) <= radius and \
                    abs(pos[2] - tz) <= params["NAV_MC_ALT_RAD"]:
                hold = leg.hold_s
                run = replace(run, phase="hold",
                              hold_until_us=t_us + (int(hold * 1e6) if math.isfinite(hold) else 1 << 62))
        if run.phase == "hold":
            done_leg = t_us >= run.hold_until_us
    if done_leg:
        reached.append(leg.seq)
        last = run.index + 1 >= len(plan)
        run = replace(run, index=run.index + 1, phase="done" if last else "go",
                      landing=leg.kind == LAND and last)
    return run, ref, tuple(reached), None
