"""In-process closed-loop runner for the paper's experiments (Section V).

Both loops of Fig. 2 run in one process with the same control objects the
companion and the vehicle use, in the paper's order, every control period T:

1. measure: true outputs (x, y, z, phi, theta, psi) plus seeded noise;
2. position loop: virtual inputs, eq. (3)-(6) -> U1, phi_d, theta_d;
3. attitude loop: (phi_d, theta_d, psi_d) -> U2, U3, U4;
4. integrate eq. (1) over T with RK4 at the physics step (inputs held).

IAE, eq. (49), is the rectangle-rule sum of |r(kT) - y(kT)| T over the run,
on the true (noise-free) outputs.

Every assumption the paper leaves open is a key of the experiment YAML
(:class:`ExperimentConfig`); the shipped experiments live in
``companion/experiments/*.yaml``.
"""
from __future__ import annotations

import math
import pathlib
from dataclasses import dataclass, replace

import numpy as np

from companion.control.cascade import AttitudeController, PositionController
from companion.control.params import CONTROLLER_KINDS, ControllerParams
from companion.control.schema import ConfigError, build, field, load_yaml, shipped_file
from companion.reference import ReferenceParams, reference_series
from sim_bridge.dynamics import (STATE_NAMES, DisturbanceParams, MeasurementNoise, NoiseParams, Perturbation,
                                 QuadrotorDynamics, QuadrotorParams)

__all__ = ["ExperimentConfig", "RunResult", "run_experiment", "load_experiment", "EXPERIMENT_DIR",
           "AXES", "experiment_path"]

EXPERIMENT_DIR = pathlib.Path(__file__).parent / "experiments"
AXES = ("x", "y", "z", "psi")
LABELS = {"pid": "PID", "adrc": "ADRC", "adrc-gpc": "ADRC-GPC"}


@dataclass(frozen=True)
class ExperimentConfig:
    name: str = field("experiment")
    description: str = field("")
    paper_table: int | None = field(None, doc="the paper's table this experiment reproduces (2, 3 or 4)")
    duration: float = field(10.0, gt=0, le=3600, doc="run length, s")
    physics_dt: float = field(0.001, gt=0, doc="RK4 step, s; T must be a whole multiple")
    seed: int = field(0, ge=0)
    initial_position: tuple[float, float, float] = (1.0, 1.0, 1.0)
    initial_attitude: tuple[float, float, float] = (0.0, 0.0, 0.0)
    reference: ReferenceParams = field(default_factory=ReferenceParams)
    vehicle: QuadrotorParams = field(default_factory=QuadrotorParams)
    perturbation: Perturbation = field(default_factory=Perturbation)
    disturbance: DisturbanceParams = field(default_factory=DisturbanceParams)
    noise: NoiseParams = field(default_factory=NoiseParams)
    inversion: str = field("paper", choices=("paper", "exact"), doc="eq. (6) as printed, or the exact inverse of eq. (3)")
    controllers: tuple[str, ...] = ("pid", "adrc", "adrc-gpc")
    control: ControllerParams = field(default_factory=ControllerParams)

    def __post_init__(self):
        for c in self.controllers:
            if c not in CONTROLLER_KINDS:
                raise ConfigError("", "controllers", f"value {c!r} not allowed; allowed one of {', '.join(CONTROLLER_KINDS)}")
        T = self.control.T
        n = T / self.physics_dt
        if abs(n - round(n)) > 1e-9:
            raise ConfigError("", "physics_dt", f"value {self.physics_dt} does not divide control.T={T}; "
                              "allowed: T / physics_dt a whole number")


def experiment_path(name_or_path: str) -> pathlib.Path:
    """A shipped experiment by name (``setpoint``, ``disturbance``, ``circle``) or a YAML path."""
    return shipped_file(name_or_path, EXPERIMENT_DIR, "experiment")


def load_experiment(name_or_path: str, control: ControllerParams | None = None) -> ExperimentConfig:
    p = experiment_path(name_or_path)
    cfg = build(ExperimentConfig, load_yaml(p), str(p))
    if control is not None:
        cfg = replace(cfg, control=control)
    return cfg


@dataclass
class RunResult:
    """Time series of one run (rows = control periods) and its IAE per axis."""

    config: ExperimentConfig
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


def iae(t_step: float, reference: np.ndarray, outputs: np.ndarray) -> dict:
    """Eq. (49) by the rectangle rule: sum |r - y| T for x, y, z, psi."""
    err = np.abs(reference - outputs)
    return {a: float(err[:, i].sum() * t_step) for i, a in enumerate(AXES)}


def run_experiment(cfg: ExperimentConfig, controller: str, seed: int | None = None) -> RunResult:
    """Fly ``cfg`` with ``controller`` (both loops of that kind) and return the run."""
    if controller not in CONTROLLER_KINDS:
        raise ValueError(f"unknown controller {controller!r}; allowed: {', '.join(CONTROLLER_KINDS)}")
    ctl = cfg.control
    T = ctl.T
    pos_params = replace(ctl.position, controller=controller)
    att_params = replace(ctl.attitude, controller=controller)
    pos = PositionController(pos_params, T, exact_inversion=(cfg.inversion == "exact"), gravity=cfg.vehicle.g)
    att = AttitudeController(att_params, T)
    dyn = QuadrotorDynamics(cfg.vehicle, cfg.perturbation, cfg.disturbance, cfg.physics_dt)
    dyn.reset(cfg.initial_position, cfg.initial_attitude)
    noise = MeasurementNoise(cfg.noise, cfg.seed if seed is None else seed)
    pos.reset(*cfg.initial_position)
    att.reset(*cfg.initial_attitude)
    n = int(round(cfg.duration / T))
    t_all = np.arange(n) * T
    ref_all = reference_series(cfg.reference, t_all)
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
    return RunResult(cfg, controller, t_all[:k], ref, state, mc[:, :6], mc[:, 6:],
                     {a: math.inf for a in AXES} if diverged else iae(T, ref, state[:, [0, 1, 2, 5]]))
