"""PX4's commander for the SITL vehicle: vehicle status, arming checks, mode-change rules, flight commands.

Pure rules: every function takes the :class:`Status` (the commander's ``vehicle_status``) and its
inputs (simulation time in microseconds, whether the offboard signal is fresh, the profile) and
returns the new status with the MAV_RESULT and the STATUSTEXT :class:`Event` s it causes; nothing
here reads a clock, a socket or the physics.

Follows PX4 v1.14+ ``src/modules/commander``:

* ``Commander::handle_command`` (Commander.cpp): COMPONENT_ARM_DISARM, where param2 21196 forces
  (skips the arming checks; disarms in the air); DO_SET_MODE with PX4 custom modes only
  (``px4_custom_mode.h``); NAV_TAKEOFF, NAV_LAND, NAV_RETURN_TO_LAUNCH and NAV_LOITER_UNLIM as
  changes to the AUTO sub-modes TAKEOFF, LAND, RTL and LOITER (:data:`NAV_COMMANDS`);
* ``HealthAndArmingChecks`` (``checks/offboardCheck.cpp``: the offboard signal is lost once older
  than COM_OF_LOSS_T; ``checks/modeCheck.cpp``): the arming checks this vehicle has
  (:func:`arming_blocker`);
* ``UserModeIntention::change`` and ``Commander::printRejectMode``: a mode change is accepted while
  disarmed (the mode's checks run at arming); while armed, OFFBOARD needs a fresh offboard signal;
  an unknown main mode leaves the state unchanged; an unsupported AUTO sub-mode is refused;
* ``Commander::disarm``: refused in the air (ground profile) unless forced or terminated;
* ``modeCheck.cpp`` / ``mode_requirements.cpp``: AUTO_MISSION needs a valid mission (no arming into it,
  no switching to it in the air without one); MAV_CMD_MISSION_START is a change to AUTO_MISSION.

Each (main, sub) mode flies one behaviour (:func:`behaviour`), flown by :mod:`.navigator` or by
the companion (OFFBOARD).  There is no RC here: the manual modes hold position (centred sticks).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import NamedTuple

from mavlink_defs import adrc_sitl as mavlink

from mavlink_defs.px4 import FORCE_MAGIC, AutoSubMode, MainMode

__all__ = ["Event", "Status", "Outcome", "HOLD", "LAND", "TAKEOFF", "RTL", "OFFBOARD", "TERMINATE", "MISSION",
           "SETTABLE_AUTO", "NAV_COMMANDS", "behaviour", "offboard_signal_ok", "arming_blocker", "system_status",
           "set_mode", "disarm", "arm_disarm", "request_mode", "do_set_mode", "command"]

# Flight behaviours.
HOLD, LAND, TAKEOFF, RTL, OFFBOARD, TERMINATE, MISSION = ("hold", "land", "takeoff", "rtl", "offboard", "terminate",
                                                        "mission")

# The AUTO sub-modes a mode change may select, and what each flies (AUTO with sub-mode 0 means MISSION).
SETTABLE_AUTO = {int(AutoSubMode.LOITER): HOLD, int(AutoSubMode.MISSION): MISSION, int(AutoSubMode.RTL): RTL,
                 int(AutoSubMode.TAKEOFF): TAKEOFF, int(AutoSubMode.LAND): LAND}

# Navigation commands: each is a change to this AUTO sub-mode, always accepted.
NAV_COMMANDS = {mavlink.MAV_CMD_NAV_TAKEOFF: int(AutoSubMode.TAKEOFF), mavlink.MAV_CMD_NAV_LAND: int(AutoSubMode.LAND),
                mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: int(AutoSubMode.RTL),
                mavlink.MAV_CMD_NAV_LOITER_UNLIM: int(AutoSubMode.LOITER)}

# Main modes a mode change may select (RATTITUDE and SIMPLE are gone from PX4).
_SETTABLE_MAIN = frozenset(int(m) for m in MainMode) - {int(MainMode.RATTITUDE), int(MainMode.SIMPLE)}

_AUTO, _OFFBOARD_MAIN, _TERMINATION = int(MainMode.AUTO), int(MainMode.OFFBOARD), int(MainMode.TERMINATION)

ACCEPTED, TEMPORARILY_REJECTED = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_TEMPORARILY_REJECTED
DENIED, UNSUPPORTED = mavlink.MAV_RESULT_DENIED, mavlink.MAV_RESULT_UNSUPPORTED


@dataclass(frozen=True)
class Event:
    """A STATUSTEXT to send on every link (severity MAV_SEVERITY_*)."""

    severity: int
    text: str


@dataclass(frozen=True, slots=True)
class Status:
    """What the vehicle reports (HEARTBEAT, SYS_STATUS, EXTENDED_SYS_STATE) and the rules decide on.

    Commander fields, the failsafe's phase (:mod:`.failsafe`) and the land detector's output
    (:mod:`.land_detector`); times are simulation microseconds.
    """

    armed: bool = False
    main: int = int(MainMode.AUTO)
    sub: int = int(AutoSubMode.LOITER)
    terminated: bool = False            # flight termination, latched until the next arming
    takeoff_alt: float | None = None    # NAV_TAKEOFF target above home, m (None: MIS_TAKEOFF_ALT)
    arm_t_us: int = 0                   # when the vehicle last armed
    failsafe: str | None = None         # None, failsafe.HOLD or failsafe.ACTION
    failsafe_t_us: int = 0              # when the failsafe started
    landed: bool = False                # vehicle_land_detected.landed
    landed_t_us: int = 0                # when it last landed
    took_off: bool = False              # Commander::_have_taken_off_since_arming
    mode_after_disarm: tuple[int, int] = (int(MainMode.AUTO), int(AutoSubMode.LOITER))   # UserModeIntention

    @property
    def behaviour(self) -> str:
        return behaviour(self.main, self.sub)


class Outcome(NamedTuple):
    """The result of a command: the new status, the MAV_RESULT and the events."""

    status: Status
    result: int
    events: tuple[Event, ...] = ()


def behaviour(main: int, sub: int) -> str:
    """The flight behaviour of PX4 mode (main, sub)."""
    if main == _OFFBOARD_MAIN:
        return OFFBOARD
    if main == _AUTO:
        return SETTABLE_AUTO.get(sub, HOLD)
    if main == _TERMINATION:
        return TERMINATE
    return HOLD


def offboard_signal_ok(last_signal_us: int | None, now_us: int, loss_timeout_s: float) -> bool:
    """offboardCheck.cpp: the offboard signal is fresh while no older than COM_OF_LOSS_T (simulation time)."""
    return last_signal_us is not None and (now_us - last_signal_us) <= loss_timeout_s * 1e6 + 1e-6


def arming_blocker(s: Status, signal_ok: bool, mission_ok: bool = True) -> str | None:
    """Why arming is refused now (None: it is allowed); the reason follows "Arming denied: "."""
    if s.main == _OFFBOARD_MAIN and not signal_ok:
        return "no offboard signal"
    if s.main == _AUTO and s.sub == AutoSubMode.MISSION and not mission_ok:
        return "no valid mission"
    if s.main == _TERMINATION:
        return "flight terminated"
    if s.main == _AUTO and s.sub == AutoSubMode.LAND:
        return "land mode"
    return None


def system_status(s: Status) -> int:
    """HEARTBEAT.system_status (MAV_STATE) as PX4 reports it."""
    if s.terminated or s.main == _TERMINATION:
        return mavlink.MAV_STATE_FLIGHT_TERMINATION
    if not s.armed:
        return mavlink.MAV_STATE_STANDBY
    return mavlink.MAV_STATE_CRITICAL if s.failsafe else mavlink.MAV_STATE_ACTIVE


def set_mode(s: Status, main: int, sub: int, takeoff_alt: float | None = None, by_failsafe: bool = False) -> Status:
    """Change the mode; a change that is not the failsafe's own ends the failsafe (user takeover)."""
    main, sub = int(main), int(sub)
    return replace(s, main=main, sub=sub, takeoff_alt=takeoff_alt, failsafe=s.failsafe if by_failsafe else None,
                   terminated=s.terminated or main == _TERMINATION)


def disarm(s: Status, text: str) -> tuple[Status, Event]:
    """Disarm (ends any failsafe), announcing ``text``; the mode becomes the user's last one that allows arming
    (PX4 ``UserModeIntention::onDisarm``: after a landing, a return or a take-off cut short, the vehicle is not
    left in LAND, where arming is refused, nor in TAKEOFF, where a plain arm would climb)."""
    main, sub = s.mode_after_disarm
    return replace(s, armed=False, failsafe=None, main=main, sub=sub), Event(mavlink.MAV_SEVERITY_INFO, text)


def _keeps_after_disarm(main: int, sub: int) -> bool:
    """UserModeIntention::change: a mode is kept for after disarming unless it prevents arming or intends a
    take-off; termination is kept although it prevents arming."""
    if main == _TERMINATION:
        return True
    return not (main == _AUTO and sub in (AutoSubMode.LAND, AutoSubMode.RTL, AutoSubMode.TAKEOFF))


def arm_disarm(s: Status, arm: float, force: float, *, now_us: int, signal_ok: bool, ground: bool,
               mission_ok: bool = True) -> Outcome:
    """MAV_CMD_COMPONENT_ARM_DISARM: param1 1 arms, 0 disarms; param2 FORCE_MAGIC forces."""
    forced = force == FORCE_MAGIC
    suffix = " (forced)" if forced else ""
    if arm == 1.0:
        if s.armed:
            return Outcome(s, ACCEPTED)
        why = None if forced else arming_blocker(s, signal_ok, mission_ok)
        if why:
            return Outcome(s, TEMPORARILY_REJECTED, (Event(mavlink.MAV_SEVERITY_CRITICAL, f"Arming denied: {why}"),))
        armed = replace(s, armed=True, arm_t_us=now_us, took_off=False, terminated=False)
        return Outcome(armed, ACCEPTED, (Event(mavlink.MAV_SEVERITY_INFO, "Armed" + suffix),))
    if arm == 0.0:
        if not s.armed:
            return Outcome(s, ACCEPTED)
        if not forced and ground and not s.landed and not s.terminated:
            refused = Event(mavlink.MAV_SEVERITY_CRITICAL, "Disarming denied: not landed")
            return Outcome(s, TEMPORARILY_REJECTED, (refused,))
        s, ev = disarm(s, "Disarmed" + suffix)
        return Outcome(s, ACCEPTED, (ev,))
    return Outcome(s, UNSUPPORTED, (Event(mavlink.MAV_SEVERITY_ERROR, "Unsupported ARM_DISARM param"),))


def request_mode(s: Status, main: int, sub: int, *, signal_ok: bool, mission_ok: bool = True) -> Outcome:
    """A change to PX4 mode (main, sub) by a user (DO_SET_MODE, SET_MODE)."""
    if main not in _SETTABLE_MAIN:
        return Outcome(s, ACCEPTED)     # PX4: an unknown main mode leaves the state unchanged
    if main == _AUTO:
        if sub == 0:
            sub = int(AutoSubMode.MISSION)
        if sub not in SETTABLE_AUTO:
            return Outcome(s, TEMPORARILY_REJECTED, (Event(mavlink.MAV_SEVERITY_WARNING, "Unsupported auto mode"),))
    else:
        sub = 0
    if main == _OFFBOARD_MAIN and s.armed and not signal_ok:
        text = "Switching to Offboard is currently not available"
        return Outcome(s, TEMPORARILY_REJECTED, (Event(mavlink.MAV_SEVERITY_CRITICAL, text),))
    if main == _AUTO and sub == AutoSubMode.MISSION and s.armed and not mission_ok:
        text = "Switching to Mission is currently not available: no valid mission"
        return Outcome(s, TEMPORARILY_REJECTED, (Event(mavlink.MAV_SEVERITY_CRITICAL, text[:50]),))
    s = set_mode(s, main, sub)
    if _keeps_after_disarm(main, sub):
        s = replace(s, mode_after_disarm=(main, sub))
    return Outcome(s, ACCEPTED)


def do_set_mode(s: Status, base: float, main: float, sub: float, *, signal_ok: bool, mission_ok: bool = True) -> Outcome:
    """MAV_CMD_DO_SET_MODE: param1 base mode (custom modes only), param2 main mode, param3 sub-mode."""
    if not (math.isfinite(base) and math.isfinite(main) and math.isfinite(sub)):
        return Outcome(s, DENIED)
    if not int(base) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return Outcome(s, DENIED)
    return request_mode(s, int(main), int(sub), signal_ok=signal_ok, mission_ok=mission_ok)


def command(s: Status, cmd: int, p: tuple, *, now_us: int, signal_ok: bool, ground: bool, home_alt: float,
            mission_ok: bool = True) -> Outcome:
    """A flight command (COMMAND_LONG/INT ``cmd``, params p[0..6]); anything else is UNSUPPORTED."""
    if cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
        return arm_disarm(s, p[0], p[1], now_us=now_us, signal_ok=signal_ok, ground=ground, mission_ok=mission_ok)
    if cmd == mavlink.MAV_CMD_DO_SET_MODE:
        return do_set_mode(s, p[0], p[1], p[2], signal_ok=signal_ok, mission_ok=mission_ok)
    if cmd == mavlink.MAV_CMD_MISSION_START:
        return request_mode(s, _AUTO, int(AutoSubMode.MISSION), signal_ok=signal_ok, mission_ok=mission_ok)
    sub = NAV_COMMANDS.get(cmd)
    if sub is None:
        return Outcome(s, UNSUPPORTED)
    alt = None
    if cmd == mavlink.MAV_CMD_NAV_TAKEOFF and math.isfinite(p[6]):
        alt = p[6] - home_alt           # param7: altitude AMSL (NaN: MIS_TAKEOFF_ALT)
    return Outcome(set_mode(s, _AUTO, sub, takeoff_alt=alt), ACCEPTED)
