"""The offboard phase machine, transition by transition, without sockets or clocks.

Every state here is reached through the machine's own transitions from the start (``reach``), and
every test feeds events and checks the actions and the phase that come out.
"""
from __future__ import annotations

import ast
import math
import pathlib

import pytest
from pymavlink.dialects.v20 import common as mavlink

from companion.offboard.phases import (
    ARM_DISARM, EXIT_FAILED, EXIT_FEEDBACK_LOST, EXIT_OK, EXIT_REFUSED, EXIT_TAKEN_OVER, EXIT_USAGE, PHASES,
    SET_INTERVAL, SET_MODE, TRANSITIONS, TRIMMED_STREAMS, Ack, ClientOptions, FeedbackBack, FeedbackLost, Fly,
    HoverParam, Log, MissionEvent, ModeSeen, PhaseConfig, ReadParam, ResumeLaws, SendCommand,
    SendNeutral, SetInterval, StartMission, State, Stop, UseHover, UseVehicle, VehicleFound, VehicleText,
    result_name, start, transition)
from mavlink_defs.adrc_sitl import MAVLINK_MSG_ID_ADRC_ESO_STATE
from mavlink_defs.px4 import FORCE_MAGIC, MAV_AUTOPILOT_PX4, AutoSubMode, MainMode

ACCEPTED, DENIED = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_DENIED
T0 = 4_000_000                    # vehicle time of the first streamed state, us
PREARM_US = 500_000               # PhaseConfig.prearm_time
RETRY_US = 500_000                # PhaseConfig.refusal_retry
OFFBOARD_CMD = SendCommand(SET_MODE, (1.0, float(MainMode.OFFBOARD), 0.0), " (OFFBOARD)")
ARM_CMD = SendCommand(ARM_DISARM, (1.0,), " (arm)")
DISARM_CMD = SendCommand(ARM_DISARM, (0.0,), " (disarm)")
LOITER_CMD = SendCommand(SET_MODE, (1.0, float(MainMode.AUTO), float(AutoSubMode.LOITER)), " (AUTO_LOITER)")
IN_OFFBOARD = ModeSeen(MainMode.OFFBOARD, True, "OFFBOARD")

# The canonical start, one event per step, and the phase each event leads to.
START = (
    (VehicleFound(1, 1, mavlink.MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4), "params"),
    (HoverParam(0.5), "interval"),
    (Ack(SET_INTERVAL, ACCEPTED), "prearm"),
    (State(T0), "prearm"),
    (State(T0 + PREARM_US), "mode"),
    (Ack(SET_MODE, ACCEPTED), "arm"),
    (Ack(ARM_DISARM, ACCEPTED), "starting"),
    (IN_OFFBOARD, "starting"),
    (State(T0 + PREARM_US + 5000), "mission"),
)


def config(**kw) -> PhaseConfig:
    """The test flight's configuration; keys of ClientOptions go to its options."""
    opts = {k: kw.pop(k) for k in list(kw) if k in ClientOptions.__dataclass_fields__}
    return PhaseConfig(**{"period": 0.005, "controller": "adrc-gpc", "link": "udpin:127.0.0.1:14540", **kw},
                       options=ClientOptions(**opts))


def feed(s, *events):
    """All events in order: the final state and every action."""
    actions = []
    for ev in events:
        s, acts = transition(s, ev)
        actions.extend(acts)
    return s, actions


def reach(phase: str, **kw):
    """The state in ``phase`` after the canonical start (in the mission: OFFBOARD and armed seen)."""
    s = start(config(**kw))
    for ev, _ in START:
        if s.phase == phase:
            break
        s, acts = transition(s, ev)
        assert not [a for a in acts if isinstance(a, Stop)], acts
    assert s.phase == phase
    return s


def stops(actions):
    return [a for a in actions if isinstance(a, Stop)]


def commands(actions):
    return [a for a in actions if isinstance(a, SendCommand)]


def texts(actions):
    return [a.text for a in actions if isinstance(a, Log)]


# --------------------------------------------------------------------------- start

def test_start_heartbeat_params_interval_prearm_offboard():
    s = start(config())
    log = []
    for ev, expected in START[:5]:
        s, acts = transition(s, ev)
        log.append(list(acts))
        assert s.phase == expected
    found, hover, interval, first, due = log
    assert found == [UseVehicle(1, 1, "quadrotor"), Log(f"vehicle: system 1, quadrotor, autopilot {MAV_AUTOPILOT_PX4}"),
                     ReadParam("MPC_THR_HOVER")]
    assert hover == [UseHover(0.5), Log("MPC_THR_HOVER = 0.5; control period 5 ms (adrc-gpc)"),
                           SetInterval(mavlink.MAVLINK_MSG_ID_ODOMETRY, 5000.0, await_ack=True)]
    # Once the feedback stream is set, the unused streams are stopped (their ACKs not awaited).
    assert [a.message_id for a in interval] == list(TRIMMED_STREAMS)
    assert all(a.interval_us == -1 and not a.await_ack for a in interval)
    # The observers' estimates stay (the run's record of the disturbance), and the feedback stream of course.
    assert MAVLINK_MSG_ID_ADRC_ESO_STATE not in TRIMMED_STREAMS and mavlink.MAVLINK_MSG_ID_ODOMETRY not in TRIMMED_STREAMS
    # Setpoints stream (idle thrust on the ground) before OFFBOARD is asked for, prearm_time later.
    assert first == [SendNeutral(idle=True)]
    assert due == [SendNeutral(idle=True), Log("streaming setpoints; asking for OFFBOARD"), OFFBOARD_CMD]
    assert s.awaiting == {SET_MODE}


def test_offboard_is_asked_for_only_after_prearm_time_of_vehicle_time():
    s = reach("prearm")
    s, acts = feed(s, State(T0), State(T0 + PREARM_US - 1))
    assert s.phase == "prearm" and not commands(acts) and len(acts) == 2
    s, acts = feed(s, State(T0 + PREARM_US))
    assert s.phase == "mode" and commands(acts) == [OFFBOARD_CMD]


def test_no_setpoint_before_the_feedback_stream_is_set():
    for phase in ("heartbeat", "params", "interval"):
        s = reach(phase)
        s2, acts = feed(s, State(T0))
        assert acts == [] and s2 == s


def test_streaming_in_the_air_is_at_hover_thrust():
    s = reach("prearm", takes_off=False)
    _, acts = feed(s, State(T0))
    assert acts == [SendNeutral(idle=False)]


def test_a_vehicle_that_is_not_a_multicopter_is_bad_input():
    s, acts = feed(start(config()), VehicleFound(1, 1, mavlink.MAV_TYPE_FIXED_WING, MAV_AUTOPILOT_PX4))
    (stop,) = acts
    assert stop.code == EXIT_USAGE and s.phase == "heartbeat"
    assert stop.reason.startswith("vehicle on udpin:127.0.0.1:14540 is MAV_TYPE 1, not a multicopter")


@pytest.mark.parametrize("value", [0.0, 1.5, -0.2, math.nan, math.inf])
def test_hover_thrust_out_of_range_fails(value):
    s, acts = feed(reach("params"), HoverParam(value))
    assert stops(acts) == acts and acts[0].code == EXIT_FAILED and "MPC_THR_HOVER" in acts[0].reason
    assert s.phase == "params"


def test_hover_param_outside_params_phase_is_ignored():
    s = reach("prearm")
    assert feed(s, HoverParam(0.3)) == (s, [])


def test_interval_refused():
    _, acts = feed(reach("interval"), Ack(SET_INTERVAL, mavlink.MAV_RESULT_UNSUPPORTED))
    assert acts == [Stop(EXIT_REFUSED, "vehicle refused MAV_CMD_SET_MESSAGE_INTERVAL ODOMETRY: UNSUPPORTED")]


def test_streams_kept_when_not_trimming():
    s, acts = feed(reach("interval", trim_streams=False), Ack(SET_INTERVAL, ACCEPTED))
    assert s.phase == "prearm" and acts == []


# --------------------------------------------------------------------------- ACKs

def test_acks_count_only_when_awaited_and_final():
    s = reach("mode")
    # An ACK nobody waits for, and an IN_PROGRESS one, change nothing.
    for ack in (Ack(ARM_DISARM, ACCEPTED), Ack(SET_INTERVAL, ACCEPTED),
                Ack(SET_MODE, mavlink.MAV_RESULT_IN_PROGRESS)):
        s2, acts = feed(s, ack)
        assert s2 == s and acts == []
    s, acts = feed(s, Ack(SET_MODE, ACCEPTED))
    assert s.phase == "arm" and acts == [Log("OFFBOARD accepted; arming"), ARM_CMD]
    assert s.awaiting == {ARM_DISARM}
    s2, acts = feed(s, Ack(SET_MODE, ACCEPTED))          # a duplicate ACK: no longer awaited
    assert s2 == s and acts == []


def test_arm_accepted_starts_the_mission_at_the_next_state():
    s, acts = feed(reach("arm"), Ack(ARM_DISARM, ACCEPTED))
    assert s.phase == "starting" and acts == [Log("armed; mission starts")]
    s, acts = feed(s, State(T0 + 2 * PREARM_US))
    assert s.phase == "mission" and acts == [StartMission(), Fly()]
    s, acts = feed(s, State(T0 + 2 * PREARM_US + 5000))
    assert s.phase == "mission" and acts == [Fly()]


# --------------------------------------------------------------------------- refusals

@pytest.mark.parametrize("phase, command, retried", [("mode", SET_MODE, OFFBOARD_CMD), ("arm", ARM_DISARM, ARM_CMD)])
def test_refusal_is_retried_after_refusal_retry_of_vehicle_time(phase, command, retried):
    s = reach(phase)
    t = T0 + PREARM_US + 123_000         # the refusal comes while the setpoints stream on
    s, acts = feed(s, State(t - 5000), State(t), Ack(command, mavlink.MAV_RESULT_TEMPORARILY_REJECTED))
    assert s.phase == phase and not commands(acts) and not stops(acts) and command not in s.awaiting
    s, acts = feed(s, State(t + RETRY_US - 1))
    assert acts == [SendNeutral(idle=True)]
    s, acts = feed(s, State(t + RETRY_US))
    assert acts == [SendNeutral(idle=True), retried] and s.awaiting == {command}
    s, acts = feed(s, State(t + RETRY_US + 5000))       # asked once, not on every state
    assert not commands(acts)


@pytest.mark.parametrize("phase, command, what", [("mode", SET_MODE, "OFFBOARD"), ("arm", ARM_DISARM, "arming")])
def test_refusals_give_up_with_exit_5(phase, command, what):
    s = reach(phase, refusals=2)
    s, acts = feed(s, VehicleText("Arming denied: not in a safe state"))
    assert acts == [Log("vehicle: Arming denied: not in a safe state")]
    t = T0 + PREARM_US
    for k in range(2):             # two refusals are tolerated, each followed by a retry
        s, acts = feed(s, Ack(command, DENIED))
        assert not stops(acts)
        t += RETRY_US
        s, acts = feed(s, State(t))
        assert len(commands(acts)) == 1
    s, acts = feed(s, Ack(command, DENIED))
    assert acts == [Stop(EXIT_REFUSED, f"vehicle refused {what}: DENIED (Arming denied: not in a safe state)")]


# --------------------------------------------------------------------------- take-over

def test_mode_change_by_someone_else_is_a_take_over():
    s = reach("mission")
    s, acts = feed(s, IN_OFFBOARD)
    assert acts == []
    _, acts = feed(s, ModeSeen(MainMode.POSCTL, True, "POSCTL"))
    (stop,) = acts
    assert stop.code == EXIT_TAKEN_OVER and "now POSCTL" in stop.reason


def test_disarm_by_someone_else_is_a_take_over():
    _, acts = feed(reach("mission"), ModeSeen(MainMode.OFFBOARD, False, "OFFBOARD"))
    assert acts == [Stop(EXIT_TAKEN_OVER, "vehicle disarmed on its own during the mission; companion stopped")]


def test_a_heartbeat_after_the_arm_ack_that_is_not_offboard_armed_is_a_take_over():
    """OFFBOARD and arm were both ACKed, so the vehicle is in OFFBOARD and armed: a mode change 0.05 s after
    arming is a take-over even before the mission's first state.  PX4 publishes the ACK before its new
    status, so one heartbeat with the old state is forgiven; the next one is not."""
    s = reach("starting")
    assert s.offboard_seen
    s1, acts = feed(s, ModeSeen(MainMode.POSCTL, True, "POSCTL"))
    assert stops(acts) == []                                         # possibly stale: forgiven once
    _, acts = feed(s1, ModeSeen(MainMode.POSCTL, True, "POSCTL"))
    assert [a.code for a in stops(acts)] == [EXIT_TAKEN_OVER]
    _, acts = feed(s1, ModeSeen(MainMode.OFFBOARD, False, "OFFBOARD"))
    assert [a.code for a in stops(acts)] == [EXIT_TAKEN_OVER]
    # In the mission, before any heartbeat confirmed OFFBOARD: the same.
    s2, _ = feed(s1, State(T0 + 2 * PREARM_US))
    assert s2.phase == "mission"
    _, acts = feed(s2, ModeSeen(MainMode.POSCTL, True, "POSCTL"))
    assert [a.code for a in stops(acts)] == [EXIT_TAKEN_OVER]
    # Once a heartbeat agreed, the grace is gone: the first disagreeing one is a take-over.
    s3, acts = feed(s, IN_OFFBOARD)
    assert acts == [] and s3.stale_ok == 0
    _, acts = feed(s3, ModeSeen(MainMode.POSCTL, True, "POSCTL"))
    assert [a.code for a in stops(acts)] == [EXIT_TAKEN_OVER]


# --------------------------------------------------------------------------- feedback loss and resume

def test_feedback_loss_stops_with_exit_3():
    s, acts = feed(reach("mission"), FeedbackLost(1.234, 3.5))
    assert acts == [Log("feedback lost: no state message for 1.23 s (mission time 3.50 s); stopped sending "
                        "setpoints (the vehicle's failsafe takes over)"),
                    Stop(EXIT_FEEDBACK_LOST, "feedback lost for more than 1 s")]


def test_feedback_loss_before_the_mission_stops_too():
    _, acts = feed(reach("mode"), FeedbackLost(2.0))
    assert texts(acts)[0] == ("feedback lost: no state message for 2.00 s; stopped sending setpoints "
                              "(the vehicle's failsafe takes over)")
    assert stops(acts)[0].code == EXIT_FEEDBACK_LOST


def test_feedback_loss_before_the_stream_is_set_is_not_watched():
    for phase in ("params", "interval"):
        s = reach(phase)
        assert feed(s, FeedbackLost(5.0)) == (s, [])


def resumable_gap():
    """In the mission with --resume: feedback lost, then back."""
    s, acts = feed(reach("mission", resume=True, resume_timeout=10.0), FeedbackLost(0.6, 7.0))
    assert not stops(acts) and texts(acts)[1] == "waiting up to 10 s for the feedback to come back" and s.lost
    # While it is away, the vehicle's failsafe acts: that is no take-over, and a second loss is no news.
    s, acts = feed(s, ModeSeen(MainMode.AUTO, True, "AUTO_LOITER"), FeedbackLost(0.7, 7.0))
    assert acts == []
    s, acts = feed(s, FeedbackBack(1.5))
    assert acts == [Log("feedback back after 1.50 s"), ResumeLaws()]
    assert not s.lost and s.resumed and not s.offboard_seen
    return s


def test_resume_asks_for_offboard_again_if_the_failsafe_left_it():
    s = resumable_gap()
    s, acts = feed(s, State(T0 + 10_000_000))
    assert acts == [Fly()]
    s, acts = feed(s, ModeSeen(MainMode.AUTO, True, "AUTO_LOITER"))
    assert acts == [Log("vehicle is in AUTO_LOITER; asking for OFFBOARD again"), OFFBOARD_CMD]
    s, acts = feed(s, ModeSeen(MainMode.AUTO, True, "AUTO_LOITER"))   # asked already: not again
    assert acts == []
    s, acts = feed(s, Ack(SET_MODE, ACCEPTED), IN_OFFBOARD)
    assert acts == [Log("OFFBOARD accepted again; mission resumes")] and s.offboard_seen
    # From here a mode change is a take-over again.
    _, acts = feed(s, ModeSeen(MainMode.POSCTL, True, "POSCTL"))
    assert stops(acts)[0].code == EXIT_TAKEN_OVER


def test_resume_in_offboard_needs_no_request():
    s, acts = feed(resumable_gap(), IN_OFFBOARD)
    assert acts == [] and s.offboard_seen


def test_resume_but_the_vehicle_disarmed_meanwhile():
    _, acts = feed(resumable_gap(), ModeSeen(MainMode.AUTO, False, "AUTO_LAND"))
    assert acts == [Stop(EXIT_FEEDBACK_LOST, "feedback came back but the vehicle had disarmed")]


def test_resume_but_offboard_refused():
    s, _ = feed(resumable_gap(), ModeSeen(MainMode.AUTO, True, "AUTO_LOITER"))
    _, acts = feed(s, Ack(SET_MODE, DENIED))
    assert acts == [Stop(EXIT_FEEDBACK_LOST, "feedback came back but OFFBOARD was refused: DENIED")]


def test_feedback_back_outside_the_mission_only_clears_the_loss():
    s, _ = feed(reach("arm", resume=True), FeedbackLost(1.1))
    s, acts = feed(s, FeedbackBack(0.4))
    assert acts == [Log("feedback back after 0.40 s")] and not s.lost and not s.resumed
    assert feed(s, FeedbackBack(0.4)) == (s, [])          # not lost: nothing to come back from


# --------------------------------------------------------------------------- end of the mission

def test_landed_then_disarmed_completes():
    s, acts = feed(reach("mission", lands=True), MissionEvent("landed", 12.345))
    assert acts == [Log("landed at t = 12.35 s; disarming"), DISARM_CMD] and s.phase == "disarm"
    s, acts = feed(s, State(T0 + 20_000_000))
    assert acts == [SendNeutral(idle=True)]
    # Mode and armed changes are ours now: the disarm is no take-over.
    s, acts = feed(s, ModeSeen(MainMode.OFFBOARD, False, "OFFBOARD"))
    assert acts == []
    _, acts = feed(s, Ack(ARM_DISARM, ACCEPTED))
    assert acts == [Stop(EXIT_OK, "mission completed")]


def test_landed_disarm_refused_is_not_forced():
    s, _ = feed(reach("mission", lands=True), MissionEvent("landed", 9.0))
    _, acts = feed(s, Ack(ARM_DISARM, DENIED))
    assert acts == [Stop(EXIT_REFUSED, "vehicle refused to disarm: DENIED")]


def test_land_timeout_hands_over_to_auto_land_and_fails():
    s, acts = feed(reach("mission", lands=True), MissionEvent("land_timeout", 30.0))
    assert commands(acts) == [SendCommand(SET_MODE, (1.0, float(MainMode.AUTO), float(AutoSubMode.LAND)),
                                          " (AUTO_LAND)")] and s.phase == "handover"
    _, acts = feed(s, Ack(SET_MODE, ACCEPTED))
    assert acts == [Stop(EXIT_FAILED, "mission failed: land: the vehicle did not reach the ground in time "
                                      "(vehicle handed over to AUTO_LAND)")]


def test_a_failed_flight_that_then_loses_its_feedback_still_reports_the_failure():
    s, _ = feed(reach("mission", lands=True), MissionEvent("landed", 12.0, "segment 2/3 hold: tilt_pp 0.2 > 0.05"))
    _, acts = feed(s, FeedbackLost(1.2))
    assert acts == [Stop(EXIT_FAILED, "mission failed: segment 2/3 hold: tilt_pp 0.2 > 0.05 (then feedback lost)")]


def test_a_feedback_gap_before_the_first_mission_state_resumes_like_one_in_the_mission():
    s = reach("starting", resume=True)
    s, _ = feed(s, FeedbackLost(1.0))
    s, acts = feed(s, FeedbackBack(2.0))
    assert ResumeLaws() in acts and s.resumed and not s.offboard_seen
    # The failsafe's hold shows in the next heartbeat: OFFBOARD is asked for again, no take-over.
    _, acts = feed(s, ModeSeen(MainMode.AUTO, True, "AUTO_LOITER"))
    assert stops(acts) == [] and commands(acts) == [OFFBOARD_CMD]


def test_in_the_air_a_refused_disarm_hands_over_to_loiter_never_forces():
    s, acts = feed(reach("mission"), MissionEvent("complete", 20.0))
    assert acts == [Log("mission complete at t = 20.00 s"), DISARM_CMD] and s.phase == "disarm"
    s, acts = feed(s, State(T0 + 21_000_000))
    assert acts == [SendNeutral(idle=False)]               # in the air: hover thrust
    s, acts = feed(s, Ack(ARM_DISARM, DENIED))
    assert acts == [Log("disarm DENIED in the air; handing over to AUTO_LOITER"), LOITER_CMD]
    assert s.phase == "handover" and not any(FORCE_MAGIC in c.params for c in commands(acts))
    _, done = feed(s, Ack(SET_MODE, ACCEPTED))
    assert done == [Stop(EXIT_OK, "mission completed; vehicle handed over to AUTO_LOITER")]


def test_hand_over_to_loiter():
    s, acts = feed(reach("mission", loiter=True), MissionEvent("complete", 20.0))
    assert acts == [Log("mission complete at t = 20.00 s"), LOITER_CMD] and s.phase == "handover"
    s, acts = feed(s, State(T0 + 21_000_000), ModeSeen(MainMode.AUTO, True, "AUTO_LOITER"))
    assert acts == [SendNeutral(idle=False)]
    _, acts = feed(s, Ack(SET_MODE, ACCEPTED))
    assert acts == [Stop(EXIT_OK, "mission completed; vehicle handed over to AUTO_LOITER")]
    _, acts = feed(s, Ack(SET_MODE, DENIED))
    assert acts == [Stop(EXIT_REFUSED, "vehicle refused AUTO_LOITER at the end of the mission: DENIED")]


def test_landing_with_loiter_finish_still_disarms():
    s, acts = feed(reach("mission", loiter=True), MissionEvent("landed", 5.0))
    assert commands(acts) == [DISARM_CMD] and s.phase == "disarm"


def test_a_disarm_ack_after_a_hand_over_request_is_ignored():
    s, _ = feed(reach("mission", loiter=True), MissionEvent("complete", 20.0))
    assert feed(s, Ack(ARM_DISARM, ACCEPTED)) == (s, [])


# --------------------------------------------------------------------------- acceptance

def test_a_mission_that_missed_its_criteria_fails_after_the_normal_end():
    s, acts = feed(reach("mission", lands=True), MissionEvent("landed", 12.0, "segment 2/3 hold: tilt_pp 0.2 > 0.05"))
    assert commands(acts) == [DISARM_CMD] and "acceptance failed: segment 2/3 hold" in acts[0].text
    _, acts = feed(s, Ack(ARM_DISARM, ACCEPTED))
    assert acts == [Stop(EXIT_FAILED, "mission failed: segment 2/3 hold: tilt_pp 0.2 > 0.05")]
    # Handed over at the end: the same verdict, whatever the vehicle answers.
    s, _ = feed(reach("mission", loiter=True), MissionEvent("complete", 20.0, "segment 1/1 hold: settle_error 1 > 0.1"))
    assert stops(feed(s, Ack(SET_MODE, ACCEPTED))[1])[0].code == EXIT_FAILED
    assert stops(feed(s, Ack(SET_MODE, DENIED))[1])[0].code == EXIT_FAILED


def test_divergence_hands_over_to_position_hold_and_fails():
    s, acts = feed(reach("mission", lands=True), MissionEvent("diverged", 3.2, "segment 2/3 hold: max_error 2.1 > 2"))
    assert commands(acts) == [LOITER_CMD] and s.phase == "handover" and "diverged at t = 3.20 s" in acts[0].text
    _, acts = feed(s, Ack(SET_MODE, ACCEPTED))
    assert acts == [Stop(EXIT_FAILED, "mission failed: segment 2/3 hold: max_error 2.1 > 2 "
                                      "(vehicle handed over to AUTO_LOITER)")]


# --------------------------------------------------------------------------- the table itself

def test_result_names_are_pymavlink_s():
    assert result_name(ACCEPTED) == "ACCEPTED" and result_name(DENIED) == "DENIED"
    assert result_name(mavlink.MAV_RESULT_TEMPORARILY_REJECTED) == "TEMPORARILY_REJECTED"
    assert result_name(200) == "200"


def test_a_stop_is_always_the_last_action():
    # Every phase the start reaches, with events that end flights; the client stops at the Stop.
    events = [State(T0 + 9 * PREARM_US), FeedbackLost(2.0, 1.0), MissionEvent("land_timeout", 1.0),
              Ack(SET_MODE, DENIED), Ack(ARM_DISARM, DENIED), ModeSeen(MainMode.POSCTL, False, "POSCTL"),
              HoverParam(7.0), VehicleFound(1, 1, mavlink.MAV_TYPE_GROUND_ROVER, MAV_AUTOPILOT_PX4)]
    n_stops = 0
    for phase in ("heartbeat", "params", "prearm", "mode", "arm", "starting", "mission"):
        for ev in events:
            _, acts = transition(reach(phase, refusals=0), ev)
            if stops(acts):
                n_stops += 1
                assert isinstance(acts[-1], Stop) and len(stops(acts)) == 1, (phase, ev, acts)
    assert n_stops >= 7


def test_the_table_names_only_phases_and_events():
    phases = {p for p, _ in TRANSITIONS}
    assert phases == set(PHASES)
    assert ("mission", FeedbackLost) in TRANSITIONS and ("params", FeedbackLost) not in TRANSITIONS
    assert ("disarm", (Ack, ARM_DISARM)) in TRANSITIONS and ("disarm", (Ack, SET_MODE)) not in TRANSITIONS


def test_the_phases_and_the_step_do_no_io():
    """No sockets, no clocks, no files: the phase machine and the control step get everything as numbers."""
    import companion.offboard.phases as phases_module
    import companion.offboard.step as step_module
    io = {"socket", "select", "selectors", "time", "os", "io", "subprocess", "threading", "asyncio", "pathlib"}
    for mod in (phases_module, step_module):
        tree = ast.parse(pathlib.Path(mod.__file__).read_text())
        names = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
        names |= {n.module.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
        assert names & io == set(), (mod.__name__, names & io)
