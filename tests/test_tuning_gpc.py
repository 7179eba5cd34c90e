"""The discrete 2-DOF pair C(z^-1), F_p(z^-1) of eq. (32)-(34), eq. (43) and (48), and ``tune gpc``."""
import json

import numpy as np
import pytest
import scipy.signal

from companion.cli import main
from companion.control.gpc import GPCLaw, design_gpc
from companion.tuning.models import C_response, Fp_response, phi_polynomials

T = 0.005


def _run_json(capsys, argv):
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out)


def test_tune_gpc_gives_eq43_and_eq48(capsys):
    out = _run_json(capsys, ["tune", "gpc", "--T", "0.005", "--N", "200", "--Nu", "20", "--lam", "0.001",
                             "--alpha", "0.9", "--json"])
    assert set(out) == {"C", "Fp"}
    (c0, c1), (d0, d1) = out["C"]["num"], out["C"]["den"]
    assert d0 == 1.0 and out["Fp"]["den"][0] == 1.0
    # eq. (43): C = 2369 (1 - 0.989 z^-1) / (1 + 0.0293 z^-1)
    assert round(c0) == 2369
    assert round(-c1 / c0, 3) == 0.989
    assert round(d1, 4) == 0.0293
    # eq. (48): F_p = 0.0112 / (1 - 0.989 z^-1) (the printed z^-1 in the numerator: see the next test)
    (f0,), (g0, g1) = out["Fp"]["num"], out["Fp"]["den"]
    assert round(f0, 4) == 0.0112 and round(-g1, 3) == 0.989
    # Unit DC gain of the prefilter: Q(1) = P.
    assert f0 / (g0 + g1) == pytest.approx(1.0, abs=1e-12)


def test_tune_gpc_defaults_are_the_papers(capsys):
    pos = _run_json(capsys, ["tune", "gpc", "--json"])
    assert round(pos["C"]["num"][0]) == 2369
    att = _run_json(capsys, ["tune", "gpc", "--loop", "attitude", "--json"])
    d = design_gpc(T, 1000, 200, 1e-9, 0.4)
    assert att["C"]["num"] == pytest.approx(list(d.C[0]), rel=1e-12)


def _double_integrator_gpc(design, n):
    """The runtime law of eq. (28) on the exact ZOH double integrator, eq. (16)-(17), unit step from rest."""
    law = GPCLaw(design)
    c = T * T / 2
    y = np.zeros(n)
    u = np.zeros(n)
    for k in range(n):
        if k >= 1:
            y[k] = 2 * y[k - 1] - (y[k - 2] if k >= 2 else 0.0) + c * (u[k - 1] + (u[k - 2] if k >= 2 else 0.0))
        u[k] = law.step(1.0, y[k])
    return y


def test_prefilter_is_P_over_Q_without_the_printed_delay():
    """Fact: eq. (33) gives y = (P/Q) C G_d / (1 + C G_d) y_r exactly; the z^-1 printed in eq. (48) would make
    the 2-DOF model lag the GPC law by one sample."""
    d = design_gpc(T, 200, 20, 0.001, 0.9)
    n = 600
    y_law = _double_integrator_gpc(d, n)
    c = T * T / 2
    gn, gd = np.array([0.0, c, c]), np.array([1.0, -2.0, 1.0])
    num, den = phi_polynomials(gn, gn, gd, [d.Q_poly[0]], [d.Q_poly[1]], [d.T_poly[1]], [d.P])
    y_model = scipy.signal.lfilter(num[0], den[0], np.ones(n))
    np.testing.assert_allclose(y_model, y_law, atol=1e-10)
    y_paper = scipy.signal.lfilter(np.concatenate([[0.0], num[0]]), den[0], np.ones(n))
    np.testing.assert_allclose(y_paper[1:], y_law[:-1], atol=1e-10)
    assert np.max(np.abs(y_paper - y_law)) > 1e-3


def test_frequency_responses_of_C_and_Fp():
    d = design_gpc(T, 200, 20, 0.001, 0.9)
    w = np.array([0.1, 1.0, 10.0, 100.0])
    z = np.exp(1j * w * T)
    k, zero, pole = d.C_factored()
    np.testing.assert_allclose(C_response(d, w), k * (1 - zero / z) / (1 + pole / z), rtol=1e-12)
    np.testing.assert_allclose(Fp_response(d, w), d.Fp[0][0] / (1 - zero / z), rtol=1e-12)


def test_bad_gpc_values_are_one_line_exit_2(capsys):
    for argv, key in ((["--N", "0"], "--N"), (["--T", "-1"], "--T"), (["--alpha", "1.5"], "--alpha"),
                      (["--N", "10", "--Nu", "20"], "Nu")):
        assert main(["tune", "gpc", *argv]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and key in err and "Traceback" not in err


@pytest.mark.parametrize("N,Nu,lams", [(200, 20, (1e-3, 1e-6, 1.0)), (1000, 200, (1e-9, 1e-11, 1e-3)),
                                       (50, 5, (1e-8, 10.0))])
def test_gpc_family_equals_design_gpc(N, Nu, lams):
    """tune auto designs every lambda of an (N, Nu) pair from one SVD of G, and alpha only moves q0 and P:
    the same eq. (26)-(32) as design_gpc."""
    from companion.tuning.autotune import gpc_family
    alphas = np.array([0.0, 0.5, 0.9])
    q0, q1, t1, P = gpc_family(T, N, Nu, lams, alphas)
    for i, lam in enumerate(lams):
        for k, a in enumerate(alphas):
            d = design_gpc(T, N, Nu, lam, float(a))
            got = (q0[i, k], q1[i, k], t1[i, k], P[i, k])
            want = (d.Q_poly[0], d.Q_poly[1], d.T_poly[1], d.P)
            assert got == pytest.approx(want, rel=1e-5)
