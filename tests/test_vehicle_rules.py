"""PX4's rules in the vehicle, one by one, without sockets or processes: commander, failsafe, land detector, navigator.

The rules are pure functions of a :class:`Status` and their inputs; the last tests drive a real
:class:`Vehicle` (physics and attitude loop included) period by period to check how they compose.
"""
from __future__ import annotations

import math
from dataclasses import replace

import pytest
from pymavlink.dialects.v20 import common as mavlink

from mavlink_defs import dialect, frames
from mavlink_defs.px4 import FORCE_MAGIC, TYPE_MASK_ATTITUDE, AutoSubMode, MainMode
from sim_bridge.config import load_vehicle_config
from sim_bridge.params import PARAM_SPECS
from sim_bridge.vehicle import Status, Vehicle, commander, failsafe, land_detector, navigator

ACCEPTED, TEMP_REJECTED = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_TEMPORARILY_REJECTED
DENIED, UNSUPPORTED = mavlink.MAV_RESULT_DENIED, mavlink.MAV_RESULT_UNSUPPORTED
AUTO, OFFBOARD, TERMINATION = int(MainMode.AUTO), int(MainMode.OFFBOARD), int(MainMode.TERMINATION)
LOITER, LAND, TAKEOFF, RTL = (int(AutoSubMode.LOITER), int(AutoSubMode.LAND), int(AutoSubMode.TAKEOFF),
                              int(AutoSubMode.RTL))
PARAMS = {s.name: s.default for s in PARAM_SPECS}      # PX4 names -> the vehicle's defaults
SEC = 1_000_000                                          # simulation microseconds
MOD = dialect.load()

DISARMED = Status(landed=True)
IN_OFFBOARD = Status(armed=True, main=OFFBOARD, sub=0, landed=False, took_off=True)


def texts(events):
    return [e.text for e in events]


def arm(s, force=0.0, signal_ok=False, ground=True, now_us=7 * SEC):
    return commander.arm_disarm(s, 1.0, force, now_us=now_us, signal_ok=signal_ok, ground=ground)


def disarm(s, force=0.0, ground=True):
    return commander.arm_disarm(s, 0.0, force, now_us=0, signal_ok=True, ground=ground)


# ---------------------------------------------------------------------- commander: offboard signal
@pytest.mark.parametrize("last, now, ok", [
    (None, 0, False),                   # never had a set-point
    (0, SEC, True),                     # exactly COM_OF_LOSS_T old: still fresh
    (0, SEC + 1, False),                # older than COM_OF_LOSS_T: lost
    (2 * SEC, 2 * SEC, True),
])
def test_offboard_signal_age_against_com_of_loss_t(last, now, ok):
    assert commander.offboard_signal_ok(last, now, 1.0) is ok


def test_offboard_loss_timeout_is_the_parameter():
    assert commander.offboard_signal_ok(0, int(2.5 * SEC), 3.0)
    assert not commander.offboard_signal_ok(0, int(2.5 * SEC), 2.0)


# ---------------------------------------------------------------------- commander: arming
@pytest.mark.parametrize("main, sub, why", [
    (OFFBOARD, 0, "no offboard signal"),
    (TERMINATION, 0, "flight terminated"),
    (AUTO, LAND, "land mode"),
])
def test_arming_checks_refuse_with_a_reason(main, sub, why):
    s = replace(DISARMED, main=main, sub=sub)
    assert commander.arming_blocker(s, signal_ok=False) == why
    out = arm(s)
    assert out.result == TEMP_REJECTED and out.status is s and not out.status.armed
    assert texts(out.events) == [f"Arming denied: {why}"]
    assert out.events[0].severity == mavlink.MAV_SEVERITY_CRITICAL


def test_arming_in_offboard_with_a_fresh_signal_and_in_hold():
    out = arm(replace(DISARMED, main=OFFBOARD, sub=0), signal_ok=True)
    assert out.result == ACCEPTED and out.status.armed and texts(out.events) == ["Armed"]
    out = arm(DISARMED)                                      # AUTO_LOITER: no signal needed
    assert out.result == ACCEPTED and out.status.armed


def test_arming_starts_a_flight():
    s = replace(DISARMED, terminated=True, took_off=True, main=AUTO, sub=LOITER)
    out = arm(s, force=FORCE_MAGIC, now_us=3 * SEC)
    assert out.status.armed and out.status.arm_t_us == 3 * SEC
    assert not out.status.took_off and not out.status.terminated


@pytest.mark.parametrize("main, sub", [(OFFBOARD, 0), (TERMINATION, 0), (AUTO, LAND)])
def test_forced_arm_skips_the_checks(main, sub):
    out = arm(replace(DISARMED, main=main, sub=sub), force=FORCE_MAGIC)
    assert out.result == ACCEPTED and out.status.armed and texts(out.events) == ["Armed (forced)"]


def test_arm_when_armed_and_disarm_when_disarmed_change_nothing():
    out = arm(IN_OFFBOARD)
    assert out.result == ACCEPTED and out.status is IN_OFFBOARD and out.events == ()
    out = disarm(DISARMED)
    assert out.result == ACCEPTED and out.status is DISARMED and out.events == ()


def test_disarm_is_refused_in_the_air_unless_forced():
    out = disarm(IN_OFFBOARD)
    assert out.result == TEMP_REJECTED and out.status.armed and texts(out.events) == ["Disarming denied: not landed"]
    out = disarm(IN_OFFBOARD, force=FORCE_MAGIC)
    assert out.result == ACCEPTED and not out.status.armed and texts(out.events) == ["Disarmed (forced)"]


@pytest.mark.parametrize("s, ground", [
    (replace(IN_OFFBOARD, landed=True), True),              # on the ground
    (replace(IN_OFFBOARD, terminated=True), True),          # flight terminated: falling anyway
    (IN_OFFBOARD, False),                                    # no ground plane: "in the air" means nothing
])
def test_disarm_is_accepted_landed_terminated_or_without_ground(s, ground):
    s = replace(s, failsafe=failsafe.HOLD)
    out = disarm(s, ground=ground)
    assert out.result == ACCEPTED and not out.status.armed and out.status.failsafe is None
    assert texts(out.events) == ["Disarmed"]


def test_arm_disarm_with_another_param1_is_unsupported():
    out = commander.arm_disarm(DISARMED, 2.0, 0.0, now_us=0, signal_ok=True, ground=True)
    assert out.result == UNSUPPORTED and out.status is DISARMED
    assert texts(out.events) == ["Unsupported ARM_DISARM param"]


# ---------------------------------------------------------------------- commander: modes
@pytest.mark.parametrize("main, sub, want", [
    (OFFBOARD, 0, (OFFBOARD, 0)),                            # v1.14+: accepted disarmed without a signal
    (int(MainMode.POSCTL), 5, (int(MainMode.POSCTL), 0)),    # the sub-mode of a non-AUTO mode is dropped
    (AUTO, 0, (AUTO, int(AutoSubMode.MISSION))),             # AUTO alone is MISSION
    (AUTO, LAND, (AUTO, LAND)),
    (TERMINATION, 0, (TERMINATION, 0)),
])
def test_mode_changes_are_accepted_while_disarmed(main, sub, want):
    out = commander.request_mode(DISARMED, main, sub, signal_ok=False)
    assert out.result == ACCEPTED and (out.status.main, out.status.sub) == want
    assert out.status.terminated == (main == TERMINATION)


def test_offboard_while_armed_needs_a_fresh_signal():
    armed = replace(DISARMED, armed=True)
    out = commander.request_mode(armed, OFFBOARD, 0, signal_ok=False)
    assert out.result == TEMP_REJECTED and out.status is armed
    assert texts(out.events) == ["Switching to Offboard is currently not available"]
    out = commander.request_mode(armed, OFFBOARD, 0, signal_ok=True)
    assert out.result == ACCEPTED and out.status.main == OFFBOARD


@pytest.mark.parametrize("main", [0, int(MainMode.RATTITUDE), int(MainMode.SIMPLE), 11, 200])
def test_unknown_main_modes_are_ignored(main):
    out = commander.request_mode(IN_OFFBOARD, main, 0, signal_ok=True)
    assert out.result == ACCEPTED and out.status is IN_OFFBOARD and out.events == ()


@pytest.mark.parametrize("sub", [int(AutoSubMode.READY), int(AutoSubMode.FOLLOW_TARGET), int(AutoSubMode.PRECLAND),
                                 7, 42])
def test_unsupported_auto_submodes_are_refused(sub):
    out = commander.request_mode(DISARMED, AUTO, sub, signal_ok=True)
    assert out.result == TEMP_REJECTED and out.status is DISARMED and texts(out.events) == ["Unsupported auto mode"]


def test_do_set_mode_needs_the_custom_mode_flag_and_finite_params():
    custom = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert commander.do_set_mode(DISARMED, 0, OFFBOARD, 0, signal_ok=True).result == DENIED
    assert commander.do_set_mode(DISARMED, custom, math.nan, 0, signal_ok=True).result == DENIED
    out = commander.do_set_mode(DISARMED, custom | mavlink.MAV_MODE_FLAG_SAFETY_ARMED, OFFBOARD, 0, signal_ok=True)
    assert out.result == ACCEPTED and out.status.main == OFFBOARD


def test_a_users_mode_change_ends_the_failsafe_and_the_failsafes_own_does_not():
    s = replace(IN_OFFBOARD, main=AUTO, sub=LOITER, failsafe=failsafe.HOLD)
    assert commander.set_mode(s, AUTO, LAND, by_failsafe=True).failsafe == failsafe.HOLD
    out = commander.request_mode(s, AUTO, LOITER, signal_ok=True)   # the same mode, chosen by the user
    assert out.status.failsafe is None and commander.system_status(out.status) == mavlink.MAV_STATE_ACTIVE


@pytest.mark.parametrize("cmd, p7, want_sub, want_alt", [
    (mavlink.MAV_CMD_NAV_TAKEOFF, 488.0 + 1.5, TAKEOFF, 1.5),     # param7 AMSL, home at 488 m
    (mavlink.MAV_CMD_NAV_TAKEOFF, math.nan, TAKEOFF, None),       # NaN: MIS_TAKEOFF_ALT
    (mavlink.MAV_CMD_NAV_LAND, 0.0, LAND, None),
    (mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0.0, RTL, None),
    (mavlink.MAV_CMD_NAV_LOITER_UNLIM, 0.0, LOITER, None),
])
def test_navigation_commands_are_auto_mode_changes(cmd, p7, want_sub, want_alt):
    s = replace(IN_OFFBOARD, failsafe=failsafe.ACTION)
    out = commander.command(s, cmd, (0, 0, 0, 0, 0, 0, p7), now_us=0, signal_ok=True, ground=True, home_alt=488.0)
    assert out.result == ACCEPTED and (out.status.main, out.status.sub) == (AUTO, want_sub)
    assert out.status.takeoff_alt == (None if want_alt is None else pytest.approx(want_alt))
    assert out.status.failsafe is None


def test_commands_dispatch_and_unknown_ones_are_unsupported():
    kw = dict(now_us=0, signal_ok=True, ground=True, home_alt=0.0)
    out = commander.command(DISARMED, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1.0, 0, 0, 0, 0, 0, 0), **kw)
    assert out.result == ACCEPTED and out.status.armed
    out = commander.command(DISARMED, mavlink.MAV_CMD_DO_SET_MODE, (1, OFFBOARD, 0, 0, 0, 0, 0), **kw)
    assert out.result == ACCEPTED and out.status.main == OFFBOARD
    out = commander.command(DISARMED, mavlink.MAV_CMD_DO_SET_SERVO, (1, 1500, 0, 0, 0, 0, 0), **kw)
    assert out.result == UNSUPPORTED and out.status is DISARMED


@pytest.mark.parametrize("main, sub, b", [
    (OFFBOARD, 0, commander.OFFBOARD), (AUTO, TAKEOFF, commander.TAKEOFF), (AUTO, LAND, commander.LAND),
    (AUTO, RTL, commander.RTL), (AUTO, LOITER, commander.HOLD), (AUTO, int(AutoSubMode.MISSION), commander.MISSION),
    (TERMINATION, 0, commander.TERMINATE), (int(MainMode.POSCTL), 0, commander.HOLD),
    (int(MainMode.STABILIZED), 0, commander.HOLD),
])
def test_behaviour_of_each_mode(main, sub, b):
    assert commander.behaviour(main, sub) == b


@pytest.mark.parametrize("s, state", [
    (DISARMED, mavlink.MAV_STATE_STANDBY), (IN_OFFBOARD, mavlink.MAV_STATE_ACTIVE),
    (replace(IN_OFFBOARD, failsafe=failsafe.HOLD), mavlink.MAV_STATE_CRITICAL),
    (replace(DISARMED, main=TERMINATION), mavlink.MAV_STATE_FLIGHT_TERMINATION),
    (replace(IN_OFFBOARD, terminated=True), mavlink.MAV_STATE_FLIGHT_TERMINATION),
])
def test_system_status(s, state):
    assert commander.system_status(s) == state


# ---------------------------------------------------------------------- failsafe
def _fs(s, now_us, signal_ok=False, last_us=0, **params):
    return failsafe.update(s, now_us, signal_ok, last_us, dict(PARAMS, **params))


def _lost(t0=10 * SEC):
    """In the failsafe hold since ``t0``."""
    return _fs(IN_OFFBOARD, t0)[0]


def test_offboard_loss_holds_first():
    s, ev = _fs(IN_OFFBOARD, 10 * SEC)
    assert (s.main, s.sub, s.failsafe, s.failsafe_t_us) == (AUTO, LOITER, failsafe.HOLD, 10 * SEC)
    assert texts(ev) == ["Failsafe activated: no offboard signal, holding"]
    assert commander.system_status(s) == mavlink.MAV_STATE_CRITICAL
    assert _fs(IN_OFFBOARD, 10 * SEC, signal_ok=True) == (IN_OFFBOARD, ())      # a fresh signal: nothing


@pytest.mark.parametrize("act, mode", [
    (0, (int(MainMode.POSCTL), 0)), (1, (int(MainMode.ALTCTL), 0)), (2, (int(MainMode.STABILIZED), 0)),
    (3, (AUTO, RTL)), (4, (AUTO, LAND)), (5, (AUTO, LOITER)), (6, (TERMINATION, 0)),
])
def test_after_com_fail_act_t_each_com_obl_rc_act_action(act, mode):
    s = _lost()
    held, ev = _fs(s, 10 * SEC + int(2.9 * SEC), COM_FAIL_ACT_T=3.0, COM_OBL_RC_ACT=act)
    assert held is s and ev == ()                                               # still holding
    s, ev = _fs(s, 13 * SEC, COM_FAIL_ACT_T=3.0, COM_OBL_RC_ACT=act)
    assert (s.main, s.sub) == mode and s.failsafe == failsafe.ACTION and s.armed
    name = failsafe.ACTIONS[act][2]
    assert texts(ev) == [f"Failsafe: offboard lost, {name}"] and ev[0].severity == mavlink.MAV_SEVERITY_CRITICAL
    assert s.terminated == (act == 6)
    # PX4's mode fallback clears when its condition clears (framework.cpp, WhenConditionClears): a signal
    # coming back returns to OFFBOARD, even while landing; only a terminated flight stays terminated.
    back, ev = _fs(s, 14 * SEC, signal_ok=True, last_us=14 * SEC)
    if act == 6:
        assert (back, ev) == (s, ())
    else:
        assert back.main == int(MainMode.OFFBOARD) and back.failsafe is None and back.armed
        assert texts(ev) == ["Failsafe cleared: offboard signal back"]


def test_failsafe_disarm_action():
    s, ev = _fs(_lost(), 15 * SEC, COM_OBL_RC_ACT=7)
    assert not s.armed and s.failsafe is None
    assert texts(ev) == ["Failsafe: offboard lost, disarm", "Disarmed by failsafe"]


def test_an_unknown_action_acts_as_position_hold():
    s, _ = _fs(_lost(), 15 * SEC, COM_OBL_RC_ACT=9)
    assert s.main == int(MainMode.POSCTL)


def test_the_signal_coming_back_during_the_hold_clears_the_failsafe():
    s = _lost(10 * SEC)
    # A set-point from before the hold does not count, even if the loss timeout would call it fresh.
    assert _fs(s, 11 * SEC, signal_ok=True, last_us=10 * SEC) == (s, ())
    back, ev = _fs(s, 11 * SEC, signal_ok=True, last_us=10 * SEC + 5000)
    assert (back.main, back.sub, back.failsafe) == (OFFBOARD, 0, None)
    assert texts(ev) == ["Failsafe cleared: offboard signal back"]
    assert commander.system_status(back) == mavlink.MAV_STATE_ACTIVE


def test_no_failsafe_outside_offboard():
    hold = replace(IN_OFFBOARD, main=AUTO, sub=LOITER)
    assert _fs(hold, 100 * SEC) == (hold, ())


# ---------------------------------------------------------------------- land detector
def _ld(s, z, vz=0.0, on_ground=False, ground=True, landing=False, now_us=5 * SEC):
    return land_detector.update(s, now_us, z, vz, on_ground, ground=ground, landing=landing)


@pytest.mark.parametrize("armed", [True, False])
def test_ground_profile_takeoff_detection(armed):
    s = replace(DISARMED, armed=armed)
    assert _ld(s, 0.09) == (s, ())                                # 9 cm: still landed
    up, ev = _ld(s, 0.11)
    assert not up.landed and ev == ()
    assert up.took_off == armed                                   # taking off counts only when armed


@pytest.mark.parametrize("z, vz, on_ground, landed", [
    (0.01, -0.1, False, True),      # within 2 cm, slow
    (0.01, -0.25, False, False),    # within 2 cm, but too fast for contact
    (0.0, -0.25, True, True),       # resting on the ground plane, settling
    (0.0, -0.35, True, False),      # touching, still moving
    (0.05, 0.0, False, False),      # 5 cm up
])
def test_ground_profile_landing_detection(z, vz, on_ground, landed):
    flying = replace(IN_OFFBOARD, main=AUTO, sub=LAND)
    s, ev = _ld(flying, z, vz, on_ground)
    assert s.landed == landed
    assert texts(ev) == (["Landing detected"] if landed else [])
    if landed:
        assert s.landed_t_us == 5 * SEC


def test_ground_profile_landing_while_disarmed_is_silent():
    s, ev = _ld(replace(DISARMED, landed=False), 0.0, 0.0, on_ground=True)
    assert s.landed and ev == ()


def test_no_ground_profile_lands_only_at_the_end_of_a_landing():
    landing = replace(IN_OFFBOARD, main=AUTO, sub=LAND)
    s, ev = _ld(landing, 0.01, -0.1, ground=False, landing=True)
    assert s.landed and texts(ev) == ["Landing detected"]
    assert _ld(s, 0.01, -0.1, ground=False, landing=True) == (s, ())             # detected once
    s2, ev = _ld(s, 0.5, 0.0, ground=False, landing=True)
    assert not s2.landed and ev == ()
    # Not landing (the vehicle decides: AUTO_LAND or a mission's land item, flown by the navigator): nothing.
    assert _ld(IN_OFFBOARD, 0.0, 0.0, ground=False, landing=False) == (IN_OFFBOARD, ())
    assert _ld(landing, 0.0, 0.0, ground=False, landing=False) == (landing, ())
    # A mission's land item (AUTO_MISSION, landing) ends the same way, and auto-disarm follows.
    in_mission = replace(IN_OFFBOARD, main=AUTO, sub=int(AutoSubMode.MISSION))
    s, ev = _ld(in_mission, 0.01, -0.1, ground=False, landing=True)
    assert s.landed and texts(ev) == ["Landing detected"]
    s, _ = land_detector.auto_disarm(s, s.landed_t_us + 3_000_000, PARAMS, ground=False, landing=True)
    assert not s.armed
    kept, _ = land_detector.auto_disarm(replace(in_mission, landed=True), 3_000_000, PARAMS, ground=False,
                                        landing=False)
    assert kept.armed                                                          # not landing: no disarm


@pytest.mark.parametrize("s, ground, want", [
    (DISARMED, True, mavlink.MAV_LANDED_STATE_ON_GROUND),
    (replace(DISARMED, armed=True, main=AUTO, sub=TAKEOFF), True, mavlink.MAV_LANDED_STATE_TAKEOFF),
    (replace(IN_OFFBOARD, main=AUTO, sub=TAKEOFF), True, mavlink.MAV_LANDED_STATE_TAKEOFF),
    (replace(IN_OFFBOARD, main=AUTO, sub=LAND), True, mavlink.MAV_LANDED_STATE_LANDING),
    (IN_OFFBOARD, True, mavlink.MAV_LANDED_STATE_IN_AIR),
    (replace(IN_OFFBOARD, armed=False), True, mavlink.MAV_LANDED_STATE_IN_AIR),
    (IN_OFFBOARD, False, mavlink.MAV_LANDED_STATE_IN_AIR),
    (replace(IN_OFFBOARD, armed=False), False, mavlink.MAV_LANDED_STATE_ON_GROUND),
])
def test_landed_state(s, ground, want):
    assert land_detector.landed_state(s, ground) == want


# ---------------------------------------------------------------------- auto-disarm
LANDED_AFTER_FLIGHT = replace(IN_OFFBOARD, main=AUTO, sub=LOITER, landed=True, landed_t_us=20 * SEC, arm_t_us=0)


def _ad(s, now_us, ground=True, **params):
    # ``landing``: the vehicle's input, the navigator landing it (here: the status is in AUTO_LAND)
    return land_detector.auto_disarm(s, now_us, dict(PARAMS, **params), ground=ground,
                                     landing=s.main == AUTO and s.sub == LAND)


def test_auto_disarm_com_disarm_land_after_landing():
    assert _ad(LANDED_AFTER_FLIGHT, 21 * SEC, COM_DISARM_LAND=2.0) == (LANDED_AFTER_FLIGHT, ())
    s, ev = _ad(LANDED_AFTER_FLIGHT, 22 * SEC, COM_DISARM_LAND=2.0)
    assert not s.armed and texts(ev) == ["Disarmed by auto disarm on land"]
    assert _ad(LANDED_AFTER_FLIGHT, 99 * SEC, COM_DISARM_LAND=-1.0)[0].armed           # -1: never
    assert _ad(replace(LANDED_AFTER_FLIGHT, landed=False), 99 * SEC)[0].armed          # in the air: never


def test_auto_disarm_preflight_when_it_never_took_off():
    s0 = replace(LANDED_AFTER_FLIGHT, took_off=False, arm_t_us=20 * SEC)
    assert _ad(s0, 29 * SEC, COM_DISARM_PRFLT=10.0, COM_DISARM_LAND=0.5)[0].armed     # not COM_DISARM_LAND
    s, ev = _ad(s0, 30 * SEC, COM_DISARM_PRFLT=10.0)
    assert not s.armed and texts(ev) == ["Disarmed by auto preflight disarming"]
    assert _ad(s0, 99 * SEC, COM_DISARM_PRFLT=-1.0)[0].armed


def test_auto_disarm_without_ground_only_after_a_landing():
    landed = replace(LANDED_AFTER_FLIGHT, took_off=False)
    assert _ad(landed, 99 * SEC, ground=False)[0].armed                                 # not in LAND
    s, ev = _ad(replace(landed, sub=LAND), 22 * SEC, ground=False, COM_DISARM_LAND=2.0)
    assert not s.armed and texts(ev) == ["Disarmed by auto disarm on land"]


# ---------------------------------------------------------------------- navigator
MEAS = (1.0, 2.0, 0.5, 0.01, 0.02, 0.3)


def test_a_reference_starts_at_the_measured_state_and_carries_over():
    ref = navigator.enter(None, commander.TAKEOFF, MEAS, None, mis_takeoff_alt=2.5)
    assert (ref.x, ref.y, ref.z, ref.psi, ref.alt) == (1.0, 2.0, 0.5, 0.3, 2.5)
    assert navigator.enter(None, commander.TAKEOFF, MEAS, 1.5, mis_takeoff_alt=2.5).alt == 1.5   # NAV_TAKEOFF's
    moved = replace(ref, z=2.4)
    hold = navigator.enter(moved, commander.HOLD, (9.0,) * 6, None, mis_takeoff_alt=2.5)
    assert (hold.kind, hold.z, hold.x, hold.alt) == (commander.HOLD, 2.4, 1.0, 2.5)         # bumpless
    assert navigator.enter(moved, commander.OFFBOARD, MEAS, None, 2.5) is None
    assert navigator.enter(moved, commander.TERMINATE, MEAS, None, 2.5) is None


def test_references_move_at_the_configured_speeds():
    T = 0.005
    p = dict(PARAMS, MPC_TKO_SPEED=2.0, MPC_LAND_SPEED=1.0, MPC_XY_CRUISE=4.0)
    tko = navigator.Reference(commander.TAKEOFF, 0.0, 0.0, 1.0, 0.0, alt=1.005)
    assert navigator.advance(tko, T, p, True).z == pytest.approx(1.005)                 # capped at the altitude
    assert navigator.advance(replace(tko, alt=5.0), T, p, True).z == pytest.approx(1.01)
    land = navigator.Reference(commander.LAND, 0.0, 0.0, 0.002, 0.0)
    assert navigator.advance(land, T, p, True).z == pytest.approx(-0.003)               # into the ground plane
    assert navigator.advance(land, T, p, False).z == 0.0                                # without: home altitude
    rtl = navigator.Reference(commander.RTL, 3.0, 4.0, 2.0, 0.0)
    r = navigator.advance(rtl, T, p, True)
    assert (r.x, r.y, r.z) == pytest.approx((3.0 - 0.6 * 0.02, 4.0 - 0.8 * 0.02, 2.0))
    near = navigator.advance(replace(rtl, x=0.01, y=0.0), T, p, True)
    assert (near.x, near.y) == (0.0, 0.0)                                               # snaps home
    hold = navigator.Reference(commander.HOLD, 1.0, 1.0, 1.0, 0.0)
    assert navigator.advance(hold, T, p, True) is hold


def test_takeoff_complete_switches_to_loiter():
    s = replace(IN_OFFBOARD, main=AUTO, sub=TAKEOFF)
    ref = navigator.Reference(commander.TAKEOFF, 0.0, 0.0, 2.5, 0.0, alt=2.5)
    assert navigator.update(s, ref, 0.0, 0.0, 2.3) == (s, ())
    done, ev = navigator.update(s, ref, 0.0, 0.0, 2.36)
    assert (done.main, done.sub) == (AUTO, LOITER) and texts(ev) == ["Takeoff complete"]
    # Only while the takeoff is the mode being flown.
    hold = replace(s, sub=LOITER)
    assert navigator.update(hold, ref, 0.0, 0.0, 2.5) == (hold, ())


def test_rtl_reaching_home_lands():
    s = replace(IN_OFFBOARD, main=AUTO, sub=RTL)
    ref = navigator.Reference(commander.RTL, 0.0, 0.0, 2.0, 0.0)
    assert navigator.update(s, ref, 0.3, 0.1, 2.0) == (s, ())
    home, ev = navigator.update(s, ref, 0.2, 0.2, 2.0)
    assert (home.main, home.sub) == (AUTO, LAND) and ev == ()
    assert navigator.update(s, ref, 0.2, 0.2, 2.0, vx=-0.5) == (s, ())                   # passing through
    assert navigator.update(s, None, 0.0, 0.0, 2.0) == (s, ())                          # nothing flying


# ---------------------------------------------------------------------- composed: a real Vehicle, no wire
def _run(v, seconds):
    for _ in range(int(round(seconds / v.T))):
        v.begin_period()
        v.step()


def _cmd(v, cmd, *p):
    return v.command(cmd, tuple(p) + (0.0,) * (7 - len(p)))


def _offboard(v, seconds, phi=0.0, theta=0.0):
    """Fly ``seconds`` in OFFBOARD, one SET_ATTITUDE_TARGET per period (paper-frame attitude, hover thrust)."""
    q = frames.paper_euler_to_ned_quaternion(phi, theta, 0.0)
    thrust = v.hover / (math.cos(phi) * math.cos(theta))
    for _ in range(int(round(seconds / v.T))):
        v.begin_period()
        v.on_setpoint(MOD.MAVLink_set_attitude_target_message(v.time_boot_ms, v.sysid, v.compid, TYPE_MASK_ATTITUDE,
                                                              list(q), 0.0, 0.0, 0.0, thrust))
        v.step()


def test_vehicle_takeoff_hold_return_land_and_auto_disarm():
    v = Vehicle(load_vehicle_config("realistic"))
    assert v.params.set("COM_DISARM_LAND", 0.5) is None
    assert v.landed and _cmd(v, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == ACCEPTED
    assert _cmd(v, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, 488.0 + 1.5) == ACCEPTED
    assert v.landed_state() == mavlink.MAV_LANDED_STATE_TAKEOFF
    _run(v, 4.0)
    assert (v.main, v.sub) == (AUTO, LOITER) and v.took_off and not v.landed
    assert abs(v.dyn.s[2] - 1.5) < 0.2
    assert "Takeoff complete" in texts(v.drain_events())
    assert _cmd(v, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0.0) == TEMP_REJECTED          # in the air
    assert _cmd(v, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH) == ACCEPTED and v.sub == RTL
    _run(v, v.T)                                                                         # home already: land
    assert (v.main, v.sub) == (AUTO, LAND) and v.landed_state() == mavlink.MAV_LANDED_STATE_LANDING
    _run(v, 4.0)
    assert not v.armed and v.landed and v.dyn.s[2] < 0.02
    assert texts(v.drain_events())[-2:] == ["Landing detected", "Disarmed by auto disarm on land"]
    assert v.landed_state() == mavlink.MAV_LANDED_STATE_ON_GROUND


def test_vehicle_offboard_loss_on_simulation_time():
    v = Vehicle(load_vehicle_config("paper"))
    for name, value in (("COM_OF_LOSS_T", 0.5), ("COM_FAIL_ACT_T", 1.0), ("COM_OBL_RC_ACT", 5)):
        assert v.params.set(name, value) is None
    assert v.request_mode(OFFBOARD, 0) == ACCEPTED
    assert v.arming_blocker() == "no offboard signal"
    assert _cmd(v, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == TEMP_REJECTED
    _offboard(v, v.T)                           # one set-point: a fresh signal
    assert v.arming_blocker() is None and _cmd(v, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == ACCEPTED
    _offboard(v, 1.0)
    _run(v, 0.5 - v.T)                          # the last set-point is now exactly COM_OF_LOSS_T old: fresh
    assert v.main == OFFBOARD and v.system_status() == mavlink.MAV_STATE_ACTIVE
    _run(v, v.T)                                # older: hold
    assert (v.main, v.sub, v.failsafe) == (AUTO, LOITER, failsafe.HOLD)
    assert v.system_status() == mavlink.MAV_STATE_CRITICAL
    _run(v, 1.0)                                # COM_FAIL_ACT_T later: the action (5: hold), still armed
    assert v.failsafe == failsafe.ACTION and v.armed and (v.main, v.sub) == (AUTO, LOITER)
    assert texts(v.drain_events())[-2:] == ["Failsafe activated: no offboard signal, holding",
                                            "Failsafe: offboard lost, hold"]
    assert abs(v.dyn.s[2] - 1.0) < 0.05         # the built-in loop held the altitude


def test_vehicle_without_ground_lands_at_the_home_altitude_and_disarms():
    v = Vehicle(load_vehicle_config("paper"))                 # no ground plane; starts 1 m up
    assert v.params.set("COM_DISARM_LAND", 1.0) is None
    assert _cmd(v, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == ACCEPTED
    assert _cmd(v, mavlink.MAV_CMD_NAV_LAND) == ACCEPTED
    _run(v, 1.0)
    assert not v.landed and v.armed and 0.1 < v.dyn.s[2] < 0.9 # descending at MPC_LAND_SPEED
    _run(v, 2.0)
    assert v.landed and v.armed and abs(v.dyn.s[2]) < 0.02
    _run(v, 1.0)                                               # COM_DISARM_LAND after the landing
    assert not v.armed
    assert texts(v.drain_events())[-2:] == ["Landing detected", "Disarmed by auto disarm on land"]


def test_disarming_returns_to_the_users_last_mode_that_allows_arming():
    """PX4 UserModeIntention: LAND and RTL (arming refused there) and TAKEOFF (a plain arm would climb) are
    not kept after disarming; the user's last other mode is."""
    kw = dict(now_us=0, signal_ok=True, ground=True, home_alt=488.0)
    s = commander.request_mode(Status(), int(MainMode.POSCTL), 0, signal_ok=True).status
    s = commander.command(s, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1, 0, 0, 0, 0, 0, 0), **kw).status
    for cmd in (mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH):
        flying = commander.command(s, cmd, (0, 0, 0, math.nan, math.nan, math.nan, math.nan), **kw).status
        landed = replace(flying, landed=True)
        down = commander.command(landed, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (0, 0, 0, 0, 0, 0, 0), **kw).status
        assert not down.armed and (down.main, down.sub) == (int(MainMode.POSCTL), 0), cmd
        again = commander.command(down, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1, 0, 0, 0, 0, 0, 0), **kw)
        assert again.result == mavlink.MAV_RESULT_ACCEPTED and commander.behaviour(again.status.main,
                                                                                   again.status.sub) != "takeoff"
    # A kill during a take-off: not left in TAKEOFF either.
    up = commander.command(s, mavlink.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, math.nan, math.nan, math.nan, math.nan), **kw)
    killed = commander.command(up.status, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (0, FORCE_MAGIC, 0, 0, 0, 0, 0), **kw)
    assert (killed.status.main, killed.status.sub) == (int(MainMode.POSCTL), 0)
