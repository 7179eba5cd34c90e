"""tune auto --law adrc|pid: the closed loops the design checks are the laws the vehicle flies, and the command's
outputs (companion/tuning/lawdesign.py)."""
from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from companion.cli import main
from companion.config import load_file
from companion.control.eso import design_eso
from companion.control.laws import ADRCController, PIDController
from companion.control.params import ControllerParams
from companion.tuning import lawdesign
from companion.tuning.models import zoh_plant

T = 0.005


def _simulate(law, a: float, b: float, n: int = 600):
    """The law itself on the ZOH-sampled plant b / (s^2 + a s): y(k) for a unit reference step."""
    Ad, Bd = zoh_plant([a], b, T)
    Ad, Bd = Ad[0], Bd[0]
    x = np.zeros(2)
    y = []
    for _ in range(n):
        y.append(x[0])
        u = law.step(1.0, x[0])
        x = Ad @ x + Bd * u
    return np.array(y)


def _response(A, Br, C, n: int = 600, x0=None):
    x = np.zeros(A.shape[0]) if x0 is None else np.asarray(x0, float)
    y = []
    for _ in range(n):
        y.append(C @ x)
        x = A @ x + Br
    return np.array(y)


def test_the_pid_loop_the_design_checks_is_the_pid_the_vehicle_flies():
    a, b = 0.006, 1.1
    kp, ki, kd = 3.0, 0.5, 2.5
    Ad, Bd = zoh_plant([a], b, T)
    c = np.array([[1.0, 0.0]])
    A, Br, _, C, _, _ = lawdesign._pid_loop(Ad, Bd, c, T, kp, ki, kd)
    # The law's first derivative sample takes the first error as its past (no kick at start-up): the loop's
    # e(k-1) state starts at that error, 1.  (A step later in a flight does kick, as the design's step does.)
    np.testing.assert_allclose(_response(A[0], Br[0], C[0], x0=[0.0, 0.0, 0.0, 1.0]),
                               _simulate(PIDController(kp, ki, kd, T), a, b), atol=1e-9)


def test_the_adrc_loop_the_design_checks_is_the_adrc_the_vehicle_flies():
    a, b, wo, wc = 0.006, 1.2, 8.0, 2.0
    smp = {"a": np.array([a]), "b": np.array([b])}
    A, Br, _, C, _, _ = lawdesign._adrc_loop(smp, wo, 1.0, T, "zoh-current", wc)
    law = ADRCController(design_eso(wo, 1.0, T, "zoh-current"), wc)
    np.testing.assert_allclose(_response(A[0], Br[0], C[0]), _simulate(law, a, b), atol=1e-9)


def test_the_step_iaes_of_many_loops_at_once_are_each_loops_own():
    """The design ranks every candidate by eq. (49)'s IAE computed for all of them together: each figure is the
    one a period-by-period run of that loop alone gives, and does not move with the loops beside it."""
    a, b = 0.006, 1.1
    Ad, Bd = zoh_plant([a], b, T)
    c = np.array([[1.0, 0.0]])
    loops = [lawdesign._pid_loop(Ad, Bd, c, T, kp, ki, kd) for kp, ki, kd in
             ((3.0, 0.5, 2.5), (1.0, 0.0, 1.5), (6.0, 1.0, 4.0))]
    A, Br, C, Bd_ = (np.concatenate([lp[i] for lp in loops]) for i in (0, 1, 3, 5))
    n = 800
    got = lawdesign._step_iaes(A, Br, C, n, T, Bd_)
    for k in range(len(loops)):
        ref = (np.abs(1.0 - _response(A[k], Br[k], C[k], n)).sum()
               + np.abs(_response(A[k], Bd_[k], C[k], n)).sum()) * T
        assert got[k] == pytest.approx(ref, rel=1e-12)
        assert lawdesign._step_iaes(A[k:k + 1], Br[k:k + 1], C[k:k + 1], n, T, Bd_[k:k + 1])[0] == got[k]


def test_tune_auto_law_pid_writes_gains_that_meet_the_bounds(tmp_path, capsys):
    out = tmp_path / "pid.yaml"
    assert main(["tune", "auto", "--loop", "position", "--law", "pid", "--out", str(out), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["met"] is True and all(m["T/W_s"] <= 1.0 and m["S/delta2"] <= 1.0 and m["max_pole"] < 1.0
                                      for m in rep["margins"].values())
    written = load_file(ControllerParams, out).position.pid
    for axis in ("x", "y", "z"):
        assert getattr(written, axis).kp == pytest.approx(rep["params"][axis]["kp"])
        assert getattr(written, axis).kd == pytest.approx(rep["params"][axis]["kd"])
    assert "meets robust stability" in out.read_text().splitlines()[0]


def test_tune_auto_law_adrc_reports_a_design_that_misses_the_bounds(tmp_path, capsys):
    """The paper's plant set and bounds: no omega_c meets both with the paper's ESO; the closest is written, the
    exit code says it misses (1)."""
    out = tmp_path / "adrc.yaml"
    assert main(["tune", "auto", "--loop", "position", "--law", "adrc", "--out", str(out)]) == 1
    text = capsys.readouterr().out
    assert "MISSES" in text and out.exists()
    omega_c = yaml.safe_load(out.read_text())["position"]["adrc"]["omega_c"]
    assert 0.1 <= omega_c <= 20.0


def test_tune_auto_law_needs_the_position_loop(tmp_path, capsys):
    assert main(["tune", "auto", "--loop", "attitude", "--law", "pid", "--out", str(tmp_path / "x.yaml")]) == 2
    err = capsys.readouterr().err.strip()
    assert "--loop position" in err and "\n" not in err
