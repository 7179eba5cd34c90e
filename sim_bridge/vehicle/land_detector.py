"""Landed and takeoff detection and auto-disarm, as pure functions of the status and the true state.

Landed and takeoff detection follow PX4 ``src/modules/land_detector`` (``LandDetector::Run``
publishes ``vehicle_land_detected``; ``MulticopterLandDetector::_get_ground_contact_state`` and
``_get_landed_state``: near the ground with a small vertical speed is landed), simplified to this
vehicle's exact state:

* ground profile: landed when in contact with the ground, or within 2 cm of it below 0.2 m/s,
  and settling (|vz| < 0.3 m/s); taken off once higher than :data:`TAKEOFF_HEIGHT`;
* no ground (the paper's profile): a landing (AUTO_LAND flown by the navigator, or a mission's
  land item) ends at the home altitude, z <= 2 cm below 0.2 m/s; the vehicle is in the air otherwise.

Auto-disarm follows ``Commander::handleAutoDisarm`` (``src/modules/commander/Commander.cpp``):
COM_DISARM_LAND seconds after landing if the vehicle took off since arming (or, without ground,
landed in AUTO_LAND); COM_DISARM_PRFLT seconds after arming if it never took off.
EXTENDED_SYS_STATE's landed state is :func:`landed_state`.
"""
from __future__ import annotations

from dataclasses import replace
from typing import Mapping

from mavlink_defs import adrc_sitl as mavlink

from . import commander
from .commander import LAND, TAKEOFF, Event, Status

__all__ = ["TAKEOFF_HEIGHT", "CONTACT_Z", "update", "auto_disarm", "landed_state"]

TAKEOFF_HEIGHT = 0.1        # m above the ground: taken off
CONTACT_Z = 0.02            # m above the ground (or the home altitude, without ground): in contact
_CONTACT_Z, _CONTACT_VZ, _SETTLED_VZ = CONTACT_Z, 0.2, 0.3
_LANDING_DETECTED = (Event(mavlink.MAV_SEVERITY_INFO, "Landing detected"),)


def update(s: Status, now_us: int, z: float, vz: float, on_ground: bool, *, ground: bool,
           landing: bool) -> tuple[Status, tuple[Event, ...]]:
    """The land detector at ``now_us`` for the true height ``z`` and climb rate ``vz`` (paper frame, z up).

    ``on_ground``: the physics has the vehicle resting on its ground plane; ``ground``: the profile
    has one; ``landing``: the navigator is landing the vehicle (armed; AUTO_LAND or a mission's land item).
    """
    if ground:
        if s.landed:
            if z > TAKEOFF_HEIGHT:
                return replace(s, landed=False, took_off=s.took_off or s.armed), ()
            return s, ()
        contact = on_ground or (z <= _CONTACT_Z and abs(vz) < _CONTACT_VZ)
        if contact and abs(vz) < _SETTLED_VZ:
            return replace(s, landed=True, landed_t_us=now_us), (_LANDING_DETECTED if s.armed else ())
        return s, ()
    if not (s.armed and landing):
        return s, ()
    if z <= _CONTACT_Z and abs(vz) < _CONTACT_VZ:
        if s.landed:
            return s, ()
        return replace(s, landed=True, landed_t_us=now_us), _LANDING_DETECTED
    return (replace(s, landed=False) if s.landed else s), ()


def auto_disarm(s: Status, now_us: int, params: Mapping[str, float], *, ground: bool,
                landing: bool) -> tuple[Status, tuple[Event, ...]]:
    """Disarm a landed vehicle after COM_DISARM_LAND (it took off) or COM_DISARM_PRFLT (it never did); without
    ground only after a landing (``landing``: AUTO_LAND, or a mission's land item)."""
    if not (s.armed and s.landed and (ground or landing)):
        return s, ()
    since_landed = (now_us - s.landed_t_us) / 1e6
    if s.took_off or not ground:
        delay = params["COM_DISARM_LAND"]
        if delay >= 0 and since_landed >= delay:
            s, ev = commander.disarm(s, "Disarmed by auto disarm on land")
            return s, (ev,)
        return s, ()
    delay = params["COM_DISARM_PRFLT"]
    if delay > 0 and (now_us - s.arm_t_us) / 1e6 >= delay and since_landed >= 0:
        s, ev = commander.disarm(s, "Disarmed by auto preflight disarming")
        return s, (ev,)
    return s, ()


def landed_state(s: Status, ground: bool) -> int:
    """EXTENDED_SYS_STATE.landed_state (MAV_LANDED_STATE); without ground an armed vehicle is in the air."""
    if not ground:
        return mavlink.MAV_LANDED_STATE_IN_AIR if s.armed else mavlink.MAV_LANDED_STATE_ON_GROUND
    b = s.behaviour if s.armed else None
    if b == TAKEOFF:
        return mavlink.MAV_LANDED_STATE_TAKEOFF
    if s.landed:
        return mavlink.MAV_LANDED_STATE_ON_GROUND
    return mavlink.MAV_LANDED_STATE_LANDING if b == LAND else mavlink.MAV_LANDED_STATE_IN_AIR
