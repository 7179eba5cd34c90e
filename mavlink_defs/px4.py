"""PX4's mode encoding on MAVLink (``px4_custom_mode.h``) and the HEARTBEAT flags it sends.

``custom_mode = main << 16 | sub << 24``; base_mode always has
CUSTOM_MODE_ENABLED, plus SAFETY_ARMED when armed and the control-mode flags
of the mode, as PX4's ``src/modules/commander/px4_custom_mode.h`` and ``mavlink_main.cpp``.
"""
from __future__ import annotations

import enum

from . import adrc_sitl as _mavlink

__all__ = ["MainMode", "AutoSubMode", "PosctlSubMode", "custom_mode", "decode_custom_mode", "mode_name",
           "mode_from_name", "base_mode_for", "MAV_TYPE_QUADROTOR", "MAV_AUTOPILOT_PX4", "MODE_NAMES",
           "BASE_MODE_CUSTOM", "BASE_MODE_ARMED", "FORCE_MAGIC", "TYPE_MASK_ATTITUDE",
           "ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET", "OFFBOARD_LOCAL", "OFFBOARD_REMOTE", "GCS_LOCAL",
           "GCS_REMOTE"]

# PX4 SITL's UDP ports for instance N (its ``px4-rc.mavlink``): the onboard (offboard API) link from local port
# 14580+N to 14540+N, the ground-station link from local port 18570+N to 14550.
OFFBOARD_LOCAL, OFFBOARD_REMOTE, GCS_LOCAL, GCS_REMOTE = 14580, 14540, 18570, 14550

MAV_TYPE_QUADROTOR = _mavlink.MAV_TYPE_QUADROTOR
MAV_AUTOPILOT_PX4 = _mavlink.MAV_AUTOPILOT_PX4
BASE_MODE_CUSTOM = _mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
BASE_MODE_ARMED = _mavlink.MAV_MODE_FLAG_SAFETY_ARMED
_STABILIZE, _GUIDED = _mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED, _mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
_AUTO, _MANUAL = _mavlink.MAV_MODE_FLAG_AUTO_ENABLED, _mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
FORCE_MAGIC = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2 to force
# SET_ATTITUDE_TARGET flown by attitude and thrust only: PX4 ignores q when a body rate is not ignored.
# type_mask bit 5 (MAVLink 2 extension thrust_body): not named in every pymavlink release.
ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET = getattr(_mavlink, "ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET", 32)
TYPE_MASK_ATTITUDE = (_mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                      | _mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
                      | _mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE)


class MainMode(enum.IntEnum):
    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7
    RATTITUDE = 8
    SIMPLE = 9
    TERMINATION = 10


class AutoSubMode(enum.IntEnum):
    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6
    FOLLOW_TARGET = 8
    PRECLAND = 9


class PosctlSubMode(enum.IntEnum):
    POSCTL = 0
    ORBIT = 1
    SLOW = 2


def custom_mode(main: int, sub: int = 0) -> int:
    return (int(main) << 16) | (int(sub) << 24)


def decode_custom_mode(value: int) -> tuple[int, int]:
    value = int(value) & 0xFFFFFFFF
    return (value >> 16) & 0xFF, (value >> 24) & 0xFF


MODE_NAMES = {
    "MANUAL": (MainMode.MANUAL, 0), "ALTCTL": (MainMode.ALTCTL, 0), "POSCTL": (MainMode.POSCTL, 0),
    "ACRO": (MainMode.ACRO, 0), "OFFBOARD": (MainMode.OFFBOARD, 0), "STABILIZED": (MainMode.STABILIZED, 0),
    "AUTO_TAKEOFF": (MainMode.AUTO, AutoSubMode.TAKEOFF), "AUTO_LOITER": (MainMode.AUTO, AutoSubMode.LOITER),
    "AUTO_MISSION": (MainMode.AUTO, AutoSubMode.MISSION), "AUTO_RTL": (MainMode.AUTO, AutoSubMode.RTL),
    "AUTO_LAND": (MainMode.AUTO, AutoSubMode.LAND), "AUTO_READY": (MainMode.AUTO, AutoSubMode.READY),
    "TERMINATION": (MainMode.TERMINATION, 0),
}


def mode_name(main: int, sub: int = 0) -> str:
    for name, (m, s) in MODE_NAMES.items():
        if m == main and (s == sub or (m != MainMode.AUTO and sub == 0)):
            return name
    return f"UNKNOWN({main},{sub})"


def mode_from_name(name: str) -> tuple[int, int]:
    try:
        m, s = MODE_NAMES[name.upper()]
    except KeyError:
        raise ValueError(f"unknown PX4 mode {name!r}; known: {', '.join(MODE_NAMES)}") from None
    return int(m), int(s)


def base_mode_for(main: int, armed: bool) -> int:
    """base_mode as PX4 sends it for a multicopter in ``main`` mode (PX4 ``commander``'s ``get_base_mode``)."""
    flags = BASE_MODE_CUSTOM
    if main in (MainMode.MANUAL, MainMode.ALTCTL, MainMode.POSCTL, MainMode.STABILIZED):
        flags |= _MANUAL | _STABILIZE
    elif main == MainMode.ACRO:
        flags |= _MANUAL
    elif main == MainMode.AUTO:
        flags |= _AUTO | _GUIDED | _STABILIZE
    elif main == MainMode.OFFBOARD:
        flags |= _STABILIZE  # attitude setpoints: attitude control enabled
    if armed:
        flags |= BASE_MODE_ARMED
    return flags
