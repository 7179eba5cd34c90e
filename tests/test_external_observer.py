"""The external-force observer beside the position loop (companion.control.external): it sees the force from
outside and not the inner loop's lag, and its error has the two poles it is designed for."""
from __future__ import annotations

import math

import pytest

from companion.control.cascade import GRAVITY, virtual_inputs
from companion.control.external import ExternalForceObserver

T = 0.005


def _fly(observer, force, attitude_at, U1=GRAVITY * 1.02, periods=1200):
    """A point mass whose acceleration over each period is eq. (3) at its attitude then, plus ``force`` (m/s^2):
    the velocity sampled exactly; the observer's estimates, period by period."""
    v = [0.0, 0.0, 0.0]
    observer.reset(v)
    out = []
    for k in range(periods):
        att = attitude_at(k)
        out.append(observer.step(v, att, U1))
        ax, ay, az = virtual_inputs(U1, *att)
        a = (ax + force[0], ay + force[1], az - GRAVITY + force[2])
        v = [vi + T * ai for vi, ai in zip(v, a)]
    return out


def test_a_tilting_vehicle_with_no_force_shows_none_and_a_force_is_found():
    """The attitude swings (as a lagging inner loop's does): with no force the estimate stays 0, to rounding; the
    loop's own ESO, fed the command, would read the lag as a disturbance.  A constant force is found, every axis."""
    swing = lambda k: (0.2 * math.sin(0.03 * k), 0.1 * math.cos(0.05 * k), 0.3)        # noqa: E731
    calm = _fly(ExternalForceObserver(12.0, T), (0.0, 0.0, 0.0), swing)
    assert max(abs(c) for e in calm for c in e) < 1e-9
    pushed = _fly(ExternalForceObserver(12.0, T), (0.4, -0.7, 0.2), swing)
    assert pushed[-1] == pytest.approx((0.4, -0.7, 0.2), abs=1e-9)


@pytest.mark.parametrize("omega_o", [4.0, 12.0, 30.0])
def test_a_force_step_is_found_through_the_double_pole_at_exp_minus_omega_T(omega_o):
    """The error of a step force, e(k) = F - f^(k), follows the double pole at beta = exp(-omega_o T) from the third
    sample on: e(k) = 2 beta e(k-1) - beta^2 e(k-2), and so dies out."""
    level = lambda k: (0.0, 0.0, 0.0)                                                   # noqa: E731
    f = [e[0] for e in _fly(ExternalForceObserver(omega_o, T), (1.0, 0.0, 0.0), level, periods=400)]
    beta = math.exp(-omega_o * T)
    err = [1.0 - x for x in f]
    for k in range(3, len(err)):
        assert err[k] == pytest.approx(2 * beta * err[k - 1] - beta * beta * err[k - 2], abs=1e-12)
    assert abs(err[-1]) < 0.01 * abs(err[10])


def test_a_bad_bandwidth_or_period_is_refused():
    for wo, t in ((0.0, T), (-1.0, T), (math.inf, T), (12.0, 0.0), (12.0, math.nan)):
        with pytest.raises(ValueError):
            ExternalForceObserver(wo, t)
