"""Airframes: one physical description of a multirotor, read by the tuner and by the vehicle.

A shipped airframe is ``companion/frames/<name>.yaml`` (``paper``, ``x500``); any other path to a file of
the same shape works wherever a name does.  Two models:

* ``eq2``: the paper's vehicle, eq. (1)-(2) with Table 1's values: rotor *voltages* V_i give lift
  k_a V_i and torque k_c V_i, and eq. (2) ignores the arm length (the vehicle integrates
  ``sim_bridge.dynamics``; the file documents the values it flies, :data:`PAPER_TABLE1`).
* ``rotors``: a rigid body with rotors, as PX4's Gazebo models and gz-sim's MulticopterMotorModel
  describe one: each rotor at (x, y) in the FRD body frame spins one way; its speed follows the
  command with a first-order lag (time constant up or down), its thrust is k_f w^2 along -z and its
  drag moment k_m k_f w^2 about z (positive for a rotor turning counter-clockwise seen from above, as
  PX4's CA_ROTORn_KM).  The motor command u in [0, 1] sets w = u w_max (PX4's actuator output mapped
  linearly to rotor speed, as the gz bridge's SIM_GZ_EC_MAX does), so thrust is quadratic in u.

Everything derived from the file is computed here once: total thrust range in newtons, hover throttle
(PX4's MPC_THR_HOVER for the airframe), the control effectiveness matrix (torque and thrust per rotor
thrust, PX4's ActuatorEffectivenessRotors) and the angular authority per axis.
"""
from __future__ import annotations

import functools
import math
import pathlib
from dataclasses import dataclass

from companion.config import load_mapping, shipped_file
from companion.control.portable import add_up
from companion.control.schema import ConfigError, build, field

__all__ = ["Rotor", "AllocationRotor", "Airframe", "FRAME_DIR", "AIRFRAMES", "load_airframe", "PAPER_TABLE1", "MODELS"]

FRAME_DIR = pathlib.Path(__file__).resolve().parent / "frames"
AIRFRAMES = ("paper", "x500")
MODELS = ("eq2", "rotors")

# Table 1 of the paper and the k_a the project assumes (sim_bridge.dynamics.QuadrotorParams' defaults).
PAPER_TABLE1 = {"m": 2.0, "kf": 0.012, "Jx": 1.25, "Jy": 1.25, "Jz": 2.5, "ka": 1.0, "kc": 0.035, "l": 0.35}


@dataclass(frozen=True)
class Rotor:
    """One rotor: position in the FRD body frame (m) and spin direction seen from above."""

    x: float = field(doc="forward, m")
    y: float = field(doc="right, m")
    z: float = field(0.0, doc="down, m (does not enter the torque of a thrust along -z)")
    direction: str = field("ccw", choices=("ccw", "cw"), doc="spin seen from above")

    @property
    def km_sign(self) -> float:
        """+1 counter-clockwise (a yaw-right reaction moment in FRD), -1 clockwise."""
        return 1.0 if self.direction == "ccw" else -1.0


@dataclass(frozen=True)
class AllocationRotor:
    """What the flight stack's allocator is told of one rotor (PX4's CA_ROTORn_PX, _PY, _KM), FRD."""

    px: float = field(doc="forward, m")
    py: float = field(doc="right, m")
    km: float = field(doc="moment coefficient, positive counter-clockwise")


@dataclass(frozen=True)
class Airframe:
    name: str = field("airframe")
    description: str = field("")
    model: str = field("rotors", choices=MODELS, doc="eq2: the paper's eq. (1)-(2); rotors: rigid body with rotors")
    mass: float = field(2.0, gt=0, doc="kg")
    inertia: tuple[float, float, float] = field((0.0217, 0.0217, 0.04), doc="principal inertia Jxx, Jyy, Jzz, kg m^2")
    rotors: tuple[Rotor, ...] = field((), doc="rotors (model rotors), FRD body frame")
    motor_constant: float = field(8.54858e-06, gt=0, doc="thrust per rotor speed squared k_f, N s^2 / rad^2")
    moment_constant: float = field(0.016, ge=0, doc="drag moment per thrust k_m, m")
    max_rotor_speed: float = field(1000.0, gt=0, doc="rotor speed at full command, rad/s")
    min_rotor_speed: float = field(0.0, ge=0, doc="rotor speed at zero command while armed, rad/s (idle)")
    time_constant_up: float = field(0.0125, gt=0, le=1.0, doc="rotor speed lag when speeding up, s")
    time_constant_down: float = field(0.025, gt=0, le=1.0, doc="rotor speed lag when slowing down, s")
    thrust_min: float = field(0.0, ge=0, lt=1, doc="lowest collective thrust in flight, normalized (PX4's MPC_THR_MIN)")
    drag: tuple[float, float, float] = field((0.0, 0.0, 0.0), doc="linear body drag per axis (FRD), N / (m/s)")
    quadratic_drag: tuple[float, float, float] = field((0.0, 0.0, 0.0), doc="quadratic body drag per axis (FRD), "
                                                                           "N / (m/s)^2: -c v |v| on the airspeed")
    rotor_drag: float = field(0.0, ge=0, doc="rotor (induced) drag per rotor, N / (m/s) / (rad/s): the force "
                                             "-|w_i| c v_perp on the airspeed across the rotor's axis (gz-sim "
                                             "MulticopterMotorModel's rotorDragCoefficient)")
    allocation: tuple[AllocationRotor, ...] = field((), doc="the allocator's rotor geometry (PX4's CA_ROTORn_*); "
                                                    "empty: the rotors' own")
    # eq2: the paper's Table 1 (rotor voltages; see the module docstring)
    air_resistance: float = field(0.012, ge=0, doc="eq2: k_f of eq. (1), the drag of every axis")
    lift_per_volt: float = field(1.0, gt=0, doc="eq2: k_a, N/V")
    torque_per_volt: float = field(0.035, gt=0, doc="eq2: k_c, N m/V")
    arm: float = field(0.35, gt=0, doc="eq2: arm length l, m (unused by eq. (2))")

    def __post_init__(self):
        if self.model == "rotors":
            if len(self.rotors) < 4:
                raise ConfigError("", "rotors", f"{len(self.rotors)} rotors; a multirotor needs at least 4")
            if self.allocation and len(self.allocation) != len(self.rotors):
                raise ConfigError("", "allocation", f"{len(self.allocation)} entries for {len(self.rotors)} rotors")
            if not self.min_rotor_speed < self.max_rotor_speed:
                raise ConfigError("", "min_rotor_speed", f"value {self.min_rotor_speed} must be below max_rotor_speed "
                                  f"{self.max_rotor_speed}")
            if any(v <= 0 for v in self.inertia):
                raise ConfigError("", "inertia", f"value {list(self.inertia)} must be positive on every axis")
            if _rank(self.effectiveness) < 4 or _rank(self.allocator_effectiveness) < 4:
                raise ConfigError("", "rotors", "the rotors cannot produce roll, pitch, yaw and thrust independently "
                                  "(the effectiveness matrix has rank < 4): check positions and spin directions")

    # ------------------------------------------------------------------ derived quantities
    @property
    def max_rotor_thrust(self) -> float:
        """N per rotor at full command."""
        return self.motor_constant * self.max_rotor_speed ** 2

    @property
    def max_thrust(self) -> float:
        """N, all rotors at full command."""
        return self.max_rotor_thrust * len(self.rotors)

    def rotor_speed(self, u: float) -> float:
        """Rotor speed commanded by motor command u in [0, 1] while armed (linear, as PX4's ESC output mapping)."""
        return self.min_rotor_speed + (self.max_rotor_speed - self.min_rotor_speed) * u

    def hover_throttle(self, g: float) -> float:
        """The motor command (= normalized collective thrust) that hovers: k_f w(u)^2 per rotor carries m g."""
        w = math.sqrt(self.mass * g / (len(self.rotors) * self.motor_constant))
        return (w - self.min_rotor_speed) / (self.max_rotor_speed - self.min_rotor_speed)

    def thrust_slope(self, u: float) -> float:
        """d(thrust) / d(command) of one rotor at command u, N: 2 k_f w(u) (w_max - w_min)."""
        return 2 * self.motor_constant * self.rotor_speed(u) * (self.max_rotor_speed - self.min_rotor_speed)

    @property
    def thrust_range(self) -> tuple[float, float]:
        """Total thrust (N) at zero and at full command."""
        n, kf = len(self.rotors), self.motor_constant
        return n * kf * self.min_rotor_speed ** 2, n * kf * self.max_rotor_speed ** 2

    @functools.cached_property
    def effectiveness(self) -> tuple[tuple[float, ...], ...]:
        """4 x n: roll, pitch, yaw moment (FRD, N m) and thrust (N, along -z) per newton of each rotor's thrust."""
        rows = ([-r.y for r in self.rotors], [r.x for r in self.rotors],
                [r.km_sign * self.moment_constant for r in self.rotors], [1.0] * len(self.rotors))
        return tuple(tuple(float(v) for v in row) for row in rows)

    @functools.cached_property
    def allocator_effectiveness(self) -> tuple[tuple[float, ...], ...]:
        """The same matrix as the allocator sees it (``allocation`` if given, else the rotors' geometry)."""
        if not self.allocation:
            return self.effectiveness
        a = self.allocation
        rows = ([-r.py for r in a], [r.px for r in a], [r.km for r in a], [1.0] * len(a))
        return tuple(tuple(float(v) for v in row) for row in rows)

    def angular_authority(self) -> tuple[float, float, float]:
        """The largest angular acceleration per axis (rad/s^2) from hover thrust with the rest of the range."""
        B = self.effectiveness
        f = self.max_rotor_thrust
        return tuple(add_up(abs(v) for v in B[i]) * f / 2 / self.inertia[i] for i in range(3))


def _rank(rows) -> int:
    import numpy as np
    return int(np.linalg.matrix_rank(np.asarray(rows, float), tol=1e-9))


def load_airframe(name_or_path: str) -> Airframe:
    """A shipped airframe by name or a YAML file of the same shape, validated (one-line ConfigError)."""
    path = shipped_file(name_or_path, FRAME_DIR, "airframe")
    return _load(str(path))


@functools.lru_cache(maxsize=16)
def _load(path: str) -> Airframe:
    return build(Airframe, load_mapping(path), path)
