"""The vehicle's parameters, as the MAVLink parameter protocol exposes them (PX4 names, <= 16 chars).

Every parameter has a type (REAL32 or INT32; INT32 travels bytewise in the
float field, as PX4 does), a default and a range.  The attitude-loop
parameters map onto :class:`companion.control.params.AttitudeLoopParams`
(the laws of Section III: ESO eq. (8)-(11), ADRC eq. (12), GPC eq. (23)-(28),
PID), and their ranges are that dataclass's own field limits, so the file
and the wire accept the same values.  The fields no parameter maps (the
GPC's feedback of eq. (28) and its constraints) keep the configured loop's.

:class:`ParamStore` holds the values, checks a set (range, type, and the
cross-field rule Nu <= N by building the dataclass), and persists changes to
an optional YAML file from a writer thread (never in the control period).
"""
from __future__ import annotations

import dataclasses
import math
import os
import pathlib
import struct
import threading
import time
from dataclasses import dataclass, replace

import yaml
from mavlink_defs import adrc_sitl as mavlink

from companion.control.params import CONTROLLER_KINDS, AttitudeLoopParams
from companion.control.px4 import Px4InnerParams
from companion.control.eso import DISCRETIZATIONS
from companion.config import load_yaml
from companion.control.schema import ConfigError, build

__all__ = ["ParamSpec", "ParamStore", "PARAM_SPECS", "PX4_INNER_PARAMS", "AIRFRAME_PARAMS", "ATT_CTRL_KINDS",
           "encode_value", "decode_value"]

# N Nu of an attitude GPC designed within one control period (200 x 20: 0.7 ms; 1000 x 200: 10 ms; the
# vehicle designs larger ones on a worker thread: 5000 x 2000 takes 0.5 s).
SYNC_DESIGN_MAX = 40_000

REAL32, INT32 = mavlink.MAV_PARAM_TYPE_REAL32, mavlink.MAV_PARAM_TYPE_INT32
# Integer types a client may send an INT32 parameter in: all travel bytewise in the float field.
_BYTEWISE_INTS = frozenset({INT32, mavlink.MAV_PARAM_TYPE_UINT8, mavlink.MAV_PARAM_TYPE_INT8,
                            mavlink.MAV_PARAM_TYPE_UINT16, mavlink.MAV_PARAM_TYPE_INT16, mavlink.MAV_PARAM_TYPE_UINT32})
ATT_CTRL_KINDS = CONTROLLER_KINDS  # index = ATT_CTRL value (adrc_sitl.xml ADRC_ATT_CONTROLLER)


@dataclass(frozen=True)
class ParamSpec:
    name: str
    type: int
    default: float
    min: float
    max: float
    doc: str
    path: tuple[str, ...] | None = None   # attribute path in AttitudeLoopParams
    min_open: bool = False                  # min is exclusive (a "> 0" limit)
    max_open: bool = False


def _meta(path):
    obj = AttitudeLoopParams()
    for p in path[:-1]:
        obj = getattr(obj, p)
    f = {f.name: f for f in dataclasses.fields(type(obj))}[path[-1]]
    return f.metadata, getattr(obj, path[-1])


def _att(name, path, doc, typ=REAL32):
    meta, default = _meta(path)
    lo = meta.get("ge") if meta.get("ge") is not None else meta.get("gt")
    hi = meta.get("le") if meta.get("le") is not None else meta.get("lt")
    return ParamSpec(name, typ, float(default), -1e9 if lo is None else float(lo), 1e9 if hi is None else float(hi),
                     doc, path, min_open=meta.get("gt") is not None, max_open=meta.get("lt") is not None)


def _specs() -> tuple[ParamSpec, ...]:
    R, I = REAL32, INT32
    s = [
        ParamSpec("MPC_THR_HOVER", R, 0.5, 0.01, 0.9, "hover thrust: normalized thrust = U1 MPC_THR_HOVER / g"),
        # The built-in position loop's limits on a profile with limits (the realistic missions' own values).
        ParamSpec("MPC_THR_MAX", R, 0.8, 0.1, 1.0, "collective thrust limit of the built-in position loop "
                  "(normalized; the rest is left to the attitude loop's torques)"),
        ParamSpec("MPC_TILTMAX_AIR", R, 11.5, 1.0, 85.0, "tilt limit of the built-in position loop, deg"),
        ParamSpec("MPC_ACC_HOR", R, 1.0, 0.1, 15.0, "acceleration of the built-in position loop's reference, m/s^2"),
        # PX4's jerk limit of its trajectory generator (default 8); the realistic airframe's position loop is lightly
        # damped, and a velocity set-point's acceleration step rings it (README, "Tracking a known reference").
        ParamSpec("MPC_JERK_MAX", R, 1.0, 0.5, 500.0, "jerk of a velocity set-point's reference, m/s^3"),
        ParamSpec("MPC_LAND_SPEED", R, 0.7, 0.1, 5.0, "descent speed in land mode, m/s"),
        ParamSpec("MPC_TKO_SPEED", R, 1.5, 0.1, 5.0, "climb speed in takeoff mode, m/s"),
        ParamSpec("MPC_XY_CRUISE", R, 2.0, 0.1, 20.0, "horizontal speed in return and mission modes, m/s"),
        ParamSpec("MPC_Z_V_AUTO_UP", R, 1.5, 0.1, 8.0, "climb speed in mission mode, m/s"),
        ParamSpec("MPC_Z_V_AUTO_DN", R, 1.0, 0.1, 4.0, "descent speed in mission mode, m/s"),
        # Yaw in the auto modes and for position set-points, within what the realistic airframe's yaw loop
        # follows (its rotors' yaw torque is small: the step mission limits the companion's yaw the same way).
        ParamSpec("MPC_YAWRAUTO_MAX", R, 28.0, 1.0, 360.0, "yaw rate in the auto modes, deg/s"),
        ParamSpec("MPC_YAWRAUTO_ACC", R, 6.0, 0.5, 360.0, "yaw acceleration in the auto modes, deg/s^2"),
        ParamSpec("NAV_ACC_RAD", R, 2.0, 0.05, 200.0, "waypoint acceptance radius (horizontal), m"),
        ParamSpec("NAV_MC_ALT_RAD", R, 0.8, 0.05, 10.0, "waypoint acceptance altitude band, m"),
        ParamSpec("MIS_YAW_ERR", R, 12.0, 0.0, 90.0, "heading error within which a waypoint with a yaw is reached, deg"),
        ParamSpec("MIS_TAKEOFF_ALT", R, 2.5, 0.2, 100.0, "takeoff altitude above home, m"),
        ParamSpec("COM_OF_LOSS_T", R, 1.0, 0.0, 60.0, "offboard signal timeout, s of simulation time"),
        ParamSpec("COM_OBL_RC_ACT", I, 0, 0, 7, "offboard loss action: 0 Position, 1 Altitude, 2 Stabilized, "
                  "3 Return, 4 Land, 5 Hold, 6 Terminate, 7 Disarm"),
        ParamSpec("COM_FAIL_ACT_T", R, 5.0, 0.0, 25.0, "hold this long before the failsafe action, s"),
        ParamSpec("COM_DISARM_LAND", R, 2.0, -1.0, 20.0, "disarm this long after landing, s (-1: never)"),
        ParamSpec("COM_DISARM_PRFLT", R, 10.0, -1.0, 60.0, "disarm if no takeoff this long after arming, s (-1: never)"),
        ParamSpec("BAT_LOW_THR", R, 0.15, 0.12, 0.5, "battery low threshold (fraction)"),
        ParamSpec("BAT_CRIT_THR", R, 0.07, 0.05, 0.5, "battery critical threshold (fraction)"),
        ParamSpec("BAT_EMERGEN_THR", R, 0.05, 0.03, 0.5, "battery emergency threshold (fraction)"),
        # PX4 SIH's wind (simulator_sih's sih_params.yaml): the mean wind of a rotor airframe, live.  The vehicle
        # starts them at its configured wind (conditions.wind); a set replaces the mean from the next period.
        ParamSpec("SIH_WIND_N", R, 0.0, -100.0, 100.0, "wind velocity from north direction, m/s (rotor airframes)"),
        ParamSpec("SIH_WIND_E", R, 0.0, -100.0, 100.0, "wind velocity from east direction, m/s (rotor airframes)"),
        # And SIH's airframe (the same file): what the vehicle flies, read-only here (the profile sets it), so that
        # a companion can turn its observers' disturbance into newtons (ADRC_ESO_STATE.disturbance).
        ParamSpec("SIH_MASS", R, 1.0, 0.0, 1e6, "vehicle mass, kg (the simulated airframe's, read-only)",
                  min_open=True),
        ParamSpec("SIH_IXX", R, 0.025, 0.0, 1e6, "vehicle inertia about X axis, kg m^2 (read-only)", min_open=True),
        ParamSpec("SIH_IYY", R, 0.025, 0.0, 1e6, "vehicle inertia about Y axis, kg m^2 (read-only)", min_open=True),
        ParamSpec("SIH_IZZ", R, 0.030, 0.0, 1e6, "vehicle inertia about Z axis, kg m^2 (read-only)", min_open=True),
        ParamSpec("ATT_CTRL", I, 0, 0, len(ATT_CTRL_KINDS) - 1,
                  "attitude law: 0 ADRC-GPC, 1 ADRC, 2 PID", ("controller",)),
        _att("ATT_ESO_WO", ("eso", "omega_o"), "attitude ESO bandwidth, rad/s (eq. 11)"),
        _att("ATT_ESO_B0", ("eso", "b0"), "attitude ESO input gain b0 (eq. 7)"),
        ParamSpec("ATT_ESO_DISC", I, 0, 0, len(DISCRETIZATIONS) - 1, "ESO discretization: 0 ZOH current, 1 Euler",
                  ("eso", "discretization")),
        _att("ATT_ADRC_WC", ("adrc", "omega_c"), "attitude ADRC controller bandwidth, rad/s"),
        _att("ATT_GPC_N", ("gpc", "N"), "attitude GPC prediction horizon N", I),
        _att("ATT_GPC_NU", ("gpc", "Nu"), "attitude GPC control horizon Nu <= N", I),
        _att("ATT_GPC_LAM", ("gpc", "lam"), "attitude GPC control weighting lambda (eq. 23)"),
        _att("ATT_GPC_ALPHA", ("gpc", "alpha"), "attitude GPC reference softening alpha (eq. 24)"),
    ]
    for axis, key in (("R", "phi"), ("P", "theta"), ("Y", "psi")):
        for g in ("kp", "ki", "kd"):
            spec = _att(f"ATT_PID_{axis}_{g[1].upper()}", ("pid", key, g), f"attitude PID {key} {g}")
            s.append(dataclasses.replace(spec, min=-1e6, max=1e6))
    # PX4's own inner loops (a profile with ``inner_loop: px4``): mc_att_control, mc_rate_control, the gyro filters.
    for f in dataclasses.fields(Px4InnerParams):
        meta = f.metadata
        lo = meta.get("ge") if meta.get("ge") is not None else meta.get("gt")
        hi = meta.get("le") if meta.get("le") is not None else 1e9
        s.append(ParamSpec(f.name.upper(), R, float(f.default), float(lo), float(hi),
                           f"PX4 inner loop (inner_loop: px4): {meta.get('doc') or f.name}"))
    return tuple(s)


PARAM_SPECS = _specs()
AIRFRAME_PARAMS = ("SIH_MASS", "SIH_IXX", "SIH_IYY", "SIH_IZZ")    # set by the vehicle from what it flies; read-only
PX4_INNER_PARAMS = tuple(f.name.upper() for f in dataclasses.fields(Px4InnerParams))


def encode_value(spec: ParamSpec, value: float) -> float:
    """The float that goes in PARAM_VALUE.param_value (INT32 bytewise, as PX4)."""
    if spec.type == INT32:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)


def decode_value(spec: ParamSpec, wire: float, wire_type: int) -> float:
    """The value a PARAM_SET carries (bytewise INT32; a REAL32 for an INT32 param is taken if integral)."""
    if spec.type == INT32:
        if wire_type in _BYTEWISE_INTS:
            return float(struct.unpack("<i", struct.pack("<f", wire))[0])
        if math.isfinite(wire) and float(wire).is_integer():
            return float(wire)
        raise ValueError(f"{spec.name} is an integer parameter, got {wire!r}")
    return float(wire)


class ParamStore:
    """Parameter values by name and index; ``attitude_params()`` builds the attitude-loop dataclass."""

    def __init__(self, base_attitude: AttitudeLoopParams | None = None, overrides: dict | None = None,
                 persist_path: str | os.PathLike | None = None, where: str = "params", T: float | None = None,
                 pinned: dict | None = None):
        """``pinned``: {name: (value, reason)}, values the owner fixes (what the vehicle flies: SIH_MASS, ...),
        never persisted; a set of one, from a client, the overrides or the persisted file, is refused with its
        reason."""
        base = base_attitude or AttitudeLoopParams()
        self._base = base   # what no parameter sets (the GPC's feedback and constraints) stays the base's
        self.T = T   # control period: with it, a change must also give a law that can be designed
        self.persist_error: str | None = None    # the last save's failure (None: saved)
        self.persist_notice: str | None = None   # a failure not reported yet
        self._save_lock = threading.Condition()
        self._pending: dict | None = None
        self._saving = False
        self._saver: threading.Thread | None = None
        self.specs = PARAM_SPECS
        self.index = {s.name: i for i, s in enumerate(self.specs)}
        self.values: dict[str, float] = {}
        self._pinned: dict[str, str] = {}       # name -> why a set is refused
        for s in self.specs:
            self.values[s.name] = self._from_attitude(s, base) if s.path else s.default
        for name, (value, reason) in (pinned or {}).items():
            self.values[name] = float(value)
            self._pinned[name] = reason
        self.persist_path = pathlib.Path(persist_path) if persist_path else None
        self._apply(overrides or {}, where)
        self.defaults = dict(self.values)   # the start values (profile + config): what persistence is relative to
        if self.persist_path is not None and self.persist_path.exists():
            saved = load_yaml(self.persist_path) or {}
            if not isinstance(saved, dict):
                raise ConfigError(str(self.persist_path), "", "expected a mapping of parameter names to values")
            self._apply(saved, str(self.persist_path))
        self.attitude_params()  # validates the combination

    def _apply(self, values: dict, where: str) -> None:
        for name, v in values.items():
            err = self.check(name, v)
            if err:
                raise ConfigError(where, name, err)
            self.values[name] = float(v)

    @staticmethod
    def _from_attitude(spec: ParamSpec, att: AttitudeLoopParams) -> float:
        obj = att
        for p in spec.path:
            obj = getattr(obj, p)
        if spec.name == "ATT_CTRL":
            return float(ATT_CTRL_KINDS.index(obj))
        if spec.name == "ATT_ESO_DISC":
            return float(DISCRETIZATIONS.index(obj))
        return float(obj)

    def __len__(self) -> int:
        return len(self.specs)

    def spec(self, name: str) -> ParamSpec | None:
        i = self.index.get(name)
        return None if i is None else self.specs[i]

    def get(self, name: str) -> float:
        return self.values[name]

    def check(self, name: str, value) -> str | None:
        """None if ``value`` is allowed for ``name``, else the reason."""
        spec = self.spec(name)
        if spec is None:
            return "unknown parameter"
        if name in self._pinned:
            return self._pinned[name]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            return f"value {value!r} is not a finite number"
        if spec.type == INT32 and not float(value).is_integer():
            return f"value {value!r} is not an integer"
        lo_ok = value > spec.min if spec.min_open else value >= spec.min
        hi_ok = value < spec.max if spec.max_open else value <= spec.max
        if not (lo_ok and hi_ok):
            lb = "(" if spec.min_open else "["
            rb = ")" if spec.max_open else "]"
            return f"value {value:g} out of range; allowed {lb}{spec.min:g}, {spec.max:g}{rb}"
        if spec.path:
            trial = dict(self.values, **{name: float(value)})
            try:
                att = self._build(trial)
            except ConfigError as exc:
                return exc.problem
            if self.T is not None:
                if att.controller == "adrc-gpc" and att.gpc.N * att.gpc.Nu > SYNC_DESIGN_MAX:
                    # A large GPC design is made off the control loop, and checked there (the vehicle keeps its
                    # law and says so if it fails); here everything else, with a one-step GPC.
                    att = replace(att, gpc=replace(att.gpc, N=1, Nu=1))
                from companion.control.cascade import AttitudeController
                try:
                    AttitudeController(att, self.T)
                except ValueError as exc:
                    return f"value {value:g} gives no usable attitude law: {exc}"
        return None

    def set(self, name: str, value: float) -> str | None:
        """Set ``name``; returns None on success or the reason it was refused (value unchanged)."""
        err = self.check(name, value)
        if err:
            return err
        self.values[name] = float(value)
        self._persist()
        return None

    def _build(self, values) -> AttitudeLoopParams:
        data: dict = {}
        for s in self.specs:
            if not s.path:
                continue
            v = values[s.name]
            if s.name == "ATT_CTRL":
                v = ATT_CTRL_KINDS[int(v)]
            elif s.name == "ATT_ESO_DISC":
                v = DISCRETIZATIONS[int(v)]
            elif s.type == INT32:
                v = int(v)
            d = data
            for p in s.path[:-1]:
                d = d.setdefault(p, {})
            d[s.path[-1]] = v
        return build(AttitudeLoopParams, data, "params", base=self._base)

    def attitude_params(self) -> AttitudeLoopParams:
        return self._build(self.values)

    def px4_inner_params(self) -> Px4InnerParams:
        """PX4's inner-loop parameters (MC_*, IMU_*) as their dataclass."""
        return Px4InnerParams(**{name.lower(): self.values[name] for name in PX4_INNER_PARAMS})

    def changed(self) -> dict:
        return {k: v for k, v in self.values.items() if v != self.defaults[k]}

    def _persist(self) -> None:
        """Queue the changed values for saving.  A writer thread saves them (the newest only, when several wait),
        off the control period, as PX4's parameter autosave runs on a work queue (``parameters.cpp``): a slow or
        full disk never stalls the vehicle loop.  :meth:`flush` waits for it."""
        if self.persist_path is None:
            return
        data = {k: (int(v) if self.spec(k).type == INT32 else v) for k, v in self.values.items()
                if v != self.defaults[k]}
        with self._save_lock:
            self._pending = data
            if self._saver is None:
                self._saver = threading.Thread(target=self._save_loop, name="param-save", daemon=True)
                self._saver.start()
            self._save_lock.notify()

    def _save_loop(self) -> None:
        while True:
            with self._save_lock:
                while self._pending is None:
                    self._save_lock.wait()
                data, self._pending = self._pending, None
                self._saving = True
            tmp = self.persist_path.with_name(self.persist_path.name + ".tmp")
            try:
                tmp.write_text(yaml.safe_dump(data, sort_keys=True))
                os.replace(tmp, self.persist_path)
                error = None
            except OSError as exc:
                # The value is set; only saving it failed.  The vehicle reports this (STATUSTEXT).
                error = f"cannot save parameters to {self.persist_path}: {exc.strerror}"
            with self._save_lock:
                self._saving = False
                if error != self.persist_error:
                    self.persist_error = error
                    self.persist_notice = error
                self._save_lock.notify_all()

    def flush(self, timeout: float = 5.0) -> bool:
        """Wait until every queued change is saved (True) or ``timeout`` s have passed (False)."""
        deadline = time.monotonic() + timeout
        with self._save_lock:
            while self._pending is not None or self._saving:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._save_lock.wait(left)
        return True

    def take_persist_notice(self) -> str | None:
        """A new saving error (or None), once."""
        with self._save_lock:
            notice, self.persist_notice = self.persist_notice, None
        return notice

