"""Control core: GPC design (eq. (18)-(34), (43), (48)), ESO (eq. (9)-(11)), laws, virtual inputs (eq. (3)-(6))."""
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from companion.control.cascade import (PositionController, ThrustLimits, invert_virtual_inputs,
                                       virtual_inputs)
from companion.control.eso import ExtendedStateObserver, design_eso
from companion.control.gpc import (GPCLaw, design_gpc, double_integrator_diophantine, double_integrator_model,
                                   solve_diophantine)
from companion.control.laws import ADRCController, ADRCGPCController, PIDController
from companion.control.params import PositionLoopParams


def sig3(a, b):
    """Equal to three significant digits."""
    return float(f"{a:.3g}") == float(f"{b:.3g}")


# ---------------------------------------------------------------- GPC design

def test_position_gpc_gives_eq43_and_eq48():
    d = design_gpc(0.005, 200, 20, 0.001, 0.9)
    gain, zero, pole = d.C_factored()
    assert sig3(gain, 2369) and sig3(zero, 0.989) and sig3(pole, 0.0293)
    (fp_num,), fp_den = d.Fp
    assert sig3(fp_num, 0.0112) and sig3(-fp_den[1], 0.989)
    # C = Q/T and Fp = P/Q are consistent: C * Fp = P / T.
    assert d.P / d.T_poly[0] == pytest.approx(d.C[0][0] * fp_num)


@pytest.mark.parametrize("N", [1, 2, 5, 17, 60, 200])
def test_general_diophantine_agrees_with_closed_form(N):
    T = 0.005
    A, B = double_integrator_model(T)
    gen = solve_diophantine(A, B, N)
    closed = double_integrator_diophantine(T, N)
    np.testing.assert_allclose(gen.g, closed.g, rtol=1e-12, atol=0)
    for j in range(N):
        np.testing.assert_allclose(gen.E[j], closed.E[j], rtol=1e-12)
        np.testing.assert_allclose(gen.F[j], closed.F[j], rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(gen.H[j], closed.H[j], rtol=1e-12)


def test_diophantine_identities_hold_for_an_arbitrary_plant():
    A = np.array([1.0, -1.8, 0.8])           # (1 - z^-1)(1 - 0.8 z^-1)
    B = np.array([0.4, 0.1])
    d = solve_diophantine(A, B, 6)
    for j in range(1, 7):
        lhs = np.convolve(d.E[j - 1], A)
        rhs = np.zeros(max(lhs.size, j + d.F[j - 1].size))
        rhs[0] = 1.0
        rhs[j:j + d.F[j - 1].size] -= d.F[j - 1]
        np.testing.assert_allclose(lhs, rhs[:lhs.size], atol=1e-12)
        eb = np.convolve(d.E[j - 1], B)
        np.testing.assert_allclose(eb[:j], d.g[:j], atol=1e-12)
        np.testing.assert_allclose(eb[j:], d.H[j - 1][:eb.size - j], atol=1e-12)


def test_textbook_oracle_for_carima_recursion():
    # Clarke-Mohtadi-Tuffs oracle: A~ = (1-0.8z^-1)(1-z^-1), B = 0.4 (reference notes, section 2b).
    d = solve_diophantine([1.0, -1.8, 0.8], [0.4], 4)
    np.testing.assert_allclose(np.array(d.F), [[1.8, -0.8], [2.44, -1.44], [2.952, -1.952], [3.3616, -2.3616]],
                               atol=1e-12)
    np.testing.assert_allclose(d.g, [0.4, 0.72, 0.976, 1.1808], atol=1e-12)


def test_gpc_law_equals_receding_horizon_solution():
    """Eq. (28) as a difference equation equals eq. (26)'s first element, computed from scratch."""
    T, N, Nu, lam, alpha = 0.005, 30, 5, 1e-3, 0.7
    d = design_gpc(T, N, Nu, lam, alpha)
    dio = double_integrator_diophantine(T, N)
    G = np.zeros((N, Nu))
    for i in range(Nu):
        G[i:, i] = dio.g[:N - i]
    K = np.linalg.solve(G.T @ G + lam * np.eye(Nu), G.T)
    law = GPCLaw(d)
    rng = np.random.default_rng(3)
    y_prev, u_prev = 0.0, 0.0
    for _ in range(50):
        y, r = rng.normal(), rng.normal()
        j = np.arange(1, N + 1)
        V = alpha ** j * y + (1 - alpha ** j) * r
        free = (j + 1) * y - j * y_prev + j * T * T / 2 * u_prev
        u_ref = (K @ (V - free))[0]
        u = law.step(r, y)
        assert u == pytest.approx(u_ref, rel=1e-9, abs=1e-9)
        y_prev, u_prev = y, u


@pytest.mark.parametrize("kw,key", [({"N": 10, "Nu": 20}, "Nu"), ({"lam": 0.0}, "lam"), ({"alpha": 1.0}, "alpha"),
                                    ({"alpha": -0.1}, "alpha"), ({"T": -1.0}, "T"), ({"N": 0, "Nu": 1}, "N")])
def test_design_gpc_rejects_out_of_range(kw, key):
    args = dict(T=0.005, N=200, Nu=20, lam=1e-3, alpha=0.9)
    args.update(kw)
    with pytest.raises(ValueError, match=rf"^{key}: value"):
        design_gpc(**args)


# ---------------------------------------------------------------- ESO

@pytest.mark.parametrize("wT", [0.01, 0.1, 0.5, 1.0, 3.0])
def test_zoh_current_observer_poles_at_exp_minus_wo_T(wT):
    T = 0.005
    d = design_eso(wT / T, 1.0, T)
    np.testing.assert_allclose(np.sort(np.abs(d.poles())), [math.exp(-wT)] * 3, rtol=1e-4)


def test_eso_gains_match_pyadrc_oracle():
    pyadrc = pytest.importorskip("pyadrc")
    T, wcl, keso = 0.01, 5.0, 6.0
    ref = pyadrc.StateSpace(order=2, delta=T, b0=2.0, w_cl=wcl, k_eso=keso)
    ours = design_eso(wcl * keso, 2.0, T)
    np.testing.assert_allclose(np.asarray(ref.oA), np.asarray(ours.Phi), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(np.asarray(ref.oB).ravel(), ours.Gamma, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(np.asarray(ref.L).ravel(), ours.L, rtol=1e-9)


def _double_integrator_run(omega_o, T, f, steps, b0=2.0, u=0.5, discretization="zoh-current"):
    eso = ExtendedStateObserver(design_eso(omega_o, b0, T, discretization))
    y, v = 0.0, 0.0
    for k in range(steps):
        acc = b0 * u + f(k * T)
        y, v = y + v * T + acc * T * T / 2, v + acc * T
        eso.update(y, u)
    return eso, y, v


def test_eso_tracks_constant_disturbance_exactly():
    eso, y, v = _double_integrator_run(40.0, 0.005, lambda t: 3.0, 2000)
    assert eso.z3 == pytest.approx(3.0, abs=1e-9)
    assert eso.z2 == pytest.approx(v, rel=1e-9, abs=1e-9)


def test_eso_tracks_slow_sinusoidal_disturbance():
    f = lambda t: math.sin(0.9 * t)
    eso, _, _ = _double_integrator_run(37.5, 0.005, f, 4000)
    # Lag of a third-order observer at 0.9 rad/s with wo = 37.5: error about 3 * 0.9 / 37.5 of the amplitude.
    assert abs(eso.z3 - f(3999 * 0.005)) < 0.1


@pytest.mark.parametrize("wT", [0.05, 0.25, 0.5, 1.0, 2.0])
def test_eso_stays_bounded_over_its_range(wT):
    T = 0.005
    eso, _, _ = _double_integrator_run(wT / T, T, lambda t: 1.0 + math.sin(3 * t), 20000)
    assert all(math.isfinite(v) and abs(v) < 10 for v in eso.state[2:])


def test_euler_eso_poles_at_one_minus_wT_unstable_past_two_where_zoh_is_not():
    T = 0.005
    np.testing.assert_allclose(np.abs(design_eso(0.5 / T, 1.0, T, "euler").poles()), [0.5] * 3, rtol=1e-3)
    np.testing.assert_allclose(np.abs(design_eso(1.9 / T, 1.0, T, "euler").poles()), [0.9] * 3, rtol=1e-3)
    with pytest.raises(ValueError, match="unstable for omega_o T >= 2"):
        design_eso(2.5 / T, 1.0, T, "euler")
    assert max(abs(design_eso(2.5 / T, 1.0, T).poles())) < 1


# ---------------------------------------------------------------- laws

def _fly_channel(ctrl, steps=4000, T=0.005, f=lambda t: 0.0, r=1.0):
    y, v = 0.0, 0.0
    ctrl.reset(0.0)
    for k in range(steps):
        u = ctrl.step(r, y)
        acc = u + f(k * T)
        y, v = y + v * T + acc * T * T / 2, v + acc * T
    return y


@pytest.mark.parametrize("make", [
    lambda: ADRCController(design_eso(23.4, 1.0, 0.005), 2.8),
    lambda: ADRCGPCController(design_eso(23.4, 1.0, 0.005), design_gpc(0.005, 200, 20, 1e-3, 0.9)),
    lambda: ADRCGPCController(design_eso(23.4, 1.0, 0.005), design_gpc(0.005, 200, 20, 1e-3, 0.9), "measurement"),
])
def test_observer_based_laws_reject_constant_disturbance(make):
    assert _fly_channel(make(), f=lambda t: -2.0) == pytest.approx(1.0, abs=1e-4)


def test_pid_with_integral_removes_offset():
    assert _fly_channel(PIDController(4.0, 0.5, 4.0, 0.005), steps=40000, f=lambda t: -1.0) == pytest.approx(1.0, abs=1e-3)


@pytest.mark.parametrize("make", [
    lambda d: ADRCController(d, 2.8),
    lambda d: ADRCGPCController(d, design_gpc(0.005, 200, 20, 1e-3, 0.9)),
])
def test_applied_input_is_what_the_eso_integrates(make):
    d = design_eso(23.4, 1.0, 0.005)
    c, ref = make(d), ExtendedStateObserver(d)
    c.reset(0.0)
    ref.reset(0.0)
    u = c.step(1.0, 0.0)
    assert u != 0.25
    ref.update(0.0, 0.0)
    c.applied(0.25)                       # the vehicle limited the command to 0.25
    c.step(1.0, 0.01)
    ref.update(0.01, 0.25)
    assert c.telemetry()[:3] == pytest.approx(ref.state, rel=1e-12, abs=1e-15)


# ---------------------------------------------------------------- virtual inputs

@settings(max_examples=200, deadline=None)
@given(st.floats(-0.6, 0.6), st.floats(-0.6, 0.6), st.floats(-3.1, 3.1), st.floats(2.0, 30.0))
def test_exact_inversion_round_trips_eq3(phi, theta, psi, U1):
    Ux, Uy, Uz = virtual_inputs(U1, phi, theta, psi)
    U1b, phib, thetab = invert_virtual_inputs(Ux, Uy, Uz, psi, exact=True)
    assert (U1b, phib, thetab) == pytest.approx((U1, phi, theta), abs=1e-9)


def test_paper_inversion_matches_eq5_eq6_as_printed():
    Ux, Uy, Uz, psi = 1.0, -2.0, 9.8, 0.7
    U1, phi, theta = invert_virtual_inputs(Ux, Uy, Uz, psi)
    assert theta == pytest.approx(math.atan((Ux * math.cos(psi) + Uy * math.sin(psi)) / Uz))
    assert phi == pytest.approx(math.atan((Ux * math.sin(psi) - Uy * math.cos(psi)) / Uz))
    assert U1 == pytest.approx(Uz / (math.cos(phi) * math.cos(theta)))


def test_gravity_compensation_on_z_gives_hover_thrust_at_rest():
    pc = PositionController(PositionLoopParams(), 0.005)
    pc.reset(0.0, 0.0, 2.0)
    U1, phi, theta = pc.step((0.0, 0.0, 2.0), (0.0, 0.0, 2.0, 0.0))
    assert (U1, phi, theta) == pytest.approx((9.8, 0.0, 0.0), abs=1e-12)


def test_limits_cap_tilt_and_thrust_and_feed_back():
    lim = ThrustLimits(u1_min=0.0, u1_max=19.6, tilt_max=0.6)
    pc = PositionController(PositionLoopParams(), 0.005, limits=lim)
    pc.reset(0.0, 0.0, 0.0)
    U1, phi, theta = pc.step((10.0, -10.0, 10.0), (0.0, 0.0, 0.0, 0.0))
    assert pc.saturated
    assert 0.0 <= U1 <= 19.6 + 1e-9
    assert math.acos(math.cos(phi) * math.cos(theta)) <= 0.6 + 1e-9


def test_gpc_preview_of_a_held_reference_is_the_plain_law_and_follows_a_known_ramp():
    """The cost (23) on the future reference, the input counted from the reference's own acceleration: its gains
    sum to P, so a reference held over the horizon gives the plain law of eq. (28) (to rounding); on the double
    integrator of eq. (17) a ramp known ahead is followed exactly once its hinge has passed, which the plain
    law lags."""
    from companion.control.gpc import GPCLaw, Preview, design_gpc, reference_input
    from companion.control.portable import matvec
    d = design_gpc(0.005, 400, 40, 2e-5, 0.95)
    c, f = d.preview_gains, d.feedforward_gains
    assert len(c) == d.N + 1 and abs(c.sum() - d.P) <= 1e-9 * abs(d.P) and len(f) == d.N
    plain, ahead = GPCLaw(d), GPCLaw(d)

    def term(r, window):
        full = np.array([[r, *window]])
        return float(matvec(full, c)[0] + matvec(reference_input(full, d.T), f)[0])
    for k in range(200):
        r, y = 1.0, 0.001 * k
        u_plain = plain.step(r, y)
        u_ahead = ahead.step(Preview(r, term(r, [r] * d.N)), y)
        assert abs(u_ahead - u_plain) <= 1e-9 * max(1.0, abs(u_plain))

    def fly(preview: bool):
        law, pos, vel, T = GPCLaw(d), 0.0, 0.0, 0.005
        ramp = lambda k: max(0.0, (k - 100) * T)
        out = []
        for k in range(400):
            ref = Preview(ramp(k), term(ramp(k), [ramp(k + j) for j in range(1, d.N + 1)])) if preview else ramp(k)
            u = law.step(ref, pos)
            pos, vel = pos + vel * T + 0.5 * u * T * T, vel + u * T
            out.append(pos - ramp(k + 1))
        return np.abs(np.array(out))
    seen, known = fly(False), fly(True)
    assert seen[:100].max() < 1e-12 and seen[300:].mean() > 0.1         # the plain law waits, then lags 0.14 m
    # Previewed: it rounds the hinge, which a ZOH input cannot turn (1.1 mm off at most), then it is on the ramp.
    assert known.max() < 2e-3 and known[300:].max() < 1e-8 and known[-1] < 1e-10
