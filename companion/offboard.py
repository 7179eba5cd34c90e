"""The offboard companion: the paper's position loop flown over MAVLink against a PX4-like vehicle.

Two layers, kept apart:

* :class:`ControlStep` is pure (no sockets, no clocks): for each state message
  (ODOMETRY, NED/FRD) it decodes the paper-frame state (DESIGN.md section 5),
  evaluates the mission reference, runs the position loop (virtual inputs and
  their inversion, eq. (3)-(6), with ADRC-GPC eq. (12)+(28), ADRC eq. (9)-(12)
  or PID per channel) under the mission's saturation (the ESOs see the input
  actually applied, DESIGN.md section 6), and returns the attitude setpoint as
  an NED quaternion and normalized thrust U1 * MPC_THR_HOVER / g, stamped with
  the state's time (lockstep: the vehicle integrates only once it has the
  setpoint for its state).  It also keeps the flight record (reference,
  state, commands) and the IAE of eq. (49).

* :class:`OffboardClient` is the I/O: one event loop over a MAVLink 2 UDP
  link that waits for the vehicle's heartbeat, reads MPC_THR_HOVER through the
  parameter protocol, sets the ODOMETRY interval to the control period with
  MAV_CMD_SET_MESSAGE_INTERVAL, streams setpoints before asking for OFFBOARD
  (PX4 v1.14+ rules), arms, flies the mission, lands or finishes, disarms.  It
  answers exactly one setpoint per state and never paces itself: the vehicle
  is the clock.  It stops streaming when the feedback stops (the vehicle's
  offboard-loss failsafe then takes over) and stops when the vehicle leaves
  OFFBOARD or disarms on its own (a ground station took over).

Exit codes of a flight (:data:`EXIT_CODES`): 0 completed, 1 failed, 2 bad input
or no vehicle, 3 feedback lost, 4 taken over (mode change or disarm by someone
else), 5 refused by the vehicle, 130/143 interrupted / terminated.
"""
from __future__ import annotations

import gc
import math
import select
import struct
import sys
import time
from array import array
from dataclasses import dataclass, replace

from companion.control.cascade import GRAVITY, PositionController, ThrustLimits
from companion.control.params import ControllerParams
from companion.experiment import AXES, iae
from companion.mission import Land, Mission, Pose, Timeline, mission_experiment, segment_type
from mavlink_defs.frames import (ned_quaternion_to_paper_euler, ned_to_paper, nearest_euler,
                                 paper_euler_to_ned_quaternion, quaternion_norm, quaternion_rotate,
                                 thrust_to_normalized)
from mavlink_defs.px4 import MainMode, decode_custom_mode, mode_from_name, mode_name

__all__ = [
    "EXIT_OK", "EXIT_FAILED", "EXIT_USAGE", "EXIT_FEEDBACK_LOST", "EXIT_TAKEN_OVER", "EXIT_REFUSED",
    "EXIT_INTERRUPTED", "EXIT_TERMINATED", "EXIT_CODES", "VehicleState", "Setpoint", "StepResult",
    "ControlStep", "decode_odometry", "attitude_setpoint", "flight_metrics", "error_metrics", "ROW_NAMES",
    "ClientOptions", "FlightResult", "OffboardClient", "TlogWriter", "resolve_controller_params",
    "COMPANION_SYSID", "COMPANION_COMPID", "TYPE_MASK_ATTITUDE",
]

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2
EXIT_FEEDBACK_LOST, EXIT_TAKEN_OVER, EXIT_REFUSED = 3, 4, 5
EXIT_INTERRUPTED, EXIT_TERMINATED = 130, 143
EXIT_CODES = {
    EXIT_OK: "mission completed", EXIT_FAILED: "mission failed", EXIT_USAGE: "bad input or no vehicle",
    EXIT_FEEDBACK_LOST: "feedback lost", EXIT_TAKEN_OVER: "vehicle taken over (mode change or disarm)",
    EXIT_REFUSED: "refused by the vehicle", EXIT_INTERRUPTED: "interrupted", EXIT_TERMINATED: "terminated",
}

COMPANION_SYSID = 245           # an offboard script's own system id (not the vehicle's)
COMPANION_COMPID = 191          # MAV_COMP_ID_ONBOARD_COMPUTER
TYPE_MASK_ATTITUDE = 7          # all body rates ignored: PX4 flies q + thrust (DESIGN.md section 9)
MULTICOPTER_TYPES = {2: "quadrotor", 3: "coaxial", 4: "helicopter", 13: "hexarotor", 14: "octorotor",
                     15: "tricopter"}
MAV_RESULT = {0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED",
              5: "IN_PROGRESS", 6: "CANCELLED"}

ROW_NAMES = ("t", "time_usec", "segment", "ref_x", "ref_y", "ref_z", "ref_psi", "x", "y", "z", "phi", "theta",
             "psi", "vx", "vy", "vz", "U1", "phi_d", "theta_d", "psi_d", "thrust", "saturated")
_ROW_FORMAT = ",".join("%d" if n in ("time_usec", "segment", "saturated") else "%.9g" for n in ROW_NAMES) + "\n"


# --------------------------------------------------------------------------- pure part

@dataclass(frozen=True)
class VehicleState:
    """One state message in the paper frame (x North, y West, z Up; ZYX Euler angles)."""

    time_usec: int
    x: float
    y: float
    z: float
    phi: float
    theta: float
    psi: float
    vx: float = 0.0
    vy: float = 0.0
    vz: float = 0.0


def decode_odometry(msg) -> VehicleState:
    """ODOMETRY (pose in MAV_FRAME_LOCAL_NED, velocity in the body FRD frame) -> paper-frame state."""
    q = tuple(msg.q)
    n = quaternion_norm(q)
    if not (n > 0 and math.isfinite(n)):
        raise ValueError(f"ODOMETRY quaternion {q} has no direction")
    q = tuple(c / n for c in q)
    phi, theta, psi = ned_quaternion_to_paper_euler(q)
    x, y, z = ned_to_paper((msg.x, msg.y, msg.z))
    child = getattr(msg, "child_frame_id", 0)
    v = (msg.vx, msg.vy, msg.vz)
    if child in (8, 12):          # MAV_FRAME_BODY_NED / BODY_FRD: rotate into NED
        v = quaternion_rotate(q, v)
    vx, vy, vz = ned_to_paper(v)
    return VehicleState(int(msg.time_usec), float(x), float(y), float(z), phi, theta, psi, vx, vy, vz)


def attitude_setpoint(phi: float, theta: float, psi: float, U1: float, hover_thrust: float, g: float = GRAVITY):
    """Paper-frame desired attitude and thrust U1 (m/s^2) -> (NED quaternion, normalized thrust)."""
    return paper_euler_to_ned_quaternion(phi, theta, psi), thrust_to_normalized(U1, hover_thrust, g)


@dataclass(frozen=True)
class Setpoint:
    """A SET_ATTITUDE_TARGET's content: stamp (ms, the state's), NED quaternion, normalized thrust."""

    time_boot_ms: int
    q: tuple
    thrust: float


@dataclass(frozen=True)
class StepResult:
    setpoint: Setpoint
    event: str | None = None       # None, "landed", "complete", "land_timeout"
    segment: int = 0
    error: float = 0.0             # position error norm |r - p| at this state, m


def resolve_controller_params(mission: Mission, params: ControllerParams | None = None,
                              controller: str | None = None) -> ControllerParams:
    """Controller parameters: the given file, else the mission's, else its experiment's, else the paper's."""
    if params is None:
        params = mission.control
    if params is None:
        exp = mission_experiment(mission)
        params = exp.control if exp is not None else ControllerParams()
    kind = controller or mission.controller
    return replace(params, position=replace(params.position, controller=kind))


class ControlStep:
    """Per-state control step of the companion (pure): position loop, frames, stamps, flight record."""

    LANDED_Z = 0.05        # m above the ground the vehicle must be within to count as landed
    LANDED_VZ = 0.1        # m/s
    LANDED_HOLD = 0.5      # s both must hold

    def __init__(self, mission: Mission, params: ControllerParams, hover_thrust: float, experiment=None,
                 gravity: float | None = None, keep_rows: bool = False):
        if not (0 < hover_thrust <= 1 and math.isfinite(hover_thrust)):
            raise ValueError(f"MPC_THR_HOVER {hover_thrust!r} out of range; allowed (0, 1]")
        self.mission = mission
        self.params = params
        self.experiment = experiment if experiment is not None else mission_experiment(mission)
        self.hover = float(hover_thrust)
        if gravity is None:
            gravity = self.experiment.vehicle.g if self.experiment is not None else GRAVITY
        self.g = float(gravity)
        self.T = params.T
        lim = mission.limits
        scale = self.g / self.hover                     # U1 (m/s^2) per unit of normalized thrust
        if lim is None:
            self.limits = ThrustLimits()
            self.wire_range = (-1.0, 1.0)
        else:
            self.limits = ThrustLimits(u1_min=lim.thrust[0] * scale, u1_max=lim.thrust[1] * scale,
                                       tilt_max=lim.tilt_max)
            self.wire_range = tuple(lim.thrust)
        inversion = mission.inversion or (self.experiment.inversion if self.experiment is not None else "exact")
        exact = inversion == "exact"
        self.position = PositionController(params.position, self.T, limits=self.limits, exact_inversion=exact,
                                           gravity=self.g)
        self.timeline: Timeline | None = None
        self.t0_usec: int | None = None
        self.keep_rows = keep_rows
        self.rows: list[tuple] = []          # every row, when keep_rows
        self.last_row: tuple | None = None
        self._abs_sum = [0.0, 0.0, 0.0, 0.0]
        self._peak = [0.0, 0.0, 0.0, 0.0]
        self.samples = 0
        self.clamped = 0
        self.saturated_steps = 0
        self._euler_prev: tuple | None = None
        self._landed_since: float | None = None
        self.complete = False

    # -- helpers -----------------------------------------------------------------------------
    def _continuous(self, state: VehicleState) -> tuple[float, float, float]:
        """ZYX Euler angles continuous in time.

        A quaternion gives a rotation, not an Euler triplet: (phi, theta, psi) and
        (phi + pi, pi - theta, psi + pi) are the same attitude, and each angle is known
        modulo 2 pi.  The angles eq. (1) integrates are continuous, and |theta| may pass
        pi/2 in an aggressive transient, so of the equivalent triplets the one nearest the
        previous sample is taken (the loop uses psi; phi and theta go to the record).
        """
        phi, theta, psi = state.phi, state.theta, state.psi
        if self._euler_prev is not None:
            phi, theta, psi = nearest_euler((phi, theta, psi), self._euler_prev)
        self._euler_prev = (phi, theta, psi)
        return phi, theta, psi

    def _setpoint(self, stamp_usec: int, phi: float, theta: float, psi: float, U1: float) -> tuple[Setpoint, float]:
        q, thrust = attitude_setpoint(phi, theta, psi, U1, self.hover, self.g)
        lo, hi = self.wire_range
        if thrust < lo or thrust > hi:
            if thrust < lo - 1e-9 or thrust > hi + 1e-9:
                self.clamped += 1
            thrust = min(max(thrust, lo), hi)
        return Setpoint(stamp_usec // 1000, q, thrust), thrust

    @property
    def started(self) -> bool:
        return self.timeline is not None

    def mission_time(self, state: VehicleState) -> float:
        return (state.time_usec - self.t0_usec) * 1e-6

    # -- the three kinds of setpoint -----------------------------------------------------------
    def neutral(self, state: VehicleState, idle: bool = False) -> Setpoint:
        """Level attitude at the measured yaw; hover thrust (U1 = g), or the lowest thrust allowed when idle."""
        U1 = self.g
        if idle:
            U1 = max(self.wire_range[0], 0.0) * self.g / self.hover
        sp, _ = self._setpoint(state.time_usec, 0.0, 0.0, state.psi, U1)
        return sp

    def start(self, state: VehicleState) -> None:
        """Begin the mission at this state: the laws start at rest here and mission time 0 is its stamp."""
        _, _, psi = self._continuous(state)
        self.position.reset(state.x, state.y, state.z)
        self.timeline = Timeline(self.mission, Pose(state.x, state.y, state.z, psi), self.experiment)
        self.t0_usec = state.time_usec
        self._landed_since = None

    def resume(self, state: VehicleState) -> None:
        """Restart the laws at rest at this state after a gap in feedback (mission time keeps running)."""
        self._continuous(state)
        self.position.reset(state.x, state.y, state.z)

    def step(self, state: VehicleState, landed: bool | None = None) -> StepResult:
        """One control period at this state; ``landed`` is the vehicle's own landed state if known."""
        tl = self.timeline
        tau = self.mission_time(state)
        phi, theta, psi = self._continuous(state)
        i = tl.index_at(tau)
        if i < len(tl.segments) and isinstance(tl.segments[i], Land):
            if self._is_landed(state, tau, landed):
                tl.finish_segment(i, tau)
                i = tl.index_at(tau)
                if i >= len(tl.segments):
                    self.complete = True
                    return StepResult(self.neutral(state, idle=True), "landed", i)
            elif tl.open_overrun(i, tau):
                return StepResult(self.neutral(state, idle=True), "land_timeout", i)
        if i >= len(tl.segments):
            self.complete = True
            return StepResult(self.neutral(state, idle=self.mission.lands), "complete", i)
        _, (rx, ry, rz, rpsi) = tl.at(tau)
        U1, phi_d, theta_d = self.position.step((rx, ry, rz), (state.x, state.y, state.z, psi))
        sat = self.position.saturated
        if sat:
            self.saturated_steps += 1
        sp, thrust = self._setpoint(state.time_usec, phi_d, theta_d, rpsi, U1)
        row = (tau, state.time_usec, i, rx, ry, rz, rpsi, state.x, state.y, state.z, phi, theta, psi,
               state.vx, state.vy, state.vz, U1, phi_d, theta_d, rpsi, thrust, 1 if sat else 0)
        self.last_row = row
        if self.keep_rows:
            self.rows.append(row)
        self.samples += 1
        acc, peak = self._abs_sum, self._peak
        for k, e in enumerate((abs(rx - state.x), abs(ry - state.y), abs(rz - state.z), abs(rpsi - psi))):
            acc[k] += e
            if e > peak[k]:
                peak[k] = e
        err = math.sqrt((rx - state.x) ** 2 + (ry - state.y) ** 2 + (rz - state.z) ** 2)
        return StepResult(sp, None, i, err)

    def metrics(self) -> dict:
        """IAE per axis (eq. (49), rectangle rule as the in-process runner), peak |error|, time flown."""
        if not self.samples:
            return flight_metrics([], self.T)
        return {"iae": {a: v * self.T for a, v in zip(AXES, self._abs_sum)},
                "peak_error": dict(zip(AXES, self._peak)), "duration": self.samples * self.T,
                "samples": self.samples}

    def _is_landed(self, state: VehicleState, tau: float, landed: bool | None) -> bool:
        ground = self.timeline.ctx.ground_z
        seg_i = self.timeline.index_at(tau)
        # Only after the reference has reached the ground: a landing gear touching early does not count.
        seg = self.timeline.segments[seg_i]
        start = self.timeline.starts[seg_i]
        if start.z - seg.speed * (tau - self.timeline.t0[seg_i]) > ground:
            self._landed_since = None
            return False
        near = state.z - ground < self.LANDED_Z and abs(state.vz) < self.LANDED_VZ
        if landed is True or near:
            if self._landed_since is None:
                self._landed_since = tau
            return tau - self._landed_since >= self.LANDED_HOLD
        self._landed_since = None
        return False

    def segment_name(self, i: int) -> str:
        segs = self.mission.segments
        if i >= len(segs):
            return "done"
        return f"{i + 1}/{len(segs)} {segment_type(segs[i])}"


def flight_metrics(rows, T: float) -> dict:
    """IAE per axis (eq. (49), rectangle rule, as the in-process runner), peak |error|, time flown."""
    import numpy as np
    if not rows:
        nan = math.nan
        return {"iae": {a: nan for a in AXES}, "peak_error": {a: nan for a in AXES}, "duration": 0.0, "samples": 0}
    arr = np.asarray(rows, dtype=float)
    return dict(error_metrics(arr[:, [3, 4, 5, 6]], arr[:, [7, 8, 9, 12]], T),
                duration=float(len(rows) * T), samples=int(len(rows)))


def error_metrics(ref, out, T: float) -> dict:
    """IAE (eq. (49), as the in-process runner) and peak |r - y| per axis of (n, 4) reference and output arrays."""
    import numpy as np
    err = np.abs(np.asarray(ref) - np.asarray(out))
    return {"iae": iae(T, ref, out), "peak_error": {a: float(err[:, i].max()) for i, a in enumerate(AXES)}}


# --------------------------------------------------------------------------- I/O part

class TlogWriter:
    """A MAVLink telemetry log as pymavlink writes it: 8-byte big-endian wall time (us), then the frame."""

    def __init__(self, path):
        self.path = str(path)
        self.f = open(self.path, "wb", buffering=1 << 16)

    def write(self, msg) -> None:
        if self.f is None:
            return
        buf = msg.get_msgbuf()
        if buf:
            self.f.write(struct.pack(">Q", int(time.time() * 1e6)) + bytes(buf))

    def flush(self) -> None:
        if self.f is not None:
            self.f.flush()

    def close(self) -> None:
        if self.f is not None:
            self.f.close()
            self.f = None


@dataclass(frozen=True)
class ClientOptions:
    heartbeat_timeout: float = 10.0   # wall s to wait for the vehicle's first heartbeat
    feedback_timeout: float = 1.0     # wall s without a state message = feedback lost
    resume: bool = False              # wait for the feedback to come back instead of exiting
    resume_timeout: float = 30.0      # wall s to wait when resuming
    prearm_time: float = 0.5          # vehicle s of setpoints before asking for OFFBOARD
    command_timeout: float = 1.0      # wall s before a command is sent again
    command_retries: int = 5
    refusal_retry: float = 0.5        # vehicle s between retries of a refused mode change / arm
    refusals: int = 10
    trim_streams: bool = True         # stop the vehicle's high-rate streams this client does not use
    status_period: float = 0.2        # wall s between status callbacks


@dataclass
class FlightResult:
    exit_code: int
    reason: str
    completed: bool
    mission: str
    controller: str
    metrics: dict
    time_in_offboard: float
    info: dict

    def to_json(self) -> dict:
        d = {"mission": self.mission, "completed": self.completed, "exit_code": self.exit_code,
             "reason": self.reason, "controller": self.controller}
        d.update(self.metrics)
        d["time_in_offboard"] = self.time_in_offboard
        d.update(self.info)
        return d


class _Stop(Exception):
    def __init__(self, code: int, reason: str):
        super().__init__(reason)
        self.code = code
        self.reason = reason


# Streams a PX4 onboard link sends by default that the position loop does not use.
_TRIM = (30, 31, 32, 33, 83, 141, 74, 147, 230, 24, 36, 65, 105, 111, 54000)
_MSG_ODOMETRY, _MSG_EXT_SYS_STATE = 331, 245
_CMD_DO_SET_MODE, _CMD_ARM, _CMD_SET_INTERVAL = 176, 400, 511
_FORCE = 21196


class OffboardClient:
    """The companion's MAVLink side: handshake, OFFBOARD entry, one setpoint per state, monitoring."""

    def __init__(self, conn, mission: Mission, params: ControllerParams, url: str = "",
                 options: ClientOptions = ClientOptions(), tlog: TlogWriter | None = None, csv_path=None,
                 log=None, on_status=None, experiment=None):
        from mavlink_defs.gate import InboundGate
        self.conn = conn
        self.url = url
        self.mission = mission
        self.params = params
        self.opts = options
        self.experiment = experiment if experiment is not None else mission_experiment(mission)
        self.tlog = tlog
        self.csv_path = csv_path
        self._csv = None
        self.log = log or (lambda text: print(text, file=sys.stderr, flush=True))
        self.on_status = on_status
        self.gate = InboundGate(COMPANION_SYSID, COMPANION_COMPID, module=getattr(conn, "dialect_module", None))
        self.mav = conn.mav
        if tlog is not None:
            self.mav.set_send_callback(tlog.write)
        self.target = None              # (sysid, compid) of the vehicle's autopilot
        self.vehicle_type = None
        self.hover: float | None = None
        self.control: ControlStep | None = None
        self.phase = "heartbeat"
        self.stop_flag: tuple[int, str] | None = None
        self.landed_state: int | None = None
        self.main_mode: int | None = None
        self.mode_text: str | None = None
        self.armed: bool | None = None
        self.offboard_seen = False
        self._resumed = False
        self.pending: dict[int, tuple] = {}   # command -> (params, sent_wall, tries)
        self.refusals = 0
        self._phase_t0_usec: int | None = None
        self._retry_at_usec: int | None = None
        self._last_state_wall: float | None = None
        self._last_state: VehicleState | None = None
        self._lost_since: float | None = None
        self._param_sent = (0.0, 0)
        self._hb_next = 0.0
        self._status_next = 0.0
        self._flush_next = 0.0
        self._seg_last = -1
        self.states = 0
        self.setpoints = 0
        self.first_mission_usec: int | None = None
        self.last_mission_usec: int | None = None
        self.latency_ns = array("q")
        self.statustexts: list[str] = []
        self.mode_history: list[str] = []
        self.epoch: dict[str, float] = {"start": time.time()}   # wall-clock marks, comparable across processes

    # -- sending ---------------------------------------------------------------------------------
    def _send_setpoint(self, sp: Setpoint) -> None:
        ts, tc = self.target
        self.mav.set_attitude_target_send(sp.time_boot_ms, ts, tc, TYPE_MASK_ATTITUDE, sp.q, 0.0, 0.0, 0.0,
                                          sp.thrust)
        self.setpoints += 1

    def _command(self, command: int, *params: float, note: str = "") -> None:
        p = tuple(params) + (0.0,) * (7 - len(params))
        self.pending[command] = (p, time.monotonic(), 1, note)
        self.mav.command_long_send(self.target[0], self.target[1], command, 0, *p)

    def _set_interval(self, msgid: int, interval_us: float, track: bool) -> None:
        if track:
            self._command(_CMD_SET_INTERVAL, msgid, interval_us)
        else:
            self.mav.command_long_send(self.target[0], self.target[1], _CMD_SET_INTERVAL, 0, msgid, interval_us,
                                       0, 0, 0, 0, 0)

    def _heartbeat(self) -> None:
        # MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, MAV_STATE_ACTIVE
        self.mav.heartbeat_send(18, 8, 0, 0, 4)

    # -- the loop --------------------------------------------------------------------------------
    def run(self) -> FlightResult:
        self._t_start = time.monotonic()
        code, reason = EXIT_FAILED, "not started"
        try:
            self._loop()
        except _Stop as stop:
            code, reason = stop.code, stop.reason
        except KeyboardInterrupt:
            code, reason = EXIT_INTERRUPTED, "interrupted"
        finally:
            self._flush_csv()
            if self._csv is not None:
                self._csv.close()
            if self.tlog is not None:
                self.tlog.close()
        return self._result(code, reason)

    def request_stop(self, code: int, reason: str) -> None:
        """Ask the loop to end at its next turn (a signal handler may call this)."""
        self.stop_flag = (code, reason)

    def _loop(self) -> None:
        port = self.conn.port
        recv = self.conn.recv
        feed = self.gate.feed
        while True:
            if self.stop_flag is not None:
                raise _Stop(*self.stop_flag)
            now = time.monotonic()
            self._timers(now)
            r, _, _ = select.select([port], [], [], 0.05)
            if not r:
                continue
            while True:
                data = recv()
                if not data:
                    break
                t_rx = time.perf_counter_ns()
                for msg in feed(data):
                    if self.tlog is not None:
                        self.tlog.write(msg)
                    self._handle(msg, t_rx)

    def _timers(self, now: float) -> None:
        opts = self.opts
        if self.phase == "heartbeat":
            if now - self._t_start > opts.heartbeat_timeout:
                raise _Stop(EXIT_USAGE, f"no HEARTBEAT from a vehicle on {self.url or 'the link'} "
                                        f"within {opts.heartbeat_timeout:g} s")
            return
        if now >= self._hb_next:
            self._heartbeat()
            self._hb_next = now + 1.0
        if self.phase == "params":
            sent, tries = self._param_sent
            if now - sent > opts.command_timeout:
                if tries >= opts.command_retries:
                    raise _Stop(EXIT_FAILED, "the vehicle does not answer PARAM_REQUEST_READ MPC_THR_HOVER")
                self.mav.param_request_read_send(self.target[0], self.target[1], b"MPC_THR_HOVER", -1)
                self._param_sent = (now, tries + 1)
        for cmd, (p, sent, tries, note) in list(self.pending.items()):
            if now - sent > opts.command_timeout:
                if tries >= opts.command_retries:
                    raise _Stop(EXIT_FAILED, f"no COMMAND_ACK for command {cmd}{note} after {tries} tries")
                self.pending[cmd] = (p, now, tries + 1, note)
                self.mav.command_long_send(self.target[0], self.target[1], cmd, tries, *p)
        # Feedback watchdog (wall clock: in lockstep the vehicle's clock stops with the link).
        if self._last_state_wall is not None and self.phase not in ("params", "interval"):
            gap = now - self._last_state_wall
            if gap > opts.feedback_timeout and self._lost_since is None:
                self._lost_since = now
                t = self._mission_time_text()
                self.log(f"feedback lost: no state message for {gap:.2f} s{t}; "
                         "stopped sending setpoints (the vehicle's failsafe takes over)")
                if not opts.resume:
                    raise _Stop(EXIT_FEEDBACK_LOST, f"feedback lost for more than {opts.feedback_timeout:g} s")
                self.log(f"waiting up to {opts.resume_timeout:g} s for the feedback to come back")
            if self._lost_since is not None and now - self._lost_since > opts.resume_timeout:
                raise _Stop(EXIT_FEEDBACK_LOST, f"feedback lost and not back within {opts.resume_timeout:g} s")
        if now >= self._flush_next:
            self._flush_next = now + 0.25      # a killed process leaves at most this much unwritten
            self._flush_csv()
            if self.tlog is not None:
                self.tlog.flush()
        if self.on_status is not None and now >= self._status_next:
            self._status_next = now + self.opts.status_period
            self.on_status(self.status())

    def _mission_time_text(self) -> str:
        c = self.control
        if c is not None and c.started and self._last_state is not None:
            return f" (mission time {c.mission_time(self._last_state):.2f} s)"
        return ""

    def status(self) -> dict:
        c = self.control
        st = {"phase": self.phase, "mode": self.mode_text,
              "armed": self.armed, "states": self.states}
        if c is not None and c.started and self._last_state is not None:
            st["t"] = round(c.mission_time(self._last_state), 3)
            st["segment"] = c.segment_name(self._seg_last)
            r = c.last_row
            if r is not None:
                st["error"] = round(math.sqrt((r[3] - r[7]) ** 2 + (r[4] - r[8]) ** 2 + (r[5] - r[9]) ** 2), 4)
                st["position"] = [round(r[7], 3), round(r[8], 3), round(r[9], 3)]
        return st

    # -- message handling --------------------------------------------------------------------------
    def _handle(self, msg, t_rx: int) -> None:
        mid = msg.get_msgId()
        if mid == _MSG_ODOMETRY:
            if self.target is not None and msg.get_srcSystem() == self.target[0]:
                self._on_state(msg, t_rx)
            return
        name = msg.get_type()
        if name == "HEARTBEAT":
            self._on_heartbeat(msg)
            return
        if self.target is None or (msg.get_srcSystem(), msg.get_srcComponent()) != tuple(self.target):
            return   # only the vehicle's autopilot answers commands and parameters (as MAVSDK matches ACKs)
        if name == "COMMAND_ACK":
            self._on_ack(msg)
        elif name == "PARAM_VALUE":
            self._on_param(msg)
        elif name == "EXTENDED_SYS_STATE":
            self.landed_state = msg.landed_state
        elif name == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
            text = text.rstrip("\x00")
            self.statustexts.append(text)
            self.log(f"vehicle: {text}")

    def _on_heartbeat(self, msg) -> None:
        comp = msg.get_srcComponent()
        if self.target is None:
            if comp != 1 or msg.type in (6, 18, 26, 27) or msg.autopilot == 8:
                return  # not an autopilot (a GCS, a companion, a gimbal, ...)
            if msg.type not in MULTICOPTER_TYPES:
                raise _Stop(EXIT_USAGE, f"vehicle on {self.url or 'the link'} is MAV_TYPE {msg.type}, "
                                        f"not a multicopter (allowed: {', '.join(map(str, MULTICOPTER_TYPES))})")
            self.target = (msg.get_srcSystem(), comp)
            self.epoch["heartbeat"] = time.time()
            self.vehicle_type = MULTICOPTER_TYPES[msg.type]
            self.log(f"vehicle: system {self.target[0]}, {self.vehicle_type}, autopilot {msg.autopilot}")
            self.phase = "params"
            self._param_sent = (0.0, 0)
            self._timers(time.monotonic())
        if (msg.get_srcSystem(), comp) != self.target:
            return
        main, sub = decode_custom_mode(msg.custom_mode) if msg.base_mode & 1 else (0, 0)
        armed = bool(msg.base_mode & 128)
        name = mode_name(main, sub)
        if main != self.main_mode or armed != self.armed:
            self.mode_history.append(f"{name}{' armed' if armed else ''}")
        self.main_mode, self.armed, self.mode_text = main, armed, name
        if self.phase == "mission" and self._lost_since is None and self._resumed and not self.offboard_seen:
            # Back from a gap: the setpoints streaming again are the offboard signal; ask for OFFBOARD
            # if the vehicle's failsafe has left it.
            if not armed:
                raise _Stop(EXIT_FEEDBACK_LOST, "feedback came back but the vehicle had disarmed")
            if main != MainMode.OFFBOARD and _CMD_DO_SET_MODE not in self.pending:
                self.log(f"vehicle is in {name}; asking for OFFBOARD again")
                self._request_offboard()
        if self.phase == "mission" and self.offboard_seen:
            if self._lost_since is not None and self.opts.resume:
                return   # the vehicle's failsafe acts while the feedback is away; decided when it is back
            if main != MainMode.OFFBOARD:
                raise _Stop(EXIT_TAKEN_OVER, f"vehicle left OFFBOARD on its own (now {name}): "
                                             "another client or a failsafe took over; companion stopped")
            if not armed:
                raise _Stop(EXIT_TAKEN_OVER, "vehicle disarmed on its own during the mission; companion stopped")
        if main == MainMode.OFFBOARD and armed and self.phase in ("starting", "mission"):
            self.offboard_seen = True

    def _on_param(self, msg) -> None:
        pid = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode(errors="replace")
        if self.phase != "params" or pid.rstrip("\x00") != "MPC_THR_HOVER":
            return
        v = float(msg.param_value)
        if not (0 < v <= 1 and math.isfinite(v)):
            raise _Stop(EXIT_FAILED, f"vehicle reports MPC_THR_HOVER = {v!r}; expected a value in (0, 1]")
        self.hover = v
        self.control = ControlStep(self.mission, self.params, v, self.experiment)
        self._open_csv()
        gc.collect()
        gc.freeze()     # start-up objects out of the collector's way: no long pauses once streaming
        self.log(f"MPC_THR_HOVER = {v:g}; control period {self.params.T * 1e3:g} ms "
                 f"({self.params.position.controller})")
        # The feedback stream first, alone: its ACK is the only SET_MESSAGE_INTERVAL ACK awaited, so
        # no other request's ACK can be taken for it.  The other streams are trimmed once it is set.
        self._set_interval(_MSG_ODOMETRY, self.params.T * 1e6, track=True)
        self.phase = "interval"

    def _on_ack(self, msg) -> None:
        cmd, res = msg.command, msg.result
        if cmd not in self.pending:
            return
        if res == 5:   # IN_PROGRESS
            return
        p, _, _, note = self.pending.pop(cmd)
        ok = res == 0
        rname = MAV_RESULT.get(res, str(res))
        if cmd == _CMD_SET_INTERVAL:
            if not ok:
                raise _Stop(EXIT_REFUSED, f"vehicle refused MAV_CMD_SET_MESSAGE_INTERVAL ODOMETRY: {rname}")
            if self.opts.trim_streams:
                for mid in _TRIM:
                    self._set_interval(mid, -1, track=False)   # their ACKs are not awaited
            self.phase = "prearm"
            self._phase_t0_usec = None
        elif cmd == _CMD_DO_SET_MODE and self.phase == "mode":
            if ok:
                self.log("OFFBOARD accepted; arming")
                self._command(_CMD_ARM, 1.0, note=" (arm)")
                self.phase = "arm"
            else:
                self._refused("OFFBOARD", rname)
        elif cmd == _CMD_ARM and self.phase == "arm":
            if ok:
                self.log("armed; mission starts")
                self.phase = "starting"
            else:
                self._refused("arming", rname)
        elif cmd == _CMD_ARM and self.phase == "disarm":
            if ok:
                raise _Stop(EXIT_OK, "mission completed")
            if p[1] != _FORCE and not self.mission.lands:
                self.log(f"disarm {rname}; forcing (the mission ends in the air)")
                self._command(_CMD_ARM, 0.0, _FORCE, note=" (forced disarm)")
            else:
                raise _Stop(EXIT_REFUSED, f"vehicle refused to disarm: {rname}")
        elif cmd == _CMD_DO_SET_MODE and self.phase == "handover":
            if ok:
                raise _Stop(EXIT_OK, "mission completed; vehicle handed over to AUTO_LOITER")
            raise _Stop(EXIT_REFUSED, f"vehicle refused AUTO_LOITER at the end of the mission: {rname}")
        elif cmd == _CMD_DO_SET_MODE and self.phase == "mission":
            if ok:
                self.log("OFFBOARD accepted again; mission resumes")
            else:
                raise _Stop(EXIT_FEEDBACK_LOST, f"feedback came back but OFFBOARD was refused: {rname}")

    def _refused(self, what: str, rname: str) -> None:
        self.refusals += 1
        last = self.statustexts[-1] if self.statustexts else ""
        if self.refusals > self.opts.refusals:
            raise _Stop(EXIT_REFUSED, f"vehicle refused {what}: {rname}" + (f" ({last})" if last else ""))
        self._retry_at_usec = (self._last_state.time_usec if self._last_state else 0) + int(self.opts.refusal_retry * 1e6)

    def _on_state(self, msg, t_rx: int) -> None:
        try:
            state = decode_odometry(msg)
        except ValueError:
            return   # a quaternion with no direction: not a state
        now = time.monotonic()
        if self._lost_since is not None:
            self.log(f"feedback back after {now - self._lost_since:.2f} s")
            self._lost_since = None
            if self.phase == "mission":
                self._after_gap(state)
        self._last_state_wall = now
        self._last_state = state
        self.states += 1
        c = self.control
        if c is None or self.phase in ("heartbeat", "params", "interval"):
            return
        if self.phase == "starting":
            c.start(state)
            self.epoch["mission_start"] = time.time()
            self.first_mission_usec = state.time_usec
            self.phase = "mission"
        phase = self.phase
        if phase == "mission":
            landed = None if self.landed_state is None else self.landed_state == 1
            res = c.step(state, landed)
            self._send_setpoint(res.setpoint)
            self.latency_ns.append(time.perf_counter_ns() - t_rx)
            if res.event is None:
                self.last_mission_usec = state.time_usec
                if self._csv is not None:
                    self._csv.write(_ROW_FORMAT % c.last_row)
            if res.segment != self._seg_last and res.segment < len(self.mission.segments):
                self.log(f"segment {c.segment_name(res.segment)} at t = {c.mission_time(state):.2f} s")
            self._seg_last = res.segment
            if res.event is not None:
                self._end_of_mission(res.event, state)
            return
        # Before and after the mission: level, at the measured yaw; idle thrust on the ground.
        idle = ((phase in ("prearm", "mode", "arm") and self.mission.takes_off)
                or (phase == "disarm" and self.mission.lands))
        self._send_setpoint(c.neutral(state, idle=idle))
        if phase == "prearm":
            if self._phase_t0_usec is None:
                self._phase_t0_usec = state.time_usec
            elif state.time_usec - self._phase_t0_usec >= self.opts.prearm_time * 1e6:
                self.log("streaming setpoints; asking for OFFBOARD")
                self._request_offboard()
                self.phase = "mode"
        elif phase in ("mode", "arm") and self._retry_at_usec is not None and state.time_usec >= self._retry_at_usec:
            self._retry_at_usec = None
            if phase == "mode":
                self._request_offboard()
            else:
                self._command(_CMD_ARM, 1.0, note=" (arm)")

    def _request_offboard(self) -> None:
        main, sub = mode_from_name("OFFBOARD")
        self._command(_CMD_DO_SET_MODE, 1.0, float(main), float(sub), note=" (OFFBOARD)")

    def _after_gap(self, state: VehicleState) -> None:
        """Feedback is back (resume mode): the laws restart here; the heartbeat decides about OFFBOARD."""
        self.control.resume(state)
        self.offboard_seen = False    # modes seen from now on are after the gap
        self._resumed = True

    def _end_of_mission(self, event: str, state: VehicleState) -> None:
        c = self.control
        self.epoch["mission_end"] = time.time()
        if event == "land_timeout":
            raise _Stop(EXIT_FAILED, "land: the vehicle did not reach the ground in time")
        if event == "landed":
            self.log(f"landed at t = {c.mission_time(state):.2f} s; disarming")
        else:
            self.log(f"mission complete at t = {c.mission_time(state):.2f} s")
        self.offboard_seen = False       # from here on, mode and armed changes are ours
        if event == "complete" and self.mission.finish == "loiter" and not self.mission.lands:
            main, sub = mode_from_name("AUTO_LOITER")
            self._command(_CMD_DO_SET_MODE, 1.0, float(main), float(sub), note=" (AUTO_LOITER)")
            self.phase = "handover"
        else:
            self._command(_CMD_ARM, 0.0, note=" (disarm)")
            self.phase = "disarm"

    # -- records ---------------------------------------------------------------------------------
    def _open_csv(self) -> None:
        if self.csv_path is not None and self._csv is None:
            self._csv = open(self.csv_path, "w", buffering=1 << 16)
            self._csv.write(",".join(ROW_NAMES) + "\n")
            self._csv.flush()

    def _flush_csv(self) -> None:
        if self._csv is not None:
            self._csv.flush()

    def _result(self, code: int, reason: str) -> FlightResult:
        c = self.control
        T = self.params.T
        metrics = c.metrics() if c is not None else flight_metrics([], T)
        t_off = 0.0
        if self.first_mission_usec is not None and self.last_mission_usec is not None:
            t_off = (self.last_mission_usec - self.first_mission_usec) * 1e-6 + T
        lat = sorted(self.latency_ns)
        info = {
            "vehicle": {"system": self.target[0] if self.target else None, "type": self.vehicle_type,
                        "MPC_THR_HOVER": self.hover},
            "experiment": self.mission.experiment, "T": T,
            "states_received": self.states, "setpoints_sent": self.setpoints,
            "saturated_steps": c.saturated_steps if c else 0, "thrust_clamped": c.clamped if c else 0,
            "rejected_inbound": dict(self.gate.rejected),
            "latency_us": _percentiles(lat), "modes": self.mode_history[-20:],
            "wall_time": time.monotonic() - self._t_start, "epoch": dict(self.epoch, end=time.time()),
        }
        return FlightResult(code, reason, code == EXIT_OK, self.mission.name, self.params.position.controller,
                            metrics, t_off, info)


def _percentiles(sorted_ns) -> dict:
    n = len(sorted_ns)
    if not n:
        return {"n": 0}

    def pick(p):
        return sorted_ns[min(n - 1, int(round(p * (n - 1))))] / 1e3
    return {"n": n, "p50": pick(0.5), "p99": pick(0.99), "max": sorted_ns[-1] / 1e3}
