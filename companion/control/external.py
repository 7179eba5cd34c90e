"""The external force on the airframe, estimated beside the position loop, not in it.

The position loop's ESOs (eq. (9)-(11)) take the commanded virtual input as their channel's input, so their z3,
the total disturbance, holds what the inner loop has not yet delivered (the tilt lags its set-point) besides the
force from outside, and their bandwidth is the loop's design, bounded by its stability (the x500's is 1 rad/s,
where Dryden turbulence keeps 7 % of its variance above it).  This observer extends the velocity instead, one
channel per axis: v' = a + f with a the acceleration the thrust gives at the *measured* attitude, eq. (3) with the
loop's thrust command U1 (less gravity on z), and f the extended state.  Its f is then the acceleration the
thrust does not explain: the wind's drag (or a payload, or an error of the thrust model) per unit mass.  It reads
the measured velocity (a flight stack's estimator gives it), not the position twice differentiated, and out of the
loop its bandwidth is chosen for the estimate alone (``PositionLoopParams.external_observer``).

Discrete form, as eq. (9)-(11)'s ``zoh-current``: predict with the last period's input, correct with this period's
measurement, v^(k) = v^-(k) + l1 e, f^(k) = f^(k-1) + l2 e, e = v(k) - v^-(k), v^-(k) = v^(k-1) + T (a(k-1) +
f^(k-1)); the error's two poles at exp(-omega_o T): l1 = 1 - beta^2, l2 = (1 - beta)^2 / T.
"""
from __future__ import annotations

import math

from .cascade import GRAVITY, virtual_inputs

__all__ = ["ExternalForceObserver"]


class ExternalForceObserver:
    """(vx, vy, vz) measured velocity, (phi, theta, psi) measured attitude and the thrust U1 (m/s^2) commanded for
    the next period -> the external acceleration per axis (m/s^2, paper frame)."""

    __slots__ = ("T", "g", "l1", "l2", "v", "f", "_a")

    def __init__(self, omega_o: float, T: float, gravity: float = GRAVITY):
        if not (omega_o > 0 and math.isfinite(omega_o)):
            raise ValueError(f"omega_o must be > 0, got {omega_o!r}")
        if not (T > 0 and math.isfinite(T)):
            raise ValueError(f"sample time T must be > 0, got {T!r}")
        beta = math.exp(-omega_o * T)
        self.T, self.g = float(T), float(gravity)
        self.l1, self.l2 = 1.0 - beta * beta, (1.0 - beta) ** 2 / T
        self.v = [0.0, 0.0, 0.0]
        self.f = [0.0, 0.0, 0.0]
        self._a = (0.0, 0.0, 0.0)

    def reset(self, velocity) -> None:
        """At ``velocity`` with no force (and no thrust input yet)."""
        self.v = [float(u) for u in velocity]
        self.f = [0.0, 0.0, 0.0]
        self._a = (0.0, 0.0, 0.0)

    def step(self, velocity, attitude, U1: float) -> tuple[float, float, float]:
        """Correct with this period's measured velocity and the last period's input; then take this period's:
        eq. (3) at the measured attitude with U1, the thrust commanded now (it acts over the next period)."""
        T, l1, l2, v, f = self.T, self.l1, self.l2, self.v, self.f
        for i in range(3):
            predicted = v[i] + T * (self._a[i] + f[i])
            e = float(velocity[i]) - predicted
            v[i] = predicted + l1 * e
            f[i] = f[i] + l2 * e
        ux, uy, uz = virtual_inputs(float(U1), *(float(a) for a in attitude))
        self._a = (ux, uy, uz - self.g)
        return f[0], f[1], f[2]
