"""What one run of an experiment on a vehicle profile is, for any drawn vehicle: a :class:`Case`.

``paper``: the experiment exactly as :func:`sim_bridge.experiment.run_experiment` flies it (Section V):
eq. (1)-(2) without actuator limits, the unlimited position loop of eq. (3)-(6), from the experiment's
initial pose.

``realistic``: the experiment segment of the profile's shipped mission (``companion/missions/realistic-
<experiment>.yaml``, else ``realistic-setpoint``) after its take-off: from rest at the hover point
(the profile's start, raised to the take-off altitude), the reference shifted as an ``experiment``
segment with ``relative: true`` shifts it, the airframe's controller design
(``companion/airframes/realistic.yaml``) layered as a flight plan layers it (over the experiment's
readings, under its ``control:``: :func:`companion.flightplan.control_layers`), the mission's
position-loop limits (thrust range in normalized thrust times g / MPC_THR_HOVER, tilt; the laws fed the
realized input, :mod:`companion.control.cascade`), the vehicle's set-point tilt clamp, the rotor voltage
range of eq. (2) with its prioritizing mixer and the applied attitude inputs fed back to the attitude ESOs
(:class:`sim_bridge.vehicle.Vehicle`), and the ground plane.  The mission's take-off and landing and the
MAVLink wire are not flown.

The verdicts of a run (:func:`verdict`), the same for the scalar and the batch runner: *stable* when it
did not diverge (commands finite within 1e9, |z| < 1e6, as the in-process runner stops), ended no
period on the ground, and every axis stayed within ``bound`` of its reference over the final
``window`` seconds; *settled* when stable and within ``tolerance`` over that window.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from companion.config import resolve_control
from companion.control.cascade import ThrustLimits, cached_gpc_design
from companion.control.params import CONTROLLER_KINDS, ControllerParams
from companion.flightplan import control_layers
from companion.metrics import AXES
from companion.acceptance import DEFAULTS
from companion.mission import MISSION_DIR, ExperimentSegment, Takeoff, acceptance, load_mission
from companion.reference import reference_at, reference_series
from sim_bridge.config import PROFILES, check_profile, load_vehicle_config
from sim_bridge.experiment import Experiment, Wire, load_experiment, paper_wire

__all__ = ["Criteria", "Case", "case_for", "verdict", "check_controller", "MODELS"]

# What a batch run flies between the loops: "wire", what every launch flies (the default of montecarlo);
# "paper", the paper runner's loops in one process with no wire (reproduce without --wire).
MODELS = ("wire", "paper")


@dataclass(frozen=True)
class Criteria:
    """The stable and settled verdicts' thresholds (m for x, y, z; rad for psi) over the final window."""

    window: float = 1.0
    bound: float = 2.0
    tolerance: float = 0.05


@dataclass(frozen=True)
class Case:
    """An experiment on a profile: everything a run needs but the vehicle draw and the noise seed."""

    experiment: Experiment                  # conditions: nominal vehicle, disturbance, noise, physics_dt
    profile: str
    control: ControllerParams               # both loops (the controller kind is set per run)
    limits: ThrustLimits = ThrustLimits()   # the position loop's
    tilt_max: float | None = None           # the vehicle's clamp of the roll / pitch set-points
    voltage_limits: tuple[float, float] | None = None
    ground_z: float | None = None
    initial_position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    initial_attitude: tuple[float, float, float] = (0.0, 0.0, 0.0)
    offset: tuple[float, float, float, float] | None = None   # the start (x, y, z, psi) the reference moves to
    duration: float = 10.0
    criteria: Criteria = field(default_factory=Criteria)
    # The GPC designs of both loops, made where the case is made and carried with it (a worker need not design
    # them again; the designs are the same to the last bit on every machine, companion.control.portable).
    gpc_designs: tuple = ()
    # The MAVLink link a launch puts between the loops (model "wire"): float32 ODOMETRY and set-points, the
    # companion's start at the first state and its clock in whole microseconds, the wire's thrust range;
    # None: the loops of Fig. 2 in one process (model "paper", run_experiment's own).
    wire: Wire | None = None
    # The mission's divergence criterion the companion applies (max_error, m, on the state it decodes): a
    # vehicle farther than this from its reference is stopped there, as the companion ends the flight.
    max_error: float | None = None

    @property
    def name(self) -> str:
        return self.experiment.name

    @property
    def T(self) -> float:
        return self.control.T

    @property
    def periods(self) -> int:
        return int(round(self.duration / self.T))

    @property
    def window_periods(self) -> int:
        return min(self.periods, max(1, int(round(self.criteria.window / self.T))))

    @property
    def exact_inversion(self) -> bool:
        return self.experiment.spec.inversion == "exact"

    def gpc_design(self, loop):
        """The design of ``loop``'s GPC law (``loop.gpc``): the carried one, else made here."""
        g = loop.gpc
        key = (float(self.T), g.N, g.Nu, g.lam, g.alpha)
        for k, d in self.gpc_designs:
            if k == key:
                return d
        return cached_gpc_design(*key)

    def with_designs(self) -> "Case":
        """This case carrying the GPC designs of both its loops (made in this process)."""
        keys = [(float(self.T), g.N, g.Nu, g.lam, g.alpha) for g in (self.control.position.gpc,
                                                                       self.control.attitude.gpc)]
        return replace(self, gpc_designs=tuple((k, cached_gpc_design(*k)) for k in dict.fromkeys(keys)))

    def params(self, controller: str) -> ControllerParams:
        """Both loops with ``controller`` (the paper's comparisons fly one kind in both)."""
        check_controller(controller)
        c = self.control
        return replace(c, position=replace(c.position, controller=controller),
                       attitude=replace(c.attitude, controller=controller))

    def check(self, controller: str) -> None:
        """Raise ValueError when a batch cannot fly ``controller`` here: the constrained GPC (qp)."""
        if check_controller(controller) != "adrc-gpc":
            return
        for name, loop in (("position", self.control.position), ("attitude", self.control.attitude)):
            if loop.gpc.constraints != "none":
                raise ValueError(f"{name}.gpc.constraints: {loop.gpc.constraints} is not supported by batch runs "
                                 "(the constrained GPC solves a QP per vehicle and period); batch runs fly "
                                 "gpc.constraints: none (the closed-form law (28), clamped with the realized input "
                                 "fed back)")

    def reference(self) -> np.ndarray:
        """(periods, 4): x, y, z, psi at t = kT, shifted as a relative experiment segment shifts it."""
        n = self.periods
        if self.wire is None:
            ref = reference_series(self.experiment.spec.reference, np.arange(n) * self.T)
        else:      # the companion's mission clock: whole microseconds from its start
            T_us = int(round(self.T * 1e6))
            ref = np.asarray([reference_at(self.experiment.spec.reference, k * T_us * 1e-6) for k in range(n)], float)
        if self.offset is not None:
            (x0, y0, z0), psi0 = self.experiment.spec.initial_position, self.experiment.spec.initial_attitude[2]
            ref = ref - np.array([x0, y0, z0, psi0]) + np.array(self.offset)
        return ref

def check_controller(controller: str) -> str:
    if controller not in CONTROLLER_KINDS:
        raise ValueError(f"unknown controller {controller!r}; allowed: {', '.join(CONTROLLER_KINDS)}")
    return controller


def _realistic_mission(name: str):
    path = MISSION_DIR / f"realistic-{name}.yaml"
    if not path.exists():
        path = MISSION_DIR / "realistic-setpoint.yaml"
    return load_mission(str(path)), str(path)


def _segment_max_error(mission) -> float | None:
    """max_error of ``mission``'s experiment segment (the experiment segment's default when it has none)."""
    for seg in mission.segments:
        if isinstance(seg, ExperimentSegment):
            return acceptance(seg).max_error
    return DEFAULTS["experiment"].max_error


def _mission_max_error(name: str) -> float | None:
    """:func:`_segment_max_error` of the shipped mission flying experiment ``name``."""
    path = MISSION_DIR / f"{name}.yaml"
    return _segment_max_error(load_mission(str(path))) if path.exists() else DEFAULTS["experiment"].max_error


def case_for(experiment: str, profile: str = "paper", duration: float | None = None,
             criteria: Criteria = Criteria(), model: str = "wire") -> Case:
    """The :class:`Case` of a shipped experiment (by name) or an experiment file on ``profile``, flown with
    the link ``model`` (:data:`MODELS`)."""
    check_profile(profile)
    if model not in MODELS:
        raise ValueError(f"unknown model {model!r}; allowed: {', '.join(MODELS)}")
    exp = load_experiment(experiment)
    dur = float(exp.spec.duration if duration is None else duration)
    cond = exp.conditions
    if profile == "paper":
        wire = paper_wire(profile) if model == "wire" else None
        max_error = _mission_max_error(exp.name) if model == "wire" else None
        return Case(exp, profile, exp.control, initial_position=tuple(cond.initial_position),
                    initial_attitude=tuple(cond.initial_attitude), duration=dur, criteria=criteria, wire=wire,
                    max_error=max_error).with_designs()
    assert profile in PROFILES
    cfg = load_vehicle_config(profile)
    prof = cfg.profile
    mission, where = _realistic_mission(exp.name)
    lim = mission.limits
    if lim is not None and (lim.speed is not None or lim.yaw_rate is not None):
        raise ValueError(f"{where}: reference shaping (limits.speed, limits.yaw_rate) is not flown by batch runs")
    control = resolve_control([*control_layers(exp.spec, profile), mission.control], None, mission.controller,
                              both_loops=True)
    hover = float(cfg.params.get("MPC_THR_HOVER", 0.5))
    g = cond.vehicle.g
    limits = ThrustLimits() if lim is None else lim.thrust_limits(hover, g)
    first = mission.segments[0] if mission.segments else None
    climb = first.altitude if isinstance(first, Takeoff) else 0.0
    x0, y0, z0 = cfg.conditions.initial_position
    att0 = tuple(cfg.conditions.initial_attitude)
    start = (x0, y0, z0 + climb)
    inversion = mission.inversion or exp.spec.inversion
    if inversion != exp.spec.inversion:
        exp = replace(exp, spec=replace(exp.spec, inversion=inversion))
    return Case(exp, profile, control, limits=limits, tilt_max=prof.tilt_max, voltage_limits=prof.voltage_limits,
                ground_z=0.0 if prof.ground else None, initial_position=start, initial_attitude=att0,
                offset=(*start, att0[2]), duration=dur, criteria=criteria,
                wire=Wire(hover=hover, thrust_range=(-1.0, 1.0) if lim is None else lim.normalized_thrust(hover, g))
                if model == "wire" else None,
                max_error=_segment_max_error(mission) if model == "wire" else None).with_designs()


def verdict(criteria: Criteria, diverged, on_ground, window_peak):
    """(stable, settled) boolean arrays from per-run diverged / ended-a-period-on-the-ground flags and the peak
    |r - y| per axis (x, y, z, psi) over the final window, shape (n, 4)."""
    peak = np.asarray(window_peak, float).reshape(-1, len(AXES))
    ok = ~np.asarray(diverged, bool) & ~np.asarray(on_ground, bool)
    with np.errstate(invalid="ignore"):
        stable = ok & np.all(peak < criteria.bound, axis=1)
        settled = stable & np.all(peak <= criteria.tolerance, axis=1)
    return stable, settled

