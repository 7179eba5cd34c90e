"""The conditions a simulated vehicle flies in: one shape for experiments and vehicle configurations.

``VehicleConditions`` is the ``conditions:`` block of an experiment file
(``companion/experiments/*.yaml``, Section V of the paper) and of a vehicle
profile or ``--config`` file (``sim_bridge/profiles/*.yaml``): the initial
state, the true vehicle (Table 1), its perturbation from the nominal one
(Section V-B), the disturbances of eq. (50), the measurement noise, the wind
(:mod:`sim_bridge.wind`), what the estimator publishes (:mod:`sim_bridge.estimator`), the RK4 step and
the noise seed.  ``launch`` hands an experiment's block to the
vehicle unchanged.
"""
from __future__ import annotations

from dataclasses import dataclass

from companion.control.schema import field
from sim_bridge.dynamics import DisturbanceParams, NoiseParams, Perturbation, QuadrotorParams
from sim_bridge.estimator import EstimatorParams
from sim_bridge.wind import WindParams

__all__ = ["VehicleConditions", "check_control_period"]


@dataclass(frozen=True)
class VehicleConditions:
    initial_position: tuple[float, float, float] = field((0.0, 0.0, 0.0), doc="m, paper frame (x North, y West, z Up)")
    initial_attitude: tuple[float, float, float] = field((0.0, 0.0, 0.0), doc="rad, ZYX Euler (phi, theta, psi)")
    vehicle: QuadrotorParams = field(default_factory=QuadrotorParams)
    perturbation: Perturbation = field(default_factory=Perturbation)
    disturbance: DisturbanceParams = field(default_factory=DisturbanceParams)
    noise: NoiseParams = field(default_factory=NoiseParams)
    wind: WindParams = field(default_factory=WindParams, doc="mean wind, 1-cosine gust, Dryden turbulence "
                                                             "(sim_bridge.wind); acts through a rotor airframe's drag")
    estimator: EstimatorParams = field(default_factory=EstimatorParams,
                                       doc="the published state's latency, rates and errors (sim_bridge.estimator)")
    physics_dt: float = field(0.001, gt=0, le=0.05, doc="RK4 step, s; the control period must be a whole multiple")
    seed: int = field(0, ge=0, doc="measurement-noise seed")


def check_control_period(T: float, physics_dt: float, over_the_wire: bool = True, latency: float | None = None) -> None:
    """The control period must be a whole number of physics steps and, flown over MAVLink, of
    milliseconds (lockstep matches a setpoint to its state by time_boot_ms); the estimator's ``latency`` (when
    given) a whole number of periods."""
    from companion.control.schema import ConfigError
    steps = T / physics_dt
    if abs(steps - round(steps)) > 1e-9 or round(steps) < 1:
        raise ConfigError("", "conditions.physics_dt", f"value {physics_dt} does not divide the control period "
                          f"T={T}; allowed: T / physics_dt a whole number")
    if latency is not None and abs(latency / T - round(latency / T)) > 1e-9:
        raise ConfigError("", "conditions.estimator.latency", f"value {latency} is not a whole number of control "
                          f"periods of T={T}; allowed: a multiple of T")
    if over_the_wire and abs(T * 1e3 - round(T * 1e3)) > 1e-6:
        raise ConfigError("", "control.T", f"value {T} is not a whole number of milliseconds; setpoints are "
                          "matched to their state by time_boot_ms (ms)")
