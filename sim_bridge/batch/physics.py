"""Eq. (1)-(2) for N vehicles at once: RK4 over a control period, the allocation and its limits, noise.

State ``s`` has shape (12, N) in the order of :data:`sim_bridge.dynamics.STATE_NAMES`.  Each vehicle
has its own true parameters (the nominal ones of Table 1 times a drawn perturbation, Section V-B,
:meth:`sim_bridge.dynamics.Perturbation.apply`); the commanded U becomes rotor voltages through the
nominal inverse of eq. (2), optionally limited by the prioritizing mixer of
:class:`sim_bridge.dynamics.QuadrotorDynamics` (roll / pitch, then thrust, then yaw), and the true
allocation turns them into the U the vehicle feels.  RK4 runs the classical four stages of
:mod:`sim_bridge.dynamics` at the physics step with the inputs held, the disturbances of eq. (50)
evaluated at the same instants, and the same ground plane; every element sees the operations of the
scalar integrator in its order.

:class:`BatchNoise` gives each vehicle its own generator, seeded as
:class:`sim_bridge.dynamics.MeasurementNoise` seeds one run, and draws each vehicle's sequence in
blocks of samples (numpy's standard normal sequence does not depend on how it is split into calls),
so vehicle i's n-th sample is the scalar run's (held over the same periods, :func:`sim_bridge.dynamics.noise_hold`).

Bit for bit: the matrix-vector products of eq. (2) are formed in the fixed order of the scalar code's
:func:`companion.control.portable.matvec` (no BLAS), the trigonometry is the C library's
(:func:`companion.control.portable.sin`), and sums of products are written in the scalar code's order.  A
chaotic transient (an attitude loop that tumbles the vehicle before it recovers) turns a difference
in the last bit into a different flight, so every elementary operation matters.
"""
from __future__ import annotations

import numpy as np

from companion.control import portable
from sim_bridge.dynamics import (
    DisturbanceParams,
    MeasurementNoise,
    NoiseParams,
    Perturbation,
    QuadrotorParams,
    allocation_matrix,
    paper_disturbance,
)

__all__ = ["PERTURBATION_FIELDS", "perturbation_array", "BatchDynamics", "BatchNoise"]

PERTURBATION_FIELDS = ("m", "kf", "Jx", "Jy", "Jz", "ka", "kc")


def perturbation_array(draws) -> np.ndarray:
    """(7, N) relative changes in the order of :data:`PERTURBATION_FIELDS` from Perturbations."""
    return np.array([[float(getattr(p, f)) for p in draws] for f in PERTURBATION_FIELDS]).reshape(
        len(PERTURBATION_FIELDS), len(draws))


def _true_allocation(p: QuadrotorParams) -> np.ndarray:
    """Eq. (2)'s M for arrays of parameters: shape (4, 4, N)."""
    a, c = p.ka, p.kc
    z = np.zeros_like(np.asarray(p.m, float))
    return np.array([[a / p.m, a / p.m, a / p.m, a / p.m],
                     [z, -a / p.Jx, z, a / p.Jx],
                     [-a / p.Jy, z, a / p.Jy, z],
                     [c / p.Jz, -c / p.Jz, c / p.Jz, -c / p.Jz]])


class BatchDynamics:
    """N vehicles of eq. (1); ``perturbation`` is a (7, N) array (:func:`perturbation_array`)."""

    def __init__(self, nominal: QuadrotorParams, perturbation: np.ndarray, disturbance: DisturbanceParams,
                 physics_dt: float, voltage_limits=None, ground_z: float | None = None):
        pa = np.asarray(perturbation, float)
        n = pa.shape[1]
        self.n = n
        true = Perturbation(**{f: pa[i] for i, f in enumerate(PERTURBATION_FIELDS)}).apply(nominal)
        self.dt = float(physics_dt)
        self.voltage_limits = voltage_limits
        self.ground_z = ground_z
        self._M_nom = allocation_matrix(nominal)
        self._M_nom_inv = portable.inv(self._M_nom)
        self._M_true_cols = _true_allocation(true)                                   # (4, 4, N)
        zero = np.all(pa == 0.0, axis=0)
        self._identity = zero if voltage_limits is None else np.zeros(n, bool)
        self._all_identity = bool(self._identity.all())
        p = true
        self._a = p.kf / p.m
        self._cphi = (p.Jy - p.Jz) / p.Jx
        self._cth = (p.Jz - p.Jx) / p.Jy
        self._cpsi = (p.Jx - p.Jy) / p.Jz
        self._kp = p.kf / p.Jx
        self._kt = p.kf / p.Jy
        self._ky = p.kf / p.Jz
        self._drag = np.stack([np.broadcast_to(self._a, (n,))] * 3)          # (3, N) a for vx, vy, vz
        self._damp = np.stack([np.broadcast_to(v, (n,)) for v in (self._kp, self._kt, self._ky)])
        self._coupling = np.stack([np.broadcast_to(v, (n,)) for v in (self._cphi, self._cth, self._cpsi)])
        self._friction = np.concatenate([self._drag, self._damp])
        self._stages = None
        self.g = p.g
        self.standard = p.coupling == "standard"
        self._dgain = disturbance.gain if disturbance.kind == "paper" else 0.0
        self.t = 0.0
        # The state lives in the first of four stage buffers (rows 0-11 a stage's state, 12-17 its
        # accelerations), so a stage's slope (rows 6-17) needs no copy of its velocities (_plan).
        self._stage_buf = [np.zeros((18, n)) for _ in range(4)]
        self._s = self._stage_buf[0][0:12]
        self.V = None
        self.on_ground = np.zeros(n, bool)
        self.raised = None

    @property
    def s(self) -> np.ndarray:
        """The state (12, N), a view of the first stage buffer (written in place, never rebound)."""
        return self._s

    def reset(self, position, attitude, t: float = 0.0) -> None:
        self.s[...] = 0.0
        self.s[0:3] = np.reshape(np.asarray(position, float), (3, 1))
        self.s[3:6] = np.reshape(np.asarray(attitude, float), (3, 1))
        self.t = float(t)
        self.on_ground = (self.s[2] <= self.ground_z) if self.ground_z is not None else np.zeros(self.n, bool)

    # ---------------------------------------------------------------- eq. (2): commanded U -> true U
    def true_inputs(self, U):
        """(4, N) commanded U -> (4, N) true U; sets :attr:`V` (rotor voltages) unless the map is the identity."""
        if self._all_identity:
            self.V = None
            return U
        Minv = self._M_nom_inv
        if self.voltage_limits is not None:
            V = self._mix_with_priority(U)
        else:
            V = portable.matvec(Minv, U)
        self.V = V
        return np.where(self._identity, U, portable.matvec(self._M_true_cols, V))

    def _mix_with_priority(self, U):
        lo, hi = self.voltage_limits
        Minv = self._M_nom_inv
        base = Minv[:, 0:1] * U[0]
        rp = Minv[:, 1:2] * U[1] + Minv[:, 2:3] * U[2]
        yaw = Minv[:, 3:4] * U[3]
        spread = rp.max(axis=0) - rp.min(axis=0)
        wide = spread > hi - lo
        rp = np.where(wide, rp * ((hi - lo) / np.where(wide, spread, 1.0)), rp)
        V = base + rp
        vmax = V.max(axis=0)
        V = np.where(vmax > hi, V - (vmax - hi), V)
        vmin = V.min(axis=0)
        V = np.where(vmin < lo, V + (lo - vmin), V)
        s = np.ones(U.shape[1])
        with np.errstate(divide="ignore", invalid="ignore"):
            for v, dy in zip(V, yaw):
                up = (dy > 0) & (v + dy > hi)
                down = ~up & (dy < 0) & (v + dy < lo)
                s = np.where(up, np.minimum(s, (hi - v) / dy), s)
                s = np.where(down, np.minimum(s, (lo - v) / dy), s)
        return np.clip(V + np.maximum(s, 0.0) * yaw, lo, hi)

    def nominal_inputs_from_voltages(self, U_applied):
        """The commanded-frame U the (clipped) voltages correspond to (the vehicle's ESO feedback)."""
        V = portable.matvec(self._M_nom_inv, U_applied) if self.V is None else self.V
        return portable.matvec(self._M_nom, V)

    # ---------------------------------------------------------------- eq. (1) by RK4 over one period
    def _plan(self):
        """The four stage functions, made once: each evaluates eq. (1) at its stage buffer's state (rows
        0-11) into that buffer's rows 12-17, so rows 6-17 are the stage's slope (its state's velocities,
        then its accelerations), and the trigonometry goes to one shared buffer."""
        if self._stages is not None:
            return self._stages
        n = self.n
        tr, E, D, C, dv, w = np.empty((6, n)), np.empty((3, n)), np.empty((2, n)), np.empty((2, n)), \
            np.empty((6, n)), np.empty(n)
        # tr = sin(phi, theta, psi), cos(phi, theta, psi), both from the state's angles in place
        t_sin, t_cos, sph, sth, sps, cph, cth, cps = tr[0:3], tr[3:6], tr[0], tr[1], tr[2], tr[3], tr[4], tr[5]
        D0, D1, C0, C1, Ex, Ey, Ez = D[0], D[1], C[0], C[1], E[0], E[1], E[2]
        mul, add, sub, sin, cos, isinf = np.multiply, np.add, np.subtract, portable.sin, portable.cos, np.isinf
        g, standard, coupling, friction = self.g, self.standard, self._coupling, self._friction
        U1r = np.empty((3, n))             # U1 of the period on every row of the translational slopes

        def make(B):
            ang, vel, wp, wt, wy = B[3:6], B[6:12], B[9], B[10], B[11]
            acc3, accz, rot, acc6 = B[12:15], B[14], B[15:18], B[12:18]

            def stage(U234, d, infinite):
                """Element by element the operations of the scalar stage (sim_bridge.dynamics._ACCELERATIONS),
                in its order: U1 (s_th c_ph c_ps + s_ph s_ps) - a v_x, U1 (s_th c_ph s_ps - s_ph c_ps) - a v_y,
                U1 c_ph c_th - g - a v_z, c_phi (th' psi') - k_p phi' + U2 + d1, ..."""
                if infinite is not None:
                    infinite |= isinf(ang).any(axis=0)
                sin(ang, t_sin)
                cos(ang, t_cos)
                mul(sth, cph, w)                        # s_th c_ph
                mul(w, sps, D0)
                mul(w, cps, D1)
                mul(sph, cps, C0)
                mul(sph, sps, C1)
                add(D1, C1, Ex)
                sub(D0, C0, Ey)
                mul(cph, cth, Ez)
                mul(E, U1r, acc3)
                sub(accz, g, accz)
                if standard:
                    mul(wt, wy, E[0])
                    mul(wp, wy, E[1])
                    mul(wp, wt, E[2])
                    mul(coupling, E, rot)
                else:
                    mul(wt, wy, w)                      # th' psi'
                    mul(coupling, w, rot)
                mul(friction, vel, dv)                  # a v, k w
                sub(acc6, dv, acc6)
                add(rot, U234, rot)
                if d is not None:
                    add(rot, d, rot)
            return stage
        bufs = self._stage_buf
        self._stages = ([make(B) for B in bufs], [B[0:12] for B in bufs], [B[6:18] for B in bufs], np.empty((12, n)),
                        U1r)
        return self._stages

    def advance(self, U, steps: int, alive=None) -> None:
        """Hold the commanded U (4, N) for ``steps`` physics steps (the whole control period).  ``alive`` (N,
        bool): the vehicles still flying; the others are integrated too (no copy per period) but not watched.

        Where a flying vehicle's state became infinite or NaN, :attr:`raised` marks those whose RK4 met an infinite angle:
        there the scalar integrator's ``math.sin`` raises and its run stops with the state of the period's start
        (numpy's sine gives NaN and goes on), so the period is flown again noting it, and those vehicles get that
        state back.  Else :attr:`raised` is None."""
        Ut = self.true_inputs(U)
        start, t0 = self.s.copy(), self.t
        self._integrate(Ut[0], Ut[1:4], steps)
        self.raised = None
        watched = self.s if alive is None or alive.all() else self.s[:, alive]
        if not np.isfinite(watched).all():
            self.s[...] = start
            self.t = t0
            raised = np.zeros(self.n, bool)
            self._integrate(Ut[0], Ut[1:4], steps, raised)
            self.s[:, raised] = start[:, raised]
            self.raised = raised

    def _integrate(self, U1, U234, steps: int, infinite=None) -> None:
        """RK4 of eq. (1) over ``steps`` physics steps with the true U held; ``infinite`` (N,): set where a stage
        angle was infinite."""
        dt = self.dt
        h2, h6 = dt / 2, dt / 6
        s = self.s
        (f1, f2, f3, f4), (_, st2, st3, st4), (k1, k2, k3, k4), acc, U1r = self._plan()
        U1r[...] = U1
        mul, add = np.multiply, np.add
        dist = self._dgain != 0.0
        t = self.t
        e = self._dist(t) if dist else None
        ground = self.ground_z
        on = self.on_ground
        for _ in range(steps):
            m = self._dist(t + h2) if dist else None
            f = self._dist(t + dt) if dist else None
            f1(U234, e, infinite)
            add(s, mul(k1, h2, acc), st2)
            f2(U234, m, infinite)
            add(s, mul(k2, h2, acc), st3)
            f3(U234, m, infinite)
            add(s, mul(k3, dt, acc), st4)
            f4(U234, f, infinite)
            add(k2, k3, acc)                    # h6 (k1 + 2 (k2 + k3) + k4)
            mul(acc, 2, acc)
            add(k1, acc, acc)
            add(acc, k4, acc)
            mul(acc, h6, acc)
            add(s, acc, s)
            t += dt
            if dist:
                e = f
            if ground is not None:
                on = s[2] <= ground
                if on.any():
                    s[2] = np.where(on, ground, s[2])
                    for i in (3, 4, 6, 7, 9, 10, 11):       # level on the ground, at rest (the scalar's order)
                        s[i] = np.where(on, 0.0, s[i])
                    s[8] = np.where(on, np.maximum(s[8], 0.0), s[8])
        self.t = t
        if ground is not None:
            self.on_ground = on

    def _dist(self, t: float):
        d1, d2, d3 = paper_disturbance(t)
        g = self._dgain
        return np.array([[d1 * g], [d2 * g], [d3 * g]])


class BatchNoise:
    """Measured-output noise for N vehicles, vehicle i seeded with ``seeds[i]`` (as one scalar run is)."""

    def __init__(self, params: NoiseParams, seeds, block: int = 64):
        self.params = params
        self.sig = np.array([params.position_sigma] * 3 + [params.attitude_sigma] * 3)
        self.enabled = bool(self.sig.any())
        self.n = len(seeds)
        self.block = int(block)
        self._rngs = [MeasurementNoise(params, s).rng for s in seeds] if self.enabled else []
        self._buf = np.empty((self.n, self.block, 6)) if self.enabled else None
        self._i = self.block

    def sample(self):
        """(6, N) noise of the next period (None when the experiment has none)."""
        if not self.enabled:
            return None
        buf = self._buf
        if self._i >= self.block:
            for g, rows in zip(self._rngs, buf):
                g.standard_normal(out=rows)          # this vehicle's next block of periods
            buf *= self.sig
            self._i = 0
        row = buf[:, self._i, :].T
        self._i += 1
        return row
