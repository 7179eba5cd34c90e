"""In-process reproduction of Tables 2-4 (Section V) and the reproduce command."""
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from sim_bridge.experiment import load_experiment, run_experiment
from sim_bridge.paper import PAPER_IAE
from sim_bridge.reproduce import load_configs, reproduce_tables


@pytest.fixture(scope="module")
def tables():
    return reproduce_tables(load_configs((2, 3, 4)))["tables"]


def test_table2_adrc_gpc_xyz_within_5_percent_of_paper(tables):
    for a in ("x", "y", "z"):
        cell = tables["2"]["ADRC-GPC"][a]
        assert abs(cell["rel_error"]) < 0.05, (a, cell)


def test_table2_adrc_equals_ideal_second_order_iae(tables):
    # An ideal (s + wc)^-2 loop has IAE 2 / wc for a unit step; the ESO makes ADRC close to it.
    for a in ("x", "y", "z"):
        assert tables["2"]["ADRC"][a]["ours"] == pytest.approx(2 / 2.8, rel=2e-3)


# Our own figures (seeded, deterministic), pinned so that a change in behaviour is seen.
# They are not the paper's numbers; the README's reproduction section gives both and the reasons.
PINNED = {
    "2": {"PID": (0.8030, 0.8061, 1.6256, 0.2403), "ADRC": (0.7143, 0.7143, 0.7143, 0.0250),
          "ADRC-GPC": (0.4397, 0.4397, 0.4397, 0.0134)},
    "3": {"PID": (0.9902, 1.0063, 1.4305, 0.2718), "ADRC": (0.7189, 0.7181, 0.6983, 0.0447),
          "ADRC-GPC": (0.4505, 0.4482, 0.4450, 0.0391)},
    "4": {"PID": (1.0912, 1.4896, 1.2462, 0.2718), "ADRC": (3.9268, 3.8486, 0.6983, 0.0447),
          "ADRC-GPC": (2.5339, 2.6502, 0.4448, 0.0391)},
}


@pytest.mark.parametrize("table", ["2", "3", "4"])
def test_regression_of_our_figures(tables, table):
    for ctrl, vals in PINNED[table].items():
        got = tuple(tables[table][ctrl][a]["ours"] for a in ("x", "y", "z", "psi"))
        np.testing.assert_allclose(got, vals, rtol=2e-3, atol=2e-4, err_msg=f"table {table} {ctrl}")
        for a in ("x", "y", "z", "psi"):
            assert tables[table][ctrl][a]["paper"] == PAPER_IAE[int(table)][ctrl][a]


def test_adrc_gpc_beats_adrc_in_position_in_tables_2_and_3(tables):
    """The paper's claim, checked on our runs."""
    for t in ("2", "3"):
        for a in ("x", "y", "z"):
            assert tables[t]["ADRC-GPC"][a]["ours"] < tables[t]["ADRC"][a]["ours"]


def test_same_seed_same_numbers_other_seed_other_numbers():
    cfg = load_experiment("disturbance")
    a = run_experiment(cfg, "adrc-gpc")
    b = run_experiment(cfg, "adrc-gpc")
    c = run_experiment(cfg, "adrc-gpc", seed=cfg.conditions.seed + 1)
    assert np.array_equal(a.state, b.state) and a.iae == b.iae
    assert not np.array_equal(a.state, c.state)


def test_gpc_on_measured_output_is_worse_under_noise():
    """Why the ESO estimate is fed to the GPC law by default (see companion.control.laws)."""
    from dataclasses import replace
    cfg = load_experiment("disturbance")
    meas = replace(cfg, control=replace(cfg.control, position=replace(
        cfg.control.position, gpc=replace(cfg.control.position.gpc, feedback="measurement"))))
    est = run_experiment(cfg, "adrc-gpc").iae
    raw = run_experiment(meas, "adrc-gpc").iae
    assert raw["x"] > 1.5 * est["x"] and raw["z"] > 1.5 * est["z"]


def _cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "companion.cli", *args], capture_output=True, text=True,
                          cwd=cwd, timeout=120)


def test_reproduce_json_shape_and_run_folder(tmp_path):
    p = _cli("reproduce", "--table", "2", "--json", "--out", str(tmp_path), "--no-plots")
    assert p.returncode == 0, p.stderr
    obj = json.loads(p.stdout)
    cell = obj["tables"]["2"]["ADRC-GPC"]["x"]
    assert set(cell) >= {"ours", "paper"} and cell["paper"] == 0.4367
    assert set(obj["tables"]["2"]) == {"PID", "ADRC", "ADRC-GPC"}
    assert set(obj["tables"]["2"]["PID"]) == {"x", "y", "z", "psi"}
    run_dirs = list(tmp_path.iterdir())
    assert len(run_dirs) == 1
    assert json.loads((run_dirs[0] / "results.json").read_text())["tables"] == obj["tables"]
    csv = (run_dirs[0] / "setpoint_adrc-gpc.csv").read_text().splitlines()
    assert csv[0].startswith("t,ref_x") and len(csv) == 2001


@pytest.mark.parametrize("text,needle", [
    ("durration: 3\n", "durration: unknown key"),
    ("control: {T: -0.005}\n", "control.T: value -0.005 out of range; allowed (0, 1.0]"),
    ("control: {position: {gpc: {N: 10, Nu: 20}}}\n", "control.position.gpc.Nu: value 20 out of range"),
    ("control: {attitude: {gpc: {alpha: 1.0}}}\n", "control.attitude.gpc.alpha: value 1.0 out of range; allowed [0, 1)"),
    ("control: {attitude: {gpc: {lam: 0}}}\n", "control.attitude.gpc.lam: value 0.0 out of range; allowed (0, inf)"),
    ("name: [unclosed\n", "invalid YAML: line 2"),
    ("duration: ten\n", "duration: expected a number"),
])
def test_bad_experiment_yaml_one_line_exit_2_nothing_written(tmp_path, text, needle):
    f = tmp_path / "exp.yaml"
    f.write_text(text)
    out = tmp_path / "runs"
    p = _cli("reproduce", "--experiment", str(f), "--out", str(out))
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and str(f) in lines[0], p.stderr
    assert "Traceback" not in p.stderr
    assert not out.exists()


def test_reproduce_refuses_a_negative_seed_before_writing(tmp_path):
    out = tmp_path / "runs"
    p = _cli("reproduce", "--table", "2", "--seed", "-1", "--out", str(out))
    assert p.returncode == 2 and "--seed" in p.stderr and "Traceback" not in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1 and not out.exists()


def test_a_diverging_run_reports_infinite_iae_without_crashing():
    from dataclasses import replace
    cfg = load_experiment("setpoint")
    eso = replace(cfg.control.attitude.eso, discretization="euler")
    cfg = replace(cfg, control=replace(cfg.control, attitude=replace(cfg.control.attitude, eso=eso)))
    r = run_experiment(cfg, "adrc-gpc")   # the attitude GPC gain (5e4) is too high for the lagging Euler ESO
    assert all(math.isinf(v) for v in r.iae.values())
    assert len(r.t) == len(r.state) == len(r.command) < 2000
