"""One drawn vehicle flown with the project's scalar objects: the definition the batch reproduces.

The loop of :func:`sim_bridge.experiment.run_experiment` (Section V), period by period:

1. measure: true outputs plus the seeded noise (:class:`sim_bridge.dynamics.MeasurementNoise`, each sample
   held :func:`sim_bridge.dynamics.noise_hold` periods);
2. position loop, eq. (3)-(6) (:class:`companion.control.cascade.PositionController`, with the case's
   limits: the laws get the realized virtual input back); with the case's ``wire`` (model ``wire``) it runs
   at the companion's end of the link, :func:`sim_bridge.experiment.wire_link` (float32 ODOMETRY and
   set-points, the companion's start and clock, the wire's thrust range, the mission's max_error);
3. the vehicle clamps the roll / pitch set-points to its tilt limit (realistic profile);
4. attitude loop (:class:`companion.control.cascade.AttitudeController`) -> U2, U3, U4;
5. eq. (1)-(2) over T by RK4 (:class:`sim_bridge.dynamics.QuadrotorDynamics`, the profile's voltage
   limits and ground); with voltage limits the attitude laws get the inputs the clipped rotor voltages
   produce (as :class:`sim_bridge.vehicle.Vehicle` does);
6. a run stops when the commands are not finite within 1e9, the integration fails (an infinite angle:
   ``math.sin`` raises) or |z| leaves 1e6 (IAE inf).

IAE is eq. (49) over the true outputs (:func:`companion.metrics.iae`).  On the paper profile this is
``run_experiment`` itself, operation for operation (tests/test_batch.py checks it).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.control.cascade import AttitudeController, PositionController
from companion.metrics import AXES, iae
from sim_bridge.dynamics import MeasurementNoise, Perturbation, QuadrotorDynamics, held_noise
from sim_bridge.experiment import wire_link

from .case import Case, verdict

__all__ = ["ScalarRun", "fly_scalar"]


@dataclass
class ScalarRun:
    iae: dict                  # x, y, z, psi (inf when diverged)
    final_state: np.ndarray    # (12,) the state after the last period flown
    periods: int               # control periods flown (rows)
    diverged: bool
    on_ground: bool            # some period ended on the ground
    window_peak: np.ndarray    # (4,) peak |r - y| over the final window
    stable: bool
    settled: bool
    state: np.ndarray          # (periods, 12) the true state at each period's start
    command: np.ndarray        # (periods, 6) U1, U2, U3, U4, phi_d, theta_d


def fly_scalar(case: Case, controller: str, perturbation: Perturbation | None = None, seed=None) -> ScalarRun:
    """Fly ``case`` with ``controller`` on the vehicle ``perturbation`` draws (default: the experiment's),
    noise seeded by ``seed`` (default: the experiment's; any seed numpy's default_rng takes)."""
    ctl = case.params(controller)
    cond = case.experiment.conditions
    T = ctl.T
    pert = cond.perturbation if perturbation is None else perturbation
    wire = case.wire
    pos = PositionController(ctl.position, T, limits=case.limits, exact_inversion=case.exact_inversion,
                             gravity=cond.vehicle.g if wire is None else wire.gravity)
    link = None if wire is None else wire_link(pos, wire, cond.vehicle.g, int(round(T * 1e6)), case.max_error)
    att = AttitudeController(ctl.attitude, T)
    dyn = QuadrotorDynamics(cond.vehicle, pert, cond.disturbance, cond.physics_dt,
                            voltage_limits=case.voltage_limits, ground_z=case.ground_z)
    dyn.reset(case.initial_position, case.initial_attitude)
    noise = held_noise(MeasurementNoise(cond.noise, cond.seed if seed is None else seed), T)
    pos.reset(*case.initial_position)
    att.reset(*case.initial_attitude)
    ref_all = case.reference()
    tilt = case.tilt_max
    feedback = case.voltage_limits is not None
    rows_s, rows_c = [], []
    diverged = on_ground = False
    for k, (rx, ry, rz, rpsi) in enumerate(ref_all.tolist()):
        s = dyn.s
        nz = noise()
        mx, my, mz = s[0] + nz[0], s[1] + nz[1], s[2] + nz[2]
        mphi, mth, mpsi = s[3] + nz[3], s[4] + nz[4], s[5] + nz[5]
        if link is None:
            U1, phi_d, theta_d = pos.step((rx, ry, rz), (mx, my, mz, mpsi), (mphi, mth))
        else:
            cmd = link(k, (rx, ry, rz, rpsi), (mx, my, mz, mphi, mth, mpsi))
            if cmd is None:          # the companion ended the flight
                rows_s.append(s)
                rows_c.append((math.nan,) * 6)
                diverged = True
                break
            phi_d, theta_d, rpsi, U1 = cmd
        if tilt is not None:
            phi_d = min(max(phi_d, -tilt), tilt)
            theta_d = min(max(theta_d, -tilt), tilt)
        U2, U3, U4 = att.step((phi_d, theta_d, rpsi), (mphi, mth, mpsi))
        rows_s.append(s)
        rows_c.append((U1, U2, U3, U4, phi_d, theta_d))
        try:
            dyn.advance((U1, U2, U3, U4), T)
        except (ValueError, OverflowError):
            diverged = True
            break
        if feedback:
            _, a2, a3, a4 = dyn.nominal_inputs_from_voltages()
            att.applied(a2, a3, a4)
        on_ground = on_ground or dyn.on_ground
        z = dyn.s[2]
        if not (-1e6 < z < 1e6):
            diverged = True
            break
    k = len(rows_s)
    state = np.asarray(rows_s, float).reshape(k, 12)
    ref = ref_all[:k]
    out = state[:, [0, 1, 2, 5]]
    w = case.window_periods
    if diverged or k < case.periods:
        peak = np.full(len(AXES), math.inf)
        result_iae = {a: math.inf for a in AXES}
    else:
        peak = np.abs(ref[-w:] - out[-w:]).max(axis=0)
        result_iae = iae(T, ref, out)
    stable, settled = verdict(case.criteria, [diverged], [on_ground], peak[None, :])
    return ScalarRun(result_iae, np.asarray(dyn.s, float), k, diverged, on_ground, peak, bool(stable[0]),
                     bool(settled[0]), state, np.asarray(rows_c, float).reshape(k, 6))

