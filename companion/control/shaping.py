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

:class:`VelocityRamp` shapes a velocity set-point's reference: its velocity reaches the set-point's with
the acceleration at most ``a_max`` and its rate (the jerk) at most ``j_max`` per axis (PX4's ``MPC_ACC_HOR``
and ``MPC_JERK_MAX``, the constraints of its jerk-limited trajectory generator), so the position loop is
never asked for an acceleration step; :meth:`VelocityRamp.future` gives its velocity over a horizon while the
set-point holds (a previewing law's window), the same recursion run ahead once per set-point.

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

import numpy as np

__all__ = ["ReferenceShaper", "TiltFilter", "VelocityRamp", "tilt_filter_response"]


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

    def step(self, target, target_velocity=None, target_accel=None) -> tuple[float, ...]:
        """The shaped reference one period on, towards ``target``; ``target_velocity``: the target's own velocity
        when it moves (a trajectory, a velocity set-point), which the shaper then matches rather than lagging
        it by v^2 / (2 a_max); ``target_accel``: the target's own acceleration when it is known (a trajectory
        set-point that gives it), which the shaper follows: a_max then bounds the reference's acceleration
        about the target's, the correction, not the target's own (a path of the user's, flown as PX4 flies
        an offboard trajectory, unsmoothed)."""
        T, a_max, v_max = self.T, self.a_max, self.v_max
        dv_max = a_max * T
        for i in range(self.axes):
            vt = 0.0 if target_velocity is None else target_velocity[i]
            dvt = 0.0 if target_accel is None else target_accel[i] * T      # the target's own velocity change
            # The gap left were the reference to move at the target's velocity this period (the target is where
            # the reference is to be at its end).
            e = target[i] - self.r[i] - vt * T
            # Brake in time: the speed (relative to the target's) from which a_max closes |e| (one period of
            # margin), on top of the target's own.
            dv = math.sqrt(2.0 * a_max * max(abs(e) - abs(self.v[i] - vt) * T, 0.0))
            v_des = max(-v_max, min(v_max, vt + math.copysign(dv, e)))
            v = self.v[i] + dvt + max(-dv_max, min(dv_max, v_des - self.v[i] - dvt))
            v_on = vt + e / T                  # the velocity that ends this period on the target
            if vt == 0.0 and abs(e) <= abs(v) * T and abs(v) <= dv_max:
                self.r[i], v = float(target[i]), 0.0          # arrived: land exactly on the target
            elif vt != 0.0 and abs(v_on - self.v[i] - dvt) <= dv_max and abs(v_on) <= v_max:
                self.r[i], v = float(target[i]), v_on         # caught up with a moving target: move with it
            else:
                self.r[i] += v * T
            self.a[i] = (v - self.v[i]) / T
            self.v[i] = v
        return tuple(self.r)


def _ramp_step(v: float, a: float, target: float, a_max: float, j_max: float, T: float) -> tuple[float, float]:
    """One period of one axis of :class:`VelocityRamp`: (velocity, acceleration) one period on."""
    e = target - v
    da = j_max * T
    if e == 0.0 and abs(a) <= da:
        return target, 0.0
    # The acceleration from which lowering it by j_max T a period brings it to zero as the velocity arrives:
    # a^2 / (2 j_max) + a T / 2 = |e|.
    a_stop = j_max * (math.sqrt(0.25 * T * T + 2.0 * abs(e) / j_max) - 0.5 * T)
    a_want = math.copysign(min(a_max, a_stop), e)
    a = max(-a_max, min(a_max, a + max(-da, min(da, a_want - a))))
    v_next = v + a * T
    if (target - v_next) * e <= 0.0 and abs(a) <= 2.0 * da:
        return target, 0.0          # arrives (or would pass) this period with little acceleration left: at rest
    return v_next, a                # (a target moved closer than the ramp can brake for is passed, and met back)


class VelocityRamp:
    """A velocity reference of ``axes`` components reaching a target velocity within |acceleration| <= a_max
    and |jerk| <= j_max per axis (pure; ``T`` the control period).

    Per axis the acceleration turns, at most j_max T a period, towards sign(e) min(a_max, a_stop) for the
    velocity still to gain e, with a_stop^2 / (2 j_max) + a_stop T / 2 = |e| (what lowering it by j_max T a
    period adds before it reaches zero), so it reaches zero as the velocity arrives.  The period it would
    arrive or pass with at most 2 j_max T of acceleration left, the velocity is the target's and the
    acceleration zero: that period's jerk is the last of it stepped away (within 2 j_max; 1.2 j_max for a
    target that holds, tests/test_shaping.py).  A target moved closer than the ramp can brake for is passed
    and met back, as PX4's velocity smoothing does."""

    __slots__ = ("T", "axes", "v", "a", "_key", "_run", "_at", "_end")

    def __init__(self, T: float, axes: int = 3):
        if not (T > 0 and math.isfinite(T)):
            raise ValueError(f"T must be > 0 and finite, got {T!r}")
        self.T = float(T)
        self.axes = int(axes)
        self.reset()

    def reset(self, velocity=None) -> None:
        """At ``velocity`` (default at rest), not accelerating."""
        if velocity is not None and len(velocity) != self.axes:
            raise ValueError(f"velocity has {len(velocity)} components, the ramp {self.axes}")
        self.v = [0.0] * self.axes if velocity is None else [float(u) for u in velocity]
        self.a = [0.0] * self.axes
        # The run ahead (see future): its (target, a_max, j_max), None once a step or a reset leaves it; its
        # velocities; the periods flown along it; the state at its end.
        self._key = None
        self._run = None
        self._at = 0
        self._end = None

    @staticmethod
    def _check(a_max: float, j_max: float) -> None:
        for name, val in (("a_max", a_max), ("j_max", j_max)):
            if not (val > 0 and math.isfinite(val)):
                raise ValueError(f"{name} must be > 0 and finite, got {val!r}")

    def step(self, target, a_max: float, j_max: float) -> tuple[float, ...]:
        """The velocity one period on, towards ``target``."""
        self._check(a_max, j_max)
        T = self.T
        target = tuple(float(t) for t in target)
        for i in range(self.axes):
            self.v[i], self.a[i] = _ramp_step(self.v[i], self.a[i], target[i], a_max, j_max, T)
        if self._key == (target, float(a_max), float(j_max)):
            self._at += 1            # one period along the run ahead: it is the same recursion
        else:
            self._key = None
        return tuple(self.v)

    def future(self, target, n: int, a_max: float, j_max: float) -> np.ndarray:
        """(axes, n): the velocity at the next n periods while ``target`` holds.  The ramp is run ahead from the
        state it is in, as far as the window reaches (then further as it flies: n periods at a time, so a period
        costs O(axes) on average and a new target O(n axes)); while every step since took the same target and
        limits, it flies that run, and a call is a slice of it."""
        self._check(a_max, j_max)
        target = tuple(float(t) for t in target)
        key = (target, float(a_max), float(j_max))
        if self._key != key:
            self._key, self._run, self._at = key, np.empty((self.axes, 0)), 0
            self._end = (list(self.v), list(self.a))
        k = self._at
        if k + n > self._run.shape[1] and not self._arrived():
            self._run = self._run[:, k:]                 # the periods flown are dropped: the run starts from now
            self._at = k = 0
            self._extend(n, a_max, j_max)            # what is left is under n: n more reach the window
        run = self._run
        out = np.empty((self.axes, n))
        m = max(0, min(n, run.shape[1] - k))
        out[:, :m] = run[:, k:k + m]
        out[:, m:] = np.array(target)[:, None]
        return out

    def _arrived(self) -> bool:
        v, a = self._end
        return all(vi == t and ai == 0.0 for vi, ai, t in zip(v, a, self._key[0]))

    def _extend(self, steps: int, a_max: float, j_max: float) -> None:
        """Run the ramp ``steps`` periods further from the run's end."""
        T, target = self.T, self._key[0]
        v_end, a_end = self._end
        V = np.empty((self.axes, steps))
        for i in range(self.axes):
            v, a, t = v_end[i], a_end[i], target[i]
            for j in range(steps):
                if v == t and a == 0.0:
                    V[i, j:] = t
                    break
                v, a = _ramp_step(v, a, t, a_max, j_max, T)
                V[i, j] = v
            v_end[i], a_end[i] = v, a
        self._run = np.concatenate([self._run, V], axis=1)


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
    w = np.asarray(w, float)
    if cutoff <= 0:
        return np.ones_like(w)
    k = 1.0 - math.exp(-cutoff * T)
    zi = np.exp(-1j * w * T)
    return np.abs((k / (1.0 - (1.0 - k) * zi)) ** 2)
