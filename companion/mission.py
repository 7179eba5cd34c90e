"""Missions: YAML flight plans for the offboard companion, and their reference timeline.

A mission is a list of segments flown one after the other.  Every segment
gives the position loop its reference r(t) = (x, y, z, psi) in the paper frame
(x North, y West, z Up, yaw psi about z Up: Section II of the paper); the
companion converts to NED on the wire (docs/architecture.md, "Frames").  Positions are
local (metres from the vehicle's local origin); ``psi`` left out keeps the
yaw set-point of the segment before (the first segment: the yaw measured when
the mission starts).

Segment types (``type:`` key; any other key, or a key a type does not have, is
an error):

=============  ================================================================
``hold``       hold ``position`` (default: where the segment starts) for ``duration``
``step``       step the reference to ``position`` and hold it for ``duration``
``waypoints``  fly ``points`` in order at ``speed`` (straight lines), then ``dwell``
``circle``     ``center``, ``radius``, angular rate ``omega`` (rad/s, sign = direction),
               ``phase`` (default: the angle of the start point), for ``duration``
``figure8``    lemniscate of Gerono about ``center``: x = R sin(w t),
               y = R/2 sin(2 w t), for ``duration``
``yaw``        hold the position, yaw set-point ``psi`` (a step, or turning at ``rate``), for ``duration``
``takeoff``    climb ``altitude`` above the start point at ``speed``, then ``settle``
``land``       descend at ``speed`` until the vehicle is on the ground (at most ``timeout``)
``experiment`` the reference of the mission's paper ``experiment`` (eq. (49) window)
=============  ================================================================

A mission that is one of the paper's experiments (Section V) names it with
``experiment:``.  The vehicle conditions (initial state, parameter
perturbation, noise, disturbance eq. (50), physics step, seed) and the
controller parameters then come from ``companion/experiments/<name>.yaml``
and are not repeated in the mission.

``control`` (optional, the shape of a controller parameter file, partial:
only the keys it gives change) sets both loops' parameters for this mission
over the experiment's and the paper's: the position loop in the companion,
the attitude loop in the vehicle (``adrc-sitl launch`` passes it on).
``profile`` names the vehicle profile ``launch`` starts (the simulator
checks the name; the companion does not use it).

``limits`` is the saturation the position loop respects (docs/architecture.md,
"Limits"): normalized thrust range and tilt limit; the ESOs are fed the
limited input.
``limits: null`` is the paper's unlimited loop, eq. (4)-(6) as the experiment
says (the wire range is then only guarded, never expected to bind).
"""
from __future__ import annotations

import dataclasses
import functools
import math
import pathlib
from dataclasses import dataclass, replace
from typing import Any, ClassVar, Mapping

from companion.acceptance import DEFAULTS, Acceptance
from companion.config import load_mapping, shipped_file
from companion.control.params import CONTROLLER_KINDS, ControllerParams
from companion.control.portable import add_up
from companion.control.schema import ConfigError, Overrides, build, field, to_mapping
from companion.experiment import load_experiment_spec
from companion.reference import ReferenceParams, reference_at

__all__ = ["PROFILES", 
    "MISSION_DIR", "Limits", "Mission", "SEGMENT_TYPES", "Hold", "Step", "Waypoints", "Circle", "Figure8", "Excite",
    "EXCITE_AXES",
    "Yaw", "Takeoff", "Land", "ExperimentSegment", "Pose", "Timeline", "mission_path", "load_mission",
    "build_mission", "mission_experiment", "shipped_missions", "mission_to_mapping", "segment_type", "acceptance",
]

MISSION_DIR = pathlib.Path(__file__).parent / "missions"

Vec3 = tuple[float, float, float]


# The vehicle profiles a mission may name: the bundled simulator's (sim_bridge/profiles) and the airframe
# designs' (companion/airframes: one per profile with a design; the paper profile flies the paper's values).
PROFILES = ("paper", "realistic", "x500")


@dataclass(frozen=True)
class Pose:
    """Reference pose in the paper frame: position (m) and yaw psi (rad)."""

    x: float
    y: float
    z: float
    psi: float

    @property
    def position(self) -> Vec3:
        return (self.x, self.y, self.z)


def _psi(value: float | None, start: Pose) -> float:
    return start.psi if value is None else value


# --------------------------------------------------------------------------- segments
# Every segment has duration_from(start) (None: ends on an event), reference(tau, start, ctx),
# end(start, ctx) (the pose its reference ends at), settle_time(start, ctx) (how long its reference
# holds still at the end: the window the settle criteria look at; None: it never does) and ``accept``.

@dataclass(frozen=True)
class _Segment:
    # A path whose reference still moves at its end (the mission's next segment is where it goes on): a preview
    # of the reference looks into that segment instead of holding this one's end (companion.offboard.step).
    ends_moving: ClassVar[bool] = False
    accept: Overrides[Acceptance] | None = dataclasses.field(
        default=None, kw_only=True,
        metadata={"doc": "acceptance criteria over this segment type's defaults (companion.acceptance)"})

    def settle_time(self, start: Pose, ctx) -> float | None:
        return None


class _Timed(_Segment):
    """A segment of fixed length (``duration``) that ends where its reference is at that time."""

    def duration_from(self, start: Pose, ctx) -> float:
        return self.duration

    def end(self, start: Pose, ctx) -> Pose:
        return Pose(*self.reference(self.duration_from(start, ctx), start, ctx))


@dataclass(frozen=True)
class Hold(_Timed):
    duration: float = field(gt=0, le=86400, doc="s")
    position: Vec3 | None = field(None, doc="m; default: where the segment starts")
    psi: float | None = field(None, doc="rad; default: keep")

    def reference(self, tau: float, start: Pose, ctx) -> tuple[float, float, float, float]:
        x, y, z = self.position if self.position is not None else start.position
        return x, y, z, _psi(self.psi, start)

    def settle_time(self, start: Pose, ctx) -> float:
        return self.duration


@dataclass(frozen=True)
class Step(_Timed):
    position: Vec3 = field(doc="m")
    duration: float = field(gt=0, le=86400, doc="s")
    psi: float | None = field(None, doc="rad; default: keep")

    def reference(self, tau: float, start: Pose, ctx):
        x, y, z = self.position
        return x, y, z, _psi(self.psi, start)

    def settle_time(self, start: Pose, ctx) -> float:
        return self.duration


@dataclass(frozen=True)
class Waypoints(_Segment):
    points: tuple[Vec3, ...] = field(doc="m, flown in order from where the segment starts")
    speed: float = field(1.0, gt=0, le=100, doc="m/s along the path")
    dwell: float = field(0.0, ge=0, le=86400, doc="s to hold the last point")
    psi: float | None = field(None, doc="rad; default: keep")

    def __post_init__(self):
        if not self.points:
            raise ConfigError("", "points", "needs at least one point")

    def _legs(self, start: Pose):
        prev = start.position
        legs = []
        for p in self.points:
            legs.append((prev, p, math.dist(prev, p)))
            prev = p
        return legs

    def duration_from(self, start: Pose, ctx) -> float:
        length = add_up(d for _, _, d in self._legs(start))
        return max(length / self.speed + self.dwell, 1e-9)

    def reference(self, tau: float, start: Pose, ctx):
        s = tau * self.speed
        psi = _psi(self.psi, start)
        for a, b, d in self._legs(start):
            if s <= d and d > 0:
                f = s / d
                return a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1]), a[2] + f * (b[2] - a[2]), psi
            s -= d
        x, y, z = self.points[-1]
        return x, y, z, psi

    def end(self, start: Pose, ctx) -> Pose:
        return Pose(*self.points[-1], _psi(self.psi, start))

    def settle_time(self, start: Pose, ctx) -> float | None:
        return self.dwell if self.dwell > 0 else None


@dataclass(frozen=True)
class Circle(_Timed):
    ends_moving: ClassVar[bool] = True
    center: Vec3 = field(doc="m; the circle lies in the horizontal plane z = center z")
    radius: float = field(gt=0, le=1e4, doc="m")
    omega: float = field(doc="rad/s, sign gives the direction (positive: counter-clockwise seen from above)")
    duration: float = field(gt=0, le=86400, doc="s")
    phase: float | None = field(None, doc="rad at the segment start; default: the angle of the start point")
    psi: float | None = field(None, doc="rad; default: keep")

    def __post_init__(self):
        if self.omega == 0:
            raise ConfigError("", "omega", "value 0.0 out of range; allowed nonzero (rad/s)")

    def _ref(self, start: Pose) -> ReferenceParams:
        phase = self.phase
        if phase is None:
            phase = math.atan2(start.y - self.center[1], start.x - self.center[0])
        return ReferenceParams(kind="circle", position=self.center, psi=_psi(self.psi, start),
                               radius=self.radius, omega=self.omega, phase=phase)

    def reference(self, tau: float, start: Pose, ctx):
        return reference_at(self._ref(start), tau)


@dataclass(frozen=True)
class Figure8(_Timed):
    ends_moving: ClassVar[bool] = True
    center: Vec3 = field(doc="m")
    radius: float = field(gt=0, le=1e4, doc="m, half the length of the eight along x")
    omega: float = field(doc="rad/s, one eight takes 2 pi / |omega|")
    duration: float = field(gt=0, le=86400, doc="s")
    psi: float | None = field(None, doc="rad; default: keep")

    def __post_init__(self):
        if self.omega == 0:
            raise ConfigError("", "omega", "value 0.0 out of range; allowed nonzero (rad/s)")

    def reference(self, tau: float, start: Pose, ctx):
        a = self.omega * tau
        cx, cy, cz = self.center
        return cx + self.radius * math.sin(a), cy + 0.5 * self.radius * math.sin(2 * a), cz, _psi(self.psi, start)


@dataclass(frozen=True)
class Yaw(_Timed):
    psi: float = field(doc="rad, yaw set-point (paper frame: about z Up)")
    duration: float = field(gt=0, le=86400, doc="s")
    rate: float | None = field(None, gt=0, le=10, doc="rad/s the set-point turns at; default: a step")

    def reference(self, tau: float, start: Pose, ctx):
        psi = self.psi
        if self.rate is not None:
            d = self.psi - start.psi
            psi = start.psi + math.copysign(min(self.rate * tau, abs(d)), d)
        return start.x, start.y, start.z, psi

    def end(self, start: Pose, ctx) -> Pose:
        return Pose(start.x, start.y, start.z, self.psi)

    def settle_time(self, start: Pose, ctx) -> float | None:
        turning = abs(self.psi - start.psi) / self.rate if self.rate is not None else 0.0
        return self.duration - turning if self.duration > turning else None


@dataclass(frozen=True)
class Takeoff(_Segment):
    altitude: float = field(gt=0, le=1000, doc="m above the point where the segment starts")
    speed: float = field(1.0, gt=0, le=20, doc="climb rate, m/s")
    settle: float = field(1.0, ge=0, le=600, doc="s to hold at the altitude")
    psi: float | None = field(None, doc="rad; default: keep")

    # On the ground the climb is ``altitude`` from where the segment starts.  A mission started in the air (a
    # companion taking over a flying vehicle) goes to ``altitude`` above the ground instead, at ``speed``:
    # usually a hold where the vehicle is, then the rest of the mission.
    def _climb(self, start: Pose, ctx) -> float:
        return ctx.ground_z + self.altitude - start.z if ctx.airborne else self.altitude

    def duration_from(self, start: Pose, ctx) -> float:
        return abs(self._climb(start, ctx)) / self.speed + self.settle

    def reference(self, tau: float, start: Pose, ctx):
        climb = self._climb(start, ctx)
        return start.x, start.y, start.z + math.copysign(min(self.speed * tau, abs(climb)), climb), \
            _psi(self.psi, start)

    def end(self, start: Pose, ctx) -> Pose:
        return Pose(start.x, start.y, start.z + self._climb(start, ctx), _psi(self.psi, start))

    def settle_time(self, start: Pose, ctx) -> float | None:
        return self.settle if self.settle > 0 else None


@dataclass(frozen=True)
class Land(_Segment):
    speed: float = field(0.5, gt=0, le=10, doc="descent rate, m/s")
    timeout: float = field(10.0, gt=0, le=600, doc="s allowed after the reference reaches the ground")
    below: float = field(0.2, ge=0, le=5, doc="m the reference ends below the ground, to press the vehicle down")

    def duration_from(self, start: Pose, ctx) -> None:
        return None  # ends when the vehicle is on the ground

    def max_duration(self, start: Pose, ctx) -> float:
        return max(start.z - ctx.ground_z, 0.0) / self.speed + self.timeout

    def reference(self, tau: float, start: Pose, ctx):
        z = max(start.z - self.speed * tau, ctx.ground_z - self.below)
        return start.x, start.y, z, start.psi

    def end(self, start: Pose, ctx) -> Pose:
        return Pose(start.x, start.y, ctx.ground_z, start.psi)


@dataclass(frozen=True)
class ExperimentSegment(_Timed):
    duration: float | None = field(None, gt=0, le=86400, doc="s; default: the experiment's duration")
    relative: bool = field(False, doc="fly the experiment from where the segment starts: its reference shifted "
                                      "by (start - the experiment's initial pose); e.g. after a take-off")

    def duration_from(self, start: Pose, ctx) -> float:
        return self.duration if self.duration is not None else ctx.experiment.duration

    def reference(self, tau: float, start: Pose, ctx):
        x, y, z, psi = reference_at(ctx.experiment.reference, tau)
        if not self.relative:
            return x, y, z, psi
        (x0, y0, z0), psi0 = ctx.experiment.initial_position, ctx.experiment.initial_attitude[2]
        return x - x0 + start.x, y - y0 + start.y, z - z0 + start.z, psi - psi0 + start.psi


EXCITE_AXES = ("roll", "pitch", "yaw", "thrust")


@dataclass(frozen=True)
class Excite(_Timed):
    """A hold that excites the inner loop for identification (``adrc-sitl identify``): after ``settle`` s, a
    multisine is added to the attitude set-point (``amplitude`` rad per axis) and to the thrust command
    (``thrust_amplitude`` m/s^2 of U1) while the position loop holds the vehicle.

    The signal repeats with period ``duration - settle`` (a whole number of control periods): every line is a
    harmonic of 2 pi / period, log-spaced over ``band`` (rad/s), ``lines`` of them; the axes take the lines in
    turn (each its own frequencies, so one flight identifies them all), each line of an axis with the same
    amplitude and a Schroeder phase; the sum on an axis never exceeds its amplitude."""

    duration: float = field(30.0, gt=0, le=600, doc="s")
    settle: float = field(3.0, ge=0, le=60, doc="s of hold before the excitation starts")
    axes: tuple[str, ...] = field(("roll", "pitch", "thrust"), doc=f"of {', '.join(EXCITE_AXES)}")
    amplitude: float = field(0.05, gt=0, le=0.3, doc="rad: largest attitude set-point deviation per axis")
    thrust_amplitude: float = field(0.5, gt=0, le=5.0, doc="m/s^2: largest U1 deviation")
    band: tuple[float, float] = field((0.5, 15.0), doc="rad/s")
    lines: int = field(36, ge=2, le=400, doc="excited frequencies, all axes together")

    def __post_init__(self):
        for a in self.axes:
            if a not in EXCITE_AXES:
                raise ConfigError("", "axes", f"unknown axis {a!r}; allowed {', '.join(EXCITE_AXES)}")
        if not self.axes or len(set(self.axes)) != len(self.axes):
            raise ConfigError("", "axes", f"value {list(self.axes)}: give distinct axes")
        lo, hi = self.band
        if not 0 < lo < hi:
            raise ConfigError("", "band", f"value {list(self.band)} must be [low, high] with 0 < low < high")
        if self.duration - self.settle <= 0:
            raise ConfigError("", "settle", f"value {self.settle} leaves no excitation in duration {self.duration}")
        if 2 * math.pi / self.period > lo:
            raise ConfigError("", "band", f"low end {lo} rad/s is below 2 pi / {self.period:g} s, the excitation's "
                              "lowest frequency: lengthen the segment or raise the band")

    @property
    def period(self) -> float:
        return self.duration - self.settle

    @functools.cached_property
    def harmonics(self) -> dict[str, tuple[int, ...]]:
        """Harmonic numbers k (frequency 2 pi k / period) of each axis."""
        w0 = 2 * math.pi / self.period
        lo, hi = self.band
        ks = []
        n = self.lines
        for i in range(n):
            k = max(1, int(round(lo / w0 * (hi / lo) ** (i / (n - 1)))))
            while k in ks:
                k += 1
            ks.append(k)
        na = len(self.axes)
        return {a: tuple(ks[j] for j in range(i, n, na)) for i, a in enumerate(self.axes)}

    def frequencies(self, axis: str) -> tuple[float, ...]:
        w0 = 2 * math.pi / self.period
        return tuple(k * w0 for k in self.harmonics.get(axis, ()))

    def excitation(self, t: float) -> tuple[float, float, float, float]:
        """(d_phi, d_theta, d_psi, d_U1) at segment time t (paper frame)."""
        out = [0.0, 0.0, 0.0, 0.0]
        if t < self.settle:
            return tuple(out)
        tt = t - self.settle
        w0 = 2 * math.pi / self.period
        for a, ks in self.harmonics.items():
            amp = (self.thrust_amplitude if a == "thrust" else self.amplitude) / len(ks)
            m = len(ks)
            out[EXCITE_AXES.index(a)] = amp * add_up(math.cos(k * w0 * tt - math.pi * j * (j + 1) / m)
                                                    for j, k in enumerate(ks))
        return tuple(out)

    def reference(self, tau: float, start: Pose, ctx):
        return start.x, start.y, start.z, start.psi

    def settle_time(self, start: Pose, ctx) -> float:
        return self.duration


SEGMENT_TYPES: dict[str, type] = {
    "hold": Hold, "step": Step, "waypoints": Waypoints, "circle": Circle, "figure8": Figure8,
    "yaw": Yaw, "takeoff": Takeoff, "land": Land, "experiment": ExperimentSegment, "excite": Excite,
}
_TYPE_NAMES = {cls: name for name, cls in SEGMENT_TYPES.items()}


def segment_type(seg) -> str:
    return _TYPE_NAMES[type(seg)]


def acceptance(seg) -> Acceptance:
    """The segment's acceptance criteria: its type's defaults with its ``accept:`` applied."""
    base = DEFAULTS[segment_type(seg)]
    return seg.accept.apply(base) if seg.accept is not None else base


# --------------------------------------------------------------------------- mission

@dataclass(frozen=True)
class Limits:
    """Saturation of the position loop (docs/architecture.md, "Limits"), in the vehicle's normalized thrust."""

    thrust: tuple[float, float] = field((0.0, 1.0), doc="normalized collective thrust range [min, max]")
    thrust_accel: tuple[float, float] | None = field(
        None, doc="the same range as collective thrust per unit mass, m/s^2 (U1): converted once, when the vehicle's "
                  "MPC_THR_HOVER is known (normalized = U1 MPC_THR_HOVER / g); instead of thrust")
    tilt_max: float | None = field(0.6, gt=0, lt=math.pi / 2, doc="rad; null = no tilt limit")
    speed: float | None = field(None, gt=0, le=50, doc="m/s per axis the position loop's reference may move at; "
                                                       "null = the mission's reference as it is")
    accel: float | None = field(None, gt=0, le=50, doc="m/s^2 per axis for that reference (with speed)")
    yaw_rate: float | None = field(None, gt=0, le=20, doc="rad/s the yaw set-point may turn at; null = as it is")
    yaw_accel: float | None = field(None, gt=0, le=100, doc="rad/s^2 for that set-point (with yaw_rate)")

    def __post_init__(self):
        lo, hi = self.thrust
        if not (-1.0 <= lo < hi <= 1.0):
            raise ConfigError("", "thrust", f"value {list(self.thrust)} out of range; allowed -1 <= min < max <= 1")
        if self.thrust_accel is not None:
            a_lo, a_hi = self.thrust_accel
            if not (math.isfinite(a_lo) and math.isfinite(a_hi) and a_lo < a_hi):
                raise ConfigError("", "thrust_accel", f"value {list(self.thrust_accel)}: give [min, max], min < max")
            if self.thrust != (0.0, 1.0):
                raise ConfigError("", "thrust_accel", "thrust and thrust_accel give the same range: give one")
        if (self.speed is None) != (self.accel is None):
            raise ConfigError("", "speed", "speed and accel go together (reference shaping); give both or neither")
        if (self.yaw_rate is None) != (self.yaw_accel is None):
            raise ConfigError("", "yaw_rate", "yaw_rate and yaw_accel go together (yaw set-point shaping); give both "
                                              "or neither")


    def normalized_thrust(self, hover: float, g: float) -> tuple[float, float]:
        """The thrust range in the vehicle's normalized thrust, for its MPC_THR_HOVER ``hover``."""
        if self.thrust_accel is None:
            return tuple(self.thrust)
        lo, hi = (a * hover / g for a in self.thrust_accel)
        if not (-1.0 <= lo < hi <= 1.0):
            raise ConfigError("", "thrust_accel", f"value {list(self.thrust_accel)} m/s^2 is {lo:.3g}..{hi:.3g} of "
                              f"this vehicle's thrust (MPC_THR_HOVER {hover:g}); allowed within -1..1")
        return lo, hi

    def thrust_limits(self, hover: float, g: float):
        """The position loop's :class:`companion.control.cascade.ThrustLimits` (U1 in m/s^2, tilt)."""
        from companion.control.cascade import ThrustLimits
        lo, hi = self.normalized_thrust(hover, g)
        scale = g / hover                             # U1 (m/s^2) per unit of normalized thrust
        return ThrustLimits(u1_min=lo * scale, u1_max=hi * scale, tilt_max=self.tilt_max)


# A mission without a ``limits`` block: the airframe's (companion/airframes/limits.yaml), resolved with the
# profile it flies (companion.flightplan.plan_for); until then the default Limits, this very object.
AIRFRAME_LIMITS = Limits()


@dataclass(frozen=True)
class Mission:
    name: str = field("mission")
    description: str = field("")
    experiment: str | None = field(None, doc="paper experiment whose vehicle conditions this mission flies")
    profile: str = field("realistic", choices=PROFILES, doc="the vehicle profile launch starts")
    controller: str = field("adrc-gpc", choices=CONTROLLER_KINDS, doc="position-loop law (--controller overrides)")
    limits: Limits | None = field(AIRFRAME_LIMITS, doc="the position loop's saturation; default: the airframe's "
                                                      "(companion/airframes/limits.yaml); null: none")
    finish: str = field("disarm", choices=("disarm", "loiter"),
                        doc="after the last segment (unless it is a land): disarm (handed over to AUTO_LOITER if the "
                            "vehicle refuses to disarm in the air), or hand over to AUTO_LOITER")
    control: Overrides[ControllerParams] | None = field(None, doc="controller parameters (both loops) over the "
                                                              "experiment's and the paper's; partial")
    conditions: dict[str, Any] | None = field(None, doc="the vehicle's conditions over its profile's and the "
                                                       "experiment's (wind, noise, seed...; partial), read by the "
                                                       "vehicle (sim_bridge.conditions), not by the companion")
    inversion: str | None = field(None, choices=(None, "paper", "exact"),
                                  doc="eq. (6) as printed or the exact inverse of eq. (3); default: the "
                                      "experiment's, else exact")
    segments: tuple[Any, ...] = ()

    @property
    def lands(self) -> bool:
        return bool(self.segments) and isinstance(self.segments[-1], Land)

    @property
    def takes_off(self) -> bool:
        return bool(self.segments) and isinstance(self.segments[0], Takeoff)


_DEFAULT = object()


def _build_segment(raw: Any, where: str, key: str):
    if not isinstance(raw, Mapping):
        raise ConfigError(where, key, f"expected a mapping with a 'type' key, got {raw!r}")
    if "type" not in raw:
        raise ConfigError(where, f"{key}.type", f"required key is missing; allowed types: {', '.join(SEGMENT_TYPES)}")
    kind = raw["type"]
    cls = SEGMENT_TYPES.get(kind) if isinstance(kind, str) else None
    if cls is None:
        raise ConfigError(where, f"{key}.type", f"unknown segment type {kind!r}; allowed: {', '.join(SEGMENT_TYPES)}")
    return build(cls, {k: v for k, v in raw.items() if k != "type"}, where, prefix=key)


def build_mission(data: Any, where: str = "", default_name: str = "mission") -> Mission:
    """Validate a mission mapping (unknown keys, types, ranges, segment order, the experiment's existence)."""
    if not isinstance(data, Mapping):
        raise ConfigError(where, "", f"expected a mapping at the top level, got {data!r}")
    raw_segments = data.get("segments")
    header = dict(data)
    header.pop("segments", None)
    header.setdefault("name", default_name)
    # Built on its own so an error inside names its key (limits.thrust), not just "limits".
    raw_limits = header.pop("limits", _DEFAULT)
    mission = build(Mission, header, where)
    if raw_limits is not _DEFAULT:
        mission = replace(mission, limits=None if raw_limits is None else build(Limits, raw_limits, where, "limits"))
    if not isinstance(raw_segments, (list, tuple)) or not raw_segments:
        raise ConfigError(where, "segments", "required: a non-empty list of segments")
    segs = tuple(_build_segment(s, where, f"segments[{i}]") for i, s in enumerate(raw_segments))
    for i, s in enumerate(segs):
        if isinstance(s, Land) and i != len(segs) - 1:
            raise ConfigError(where, f"segments[{i}].type", "'land' must be the last segment")
        if isinstance(s, Takeoff) and i != 0:
            raise ConfigError(where, f"segments[{i}].type", "'takeoff' must be the first segment")
        if isinstance(s, ExperimentSegment) and mission.experiment is None:
            raise ConfigError(where, f"segments[{i}].type", "an 'experiment' segment needs the mission key 'experiment'")
    return replace(mission, segments=segs)


def mission_to_mapping(mission: Mission) -> dict:
    """The mapping :func:`build_mission` reads back to ``mission`` (segments with their ``type``)."""
    data = {f: to_mapping(getattr(mission, f)) for f in ("name", "description", "experiment", "profile",
                                                          "controller", "limits", "finish", "control",
                                                          "inversion")}
    data["segments"] = [dict(type=segment_type(s), **to_mapping(s)) for s in mission.segments]
    return data


def mission_path(name_or_path: str) -> pathlib.Path:
    """A shipped mission by name (``setpoint``, ``square``, ...) or a YAML path."""
    return shipped_file(name_or_path, MISSION_DIR, "mission")


def shipped_missions() -> list[str]:
    return sorted(q.stem for q in MISSION_DIR.glob("*.yaml"))


def load_mission(name_or_path: str) -> Mission:
    p = mission_path(name_or_path)
    return build_mission(load_mapping(p), str(p), default_name=p.stem)


def mission_experiment(mission: Mission, where: str = ""):
    """The :class:`companion.experiment.ExperimentSpec` the mission flies (its file read), or None."""
    if mission.experiment is None:
        return None
    try:
        return load_experiment_spec(mission.experiment)
    except ConfigError as exc:
        raise ConfigError(where, "experiment", f"{mission.experiment!r}: {exc}") from None


# --------------------------------------------------------------------------- timeline

@dataclass(frozen=True)
class _Context:
    ground_z: float
    experiment: Any
    airborne: bool = False     # the mission starts in the air (ground_z then is the local origin's, z = 0)


class Timeline:
    """The mission's segments laid out in time from the pose where the mission starts.

    ``at(tau)`` gives (segment index, reference) for mission time tau >= 0.  A
    segment with an open end (``land``) lasts until :meth:`finish_segment` is
    called (or its ``max_duration``); the segments after it shift accordingly.
    The ground is where the mission starts, unless it starts ``airborne``: then
    it is the local origin (z = 0, PX4's home at arming).
    """

    def __init__(self, mission: Mission, start: Pose, experiment=None, airborne: bool = False):
        self.mission = mission
        self.ctx = _Context(ground_z=0.0 if airborne else start.z, experiment=experiment, airborne=airborne)
        self.starts: list[Pose] = []
        self.t0: list[float] = []
        self.length: list[float | None] = []
        pose, t = start, 0.0
        for seg in mission.segments:
            self.starts.append(pose)
            self.t0.append(t)
            d = seg.duration_from(pose, self.ctx)
            self.length.append(d)
            t += d if d is not None else 0.0
            pose = seg.end(pose, self.ctx)
        self.end_pose = pose

    @property
    def segments(self):
        return self.mission.segments

    def total(self) -> float | None:
        """Mission length, or None while an open segment has not ended."""
        if any(d is None for d in self.length):
            return None
        return self.t0[-1] + self.length[-1]

    def index_at(self, tau: float) -> int:
        """The segment flying at mission time tau; len(segments) once the mission is over."""
        for i, (t0, d) in enumerate(zip(self.t0, self.length)):
            if d is None or tau < t0 + d:
                return i
        return len(self.segments)

    def at(self, tau: float) -> tuple[int, tuple[float, float, float, float]]:
        i = self.index_at(tau)
        if i >= len(self.segments):
            last = len(self.segments) - 1
            seg = self.segments[last]
            return i, seg.reference(self.length[last], self.starts[last], self.ctx)
        return i, self.segments[i].reference(tau - self.t0[i], self.starts[i], self.ctx)

    def within(self, i: int, tau: float) -> tuple[float, float, float, float]:
        """Segment i's reference at mission time tau, held at its end value past its end (where it is known)."""
        d = self.length[i]
        dt = max(tau - self.t0[i], 0.0)
        return self.segments[i].reference(dt if d is None else min(dt, d), self.starts[i], self.ctx)

    def max_total(self) -> float:
        """Mission length with every open segment counted at its maximum duration."""
        total = 0.0
        for i, seg in enumerate(self.segments):
            d = self.length[i]
            total += d if d is not None else seg.max_duration(self.starts[i], self.ctx)
        return total

    def open_overrun(self, i: int, tau: float) -> bool:
        """True when open segment i has run past its maximum duration at time tau."""
        seg = self.segments[i]
        return self.length[i] is None and tau - self.t0[i] > seg.max_duration(self.starts[i], self.ctx)

    def finish_segment(self, i: int, tau: float) -> None:
        """End open segment i at mission time tau (for example: the vehicle has landed)."""
        if self.length[i] is not None:
            return
        self.length[i] = max(tau - self.t0[i], 0.0)
        shift = self.t0[i] + self.length[i]
        for j in range(i + 1, len(self.segments)):
            self.t0[j] = shift
            shift += self.length[j] if self.length[j] is not None else 0.0
