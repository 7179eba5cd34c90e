"""Reference shaping: a position reference limited in velocity and acceleration, per axis.

A step in the mission reference asks the loop for an infinite velocity; against
a real airframe's thrust and tilt limits that drives the loop into saturation
(PX4 smooths its set-points the same way before ``PositionControl``, with its
``MPC_XY_VEL_MAX`` / ``MPC_ACC_HOR`` limits).  :class:`ReferenceShaper` follows
the target with the time-optimal profile of a double integrator bounded by
``v_max`` and ``a_max``: the velocity it asks for is
``sign(e) min(v_max, sqrt(2 a_max |e|))`` for a remaining distance e (it can
always stop in time), reached at most at ``a_max``.  Pure: no clocks; ``T`` is
the control period.
"""
from __future__ import annotations

import math

__all__ = ["ReferenceShaper"]


class ReferenceShaper:
    """Shape an (x, y, z) reference: |velocity| <= v_max and |acceleration| <= a_max on each axis."""

    __slots__ = ("v_max", "a_max", "T", "r", "v")

    def __init__(self, v_max: float, a_max: float, T: float):
        for name, val in (("v_max", v_max), ("a_max", a_max), ("T", T)):
            if not (val > 0 and math.isfinite(val)):
                raise ValueError(f"{name} must be > 0 and finite, got {val!r}")
        self.v_max, self.a_max, self.T = float(v_max), float(a_max), float(T)
        self.r = [0.0, 0.0, 0.0]
        self.v = [0.0, 0.0, 0.0]

    def reset(self, position, velocity=(0.0, 0.0, 0.0)) -> None:
        """Start at ``position`` (the vehicle's, typically) with ``velocity``, each clipped to v_max."""
        self.r = [float(p) for p in position]
        self.v = [max(-self.v_max, min(self.v_max, float(u))) for u in velocity]

    def step(self, target) -> tuple[float, float, float]:
        """The shaped reference one period on, towards ``target``."""
        T, a_max, v_max = self.T, self.a_max, self.v_max
        dv_max = a_max * T
        for i in range(3):
            e = target[i] - self.r[i]
            # Brake in time: the speed from which a_max stops within |e| (one period of margin).
            v_des = math.copysign(min(v_max, math.sqrt(2.0 * a_max * max(abs(e) - abs(self.v[i]) * T, 0.0))), e)
            v = self.v[i] + max(-dv_max, min(dv_max, v_des - self.v[i]))
            if abs(e) <= abs(v) * T and abs(v) <= dv_max:
                self.r[i], v = float(target[i]), 0.0          # arrived: land exactly on the target
            else:
                self.r[i] += v * T
            self.v[i] = v
        return self.r[0], self.r[1], self.r[2]
