"""The double closed loop of Fig. 2: position loop with virtual inputs eq. (3)-(6), attitude loop.

Position loop (runs in the companion): three channel laws give the virtual
inputs U_x, U_y and U_z - g (gravity compensation on z, Section III-B); eq.
(4)-(6) turn them into the collective thrust U1 and the desired roll and
pitch.  Optional limits (thrust range, tilt) model what a real vehicle
allows; the limited values are fed back to the laws (``applied``) so that
the ESOs see the input the vehicle really got (docs/architecture.md, "Limits").

Attitude loop (runs in the vehicle): three channel laws for phi, theta, psi
give U2, U3, U4 of eq. (1).

Angles follow the paper frame (x North, y West, z Up; ZYX Euler angles).
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from .eso import design_eso
from . import portable
from .gpc import GPCDesign, Preview, design_gpc, reference_input, reference_input_gains
from .laws import ADRCController, ADRCGPCController, PIDController, Tracking
from .params import AttitudeLoopParams, GPCParams, PIDGains, PositionLoopParams, law_eso
from .shaping import TiltFilter

__all__ = [
    "GRAVITY", "ThrustLimits", "virtual_inputs", "invert_virtual_inputs", "thrust_at_attitude",
    "TILT_COMPENSATION_FLOOR", "THRUST_ANGLE_FLOORS", "make_channel",
    "PositionController", "AttitudeController", "cached_gpc_design", "feedforward_rates",
]

GRAVITY = 9.8  # Table 1


DESIGN_STORE = None     # a store of designs across processes (companion.design_cache.enable); None: none


@functools.lru_cache(maxsize=64)
def cached_gpc_design(T: float, N: int, Nu: int, lam: float, alpha: float) -> GPCDesign:
    """:func:`design_gpc` for the double integrator, memoized (designs are immutable), and read from the
    process's design store when one is enabled (the vehicle's and the companion's)."""
    if DESIGN_STORE is not None:
        return DESIGN_STORE.gpc(T, N, Nu, lam, alpha, design_gpc)
    return design_gpc(T, N, Nu, lam, alpha)


def make_channel(kind: str, loop: PositionLoopParams | AttitudeLoopParams, pid: PIDGains, T: float):
    """One channel law of ``kind`` built from a loop's parameters."""
    if kind == "pid":
        return PIDController(pid.kp, pid.ki, pid.kd, T)
    e = law_eso(loop, kind)
    eso = design_eso(e.omega_o, e.b0, T, e.discretization)
    if kind == "adrc":
        return ADRCController(eso, loop.adrc.omega_c)
    if kind == "adrc-gpc":
        g: GPCParams = loop.gpc
        design = cached_gpc_design(float(T), g.N, g.Nu, g.lam, g.alpha)
        if g.constraints == "qp":
            # Bounds on u reach the law through ADRCGPCController.set_input_bounds (None until given).
            from .constrained import ConstrainedGPCLaw, design_constrained_gpc
            design = ConstrainedGPCLaw(design_constrained_gpc(design, g.du_max), g.solver)
        return ADRCGPCController(eso, design, g.feedback)
    raise ValueError(f"unknown controller kind {kind!r}")


def _apply(rows, gains) -> np.ndarray:
    """``rows`` (3, L) times a gain vector (L,) -> (3,), or times gain rows (Nu, L) -> (3, Nu): one fixed-order
    product per row of gains (portable.matvec, the sums portable.matmul forms, in Nu operations instead of L)."""
    if gains.ndim == 1:
        return portable.matvec(rows, gains)
    return np.column_stack([portable.matvec(rows, g) for g in gains])


def feedforward_rates(reference, ahead, T: float):
    """((vx, vy, vz), (ax, ay, az)) of a reference known ahead, from r(k) and the next two periods r(k+1), r(k+2)
    (``ahead[:, :2]``): the second-order one-sided differences, exact on a parabola."""
    v, a = [], []
    for i, r0 in enumerate(reference):
        r1, r2 = float(ahead[i][0]), float(ahead[i][1])
        v.append((-3.0 * r0 + 4.0 * r1 - r2) / (2.0 * T))
        a.append((r0 - 2.0 * r1 + r2) / (T * T))
    return tuple(v), tuple(a)


def virtual_inputs(U1: float, phi: float, theta: float, psi: float) -> tuple[float, float, float]:
    """Eq. (3): (U_x, U_y, U_z) produced by thrust U1 at attitude (phi, theta, psi)."""
    sphi, cphi = math.sin(phi), math.cos(phi)
    sth, cth = math.sin(theta), math.cos(theta)
    spsi, cpsi = math.sin(psi), math.cos(psi)
    return (U1 * (sth * cphi * cpsi + sphi * spsi),
            U1 * (sth * cphi * spsi - sphi * cpsi),
            U1 * cth * cphi)


def invert_virtual_inputs(Ux: float, Uy: float, Uz: float, psi: float, exact: bool = False):
    """Eq. (4)-(6): (U1, phi_d, theta_d) from the virtual inputs at yaw psi.

    The paper's eq. (6) drops a cos(theta) factor: the exact inverse of eq. (3)
    is phi = arctan(cos(theta) (U_x sin psi - U_y cos psi) / U_z).  ``exact``
    selects it; the default is the paper's form.
    """
    spsi, cpsi = math.sin(psi), math.cos(psi)
    theta = math.atan((Ux * cpsi + Uy * spsi) / Uz) if Uz != 0.0 else math.copysign(math.pi / 2, Ux * cpsi + Uy * spsi)
    num = Ux * spsi - Uy * cpsi
    if exact:
        num *= math.cos(theta)
    phi = math.atan(num / Uz) if Uz != 0.0 else math.copysign(math.pi / 2, num)
    U1 = Uz / (math.cos(phi) * math.cos(theta))
    return U1, phi, theta


TILT_COMPENSATION_FLOOR = 0.5    # cos 60 deg: the least cos phi cos theta ``measured-bounded`` divides by


def thrust_at_attitude(U1: float, phi_d: float, theta_d: float, phi: float, theta: float,
                       floor: float = -math.inf) -> float:
    """Eq. (4) at the attitude (phi, theta) instead of the desired (phi_d, theta_d) of eq. (5)-(6): the same
    U_z = U1 cos(phi_d) cos(theta_d), divided by cos(phi) cos(theta) (floored at ``floor``).  An infinite angle
    gives NaN (no command), as numpy's cosine does, where ``math.cos`` raises."""
    if not math.isfinite(phi + theta + phi_d + theta_d):
        return math.nan
    return U1 * math.cos(phi_d) * math.cos(theta_d) / max(math.cos(phi) * math.cos(theta), floor)


# PositionLoopParams.thrust_angles -> the floor of cos phi cos theta (None: eq. (4) at the desired angles)
THRUST_ANGLE_FLOORS = {"desired": None, "measured": -math.inf, "measured-bounded": TILT_COMPENSATION_FLOOR}


def _finite(v: float) -> float | None:
    return v if math.isfinite(v) else None


@dataclass(frozen=True)
class ThrustLimits:
    """What the vehicle accepts: U1 in [u1_min, u1_max] (m/s^2) and tilt <= tilt_max (rad); None = unlimited."""

    u1_min: float | None = None
    u1_max: float | None = None
    tilt_max: float | None = None

    @property
    def unlimited(self) -> bool:
        return self.u1_min is None and self.u1_max is None and self.tilt_max is None


class PositionController:
    """Position loop: reference (x, y, z) and measured (x, y, z, psi) -> (U1, phi_d, theta_d).

    With ``params.thrust_angles`` other than ``desired``, eq. (4) divides U_z by the measured attitude's
    cos phi cos theta (:func:`thrust_at_attitude`): :meth:`step` then takes the measured (phi, theta) too."""

    def __init__(self, params: PositionLoopParams, T: float, limits: ThrustLimits = ThrustLimits(),
                 exact_inversion: bool = False, gravity: float = GRAVITY):
        self.params = params
        self.T = float(T)
        self.limits = limits
        self.exact = exact_inversion
        self.g = float(gravity)
        kind = params.controller
        self.channels = (make_channel(kind, params, params.pid.x, T),
                         make_channel(kind, params, params.pid.y, T),
                         make_channel(kind, params, params.pid.z, T))
        self.saturated = False
        self._bounded = not limits.unlimited and getattr(self.channels[0], "constrained", False)
        self._u1_range = (limits.u1_min if limits.u1_min is not None else -math.inf,
                          limits.u1_max if limits.u1_max is not None else math.inf)
        self._tilt_box = math.tan(limits.tilt_max) / math.sqrt(2.0) if limits.tilt_max is not None else math.inf
        self.tilt_filter = TiltFilter(params.tilt_filter, T) if params.tilt_filter > 0 else None
        self._thrust_floor = THRUST_ANGLE_FLOORS[params.thrust_angles]
        # With gpc.preview the GPC law takes the reference over its horizon (Preview): the closed-form law one
        # term per axis, the constrained one (without a rate limit) a term per move; the other laws take r(k).
        # The reference's input (gpc.reference_input) is bounded by g per axis (z: and by the thrust range): a path
        # accelerates less, but a kink in the reference (a waypoint's corner, a segment's end) is an impulse of
        # Delta v / T, which no vehicle gives and which, planned for, rings a slow airframe (README).
        g = params.gpc
        self.preview_gains = self._ff_gains = None
        if kind == "adrc-gpc" and g.preview and (g.constraints == "none" or g.du_max is None):
            design = (self.channels[0].gpc.qp if g.constraints == "qp"
                      else cached_gpc_design(float(T), g.N, g.Nu, g.lam, g.alpha))
            self.preview_gains, self._ff_gains = design.preview_gains, design.feedforward_gains
            self._preview_all = (design.preview_gains if design.feedforward_gains is None
                                 else np.concatenate([design.preview_gains, design.feedforward_gains], axis=-1))
            self._preview_row = np.empty((3, self._preview_all.shape[-1]))   # r(k), the window, u_ff: a period's
            g0 = self.g
            self._ff_lo = np.array([[-g0], [-g0], [max(self._u1_range[0] - g0, -g0)]])
            self._ff_hi = np.array([[g0], [g0], [min(self._u1_range[1] - g0, g0)]])
            if design.feedforward_gains is not None:
                # Where every second difference of the window is within half the smallest bound times T^2, no
                # u_ff reaches a bound (each is at most twice one): the law is then one linear map of the window.
                self._unbounded = design.preview_gains + (
                    reference_input_gains(design.feedforward_gains, T) if design.feedforward_gains.ndim == 1
                    else np.array([reference_input_gains(row, T) for row in design.feedforward_gains]))
                self._d2_max = 0.5 * min(g0, -float(self._ff_lo[2, 0]), float(self._ff_hi[2, 0])) * T * T
        # With feedforward, ADRC and PID take the reference's rate and acceleration (laws.Tracking): given
        # (``rates``, a shaped reference's) or from the next two periods of a reference known ahead.
        self.feedforward = params.feedforward and kind in ("adrc", "pid")

    @property
    def horizon(self) -> int | None:
        """Periods of future reference :meth:`step` takes (``ahead``), or None when the law takes none: the GPC's
        horizon with preview, two for ADRC's and PID's feed-forward."""
        if self.preview_gains is not None:
            return self.preview_gains.shape[-1] - 1
        return 2 if self.feedforward else None

    def reset(self, x: float, y: float, z: float) -> None:
        for ch, v in zip(self.channels, (x, y, z)):
            ch.reset(v)
        if self.tilt_filter is not None:
            self.tilt_filter.reset()

    def step(self, reference, measurement, attitude=None, ahead=None, rates=None) -> tuple[float, float, float]:
        """``attitude``: the measured (phi, theta), used (and needed) only when eq. (4) is evaluated there.
        ``ahead``: the reference (x, y, z) at the next :attr:`horizon` periods, shape (3, horizon), when it is known
        (a mission's); ignored by a law that does not preview.  ``rates``: the reference's ((vx, vy, vz),
        (ax, ay, az)) when they are known (a shaped reference's), fed forward in place of ``ahead``'s."""
        if self.feedforward:
            if rates is None and ahead is not None:
                rates = feedforward_rates(reference, ahead, self.T)
            if rates is not None:
                reference = tuple(Tracking(float(r), float(v), float(a)) for r, v, a in zip(reference, *rates))
        elif ahead is not None and self.preview_gains is not None:
            terms = self._preview_terms(reference, ahead)
            reference = tuple(Preview(float(r), float(t) if terms.ndim == 1 else t) for r, t in zip(reference, terms))
        U1, phi_d, theta_d = self._step(reference, measurement)
        if self.tilt_filter is not None:
            phi_d, theta_d = self.tilt_filter.step((phi_d, theta_d))
        if self._thrust_floor is not None:
            if attitude is None:
                raise ValueError(f"thrust_angles: {self.params.thrust_angles} needs the measured attitude")
            U1 = thrust_at_attitude(U1, phi_d, theta_d, attitude[0], attitude[1], self._thrust_floor)
        return U1, phi_d, theta_d

    def _preview_terms(self, reference, ahead) -> np.ndarray:
        """sum_i c_i r(k+i) + sum_i f_i u_ff(k+i) per axis (companion.control.gpc): r(k), then the window
        r(k+1..k+N), then the reference's input, bounded, in one row per axis and one product; (3,), or (3, Nu)
        for the constrained law (a term per move)."""
        n = ahead.shape[1]
        row = self._preview_row
        row[:, 0] = reference
        row[:, 1:n + 1] = ahead
        if self._ff_gains is None:
            return _apply(row, self._preview_all)
        window = row[:, :n + 1]
        if np.abs(np.diff(window, n=2)).max() <= self._d2_max:     # a smooth path: no bound acts
            return _apply(window, self._unbounded)
        u_ff = reference_input(window, self.T, out=row[:, n + 1:])
        np.minimum(np.maximum(u_ff, self._ff_lo, out=u_ff), self._ff_hi, out=u_ff)
        return _apply(row, self._preview_all)

    def _step(self, reference, measurement) -> tuple[float, float, float]:
        rx, ry, rz = reference
        x, y, z, psi = measurement
        cx, cy, cz = self.channels
        if self._bounded:
            # Constrained GPC (gpc.constraints: qp): the limits enter the laws' cost.  z first: its input
            # range is the thrust range; x and y then get the box inside the tilt cone at this U_z.
            lo, hi = self._u1_range
            cz.set_input_bounds(_finite(lo - self.g), _finite(hi - self.g))
            uz = cz.step(rz, z) + self.g
            b = _finite(max(uz, 0.0) * self._tilt_box)
            cx.set_input_bounds(None if b is None else -b, b)
            cy.set_input_bounds(None if b is None else -b, b)
            ux = cx.step(rx, x)
            uy = cy.step(ry, y)
        else:
            ux = cx.step(rx, x)
            uy = cy.step(ry, y)
            uz = cz.step(rz, z) + self.g
        lim = self.limits
        if lim.unlimited:
            self.saturated = False
            return invert_virtual_inputs(ux, uy, uz, psi, self.exact)
        ax, ay, az = self._limit(ux, uy, uz)
        self.saturated = (ax, ay, az) != (ux, uy, uz)
        if self.saturated:
            cx.applied(ax)
            cy.applied(ay)
            cz.applied(az - self.g)
        return invert_virtual_inputs(ax, ay, az, psi, self.exact)

    def accelerate(self, ax: float, ay: float, az: float, psi: float) -> tuple[float, float, float]:
        """(U1, phi_d, theta_d) for the acceleration (ax, ay, az) (paper frame, m/s^2, gravity not included) at
        yaw psi, within the limits: eq. (4)-(6) without the channel laws (an acceleration set-point), at the
        desired angles whatever ``thrust_angles`` says (the vehicle's built-in acceleration control)."""
        ux, uy, uz = ax, ay, az + self.g
        if not self.limits.unlimited:
            ux, uy, uz = self._limit(ux, uy, uz)
        return invert_virtual_inputs(ux, uy, uz, psi, self.exact)

    def _limit(self, ux: float, uy: float, uz: float) -> tuple[float, float, float]:
        lim = self.limits
        lo = lim.u1_min if lim.u1_min is not None else -math.inf
        hi = lim.u1_max if lim.u1_max is not None else math.inf
        if lim.tilt_max is not None:
            # Keep the vertical demand, shrink the horizontal one to the tilt cone.
            uz = max(uz, 1e-3 * self.g)
            horiz = math.hypot(ux, uy)
            cap = uz * math.tan(lim.tilt_max)
            if horiz > cap:
                s = cap / horiz
                ux, uy = ux * s, uy * s
        norm = math.sqrt(ux * ux + uy * uy + uz * uz)
        if norm > hi:
            # Vertical first: keep altitude authority, give the horizontal axes what is left.
            uz_c = min(uz, hi)
            rem = math.sqrt(max(hi * hi - uz_c * uz_c, 0.0))
            horiz = math.hypot(ux, uy)
            s = min(1.0, rem / horiz) if horiz > 0 else 1.0
            ux, uy, uz = ux * s, uy * s, uz_c
        elif norm < lo and norm > 0:
            s = lo / norm
            ux, uy, uz = ux * s, uy * s, uz * s
        return ux, uy, uz

    def telemetry(self):
        return tuple(ch.telemetry() for ch in self.channels)


class AttitudeController:
    """Attitude loop: reference (phi, theta, psi) and measured (phi, theta, psi) -> (U2, U3, U4)."""

    def __init__(self, params: AttitudeLoopParams, T: float):
        self.params = params
        self.T = float(T)
        kind = params.controller
        self.channels = (make_channel(kind, params, params.pid.phi, T),
                         make_channel(kind, params, params.pid.theta, T),
                         make_channel(kind, params, params.pid.psi, T))

    def reset(self, phi: float, theta: float, psi: float) -> None:
        for ch, v in zip(self.channels, (phi, theta, psi)):
            ch.reset(v)

    def step(self, reference, measurement) -> tuple[float, float, float]:
        c1, c2, c3 = self.channels
        return (c1.step(reference[0], measurement[0]),
                c2.step(reference[1], measurement[1]),
                c3.step(reference[2], measurement[2]))

    def applied(self, u2: float, u3: float, u4: float) -> None:
        c1, c2, c3 = self.channels
        c1.applied(u2)
        c2.applied(u3)
        c3.applied(u4)

    def telemetry(self):
        return tuple(ch.telemetry() for ch in self.channels)
