"""Readings of the paper: the default (Simulink's held noise, eq. (28) as printed, P_z = 40, forward-Euler ESOs,
eq. (4) at the desired angles) and the others beside it (Section V, Tables 2-4)."""
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from companion.config import load_mapping
from companion.control.schema import ConfigError
from companion.experiment import experiment_path
from sim_bridge.dynamics import held_sampler, noise_hold
from companion.control.cascade import TILT_COMPENSATION_FLOOR, thrust_at_attitude
from sim_bridge.experiment import experiment_from_mapping, load_experiment, run_experiment
from sim_bridge.reproduce import (DEFAULT_READING, DIMENSIONS, PREVIOUS_DEFAULT, READINGS, combination_tables,
                                  combinations, default_jobs, fit_error, load_configs, reading_named,
                                  reading_tables, reproduce_tables, with_reading)

K = 5   # seeds per noisy cell here (about 1 s a controller)


def _cells(reading: str, table: int, kind: str, seeds: int = K) -> dict:
    r = DEFAULT_READING if reading == "default" else reading_named(reading)
    cfgs = load_configs((table,), reading=r)
    cells = reproduce_tables(cfgs, seeds=seeds, jobs=default_jobs(), only=lambda e, k: k == kind)["tables"]
    return cells[str(table)]


def _loops(exp, key):
    return getattr(exp.control.position, key[0]), getattr(exp.control.attitude, key[0])


def test_the_default_reading_is_the_experiment_file_as_it_is():
    data = load_mapping(experiment_path("disturbance"))
    assert with_reading(data, DEFAULT_READING) == data
    assert load_configs((3,))[0] == load_experiment("disturbance")
    exp = load_experiment("disturbance")
    noise = exp.conditions.noise
    assert (noise.convention, noise.sample_time, noise_hold(noise, exp.control.T)) == ("simulink", 0.1, 20)
    r = exp.spec.readings
    assert (r.pid, r.feedback, r.eso, r.angles) == ("pz40", "measurement", "euler", "desired")
    c = exp.control
    assert c.position.pid.z.kp == 40.0 and c.position.pid.x.kp == 6.0
    assert c.position.gpc.feedback == c.attitude.gpc.feedback == "measurement"
    assert c.position.eso.discretization == c.attitude.eso.discretization == "euler"


def test_the_default_is_the_first_reading_of_every_question_and_the_previous_one_is_named():
    firsts = reading_named("+".join(dim[0] for dim in DIMENSIONS))
    for t in (2, 3, 4):
        (a,), (b,) = load_configs((t,), reading=firsts), load_configs((t,))
        assert (a.conditions, a.control, a.spec.readings) == (b.conditions, b.control, b.spec.readings)
    every = combinations()
    assert len(every) == math.prod(len(d) for d in DIMENSIONS) == 48
    assert every["default"] == tuple(d[0] for d in DIMENSIONS)
    old = load_configs((3,), reading=reading_named(PREVIOUS_DEFAULT))[0]
    assert PREVIOUS_DEFAULT in every
    noise = old.conditions.noise
    assert (noise.convention, noise.sample_time, noise_hold(noise, old.control.T)) == ("per-period", 0.005, 1)
    assert old.control.position.pid.z.kp == 4.0
    assert old.control.position.gpc.feedback == old.control.attitude.gpc.feedback == "estimate"
    assert old.control.position.eso.discretization == old.control.attitude.eso.discretization == "zoh-current"
    with pytest.raises(ValueError, match="unknown reading 'nope'"):
        reading_named("z1-fed+nope")


def test_an_experiments_control_block_still_wins_over_its_readings():
    data = load_mapping(experiment_path("setpoint"))
    data["control"] = {"T": 0.005, "position": {"gpc": {"feedback": "estimate"}, "pid": {"z": {"kp": 5.0}}}}
    exp = experiment_from_mapping(data)
    assert exp.control.position.gpc.feedback == "estimate" and exp.control.attitude.gpc.feedback == "measurement"
    assert exp.control.position.pid.z.kp == 5.0


def test_simulink_noise_is_a_sample_of_variance_P_over_Ts_held_Ts():
    exp = load_experiment("disturbance")
    hold = noise_hold(exp.conditions.noise, exp.control.T)
    r = run_experiment(exp, "adrc")
    noise = r.measured[:, 0] - r.state[:, 0]
    blocks = noise[: len(noise) // hold * hold].reshape(-1, hold)
    assert np.allclose(blocks, blocks[:, :1], rtol=0, atol=1e-12)          # held over each Ts
    assert np.std(blocks[:, 0]) == pytest.approx(math.sqrt(5e-8 / 0.1), rel=0.25)
    per = run_experiment(load_configs((3,), reading=READINGS["per-period"])[0], "adrc")
    fresh = per.measured[:, 0] - per.state[:, 0]
    assert np.all(fresh[1:] != fresh[:-1]) and np.std(fresh) == pytest.approx(math.sqrt(5e-8 / 0.005), rel=0.1)
    draws = iter(range(100))
    f = held_sampler(lambda: next(draws), 3)
    assert [f() for _ in range(7)] == [0, 0, 0, 1, 1, 1, 2]


def test_simulink_sample_time_must_be_whole_control_periods_when_there_is_noise():
    data = load_mapping(experiment_path("disturbance"))
    data["conditions"]["noise"]["sample_time"] = 0.0123
    with pytest.raises(ConfigError, match="conditions.noise.sample_time"):
        experiment_from_mapping(data, "x.yaml")
    quiet = load_mapping(experiment_path("setpoint"))
    quiet["conditions"]["noise"]["sample_time"] = 0.0123                    # nothing to hold: allowed
    assert noise_hold(experiment_from_mapping(quiet).conditions.noise, 0.005) == 1


@pytest.mark.parametrize("reading,want", [
    ("default", (0.4441, 0.4440, 0.4390, 0.0221)),
    ("z1-fed+zoh-eso", (0.4444, 0.4442, 0.4390, 0.0220)),      # z1 fed back: the same under the held noise
    ("per-period+z1-fed+zoh-eso", (0.4491, 0.4478, 0.4447, 0.0399)),
])
def test_table3_adrc_gpc_within_2_percent(reading, want):
    """Under Simulink's noise, fed y (eq. (28)) or z1: about 0.444 / 0.444 / 0.439, psi 0.022 (the paper: 0.4391 /
    0.4413 / 0.4423, 0.0244); under noise drawn every period and the GPC on z1 (the previous default) psi 0.040."""
    cells = _cells(reading, 3, "adrc-gpc")["ADRC-GPC"]
    for a, w in zip(("x", "y", "z", "psi"), want):
        assert cells[a]["ours"] == pytest.approx(w, rel=0.02), (a, cells[a])


def test_noise_drawn_every_period_needs_the_gpc_on_z1():
    """Fed y, noise drawn every period passes the GPC law's high-frequency gain (Table 3 ADRC-GPC about 2.2 / 2.4 /
    5.4); on z1 it does not."""
    fed_y, fed_z1 = (_cells(r, 3, "adrc-gpc", 3)["ADRC-GPC"] for r in ("per-period", "per-period+z1-fed+zoh-eso"))
    for a in ("x", "y", "z"):
        assert fed_y[a]["ours"] > 3 * fed_z1[a]["ours"], (a, fed_y[a], fed_z1[a])


def test_table2_pid_with_pz40_within_2_percent_and_overshoots():
    cells = _cells("default", 2, "pid")["PID"]
    for a, want in zip(("x", "y", "z"), (0.804, 0.669, 0.381)):
        assert cells[a]["ours"] == pytest.approx(want, rel=0.02), (a, cells[a])
    assert cells["x"]["ours"] > 1.1 * cells["y"]["ours"]                       # the paper's x != y
    z = run_experiment(load_experiment("setpoint"), "pid").state[:, 2]
    assert -z.min() > 0.3                                                      # "a large overshoot" below 0
    assert _cells("printed", 2, "pid")["PID"]["z"]["ours"] > 1.5


def test_the_euler_esos_lag_as_the_papers_adrc_psi_and_need_the_gpc_on_y():
    """Table 2 ADRC psi: 0.036 with forward-Euler ESOs (paper 0.0394), 2 / omega_c = 0.025 with the ZOH current
    observer; with Euler ESOs ADRC-GPC fed z1 diverges."""
    default, zoh = load_experiment("setpoint"), load_configs((2,), reading=READINGS["zoh-eso"])[0]
    assert run_experiment(default, "adrc").iae["psi"] == pytest.approx(0.0360, rel=0.01)
    assert run_experiment(zoh, "adrc").iae["psi"] == pytest.approx(2 / 80, rel=2e-3)
    z1 = run_experiment(load_configs((2,), reading=READINGS["z1-fed"])[0], "adrc-gpc")
    assert all(math.isinf(v) for v in z1.iae.values())
    assert all(math.isfinite(v) for v in run_experiment(default, "adrc-gpc").iae.values())


def test_eq4_at_the_measured_angles_diverges_past_pi_over_2_and_the_floor_removes_it():
    exp = load_configs((3,), reading=READINGS["measured-angles"])[0]
    r = run_experiment(exp, "adrc-gpc")
    assert all(math.isinf(v) for v in r.iae.values()) and r.t[-1] < 3.0
    assert abs(r.command[:, 0]).max() > 1e8
    assert (np.cos(r.state[:, 3]) * np.cos(r.state[:, 4])).min() < 0           # the singularity was crossed
    # The attitude swings past pi/2 in the first 30 ms, with the desired angles too (where eq. (4) stays finite).
    default = run_experiment(load_experiment("setpoint"), "adrc-gpc")
    early = default.t <= 0.03
    assert abs(default.state[early, 3:5]).max() > math.pi / 2
    assert abs(default.command[:, 0]).max() < 1e3
    # the same U_z: only the attitude divided by differs
    assert thrust_at_attitude(10.0, 0.3, 0.2, 0.3, 0.2) == pytest.approx(10.0, rel=1e-15)
    assert thrust_at_attitude(10.0, 0.3, 0.2, 0.0, 0.0) == pytest.approx(10.0 * math.cos(0.3) * math.cos(0.2))
    assert thrust_at_attitude(10.0, 0.0, 0.0, 1.5, 0.0, TILT_COMPENSATION_FLOOR) == pytest.approx(20.0)  # cos 60 deg
    bounded = run_experiment(load_configs((3,), reading=READINGS["measured-angles-bounded"])[0], "adrc-gpc")
    plain = run_experiment(load_experiment("disturbance"), "adrc-gpc")
    for a in ("x", "y", "z", "psi"):
        assert bounded.iae[a] == pytest.approx(plain.iae[a], rel=0.02)
    assert not np.array_equal(bounded.command[:, 0], plain.command[:, 0])     # the reading did act


def test_cells_a_reading_cannot_change_are_the_defaults_runs():
    printed = READINGS["printed"]
    exp = load_configs((3,), reading=printed)[0]
    assert not printed.changes(exp, "adrc") and printed.changes(exp, "pid")
    assert not READINGS["per-period"].changes(load_configs((2,))[0], "pid")
    assert READINGS["z1-fed"].changes(load_configs((2,))[0], "adrc-gpc")      # noise-free too (it diverges)
    base = load_experiment("disturbance")
    assert run_experiment(exp, "adrc", seed=2).iae == run_experiment(base, "adrc", seed=2).iae
    default = reproduce_tables([base], seeds=2)["tables"]
    merged = reading_tables(default, printed, [exp], seeds=2)
    assert merged["3"]["ADRC"] is default["3"]["ADRC"] and merged["3"]["PID"] != default["3"]["PID"]   # not re-flown
    assert fit_error(default)["cells"] == 12


def test_every_combination_is_flown_once_per_distinct_run():
    every = combination_tables((2,), jobs=default_jobs())
    assert every["default"] == reproduce_tables(load_configs((2,)))["tables"]
    assert every["per-period"] == every["default"]                            # no noise in Table 2
    assert every["printed"]["2"]["ADRC"] is every["default"]["2"]["ADRC"]     # shared: PID gains do not fly ADRC
    printed = reading_tables(every["default"], READINGS["printed"], load_configs((2,), reading=READINGS["printed"]))
    assert every["printed"] == printed


def test_reproduce_reading_cli_prints_default_beside_reading(tmp_path):
    p = subprocess.run([sys.executable, "-m", "companion.cli", "reproduce", "--table", "2", "--reading", "printed",
                        "--json", "--no-plots", "--out", str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    assert out["tables"]["2"]["PID"]["z"]["ours"] == pytest.approx(0.381, rel=0.02)
    assert out["readings"]["printed"]["tables"]["2"]["PID"]["z"]["ours"] > 1.5
    assert out["readings"]["printed"]["fit"]["mean_abs_rel_error"] > out["fit"]["mean_abs_rel_error"]
    bad = subprocess.run([sys.executable, "-m", "companion.cli", "reproduce", "--reading", "nope", "--out",
                          str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "unknown reading 'nope'" in bad.stderr


def test_reproduce_combinations_cli_ranks_them_and_refuses_other_flights(tmp_path):
    p = subprocess.run([sys.executable, "-m", "companion.cli", "reproduce", "--combinations", "--table", "2",
                        "--json", "--out", str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    got = json.loads(p.stdout)["combinations"]
    assert len(got) == 48 and got["default"]["readings"] == [d[0] for d in DIMENSIONS]
    assert got["printed"]["fit"]["mean_abs_rel_error"] > got["default"]["fit"]["mean_abs_rel_error"]
    out = tmp_path / "refused"
    bad = subprocess.run([sys.executable, "-m", "companion.cli", "reproduce", "--combinations", "--wire", "--out",
                          str(out)], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "--combinations" in bad.stderr and "--wire" in bad.stderr and not out.exists()


def test_eq4_at_the_measured_angles_is_refused_with_a_tilt_filter():
    """The tilt filter delays the desired angles eq. (4) would divide by: the two together are one clear error."""
    data = load_mapping(experiment_path("setpoint"))
    data = {**data, "readings": {"angles": "measured"},
            "control": {"position": {"tilt_filter": 20.0}}}
    with pytest.raises(ConfigError, match=r"position\.thrust_angles.*tilt_filter"):
        experiment_from_mapping(data, "exp.yaml")
    data["readings"] = {"angles": "desired"}
    assert experiment_from_mapping(data, "exp.yaml").control.position.tilt_filter == 20.0
