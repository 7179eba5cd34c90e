"""Acceptance criteria of mission segments: did the flight do what its mission asked?

A flight's exit path says only that the sequence ran; the criteria say whether
the vehicle flew the mission.  Every segment has criteria (:class:`Acceptance`),
with defaults per segment type (:data:`DEFAULTS`) that a segment's ``accept:``
key overrides in part.  :class:`SegmentMonitor` watches one segment as it is
flown (pure: states in, an outcome out) and :func:`evaluate` turns what it saw
into one :class:`Outcome` per criterion, with the limit and the measured value.

=============  ===============================================================
criterion      fails when
=============  ===============================================================
max_error      the position error |r - p| exceeds it at any time (divergence: the
               flight is ended at once)
settle_error   the position error exceeds it in the last ``window`` s of the segment (at most
               half the time its reference holds still at its end; a segment whose
               reference never holds still, a circle, has no end criteria)
settle_yaw     the yaw error exceeds it in the last ``window`` s
track_error    the position error exceeds it in the last ``window`` s of any segment, a path's
               included (a circle's last lap: how closely it tracks once started; a segment
               that holds still at its end has the settle criteria's window)
track_p95      the 95th percentile of the position error over that window exceeds it (a hold in
               turbulence: the error's usual size, not its rarest peak)
tilt_pp        the tilt's peak-to-peak range in the last ``window`` s exceeds it (a
               sustained oscillation, a limit cycle)
max_tilt       the tilt acos(cos phi cos theta) exceeds it at any time
clearance      the vehicle comes closer than this to the ground (ground contact) in an
               air segment; checked only when the mission takes off, so the ground
               is where it started
reach          the segment ends farther than this from its end point along z (a
               take-off that never left the ground)
=============  ===============================================================
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from companion.control.schema import field

__all__ = ["Acceptance", "DEFAULTS", "Outcome", "SegmentMonitor", "evaluate", "failed_criteria", "CRITERIA", "DIVERGED"]


@dataclass(frozen=True)
class Acceptance:
    """What a segment must achieve; a criterion set to null is not checked."""

    max_error: float | None = field(None, gt=0, doc="m: position error never above this (divergence)")
    settle_error: float | None = field(None, gt=0, doc="m: position error at the end (last window)")
    settle_yaw: float | None = field(None, gt=0, doc="rad: yaw error at the end (last window)")
    track_error: float | None = field(None, gt=0, doc="m: position error in the last window of any segment, a "
                                                      "path's included (a circle's last lap)")
    track_p95: float | None = field(None, gt=0, doc="m: 95th percentile of the position error in that window")
    tilt_pp: float | None = field(None, gt=0, doc="rad: tilt peak to peak at the end (last window)")
    max_tilt: float | None = field(None, gt=0, le=math.pi, doc="rad: tilt never above this")
    clearance: float | None = field(None, ge=0, doc="m above the ground in the air (no ground contact)")
    reach: float | None = field(None, gt=0, doc="m from the segment's end point along z, at its end")
    window: float = field(3.0, gt=0, le=600, doc="s at the end of the segment the end criteria look at")


CRITERIA = ("max_error", "settle_error", "settle_yaw", "track_error", "track_p95", "tilt_pp", "max_tilt", "clearance",
            "reach")
DIVERGED = "max_error"

_HOLD = Acceptance(max_error=2.0, settle_error=0.1, settle_yaw=0.1, tilt_pp=0.05, max_tilt=1.0, clearance=0.05,
                   window=2.0)
_PATH = Acceptance(max_error=1.0, max_tilt=1.0, clearance=0.05)
DEFAULTS = {
    "hold": _HOLD, "step": _HOLD, "yaw": _HOLD,
    # A path: its dwell at the last point is where the vehicle comes to rest, so no oscillation check there.
    "waypoints": Acceptance(max_error=1.0, settle_error=0.1, settle_yaw=0.1, max_tilt=1.0, clearance=0.05,
                            window=2.0),
    "circle": _PATH, "figure8": _PATH,
    "takeoff": Acceptance(max_error=2.0, reach=0.3, max_tilt=1.0, window=1.0),
    "land": Acceptance(max_error=2.0, max_tilt=1.0),
    # The paper's experiments pitch past 90 degrees in their first 35 ms (Section V): divergence only, and no
    # ground contact when one is flown after a take-off (the paper's own runs have no ground).
    "experiment": Acceptance(max_error=10.0, clearance=0.05),
    # An identification flight shakes the vehicle on purpose: it must stay near its hold and in the air.
    "excite": Acceptance(max_error=1.0, max_tilt=0.5, clearance=0.05),
}


@dataclass(frozen=True)
class Outcome:
    criterion: str
    limit: float
    measured: float
    passed: bool

    def text(self) -> str:
        return f"{self.criterion}: {self.measured:.4g} {'<=' if self.passed else '>'} {self.limit:.4g}" \
            if self.criterion != "clearance" else \
            f"clearance: {self.measured:.4g} {'>=' if self.passed else '<'} {self.limit:.4g} m"


def failed_criteria(outcomes, segments: int | None = None) -> list[str]:
    """Every criterion a flight missed, in order, as ``segment i/n type: name measured > limit`` (clearance:
    ``<``), from the per-segment outcomes a flight reports (``{"segment", "type", "criteria": {name: {"limit",
    "measured", "passed"}}}``, as in companion.json and summary.json); ``segments``: n (default: how many are
    listed)."""
    n = len(outcomes) if segments is None else segments
    out = []
    for o in outcomes:
        for name, c in (o.get("criteria") or {}).items():
            if not c.get("passed", True):
                rel = "<" if name == "clearance" else ">"
                out.append(f"segment {o.get('segment')}/{n} {o.get('type')}: {name} {c['measured']:.4g} {rel} "
                           f"{c['limit']:.4g}")
    return out


class SegmentMonitor:
    """Watch one segment: every state goes in through :meth:`add`; the end criteria use the last window."""

    __slots__ = ("accept", "ground_z", "end_z", "settles", "max_error", "max_tilt", "min_clearance", "samples",
                 "_recent", "_window")

    def __init__(self, accept: Acceptance, ground_z: float | None, end_z: float | None,
                 settle_time: float | None = None):
        self.accept = accept
        self.ground_z = ground_z          # None: the ground is not known (the mission did not take off)
        self.end_z = end_z                # the segment's end point along z (for reach)
        self.settles = settle_time is not None and settle_time > 0
        self.max_error = 0.0
        self.max_tilt = 0.0
        self.min_clearance = math.inf
        self.samples = 0
        self._recent: deque = deque()     # (tau, error, yaw error, tilt, z) over the last window
        # The end criteria's window: at most half the time the reference holds still at the end; a path's whole
        # window when it is tracked (track_error), else none.
        self._window = (min(accept.window, 0.5 * settle_time) if self.settles
                        else accept.window if accept.track_error is not None or accept.track_p95 is not None
                        else 0.0)

    def add(self, tau: float, error: float, yaw_error: float, phi: float, theta: float, z: float) -> bool:
        """One state; returns False when the flight has diverged (max_error exceeded)."""
        c = math.cos(phi) * math.cos(theta)
        tilt = math.acos(max(-1.0, min(1.0, c))) if c == c else math.inf
        if error != error:
            error = math.inf     # a non-finite error fails every criterion it enters
        self.samples += 1
        if error > self.max_error:
            self.max_error = error
        if tilt > self.max_tilt:
            self.max_tilt = tilt
        if self.ground_z is not None and z - self.ground_z < self.min_clearance:
            self.min_clearance = z - self.ground_z
        recent = self._recent
        recent.append((tau, error, abs(yaw_error), tilt, z))
        while recent[0][0] < tau - self._window:
            recent.popleft()
        return self.within(error)

    def within(self, error: float) -> bool:
        """False when ``error`` means the flight has diverged: past max_error, or NaN (when max_error is set)."""
        lim = self.accept.max_error
        return lim is None or error <= lim        # NaN or inf: diverged


def evaluate(mon: SegmentMonitor, clearance_applies: bool) -> list[Outcome]:
    """The criteria of a finished segment (only those set, and clearance only where it applies)."""
    a, out = mon.accept, []
    if not mon.samples:
        return out
    recent = mon._recent
    if a.max_error is not None:
        out.append(Outcome("max_error", a.max_error, mon.max_error, mon.max_error <= a.max_error))
    if a.settle_error is not None and mon.settles:
        m = max(r[1] for r in recent)
        out.append(Outcome("settle_error", a.settle_error, m, m <= a.settle_error))
    if a.settle_yaw is not None and mon.settles:
        m = max(r[2] for r in recent)
        out.append(Outcome("settle_yaw", a.settle_yaw, m, m <= a.settle_yaw))
    if a.track_error is not None:
        m = max(r[1] for r in recent)
        out.append(Outcome("track_error", a.track_error, m, m <= a.track_error))
    if a.track_p95 is not None:
        errors = sorted(r[1] for r in recent)
        m = errors[min(len(errors) - 1, math.ceil(0.95 * len(errors)) - 1)]      # nearest rank
        out.append(Outcome("track_p95", a.track_p95, m, m <= a.track_p95))
    if a.tilt_pp is not None and mon.settles:
        tilts = [r[3] for r in recent]
        m = max(tilts) - min(tilts)
        out.append(Outcome("tilt_pp", a.tilt_pp, m, m <= a.tilt_pp))
    if a.max_tilt is not None:
        out.append(Outcome("max_tilt", a.max_tilt, mon.max_tilt, mon.max_tilt <= a.max_tilt))
    if a.clearance is not None and clearance_applies and mon.ground_z is not None:
        out.append(Outcome("clearance", a.clearance, mon.min_clearance, mon.min_clearance >= a.clearance))
    if a.reach is not None and mon.end_z is not None:
        m = abs(recent[-1][4] - mon.end_z)
        out.append(Outcome("reach", a.reach, m, m <= a.reach))
    return out
