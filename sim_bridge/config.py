"""Vehicle profiles and the vehicle configuration file (DESIGN.md section 6).

A profile (``sim_bridge/profiles/<name>.yaml``) and the optional
``--config vehicle.yaml`` have the same shape, :class:`VehicleConfig`; the
config file is merged key by key over the profile and the result validated
once.  The physics dataclasses (vehicle constants of Table 1, the
perturbation of Section V-B, the disturbance of eq. (50), the measurement
noise) are those of :mod:`sim_bridge.dynamics`.

``paper``: eq. (1)-(2) as written: no actuator limits, reverse thrust, a
large thrust authority (MPC_THR_HOVER 0.05: U1_max = g / 0.05 = 196 m/s^2;
the paper's ADRC-GPC set-point run commands U1 down to about -130 m/s^2 in
the circle experiment, so 0.1 would not fit the -1..1 wire range), no
ground; while disarmed the physics is frozen at the initial state, so an
experiment starts from it at rest when the vehicle arms.
``realistic``: thrust 0..1 with hover at 0.5, rotor voltages of eq. (2)
clipped to 0..V_max (V_max = full thrust), tilt limit, a ground plane with
landed state, takeoff, landing and auto-disarm.
"""
from __future__ import annotations

import pathlib
from dataclasses import dataclass
from typing import Any, Mapping

from companion.control.params import AttitudeLoopParams
from companion.control.schema import ConfigError, build, field, load_yaml
from sim_bridge.conditions import VehicleConditions

__all__ = ["VehicleProfile", "HomeParams", "VehicleConfig", "PROFILE_DIR", "PROFILES", "load_vehicle_config",
           "merge"]

PROFILE_DIR = pathlib.Path(__file__).parent / "profiles"
PROFILES = ("paper", "realistic")


@dataclass(frozen=True)
class VehicleProfile:
    """What the vehicle allows and models, beyond eq. (1)-(2)."""

    reverse_thrust: bool = field(False, doc="SET_ATTITUDE_TARGET thrust -1..1 instead of 0..1")
    voltage_limits: tuple[float, float] | None = field(None, doc="rotor voltage range of eq. (2), V; null = none")
    tilt_max: float | None = field(None, gt=0, le=1.57, doc="largest roll/pitch set-point, rad; null = none")
    ground: bool = field(False, doc="ground plane at z = 0 with landed detection and auto-disarm")
    freeze_disarmed: bool = field(False, doc="hold the physics at the initial state while disarmed")


@dataclass(frozen=True)
class HomeParams:
    """Geodetic position of the local origin (x = y = z = 0): HOME_POSITION and GLOBAL_POSITION_INT."""

    lat: float = field(47.397742, ge=-90, le=90, doc="deg")
    lon: float = field(8.545594, ge=-180, le=180, doc="deg")
    alt: float = field(488.0, ge=-500, le=9000, doc="m AMSL")


@dataclass(frozen=True)
class VehicleConfig:
    name: str = field("vehicle")
    profile: VehicleProfile = field(default_factory=VehicleProfile)
    conditions: VehicleConditions = field(default_factory=VehicleConditions,
                                          doc="initial state, true vehicle, perturbation, disturbance, noise, seed")
    home: HomeParams = field(default_factory=HomeParams)
    lockstep_timeout: float = field(1.0, gt=0, le=60, doc="wall-clock wait for the setpoint stamped t, s")
    freewheel_speed: float = field(1.0, gt=0, le=100, doc="sim seconds per wall second while not locked to a companion")
    attitude: AttitudeLoopParams = field(default_factory=AttitudeLoopParams,
                                         doc="the airframe's attitude loop, used when no --params file is given")
    params: dict[str, float] = field(default_factory=dict, doc="parameter values (PX4 names) at start")
    param_file: str | None = field(None, doc="YAML file that parameter changes persist to (read at start)")

    def __post_init__(self):
        vl = self.profile.voltage_limits
        if vl is not None and not vl[0] < vl[1]:
            raise ConfigError("", "profile.voltage_limits", f"value {list(vl)} must be [V_min, V_max] with V_min < V_max")


def merge(base: Any, over: Any) -> Any:
    """Deep merge of plain mappings: ``over`` wins; lists and scalars are replaced."""
    if isinstance(base, Mapping) and isinstance(over, Mapping):
        out = dict(base)
        for k, v in over.items():
            out[k] = merge(base[k], v) if k in base else v
        return out
    return over


def profile_path(name: str) -> pathlib.Path:
    p = PROFILE_DIR / f"{name}.yaml"
    if name not in PROFILES or not p.exists():
        raise ConfigError("--profile", "", f"unknown profile {name!r}; allowed one of {', '.join(PROFILES)}")
    return p


def load_vehicle_config(profile: str = "realistic", config_path: str | None = None,
                        seed: int | None = None) -> VehicleConfig:
    """The profile, with ``config_path`` merged over it, validated; ``seed`` overrides the file's."""
    ppath = profile_path(profile)
    data = load_yaml(ppath) or {}
    where = str(ppath)
    if not isinstance(data, Mapping):
        raise ConfigError(where, "", "expected a mapping")
    if config_path is not None:
        over = load_yaml(config_path)
        if over is None:
            over = {}
        if not isinstance(over, Mapping):
            raise ConfigError(str(config_path), "", f"expected a mapping, got {over!r}")
        # Validate the user's file on its own first, so errors name it.
        build(VehicleConfig, merge(data, over), str(config_path))
        data = merge(data, over)
        where = str(config_path)
    if seed is not None:
        data = merge(data, {"conditions": {"seed": seed}})
    return build(VehicleConfig, data, where)
