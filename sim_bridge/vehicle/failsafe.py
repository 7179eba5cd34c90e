"""Offboard-loss failsafe of PX4's commander, as one pure transition function.

Follows PX4 ``src/modules/commander/failsafe``: ``failsafe.cpp`` (``Failsafe::checkModeFallback``:
``offboard_control_signal_lost`` while the user's mode needs the offboard signal, the action from
COM_OBL_RC_ACT as ``Failsafe::fromOffboardLossActParam`` maps it) and ``framework.cpp``
(``FailsafeBase``: hold position for COM_FAIL_ACT_T before the action).  The offboard loss is
PX4's *mode fallback* (``Failsafe::checkStateAndMode``, "Mode fallback (last)": ``checkFailsafe(
_caller_id_mode_fallback, ..., ActionOptions(mode_fallback_action).allowUserTakeover(...))``), and an
``ActionOptions`` clears ``WhenConditionClears`` unless told otherwise (``framework.h``;
``FailsafeBase::removeAction``): when the signal comes back the action is removed and the user's mode,
OFFBOARD, comes back, during the hold and during the action alike (also while landing,
COM_OBL_RC_ACT 4).  Terminate never clears (``getSelectedAction``); a disarm is final; a mode change
by the user ends the failsafe.  The signal is lost when older than COM_OF_LOSS_T
(:func:`.commander.offboard_signal_ok`); all times are simulation time.

=====================  ===========================================  ===========  =================
phase                  condition                                    next phase   mode
=====================  ===========================================  ===========  =================
(any), mode OFFBOARD   signal lost                                  HOLD         AUTO_LOITER
HOLD, ACTION           a fresh set-point newer than the hold        (none)       OFFBOARD
                       (not after terminate)
HOLD                   COM_FAIL_ACT_T seconds in HOLD               ACTION       COM_OBL_RC_ACT's
=====================  ===========================================  ===========  =================

The COM_OBL_RC_ACT actions are :data:`ACTIONS`; action 7 disarms.  A mode change by the user ends
the failsafe (:func:`.commander.set_mode`).
"""
from __future__ import annotations

from dataclasses import replace
from typing import Mapping

from mavlink_defs import adrc_sitl as mavlink

from mavlink_defs.px4 import AutoSubMode, MainMode
from . import commander
from .commander import Event, Status

__all__ = ["HOLD", "ACTION", "ACTIONS", "update"]

HOLD, ACTION = "hold", "action"

# COM_OBL_RC_ACT -> (main mode, sub-mode, name); main None: disarm.  Unknown values act as 0.
ACTIONS = {
    0: (MainMode.POSCTL, 0, "position hold"), 1: (MainMode.ALTCTL, 0, "altitude hold"),
    2: (MainMode.STABILIZED, 0, "stabilized hold"), 3: (MainMode.AUTO, AutoSubMode.RTL, "return"),
    4: (MainMode.AUTO, AutoSubMode.LAND, "land"), 5: (MainMode.AUTO, AutoSubMode.LOITER, "hold"),
    6: (MainMode.TERMINATION, 0, "terminate"), 7: (None, 0, "disarm"),
}

_OFFBOARD = int(MainMode.OFFBOARD)
_CRITICAL = mavlink.MAV_SEVERITY_CRITICAL


def update(s: Status, now_us: int, signal_ok: bool, last_signal_us: int | None,
           params: Mapping[str, float]) -> tuple[Status, tuple[Event, ...]]:
    """One evaluation of the offboard-loss failsafe of an armed vehicle at ``now_us``.

    ``signal_ok``: the offboard signal is fresh; ``last_signal_us``: when the last set-point came;
    ``params``: COM_FAIL_ACT_T and COM_OBL_RC_ACT.
    """
    if s.main == _OFFBOARD and not signal_ok:
        held = commander.set_mode(s, MainMode.AUTO, AutoSubMode.LOITER, by_failsafe=True)
        return (replace(held, failsafe=HOLD, failsafe_t_us=now_us),
                (Event(_CRITICAL, "Failsafe activated: no offboard signal, holding"),))
    if s.failsafe not in (HOLD, ACTION) or s.main == int(MainMode.TERMINATION):
        return s, ()
    if signal_ok and last_signal_us is not None and last_signal_us > s.failsafe_t_us:
        return (commander.set_mode(s, MainMode.OFFBOARD, 0),
                (Event(mavlink.MAV_SEVERITY_INFO, "Failsafe cleared: offboard signal back"),))
    if s.failsafe != HOLD:
        return s, ()
    if (now_us - s.failsafe_t_us) / 1e6 < params["COM_FAIL_ACT_T"]:
        return s, ()
    main, sub, name = ACTIONS.get(int(params["COM_OBL_RC_ACT"]), ACTIONS[0])
    announce = Event(_CRITICAL, f"Failsafe: offboard lost, {name}")
    if main is None:
        s, disarmed = commander.disarm(s, "Disarmed by failsafe")
        return s, (announce, disarmed)
    return commander.set_mode(replace(s, failsafe=ACTION), main, sub, by_failsafe=True), (announce,)
