"""Single-channel control laws: ADRC, ADRC-GPC and PID (Sections III-B and V of the paper).

Every law has the same interface:

* ``step(reference, measurement) -> u``: one control period;
* ``applied(u)``: tell the law the input that was actually applied over the
  period just computed (after saturation).  ADRC and ADRC-GPC feed it to the
  ESO (DESIGN.md section 6: a saturated loop stays stable only then); PID
  ignores it;
* ``reset(y0)``: start at rest at output y0;
* ``telemetry() -> (z1, z2, z3, u0)``: observer state and virtual input
  (NaN where a law has none).

ADRC (eq. (9)-(12)):  u0 = wc^2 (r - z1) - 2 wc z2,  u = (u0 - z3) / b0.
ADRC-GPC (eq. (12), (28)):  u0 from the GPC law, u = (u0 - z3) / b0.  The
ESO update uses y(k) and u(k-1) before u(k) is computed (the "current"
observer, see :mod:`companion.control.eso`).

Which output the GPC law feeds back is a choice the paper leaves implicit.
Eq. (28) writes y(k); but the paper's noise analysis (Fig. 4, eq. (35)) has
measurement noise reach the loop only through the ESO, which holds when the
GPC acts on the ESO's output estimate z1.  ``feedback="estimate"`` (default)
uses z1; ``feedback="measurement"`` uses y(k) as printed.  Noise-free the two
give the same response to four digits; with the noise of Section V-B the
measured output passes through the high-frequency gain of C (about 4850 in
the position loop) and degrades tracking severalfold.
"""
from __future__ import annotations

import math

from .eso import ESODesign, ExtendedStateObserver
from .gpc import GPCDesign, GPCLaw

__all__ = ["ADRCController", "ADRCGPCController", "PIDController"]

_NAN = float("nan")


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

    def step(self, reference: float, measurement: float) -> float:
        z1, z2, z3 = self.eso.update(measurement, self._u_prev)
        u0 = self._kp * (reference - z1) - self._kd * z2
        u = (u0 - z3) / self.b0
        self._u0 = u0
        self._u_prev = u
        return u


class ADRCGPCController(_ObserverBased):
    """ADRC-GPC: ESO compensation (eq. (12)) with the GPC law of eq. (28) on the compensated channel."""

    __slots__ = ("gpc", "feedback", "_use_estimate")

    FEEDBACKS = ("estimate", "measurement")

    def __init__(self, eso: ESODesign, gpc: GPCDesign, feedback: str = "estimate"):
        super().__init__(eso)
        if abs(gpc.T - eso.T) > 1e-12:
            raise ValueError(f"ESO sample time {eso.T} differs from GPC sample time {gpc.T}")
        if feedback not in self.FEEDBACKS:
            raise ValueError(f"feedback must be one of {', '.join(self.FEEDBACKS)}, got {feedback!r}")
        self.gpc = GPCLaw(gpc)
        self.feedback = feedback
        self._use_estimate = feedback == "estimate"

    def reset(self, y0: float = 0.0) -> None:
        super().reset(y0)
        self.gpc.reset(y0)

    def step(self, reference: float, measurement: float) -> float:
        z1, _, z3 = self.eso.update(measurement, self._u_prev)
        u0 = self.gpc.step(reference, z1 if self._use_estimate else measurement)
        u = (u0 - z3) / self.b0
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

    def step(self, reference: float, measurement: float) -> float:
        e = reference - measurement
        ep = e if self._e_prev is None else self._e_prev
        self._i += e * self.T
        u = self.kp * e + self.ki * self._i + self.kd * (e - ep) / self.T
        self._e_prev = e
        self._u = u
        return u

    def applied(self, u: float) -> None:
        return None

    def telemetry(self) -> tuple[float, float, float, float]:
        return _NAN, _NAN, _NAN, self._u
