"""The plant gain b in the QFT templates (``qft.input_gain``, ``tune qft --input-gain``): the templates' spread as
the gain uncertainty implies, and the paper's position design's margins with b = m_nom / m per frequency against
an independent python-control build of the ESO loop of eq. (9), (12), (30)."""
import json
from dataclasses import replace

import control
import numpy as np
import pytest

from companion.cli import main
from companion.control.gpc import design_gpc
from companion.control.params import ControllerParams
from companion.tuning.cascade import limit_checks
from companion.tuning.eso_select import select_omega_o
from companion.tuning.qft import make_templates, template_spread
from companion.tuning.spec import ConfigError, build, input_gain_range, load_spec, plant_samples, QFTSpec

T = 0.005
SPEC = load_spec()
PAPER = ControllerParams()
GAIN_SHIFT_DB = 20 * np.log10(1.25 / (2.0 / 2.4))     # b = m_nom / m, m in [1.6, 2.4]: 3.52 dB


def _qft_json(capsys, *argv):
    rc = main(["tune", "qft", "--json", *argv])
    return rc, json.loads(capsys.readouterr().out)


def _with_gain(tuning, input_gain, **qft):
    return replace(tuning, qft=replace(tuning.qft, input_gain=input_gain, **qft))


def test_input_gain_is_derived_from_the_mass_and_inertia_ranges():
    pos, att = SPEC.position, SPEC.attitude
    smp = plant_samples(pos.plant, "inertia")
    np.testing.assert_allclose(smp["b"], 2.0 / smp["inertia"])        # m_nom / m, m_nom = 2 (Table 1)
    smp = plant_samples(att.plant, "inertia")
    nominal = np.where(smp["inertia"] <= 1.5, 1.25, 2.5)              # J_x = J_y = 1.25, J_z = 2.5
    np.testing.assert_allclose(smp["b"], nominal / smp["inertia"])
    assert input_gain_range(pos.plant, "inertia") == pytest.approx((2 / 2.4, 1.25))
    assert input_gain_range(pos.plant) == (1.0, 1.0)                  # the default: the paper's b = b0 = 1
    assert plant_samples(pos.plant, (0.8, 1.2))["b"].size == 125      # a range: gridded independently of m
    assert QFTSpec().input_gain is None
    with pytest.raises(ConfigError, match="input_gain"):
        build(QFTSpec, {"input_gain": [1.2, 0.8]})
    assert build(QFTSpec, {"input_gain": "inertia"}).input_gain == "inertia"


def test_tune_qft_shows_the_spread_a_point_by_default_and_the_gain_shift_with_b_uncertain(capsys):
    """Default: the paper's templates are almost a point (b = b0 and a near 0 make G_eq = 1 / s^2, eq. (31)):
    at most 0.0084 dB and 0.04 deg.  With b uncertain the u0 -> y template spreads to the analytic gain shift
    20 lg(b_max / b_min) far above omega_o (the ESO no longer compensates there) and stays a point far below."""
    rc, rep = _qft_json(capsys, "--loop", "position")
    t = rep["templates"]
    assert rc == 0 and t["input_gain"] is None and t["b"] == [1.0, 1.0]
    assert max(t["spread_db"]) < 0.01 and max(t["spread_deg"]) < 0.05
    rc, rep = _qft_json(capsys, "--loop", "position", "--input-gain", "inertia")
    t = rep["templates"]
    assert t["input_gain"] == "inertia" and t["b"] == pytest.approx([2 / 2.4, 1.25])
    spread = dict(zip(t["omega"], t["spread_db"]))
    assert spread[0.01] < 0.01 and spread[20.0] > 5.0                 # the loop plant u0 -> z1 (feedback estimate)
    tuning = _with_gain(SPEC.position, "inertia", template_omega_o="design")
    w = np.array([0.01, 1e4])
    tp = make_templates(tuning, 23.4, None, T, omega=w, feedback="estimate")
    db_y, _ = template_spread(tp.Py, tp.nominal_y)
    assert db_y[0] < 0.01 and db_y[1] == pytest.approx(GAIN_SHIFT_DB, abs=1e-3)


def _independent_template(interval, w):
    """u0 -> z1 of the continuous loop, eq. (9), (12), (30), built with python-control: (F, K) over the
    paper's grid (kf, m: 5 values each, b = 2 / m; omega_o: 5 values over the admissible interval)."""
    cols = []
    for wo in np.linspace(*interval, 5):
        for kf in np.linspace(0.0096, 0.0144, 5):
            for m in np.linspace(1.6, 2.4, 5):
                a, b, b0 = kf / m, 2.0 / m, 1.0
                # states [y, y', z1, z2, z3]; plant y'' = -a y' + b u; ESO z1' = z2 + 3wo e, z2' = z3 + 3wo^2 e
                # + b0 u, z3' = wo^3 e (e = y - z1); u = (u0 - z3) / b0, so z2' = 3wo^2 e + u0
                A = np.array([[0, 1, 0, 0, 0],
                              [0, -a, 0, 0, -b / b0],
                              [3 * wo, 0, -3 * wo, 1, 0],
                              [3 * wo ** 2, 0, -3 * wo ** 2, 0, 0],
                              [wo ** 3, 0, -wo ** 3, 0, 0]], float)
                B = np.array([[0], [b / b0], [0], [1.0], [0]])
                sys = control.ss(A, B, [[0, 0, 1, 0, 0]], [[0]])
                cols.append(control.frequency_response(sys, w).complex.ravel())
    return np.array(cols).T


def test_the_papers_position_design_with_b_uncertain_margins_per_frequency(capsys):
    """The paper's position design (omega_o 23.4, N 200, Nu 20, lambda 1e-3, alpha 0.9) against templates with
    b = m_nom / m: tune qft's margins per frequency equal an independent python-control computation, and the
    robust-stability margin falls from 0.30 / 0.51 dB (b = 1) to about 0.08 / 0.07 dB at 3.5 / 5 rad/s; the
    output-disturbance bound delta2 (40) is missed at 20 rad/s (about -0.2 dB): tune qft exits 1."""
    rc0, base = _qft_json(capsys, "--loop", "position")
    rc, rep = _qft_json(capsys, "--loop", "position", "--input-gain", "inertia")
    assert rc0 == 0 and rc == 1 and not rep["met"] and rep["stable"]
    rows = {r["omega"]: r for r in rep["frequencies"]}
    rows0 = {r["omega"]: r for r in base["frequencies"]}
    w = np.array(sorted(rows))
    iv = select_omega_o(SPEC.position, "position")
    P = _independent_template((iv.omega_o_min, iv.omega_o_max), w)
    g = PAPER.position.gpc
    d = design_gpc(T, g.N, g.Nu, g.lam, g.alpha)
    C = control.tf(*d.C, dt=T)(np.exp(1j * w * T))        # equal-length z^-1 coefficients = powers of z
    L = C[:, None] * P
    stab = 20 * np.log10(SPEC.position.qft.W_s) - 20 * np.log10(np.max(np.abs(L / (1 + L)), axis=1))
    out = 20 * np.log10(SPEC.position.qft.delta2.magnitude(w)) - 20 * np.log10(np.max(np.abs(1 / (1 + L)), axis=1))
    for i, x in enumerate(w):
        assert rows[x]["stability"]["margin_db"] == pytest.approx(stab[i], abs=1e-6), x
        if "output" in rows[x]:
            assert rows[x]["output"]["margin_db"] == pytest.approx(out[i], abs=1e-6), x
    for x in (3.5, 5.0):
        assert rows[x]["stability"]["margin_db"] < 0.1 < rows0[x]["stability"]["margin_db"] - 0.2
    assert rows[20.0]["output"]["margin_db"] < 0 < rows0[20.0]["output"]["margin_db"]
    assert rep["worst"]["spec"] == "output" and rep["worst"]["omega"] == 20.0


def test_noise_to_command_uses_the_b_uncertain_templates():
    """cascade.noise_command on the realistic pair: the position and attitude templates with b = m_nom / m,
    J_nom / J contain b = 1, so the worst-case path can only grow (617 -> 664 (rad/s^2)/m, cap 1000)."""
    from companion.config import AIRFRAME_DIR, load_file
    spec = load_spec("realistic")
    params = load_file(ControllerParams, AIRFRAME_DIR / "realistic.yaml")
    intervals = {n: (lambda iv: (iv.omega_o_min, iv.omega_o_max))(select_omega_o(spec.loop(n), n))
                 for n in ("position", "attitude")}
    uncertain = replace(spec, position=_with_gain(spec.position, "inertia"),
                        attitude=_with_gain(spec.attitude, "inertia"))
    fixed = limit_checks(spec, params, "position", intervals)["noise_command"]
    b = limit_checks(uncertain, params, "position", intervals)["noise_command"]
    assert b.detail["peak_gain"] > fixed.detail["peak_gain"] * 1.01
    assert np.all(b.margin_db <= fixed.margin_db + 1e-9)


def _auto_json(capsys, tmp_path, *argv):
    rc = main(["tune", "auto", "--json", "--out", str(tmp_path / "out.yaml"), *argv])
    assert rc == 0
    return json.loads(capsys.readouterr().out)


def test_tune_auto_compares_the_tuned_design_with_the_papers(capsys, tmp_path):
    """The paper's position loop: the margin objective keeps it (every metric equal: not better on any), the
    comparison's figures being tune qft's (b fixed and b = m_nom / m) and the search's own step IAE and noise
    gain; --objective noise trades margin for noise gain (about 2980 -> 2460) at no slower a step, and says so."""
    rep = _auto_json(capsys, tmp_path, "--loop", "position")
    cmp = rep["comparison"]
    assert rep["base_kept"] and {r["better"] for r in cmp["metrics"].values()} == {"equal", "n/a"}
    assert cmp["verdict"].startswith("not better than the base design on any metric")
    _, qft = _qft_json(capsys, "--loop", "position")
    _, qft_b = _qft_json(capsys, "--loop", "position", "--input-gain", "inertia")
    base = cmp["base"]
    assert base["worst"]["margin_db"] == pytest.approx(qft["worst"]["margin_db"], abs=1e-9)
    assert base["worst_b"]["margin_db"] == pytest.approx(qft_b["worst"]["margin_db"], abs=1e-9)
    assert base["met"] and not base["met_b"] and base["worst_b"]["spec"] == "output"
    assert base["step_iae"] == pytest.approx(rep["base_step_iae"], rel=1e-9)
    assert base["noise_gain"] == pytest.approx(rep["base_noise_gain"], rel=1e-9) == qft["noise_gain"]

    rep = _auto_json(capsys, tmp_path, "--loop", "position", "--objective", "noise")
    m = rep["comparison"]["metrics"]
    assert rep["objective"] == "noise" and not rep["base_kept"]
    assert m["noise_gain"]["better"] == "tuned" and m["noise_gain"]["tuned"] < 0.9 * m["noise_gain"]["base"]
    assert m["step_iae"]["tuned"] <= m["step_iae"]["base"] * (1 + 1e-6)
    assert m["worst_margin_db"]["better"] == "base" and m["worst_margin_db"]["tuned"] >= 0
    # the search's IAE is of the batched gain rows (one SVD of G), the comparison's of design_gpc: 1e-8 apart
    assert rep["comparison"]["tuned"]["step_iae"] == pytest.approx(rep["step_iae"], rel=1e-7)
    assert "noise gain" in rep["comparison"]["verdict"].split(";")[0]


def test_tune_auto_text_table_and_an_objective_it_cannot_meet(capsys, tmp_path):
    """The attitude loop (paper's spec): the speed objective meets the bounds the paper's design misses, but is
    slower (IAE 0.0134 -> 0.0387) at the same noise gain; the table says so.  The noise objective, the step IAE
    capped at the paper's, is infeasible and the error says which bound."""
    assert main(["tune", "auto", "--loop", "attitude", "--out", str(tmp_path / "a.yaml")]) == 0
    out = capsys.readouterr().out
    rows = {ln.split()[0]: ln for ln in out.splitlines() if ln.startswith("  predicted step") or
            ln.startswith("  noise gain max")}
    assert rows["predicted"].rstrip().endswith("base") and rows["noise"].rstrip().endswith("equal")
    assert "verdict: the tuned design is better than the base design on worst-case margin" in out
    assert "(the base design misses the specification)" in out
    assert main(["tune", "auto", "--loop", "attitude", "--objective", "noise", "--out",
                 str(tmp_path / "b.yaml")]) == 2
    assert "infeasible tuning" in capsys.readouterr().err
