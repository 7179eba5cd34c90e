"""The 2-DOF equivalent model predicts the time domain (eq. (45)), and the exact sampled loop.

Stated tolerances (max |y_model - y_runner| over the 10 s noise-free set-point run, unit step):

* z-only step (x, y held, so no tilt): exact sampled loop 1e-9 (measured 1e-14); eq. (45) with the
  continuous G_eq of eq. (31), ZOH-sampled, 1e-5 (measured 3.0e-6); with the paper's printed
  F_p = 0.0112 z^-1 / (...) the error is one sample's worth of motion (measured 8.8e-3);
* the paper's (1,1,1) -> (0,0,0) step: 0.03 on each axis (measured 2.66e-2 x, 2.57e-2 y, 2.60e-2 z), while
  the IAE agrees to 1e-6.  That is where the 2-DOF derivation stops: it treats every channel as the SISO
  plant of eq. (30), but the cascade of eq. (3)-(6) and the attitude loop couples the channels (the step
  commands tilts up to 1.47 rad, so cos(phi) cos(theta) differs from the desired one that eq. (4) divides by).
"""
from dataclasses import replace

import control
import numpy as np
import pytest

from companion.control.gpc import design_gpc
from companion.control.params import ControllerParams
from sim_bridge.experiment import load_experiment, run_experiment
from companion.tuning.models import Geq, Geq_estimate, Geq_sampled, closed_loop_poles, eso_matrices, \
    phi_polynomials, sampled_geq_tf, sampled_response, step_closed_loop, step_phi, batched_step

T = 0.005
A_NOM = 0.012 / 2.0
PAPER = design_gpc(T, 200, 20, 0.001, 0.9)


def _params(feedback: str) -> ControllerParams:
    base = ControllerParams()
    return replace(base, position=replace(base.position, gpc=replace(base.position.gpc, feedback=feedback)))


@pytest.fixture(scope="module")
def runs():
    cfg = load_experiment("setpoint")
    out = {}
    for fb in ("estimate", "measurement"):
        c = replace(cfg, control=_params(fb))
        out[("paper", fb)] = run_experiment(c, "adrc-gpc")
        out[("z", fb)] = run_experiment(replace(c, conditions=replace(c.conditions, initial_position=(0.0, 0.0, 1.0))), "adrc-gpc")
    return out


@pytest.mark.parametrize("feedback", ["estimate", "measurement"])
def test_z_step_matches_the_runner(runs, feedback):
    r = runs[("z", feedback)]
    n = r.t.size
    y = r.state[:, 2]
    exact = 1.0 - step_closed_loop(PAPER, 23.4, A_NOM, n, feedback=feedback)
    assert np.max(np.abs(y - exact)) < 1e-9
    eq45 = 1.0 - step_phi(PAPER, 23.4, A_NOM, n)
    assert np.max(np.abs(y - eq45)) < 1e-5
    printed = 1.0 - step_phi(PAPER, 23.4, A_NOM, n, prefilter_delay=1)
    assert np.max(np.abs(y - printed)) > 5e-3
    # The fast predictor used by tune auto gives the same response.
    gy, gf, gd = sampled_geq_tf(23.4, A_NOM, feedback=feedback)
    num, den = phi_polynomials(gy, gf, gd, [PAPER.Q_poly[0]], [PAPER.Q_poly[1]], [PAPER.T_poly[1]], [PAPER.P])
    assert np.max(np.abs(y - (1.0 - batched_step(num, den, n)[0]))) < 1e-6


def test_paper_step_is_coupled_by_the_cascade(runs):
    r = runs[("paper", "estimate")]
    n = r.t.size
    exact = 1.0 - step_closed_loop(PAPER, 23.4, A_NOM, n, feedback="estimate")
    iae_model = float(np.abs(exact).sum() * T)
    for i, axis in enumerate("xyz"):
        err = np.max(np.abs(r.state[:, i] - exact))
        assert 0.01 < err < 0.03, (axis, err)
        assert r.iae[axis] == pytest.approx(iae_model, abs=1e-6)
    assert np.max(np.abs(r.command[:, 4])) > 1.0      # desired roll of more than 1 rad during the step


def test_feedback_of_z1_or_y_changes_the_response_little():
    a = step_closed_loop(PAPER, 23.4, A_NOM, 2000, feedback="estimate")
    b = step_closed_loop(PAPER, 23.4, A_NOM, 2000, feedback="measurement")
    assert 1e-7 < np.max(np.abs(a - b)) < 1e-5


def _control_sampled_loop(wo, a, b=1.0, b0=1.0):
    """The sampled loop from its blocks with python-control: ZOH plant, current-observer ESO, eq. (12)."""
    plant = control.sample_system(control.tf([b], [1, a, 0]), T, "zoh")
    plant = control.ss(plant, inputs="u", outputs="y")
    Phi, Gam, L = (m[0] for m in eso_matrices([wo], b0, T))
    A = np.block([[Phi, Gam[:, None]], [np.zeros((1, 4))]])
    B = np.block([[L[:, None], np.zeros((3, 1))], [np.zeros((1, 1)), np.ones((1, 1))]])
    C = np.vstack([np.append(Phi[0], Gam[0]), np.append(Phi[2], Gam[2])])
    D = np.array([[L[0], 0.0], [L[2], 0.0]])
    eso = control.ss(A, B, C, D, T, inputs=["ym", "u"], outputs=["z1", "z3"])
    law = control.ss([], [], [], [[1 / b0, -1 / b0]], T, inputs=["u0", "z3"], outputs="u")
    meas = control.summing_junction(inputs=["y", "n"], output="ym", dt=T)
    return control.interconnect([plant, eso, law, meas], inplist=["u0", "n"], outlist=["y", "z1", "u"], dt=T)


@pytest.mark.parametrize("wo,a,b", [(23.4, 0.006, 1.0), (66.6, 0.0144, 0.9)])
def test_sampled_model_against_python_control(wo, a, b):
    sys = _control_sampled_loop(wo, a, b)
    w = np.geomspace(0.1, 600, 40)
    ref = sys(np.exp(1j * w * T))                              # (3, 2, F)
    H = sampled_response(w, [wo], [a], b)[:, 0]                # (F, 3, 2)
    np.testing.assert_allclose(np.moveaxis(H, 0, -1), ref, rtol=1e-7, atol=1e-12)


def test_sampled_model_is_the_continuous_one_with_a_half_sample_delay():
    """Below 20 rad/s the ZOH + discrete ESO differ from eq. (31) by the ZOH's e^{-jwT/2} and little else."""
    w = np.array([0.01, 0.1, 1.0, 5.0, 20.0])
    delay = np.exp(-0.5j * w * T)
    for out, cont in (("y", Geq), ("z1", Geq_estimate)):
        ratio = Geq_sampled(w, [23.4], [A_NOM], output=out)[:, 0] / (cont(w, [23.4], [A_NOM])[:, 0] * delay)
        assert np.max(np.abs(ratio - 1)) < 2e-3


def test_closed_loop_poles_inside_unit_circle_for_the_paper_design():
    kf, m = np.meshgrid(np.linspace(0.0096, 0.0144, 5), np.linspace(1.6, 2.4, 5))
    a = (kf / m).ravel()
    for fb in ("estimate", "measurement"):
        poles = closed_loop_poles(PAPER, np.full(a.size, 23.4), a, feedback=fb)
        assert np.max(np.abs(poles)) < 1.0
    # Its gain margin on the sampled loop lies between 20 and 50 (the paper's GM spec is 5.4 dB = 1.86).
    for k, stable in ((20, True), (50, False)):
        hot = replace(PAPER, Q_poly=tuple(k * q for q in PAPER.Q_poly))
        assert (np.max(np.abs(closed_loop_poles(hot, [23.4], [A_NOM]))) < 1.0) == stable
