"""Automatic tuning (``tune auto``): every bound met, and the tuned parameters flown in the in-process
disturbance experiment (Table 3 conditions) compared with the paper's, axis by axis."""
import json
import pathlib
from dataclasses import replace

import numpy as np
import pytest
import yaml

from companion.cli import main
from companion.control.params import ControllerParams
from companion.control.schema import ConfigError
from companion.config import load_file, load_overrides
from companion.metrics import AXES
from sim_bridge.experiment import load_experiment, run_experiment
from sim_bridge.reproduce import READINGS, load_configs
from companion.tuning.autotune import Infeasible, autotune
from companion.tuning.spec import load_spec

ROOT = pathlib.Path(__file__).resolve().parents[1]

BASE = ControllerParams()
SPEC = load_spec()


def _fly(params: ControllerParams, experiment=None) -> dict:
    exp = load_experiment("disturbance") if experiment is None else experiment
    return run_experiment(replace(exp, control=params), "adrc-gpc").iae


@pytest.fixture(scope="module")
def paper_iae():
    return _fly(BASE)


@pytest.fixture(scope="module")
def position_margin():
    return autotune(SPEC.position, BASE.position, BASE.T, "position")


@pytest.fixture(scope="module")
def position_speed():
    pos = SPEC.position
    return autotune(replace(pos, search=replace(pos.search, objective="speed")), BASE.position, BASE.T, "position")


@pytest.fixture(scope="module")
def attitude_default():
    return autotune(SPEC.attitude, BASE.attitude, BASE.T, "attitude")


def _assert_meets_everything(res):
    chk = res.check
    assert chk.met and chk.stable and chk.max_pole < 1.0
    vals = np.concatenate([v[np.isfinite(v)] for v in chk.margins.values()])
    assert vals.size > 20 and np.all(vals >= 0)
    assert chk.noise_gain <= chk.extra["noise_gain_cap"] * (1 + 1e-9)
    assert res.interval.omega_o_min * 0.99 <= res.params.eso.omega_o <= res.interval.omega_o_max * 1.01


def test_position_margin_objective_keeps_the_paper_design(position_margin, paper_iae):
    """Fact: no searched design beats the paper's position loop on worst-case margin without more noise gain
    or a slower step, so the largest-margin search returns the paper's parameters; flown, it is the same."""
    res = position_margin
    _assert_meets_everything(res)
    assert res.check.extra["base_kept"]
    assert res.params == BASE.position
    assert res.candidates > 10000
    tuned = _fly(replace(BASE, position=res.params))
    for axis in AXES:
        assert tuned[axis] <= paper_iae[axis], axis


def test_position_speed_objective_flies_better_on_every_axis(position_speed, paper_iae):
    """The fastest design that meets every bound at no more noise gain than the paper's: flown in the Table 3
    conditions it does no worse on any axis (x, y, z about 29 % lower IAE; psi unchanged)."""
    res = position_speed
    _assert_meets_everything(res)
    chk = res.check
    assert chk.extra["step_iae"] < 0.8 * chk.extra["base_step_iae"]
    tuned = _fly(replace(BASE, position=res.params))
    for axis in AXES:
        assert tuned[axis] <= paper_iae[axis] * (1 + 1e-3), (axis, tuned[axis], paper_iae[axis])
    for axis in ("x", "y", "z"):
        assert tuned[axis] < 0.85 * paper_iae[axis], axis


def test_attitude_robust_design_meets_every_bound_but_is_slower_than_the_papers(attitude_default, paper_iae):
    """Fact: the paper's attitude loop misses W_s (test_tuning_qft), and no design at its speed meets it.  The
    fastest design that meets every bound has a step IAE about 3 times the paper's; flown, psi is worse,
    x, y and z within 2 %."""
    res = attitude_default
    _assert_meets_everything(res)
    chk = res.check
    assert chk.extra["objective"] == "speed"
    assert 2.0 < chk.extra["step_iae"] / chk.extra["base_step_iae"] < 4.0
    tuned = _fly(replace(BASE, attitude=res.params))
    assert tuned["psi"] > paper_iae["psi"]
    for axis in ("x", "y", "z"):
        assert tuned[axis] == pytest.approx(paper_iae[axis], rel=0.02), axis


def test_attitude_at_the_papers_speed_is_infeasible():
    att = SPEC.attitude
    fast = replace(att, search=replace(att.search, objective="margin", N=(1000,), Nu=(200,), lam_points=5,
                                       alpha_points=5, refine=1))
    with pytest.raises(Infeasible) as exc:
        autotune(fast, BASE.attitude, BASE.T, "attitude")
    msg = str(exc.value)
    assert "attitude.qft.W_s" in msg and "w = 150 rad/s" in msg and "step IAE" in msg


def test_without_the_caps_the_largest_margin_design_fails_in_flight(paper_iae):
    """Why tune auto caps the noise gain: the uncapped largest-margin design raises the controller gain about
    3.6 times; its noise-free step is faster than the paper's, but under the Table 3 noise powers drawn every
    period (white up to 100 Hz, the noise the gain acts on) it flies worse on x, y and z (measured 0.95, 0.69,
    0.97 against 0.45, 0.45, 0.45).  Under the experiments' Simulink-held noise (most of its power below the
    loop's bandwidth) it flies better (0.35 against 0.44)."""
    pos = SPEC.position
    free = replace(pos, search=replace(pos.search, noise_gain=1e12, step_iae=1e12, N=(200,), Nu=(5, 20),
                                       refine=1))
    res = autotune(free, BASE.position, BASE.T, "position")
    assert res.check.met
    assert res.design.Q_poly[0] > 2.0 * 2369.4
    assert res.check.noise_gain > 2.0 * res.check.extra["base_noise_gain"]
    assert res.check.extra["step_iae"] < res.check.extra["base_step_iae"]
    per_period = load_configs((3,), reading=READINGS["per-period"])[0]
    tuned, base = _fly(replace(BASE, position=res.params), per_period), _fly(BASE, per_period)
    assert all(tuned[a] > 1.3 * base[a] for a in ("x", "y", "z")), (tuned, base)
    held = _fly(replace(BASE, position=res.params))
    assert all(held[a] < 0.9 * paper_iae[a] for a in ("x", "y", "z")), (held, paper_iae)


def test_cli_auto_writes_a_loadable_parameter_file(tmp_path, capsys):
    spec = tmp_path / "spec.yaml"
    spec.write_text(yaml.safe_dump({"position": {"search": {"objective": "speed"}}}))
    base = tmp_path / "base.yaml"
    base.write_text(yaml.safe_dump({"attitude": {"controller": "pid", "eso": {"omega_o": 40.0}}}))
    out = tmp_path / "tuned.yaml"
    assert main(["tune", "auto", "--loop", "position", "--spec", str(spec), "--params", str(base),
                 "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "wrote" in text and "meets every bound" in text
    data = yaml.safe_load(out.read_text())
    assert set(data) == {"T", "position"} and "controller" not in data["position"]   # only the tuned loop
    tuned = load_overrides(ControllerParams, out)
    base_params = load_file(ControllerParams, base)
    params = tuned.apply(base_params)
    assert params.position != BASE.position and params.position.controller == "adrc-gpc"
    assert params.attitude == base_params.attitude                         # the other loop is the base's
    assert params.T == BASE.T
    assert list(tmp_path.glob(".tune-*")) == []                            # no temporary left behind
    # Over an experiment it changes the position loop only.
    flown = load_experiment("setpoint", tuned).control
    assert flown.position.gpc.preview is False and flown.position.feedforward is False    # the experiment's readings
    same = replace(flown.position, feedforward=True, gpc=replace(flown.position.gpc, preview=True))
    assert same == params.position and flown.attitude == load_experiment("setpoint").control.attitude


def test_cli_infeasible_tuning_is_one_line_exit_2_and_writes_nothing(tmp_path, capsys):
    spec = tmp_path / "strict.yaml"
    spec.write_text(yaml.safe_dump({"position": {
        "qft": {"delta2": {"num": [1.0, 0.0], "den": [1.0, 50.0]}},
        "search": {"N": [200], "Nu": [20], "lam_points": 5, "alpha_points": 5, "refine": 0}}}))
    out = tmp_path / "never.yaml"
    assert main(["tune", "auto", "--loop", "position", "--spec", str(spec), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "infeasible" in err and "position.qft.delta2" in err and "rad/s" in err and str(spec) in err
    assert not out.exists()


# ------------------------------------------------------------------------ objective disturbance, the omega_o grid
def test_the_disturbance_objective_ranks_the_fastest_feasible_observer_first():
    """Feasible rows (every margin >= min_margin) by omega_o, largest first, then step IAE, then margin; the
    infeasible after them, however fast their observer."""
    from companion.tuning.autotune import _rank, _Row
    rows = [_Row(np.array([0.5, 1.0]), 0.30, 1.0, 100, 5, -4.0, 0.4),
            _Row(np.array([0.2, 2.0]), 0.34, 1.5, 100, 1, -4.0, 0.0),
            _Row(np.array([0.3, 2.0]), 0.33, 1.5, 100, 2, -4.0, 0.0),
            _Row(np.array([-0.1, 3.0]), 0.20, 3.0, 100, 1, -4.0, 0.0)]
    ranked = _rank(rows, "disturbance", 0.0, 0.01, iae_digits=3)
    assert [(r.omega_o, r.Nu) for r in ranked] == [(1.5, 2), (1.5, 1), (1.0, 5), (3.0, 1)]
    assert [r.Nu for r in _rank(rows, "speed", 0.0, 0.01, iae_digits=3)] == [5, 2, 1, 1]


def test_the_log_grid_of_omega_o_has_its_ends_exact_and_equal_ratios():
    from companion.tuning.autotune import _log_grid
    g = _log_grid(1.0, 66.66666666666667, 12)
    assert g[0] == 1.0 and g[-1] == 66.66666666666667 and g.size == 12
    assert np.allclose(g[1:] / g[:-1], g[1] / g[0], rtol=1e-12, atol=0)


def test_on_the_x500_the_fastest_observer_the_bounds_allow_costs_seven_times_the_noise_gain(tmp_path, capsys,
                                                                                           x500_speed_design):
    """Spec x500-wind (the x500's bounds, single moves allowed, a log grid of omega_o, objective disturbance): the
    fastest observer that meets every bound is 1.46 rad/s (Nu 1), the shipped x500 design's, where the design's
    first step (objective speed) has 1 rad/s, at 7x its noise gain (910 against 130)."""
    x500 = str(ROOT / "companion/airframes/x500.yaml")
    common = ["--loop", "position", "--airframe", "x500", "--inner-loop", "px4", "--json"]
    assert main(["tune", "auto", "--spec", "x500-wind", *common, "--params", str(x500_speed_design),
                 "--out", str(tmp_path / "design.yaml")]) == 0
    fast = json.loads(capsys.readouterr().out)
    assert main(["tune", "qft", "--spec", "x500", *common, "--params", str(x500_speed_design)]) == 0
    first = json.loads(capsys.readouterr().out)
    assert fast["met"] and fast["objective"] == "disturbance"
    assert fast["params"]["eso"]["omega_o"] > 1.4 and fast["params"]["gpc"]["Nu"] == 1
    shipped = yaml.safe_load(open(x500))["position"]
    assert fast["params"]["eso"]["omega_o"] == shipped["eso"]["omega_o"]
    assert first["met"] and first["params"]["omega_o"] == 1.0
    assert fast["noise_gain"] > 5 * first["noise_gain"], (fast["noise_gain"], first["noise_gain"])


def test_a_spec_with_a_base_is_the_base_with_its_keys_over_it(tmp_path):
    base, wind = load_spec("x500"), load_spec("x500-wind")
    assert wind.position.qft == base.position.qft and wind.position.eso == base.position.eso
    assert wind.position.search.objective == "disturbance" and wind.position.search.Nu == (1, 5)
    assert wind.position.search.noise_gain == base.position.search.noise_gain     # not given: the base's
    a, b = tmp_path / "a.yaml", tmp_path / "b.yaml"
    a.write_text(f"base: {b}\n")
    b.write_text(f"base: {a}\n")
    with pytest.raises(ConfigError, match="cycle"):
        load_spec(a)
    a.write_text("base: nowhere\n")
    with pytest.raises(ConfigError, match="no such tuning spec"):
        load_spec(a)
