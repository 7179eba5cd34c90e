"""QFT templates, the bounds of eq. (42) against a brute-force evaluation of eq. (38)-(41), and the check of
the paper's controller, eq. (43), against its own bounds, frequency by frequency."""
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from companion.control.gpc import design_gpc
from companion.tuning.eso_select import select_omega_o
from companion.tuning.models import C_response
from companion.tuning.qft import SPECS, bounds_at, check_design, make_templates, merge_intervals, \
    signed_distance_db, phase_grid
from companion.tuning.spec import load_spec

T = 0.005
SPEC = load_spec()


def _templates(loop, omega_o, feedback="measurement", model=None, omega=None, grid=None):
    tuning = SPEC.loop(loop)
    if grid:
        tuning = replace(tuning, plant=replace(tuning.plant, grid=grid))
    if model:
        tuning = replace(tuning, qft=replace(tuning.qft, model=model))
    iv = select_omega_o(tuning, loop)
    return tuning, iv, make_templates(tuning, omega_o, (iv.omega_o_min, iv.omega_o_max), T, omega=omega,
                                      feedback=feedback)


def _brute_force_allowed(spec, P, Py, q, gamma_deg, qft, w):
    """Eq. (38)-(41) evaluated directly: (n_phase, n_q) True where every template plant meets ``spec``."""
    C = q[None, :, None] * np.exp(1j * np.radians(gamma_deg))[:, None, None]   # (Ph, Q, 1)
    L = C * P[None, None, :]
    if spec == "stability":
        v, lim = np.abs(L / (1 + L)), qft.W_s
    elif spec == "output":
        v, lim = np.abs(1 / (1 + L)), qft.delta2.magnitude(w)
    else:
        v, lim = np.abs(Py[None, None, :] / (1 + L)), qft.delta3.magnitude(w)
    return np.all(v <= lim, axis=-1)


@pytest.mark.parametrize("loop,omega_o,feedback,grid", [("position", 23.4, "measurement", None),
                                                        ("attitude", 37.5, "estimate", 3)])
def test_bounds_agree_with_brute_force_at_every_frequency_and_phase(loop, omega_o, feedback, grid):
    tuning, iv, tp = _templates(loop, omega_o, feedback, grid=grid)
    qft = tuning.qft
    phases = phase_grid(qft.phase_step)
    assert phases[0] == -360.0 and phases[-1] == 0.0 and phases.size == 73
    checked = 0
    for i, w in enumerate(tp.omega):
        P, Py = tp.P[i], tp.Py[i]
        pmin, pmax = np.abs(P).min(), np.abs(P).max()
        q = np.geomspace(1e-4 / pmax, 1e4 / pmin, 161)
        for spec in SPECS:
            b = bounds_at(P, w, qft, phases, specs=(spec,), Py=Py)
            starts, ends = b.components[spec]
            inside = np.any((q[None, :, None] > starts[:, None, :]) & (q[None, :, None] < ends[:, None, :]), axis=-1)
            brute = _brute_force_allowed(spec, P, Py, q, phases, qft, w)
            mismatch = brute == inside           # allowed by brute force must be outside every component
            if mismatch.any():
                # Only samples within rounding of an edge may disagree.
                edges = np.concatenate([starts, ends], axis=1)
                ph_i, q_i = np.nonzero(mismatch)
                rel = np.nanmin(np.abs(edges[ph_i] / q[q_i][:, None] - 1), axis=1)
                assert np.all(rel < 1e-9), (w, spec)
            # Each finite edge is where the brute-force verdict flips.
            for j in range(0, phases.size, 6):
                for e in np.concatenate([starts[j], ends[j]]):
                    if np.isfinite(e) and e > 0:
                        lo, hi = _brute_force_allowed(spec, P, Py, np.array([e * (1 - 1e-6), e * (1 + 1e-6)]),
                                                      phases[j:j + 1], qft, w)[0]
                        assert lo != hi, (w, spec, phases[j], e)
                        checked += 1
    assert checked > 100


def test_signed_margin_sign_matches_the_bounds():
    """margin >= 0 exactly when |C| lies outside the forbidden set at the controller's phase."""
    tuning, iv, tp = _templates("position", 23.4)
    rng = np.random.default_rng(3)
    for lam, alpha in ((1e-3, 0.9), (1e-6, 0.5), (1e-1, 0.2), (3e-5, 0.95)):
        for k in rng.uniform(0.3, 3.0, 2):
            d = design_gpc(T, 200, 20, lam, alpha)
            d = replace(d, Q_poly=tuple(k * v for v in d.Q_poly))
            chk = check_design(d, tp, tuning.qft, stability=False)
            C = C_response(d, tp.omega)
            for s in SPECS:
                for i, w in enumerate(tp.omega):
                    m = chk.margins[s][i]
                    if not np.isfinite(m):
                        continue
                    b = bounds_at(tp.P[i], w, tuning.qft, [np.degrees(np.angle(C[i]))], (s,), Py=tp.Py[i])
                    st_, en = b.components[s]
                    inside = bool(np.any((abs(C[i]) > st_[0]) & (abs(C[i]) < en[0])))
                    if abs(m) > 1e-9:
                        assert inside == (m < 0), (lam, alpha, k, s, w, m)
                    gm = chk.gain_margins[s][i]
                    assert (gm < 0) == inside


def test_paper_position_controller_meets_its_own_bounds_at_every_frequency():
    """Fact (the paper's model: y fed back, continuous G_eq, omega_o in [23.44, 66.67]): eq. (43) meets every
    bound at every frequency; the tightest are robust stability at 3.5 rad/s (between the paper's 1 and 5,
    where the resonance is) and delta_2 at 20 rad/s."""
    tuning, iv, tp = _templates("position", 23.4, "measurement")
    chk = check_design(design_gpc(T, 200, 20, 0.001, 0.9), tp, tuning.qft)
    assert chk.met and chk.stable
    m = chk.margins
    w = list(tp.omega)
    expected = {  # dB, measured; margins at the paper's 8 frequencies, three bounds and tracking
        0.01: (1.36, 62.23, 8.22, 0.17), 0.05: (1.36, 48.25, 21.27, 0.18), 0.1: (1.36, 42.22, 25.26, 0.20),
        0.5: (1.28, 28.11, 28.22, 0.84), 1.0: (1.08, 21.75, 28.71, 2.24), 5.0: (0.51, 6.50, 35.11, 5.68),
        10.0: (2.54, 2.39, 42.57, 7.98), 20.0: (6.76, 0.56, 52.64, 8.63)}
    for f, vals in expected.items():
        i = w.index(f)
        got = (m["stability"][i], m["output"][i], m["input"][i], m["tracking"][i])
        assert got == pytest.approx(vals, abs=0.01), f
        assert min(got) > 0
    assert m["stability"][w.index(3.5)] == pytest.approx(0.30, abs=0.01)
    # Low-frequency tracking and stability slack are fixed by |Phi(0)| = |T(0)| = 1 for any GPC design.
    assert m["tracking"][0] == pytest.approx(min(20 * np.log10(1 / 0.98), 20 * np.log10(1.02)), abs=1e-3)
    assert m["stability"][0] == pytest.approx(20 * np.log10(1.17), abs=1e-3)


def test_paper_position_controller_as_flown_also_meets_the_bounds():
    """The runner's loop (ESO estimate fed back, exact sampled model) keeps every margin positive."""
    tuning, iv, tp = _templates("position", 23.4, "estimate", model="sampled")
    chk = check_design(design_gpc(T, 200, 20, 0.001, 0.9), tp, tuning.qft)
    assert chk.met and chk.stable
    assert chk.margins["output"][list(tp.omega).index(20.0)] == pytest.approx(0.34, abs=0.02)


def test_paper_attitude_controller_misses_robust_stability():
    """Fact: the paper's attitude design (N=1000, Nu=200, lambda=1e-9, alpha=0.4) has a resonance peak well
    above W_s = 1.17 on the sampled loop; it misses the robust-stability bound at 50-200 rad/s and meets
    the (time-scaled) disturbance bounds everywhere."""
    tuning, iv, tp = _templates("attitude", 37.5, "estimate")
    chk = check_design(design_gpc(T, 1000, 200, 1e-9, 0.4), tp, tuning.qft)
    assert chk.stable and not chk.met
    failing = sorted({w for s, w, m in chk.failures()})
    assert failing == [50.0, 100.0, 150.0, 200.0]
    assert {s for s, w, m in chk.failures()} == {"stability"}
    assert chk.worst()[:2] == ("stability", 150.0)
    assert chk.worst()[2] == pytest.approx(-2.67, abs=0.02)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.floats(0, 10), st.floats(0, 10), st.booleans()), min_size=1, max_size=12),
       st.floats(0.001, 12))
def test_merge_intervals_is_the_union(items, q):
    lo = np.array([min(a, b) if keep else np.nan for a, b, keep in items])
    hi = np.array([max(a, b) if keep else np.nan for a, b, keep in items])
    starts, ends = merge_intervals(lo[None], hi[None])
    in_union = bool(np.any((q > lo) & (q < hi)))
    in_merged = bool(np.any((q > starts[0]) & (q < ends[0])))
    if not any(np.isclose(q, v) for v in np.concatenate([lo, hi]) if np.isfinite(v)):
        assert in_union == in_merged
    fs = starts[0][np.isfinite(starts[0])]
    fe = ends[0][np.isfinite(ends[0])]
    assert np.all(np.diff(fs) > 0) and np.all(fs[1:] > fe[:-1])    # disjoint, sorted


def test_signed_distance():
    st_, en = np.array([1.0, 100.0, np.nan]), np.array([10.0, 1000.0, np.nan])
    assert signed_distance_db(20.0, st_, en) == pytest.approx(20 * np.log10(2))     # above the first
    assert signed_distance_db(2.0, st_, en) == pytest.approx(-20 * np.log10(2))     # inside, near 1
    assert signed_distance_db(500.0, st_, en) == pytest.approx(-20 * np.log10(2))
    assert signed_distance_db(5.0, np.array([0.0]), np.array([10.0])) == pytest.approx(-20 * np.log10(2))
    assert signed_distance_db(5.0, np.array([np.nan]), np.array([np.nan])) == np.inf
