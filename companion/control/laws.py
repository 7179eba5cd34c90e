"""Single-channel control laws: ADRC, ADRC-GPC and PID (Sections III-B and V of the paper).

Every law has the same interface:

* ``step(reference, measurement) -> u``: one control period;
* ``applied(u)``: tell the law the input that was actually applied over the
  period just computed (after saturation).  ADRC and ADRC-GPC feed it to the
  ESO (a saturated loop stays stable only then: Herbst 2013); PID
  ignores it;
* ``reset(y0)``: start at rest at output y0;
* ``telemetry() -> (z1, z2, z3, u0)``: observer state and virtual input
  (NaN where a law has none).

ADRC (eq. (9)-(12)):  u0 = wc^2 (r - z1) - 2 wc z2,  u = (u0 - z3) / b0.
With a reference known with its rate and acceleration (:class:`Tracking`: a mission's path, a shaped
set-point), ADRC tracks it as linear ADRC does (Gao 2003): u0 = wc^2 (r - z1) + 2 wc (r' - z2) + r'', and
the PID adds r'' to its output (its derivative on the error already carries r').  A plain float is a
reference with no known rate: eq. (12) as printed.
ADRC-GPC (eq. (12), (28)):  u0 from the GPC law, u = (u0 - z3) / b0.  The
ESO update uses y(k) and u(k-1) before u(k) is computed (the "current"
observer, see :mod:`companion.control.eso`).

Which output the GPC law feeds back is a choice the paper leaves implicit.
Eq. (28) writes y(k); but the paper's noise analysis (Fig. 4, eq. (35)) has
measurement noise reach the loop only through the ESO, which holds when the
GPC acts on the ESO's output estimate z1.  ``feedback="estimate"`` (the
parameters' default) uses z1; ``feedback="measurement"`` uses y(k) as
printed, and the paper's experiments read it so (``readings.feedback``, the
fit to Tables 2-4).  With ZOH ESOs and no noise the two give the same
response to four digits; with forward-Euler ESOs the lagging z1 makes the
paper's ADRC-GPC diverge.  Under noise drawn afresh every period the
measured output passes through the high-frequency gain of C (about 4850 in
the position loop) and degrades tracking severalfold; under Simulink's held
noise of Section V-B the two give Table 3 within 2 %.
"""
from __future__ import annotations

import math
from typing import NamedTuple

from .constrained import ConstrainedGPCLaw
from .eso import ESODesign, ExtendedStateObserver
from .gpc import GPCDesign, GPCLaw

__all__ = ["ADRCController", "ADRCGPCController", "PIDController", "Tracking"]

_NAN = float("nan")


class Tracking(NamedTuple):
    """A reference with its known rate and acceleration (feed-forward), as ADRC and PID take it."""

    now: float
    rate: float
    accel: float


class _ObserverBased:
    __slots__ = ("eso", "b0", "_u_prev", "_u0")

    def __init__(self, eso: ESODesign):
        self.eso = ExtendedStateObserver(eso)
        self.b0 = eso.b0
        self._u_prev = 0.0
        self._u0 = 0.0

    def reset(self, y0: float = 0.0) -> None:
        self.eso.reset(y0)
        self._u_prev = 0.0
        self._u0 = 0.0

    def applied(self, u: float) -> None:
        self._u_prev = float(u)

    def telemetry(self) -> tuple[float, float, float, float]:
        e = self.eso
        return e.z1, e.z2, e.z3, self._u0


class ADRCController(_ObserverBased):
    """Linear ADRC with a PD law on the ESO states (bandwidth omega_c)."""

    __slots__ = ("omega_c", "_kp", "_kd")

    def __init__(self, eso: ESODesign, omega_c: float):
        if not (omega_c > 0 and math.isfinite(omega_c)):
            raise ValueError(f"omega_c must be > 0, got {omega_c!r}")
        super().__init__(eso)
        self.omega_c = float(omega_c)
        self._kp = omega_c * omega_c
        self._kd = 2.0 * omega_c

    def step(self, reference: float | Tracking, measurement: float) -> float:
        z1, z2, z3 = self.eso.update(measurement, self._u_prev)
        if type(reference) is Tracking:
            r, rate, accel = reference
            u0 = self._kp * (r - z1) + self._kd * (rate - z2) + accel
        else:
            u0 = self._kp * (reference - z1) - self._kd * z2
        u = (u0 - z3) / self.b0
        self._u0 = u0
        self._u_prev = u
        return u


class ADRCGPCController(_ObserverBased):
    """ADRC-GPC: ESO compensation (eq. (12)) with the GPC law of eq. (28) on the compensated channel.

    ``gpc`` is a :class:`GPCDesign` (the unconstrained law of eq. (28)) or a
    :class:`~companion.control.constrained.ConstrainedGPCLaw` (``gpc.constraints:
    qp``: the cost (25) as a QP under input and input-rate limits).  With the
    constrained law, :meth:`set_input_bounds` gives the limits of the real
    input u; each period they become limits on u0 = b0 u + z3 (eq. (12)) with
    the ESO's current z3, held over the control horizon.  The returned u is in
    [lo, hi] exactly.  ``applied(u)`` still feeds the realized input back to
    the ESO and to the GPC's past input (anti-windup under any further
    limiting, Herbst 2013).
    """

    __slots__ = ("gpc", "feedback", "_use_estimate", "_qp", "_lo", "_hi")

    FEEDBACKS = ("estimate", "measurement")

    def __init__(self, eso: ESODesign, gpc: GPCDesign | ConstrainedGPCLaw, feedback: str = "estimate"):
        super().__init__(eso)
        self._qp = isinstance(gpc, ConstrainedGPCLaw)
        T = gpc.design.T if self._qp else gpc.T
        if abs(T - eso.T) > 1e-12:
            raise ValueError(f"ESO sample time {eso.T} differs from GPC sample time {T}")
        if feedback not in self.FEEDBACKS:
            raise ValueError(f"feedback must be one of {', '.join(self.FEEDBACKS)}, got {feedback!r}")
        self.gpc = gpc if self._qp else GPCLaw(gpc)
        self.feedback = feedback
        self._use_estimate = feedback == "estimate"
        self._lo = self._hi = None

    @property
    def constrained(self) -> bool:
        """True when the law takes input bounds (:meth:`set_input_bounds`)."""
        return self._qp

    def set_input_bounds(self, lo: float | None, hi: float | None) -> None:
        """Limits on the real input u for the next periods (None: that side unbounded); kept until changed.

        The position loop, whose limits depend on the state (thrust range and
        tilt, eq. (3)-(6)), calls this every period before :meth:`step` with
        the range of the channel's input: for z, u = U_z - g, so (U1_min - g,
        U1_max - g) near level flight; for x and y, a box inside the tilt cone
        |(U_x, U_y)| <= U_z tan(tilt_max), e.g. +-U_z tan(tilt_max) / sqrt(2)
        with the U_z of the same period (step z first).  Limits that are not a
        box per axis (the cone, the thrust norm) are still met by limiting
        afterwards and calling :meth:`applied`.
        """
        if not self._qp:
            raise ValueError("input bounds need the constrained GPC law (gpc.constraints: qp)")
        for name, v in (("lo", lo), ("hi", hi)):
            if v is not None and math.isnan(v):
                raise ValueError(f"input bound {name} is NaN")
        lo = None if lo is None or lo == -math.inf else float(lo)
        hi = None if hi is None or hi == math.inf else float(hi)
        if lo is not None and hi is not None and lo > hi:
            raise ValueError(f"input bounds are inverted: lo {lo!r} > hi {hi!r}")
        self._lo, self._hi = lo, hi

    def reset(self, y0: float = 0.0) -> None:
        super().reset(y0)
        self.gpc.reset(y0)

    def step(self, reference: float, measurement: float) -> float:
        z1, _, z3 = self.eso.update(measurement, self._u_prev)
        y = z1 if self._use_estimate else measurement
        if not self._qp:
            u0 = self.gpc.step(reference, y)
            u = (u0 - z3) / self.b0
        else:
            lo, hi, b0 = self._lo, self._hi, self.b0
            lo0 = None if lo is None else b0 * lo + z3
            hi0 = None if hi is None else b0 * hi + z3
            if b0 < 0:
                lo0, hi0 = hi0, lo0
            u0 = self.gpc.step(reference, y, lo0, hi0)
            u = (u0 - z3) / b0
            if lo is not None and u < lo:   # rounding of the conversion only
                u = lo
            if hi is not None and u > hi:
                u = hi
        self._u0 = u0
        self._u_prev = u
        return u

    def applied(self, u: float) -> None:
        u = float(u)
        if u != self._u_prev:
            # The virtual input the compensated channel really saw is b0 u + z3.
            self.gpc.applied(self.b0 * u + self.eso.z3)
        self._u_prev = u


class PIDController:
    """Parallel PID on the error, rectangular integral, backward-difference derivative.

    The derivative's first sample uses the first error as its past value, so a
    step at start-up causes no derivative kick.
    """

    __slots__ = ("kp", "ki", "kd", "T", "_i", "_e_prev", "_u")

    def __init__(self, kp: float, ki: float, kd: float, T: float):
        for name, v in (("kp", kp), ("ki", ki), ("kd", kd)):
            if not math.isfinite(v):
                raise ValueError(f"{name} must be finite, got {v!r}")
        if not (T > 0):
            raise ValueError(f"sample time T must be > 0, got {T!r}")
        self.kp, self.ki, self.kd, self.T = float(kp), float(ki), float(kd), float(T)
        self._i = 0.0
        self._e_prev = None
        self._u = 0.0

    def reset(self, y0: float = 0.0) -> None:
        self._i = 0.0
        self._e_prev = None
        self._u = 0.0

    def step(self, reference: float | Tracking, measurement: float) -> float:
        ff = 0.0
        if type(reference) is Tracking:
            reference, ff = reference.now, reference.accel
        e = reference - measurement
        ep = e if self._e_prev is None else self._e_prev
        self._i += e * self.T
        u = self.kp * e + self.ki * self._i + self.kd * (e - ep) / self.T + ff
        self._e_prev = e
        self._u = u
        return u

    def applied(self, u: float) -> None:
        return None

    def telemetry(self) -> tuple[float, float, float, float]:
        return _NAN, _NAN, _NAN, self._u
