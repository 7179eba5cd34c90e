"""Vehicle profiles and the vehicle configuration file.

A profile (``sim_bridge/profiles/<name>.yaml``) and the optional
``--config vehicle.yaml`` have the same shape, :class:`VehicleConfig`; the
config file is merged key by key over the profile and the result validated
once.  Its ``conditions:`` block (initial state, Table 1 vehicle,
perturbation of Section V-B, disturbance of eq. (50), noise, seed) is
:class:`sim_bridge.conditions.VehicleConditions`, the same block an
experiment file has.  A run plan written by ``launch`` carries the whole
resolved configuration in its ``vehicle`` block (:func:`vehicle_config_from_mapping`).

``paper``: eq. (1)-(2) as written: no actuator limits, reverse thrust, a
large thrust authority (MPC_THR_HOVER 0.05: U1_max = g / 0.05 = 196 m/s^2;
the paper's ADRC-GPC set-point run commands U1 down to about -130 m/s^2 in
the circle experiment, so 0.1 would not fit the -1..1 wire range), no
ground; while disarmed the physics is frozen at the initial state, so an
experiment starts from it at rest when the vehicle arms.
``realistic``: thrust 0..1 with hover at 0.5, rotor voltages of eq. (2)
clipped to 0..V_max (V_max = full thrust), tilt limit, a ground plane with
landed state, takeoff, landing and auto-disarm.
``x500``: PX4's x500 (``companion/frames/x500.yaml``, ``profile.airframe``) on the rigid-body physics of
:mod:`sim_bridge.rotorcraft`, with PX4's own inner loops (``profile.inner_loop: px4``) at 1 kHz.
"""
from __future__ import annotations

import pathlib
from dataclasses import dataclass
from typing import Any, Mapping

from companion.config import load_mapping
from companion.control.params import AttitudeLoopParams
from companion.control.schema import ConfigError, Overrides, build, field
from companion.mission import PROFILES
from sim_bridge.conditions import VehicleConditions
from sim_bridge.wind import NO_AIRSPEED, WIND_PARAMS

__all__ = ["VehicleProfile", "HomeParams", "VehicleConfig", "PROFILE_DIR", "PROFILES", "load_vehicle_config",
           "load_profile_data", "vehicle_config_from_mapping", "merge", "check_profile"]

PROFILE_DIR = pathlib.Path(__file__).parent / "profiles"


@dataclass(frozen=True)
class VehicleProfile:
    """What the vehicle allows and models, beyond eq. (1)-(2)."""

    reverse_thrust: bool = field(False, doc="SET_ATTITUDE_TARGET thrust -1..1 instead of 0..1")
    voltage_limits: tuple[float, float] | None = field(None, doc="rotor voltage range of eq. (2), V; null = none")
    tilt_max: float | None = field(None, gt=0, le=1.57, doc="largest roll/pitch set-point, rad; null = none")
    ground: bool = field(False, doc="ground plane at z = 0 with landed detection and auto-disarm")
    freeze_disarmed: bool = field(False, doc="hold the physics at the initial state while disarmed")
    airframe: str | None = field(None, doc="airframe name (companion/frames) or file; null: eq. (1)-(2) with "
                                 "conditions.vehicle (the paper's)")
    inner_loop: str = field("own", choices=("own", "px4"),
                            doc="own: the attitude law of ATT_CTRL (the paper's laws); px4: PX4's attitude P and "
                                "rate PID with its filters and allocator (needs an airframe of model rotors)")
    inner_loop_rate: float = field(1000.0, gt=0, le=8000, doc="Hz at which PX4's inner loops run (inner_loop: px4)")
    position_preview: bool = field(False, doc="the built-in position loop's GPC previews a velocity or trajectory "
                                   "set-point's shaped reference over its horizon (followed without the GPC's "
                                   "ramp lag; a velocity set-point's jerk-limited ramp, MPC_JERK_MAX)")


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
    attitude: Overrides[AttitudeLoopParams] | None = field(
        None, doc="the vehicle's own attitude loop, over the profile's shipped design (companion/airframes); "
                  "partial: what it gives wins")
    params: dict[str, float] = field(default_factory=dict, doc="parameter values (PX4 names) at start")
    param_file: str | None = field(None, doc="YAML file that parameter changes persist to (read at start)")

    def __post_init__(self):
        prof = self.profile
        if prof.airframe is not None:
            from companion.airframe import load_airframe
            frame = load_airframe(prof.airframe)
            if frame.model != "rotors":
                raise ConfigError("", "profile.airframe", f"{prof.airframe!r} is model {frame.model}: give no airframe "
                                  "for the paper's eq. (1)-(2) (conditions.vehicle)")
            if prof.voltage_limits is not None:
                raise ConfigError("", "profile.voltage_limits", "a rotor airframe has no voltages: give null (its "
                                  "rotors' speed range limits it)")
        elif prof.inner_loop == "px4":
            raise ConfigError("", "profile.inner_loop", "px4 needs a rotor airframe (profile.airframe)")
        elif not self.conditions.wind.calm:
            raise ConfigError("", "conditions.wind", NO_AIRSPEED)
        else:
            for name in WIND_PARAMS:
                if self.params.get(name):
                    raise ConfigError("", f"params.{name}", NO_AIRSPEED)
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


def check_profile(name: str, where: str = "--profile", key: str = "") -> str:
    """``name`` if it is a shipped profile, else a one-line ConfigError naming ``where`` (and ``key``)."""
    if name not in PROFILES or not (PROFILE_DIR / f"{name}.yaml").exists():
        raise ConfigError(where, key, f"unknown profile {name!r}; allowed one of {', '.join(PROFILES)}")
    return name


def load_profile_data(profile: str) -> dict:
    """A shipped profile's mapping (parsed once)."""
    return load_mapping(PROFILE_DIR / f"{check_profile(profile)}.yaml")


def vehicle_config_from_mapping(data: Mapping[str, Any], where: str, prefix: str = "") -> VehicleConfig:
    return build(VehicleConfig, data, where, prefix)


def load_vehicle_config(profile: str = "realistic", config_path: str | None = None,
                        seed: int | None = None) -> VehicleConfig:
    """The profile, with ``config_path`` merged over it and ``seed`` over the conditions' seed, validated once
    (errors name the user's file when there is one)."""
    data = load_profile_data(profile)
    where = str(PROFILE_DIR / f"{profile}.yaml")
    if config_path is not None:
        data = merge(data, load_mapping(config_path))
        where = str(config_path)
    if seed is not None:
        data = merge(data, {"conditions": {"seed": seed}})
    return build(VehicleConfig, data, where)
