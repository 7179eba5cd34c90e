"""The companion's per-state control step (pure: no sockets, no clocks).

For each state message (ODOMETRY: pose in MAV_FRAME_LOCAL_NED, twist in the
body FRD frame) :class:`ControlStep` decodes the paper-frame state (x North,
y West, z Up; ZYX Euler angles: docs/architecture.md, "Frames"), evaluates the
mission reference, runs the position loop (virtual inputs and their inversion,
eq. (3)-(6), with ADRC-GPC eq. (12)+(28), ADRC eq. (9)-(12) or PID per channel)
under the mission's saturation (the ESOs see the input actually applied), and
returns the attitude setpoint as an NED quaternion and normalized thrust
U1 * MPC_THR_HOVER / g, stamped with the state's time (lockstep: the vehicle
integrates only once it has the setpoint for its state).  It also keeps the
flight record's running figures (IAE of eq. (49), peak error).
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from mavlink_defs import adrc_sitl as mavlink

from companion.control.cascade import GRAVITY, PositionController, ThrustLimits
from companion.control.external import ExternalForceObserver
from companion.control.shaping import ReferenceShaper
from companion.metrics import AXES
from companion.flightplan import FlightPlan
from companion.acceptance import SegmentMonitor, evaluate, failed_criteria
from companion.mission import Excite, Land, Pose, Takeoff, Timeline, acceptance, segment_type
from companion.offboard.record import flight_metrics
from mavlink_defs.frames import (wrap_near, ned_quaternion_to_paper_euler, ned_to_paper, nearest_euler,
                                 paper_euler_to_ned_quaternion, quaternion_norm, quaternion_rotate,
                                 thrust_to_normalized)
from mavlink_defs.dialect import frame_packer, load as load_dialect
from mavlink_defs.px4 import TYPE_MASK_ATTITUDE

__all__ = ["VehicleState", "decode_odometry", "Setpoint", "StepResult", "attitude_setpoint",
           "setpoint_frame", "ControlStep"]

_BODY_FRAMES = (mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_FRD)


# The per-state values are named tuples: immutable like frozen dataclasses, and built in a quarter of the time.

class VehicleState(NamedTuple):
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
    if not (math.isfinite(msg.x) and math.isfinite(msg.y) and math.isfinite(msg.z)):
        raise ValueError("ODOMETRY position is not finite (no valid estimate)")
    q = (q[0] / n, q[1] / n, q[2] / n, q[3] / n)
    phi, theta, psi = ned_quaternion_to_paper_euler(q)
    x, y, z = ned_to_paper((msg.x, msg.y, msg.z))
    v = (msg.vx, msg.vy, msg.vz)
    if getattr(msg, "child_frame_id", 0) in _BODY_FRAMES:     # rotate the body twist into NED
        v = quaternion_rotate(q, v)
    vx, vy, vz = ned_to_paper(v)
    return VehicleState(int(msg.time_usec), float(x), float(y), float(z), phi, theta, psi, vx, vy, vz)


def attitude_setpoint(phi: float, theta: float, psi: float, U1: float, hover_thrust: float, g: float = GRAVITY):
    """Paper-frame desired attitude and thrust U1 (m/s^2) -> (NED quaternion, normalized thrust)."""
    return paper_euler_to_ned_quaternion(phi, theta, psi), thrust_to_normalized(U1, hover_thrust, g)


class Setpoint(NamedTuple):
    """A SET_ATTITUDE_TARGET's content: stamp (ms, the state's), NED quaternion, normalized thrust."""

    time_boot_ms: int
    q: tuple
    thrust: float


_SET_ATTITUDE_TARGET = frame_packer(load_dialect().MAVLink_set_attitude_target_message)


def setpoint_frame(mav, sp: Setpoint, target: tuple[int, int]) -> bytes:
    """``sp`` as a SET_ATTITUDE_TARGET frame (type_mask 7: attitude and thrust) from link ``mav`` to ``target``
    (system, component), packed straight from its values in wire order (time, q, body rates, thrust, target,
    mask): the frame the message object would give (``tests/test_codec.py``)."""
    q = sp.q
    return _SET_ATTITUDE_TARGET(mav, sp.time_boot_ms, q[0], q[1], q[2], q[3], 0.0, 0.0, 0.0, sp.thrust,
                                target[0], target[1], TYPE_MASK_ATTITUDE)


class StepResult(NamedTuple):
    """A control step's setpoint, and the mission's end (``event``) if this state ended it."""

    setpoint: Setpoint
    event: str | None = None       # None, "landed", "complete", "land_timeout", "diverged"
    segment: int = 0


class ReferencePreview:
    """The segment's reference (x, y, z) at the next N periods, r(tau + jT) for j = 1..N (``gpc.preview``).

    The segment flying now, held at its end past its end: a hold holds to its last period (its settle
    criteria judge it there), and the next segment is previewed once it flies; but a path still moving at its
    end (a circle, an eight) is previewed into the next segment, which is where its reference goes.  Kept as a
    ring: one new sample a period (the horizon's far end); the whole window again when the segment changes, the
    mission clock jumps or the timeline moves (a gap, an open segment that ended), so a period costs one
    reference evaluation and the loop's O(N) product.  Every sample is written twice, at j and j + N, so the window is
    always one contiguous view (no copy a period)."""

    def __init__(self, n: int, T: float):
        self.n = int(n)
        self.T_us = int(round(T * 1e6))
        self._buf = np.empty((3, 2 * self.n))
        self._head = 0                      # index of r(tau + T) in the ring
        self._last_us: int | None = None    # mission time of the newest sample (the far end)
        self._segment: int | None = None

    def invalidate(self) -> None:
        self._last_us = None

    @staticmethod
    def _sample(timeline, segment: int, tau: float):
        """The reference at mission time tau as segment ``segment`` sees it: its own, held at its end, but past the
        end of a path still moving there (``ends_moving``: a circle, an eight) the next segment's."""
        length = timeline.length[segment]          # a path's is fixed (only an open segment's is None)
        moving_on = timeline.segments[segment].ends_moving and segment + 1 < len(timeline.segments)
        if moving_on and length is not None and tau >= timeline.t0[segment] + length:
            return timeline.within(segment + 1, tau)[:3]
        return timeline.within(segment, tau)[:3]

    def window(self, timeline, segment: int, tau_us: int) -> np.ndarray:
        """(3, N): segment ``segment``'s reference at tau + T .. tau + N T (mission time tau in microseconds)."""
        n, T_us, buf = self.n, self.T_us, self._buf
        end = tau_us + n * T_us
        step = None if self._last_us is None or segment != self._segment else end - self._last_us
        if step == T_us:                    # the usual period: the oldest sample out, the far end in
            h = self._head
            buf[:, h] = buf[:, h + n] = self._sample(timeline, segment, end * 1e-6)
            self._head = (h + 1) % n
        elif step != 0:                     # a jump (or a new segment): sample the whole horizon
            for j in range(n):
                buf[:, j] = buf[:, j + n] = self._sample(timeline, segment, (tau_us + (j + 1) * T_us) * 1e-6)
            self._head = 0
        self._last_us, self._segment = end, segment
        h = self._head
        return buf[:, h:h + n]


class ControlStep:
    """Per-state control step of the companion (pure): position loop, frames, stamps, flight record.

    ``plan`` is what the companion flies (:class:`companion.flightplan.FlightPlan`): the mission, its
    paper experiment (of which only the reference, duration and inversion are used) and the position
    loop's parameters.  ``gravity`` defaults to the paper's g (Table 1).
    """

    LANDED_Z = 0.05        # m above the ground the vehicle must be within to count as landed
    LANDED_VZ = 0.1        # m/s
    LANDED_HOLD = 0.5      # s both must hold

    def __init__(self, plan: FlightPlan, hover_thrust: float, gravity: float | None = None,
                 keep_rows: bool = False):
        if not (0 < hover_thrust <= 1 and math.isfinite(hover_thrust)):
            raise ValueError(f"MPC_THR_HOVER {hover_thrust!r} out of range; allowed (0, 1]")
        self.mission = mission = plan.mission
        self.params = params = plan.control
        self.experiment = plan.experiment
        self.hover = float(hover_thrust)
        self.g = float(GRAVITY if gravity is None else gravity)
        self.T = params.T
        lim = mission.limits
        if lim is None:
            self.limits = ThrustLimits()
            self.wire_range = (-1.0, 1.0)
        else:
            self.limits = lim.thrust_limits(self.hover, self.g)
            self.wire_range = lim.normalized_thrust(self.hover, self.g)
        inversion = mission.inversion or (self.experiment.inversion if self.experiment is not None else "exact")
        exact = inversion == "exact"
        self.position = PositionController(params.position, self.T, limits=self.limits, exact_inversion=exact,
                                           gravity=self.g)
        # The loop follows the mission's reference through a velocity/acceleration-limited shaper if asked.
        self.shaper = (ReferenceShaper(lim.speed, lim.accel, self.T)
                       if lim is not None and lim.speed is not None else None)
        self.yaw_shaper = (ReferenceShaper(lim.yaw_rate, lim.yaw_accel, self.T, axes=1)
                           if lim is not None and lim.yaw_rate is not None else None)
        # The mission's reference over the GPC horizon (gpc.preview) or the two periods ADRC's and PID's
        # feed-forward differentiates, unless a shaper makes it causal (the shaper's rates are fed forward then).
        n = self.position.horizon
        self.preview = ReferencePreview(n, self.T) if n is not None and self.shaper is None else None
        # The external force beside the loop (companion.control.external): recorded and sent, never fed back.
        eo = params.position.external_observer
        self.external = ExternalForceObserver(eo, self.T, self.g) if eo > 0 else None
        self.external_estimate = (math.nan, math.nan, math.nan)      # its last estimate, m/s^2
        self.timeline: Timeline | None = None
        self.t0_usec: int | None = None
        self.keep_rows = keep_rows
        self._rows: list[tuple] = []         # every row, when keep_rows
        self._last_row: tuple | None = None
        self._abs_sum = [0.0, 0.0, 0.0, 0.0]
        self._peak = [0.0, 0.0, 0.0, 0.0]
        self._samples = 0
        self.clamped = 0
        self.saturated_steps = 0
        self._euler_prev: tuple | None = None
        self._landed_since: float | None = None
        self.complete = False
        self.aborted: str | None = None      # "diverged" / "land_timeout": the mission ended unflown
        self.outcomes: list[dict] = []       # per finished segment: its acceptance criteria, measured
        self._monitor: tuple[int, SegmentMonitor] | None = None
        self._pending: tuple | None = None   # (row, error) of the answered state, until commit()
        self.gaps: list[dict] = []           # the mission clock's pauses (resume): where, and how long

    # -- helpers -----------------------------------------------------------------------------
    def _continuous(self, state: VehicleState) -> tuple[float, float, float]:
        """ZYX Euler angles continuous in time.

        A quaternion gives a rotation, not an Euler triplet: (phi, theta, psi) and
        (phi + pi, pi - theta, psi + pi) are the same attitude, and each angle is known
        modulo 2 pi.  The angles eq. (1) integrates are continuous, and |theta| may pass
        pi/2 in an aggressive transient, so of the equivalent triplets the one nearest the
        previous sample is taken (the loop uses psi, and phi and theta where eq. (4) is
        evaluated at the measured attitude, ``thrust_angles``; all three go to the record).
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

    def start(self, state: VehicleState, airborne: bool = False) -> None:
        """Begin the mission at this state: the laws start at rest here and mission time 0 is its stamp.
        ``airborne``: the vehicle is flying already (a companion taking it over), so the ground is the local
        origin's and a take-off goes to its altitude above the ground (:class:`companion.mission.Timeline`)."""
        _, _, psi = self._continuous(state)
        self._reset_laws(state)
        self.timeline = Timeline(self.mission, Pose(state.x, state.y, state.z, psi), self.experiment, airborne)
        self.t0_usec = state.time_usec
        if self.preview is not None:
            self.preview.invalidate()
        self._landed_since = None
        self.outcomes = []
        self._monitor = None
        self.aborted = None

    def resume(self, state: VehicleState) -> None:
        """Restart the laws at rest at this state after a gap in feedback or control.  The mission clock was
        paused meanwhile: the reference continues from where the last answered state left it, and the gap
        (mission time, vehicle seconds) is kept in :attr:`gaps`."""
        self.commit()
        self._continuous(state)
        self._reset_laws(state)
        if self._last_row is not None and self.t0_usec is not None:
            last_usec = self._last_row[1]
            paused = state.time_usec - last_usec - int(round(self.T * 1e6))
            if paused > 0:
                self.gaps.append({"mission_time": round((last_usec - self.t0_usec) * 1e-6, 6),
                                  "vehicle_s": round(paused * 1e-6, 6)})
                self.t0_usec += paused
        if self.preview is not None:
            self.preview.invalidate()

    def _reset_laws(self, state: VehicleState) -> None:
        self.position.reset(state.x, state.y, state.z)
        if self.external is not None:
            self.external.reset((state.vx, state.vy, state.vz))
        if self.shaper is not None:
            self.shaper.reset((state.x, state.y, state.z), (state.vx, state.vy, state.vz))
        if self.yaw_shaper is not None:
            self.yaw_shaper.reset((state.psi if self._euler_prev is None else self._euler_prev[2],))

    def step(self, state: VehicleState, landed: bool | None = None) -> StepResult:
        """One control period at this state; ``landed`` is the vehicle's own landed state if known.  The
        answer comes first; the state's bookkeeping waits for :meth:`commit` (or the next call)."""
        self.commit()
        if self.aborted is not None:      # asked again after the end: the same answer, nothing re-judged
            return StepResult(self.neutral(state, idle=self.aborted == "land_timeout"), self.aborted,
                              len(self.mission.segments))
        tl = self.timeline
        n = len(tl.segments)
        tau = self.mission_time(state)
        phi, theta, psi = self._continuous(state)
        i = tl.index_at(tau)
        if i < n and isinstance(tl.segments[i], Land):
            if self._is_landed(state, tau, landed):
                tl.finish_segment(i, tau)
                if self.preview is not None:
                    self.preview.invalidate()         # the segments after it moved
                i = tl.index_at(tau)
                if i >= n:
                    self._finish_segment()
                    self.complete = True
                    return StepResult(self.neutral(state, idle=True), "landed", i)
            elif tl.open_overrun(i, tau):
                self._abort(i, "land_timeout")
                return StepResult(self.neutral(state, idle=True), "land_timeout", i)
        if i >= n:
            self._finish_segment()
            self.complete = True
            return StepResult(self.neutral(state, idle=self.mission.lands), "complete", i)
        _, (rx, ry, rz, rpsi) = tl.at(tau)
        target = (rx, ry, rz) if self.shaper is None else self.shaper.step((rx, ry, rz))
        psi_d = rpsi if self.yaw_shaper is None else self.yaw_shaper.step((rpsi,))[0]
        ahead = None if self.preview is None else self.preview.window(tl, i, state.time_usec - self.t0_usec)
        rates = None if self.shaper is None else (self.shaper.v, self.shaper.a)
        U1, phi_d, theta_d = self.position.step(target, (state.x, state.y, state.z, psi), (phi, theta), ahead,
                                                rates)
        seg = tl.segments[i]
        if isinstance(seg, Excite):
            # The identification signal on top of the hold (after the position loop: it is not its output).
            e_phi, e_theta, e_psi, e_u1 = seg.excitation(tau - tl.t0[i])
            phi_d, theta_d, psi_d, U1 = phi_d + e_phi, theta_d + e_theta, psi_d + e_psi, U1 + e_u1
        if self.external is not None:
            self.external_estimate = self.external.step((state.vx, state.vy, state.vz), (phi, theta, psi), U1)
        sat = self.position.saturated
        if sat:
            self.saturated_steps += 1
        sp, thrust = self._setpoint(state.time_usec, phi_d, theta_d, psi_d, U1)
        dx, dy, dz = rx - state.x, ry - state.y, rz - state.z
        err = math.sqrt(dx * dx + dy * dy + dz * dz)
        if not math.isfinite(U1 + phi_d + theta_d):
            err = math.inf      # the loop's output is no command: the flight has diverged
        row = (tau, state.time_usec, i, rx, ry, rz, rpsi, state.x, state.y, state.z, phi, theta, psi,
               state.vx, state.vy, state.vz, U1, phi_d, theta_d, psi_d, thrust, 1 if sat else 0,
               *(ch[2] for ch in self.position.telemetry()), *self.external_estimate)
        self._pending = (row, err)
        if not self._monitor_for(i).within(err):
            self.commit()
            self._abort(i, "diverged")
            return StepResult(self.neutral(state), "diverged", i)
        return StepResult(sp, None, i)

    @property
    def last_row(self) -> tuple | None:
        """The record row of the last answered state."""
        self.commit()
        return self._last_row

    @property
    def rows(self) -> list[tuple]:
        """Every record row (with ``keep_rows``)."""
        self.commit()
        return self._rows

    @property
    def samples(self) -> int:
        """States answered by the position loop."""
        self.commit()
        return self._samples

    def commit(self) -> None:
        """The bookkeeping of the last answered state: its record row, the IAE sums and peaks, the segment's
        acceptance monitor.  A caller that answers first calls it after sending the set-point (the vehicle
        integrates meanwhile); :meth:`step`, :meth:`metrics` and :meth:`failure` call it too, so nothing is
        ever left out."""
        pending = self._pending
        if pending is None:
            return
        self._pending = None
        row, err = pending
        self._last_row = row
        if self.keep_rows:
            self._rows.append(row)
        self._samples += 1
        tau, _, i, rx, ry, rz, rpsi, x, y, z, phi, theta, psi = row[:13]
        acc, peak = self._abs_sum, self._peak
        for k, e in enumerate((abs(rx - x), abs(ry - y), abs(rz - z), abs(rpsi - psi))):
            acc[k] += e
            if e > peak[k]:
                peak[k] = e
        self._monitor[1].add(tau, err, wrap_near(rpsi - psi, 0.0), phi, theta, z)

    # -- acceptance -------------------------------------------------------------------------------
    def _monitor_for(self, i: int) -> SegmentMonitor:
        """Segment i's acceptance monitor (finishing the one before at a segment change)."""
        if self._monitor is None or self._monitor[0] != i:
            self._finish_segment()
            tl = self.timeline
            seg, start = tl.segments[i], tl.starts[i]
            ground = tl.ctx.ground_z if self.mission.takes_off else None
            self._monitor = (i, SegmentMonitor(acceptance(seg), ground, seg.end(start, tl.ctx).z,
                                               seg.settle_time(start, tl.ctx)))
        return self._monitor[1]

    def _finish_segment(self) -> None:
        if self._monitor is None:
            return
        i, mon = self._monitor
        self._monitor = None
        seg = self.mission.segments[i]
        air = not isinstance(seg, (Takeoff, Land))
        results = evaluate(mon, clearance_applies=air)
        self.outcomes.append({"segment": i + 1, "type": segment_type(seg),
                              "passed": all(o.passed for o in results),
                              "criteria": {o.criterion: {"limit": o.limit, "measured": o.measured,
                                                         "passed": o.passed} for o in results}})

    def _abort(self, i: int, why: str) -> None:
        """The mission ends in segment i: judge it; the segments after it were never flown, and each fails
        with no criterion measured."""
        self._finish_segment()
        self.aborted = why
        for j in range(i + 1, len(self.mission.segments)):
            self.outcomes.append({"segment": j + 1, "type": segment_type(self.mission.segments[j]),
                                  "passed": False, "flown": False, "criteria": {}})

    def failure(self) -> str:
        """The first failed criterion of the flight as a sentence; "" when every segment passed."""
        self.commit()
        failed = failed_criteria(self.outcomes, len(self.mission.segments))
        return failed[0] if failed else ""

    def metrics(self) -> dict:
        """IAE per axis (eq. (49), rectangle rule as the in-process runner), peak |error|, time flown."""
        self.commit()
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
