"""Reference shaping: a position reference limited in velocity and acceleration, per axis.

A step in the mission reference asks the loop for an infinite velocity; against
a real airframe's thrust and tilt limits that drives the loop into saturation
(PX4 smooths its set-points the same way before ``PositionControl``, with its
``MPC_XY_VEL_MAX`` / ``MPC_ACC_HOR`` limits).  :class:`ReferenceShaper` follows
the target with the time-optimal profile of a double integrator bounded by
``v_max`` and ``a_max``: the velocity it asks for is
``sign(e) min(v_max, sqrt(2 a_max |e|))`` for a remaining distance e (it can
always stop in time), reached at most at ``a_max``.  Pure: no clocks; ``T`` is
the control period.  The same shaper, one axis, limits the yaw set-point's rate
and acceleration (PX4's ``MPC_YAWRAUTO_MAX`` / ``MPC_YAWRAUTO_ACC``): the
realistic airframe has about 0.3 rad/s^2 of yaw authority, and a 1 rad yaw step
fed straight to a loop with a 15 rad/s crossover overshoots by 0.7 rad in
saturation and rings for 15 s.

:class:`TiltFilter` shapes the attitude loop's reference in frequency instead:
a critically damped second-order low-pass (two first-order sections, pole
exp(-w_f T)) on the roll and pitch set-points the position loop sends.  The
position loop's measurement noise reaches the attitude loop's input through
that loop's reference gain (:mod:`companion.tuning.cascade`, noise_command);
the filter cuts the path by (w / w_f)^2 above its cutoff w_f, at the price of
phase lag inside the position loop (2 atan(w / w_f) at w).
"""
from __future__ import annotations

import math

__all__ = ["ReferenceShaper", "TiltFilter", "tilt_filter_response"]


class ReferenceShaper:
    """Shape a reference of ``axes`` components: |velocity| <= v_max and |acceleration| <= a_max on each."""

    __slots__ = ("v_max", "a_max", "T", "r", "v", "a", "axes")

    def __init__(self, v_max: float, a_max: float, T: float, axes: int = 3):
        for name, val in (("v_max", v_max), ("a_max", a_max), ("T", T)):
            if not (val > 0 and math.isfinite(val)):
                raise ValueError(f"{name} must be > 0 and finite, got {val!r}")
        self.v_max, self.a_max, self.T = float(v_max), float(a_max), float(T)
        self.axes = int(axes)
        self.r = [0.0] * self.axes
        self.v = [0.0] * self.axes
        self.a = [0.0] * self.axes        # the last period's acceleration (the reference's, fed forward)

    def reset(self, position, velocity=None) -> None:
        """Start at ``position`` (the vehicle's, typically) with ``velocity`` (default at rest), clipped to v_max."""
        self.r = [float(p) for p in position]
        vel = velocity if velocity is not None else (0.0,) * self.axes
        self.v = [max(-self.v_max, min(self.v_max, float(u))) for u in vel]
        self.a = [0.0] * self.axes

    def step(self, target, target_velocity=None) -> tuple[float, ...]:
        """The shaped reference one period on, towards ``target``; ``target_velocity``: the target's own velocity
        when it moves (a trajectory, a velocity set-point), which the shaper then matches rather than lagging
        it by v^2 / (2 a_max)."""
        T, a_max, v_max = self.T, self.a_max, self.v_max
        dv_max = a_max * T
        for i in range(self.axes):
            vt = 0.0 if target_velocity is None else target_velocity[i]
            # The gap left were the reference to move at the target's velocity this period (the target is where
            # the reference is to be at its end).
            e = target[i] - self.r[i] - vt * T
            # Brake in time: the speed (relative to the target's) from which a_max closes |e| (one period of
            # margin), on top of the target's own.
            dv = math.sqrt(2.0 * a_max * max(abs(e) - abs(self.v[i] - vt) * T, 0.0))
            v_des = max(-v_max, min(v_max, vt + math.copysign(dv, e)))
            v = self.v[i] + max(-dv_max, min(dv_max, v_des - self.v[i]))
            v_on = vt + e / T                  # the velocity that ends this period on the target
            if vt == 0.0 and abs(e) <= abs(v) * T and abs(v) <= dv_max:
                self.r[i], v = float(target[i]), 0.0          # arrived: land exactly on the target
            elif vt != 0.0 and abs(v_on - self.v[i]) <= dv_max and abs(v_on) <= v_max:
                self.r[i], v = float(target[i]), v_on         # caught up with a moving target: move with it
            else:
                self.r[i] += v * T
            self.a[i] = (v - self.v[i]) / T
            self.v[i] = v
        return tuple(self.r)


class TiltFilter:
    """Second-order critically damped low-pass on (phi_d, theta_d), cutoff ``cutoff`` rad/s, period ``T``."""

    __slots__ = ("k", "a", "b")

    def __init__(self, cutoff: float, T: float):
        if not (cutoff > 0 and math.isfinite(cutoff) and T > 0):
            raise ValueError(f"cutoff must be > 0 and finite, got {cutoff!r}")
        self.k = 1.0 - math.exp(-cutoff * T)
        self.a = [0.0, 0.0]
        self.b = [0.0, 0.0]

    def reset(self, values=(0.0, 0.0)) -> None:
        self.a = [float(v) for v in values]
        self.b = list(self.a)

    def step(self, values) -> tuple[float, float]:
        k, a, b = self.k, self.a, self.b
        for i in range(2):
            a[i] += k * (values[i] - a[i])
            b[i] += k * (a[i] - b[i])
        return b[0], b[1]


def tilt_filter_response(cutoff: float, w, T: float):
    """|F(e^{jwT})| of :class:`TiltFilter` (1 when ``cutoff`` is 0: no filter), for an array of w."""
    import numpy as np
    w = np.asarray(w, float)
    if cutoff <= 0:
        return np.ones_like(w)
    k = 1.0 - math.exp(-cutoff * T)
    zi = np.exp(-1j * w * T)
    return np.abs((k / (1.0 - (1.0 - k) * zi)) ** 2)
