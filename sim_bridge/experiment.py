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
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, Mapping

import numpy as np

from companion.config import load_mapping
from companion.control.cascade import AttitudeController, PositionController
from companion.control.params import CONTROLLER_KINDS, ControllerParams
from companion.control.schema import ConfigError, Overrides, build
from companion.experiment import ExperimentSpec, experiment_path, experiment_spec
from companion.metrics import AXES, LABELS, iae
from companion.reference import reference_series
from sim_bridge.conditions import VehicleConditions, check_control_period
from sim_bridge.dynamics import STATE_NAMES, MeasurementNoise, QuadrotorDynamics

__all__ = ["Experiment", "RunResult", "run_experiment", "load_experiment", "experiment_from_mapping"]


@dataclass(frozen=True)
class Experiment:
    """One experiment: what the controllers are asked, the vehicle's conditions, the resolved parameters."""

    spec: ExperimentSpec
    conditions: VehicleConditions
    control: ControllerParams

    def __post_init__(self):
        check_control_period(self.control.T, self.conditions.physics_dt, over_the_wire=False)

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


def run_experiment(exp: Experiment, controller: str, seed: int | None = None) -> RunResult:
    """Fly ``exp`` with ``controller`` (both loops of that kind) and return the run."""
    if controller not in CONTROLLER_KINDS:
        raise ValueError(f"unknown controller {controller!r}; allowed: {', '.join(CONTROLLER_KINDS)}")
    ctl, spec, cond = exp.control, exp.spec, exp.conditions
    T = ctl.T
    pos_params = replace(ctl.position, controller=controller)
    att_params = replace(ctl.attitude, controller=controller)
    pos = PositionController(pos_params, T, exact_inversion=(spec.inversion == "exact"), gravity=cond.vehicle.g)
    att = AttitudeController(att_params, T)
    dyn = QuadrotorDynamics(cond.vehicle, cond.perturbation, cond.disturbance, cond.physics_dt)
    dyn.reset(cond.initial_position, cond.initial_attitude)
    noise = MeasurementNoise(cond.noise, cond.seed if seed is None else seed)
    pos.reset(*cond.initial_position)
    att.reset(*cond.initial_attitude)
    n = int(round(spec.duration / T))
    t_all = np.arange(n) * T
    ref_all = reference_series(spec.reference, t_all)
    rows_s, rows_mc = [], []
    pos_step, att_step, advance, sample = pos.step, att.step, dyn.advance, noise.sample
    diverged = False
    for rx, ry, rz, rpsi in ref_all.tolist():
        s = dyn.s
        nz = sample()
        mx, my, mz = s[0] + nz[0], s[1] + nz[1], s[2] + nz[2]
        mphi, mth, mpsi = s[3] + nz[3], s[4] + nz[4], s[5] + nz[5]
        U1, phi_d, theta_d = pos_step((rx, ry, rz), (mx, my, mz, mpsi))
        U2, U3, U4 = att_step((phi_d, theta_d, rpsi), (mphi, mth, mpsi))
        rows_s.append(s)
        rows_mc.append((mx, my, mz, mphi, mth, mpsi, U1, U2, U3, U4, phi_d, theta_d))
        try:
            advance((U1, U2, U3, U4), T)
        except (ValueError, OverflowError):
            diverged = True   # non-finite commands or state
            break
        z = dyn.s[2]
        if not (-1e6 < z < 1e6):   # also catches NaN
            diverged = True
            break
    k = len(rows_s)
    state = np.asarray(rows_s)
    mc = np.asarray(rows_mc)
    ref = ref_all[:k]
    return RunResult(exp, controller, t_all[:k], ref, state, mc[:, :6], mc[:, 6:],
                     {a: math.inf for a in AXES} if diverged else iae(T, ref, state[:, [0, 1, 2, 5]]))
