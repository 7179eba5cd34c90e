"""Fly one case for N drawn vehicles at once, period by period (the loop of :mod:`sim_bridge.batch.scalar`).

Every control period T, for all vehicles together (no loop over vehicles):

1. measure: true outputs plus each vehicle's own seeded noise (a sample every period, or held over Ts / T
   periods as Simulink's band-limited white noise holds it, :func:`sim_bridge.dynamics.noise_hold`);
2. position loop, eq. (3)-(6), with the case's limits and the realized inputs fed back;
3. the vehicle's tilt clamp of the roll / pitch set-points (realistic profile);
4. attitude loop -> U2, U3, U4;
5. IAE of eq. (49) accumulated on the true outputs, and the peak error of the final window;
6. eq. (1)-(2) over T by RK4 at the physics step; with voltage limits the attitude laws get the
   inputs the clipped voltages produce;
7. a vehicle whose commands are not finite within 1e9, whose RK4 meets an infinite angle (the scalar
   integrator's sine raises), or whose |z| leaves 1e6, stops there (its IAE is inf, its final state the one
   it stopped at): exactly where its scalar run stops.

Vehicle i of a batch flies as ``fly_scalar(case, controller, draw i, seed i)`` flies: the same final
state to the last bit, the IAE but for its summation order (tests/test_batch.py), whichever other
vehicles share the batch.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


from sim_bridge.dynamics import held_noise

from . import wire as bwire
from .case import Case, verdict
from .laws import AttitudeLoop, PositionLoop
from .physics import BatchDynamics, BatchNoise, perturbation_array

__all__ = ["BatchResult", "fly_batch"]


@dataclass
class BatchResult:
    """Per vehicle (first axis): IAE (x, y, z, psi; inf when diverged), final state, verdicts."""

    controller: str
    iae: np.ndarray            # (N, 4)
    final_state: np.ndarray    # (N, 12)
    periods: np.ndarray        # (N,) control periods flown
    diverged: np.ndarray       # (N,)
    on_ground: np.ndarray      # (N,) some period ended on the ground
    window_peak: np.ndarray    # (N, 4) peak |r - y| over the final window (inf when diverged)
    stable: np.ndarray         # (N,)
    settled: np.ndarray        # (N,)
    completed: np.ndarray | None = None   # (N,) every acceptance criterion passed (whole missions only)

    def __len__(self) -> int:
        return len(self.periods)

    @staticmethod
    def concatenate(parts: list["BatchResult"]) -> "BatchResult":
        if not parts:
            raise ValueError("no batch results to join")
        fields = ("iae", "final_state", "periods", "diverged", "on_ground", "window_peak", "stable", "settled")
        completed = None if any(p.completed is None for p in parts) else np.concatenate([p.completed for p in parts])
        return BatchResult(parts[0].controller, *(np.concatenate([getattr(p, f) for p in parts]) for f in fields),
                           completed=completed)


def fly_batch(case: Case, controller: str, perturbations, seeds, progress=None) -> BatchResult:
    """Fly ``case`` with ``controller`` on every vehicle: ``perturbations`` a (7, N) array
    (:func:`sim_bridge.batch.physics.perturbation_array`) or a list of Perturbations, ``seeds`` the N
    noise seeds (as :class:`sim_bridge.dynamics.MeasurementNoise` takes them).  ``progress(k, n)`` is
    called every 64 periods."""
    pa = perturbations if isinstance(perturbations, np.ndarray) else perturbation_array(perturbations)
    n_veh = pa.shape[1]
    if len(seeds) != n_veh:
        raise ValueError(f"{len(seeds)} seeds for {n_veh} vehicles")
    case.check(controller)
    ctl = case.params(controller)
    cond = case.experiment.conditions
    T = ctl.T
    steps = int(round(T / cond.physics_dt))
    g = cond.vehicle.g
    wire = case.wire
    pos = PositionLoop(ctl.position, T, n_veh, case.limits, case.exact_inversion, g if wire is None else wire.gravity,
                       case.gpc_design(ctl.position))
    att = AttitudeLoop(ctl.attitude, T, n_veh, case.gpc_design(ctl.attitude))
    dyn = BatchDynamics(cond.vehicle, pa, cond.disturbance, cond.physics_dt, case.voltage_limits, case.ground_z)
    dyn.reset(case.initial_position, case.initial_attitude)
    noise = held_noise(BatchNoise(cond.noise, seeds), T)
    pos.reset(case.initial_position)
    att.reset(case.initial_attitude)
    ref_all = case.reference()
    n = len(ref_all)
    w0 = n - case.window_periods
    tilt = case.tilt_max
    feedback = case.voltage_limits is not None

    alive = np.ones(n_veh, bool)
    err_sum = np.zeros((4, n_veh))
    peak = np.zeros((4, n_veh))
    final = np.zeros((12, n_veh))
    periods = np.full(n_veh, n, dtype=np.int64)
    diverged = np.zeros(n_veh, bool)
    grounded = np.zeros(n_veh, bool)
    out_rows = [0, 1, 2, 5]
    near = None
    with np.errstate(all="ignore"):
        refs = ref_all[:, :, None]           # r(kT) as columns: (4, 1) per period, views made once
        for k, rpsi in enumerate(ref_all[:, 3].tolist()):
            s = dyn.s
            nz = noise()
            meas = s[0:6] + (0.0 if nz is None else nz)    # as the scalar run adds its (zero) noise
            r = refs[k]
            if wire is None:
                U1, phi_d, theta_d = pos.step(r[0:3], meas[0:3], meas[5], meas[3:5])
                psi_d = np.full(n_veh, rpsi)
            else:
                # The companion's end: the pose it decodes from ODOMETRY, its loops started at the first one.
                pose = bwire.odometry_pose(meas, near)
                near = pose[3:6]
                if k == 0:
                    pos.reset(pose[0:3])
                U1, phi_d, theta_d = pos.step(r[0:3], pose[0:3], pose[5], pose[3:5])
                d = r[0:3] - pose[0:3]
                far = ~np.isfinite(U1 + phi_d + theta_d)       # no command: the companion ends the flight
                if case.max_error is not None:                  # the mission's divergence criterion
                    far |= ~(np.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]) <= case.max_error)
                stop = alive & far
                if stop.any():
                    final[:, stop] = s[:, stop]
                    periods[stop] = k + 1
                    diverged |= stop
                    alive &= ~stop
                # The vehicle's end: the set-point as it decodes it.
                phi_d, theta_d, psi_d, U1 = bwire.setpoint(phi_d, theta_d, rpsi, U1, meas[5], wire.hover_read,
                                                           wire.hover, wire.gravity, g, wire.thrust_range)
            if tilt is not None:
                phi_d = np.minimum(np.maximum(phi_d, -tilt), tilt)
                theta_d = np.minimum(np.maximum(theta_d, -tilt), tilt)
            att_ref = np.stack([phi_d, theta_d, psi_d])
            U234 = att.step(att_ref, meas[3:6])
            e = np.where(alive, np.abs(r - s[out_rows]), 0.0)
            err_sum += e
            if k >= w0:
                np.maximum(peak, e, out=peak)
            U = np.concatenate([U1[None], U234])
            bad = alive & ~np.all((U > -1e9) & (U < 1e9), axis=0)
            if bad.any():
                final[:, bad] = s[:, bad]
                periods[bad] = k + 1
                diverged |= bad
                alive &= ~bad
            dyn.advance(U, steps, alive)   # a stopped vehicle's NaN state does not make every period twice
            if dyn.raised is not None:          # the scalar integrator raised: its run stops at the period's start
                gone = alive & dyn.raised
                final[:, gone] = dyn.s[:, gone]
                periods[gone] = k + 1
                diverged |= gone
                alive &= ~gone
            if feedback:
                a = dyn.nominal_inputs_from_voltages(U)
                att.applied(a[1:4], alive)
            if dyn.ground_z is not None:
                grounded |= alive & dyn.on_ground
            z = dyn.s[2]
            out = alive & ~((z > -1e6) & (z < 1e6))
            if out.any():
                final[:, out] = dyn.s[:, out]
                periods[out] = k + 1
                diverged |= out
                alive &= ~out
            if progress is not None and (k % 64 == 63 or k == n - 1):
                progress(k + 1, n)
    final[:, alive] = dyn.s[:, alive]
    iae = err_sum.T * T
    iae[diverged] = np.inf
    window_peak = peak.T.copy()
    window_peak[diverged] = np.inf
    stable, settled = verdict(case.criteria, diverged, grounded, window_peak)
    return BatchResult(controller, iae, final.T.copy(), periods, diverged, grounded, window_peak, stable, settled)
