"""In-process reproduction of Tables 2-4 (Section V) and the reproduce command."""
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from companion.metrics import AXES
from sim_bridge.experiment import load_experiment, run_experiment
from sim_bridge.paper import PAPER_IAE
from sim_bridge.reproduce import (DEFAULT_SEEDS, default_jobs, cell_stats, is_noisy, load_configs, reproduce_tables,
                                  seed_list)


K = 20   # the reproduce default: the pins are the README's figures (about 5 s on two processes, 10 s on one)


@pytest.fixture(scope="module")
def tables():
    return reproduce_tables(load_configs((2, 3, 4)), seeds=K, jobs=default_jobs())["tables"]


def test_table2_adrc_gpc_xyz_within_5_percent_of_paper(tables):
    for a in ("x", "y", "z"):
        cell = tables["2"]["ADRC-GPC"][a]
        assert abs(cell["rel_error"]) < 0.05, (a, cell)


def test_table2_adrc_is_near_the_ideal_second_order_iae(tables):
    # An ideal (s + wc)^-2 loop has IAE 2 / wc for a unit step; the forward-Euler ESO lags it by under 1 %.
    for a in ("x", "y", "z"):
        assert 2 / 2.8 < tables["2"]["ADRC"][a]["ours"] < 1.01 * 2 / 2.8


# Our own figures, pinned so that a change in behaviour is seen: per cell the mean and the sample sd of the IAE
# over seeds 1..20 (x, y, z, psi), in the experiments' default readings (Simulink's held noise, eq. (28) as
# printed, P_z = 40, forward-Euler ESOs).  Table 2 is noise-free (one run, sd 0).  They are not the paper's
# numbers; the README's reproduction section gives both and the reasons.
PINNED = {
    "2": {"PID": ((0.80379, 0.66884, 0.38075, 0.24028), (0.00000, 0.00000, 0.00000, 0.00000)),
          "ADRC": ((0.71929, 0.71929, 0.71929, 0.03600), (0.00000, 0.00000, 0.00000, 0.00000)),
          "ADRC-GPC": ((0.43967, 0.43967, 0.43967, 0.01386), (0.00000, 0.00000, 0.00000, 0.00000))},
    "3": {"PID": ((0.90287, 0.70775, 0.59890, 0.27294), (0.00223, 0.00232, 0.00099, 0.00077)),
          "ADRC": ((0.72309, 0.72320, 0.70244, 0.04556), (0.00070, 0.00064, 0.00064, 0.00079)),
          "ADRC-GPC": ((0.44405, 0.44420, 0.43894, 0.02230), (0.00060, 0.00067, 0.00063, 0.00061))},
    "4": {"PID": ((1.04439, 1.60449, 0.58856, 0.27294), (0.00183, 0.00219, 0.00102, 0.00077)),
          "ADRC": ((3.95845, 3.87836, 0.70247, 0.04556), (0.00072, 0.00095, 0.00064, 0.00079)),
          "ADRC-GPC": ((2.53508, 2.64328, 0.43895, 0.02230), (0.00574, 0.01342, 0.00064, 0.00061))},
}


def _tolerance(mean: float, sd: float) -> float:
    """A noisy cell's mean may move by its standard error sd / sqrt(K) (a shift smaller than that is within what
    another draw of K seeds gives); a noise-free cell by 2e-3 relative (2e-4 absolute), as a single run."""
    return sd / math.sqrt(K) if sd > 0 else max(2e-3 * abs(mean), 2e-4)


@pytest.mark.parametrize("table", ["2", "3", "4"])
def test_regression_of_our_figures_means_over_seeds(tables, table):
    for ctrl, (means, sds) in PINNED[table].items():
        for a, mean, sd in zip(AXES, means, sds):
            cell = tables[table][ctrl][a]
            assert cell["seeds"] == (K if table != "2" else 1)
            assert abs(cell["ours"] - mean) <= _tolerance(mean, sd), (table, ctrl, a, cell, mean)
            assert cell["sd"] == pytest.approx(sd, rel=0.25, abs=1e-5), (table, ctrl, a, cell, sd)
            assert cell["paper"] == PAPER_IAE[int(table)][ctrl][a]
            assert cell["in_2sd"] == (abs(cell["paper"] - cell["ours"]) <= 2 * cell["sd"])


def test_a_cell_is_the_mean_and_sd_of_its_seeds_runs():
    cfg = load_experiment("disturbance")
    got = reproduce_tables([cfg.with_seed(4)], seeds=3)["tables"]["3"]["ADRC-GPC"]["x"]
    runs = [run_experiment(cfg, "adrc-gpc", seed=s).iae["x"] for s in (4, 5, 6)]
    assert got["ours"] == pytest.approx(np.mean(runs), rel=1e-12)
    assert got["sd"] == pytest.approx(np.std(runs, ddof=1), rel=1e-9) and got["seeds"] == 3
    assert (got["min"], got["max"]) == (min(runs), max(runs))


def test_a_process_pool_gives_the_same_figures_as_one_process():
    cfgs = load_configs((3,))
    one = reproduce_tables(cfgs, seeds=3, jobs=1)
    two = reproduce_tables(cfgs, seeds=3, jobs=2)
    assert one == two


def test_seed_list_and_cell_statistics():
    noisy, quiet = load_experiment("disturbance"), load_experiment("setpoint")
    assert is_noisy(noisy) and not is_noisy(quiet)
    assert seed_list(noisy) == list(range(1, 1 + DEFAULT_SEEDS)) and seed_list(noisy.with_seed(7), 3) == [7, 8, 9]
    assert seed_list(quiet, 5) == [1]                     # every seed flies the same noise-free run
    c = cell_stats([1.0, 2.0, 3.0], 4.0)
    assert (c["ours"], c["sd"], c["seeds"], c["in_2sd"]) == (2.0, 1.0, 3, True)
    assert cell_stats([1.0, 2.0, 3.0], 4.5)["in_2sd"] is False
    one = cell_stats([1.0], 1.5)
    assert math.isnan(one["sd"]) and one["in_2sd"] is None          # one seed of a noisy experiment: no spread
    assert cell_stats([1.0], 1.0, noisy=False)["sd"] == 0.0
    bad = cell_stats([1.0, math.inf], 1.0)
    assert math.isinf(bad["ours"]) and bad["diverged"] == 1 and bad["in_2sd"] is None


def test_adrc_gpc_beats_adrc_in_position_in_tables_2_and_3(tables):
    """The paper's claim, checked on our runs (means over the seeds)."""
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


def _cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "companion.cli", *args], capture_output=True, text=True,
                          cwd=cwd, timeout=120)


def test_reproduce_json_shape_and_run_folder(tmp_path):
    p = _cli("reproduce", "--table", "2", "--table", "3", "--seeds", "2", "--json", "--out", str(tmp_path),
             "--no-plots")
    assert p.returncode == 0, p.stderr
    obj = json.loads(p.stdout)
    cell = obj["tables"]["2"]["ADRC-GPC"]["x"]
    assert set(cell) >= {"ours", "sd", "paper", "seeds", "in_2sd", "rel_error"} and cell["paper"] == 0.4367
    assert cell["seeds"] == 1 and cell["sd"] == 0.0                 # noise-free: one run
    noisy = obj["tables"]["3"]["ADRC-GPC"]["x"]
    assert noisy["seeds"] == 2 and noisy["sd"] > 0 and isinstance(noisy["in_2sd"], bool)
    assert obj["experiments"]["3"]["seeds"] == [1, 2] and obj["experiments"]["3"]["seed"] == 1
    assert set(obj["tables"]["2"]) == {"PID", "ADRC", "ADRC-GPC"}
    assert set(obj["tables"]["2"]["PID"]) == {"x", "y", "z", "psi"}
    assert obj["wire"] is None
    run_dirs = list(tmp_path.iterdir())
    assert len(run_dirs) == 1
    assert json.loads((run_dirs[0] / "results.json").read_text())["tables"] == obj["tables"]
    csv = (run_dirs[0] / "setpoint_adrc-gpc.csv").read_text().splitlines()
    assert csv[0].startswith("t,ref_x") and len(csv) == 2001
    assert (run_dirs[0] / "disturbance_pid.csv").exists()
    assert "\r" not in p.stderr                                      # the run counter is for a terminal only


def test_reproduce_one_seed_is_one_run_as_before(tmp_path):
    p = _cli("reproduce", "--table", "3", "--seed", "2", "--json", "--out", str(tmp_path), "--no-plots")
    assert p.returncode == 0, p.stderr
    cell = json.loads(p.stdout)["tables"]["3"]["ADRC"]["z"]
    assert cell["seeds"] == 1 and cell["sd"] is None and cell["in_2sd"] is None
    assert cell["ours"] == run_experiment(load_experiment("disturbance"), "adrc", seed=2).iae["z"]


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


@pytest.mark.parametrize("flag,value", [("--seed", "-1"), ("--seeds", "0"), ("--jobs", "0")])
def test_reproduce_refuses_a_bad_count_before_writing(tmp_path, flag, value):
    out = tmp_path / "runs"
    p = _cli("reproduce", "--table", "2", flag, value, "--out", str(out))
    assert p.returncode == 2 and flag in p.stderr and "Traceback" not in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1 and not out.exists()


def test_a_diverging_run_reports_infinite_iae_without_crashing():
    from dataclasses import replace
    cfg = load_experiment("setpoint")
    gpc = replace(cfg.control.attitude.gpc, feedback="estimate")
    cfg = replace(cfg, control=replace(cfg.control, attitude=replace(cfg.control.attitude, gpc=gpc)))
    assert cfg.control.attitude.eso.discretization == "euler"
    r = run_experiment(cfg, "adrc-gpc")   # the attitude GPC (gain 5e4) fed the lagging Euler ESO's z1
    assert all(math.isinf(v) for v in r.iae.values())
    assert len(r.t) == len(r.state) == len(r.command) < 2000
