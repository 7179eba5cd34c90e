"""Constrained GPC (``gpc.constraints: qp``): the cost (23)/(25) as a QP under input and rate limits."""
import math

import numpy as np
import pytest

from companion.control import constrained
from companion.control.cascade import make_channel
from companion.control.constrained import (ActiveSetQP, ConstrainedGPCLaw, OSQPQP, design_constrained_gpc)
from companion.control.eso import ExtendedStateObserver, design_eso
from companion.control.gpc import GPCLaw, design_gpc
from companion.control.laws import ADRCGPCController
from companion.control.params import ControllerParams, GPCParams, PositionLoopParams
from companion.control.schema import ConfigError, build

T = 0.005
POSITION = design_gpc(T, 200, 20, 1e-3, 0.9)     # the position loop's GPC (Section V)
ESO = design_eso(23.4, 1.0, T)
HAVE_OSQP = constrained.importlib.util.find_spec("osqp") is not None
SOLVERS = ["active-set", pytest.param("osqp", marks=pytest.mark.skipif(not HAVE_OSQP, reason="osqp not installed"))]


def channel(du_max=None, solver="active-set", lo=None, hi=None):
    """An ADRC-GPC channel with the constrained law and bounds (lo, hi) on u."""
    c = ADRCGPCController(ESO, ConstrainedGPCLaw(design_constrained_gpc(POSITION, du_max), solver))
    c.set_input_bounds(lo, hi)
    return c


def fly(ctrl, n, ref=1.0, b=1.0, dist=lambda k: 0.0, u_max=None, applied=True, bounds=None):
    """Step the channel on the plant y'' = b u + d (exact ZOH); clamp to +-u_max if given.

    ``bounds(k) -> (lo, hi)`` are given to the law every period.  Returns y, applied u, u0, per period.
    """
    y = v = 0.0
    ys, us, u0s = [], [], []
    for k in range(n):
        if bounds is not None:
            ctrl.set_input_bounds(*bounds(k))
        u = ctrl.step(ref, y)
        if u_max is not None:
            u = min(max(u, -u_max), u_max)
            if applied:
                ctrl.applied(u)
        acc = b * u + dist(k)
        y, v = y + v * T + acc * T * T / 2, v + acc * T
        ys.append(y)
        us.append(u)
        u0s.append(ctrl.telemetry()[3])
    return np.array(ys), np.array(us), np.array(u0s)


def overshoot(ys, ref=1.0):
    return max(ys.max() - ref, 0.0) / ref


def settling_time(ys, ref=1.0, band=0.02):
    out = np.flatnonzero(np.abs(ys - ref) > band * abs(ref))
    return (out[-1] + 1) * T if out.size else 0.0


# ---------------------------------------------------------------- no limit binding: the law of eq. (28)

@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("lo, hi, du_max", [(None, None, None), (-1e3, 1e3, None), (-1e3, 1e3, 1e3),
                                             (None, 50.0, None)])
def test_inactive_limits_give_the_unconstrained_law(solver, lo, hi, du_max):
    dist = lambda k: 0.4 * math.sin(0.01 * k)       # a moving total disturbance: z3 != 0
    ref_y, ref_u, ref_u0 = fly(ADRCGPCController(ESO, POSITION), 400, dist=dist)
    ctrl = channel(du_max, solver, lo, hi)
    ys, us, u0s = fly(ctrl, 400, dist=dist)
    assert np.abs(ref_u).max() > 10          # a real step response, not a trivial one
    np.testing.assert_allclose(us, ref_u, rtol=0, atol=1e-9)
    np.testing.assert_allclose(u0s, ref_u0, rtol=0, atol=1e-9)
    assert not ctrl.gpc.bound


def test_inactive_limits_give_the_unconstrained_law_with_applied_input_too():
    # The plant saturates below the law's (inactive) bounds; both laws are told the realized input.
    ref_y, ref_u, _ = fly(ADRCGPCController(ESO, POSITION), 1500, u_max=0.5)
    ys, us, _ = fly(channel(None, "active-set", -1e3, 1e3), 1500, u_max=0.5)
    assert np.mean(np.abs(ref_u) == 0.5) > 0.1
    np.testing.assert_allclose(us, ref_u, rtol=0, atol=1e-9)


def test_the_first_move_is_eq28_also_for_the_ill_conditioned_attitude_design():
    d = design_gpc(T, 1000, 200, 1e-9, 0.4)                # cond(G^T G + lambda I) about 3e10
    law, ref = ConstrainedGPCLaw(design_constrained_gpc(d)), GPCLaw(d)
    u = [(ref.step(1.0, 0.5 * math.sin(0.02 * k)), law.step(1.0, 0.5 * math.sin(0.02 * k))) for k in range(300)]
    ref_u, law_u = np.array(u).T
    assert np.abs(ref_u).max() > 1e4
    np.testing.assert_allclose(law_u, ref_u, rtol=0, atol=1e-9)


def test_default_parameters_build_the_unconstrained_law_unchanged():
    ch = make_channel("adrc-gpc", PositionLoopParams(), PositionLoopParams().pid.x, T)
    assert isinstance(ch.gpc, GPCLaw) and not ch.constrained
    _, us, _ = fly(ch, 300)
    # ESO (eq. (9)-(12)) and eq. (28) as T(z^-1) u0(k) = P y_r(k) - Q(z^-1) z1(k), bit for bit.
    (q0, q1), (_, t1), P = POSITION.Q_poly, POSITION.T_poly, POSITION.P
    eso = ExtendedStateObserver(ESO)
    y = v = u = z1_prev = u0_prev = 0.0
    for k in range(300):
        z1, _, z3 = eso.update(y, u)
        u0 = P * 1.0 - q0 * z1 - q1 * z1_prev - t1 * u0_prev
        z1_prev, u0_prev = z1, u0
        u = (u0 - z3) / ESO.b0
        assert us[k] == u
        y, v = y + v * T + u * T * T / 2, v + u * T


# ---------------------------------------------------------------- limits respected every period

@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("du_max", [None, 0.05])
def test_active_limits_hold_every_period(solver, du_max):
    # Asymmetric limits that move with time (as the position loop's do), a disturbance and a gain error.
    bounds = lambda k: (-0.4 - 0.1 * math.sin(0.004 * k), 0.5 + 0.1 * math.cos(0.003 * k))
    n = 4000
    ctrl = channel(du_max, solver)
    ys, us, u0s = fly(ctrl, n, b=1.3, dist=lambda k: 0.2 if k > n // 2 else 0.0, bounds=bounds)
    lo, hi = np.array([bounds(k) for k in range(n)]).T
    assert np.all(us >= lo) and np.all(us <= hi)
    assert np.mean((us - lo < 1e-9) | (hi - us < 1e-9)) > 0.1           # the input limits did bind
    if du_max is not None:
        du0 = np.abs(np.diff(np.concatenate([[0.0], u0s])))
        assert du0.max() <= du_max + 1e-9
        assert np.mean(du0 > du_max - 1e-9) > 0.005                      # and so did the rate limit
    assert abs(ys[-1] - 1.0) < 1e-3 and ctrl.gpc.failures == 0


def test_input_limits_win_over_an_unreachable_rate_limit():
    law = ConstrainedGPCLaw(design_constrained_gpc(POSITION, du_max=0.01))
    law.reset(0.0, u0=5.0)                   # the last input is far above the new range
    u0 = law.step(0.0, 0.0, -1.0, 1.0)
    assert u0 == 1.0 and law.bound


# ---------------------------------------------------------------- the QP: KKT, and the two solvers agree

def random_problems(qp, n, seed):
    """(x0, c, lo, hi) with limits that cut the unconstrained minimizer, as the law builds them."""
    rng = np.random.default_rng(seed)
    Nu, m = qp.gpc.Nu, qp.C.shape[0]
    for _ in range(n):
        c = qp.M @ rng.normal(0, rng.uniform(0.5, 5), Nu)
        x0 = qp.Minv @ c
        law = ConstrainedGPCLaw(qp)
        law._uv[0] = rng.uniform(-1, 1) * np.abs(x0).max()
        b = np.abs(x0).max() * rng.uniform(0.1, 0.9)
        law._set_bounds(-b * rng.uniform(0.2, 1.0), b * rng.uniform(0.2, 1.0))
        assert law._lo.shape == (m,)
        yield x0, c, law._lo.copy(), law._hi.copy()


def assert_kkt(qp, x, lam, c, lo, hi, tol):
    v = qp.C @ x
    scale = max(1.0, np.abs(c).max())
    assert np.all(v >= lo - tol * scale) and np.all(v <= hi + tol * scale)                 # primal feasible
    np.testing.assert_allclose(qp.M @ x - c, qp.C.T @ lam, rtol=0, atol=tol * scale)       # stationary
    assert np.all(lam[v > lo + tol * scale] <= tol * scale)                                 # signs and
    assert np.all(lam[v < hi - tol * scale] >= -tol * scale)                                # complementarity


@pytest.mark.parametrize("du_max", [None, 0.3])
def test_active_set_solution_satisfies_kkt(du_max):
    qp = design_constrained_gpc(POSITION, du_max)
    solver = ActiveSetQP(qp)                  # one solver throughout: exercises the warm start too
    active = 0
    for x0, c, lo, hi in random_problems(qp, 150, seed=1):
        x = solver.solve(x0, c, lo, hi)
        assert x is not None
        assert_kkt(qp, x, solver.multipliers, c, lo, hi, 1e-9)
        active += np.count_nonzero(solver.multipliers)
    assert active > 150                       # many limits were active


@pytest.mark.skipif(not HAVE_OSQP, reason="osqp not installed")
@pytest.mark.parametrize("du_max", [None, 0.3])
def test_active_set_and_osqp_agree(du_max):
    qp = design_constrained_gpc(POSITION, du_max)
    exact, admm = ActiveSetQP(qp), OSQPQP(qp)
    for x0, c, lo, hi in random_problems(qp, 100, seed=2):
        xa, xo = exact.solve(x0, c, lo, hi), admm.solve(x0, c, lo, hi)
        scale = max(1.0, np.abs(xa).max())
        np.testing.assert_allclose(xo, xa, rtol=0, atol=1e-6 * scale)       # OSQP: eps 1e-9, polished
        # Multipliers are unique only through C^T lambda (u0(k) may meet its input and rate limit at once).
        np.testing.assert_allclose(qp.C.T @ admm.multipliers, qp.C.T @ exact.multipliers, rtol=0,
                                   atol=1e-6 * max(1.0, np.abs(c).max()))
        assert_kkt(qp, xo, admm.multipliers, c, lo, hi, 1e-6)


def test_a_feasible_unconstrained_minimizer_is_the_solution():
    qp = design_constrained_gpc(POSITION, 100.0)
    x0, c, lo, hi = next(random_problems(qp, 1, seed=3))
    lo, hi = np.full_like(lo, -1e9), np.full_like(hi, 1e9)
    assert np.array_equal(ActiveSetQP(qp).solve(x0, c, lo, hi), x0)


def test_wrong_prediction_model_is_refused():
    with pytest.raises(ValueError, match="prediction model"):
        design_constrained_gpc(POSITION, A=[1.0, -1.8, 0.8], B=[0.4, 0.1])


# ---------------------------------------------------------------- windup: QP versus clamping + applied input

@pytest.mark.parametrize("u_max, b", [(0.5, 1.0), (1.0, 1.0), (0.5, 1.3), (1.0, 0.7)])
def test_saturated_step_qp_overshoots_less_than_clamping_with_applied_input(u_max, b):
    """A 1 m step on y'' = b u with |u| <= u_max.

    Measured (overshoot, 2 % settling time): u_max 0.5, b 1: QP 7.7 %, 3.6 s; clamp + applied 30 %, 4.6 s.
    u_max 1, b 1: QP 0 %, 2.4 s; clamp + applied 10 %, 2.8 s.  Clamping without telling the law
    (no ``applied``) winds up and diverges.
    """
    n = 3000
    clamp_y, _, _ = fly(ADRCGPCController(ESO, POSITION), n, b=b, u_max=u_max, applied=True)
    windup_y, _, _ = fly(ADRCGPCController(ESO, POSITION), n, b=b, u_max=u_max, applied=False)
    qp_y, qp_u, _ = fly(channel(None, "active-set", -u_max, u_max), n, b=b, u_max=u_max)
    assert np.abs(qp_u).max() == u_max                       # the QP law used the whole range
    assert overshoot(qp_y) <= 0.5 * overshoot(clamp_y)
    assert settling_time(qp_y) <= settling_time(clamp_y)
    assert abs(qp_y[-1] - 1) < 1e-3 and abs(clamp_y[-1] - 1) < 1e-3
    assert overshoot(windup_y) > 2 * overshoot(clamp_y) + 0.1  # the setup does show windup


def test_applied_input_still_counters_windup_for_the_constrained_law():
    # The law's bounds (+-5) are looser than what the plant realizes (+-0.5).
    runs = {a: fly(channel(None, "active-set", -5.0, 5.0), 4000, u_max=0.5, applied=a)[0] for a in (True, False)}
    assert abs(runs[True][-1] - 1) < 1e-3
    assert overshoot(runs[True]) < 0.7 * overshoot(runs[False])
    assert settling_time(runs[True]) < 0.5 * settling_time(runs[False])


def test_a_tight_rate_limit_stays_stable():
    """The rate limit includes the step to the zero input beyond Nu; without it this diverges."""
    ys, _, u0s = fly(channel(0.02, "active-set", -5.0, 5.0), 3000)
    assert abs(ys[-1] - 1) < 1e-3 and overshoot(ys) < 0.3
    assert np.abs(np.diff(np.concatenate([[0.0], u0s]))).max() <= 0.02 + 1e-12


# ---------------------------------------------------------------- parameters and wiring

@pytest.mark.parametrize("data, key", [
    ({"constraints": "qp", "du_max": -1}, "gpc.du_max"),
    ({"constraints": "qp", "du_max": 0}, "gpc.du_max"),
    ({"constraints": "box"}, "gpc.constraints"),
    ({"constraints": "qp", "solver": "simplex"}, "gpc.solver"),
    ({"constraints": "qp", "du_max": "fast"}, "gpc.du_max"),
])
def test_bad_parameters_are_one_line_config_errors(data, key):
    with pytest.raises(ConfigError) as err:
        build(ControllerParams, {"position": {"gpc": data}}, "params.yaml")
    assert "\n" not in str(err.value)
    assert str(err.value).startswith(f"params.yaml: position.{key}: ")


def test_osqp_missing_is_a_config_error_naming_the_extra(monkeypatch):
    monkeypatch.setattr(constrained.importlib.util, "find_spec", lambda name: None)
    with pytest.raises(ConfigError) as err:
        build(ControllerParams, {"position": {"gpc": {"constraints": "qp", "solver": "osqp"}}}, "params.yaml")
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith("params.yaml: position.gpc.solver: ") and "adrc-sitl[qp]" in msg
    # Unused (constraints: none) it is no error.
    build(GPCParams, {"solver": "osqp"})


def test_yaml_style_parameters_build_the_constrained_channel():
    p = build(ControllerParams, {"position": {"gpc": {"constraints": "qp", "du_max": 2}}})
    assert p.position.gpc.du_max == 2.0 and p.position.gpc.solver == "active-set"
    assert p.position.gpc.N == 200 and p.attitude.gpc.constraints == "none"
    ch = make_channel("adrc-gpc", p.position, p.position.pid.z, p.T)
    assert ch.constrained and isinstance(ch.gpc, ConstrainedGPCLaw)
    assert isinstance(ch.gpc.solver, ActiveSetQP) and ch.gpc.qp.du_max == 2.0
    ch.set_input_bounds(-0.2, None)
    ch.reset(0.0)
    assert ch.step(-1.0, 0.0) == pytest.approx(-0.2, abs=1e-12)


def test_bounds_need_the_constrained_law_and_must_be_ordered():
    with pytest.raises(ValueError, match="constraints: qp"):
        ADRCGPCController(ESO, POSITION).set_input_bounds(-1.0, 1.0)
    with pytest.raises(ValueError, match="inverted"):
        channel(None, "active-set").set_input_bounds(1.0, -1.0)


# ---------------------------------------------------------------- per-step time

@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("du_max", [None, 0.5])
def test_binding_step_time(benchmark, solver, du_max):
    """Per-step time of the position loop's law (N = 200, Nu = 20) while the input limit binds."""
    ctrl = channel(du_max, solver, -1.0, 1.0)
    state = [0.0, 0.0]

    def period():
        y, v = state
        u = ctrl.step(y + 100.0, y)          # a target always far ahead: the limit binds every period
        state[:] = y + v * T + u * T * T / 2, v + u * T
        return ctrl.gpc.bound

    for _ in range(20):
        period()
    assert benchmark(period)


def test_one_move_under_input_limits_is_the_general_qp_path():
    """Nu 1 without a rate limit (the x500's design): the law takes the clipped move directly, with the general
    path's sums in its order.  Where no limit binds each input is the general QP path's (forced here) to the bit;
    where one binds the general path's solve lands within rounding of the bound (1e-14 here), and the clipped move
    is the bound itself; over 3000 periods of feedback the flights agree to 1e-9 (2e-11 measured)."""
    one = design_gpc(T, 100, 1, 1e-4, 0.0)
    bounds = lambda k: (-0.4 - 0.1 * math.sin(0.004 * k), 0.5 + 0.1 * math.cos(0.003 * k))
    out = []
    for fast in (True, False):
        law = ConstrainedGPCLaw(design_constrained_gpc(one))
        assert law._box1
        law._box1 = fast
        ctrl = ADRCGPCController(ESO, law)
        out.append(fly(ctrl, 3000, b=1.3, dist=lambda k: 0.2 if k > 1500 else 0.0, u_max=0.45, bounds=bounds))
    for a, b in zip(out[0], out[1]):
        assert np.allclose(a, b, rtol=0, atol=1e-9)
    lo, hi = np.array([bounds(k) for k in range(3000)]).T
    us = np.array(out[0][1])
    at_bound = (us == lo) | (us == hi)
    assert at_bound.mean() > 0.05                                       # the limits did bind, exactly
    assert np.array_equal(out[0][2][:3], out[1][2][:3])                 # before any limit binds: to the bit
