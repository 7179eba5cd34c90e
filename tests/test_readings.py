"""Readings of the paper beside the defaults: noise as Simulink's band-limited white noise, eq. (28) as printed,
the position PID with P_z = 40, eq. (4) at the measured angles (Section V, Tables 2-3)."""
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from companion.config import load_mapping
from companion.control.schema import ConfigError
from companion.experiment import experiment_path
from sim_bridge.experiment import (bounded_thrust_at_attitude, experiment_from_mapping, held_sampler,
                                   load_experiment, noise_hold, run_experiment, thrust_at_attitude)
from sim_bridge.reproduce import (DEFAULT_READING, READINGS, default_jobs, fit_error, load_configs, reading_named,
                                  reading_tables, reproduce_tables, with_reading)

K = 5   # seeds per noisy cell here (about 1 s a controller)


def _cells(reading: str, table: int, kind: str, seeds: int = K) -> dict:
    cfgs = load_configs((table,), reading=reading_named(reading))
    cells = reproduce_tables(cfgs, seeds=seeds, jobs=default_jobs(), only=lambda e, k: k == kind)["tables"]
    return cells[str(table)]


def test_the_default_reading_is_the_experiment_file_as_it_is():
    data = load_mapping(experiment_path("disturbance"))
    assert with_reading(data, DEFAULT_READING) == data
    assert load_configs((3,))[0] == load_experiment("disturbance")
    exp = load_experiment("disturbance")
    assert exp.conditions.noise.convention == "per-period" and noise_hold(exp.conditions.noise, exp.control.T) == 1
    assert exp.spec.readings.pid == "printed" and exp.spec.readings.angles == "desired"


def test_a_reading_sets_its_keys_over_the_file_and_combines():
    r = reading_named("simulink+y-fed+pz40")
    exp = load_configs((3,), reading=r)[0]
    assert (exp.conditions.noise.convention, exp.conditions.noise.sample_time) == ("simulink", 0.1)
    assert exp.control.position.gpc.feedback == exp.control.attitude.gpc.feedback == "measurement"
    assert exp.control.position.pid.z.kp == 40.0 and exp.control.position.pid.x.kp == 6.0
    with pytest.raises(ValueError, match="unknown reading 'nope'"):
        reading_named("simulink+nope")


def test_simulink_noise_is_a_sample_of_variance_P_over_Ts_held_Ts():
    exp = load_configs((3,), reading=READINGS["simulink"])[0]
    hold = noise_hold(exp.conditions.noise, exp.control.T)
    assert hold == 20
    r = run_experiment(exp, "adrc")
    noise = r.measured[:, 0] - r.state[:, 0]
    blocks = noise[: len(noise) // hold * hold].reshape(-1, hold)
    assert np.allclose(blocks, blocks[:, :1], rtol=0, atol=1e-12)          # held over each Ts
    assert np.std(blocks[:, 0]) == pytest.approx(math.sqrt(5e-8 / 0.1), rel=0.25)
    draws = iter(range(100))
    f = held_sampler(lambda: next(draws), 3)
    assert [f() for _ in range(7)] == [0, 0, 0, 1, 1, 1, 2]


def test_simulink_sample_time_must_be_whole_control_periods():
    data = with_reading(load_mapping(experiment_path("disturbance")), READINGS["simulink"])
    data["conditions"]["noise"]["sample_time"] = 0.0123
    with pytest.raises(ConfigError, match="conditions.noise.sample_time"):
        experiment_from_mapping(data, "x.yaml")


@pytest.mark.parametrize("reading", ["simulink+y-fed", "simulink"])
def test_table3_adrc_gpc_under_simulink_noise_within_2_percent(reading):
    """Eq. (28) as printed (y fed back) or on z1: under Simulink's noise both give about 0.444 / 0.443 / 0.439,
    psi 0.022 (the paper: 0.4391 / 0.4413 / 0.4423, 0.0244; the default's per-period noise ~0.449 / 0.448 /
    0.445, 0.040)."""
    cells = _cells(reading, 3, "adrc-gpc")["ADRC-GPC"]
    for a, want in zip(("x", "y", "z", "psi"), (0.4439, 0.4434, 0.4394, 0.0217)):
        assert cells[a]["ours"] == pytest.approx(want, rel=0.02), (a, cells[a])


def test_table2_pid_with_pz40_within_2_percent_and_overshoots():
    cells = _cells("pz40", 2, "pid")["PID"]
    for a, want in zip(("x", "y", "z"), (0.804, 0.669, 0.381)):
        assert cells[a]["ours"] == pytest.approx(want, rel=0.02), (a, cells[a])
    assert cells["x"]["ours"] > 1.1 * cells["y"]["ours"]                       # the paper's x != y
    exp = load_configs((2,), reading=READINGS["pz40"])[0]
    z = run_experiment(exp, "pid").state[:, 2]
    assert -z.min() > 0.3                                                      # "a large overshoot" below 0


def test_eq4_at_the_measured_angles_diverges_past_pi_over_2_and_the_floor_removes_it():
    exp = load_configs((2,), reading=READINGS["measured-angles"])[0]
    r = run_experiment(exp, "adrc-gpc")
    assert all(math.isinf(v) for v in r.iae.values()) and r.t[-1] < 1.0
    assert abs(r.command[:, 0]).max() > 1e8
    # The attitude swings past pi/2 in the first 30 ms, with the desired angles too (where eq. (4) stays finite).
    default = run_experiment(load_experiment("setpoint"), "adrc-gpc")
    early = default.t <= 0.03
    assert abs(default.state[early, 3:5]).max() > math.pi / 2
    assert abs(default.command[:, 0]).max() < 1e3
    # the same U_z: only the attitude divided by differs
    assert thrust_at_attitude(10.0, 0.3, 0.2, 0.3, 0.2) == pytest.approx(10.0, rel=1e-15)
    assert thrust_at_attitude(10.0, 0.3, 0.2, 0.0, 0.0) == pytest.approx(10.0 * math.cos(0.3) * math.cos(0.2))
    assert bounded_thrust_at_attitude(10.0, 0.0, 0.0, 1.5, 0.0) == pytest.approx(20.0)     # floored at cos 60 deg
    bounded = run_experiment(load_configs((2,), reading=READINGS["measured-angles-bounded"])[0], "adrc-gpc")
    for a in ("x", "y", "z", "psi"):
        assert bounded.iae[a] == pytest.approx(default.iae[a], rel=1e-3)
    assert not np.array_equal(bounded.command[:, 0], default.command[:, 0])   # the reading did act


def test_cells_a_reading_cannot_change_are_the_defaults_runs():
    pz = READINGS["pz40"]
    exp = load_configs((3,), reading=pz)[0]
    assert not pz.changes(exp, "adrc") and pz.changes(exp, "pid")
    assert not READINGS["simulink"].changes(load_configs((2,))[0], "pid")
    base = load_experiment("disturbance")
    assert run_experiment(exp, "adrc", seed=2).iae == run_experiment(base, "adrc", seed=2).iae
    default = reproduce_tables([base], seeds=2)["tables"]
    merged = reading_tables(default, pz, [exp], seeds=2)
    assert merged["3"]["ADRC"] is default["3"]["ADRC"] and merged["3"]["PID"] != default["3"]["PID"]   # not re-flown
    assert fit_error(default)["cells"] == 12


def test_reproduce_reading_cli_prints_default_beside_reading(tmp_path):
    p = subprocess.run([sys.executable, "-m", "companion.cli", "reproduce", "--table", "2", "--reading", "pz40",
                        "--json", "--no-plots", "--out", str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    got = out["readings"]["pz40"]["tables"]["2"]["PID"]["z"]["ours"]
    assert got == pytest.approx(0.381, rel=0.02) and out["tables"]["2"]["PID"]["z"]["ours"] > 1.5
    assert out["readings"]["pz40"]["fit"]["mean_abs_rel_error"] < out["fit"]["mean_abs_rel_error"]
    bad = subprocess.run([sys.executable, "-m", "companion.cli", "reproduce", "--reading", "nope", "--out",
                          str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "unknown reading 'nope'" in bad.stderr
