"""The paper's experiments (Section V) as the controller sees them: reference, length, inversion, laws.

An experiment file (``companion/experiments/<name>.yaml``) states every
assumption the paper leaves open.  Its top-level keys are what the
controllers need (the reference r(t), the run length and IAE window of eq.
(49), eq. (6) as printed or exact, the laws compared, the controller
parameters); its ``conditions:`` block is what the simulated vehicle flies in
(initial state, perturbation, disturbance eq. (50), noise, seed).  The
companion reads only the former, and of ``conditions`` only the initial pose
(the origin of an experiment flown relative to where it starts); the
simulator validates the block (``sim_bridge.experiment``).
"""
from __future__ import annotations

import pathlib
from dataclasses import dataclass
from typing import Any, Mapping

from companion.config import load_mapping, shipped_file
from companion.control.eso import DISCRETIZATIONS
from companion.control.params import CONTROLLER_KINDS, FEEDBACKS, THRUST_ANGLES, ControllerParams
from companion.control.schema import ConfigError, Overrides, build, field
from companion.reference import ReferenceParams

__all__ = ["ExperimentSpec", "Readings", "PID_READINGS", "EXPERIMENT_DIR", "experiment_path", "experiment_spec",
           "load_experiment_spec"]

EXPERIMENT_DIR = pathlib.Path(__file__).parent / "experiments"

# The position-loop PID gains of each reading of Section V, as overrides of the printed ones: none, or
# P_z = 40 (a zero dropped from the printed P_z = 4).
PID_READINGS = {"printed": None, "pz40": {"z": {"kp": 40.0}}}


@dataclass(frozen=True)
class Readings:
    """Readings of what the paper prints ambiguously, the defaults the ones that fit Tables 2-4 best (README,
    "Where we differ from the paper": the fit of every combination, and what each other reading gives).

    ``pid``: the position PID gains as printed, or with P_z = 40 (default).  ``feedback``: the output the GPC law
    of both loops feeds back, the measured y as eq. (28) prints (``measurement``, default) or the ESO estimate z1
    (``estimate``).  ``eso``: the discrete form of the ESOs of eq. (9) in both loops, the forward-Euler one
    (``euler``, default) or the ZOH current observer (``zoh-current``; :mod:`companion.control.eso`).  These three
    are the paper's controller values as this experiment reads them: the layer under an airframe's design (which
    replaces the paper's values), the experiment's ``control:`` and the mission's
    (:func:`companion.flightplan.control_layers`).
    ``angles``: the attitude eq. (4) divides U_z by, U1 = U_z / (cos phi cos theta): the desired angles of eq.
    (5)-(6) just computed (default), the measured ones, or the measured ones with cos phi cos theta floored at
    cos 60 deg (``measured-bounded``: the measured form diverges once the attitude swings past pi/2, see
    ``sim_bridge.experiment``); it is the position loop's ``thrust_angles``.  The noise reading is the vehicle's
    (``conditions.noise.convention``, ``sim_bridge.dynamics.NoiseParams``).
    """

    pid: str = field("pz40", choices=tuple(PID_READINGS), doc="position PID gains: as printed, or P_z = 40")
    feedback: str = field("measurement", choices=FEEDBACKS,
                          doc="output the GPC of both loops feeds back: y as eq. (28) prints, or the ESO estimate z1")
    eso: str = field("euler", choices=DISCRETIZATIONS, doc="discrete ESO form of both loops")
    angles: str = field("desired", choices=THRUST_ANGLES, doc="attitude eq. (4) is evaluated at")

    def overrides(self) -> Overrides[ControllerParams]:
        """The readings (``pid``, ``feedback``, ``eso``, ``angles``) as an override of the paper's values."""
        # The paper softens a reference held over the horizon (eq. (24)): its experiments fly without preview,
        # and its ADRC and PID without feed-forward (eq. (12) as printed).
        loop = {"gpc": {"feedback": self.feedback, "preview": False}, "eso": {"discretization": self.eso}}
        pid = PID_READINGS[self.pid]
        position = {**loop, "thrust_angles": self.angles, "feedforward": False}
        if pid is not None:
            position["pid"] = pid
        return Overrides(ControllerParams, {"position": position, "attitude": loop}, "readings")


@dataclass(frozen=True)
class ExperimentSpec:
    name: str = field("experiment")
    description: str = field("")
    paper_table: int | None = field(None, doc="the paper's table this experiment reproduces (2, 3 or 4)")
    duration: float = field(10.0, gt=0, le=3600, doc="run length and IAE window of eq. (49), s")
    reference: ReferenceParams = field(default_factory=ReferenceParams)
    inversion: str = field("paper", choices=("paper", "exact"), doc="eq. (6) as printed, or the exact inverse of eq. (3)")
    controllers: tuple[str, ...] = ("pid", "adrc", "adrc-gpc")
    control: Overrides[ControllerParams] | None = field(None, doc="controller parameters over the paper's values")
    readings: Readings = field(default_factory=Readings, doc="readings of what the paper prints ambiguously")
    conditions: dict[str, Any] = field(default_factory=dict,
                                       doc="the simulated vehicle's conditions (the companion reads only the initial pose)")

    def __post_init__(self):
        for c in self.controllers:
            if c not in CONTROLLER_KINDS:
                raise ConfigError("", "controllers", f"value {c!r} not allowed; allowed one of {', '.join(CONTROLLER_KINDS)}")

    @property
    def initial_position(self) -> tuple[float, float, float]:
        """Where the experiment starts (its ``conditions.initial_position``): the origin of a relative flight."""
        return self._start("initial_position")

    @property
    def initial_attitude(self) -> tuple[float, float, float]:
        return self._start("initial_attitude")

    def _start(self, key: str) -> tuple[float, float, float]:
        v = self.conditions.get(key, (0.0, 0.0, 0.0))
        if not (isinstance(v, (list, tuple)) and len(v) == 3
                and all(isinstance(c, (int, float)) and not isinstance(c, bool) for c in v)):
            raise ConfigError("", f"conditions.{key}", f"expected a list of 3 numbers, got {v!r}")
        return tuple(float(c) for c in v)

    def controller_params(self) -> ControllerParams:
        """The paper's values in this experiment's readings, with its ``control:`` applied."""
        base = self.readings.overrides().apply(ControllerParams())
        return self.control.apply(base) if self.control is not None else base


def experiment_path(name_or_path: str) -> pathlib.Path:
    """A shipped experiment by name (``setpoint``, ``disturbance``, ``circle``) or a YAML path."""
    return shipped_file(name_or_path, EXPERIMENT_DIR, "experiment")


def experiment_spec(data: Mapping[str, Any], where: str = "", prefix: str = "") -> ExperimentSpec:
    """Validate an experiment mapping (as read from its file or from a run plan)."""
    return build(ExperimentSpec, data, where, prefix)


def load_experiment_spec(name_or_path: str) -> ExperimentSpec:
    p = experiment_path(name_or_path)
    return experiment_spec(load_mapping(p), str(p))
