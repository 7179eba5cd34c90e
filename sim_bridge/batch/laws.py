"""The channel laws and both loops of Fig. 2 for N vehicles at once: arrays of shape (3, N).

Each law holds the state of the three channels of one loop (x, y, z or phi, theta, psi) of every
vehicle, and performs, element by element, the operations of its scalar counterpart in
:mod:`companion.control.laws` in the same order, so a batch run reproduces the scalar runs:

* ESO, eq. (8)-(11): z(k) = Phi z(k-1) + Gamma u(k-1) + L y(k) (the design of
  :func:`companion.control.eso.design_eso`);
* ADRC, eq. (9)-(12): u0 = wc^2 (r - z1) - 2 wc z2, u = (u0 - z3) / b0;
* ADRC-GPC, eq. (12), (28) as the first-order difference equation T(z^-1) u0 = P r - Q(z^-1) y of
  eq. (32) (the design of :func:`companion.control.cascade.cached_gpc_design`);
* PID: parallel, rectangular integral, backward difference without a start-up kick.

``applied(u, where)`` is the anti-windup feedback of the scalar laws (the realized input to the ESO
and to the GPC's past input) for the vehicles in ``where``.

:class:`PositionLoop` is eq. (3)-(6) with the limits of :class:`companion.control.cascade.PositionController`
(tilt cone, thrust norm, the realized inputs fed back) and its optional tilt filter
(:class:`companion.control.shaping.TiltFilter`); :class:`AttitudeLoop` the three attitude channels.
The constrained GPC (``gpc.constraints: qp``) is not vectorized: a loop using it is refused.
"""
from __future__ import annotations

import math

import numpy as np

from companion.control import portable
from companion.control.cascade import THRUST_ANGLE_FLOORS, ThrustLimits, cached_gpc_design
from companion.control.eso import design_eso
from companion.control.params import AttitudeLoopParams, PositionLoopParams, law_eso

__all__ = ["BatchESO", "BatchADRC", "BatchADRCGPC", "BatchPID", "make_laws", "PositionLoop", "AttitudeLoop"]


class BatchESO:
    """Observer states z1, z2, z3 of shape (3, N) with the input u(k-1) applied over the last period."""

    def __init__(self, eso, n: int):
        (p11, p12, p13), (p21, p22, p23), (p31, p32, p33) = eso.Phi
        self._c = (p11, p12, p13, p21, p22, p23, p31, p32, p33, *eso.Gamma, *eso.L)
        self.b0 = eso.b0
        self.z1 = np.zeros((3, n))
        self.z2 = np.zeros((3, n))
        self.z3 = np.zeros((3, n))
        self.u_prev = np.zeros((3, n))

    def reset(self, y0) -> None:
        self.z1[...] = y0
        self.z2[...] = 0.0
        self.z3[...] = 0.0
        self.u_prev[...] = 0.0

    def update(self, y):
        p11, p12, p13, p21, p22, p23, p31, p32, p33, g1, g2, g3, l1, l2, l3 = self._c
        z1, z2, z3, u = self.z1, self.z2, self.z3, self.u_prev
        n1 = p11 * z1 + p12 * z2 + p13 * z3 + g1 * u + l1 * y
        n2 = p21 * z1 + p22 * z2 + p23 * z3 + g2 * u + l2 * y
        n3 = p31 * z1 + p32 * z2 + p33 * z3 + g3 * u + l3 * y
        self.z1, self.z2, self.z3 = n1, n2, n3
        return n1, n2, n3


class BatchADRC:
    def __init__(self, loop, n: int, T: float):
        e = law_eso(loop, "adrc")
        self.eso = BatchESO(design_eso(e.omega_o, e.b0, T, e.discretization), n)
        wc = loop.adrc.omega_c
        self._kp, self._kd = wc * wc, 2.0 * wc

    def reset(self, y0) -> None:
        self.eso.reset(y0)

    def step(self, r, y):
        eso = self.eso
        z1, z2, z3 = eso.update(y)
        u = (self._kp * (r - z1) - self._kd * z2 - z3) / eso.b0
        eso.u_prev = u
        return u

    def applied(self, u, where) -> None:
        self.eso.u_prev = np.where(where, u, self.eso.u_prev)


class BatchADRCGPC:
    def __init__(self, loop, n: int, T: float, design=None):
        e, g = loop.eso, loop.gpc
        if g.constraints != "none":
            raise ValueError(f"gpc.constraints: {g.constraints} is not supported by batch runs (the constrained "
                             "GPC solves a QP per vehicle and period); use gpc.constraints: none")
        self.eso = BatchESO(design_eso(e.omega_o, e.b0, T, e.discretization), n)
        d = design if design is not None else cached_gpc_design(float(T), g.N, g.Nu, g.lam, g.alpha)
        if len(d.Q_poly) != 2 or len(d.T_poly) != 2:
            raise ValueError("batch runs fly the double-integrator GPC of eq. (17) (first-order Q and T)")
        self._P, (self._q0, self._q1), self._t0 = d.P, d.Q_poly, d.T_poly[1]
        self._estimate = g.feedback == "estimate"
        self.yh = np.zeros((3, n))      # y(k-1)
        self.uh = np.zeros((3, n))      # u0(k-1)

    def reset(self, y0) -> None:
        self.eso.reset(y0)
        self.yh[...] = y0
        self.uh[...] = 0.0

    def step(self, r, y):
        eso = self.eso
        z1, _, z3 = eso.update(y)
        yy = z1 if self._estimate else y
        u0 = self._P * r - self._q0 * yy - self._q1 * self.yh - self._t0 * self.uh
        self.yh = yy
        self.uh = u0
        u = (u0 - z3) / eso.b0
        eso.u_prev = u
        return u

    def applied(self, u, where) -> None:
        eso = self.eso
        changed = where & (u != eso.u_prev)
        self.uh = np.where(changed, eso.b0 * u + eso.z3, self.uh)
        eso.u_prev = np.where(where, u, eso.u_prev)


class BatchPID:
    def __init__(self, gains, n: int, T: float):
        self._kp, self._ki, self._kd = (np.array([[float(getattr(g, k))] for g in gains]) for k in ("kp", "ki", "kd"))
        self.T = float(T)
        self.i = np.zeros((3, n))
        self.e_prev = None

    def reset(self, y0) -> None:
        self.i[...] = 0.0
        self.e_prev = None

    def step(self, r, y):
        e = r - y
        ep = e if self.e_prev is None else self.e_prev
        self.i = self.i + e * self.T
        u = self._kp * e + self._ki * self.i + self._kd * (e - ep) / self.T
        self.e_prev = e
        return u

    def applied(self, u, where) -> None:
        return None


def make_laws(kind: str, loop: PositionLoopParams | AttitudeLoopParams, gains, n: int, T: float, design=None):
    """The three channels of ``loop`` as one batch law of ``kind`` (``gains``: the three PID gain sets;
    ``design``: the GPC design, default :func:`companion.control.cascade.cached_gpc_design`'s)."""
    if kind == "pid":
        return BatchPID(gains, n, T)
    if kind == "adrc":
        return BatchADRC(loop, n, T)
    if kind == "adrc-gpc":
        return BatchADRCGPC(loop, n, T, design)
    raise ValueError(f"unknown controller kind {kind!r}")


def invert_virtual_inputs(Ux, Uy, Uz, psi, exact: bool):
    """Eq. (4)-(6) (the paper's form, or the exact inverse of eq. (3)), element by element."""
    spsi, cpsi = portable.sin(psi), portable.cos(psi)
    nz = Uz != 0.0
    a = Ux * cpsi + Uy * spsi
    theta = np.where(nz, portable.libm(math.atan, a / Uz), np.copysign(math.pi / 2, a))
    num = Ux * spsi - Uy * cpsi
    if exact:
        num = num * portable.cos(theta)
    phi = np.where(nz, portable.libm(math.atan, num / Uz), np.copysign(math.pi / 2, num))
    U1 = Uz / (portable.cos(phi) * portable.cos(theta))
    return U1, phi, theta


class PositionLoop:
    """Reference (3,) and measured (x, y, z) (3, N), psi (N,) -> U1, phi_d, theta_d (N,) each."""

    def __init__(self, params: PositionLoopParams, T: float, n: int, limits: ThrustLimits = ThrustLimits(),
                 exact_inversion: bool = False, gravity: float = 9.8, design=None):
        p = params.pid
        self.laws = make_laws(params.controller, params, (p.x, p.y, p.z), n, T, design)
        self.limits = limits
        self.exact = exact_inversion
        self.g = float(gravity)
        self._tan_tilt = math.tan(limits.tilt_max) if limits.tilt_max is not None else None
        self._lo = limits.u1_min if limits.u1_min is not None else -math.inf
        self._hi = limits.u1_max if limits.u1_max is not None else math.inf
        self._tf = 1.0 - math.exp(-params.tilt_filter * T) if params.tilt_filter > 0 else None
        self._thrust_floor = THRUST_ANGLE_FLOORS[params.thrust_angles]
        self._tf_a = np.zeros((2, n))
        self._tf_b = np.zeros((2, n))
        self._g_row = np.array([[0.0], [0.0], [self.g]])

    def reset(self, position) -> None:
        """``position``: (3,) for every vehicle, or (3, N) one per vehicle."""
        p = np.asarray(position, float)
        self.laws.reset(p if p.ndim == 2 else np.reshape(p, (3, 1)))
        self._tf_a[...] = 0.0
        self._tf_b[...] = 0.0

    def step(self, r, y, psi, attitude=None):
        """``attitude`` (2, N): the measured (phi, theta), used (and needed) only when eq. (4) is evaluated there."""
        u = self.laws.step(r, y)
        ux, uy = u[0], u[1]
        uz = u[2] + self.g
        if not self.limits.unlimited:
            ax, ay, az = self._limit(ux, uy, uz)
            sat = (ax != ux) | (ay != uy) | (az != uz)
            if sat.any():          # nothing to feed back otherwise (the scalar loop feeds back only then too)
                self.laws.applied(np.stack([ax, ay, az - self.g]), sat)
            ux, uy, uz = ax, ay, az
        U1, phi, theta = invert_virtual_inputs(ux, uy, uz, psi, self.exact)
        if self._tf is not None:
            k, a, b = self._tf, self._tf_a, self._tf_b
            v = np.stack([phi, theta])
            a += k * (v - a)
            b += k * (a - b)
            phi, theta = b[0].copy(), b[1].copy()
        if self._thrust_floor is not None:     # eq. (4) at the measured attitude, as thrust_at_attitude
            c = np.maximum(portable.cos(attitude[0]) * portable.cos(attitude[1]), self._thrust_floor)
            U1 = U1 * portable.cos(phi) * portable.cos(theta) / c
        return U1, phi, theta

    def _limit(self, ux, uy, uz):
        """:meth:`companion.control.cascade.PositionController._limit`: tilt cone, then the thrust norm."""
        lo, hi = self._lo, self._hi
        if self._tan_tilt is not None:
            uz = np.maximum(uz, 1e-3 * self.g)
            horiz = portable.libm(math.hypot, ux, uy)
            cap = uz * self._tan_tilt
            over = horiz > cap
            s = np.where(over, cap / np.where(over, horiz, 1.0), 1.0)
            ux, uy = np.where(over, ux * s, ux), np.where(over, uy * s, uy)
        norm = np.sqrt(ux * ux + uy * uy + uz * uz)
        high = norm > hi
        low = ~high & (norm < lo) & (norm > 0)
        if high.any():
            uz_c = np.minimum(uz, hi)
            rem = np.sqrt(np.maximum(hi * hi - uz_c * uz_c, 0.0))
            horiz = portable.libm(math.hypot, ux, uy)
            pos = horiz > 0
            s = np.where(pos, np.minimum(1.0, rem / np.where(pos, horiz, 1.0)), 1.0)
            ux, uy, uz = np.where(high, ux * s, ux), np.where(high, uy * s, uy), np.where(high, uz_c, uz)
        if low.any():
            s = lo / np.where(low, norm, 1.0)
            ux, uy, uz = np.where(low, ux * s, ux), np.where(low, uy * s, uy), np.where(low, uz * s, uz)
        return ux, uy, uz


class AttitudeLoop:
    """Reference and measured (phi, theta, psi) (3, N) -> U2, U3, U4 (3, N)."""

    def __init__(self, params: AttitudeLoopParams, T: float, n: int, design=None):
        p = params.pid
        self.laws = make_laws(params.controller, params, (p.phi, p.theta, p.psi), n, T, design)

    def reset(self, attitude) -> None:
        self.laws.reset(np.reshape(np.asarray(attitude, float), (3, 1)))

    def step(self, r, y):
        return self.laws.step(r, y)

    def applied(self, u, where=True) -> None:
        self.laws.applied(u, where)
