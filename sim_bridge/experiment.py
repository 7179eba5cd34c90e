"""In-process closed-loop runner for the paper's experiments (Section V).

Both loops of Fig. 2 run in one process with the same control objects the
companion and the vehicle use, in the paper's order, every control period T:

1. measure: true outputs (x, y, z, phi, theta, psi) plus seeded noise;
2. position loop: virtual inputs, eq. (3)-(6) -> U1, phi_d, theta_d;
3. attitude loop: (phi_d, theta_d, psi_d) -> U2, U3, U4;
4. integrate eq. (1) over T with RK4 at the physics step (inputs held).

IAE, eq. (49), is the rectangle-rule sum of |r(kT) - y(kT)| T over the run,
on the true (noise-free) outputs.

An :class:`Experiment` is an experiment file read once: the controller's
side (:class:`companion.experiment.ExperimentSpec`), the vehicle's
conditions (:class:`sim_bridge.conditions.VehicleConditions`, its
``conditions:`` block) and the controller parameters resolved from them.

With a :class:`Wire` (``reproduce --wire``) the run is what a lockstep
``launch`` of the experiment's mission flies: the two loops of Fig. 2 sit at
the two ends of MAVLink, so between steps 1 and 3

* the position loop sees ODOMETRY (:func:`odometry_pose`): the measured pose
  as NED position and quaternion, float32 on the wire, decoded back to ZYX
  angles continuous in time (:func:`companion_pose`);
* the companion starts its loops at the first such state (its ESOs and GPC at
  rest at the measured, noisy position, not at the true initial one), and
  evaluates the reference at its mission time (integer microseconds);
* its command goes as SET_ATTITUDE_TARGET (:func:`setpoint_fields`): the
  desired attitude of eq. (5)-(6) and psi_d as a float32 NED quaternion, U1 as
  the normalized thrust U1 MPC_THR_HOVER / g limited to the wire's range
  (|U1| <= g / MPC_THR_HOVER on [-1, 1]), float32, with MPC_THR_HOVER as the
  companion reads it (a float32 PARAM_VALUE);
* the vehicle's attitude loop flies the set-point as it decodes it
  (:func:`vehicle_reference`): Euler angles of the quaternion, yaw taken the
  turn nearest the measured yaw, U1 = thrust g / MPC_THR_HOVER.

The conversions are :mod:`mavlink_defs.frames` and the companion's own
(:mod:`companion.offboard.step`), so nothing but the sockets is left out.

Readings of what the paper prints ambiguously (README, "Where we differ from
the paper"); the defaults are the combination that fits Tables 2-4 best:

* ``conditions.noise.convention: simulink`` (default) draws the noise as
  Simulink's band-limited white noise does: one sample of variance P / Ts
  every ``sample_time`` Ts (default 0.1 s), held over the Ts / T control
  periods in between (:func:`noise_hold`); ``per-period`` draws one every
  period.
* ``readings.feedback``, ``readings.eso``, ``readings.pid``, ``readings.angles``
  (defaults: eq. (28) fed the measured y, forward-Euler ESOs, P_z = 40, eq. (4)
  at the desired angles) act through the controller parameters
  (:meth:`companion.experiment.ExperimentSpec.controller_params`), so every
  runner flies them: this one, the batch, a launch.
* ``readings.angles: measured`` evaluates eq. (4), U1 = U_z / (cos phi cos
  theta), at the measured roll and pitch instead of the desired ones of eq.
  (5)-(6) (``control.position.thrust_angles``,
  :func:`companion.control.cascade.thrust_at_attitude`: the same U_z).  With ADRC-GPC it can
  diverge: the GPC's first move on the unit steps asks U_z < 0 (reverse
  thrust) at about 1 rad of roll and pitch, the fast attitude loop swings past
  pi/2 (1.6 rad in the first 30 ms, also with the desired angles), and there
  cos phi cos theta crosses zero: U1 = U_z / (cos phi cos theta) grows without
  bound and changes sign, the horizontal thrust U1 sin theta ... points the
  wrong way, the laws ask for more, eq. (5)-(6) saturate at +-pi/2 and hold
  the vehicle at the singularity (Table 3 at seed 1: U1 ~ 1e9 within 2.1 s).
  The desired angles of eq. (5)-(6) are arctangents, inside (-pi/2, pi/2), so
  the printed form cannot cross it.  ``measured-bounded`` floors cos phi cos
  theta at cos 60 deg (``TILT_COMPENSATION_FLOOR``, the sign of U_z kept):
  the measured reading then flies as the desired one does.
"""
from __future__ import annotations

import functools
import math
import struct
from dataclasses import dataclass, replace
from typing import Any, Mapping, NamedTuple

import numpy as np

from companion.config import load_mapping
from companion.control.cascade import GRAVITY, AttitudeController, PositionController
from companion.control.params import CONTROLLER_KINDS, ControllerParams
from companion.control.schema import ConfigError, Overrides, build
from companion.experiment import ExperimentSpec, experiment_path, experiment_spec
from companion.metrics import AXES, LABELS, iae
from companion.reference import reference_at, reference_series
from mavlink_defs import frames
from sim_bridge.conditions import VehicleConditions, check_control_period
from sim_bridge.dynamics import STATE_NAMES, MeasurementNoise, QuadrotorDynamics, held_noise, noise_hold

__all__ = ["Experiment", "RunResult", "run_experiment", "load_experiment", "experiment_from_mapping",
           "Wire", "paper_wire", "f32", "odometry_pose", "companion_pose", "setpoint_fields", "vehicle_reference",
           "wire_link"]


@dataclass(frozen=True)
class Experiment:
    """One experiment: what the controllers are asked, the vehicle's conditions, the resolved parameters."""

    spec: ExperimentSpec
    conditions: VehicleConditions
    control: ControllerParams

    def __post_init__(self):
        check_control_period(self.control.T, self.conditions.physics_dt, over_the_wire=False)
        noise_hold(self.conditions.noise, self.control.T)

    @property
    def name(self) -> str:
        return self.spec.name

    def with_seed(self, seed: int) -> "Experiment":
        return replace(self, conditions=replace(self.conditions, seed=int(seed)))


def experiment_from_mapping(data: Mapping[str, Any], where: str = "", params: Overrides | None = None) -> Experiment:
    """An experiment from its mapping; ``params`` (a ``--params`` file) is applied over its ``control:``."""
    spec = experiment_spec(data, where)
    conditions = build(VehicleConditions, spec.conditions, where, "conditions")
    control = spec.controller_params()
    if params is not None:
        control = params.apply(control)
    try:
        return Experiment(spec, conditions, control)
    except ConfigError as exc:
        raise ConfigError(where, exc.key, exc.problem) from None


def load_experiment(name_or_path: str, params: Overrides | None = None) -> Experiment:
    """A shipped experiment by name, or an experiment file: parsed once, validated whole."""
    p = experiment_path(name_or_path)
    return experiment_from_mapping(load_mapping(p), str(p), params)


@dataclass
class RunResult:
    """Time series of one run (rows = control periods) and its IAE per axis."""

    experiment: Experiment
    controller: str
    t: np.ndarray            # (n,)
    reference: np.ndarray    # (n, 4) x, y, z, psi
    state: np.ndarray        # (n, 12)
    measured: np.ndarray     # (n, 6)
    command: np.ndarray      # (n, 6) U1, U2, U3, U4, phi_d, theta_d
    iae: dict

    @property
    def label(self) -> str:
        return LABELS[self.controller]

    def columns(self):
        names = (["t"] + [f"ref_{a}" for a in AXES] + list(STATE_NAMES)
                 + [f"meas_{a}" for a in ("x", "y", "z", "phi", "theta", "psi")]
                 + ["U1", "U2", "U3", "U4", "phi_d", "theta_d"])
        data = np.column_stack([self.t, self.reference, self.state, self.measured, self.command])
        return names, data


@dataclass(frozen=True)
class Wire:
    """The MAVLink link a lockstep ``launch`` puts between the position loop and the attitude loop.

    ``hover`` is the vehicle's MPC_THR_HOVER (the vehicle scales with it as it is; the companion reads it
    over PARAM_VALUE, float32); ``thrust_range`` the companion's normalized-thrust range (the mission's
    limits; [-1, 1] without: |U1| <= g / MPC_THR_HOVER); ``gravity`` the companion's g (Table 1).
    """

    hover: float
    thrust_range: tuple[float, float] = (-1.0, 1.0)
    gravity: float = GRAVITY

    @functools.cached_property
    def hover_read(self) -> float:
        """MPC_THR_HOVER as the companion has it: a PARAM_VALUE's float32."""
        return f32(self.hover)[0]


def paper_wire(profile: str = "paper") -> Wire:
    """The wire of a launch on a shipped vehicle profile (its MPC_THR_HOVER) flying a mission without limits."""
    from sim_bridge.config import load_vehicle_config
    from sim_bridge.params import ParamStore
    cfg = load_vehicle_config(profile)
    return Wire(hover=ParamStore(overrides=cfg.params).get("MPC_THR_HOVER"))


_F32 = {n: struct.Struct(f"<{n}f") for n in range(1, 5)}


def f32(*values: float) -> tuple[float, ...]:
    """``values`` as the float32 fields of a MAVLink message carry them."""
    n = len(values)
    st = _F32.get(n) or struct.Struct(f"<{n}f")
    return st.unpack(st.pack(*values))


class _Odometry(NamedTuple):
    """The fields of an ODOMETRY the companion decodes (pose in MAV_FRAME_LOCAL_NED), as received."""

    time_usec: int
    x: float
    y: float
    z: float
    q: tuple
    vx: float = 0.0
    vy: float = 0.0
    vz: float = 0.0
    child_frame_id: int = 0


def odometry_pose(meas, time_usec: int = 0) -> _Odometry:
    """The vehicle's measured pose (paper frame: x, y, z, phi, theta, psi) as ODOMETRY carries it: NED
    position and the NED attitude quaternion, float32.  The twist (true velocity) is left at zero: the
    paper's loops do not use it (the ESOs estimate the rates)."""
    x, y, z = f32(*frames.paper_to_ned(meas[0:3]))
    q = f32(*frames.paper_euler_to_ned_quaternion(meas[3], meas[4], meas[5]))
    return _Odometry(int(time_usec), x, y, z, q)


def companion_pose(odom: _Odometry, near=None) -> tuple[float, ...]:
    """The paper-frame pose the companion takes from an ODOMETRY (:func:`companion.offboard.step.decode_odometry`),
    its ZYX angles the triple nearest the previous one ``near`` (continuous in time, as its control step)."""
    from companion.offboard.step import decode_odometry    # here: the companion's package loads its client
    st = decode_odometry(odom)
    euler = (st.phi, st.theta, st.psi)
    if near is not None:
        euler = frames.nearest_euler(euler, near)
    return (st.x, st.y, st.z, *euler)


def setpoint_fields(phi_d: float, theta_d: float, psi_d: float, U1: float, wire: Wire) -> tuple[tuple, float]:
    """SET_ATTITUDE_TARGET's quaternion and normalized thrust as the companion sends them: the NED quaternion
    of (phi_d, theta_d, psi_d), U1 MPC_THR_HOVER / g limited to the wire's range, both float32."""
    from companion.offboard.step import attitude_setpoint
    q, thrust = attitude_setpoint(phi_d, theta_d, psi_d, U1, wire.hover_read, wire.gravity)
    lo, hi = wire.thrust_range
    return f32(*q), f32(min(max(thrust, lo), hi))[0]


def vehicle_reference(q, thrust: float, psi_meas: float, wire: Wire, g: float) -> tuple[float, float, float, float]:
    """(phi_d, theta_d, psi_d, U1) the vehicle's attitude loop tracks for a received set-point: the ZYX angles of
    the quaternion, yaw the turn nearest the measured yaw, U1 = thrust g / MPC_THR_HOVER (the vehicle's)."""
    phi_d, theta_d, psi_d = frames.ned_quaternion_to_paper_euler(q)
    return phi_d, theta_d, frames.wrap_near(psi_d, psi_meas), frames.normalized_to_thrust(thrust, wire.hover, g)


def _paper_link(pos: PositionController):
    """Both loops in one process (Fig. 2): the position loop on the measurement, psi_d the reference's."""
    step = pos.step

    def command(k, r, m):
        U1, phi_d, theta_d = step((r[0], r[1], r[2]), (m[0], m[1], m[2], m[5]), (m[3], m[4]))
        return phi_d, theta_d, r[3], U1
    return command


def wire_link(pos: PositionController, wire: Wire, g: float, T_us: int, max_error: float | None = None):
    """The position loop at the companion's end of :class:`Wire`, the attitude loop's reference at the vehicle's;
    with ``max_error`` the companion ends the flight where its position error (on the pose it decoded) exceeds it,
    as a mission's divergence criterion does."""
    step = pos.step
    near = [None]

    def command(k, r, m):
        if not all(map(math.isfinite, m)):
            return None            # no ODOMETRY the companion takes (the gate drops it): the flight has diverged
        pose = companion_pose(odometry_pose(m, k * T_us), near[0])
        near[0] = pose[3:]
        if k == 0:
            pos.reset(pose[0], pose[1], pose[2])      # the companion starts its loops at the first state
        U1, phi_d, theta_d = step((r[0], r[1], r[2]), (pose[0], pose[1], pose[2], pose[5]), (pose[3], pose[4]))
        if not math.isfinite(U1 + phi_d + theta_d):
            return None                                # no command: the companion ends the flight (diverged)
        if max_error is not None:
            dx, dy, dz = r[0] - pose[0], r[1] - pose[1], r[2] - pose[2]
            if not math.sqrt(dx * dx + dy * dy + dz * dz) <= max_error:
                return None
        q, thrust = setpoint_fields(phi_d, theta_d, r[3], U1, wire)
        return vehicle_reference(q, thrust, m[5], wire, g)
    return command


def _reference(spec: ExperimentSpec, n: int, T: float, wire: Wire | None) -> np.ndarray:
    """r(kT) for k < n; over the wire at the companion's mission time, whole microseconds from its start."""
    if wire is None:
        return reference_series(spec.reference, np.arange(n) * T)
    T_us = int(round(T * 1e6))
    return np.asarray([reference_at(spec.reference, k * T_us * 1e-6) for k in range(n)], float)


def run_experiment(exp: Experiment, controller: str, seed: int | None = None, wire: Wire | None = None) -> RunResult:
    """Fly ``exp`` with ``controller`` (both loops of that kind) and return the run; with ``wire``, as a lockstep
    launch flies it (the companion's start, the wire's fields and thrust range: the module's docstring).  The
    ``command`` columns are what the vehicle's attitude loop tracks (over the wire: as it decoded them)."""
    if controller not in CONTROLLER_KINDS:
        raise ValueError(f"unknown controller {controller!r}; allowed: {', '.join(CONTROLLER_KINDS)}")
    ctl, spec, cond = exp.control, exp.spec, exp.conditions
    T = ctl.T
    pos_params = replace(ctl.position, controller=controller)
    att_params = replace(ctl.attitude, controller=controller)
    gravity = cond.vehicle.g if wire is None else wire.gravity
    pos = PositionController(pos_params, T, exact_inversion=(spec.inversion == "exact"), gravity=gravity)
    att = AttitudeController(att_params, T)
    dyn = QuadrotorDynamics(cond.vehicle, cond.perturbation, cond.disturbance, cond.physics_dt)
    dyn.reset(cond.initial_position, cond.initial_attitude)
    noise = MeasurementNoise(cond.noise, cond.seed if seed is None else seed)
    pos.reset(*cond.initial_position)
    att.reset(*cond.initial_attitude)
    command = _paper_link(pos) if wire is None else wire_link(pos, wire, cond.vehicle.g, int(round(T * 1e6)))
    n = int(round(spec.duration / T))
    t_all = np.arange(n) * T
    ref_all = _reference(spec, n, T, wire)
    rows_s, rows_mc = [], []
    att_step, advance, sample = att.step, dyn.advance, held_noise(noise, T)
    diverged = False
    for k, r in enumerate(ref_all.tolist()):
        s = dyn.s
        nz = sample()
        m = (s[0] + nz[0], s[1] + nz[1], s[2] + nz[2], s[3] + nz[3], s[4] + nz[4], s[5] + nz[5])
        cmd = command(k, r, m)
        rows_s.append(s)
        if cmd is None:
            diverged = True
            break
        phi_d, theta_d, psi_d, U1 = cmd
        U2, U3, U4 = att_step((phi_d, theta_d, psi_d), (m[3], m[4], m[5]))
        rows_mc.append((*m, U1, U2, U3, U4, phi_d, theta_d))
        try:
            advance((U1, U2, U3, U4), T)
        except (ValueError, OverflowError):
            diverged = True   # non-finite commands or state
            break
        z = dyn.s[2]
        if not (-1e6 < z < 1e6):   # also catches NaN
            diverged = True
            break
    k = len(rows_mc)
    rows_s = rows_s[:k]
    state = np.asarray(rows_s).reshape(k, len(STATE_NAMES))
    mc = np.asarray(rows_mc).reshape(k, 12)
    ref = ref_all[:k]
    return RunResult(exp, controller, t_all[:k], ref, state, mc[:, :6], mc[:, 6:],
                     {a: math.inf for a in AXES} if diverged else iae(T, ref, state[:, [0, 1, 2, 5]]))
