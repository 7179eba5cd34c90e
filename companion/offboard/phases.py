"""The offboard phases as a pure transition function: ``transition(state, event) -> (state, actions)``.

No sockets, no clocks: times come in as numbers (vehicle time in the state
messages, wall-clock gaps measured by the client).  :class:`OffboardClient`
(:mod:`companion.offboard.client`) turns what it receives into events, and
carries out the actions.  The sequence is PX4's for an offboard script (PX4
``src/modules/commander``, offboard mode since v1.14; the MAVLink command and
offboard protocols): wait for the vehicle's heartbeat, read MPC_THR_HOVER, set
the ODOMETRY interval to the control period, stream setpoints before asking
for OFFBOARD, arm, fly the mission, then disarm or hand over to AUTO_LOITER.
The vehicle leaving OFFBOARD or disarming on its own during the mission means
someone else took over.

Transitions (:data:`TRANSITIONS`; an event in a phase not listed changes
nothing; an ACK counts only for a command whose ACK is awaited, and never
while IN_PROGRESS):

=========  ===================================  =========  ==========================================
phase      event                                next       actions
=========  ===================================  =========  ==========================================
heartbeat  VehicleFound, a multicopter          params     UseVehicle, Log, ReadParam MPC_THR_HOVER
heartbeat  VehicleFound, another MAV_TYPE                  Stop 2
params     HoverParam in (0, 1]                 interval   UseHover, Log, SetInterval ODOMETRY (awaited)
params     HoverParam out of range                         Stop 1
interval   Ack SET_MESSAGE_INTERVAL accepted    prearm     SetInterval -1 for each trimmed stream
interval   Ack SET_MESSAGE_INTERVAL refused                Stop 5
prearm     State                                prearm     SendNeutral (idle on the ground)
prearm     State, prearm_time after the first   mode       SendNeutral, Log, SendCommand OFFBOARD
mode       Ack DO_SET_MODE accepted             arm        Log, SendCommand arm
mode       Ack DO_SET_MODE refused              mode       retry refusal_retry s later; Stop 5 after refusals
arm        Ack ARM accepted                     starting   Log (OFFBOARD and armed from now on: the vehicle
                                                           ACKed both)
arm        Ack ARM refused                      arm        retry refusal_retry s later; Stop 5 after refusals
mode, arm  State                                           SendNeutral; once the retry time is reached,
                                                           SendCommand OFFBOARD / arm again
starting   State                                mission    StartMission, Fly
mission    State                                           Fly
starting,  ModeSeen, OFFBOARD seen: left it                Stop 4 (not while the feedback is lost; the
mission    or disarmed                                     first heartbeat after the arm ACK may be stale)
mission    ModeSeen after a feedback gap                   disarmed: Stop 3; not OFFBOARD: Log, OFFBOARD
mission    Ack DO_SET_MODE accepted / refused              Log / Stop 3
mission    MissionEvent landed, complete        disarm     Log, SendCommand disarm (a failed acceptance
                                                           criterion is kept for the end)
mission    MissionEvent complete, finish loiter handover   Log, SendCommand AUTO_LOITER
           (the mission ends in the air)
mission    MissionEvent diverged                handover   Log, SendCommand AUTO_LOITER (position hold)
mission    MissionEvent land_timeout                handover   Log, SendCommand AUTO_LAND (then Stop 1)
disarm     State                                           SendNeutral (idle if the mission lands)
disarm     Ack ARM accepted                                Stop 0, or Stop 1 when a criterion failed
disarm     Ack ARM refused                      handover   the mission ends in the air: Log, SendCommand
                                                           AUTO_LOITER (never a forced disarm in the air);
                                                           else Stop 5
handover   State                                           SendNeutral
handover   Ack DO_SET_MODE accepted / refused              Stop 0 / Stop 5; Stop 1 either way when a
                                                           criterion failed (or the flight diverged)
streaming  FeedbackLost                                    Log; Stop 3, or (resume) Log waiting; Stop 1
                                                           when the flight had already failed
streaming  FeedbackBack                                    Log; in starting and mission ResumeLaws (the
                                                           next ModeSeen decides about OFFBOARD)
any        VehicleText                                     Log
=========  ===================================  =========  ==========================================

"streaming" is every phase from prearm on: the feedback watchdog runs once the
ODOMETRY interval is set.  Exit codes: :data:`EXIT_CODES`.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

from mavlink_defs import adrc_sitl as mavlink

from mavlink_defs.px4 import MainMode, mode_from_name

__all__ = [
    "EXIT_OK", "EXIT_FAILED", "EXIT_USAGE", "EXIT_FEEDBACK_LOST", "EXIT_TAKEN_OVER", "EXIT_REFUSED",
    "EXIT_INTERRUPTED", "EXIT_TERMINATED", "EXIT_CODES", "MULTICOPTER_TYPES", "TRIMMED_STREAMS", "PHASES",
    "STREAMING", "result_name", "ClientOptions", "PhaseConfig", "PhaseState", "start", "transition", "TRANSITIONS",
    # events
    "VehicleFound", "HoverParam", "Ack", "State", "ModeSeen", "VehicleText", "FeedbackLost", "FeedbackBack",
    "MissionEvent",
    # actions
    "UseVehicle", "ReadParam", "UseHover", "SetInterval", "SendCommand", "SendNeutral", "StartMission", "Fly",
    "ResumeLaws", "Log", "Stop",
]

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2
EXIT_FEEDBACK_LOST, EXIT_TAKEN_OVER, EXIT_REFUSED = 3, 4, 5
EXIT_INTERRUPTED, EXIT_TERMINATED = 130, 143
EXIT_CODES = {
    EXIT_OK: "mission completed", EXIT_FAILED: "mission failed", EXIT_USAGE: "bad input or no vehicle",
    EXIT_FEEDBACK_LOST: "feedback lost", EXIT_TAKEN_OVER: "vehicle taken over (mode change or disarm)",
    EXIT_REFUSED: "refused by the vehicle", EXIT_INTERRUPTED: "interrupted", EXIT_TERMINATED: "terminated",
}

# MAV_TYPE -> name, for the vehicles the position loop can fly.
MULTICOPTER_TYPES = {t: mavlink.enums["MAV_TYPE"][t].name.removeprefix("MAV_TYPE_").lower()
                     for t in (mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_TYPE_COAXIAL, mavlink.MAV_TYPE_HELICOPTER,
                               mavlink.MAV_TYPE_HEXAROTOR, mavlink.MAV_TYPE_OCTOROTOR, mavlink.MAV_TYPE_TRICOPTER)}

# Streams a PX4 onboard link sends by default that the position loop does not use.
TRIMMED_STREAMS = (
    mavlink.MAVLINK_MSG_ID_ATTITUDE, mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET, mavlink.MAVLINK_MSG_ID_ALTITUDE, mavlink.MAVLINK_MSG_ID_VFR_HUD,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS, mavlink.MAVLINK_MSG_ID_ESTIMATOR_STATUS,
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT, mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW,
    mavlink.MAVLINK_MSG_ID_RC_CHANNELS, mavlink.MAVLINK_MSG_ID_HIGHRES_IMU, mavlink.MAVLINK_MSG_ID_TIMESYNC,
)   # ADRC_ESO_STATE stays (10 Hz): the observers' estimates are the run's record of the disturbance

SET_MODE = mavlink.MAV_CMD_DO_SET_MODE
ARM_DISARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
SET_INTERVAL = mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
_CUSTOM_MODE = float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)

PHASES = ("heartbeat", "params", "interval", "prearm", "mode", "arm", "starting", "mission", "disarm", "handover")
STREAMING = PHASES[PHASES.index("prearm"):]     # the feedback stream is set: the watchdog runs

_RESULT_NAMES = {v: e.name.removeprefix("MAV_RESULT_") for v, e in mavlink.enums["MAV_RESULT"].items()
                 if not e.name.endswith("_ENUM_END")}


def result_name(result: int) -> str:
    """MAV_RESULT value -> its name without the prefix (ACCEPTED, DENIED, ...), or the number."""
    return _RESULT_NAMES.get(result, str(result))


# --------------------------------------------------------------------------- configuration and state

@dataclass(frozen=True)
class ClientOptions:
    """Timing and retry options of a flight: wall s for the client's timers, vehicle s for the phases'."""

    heartbeat_timeout: float = 10.0   # wall s to wait for the vehicle's first heartbeat
    feedback_timeout: float = 1.0     # wall s without a state message = feedback lost
    resume: bool = False              # wait for the feedback to come back instead of exiting
    resume_timeout: float = 30.0      # wall s to wait when resuming
    prearm_time: float = 0.5          # vehicle s of setpoints before asking for OFFBOARD
    command_timeout: float = 1.0      # wall s before a command is sent again
    command_retries: int = 5
    refusal_retry: float = 0.5        # vehicle s between retries of a refused mode change / arm
    refusals: int = 10                # refusals tolerated before giving up
    trim_streams: bool = True         # stop the vehicle's high-rate streams this client does not use
    status_period: float = 0.2        # wall s between status callbacks


@dataclass(frozen=True)
class PhaseConfig:
    """What the phases need to know of the mission, the controller and the link."""

    period: float                     # control period T, s (the ODOMETRY interval)
    controller: str = "adrc-gpc"      # for the log
    takes_off: bool = True            # the mission starts on the ground: idle thrust before it
    lands: bool = False               # the mission ends with a land: idle thrust after it
    loiter: bool = False              # hand over to AUTO_LOITER at the end (a mission that ends in the air)
    link: str = ""                    # the link, as the messages name it
    options: ClientOptions = ClientOptions()


@dataclass(frozen=True)
class PhaseState:
    """Where the offboard sequence is (``phase``) and what it remembers between events."""

    config: PhaseConfig
    phase: str = "heartbeat"
    awaiting: frozenset = frozenset()       # commands whose COMMAND_ACK is awaited
    refusals: int = 0
    retry_at_usec: int | None = None        # vehicle time of the next retry of a refused command
    prearm_t0_usec: int | None = None       # vehicle time of the first setpoint streamed
    t_usec: int = 0                         # vehicle time of the last state before the mission
    offboard_seen: bool = False             # OFFBOARD and armed seen in this stretch of the mission
    resumed: bool = False                   # the feedback came back after a gap
    lost: bool = False                      # the feedback is lost
    last_text: str = ""                     # the vehicle's last STATUSTEXT
    failure: str = ""                       # the acceptance criterion the mission missed, if any
    stale_ok: int = 0                       # heartbeats after the arm ACK that may still show the old state
    handover: str = "AUTO_LOITER"           # the mode the vehicle is handed over to at the end


def start(config: PhaseConfig) -> PhaseState:
    """The state before the vehicle's first heartbeat."""
    return PhaseState(config)


# --------------------------------------------------------------------------- events

@dataclass(frozen=True, slots=True)
class VehicleFound:
    """The first heartbeat of an autopilot on the link."""
    system: int
    component: int
    mav_type: int
    autopilot: int


@dataclass(frozen=True, slots=True)
class HoverParam:
    """PARAM_VALUE MPC_THR_HOVER from the vehicle."""
    value: float


@dataclass(frozen=True, slots=True)
class Ack:
    """COMMAND_ACK from the vehicle."""
    command: int
    result: int


@dataclass(frozen=True, slots=True)
class State:
    """A state message (ODOMETRY) with its vehicle time."""
    time_usec: int


@dataclass(frozen=True, slots=True)
class ModeSeen:
    """The vehicle's mode and armed state in one of its heartbeats."""
    main_mode: int
    armed: bool
    mode: str = ""


@dataclass(frozen=True, slots=True)
class VehicleText:
    """A STATUSTEXT from the vehicle."""
    text: str


@dataclass(frozen=True, slots=True)
class FeedbackLost:
    """No state message for ``gap`` wall s (``mission_time``: the last state's, if the mission started)."""
    gap: float
    mission_time: float | None = None


@dataclass(frozen=True, slots=True)
class FeedbackBack:
    """A state message after a loss of ``after`` wall s."""
    after: float


@dataclass(frozen=True, slots=True)
class MissionEvent:
    """The control step ended the mission: ``landed``, ``complete``, ``land_timeout`` or ``diverged``;
    ``failure`` names the first acceptance criterion the flight missed ("" if none)."""
    kind: str
    mission_time: float
    failure: str = ""


# --------------------------------------------------------------------------- actions

@dataclass(frozen=True, slots=True)
class UseVehicle:
    """Talk to this autopilot from now on."""
    system: int
    component: int
    type_name: str


@dataclass(frozen=True, slots=True)
class ReadParam:
    """Read a parameter (PARAM_REQUEST_READ), sent again until it is answered."""
    name: str


@dataclass(frozen=True, slots=True)
class UseHover:
    """Build the control step for this MPC_THR_HOVER and open the records."""
    value: float


@dataclass(frozen=True, slots=True)
class SetInterval:
    """MAV_CMD_SET_MESSAGE_INTERVAL (-1: stop the stream); ``await_ack``: sent again until answered."""
    message_id: int
    interval_us: float
    await_ack: bool


@dataclass(frozen=True, slots=True)
class SendCommand:
    """COMMAND_LONG, sent again until answered; ``note`` names it in messages."""
    command: int
    params: tuple
    note: str = ""


@dataclass(frozen=True, slots=True)
class SendNeutral:
    """Answer the state with a level setpoint at the measured yaw: hover thrust, or idle thrust."""
    idle: bool


@dataclass(frozen=True, slots=True)
class StartMission:
    """Mission time 0 and the laws at rest at this state."""


@dataclass(frozen=True, slots=True)
class Fly:
    """Answer the state with the control step's setpoint (it may end the mission: MissionEvent)."""


@dataclass(frozen=True, slots=True)
class ResumeLaws:
    """Restart the laws at rest at this state (mission time keeps running)."""


@dataclass(frozen=True, slots=True)
class Log:
    text: str


@dataclass(frozen=True, slots=True)
class Stop:
    """End the flight with this exit code (always the last action)."""
    code: int
    reason: str


_FLY = (Fly(),)
_NONE = ()


# --------------------------------------------------------------------------- helpers

def _command(s: PhaseState, command: int, *params: float, note: str = "") -> tuple[PhaseState, SendCommand]:
    return replace(s, awaiting=s.awaiting | {command}), SendCommand(command, tuple(params), note)


def _mode_command(s: PhaseState, name: str) -> tuple[PhaseState, SendCommand]:
    main, sub = mode_from_name(name)
    return _command(s, SET_MODE, _CUSTOM_MODE, float(main), float(sub), note=f" ({name})")


def _arm(s: PhaseState) -> tuple[PhaseState, SendCommand]:
    return _command(s, ARM_DISARM, 1.0, note=" (arm)")


def _refused(s: PhaseState, what: str, result: int) -> tuple[PhaseState, tuple]:
    s = replace(s, refusals=s.refusals + 1)
    if s.refusals > s.config.options.refusals:
        reason = f"vehicle refused {what}: {result_name(result)}" + (f" ({s.last_text})" if s.last_text else "")
        return s, (Stop(EXIT_REFUSED, reason),)
    return replace(s, retry_at_usec=s.t_usec + int(s.config.options.refusal_retry * 1e6)), _NONE


# --------------------------------------------------------------------------- handlers

def _vehicle_found(s: PhaseState, ev: VehicleFound):
    name = MULTICOPTER_TYPES.get(ev.mav_type)
    if name is None:
        return s, (Stop(EXIT_USAGE, f"vehicle on {s.config.link or 'the link'} is MAV_TYPE {ev.mav_type}, not a "
                                    f"multicopter (allowed: {', '.join(map(str, MULTICOPTER_TYPES))})"),)
    return replace(s, phase="params"), (UseVehicle(ev.system, ev.component, name),
                                        Log(f"vehicle: system {ev.system}, {name}, autopilot {ev.autopilot}"),
                                        ReadParam("MPC_THR_HOVER"))


def _hover_param(s: PhaseState, ev: HoverParam):
    v, cfg = ev.value, s.config
    if not 0 < v <= 1:          # NaN too
        return s, (Stop(EXIT_FAILED, f"vehicle reports MPC_THR_HOVER = {v!r}; expected a value in (0, 1]"),)
    # The feedback stream first, alone: its ACK is the only SET_MESSAGE_INTERVAL ACK awaited, so no other
    # request's ACK can be taken for it.  The other streams are trimmed once it is set.
    s = replace(s, phase="interval", awaiting=s.awaiting | {SET_INTERVAL})
    return s, (UseHover(v), Log(f"MPC_THR_HOVER = {v:g}; control period {cfg.period * 1e3:g} ms ({cfg.controller})"),
               SetInterval(mavlink.MAVLINK_MSG_ID_ODOMETRY, cfg.period * 1e6, await_ack=True))


def _interval_answer(s: PhaseState, ev: Ack):
    if ev.result != mavlink.MAV_RESULT_ACCEPTED:
        return s, (Stop(EXIT_REFUSED, f"vehicle refused MAV_CMD_SET_MESSAGE_INTERVAL ODOMETRY: "
                                      f"{result_name(ev.result)}"),)
    trims = _NONE
    if s.config.options.trim_streams:
        trims = tuple(SetInterval(m, -1, await_ack=False) for m in TRIMMED_STREAMS)
    return replace(s, phase="prearm", prearm_t0_usec=None), trims


def _prearm_state(s: PhaseState, ev: State):
    acts = (SendNeutral(s.config.takes_off),)
    if s.prearm_t0_usec is None:
        return replace(s, t_usec=ev.time_usec, prearm_t0_usec=ev.time_usec), acts
    s = replace(s, t_usec=ev.time_usec)
    if ev.time_usec - s.prearm_t0_usec < s.config.options.prearm_time * 1e6:
        return s, acts
    s, cmd = _mode_command(replace(s, phase="mode"), "OFFBOARD")
    return s, acts + (Log("streaming setpoints; asking for OFFBOARD"), cmd)


def _answer_wait_state(s: PhaseState, ev: State):
    """mode / arm: keep streaming; ask again once the retry time of a refusal is reached."""
    s = replace(s, t_usec=ev.time_usec)
    acts = (SendNeutral(s.config.takes_off),)
    if s.retry_at_usec is not None and ev.time_usec >= s.retry_at_usec:
        s, cmd = _retry(s)
        acts += (cmd,)
    return s, acts


def _retry(s: PhaseState) -> tuple[PhaseState, SendCommand]:
    """Ask again for the command the vehicle refused (OFFBOARD or arm)."""
    s = replace(s, retry_at_usec=None)
    return _mode_command(s, "OFFBOARD") if s.phase == "mode" else _arm(s)


def _offboard_answer(s: PhaseState, ev: Ack):
    if ev.result != mavlink.MAV_RESULT_ACCEPTED:
        return _refused(s, "OFFBOARD", ev.result)
    s, cmd = _arm(replace(s, phase="arm"))
    return s, (Log("OFFBOARD accepted; arming"), cmd)


def _arm_answer(s: PhaseState, ev: Ack):
    if ev.result != mavlink.MAV_RESULT_ACCEPTED:
        return _refused(s, "arming", ev.result)
    # Both ACKs say the vehicle is in OFFBOARD and armed now, so a heartbeat saying otherwise is a take-over;
    # but PX4 may send one heartbeat with its old state after the ACK (the ACK is published first).
    return replace(s, phase="starting", offboard_seen=True, stale_ok=1), (Log("armed; mission starts"),)


def _note_offboard(s: PhaseState, ev: ModeSeen):
    if ev.main_mode == MainMode.OFFBOARD and ev.armed and not s.offboard_seen:
        return replace(s, offboard_seen=True), _NONE
    return s, _NONE


def _mission_start(s: PhaseState, ev: State):
    return replace(s, phase="mission"), (StartMission(), Fly())


def _fly(s: PhaseState, ev: State):
    return s, _FLY


def _watch_mode(s: PhaseState, ev: ModeSeen):
    """In the mission: the vehicle leaving OFFBOARD or disarming is a take-over (after a gap, a failsafe)."""
    acts = _NONE
    offboard = ev.main_mode == MainMode.OFFBOARD
    if not s.lost and s.resumed and not s.offboard_seen:
        # Back from a gap: the setpoints streaming again are the offboard signal; ask for OFFBOARD if the
        # vehicle's failsafe has left it.
        if not ev.armed:
            return s, (Stop(EXIT_FEEDBACK_LOST, "feedback came back but the vehicle had disarmed"),)
        if not offboard and SET_MODE not in s.awaiting:
            s, cmd = _mode_command(s, "OFFBOARD")
            acts = (Log(f"vehicle is in {ev.mode}; asking for OFFBOARD again"), cmd)
    if s.offboard_seen:
        if s.lost:
            return s, acts    # the vehicle's failsafe acts while the feedback is away; decided when it is back
        if s.stale_ok:
            if not (offboard and ev.armed):
                return replace(s, stale_ok=s.stale_ok - 1), acts   # sent before the vehicle's new state
            s = replace(s, stale_ok=0)                             # confirmed: from now on, no grace
        if not offboard:
            return s, acts + (Stop(EXIT_TAKEN_OVER, f"vehicle left OFFBOARD on its own (now {ev.mode}): another "
                                                    "client or a failsafe took over; companion stopped"),)
        if not ev.armed:
            return s, acts + (Stop(EXIT_TAKEN_OVER, "vehicle disarmed on its own during the mission; "
                                                    "companion stopped"),)
    s, more = _note_offboard(s, ev)
    return s, acts + more


def _offboard_again(s: PhaseState, ev: Ack):
    if ev.result == mavlink.MAV_RESULT_ACCEPTED:
        return s, (Log("OFFBOARD accepted again; mission resumes"),)
    return s, (Stop(EXIT_FEEDBACK_LOST, f"feedback came back but OFFBOARD was refused: {result_name(ev.result)}"),)


def _mission_end(s: PhaseState, ev: MissionEvent):
    if ev.kind == "land_timeout":
        # Leave the vehicle landing on its own (PX4's AUTO_LAND), not in OFFBOARD without setpoints.
        s, cmd = _mode_command(replace(s, phase="handover", handover="AUTO_LAND",
                                       failure="land: the vehicle did not reach the ground in time"), "AUTO_LAND")
        return s, (Log("land: the vehicle did not reach the ground in time; handing over to AUTO_LAND"), cmd)
    s = replace(s, failure=ev.failure)
    if ev.kind == "diverged":
        # Stop flying the mission and put the vehicle in PX4's position hold; the flight has failed.
        s, cmd = _mode_command(replace(s, phase="handover"), "AUTO_LOITER")
        return s, (Log(f"diverged at t = {ev.mission_time:.2f} s ({ev.failure}); handing over to AUTO_LOITER"),
                   cmd)
    if ev.kind == "landed":
        log = Log(f"landed at t = {ev.mission_time:.2f} s; disarming")
    else:
        log = Log(f"mission complete at t = {ev.mission_time:.2f} s")
    if ev.failure:
        log = Log(f"{log.text}; acceptance failed: {ev.failure}")
    # From here on, mode and armed changes are ours: no ModeSeen row after the mission.
    if ev.kind == "complete" and s.config.loiter:
        s, cmd = _mode_command(replace(s, phase="handover"), "AUTO_LOITER")
    else:
        s, cmd = _command(replace(s, phase="disarm"), ARM_DISARM, 0.0, note=" (disarm)")
    return s, (log, cmd)


def _flown(s: PhaseState, done: str) -> Stop:
    """The end of a mission the vehicle flew to the end: completed, or failed by its acceptance criteria."""
    if s.failure:
        return Stop(EXIT_FAILED, f"mission failed: {s.failure}" + (f" ({done})" if done else ""))
    return Stop(EXIT_OK, "mission completed" + (f"; {done}" if done else ""))


def _disarm_state(s: PhaseState, ev: State):
    return s, (SendNeutral(s.config.lands),)


def _disarm_answer(s: PhaseState, ev: Ack):
    if ev.result == mavlink.MAV_RESULT_ACCEPTED:
        return s, (_flown(s, ""),)
    rname = result_name(ev.result)
    if not s.config.lands:
        # The mission ends in the air and the vehicle will not disarm there (PX4 refuses while not landed):
        # never force it (the vehicle would fall); hand it over to PX4's position hold instead.
        s, cmd = _mode_command(replace(s, phase="handover", handover="AUTO_LOITER"), "AUTO_LOITER")
        return s, (Log(f"disarm {rname} in the air; handing over to AUTO_LOITER"), cmd)
    return s, (Stop(EXIT_REFUSED, f"vehicle refused to disarm: {rname}"),)


def _handover_state(s: PhaseState, ev: State):
    return s, (SendNeutral(False),)


def _handover_answer(s: PhaseState, ev: Ack):
    if ev.result == mavlink.MAV_RESULT_ACCEPTED:
        return s, (_flown(s, f"vehicle handed over to {s.handover}"),)
    refused = f"vehicle refused {s.handover} at the end of the mission: {result_name(ev.result)}"
    return s, (Stop(EXIT_FAILED, f"mission failed: {s.failure} ({refused})") if s.failure
               else Stop(EXIT_REFUSED, refused),)


def _feedback_lost(s: PhaseState, ev: FeedbackLost):
    if s.lost:
        return s, _NONE
    if s.failure:
        # The flight had already failed (a criterion, a divergence): that is its outcome.
        return replace(s, lost=True), (Stop(EXIT_FAILED, f"mission failed: {s.failure} (then feedback lost)"),)
    opts = s.config.options
    t = f" (mission time {ev.mission_time:.2f} s)" if ev.mission_time is not None else ""
    log = Log(f"feedback lost: no state message for {ev.gap:.2f} s{t}; "
              "stopped sending setpoints (the vehicle's failsafe takes over)")
    if not opts.resume:
        return replace(s, lost=True), (log, Stop(EXIT_FEEDBACK_LOST,
                                                 f"feedback lost for more than {opts.feedback_timeout:g} s"))
    return replace(s, lost=True), (log, Log(f"waiting up to {opts.resume_timeout:g} s for the feedback to come back"))


def _feedback_back(s: PhaseState, ev: FeedbackBack):
    if not s.lost:
        return s, _NONE
    return replace(s, lost=False), (Log(f"feedback back after {ev.after:.2f} s"),)


def _feedback_back_in_mission(s: PhaseState, ev: FeedbackBack):
    """The laws restart at the state that came back; the next heartbeat decides about OFFBOARD."""
    if not s.lost:
        return s, _NONE
    s, acts = _feedback_back(s, ev)
    return replace(s, offboard_seen=False, resumed=True), acts + (ResumeLaws(),)


def _vehicle_text(s: PhaseState, ev: VehicleText):
    return replace(s, last_text=ev.text), (Log(f"vehicle: {ev.text}"),)


# --------------------------------------------------------------------------- the table

_AROUND_MISSION = tuple(p for p in STREAMING if p != "mission")

# (phase or phases, event type or (Ack, command), handler(state, event) -> (state, actions))
_ROWS = (
    ("heartbeat", VehicleFound, _vehicle_found),
    ("params", HoverParam, _hover_param),
    ("interval", (Ack, SET_INTERVAL), _interval_answer),
    ("prearm", State, _prearm_state),
    (("mode", "arm"), State, _answer_wait_state),
    ("mode", (Ack, SET_MODE), _offboard_answer),
    ("arm", (Ack, ARM_DISARM), _arm_answer),
    ("starting", ModeSeen, _watch_mode),
    ("starting", State, _mission_start),
    ("mission", State, _fly),
    ("mission", ModeSeen, _watch_mode),
    ("mission", (Ack, SET_MODE), _offboard_again),
    ("mission", MissionEvent, _mission_end),
    ("disarm", State, _disarm_state),
    ("disarm", (Ack, ARM_DISARM), _disarm_answer),
    ("handover", State, _handover_state),
    ("handover", (Ack, SET_MODE), _handover_answer),
    (STREAMING, FeedbackLost, _feedback_lost),
    (tuple(p for p in _AROUND_MISSION if p != "starting"), FeedbackBack, _feedback_back),
    (("starting", "mission"), FeedbackBack, _feedback_back_in_mission),
    (PHASES, VehicleText, _vehicle_text),
)


def _table(rows) -> dict:
    table = {}
    for phases, event, handler in rows:
        for phase in (phases,) if isinstance(phases, str) else phases:
            key = (phase, event)
            assert phase in PHASES and key not in table, key
            table[key] = handler
    return table


TRANSITIONS = _table(_ROWS)


def transition(s: PhaseState, ev) -> tuple[PhaseState, tuple]:
    """The phase state after ``ev`` and the actions to carry out, in order (a Stop is always last)."""
    kind = type(ev)
    if kind is Ack:
        if ev.command not in s.awaiting or ev.result == mavlink.MAV_RESULT_IN_PROGRESS:
            return s, _NONE
        s = replace(s, awaiting=s.awaiting - {ev.command})
        kind = (Ack, ev.command)
    handler = TRANSITIONS.get((s.phase, kind))
    return handler(s, ev) if handler is not None else (s, _NONE)
