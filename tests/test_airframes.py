"""The realistic airframe's controller design: the QFT toolchain's output, its limit specifications, and the
flights it must complete with nothing overridden (square; a 1 m x, y, z + 1 rad yaw step in the air)."""
from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest
import yaml

from companion.config import AIRFRAME_DIR
from companion.control.shaping import ReferenceShaper, TiltFilter, tilt_filter_response
from companion.flightplan import load_flight_plan
from companion.mission import mission_path
from sim_bridge.config import load_vehicle_config
from sim_bridge.inprocess import fly_mission

SHIPPED = AIRFRAME_DIR / "realistic.yaml"


def _tune(*argv):
    return subprocess.run([sys.executable, "-m", "companion.cli", "tune", *argv], capture_output=True, text=True,
                          timeout=300)


def test_the_shipped_realistic_design_is_tune_autos_output_and_passes_tune_qft(tmp_path):
    att, pos = tmp_path / "attitude.yaml", tmp_path / "position.yaml"
    p = _tune("auto", "--loop", "attitude", "--spec", "realistic", "--out", str(att))
    assert p.returncode == 0, p.stderr
    p = _tune("auto", "--loop", "position", "--spec", "realistic", "--params", str(att), "--out", str(pos))
    assert p.returncode == 0, p.stderr
    shipped = yaml.safe_load(SHIPPED.read_text())
    assert yaml.safe_load(att.read_text())["attitude"] == shipped["attitude"]
    assert yaml.safe_load(pos.read_text())["position"] == shipped["position"]
    for loop in ("attitude", "position"):
        p = _tune("qft", "--loop", loop, "--spec", "realistic", "--params", str(SHIPPED), "--json")
        assert p.returncode == 0, p.stdout[-2000:] + p.stderr
        report = json.loads(p.stdout)
        assert report["met"] and set(report["limits"]) >= {"cascade", "noise_command"}
        assert all(lim["met"] for lim in report["limits"].values())
        if loop == "attitude":
            assert report["limits"]["actuator"]["peak_command"] <= 6.0
        cas = report["limits"]["cascade"]
        assert cas["attitude_crossover"] >= 3.0 * cas["position_crossover"]


def test_the_papers_design_misses_the_realistic_limits_and_says_where():
    """Before/after: the paper's pair asks for ~60 rad/s^2 of a 0.2 rad tilt reference and passes position noise
    to the attitude command with a gain in the millions; tune qft exits 1 naming the limit."""
    p = _tune("qft", "--loop", "attitude", "--spec", "realistic", "--json")
    assert p.returncode == 1
    lim = json.loads(p.stdout)["limits"]
    assert not lim["actuator"]["met"] and lim["actuator"]["peak_command"] > 6.0
    assert not lim["noise_command"]["met"] and lim["noise_command"]["peak_gain"] > 1e6
    shipped = json.loads(_tune("qft", "--loop", "position", "--spec", "realistic", "--params", str(SHIPPED),
                               "--json").stdout)["limits"]["noise_command"]["peak_gain"]
    assert shipped < 1000.0 < lim["noise_command"]["peak_gain"] / 1000.0


def test_an_unknown_cascade_key_is_one_line(tmp_path):
    bad = tmp_path / "spec.yaml"
    bad.write_text("cascade: {ratoi: 3}\n")
    p = _tune("qft", "--loop", "position", "--spec", str(bad))
    assert p.returncode == 2 and "cascade.ratoi: unknown key" in p.stderr and len(p.stderr.strip().splitlines()) == 1


def test_the_must_show_missions_carry_the_strict_end_criteria():
    """The flights below would pass trivially with loose criteria: the missions state the strict ones, and
    override no controller parameter."""
    for name, segs in (("square", ("waypoints", "yaw")), ("step", ("step",))):
        data = yaml.safe_load(mission_path(name).read_text())
        assert "control" not in data and data["profile"] == "realistic"
        for seg in data["segments"]:
            if seg["type"] in segs:
                assert seg["accept"] == {"settle_error": 0.05, "settle_yaw": 0.05, "tilt_pp": 0.02}


@pytest.mark.slow
@pytest.mark.parametrize("mission", ["square", "step"])
@pytest.mark.parametrize("law", ["adrc-gpc", "adrc", "pid"])
def test_realistic_defaults_fly_the_mission_to_the_strict_criteria(mission, law):
    cfg = load_vehicle_config("realistic")
    f = fly_mission(load_flight_plan(mission, controller=law), cfg, max_time=150)
    assert f.event == "landed" and f.completed, f.control.failure()
    # No ground contact before the landing segment; the end criteria measured, not skipped.
    for o in f.control.outcomes[1:-1]:
        crit = o["criteria"]
        assert crit["clearance"]["passed"] and crit["settle_error"]["measured"] < 0.05
        assert crit["tilt_pp"]["measured"] < 0.02 and crit["settle_yaw"]["measured"] < 0.05


def test_the_yaw_shaper_limits_rate_and_acceleration_and_arrives():
    s = ReferenceShaper(0.5, 0.1, 0.005, axes=1)
    s.reset((0.0,))
    out = [s.step((1.0,))[0] for _ in range(3000)]
    v = np.diff(out) / 0.005
    assert out[-1] == 1.0 and np.max(np.abs(v)) <= 0.5 + 1e-9
    assert np.max(np.abs(np.diff(v))) / 0.005 <= 0.1 * (1 + 1e-6)


def test_the_tilt_filter_is_the_response_it_states():
    T, wc = 0.005, 10.0
    f = TiltFilter(wc, T)
    f.reset()
    w = 3.0
    n = 4000
    out = np.array([f.step((math.sin(w * k * T), 0.0))[0] for k in range(n)])
    tail = out[n // 2:]
    gain = (tail.max() - tail.min()) / 2.0
    assert gain == pytest.approx(float(tilt_filter_response(wc, [w], T)[0]), rel=2e-3)
    assert tilt_filter_response(0.0, [w], T)[0] == 1.0
    f.reset((0.1, -0.2))
    assert f.step((0.1, -0.2)) == pytest.approx((0.1, -0.2))


def test_robustness_draws_are_seeded_and_within_the_spread():
    from sim_bridge.robustness import PERTURBED, perturbations
    a, b = perturbations(50, 0.2, 7), perturbations(50, 0.2, 7)
    assert a == b and a != perturbations(50, 0.2, 8)
    vals = np.array([[getattr(p, k) for k in PERTURBED] for p in a])
    assert np.all(np.abs(vals) <= 0.2) and vals.std() > 0.05


@pytest.mark.slow
def test_adrc_gpc_is_stable_on_every_drawn_realistic_vehicle():
    """12 of the 200 draws of seed 2026, whole missions: every one takes off, flies the paper's
    set-point experiment to its criteria and lands; the IAE spread stays near the nominal vehicle's."""
    from sim_bridge.montecarlo import draw_vehicles
    from sim_bridge.robustness import fly_mission_draws
    r = fly_mission_draws("realistic-setpoint", "adrc-gpc", draw_vehicles(200, 0.2, 2026)[:, :12], 2026)
    assert r.stable.all() and r.completed.all(), (np.flatnonzero(~r.stable), np.flatnonzero(~r.completed))
    assert r.iae[:, 0].max() < 3.0 and r.iae[:, 2].max() < 3.0
