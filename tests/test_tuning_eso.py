"""ESO bandwidth selection, eq. (35)-(37), and the continuous 2-DOF model, eq. (29)-(34).

python-control is used here only, as an independent oracle: the loop of eq. (9), (11), (12), (30) is
built from its blocks with control.interconnect and compared with our closed forms.
"""
from dataclasses import replace

import control
import numpy as np
import pytest

from companion.tuning.eso_select import accuracy_db, noise_db, select_omega_o
from companion.tuning.models import G0, Geq, Gn, Gp, geq_polynomials
from companion.tuning.spec import load_spec, plant_samples


@pytest.fixture(scope="module")
def spec():
    return load_spec()


def test_position_interval_matches_paper(spec):
    iv = select_omega_o(spec.position, "position")
    assert iv.plants == 25
    assert abs(iv.omega_o_min - 23.4) < 0.5 and abs(iv.omega_o_max - 66.5) < 0.5
    # Measured: [23.438, 66.667]; the lower end is set by the largest a = 0.0144 / 1.6 at w = 0.01.
    assert iv.omega_o_min == pytest.approx(23.438, abs=1e-3)
    assert iv.omega_o_max == pytest.approx(66.667, abs=1e-3)
    assert iv.lower_plant == {"kf": 0.0144, "inertia": 1.6, "b": 1.0, "omega": 0.01}


def test_attitude_interval_matches_paper(spec):
    """Attitude set: kf in [0.0096, 0.0144], J +-20 % of Table 1 (J_x = J_y in [1.0, 1.5], J_z in [2.0, 3.0])."""
    iv = select_omega_o(spec.attitude, "attitude")
    assert abs(iv.omega_o_min - 37.5) < 0.5 and abs(iv.omega_o_max - 66.7) < 0.5
    assert iv.lower_plant["inertia"] == 1.0 and iv.lower_plant["kf"] == 0.0144
    assert iv.plants == 50


def test_attitude_lower_end_needs_the_20_percent_inertia_set(spec):
    """The +-20 % J set is the one that reproduces 37.5: +-10 % gives about 33.4."""
    att = spec.attitude
    ten = replace(att, plant=replace(att.plant, J=((1.125, 1.375), (2.25, 2.75))))
    assert select_omega_o(ten, "attitude").omega_o_min == pytest.approx(3 * 0.0144 / 1.125 / (10 ** (0.01 / 20) - 1),
                                                                       rel=1e-4)
    assert select_omega_o(ten, "attitude").omega_o_min < 34.0


def test_interval_edges_are_where_the_constraints_flip(spec):
    iv = select_omega_o(spec.position, "position")
    smp = plant_samples(spec.position.plant)
    crit = spec.position.eso
    eps = 1e-4
    acc = accuracy_db([iv.omega_o_min * (1 - eps), iv.omega_o_min * (1 + eps)], smp, crit)
    noi = noise_db([iv.omega_o_max * (1 - eps), iv.omega_o_max * (1 + eps)], smp, crit)
    assert acc[0] > crit.m_p >= acc[1]
    assert noi[0] <= crit.m_n < noi[1]


def test_paper_shortcut_first_frequency_binds(spec):
    """Section IV-B: checking w = 0.01 for (36) and w = 200 for (37) is enough (monotone |Gp|, |Gn|)."""
    smp = plant_samples(spec.position.plant)
    for wo in (10.0, 23.4, 40.0, 66.6, 150.0):
        w = np.geomspace(0.01, 20, 300)
        v = np.abs(20 * np.log10(np.abs(Gp(w, np.full(smp["a"].size, wo), smp["a"]))))
        assert np.all(v.argmax(axis=0) == 0)
        w = np.geomspace(200, 1e5, 300)
        v = 20 * np.log10(np.abs(Gn(w, np.full(smp["a"].size, wo), smp["a"])))
        assert np.all(v.argmax(axis=0) == 0)


def test_lower_end_closed_form(spec):
    """At w -> 0, |Gp| -> wo / (wo + 3a): (36) gives omega_o >= 3 a_max / (10^(m_p/20) - 1)."""
    a_max = 0.0144 / 1.6
    iv = select_omega_o(spec.position, "position")
    assert iv.omega_o_min == pytest.approx(3 * a_max / (10 ** (0.01 / 20) - 1), rel=2e-3)


def _eso_loop(wo, a, b=1.0, b0=1.0):
    """The continuous loop of Fig. 4 from its blocks: plant (30), ESO (9)+(11), law (12)."""
    plant = control.tf([b], [1, a, 0], inputs="u", outputs="y")
    A = np.array([[-3 * wo, 1, 0], [-3 * wo ** 2, 0, 1], [-wo ** 3, 0, 0]])
    B = np.array([[3 * wo, 0], [3 * wo ** 2, b0], [wo ** 3, 0]])
    eso = control.ss(A, B, np.array([[0, 0, 1.0]]), np.zeros((1, 2)), inputs=["ym", "u"], outputs="z3")
    law = control.ss([], [], [], [[1 / b0, -1 / b0]], inputs=["u0", "z3"], outputs="u")
    meas = control.summing_junction(inputs=["y", "n"], output="ym")
    return control.interconnect([plant, eso, law, meas], inplist=["u0", "n"], outlist=["y"])


@pytest.mark.parametrize("wo,a,b", [(23.4, 0.006, 1.0), (66.6, 0.009, 1.0), (37.5, 0.0144, 0.9)])
def test_geq_and_noise_path_against_python_control(wo, a, b):
    sys = _eso_loop(wo, a, b)
    w = np.geomspace(0.05, 2000, 50)
    H = sys(1j * w)                                   # (1 output, 2 inputs, F)
    np.testing.assert_allclose(H[0, 0], Geq(w, np.array([wo]), a, b)[:, 0], rtol=1e-7)
    np.testing.assert_allclose(H[0, 1], Gn(w, np.array([wo]), a, "eso-structure", b)[:, 0], rtol=1e-7)
    np.testing.assert_allclose(Gp(w, np.array([wo]), a, b)[:, 0] * G0(w), Geq(w, np.array([wo]), a, b)[:, 0],
                               rtol=1e-12)
    num, den = geq_polynomials(wo, a, b)
    np.testing.assert_allclose(np.polyval(num, 1j * w) / np.polyval(den, 1j * w), H[0, 0], rtol=1e-7)


def test_eq35_is_not_the_noise_path_of_the_third_order_eso():
    """Fact: eq. (35) does not follow from the ESO of eq. (9).  Its poles are not poles of the loop, it
    differs from the derived -wo^3 / D(s) in magnitude, and at a = 0 it is wo^2 / (s + wo)^2, the noise
    path of a second-order observer (the derived one is wo^3 / (s + wo)^3)."""
    wo, a = 23.4, 0.006
    noise_path = control.minreal(control.ss2tf(_eso_loop(wo, a)[0, 1]), tol=1e-6, verbose=False)
    poles = control.poles(noise_path)
    assert poles.size == 3 and np.all(np.abs(poles + wo) < 2.0)          # the roots of D(s), near -wo
    den35 = np.array([1, 2 * wo + a, wo ** 2 + 2 * a * wo, 2 * a * wo ** 2])
    slow = np.roots(den35)[np.argmin(np.abs(np.roots(den35)))]
    assert slow == pytest.approx(-2 * a, rel=0.01)                      # eq. (35) has a pole at about -2a ...
    assert np.min(np.abs(poles - slow)) > 20.0                          # ... that the loop does not have
    D = np.array([1, 3 * wo + a, 3 * wo ** 2 + 3 * a * wo, wo ** 3 + 3 * a * wo ** 2])
    np.testing.assert_allclose(np.sort_complex(poles), np.sort_complex(np.roots(D)), rtol=1e-6)
    # In the noise band Omega_n the printed eq. (35) is 18.7 dB above the derived path at w = 200.
    w = np.array([50.0, 200.0, 1000.0])
    g35 = np.abs(Gn(w, np.array([wo]), a, "eq35")[:, 0])
    gs = np.abs(Gn(w, np.array([wo]), a, "eso-structure")[:, 0])
    assert np.all(20 * np.log10(g35 / gs) > 7.0)
    assert 20 * np.log10(g35[1] / gs[1]) == pytest.approx(18.70, abs=0.01)
    s = 1j * w
    np.testing.assert_allclose(Gn(w, np.array([wo]), 0.0, "eq35")[:, 0], wo ** 2 / (s + wo) ** 2, rtol=1e-12)
    np.testing.assert_allclose(Gn(w, np.array([wo]), 0.0, "eso-structure")[:, 0], -wo ** 3 / (s + wo) ** 3,
                               rtol=1e-12)


def test_derived_noise_path_moves_only_the_upper_end(spec):
    pos = spec.position
    iv = select_omega_o(replace(pos, eso=replace(pos.eso, noise_model="eso-structure")), "position")
    assert iv.omega_o_min == pytest.approx(23.438, abs=1e-3)
    assert iv.omega_o_max == pytest.approx(104.81, abs=0.01)
