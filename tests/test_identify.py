"""Identification of the inner loop from a flight (the excite segment, adrc-sitl identify) and the identify ->
tune -> fly chain on PX4's x500, nominal and with its rate gains halved.  The identification of a run folder
flown over MAVLink is checked on the mission runner's x500-identify case (tests/test_missiontest.py)."""
from __future__ import annotations

import dataclasses
import math
import pathlib

import numpy as np
import pytest
import yaml

from companion.airframe import load_airframe
from companion.cli import main
from companion.control.px4 import Px4InnerParams
from companion.control.schema import ConfigError
from companion.flightplan import load_flight_plan
from companion.offboard.record import ROW_NAMES
from sim_bridge.config import load_vehicle_config
from sim_bridge.estimator import EstimatorParams
from sim_bridge.inprocess import fly_mission
from x500_sweep import sweep

ROOT = pathlib.Path(__file__).resolve().parents[1]


# ----------------------------------------------------------------------------------------- identification
@pytest.mark.parametrize("change, key", [
    ({"axes": ["roll", "heave"]}, "axes"),
    ({"axes": []}, "axes"),
    ({"band": [5.0, 1.0]}, "band"),
    ({"band": [0.05, 10.0]}, "band"),          # below 2 pi / period
    ({"settle": 50.0}, "settle"),
    ({"amplitude": 0.5}, "amplitude"),
])
def test_a_bad_excite_segment_is_one_line_naming_the_key(change, key):
    from companion.mission import build_mission
    seg = dict({"type": "excite", "duration": 40.0, "settle": 3.0}, **change)
    with pytest.raises(ConfigError) as e:
        build_mission({"name": "m", "profile": "x500", "segments": [seg]}, "m.yaml")
    assert key in str(e.value) and "\n" not in str(e.value)


def test_the_excitation_is_bounded_and_each_axis_has_its_own_lines():
    from companion.mission import Excite
    seg = Excite(duration=43.0, settle=3.0, axes=("roll", "pitch", "thrust"), amplitude=0.05, thrust_amplitude=0.5)
    lines = [set(seg.harmonics[a]) for a in seg.axes]
    assert all(len(x) == 12 for x in lines) and not (lines[0] & lines[1] or lines[0] & lines[2] or lines[1] & lines[2])
    assert seg.excitation(1.0) == (0.0, 0.0, 0.0, 0.0)                  # still settling
    e = np.array([seg.excitation(t) for t in np.arange(3.0, 43.0, 0.005)])
    assert np.abs(e[:, :2]).max() <= 0.05 + 1e-12 and np.abs(e[:, 3]).max() <= 0.5 + 1e-12
    assert np.abs(e[:, :2]).max() > 0.02 and not e[:, 2].any()


def _slow_x500(k: float = 0.5):
    """The x500 with every rate gain (P, I, D) times k."""
    cfg = load_vehicle_config("x500")
    p = dict(cfg.params)
    for ax in ("ROLL", "PITCH", "YAW"):
        for g in ("P", "I", "D"):
            p[f"MC_{ax}RATE_{g}"] = getattr(Px4InnerParams(), f"mc_{ax.lower()}rate_{g.lower()}") * k
    return dataclasses.replace(cfg, params=p)


def _identify(cfg, mission="x500-identify"):
    from companion.identify import identify_rows
    from companion.mission import Excite
    fp = load_flight_plan(mission)
    # On the state as it is, as x500-identify flies (its conditions): the profile's EKF2-like estimate off.
    cfg = dataclasses.replace(cfg, conditions=dataclasses.replace(cfg.conditions, estimator=EstimatorParams()))
    f = fly_mission(fp, cfg, max_time=120)
    assert f.event == "landed" and not f.control.failure(), f.control.failure()
    rows = np.asarray(f.control.rows, float)
    cols = {n: rows[:, ROW_NAMES.index(n)] for n in ROW_NAMES}
    i = next(j for j, seg in enumerate(fp.mission.segments) if isinstance(seg, Excite))
    seg = fp.mission.segments[i]
    t0 = cols["t"][np.flatnonzero(cols["segment"] == i)[0]] + seg.settle
    return identify_rows(cols, t0, seg.period, {a: seg.frequencies(a) for a in seg.axes})


@pytest.fixture(scope="module")
def identified():
    return {"nominal": _identify(load_vehicle_config("x500")), "slow": _identify(_slow_x500())}


@pytest.mark.parametrize("case", ["nominal", "slow"])
def test_the_identified_model_is_the_vehicles_inner_loop_within_1_db_and_10_deg(identified, case):
    """The model fitted to an excitation flight against a sine sweep of the vehicle itself, up to 10 rad/s."""
    from companion.identify import _model
    params = Px4InnerParams() if case == "nominal" else Px4InnerParams(mc_rollrate_k=0.5, mc_pitchrate_k=0.5)
    res = identified[case]
    for w in (1.0, 4.0, 10.0):
        swept = sweep(w, params)
        for j, axis in enumerate(("roll", "pitch")):
            Hm = _model(res[axis]["params"], np.array([w]), 2)[0]
            assert abs(20 * math.log10(abs(Hm / swept[j]))) < 1.0, (axis, w)
            assert abs(math.degrees(np.angle(Hm / swept[j]))) < 10.0, (axis, w)
    # the thrust's slope per U1 at hover, d(accel) / d(U1) = n 2 k_f w_h (w_max - w_min) (MPC_THR_HOVER / g) / m
    a = load_airframe("x500")
    h = a.hover_throttle(9.8)
    assert res["thrust"]["params"][0] == pytest.approx(len(a.rotors) * a.thrust_slope(h) * (h / 9.8) / a.mass, rel=0.03)


def test_the_identified_slow_stack_gets_a_design_that_settles_where_todays_limit_cycles(identified, tmp_path):
    """Rate gains halved: identify -> tune auto --inner-loop MODEL.yaml -> the step mission completes to its hold
    criteria; the realistic airframe's design (made for an ideal inner loop) limit-cycles on the same vehicle."""
    from companion.identify import channels_of
    model = tmp_path / "model.yaml"
    model.write_text(yaml.safe_dump({"name": "slow x500", "channels": channels_of(identified["slow"])}))
    design = tmp_path / "design.yaml"
    assert main(["tune", "auto", "--loop", "position", "--spec", "x500", "--airframe", "x500", "--inner-loop",
                 str(model), "--params", str(ROOT / "companion/airframes/realistic.yaml"), "--out", str(design)]) == 0
    cfg = _slow_x500()
    ok = fly_mission(load_flight_plan("x500-step", params=str(design)), cfg, max_time=150)
    assert ok.event == "landed" and not ok.control.failure(), ok.control.failure()
    steps = [o for o in ok.control.outcomes if o["type"] == "step"]
    assert all(o["criteria"]["tilt_pp"]["measured"] < 0.02 for o in steps)
    bad = fly_mission(load_flight_plan("x500-step", params=str(ROOT / "companion/airframes/realistic.yaml")), cfg, max_time=150)
    first = next(o for o in bad.control.outcomes if o["type"] == "step")
    assert first["criteria"]["settle_error"]["measured"] > 0.3 and first["criteria"]["tilt_pp"]["measured"] > 0.02


def test_identify_works_on_the_papers_vehicle_too(tmp_path):
    """The same segment on the realistic profile (Table 1's airframe, its own ADRC-GPC attitude loop): the thrust
    channel is eq. (2) inverted exactly (gain 1), the tilt channels are identified with their fit error."""
    m = tmp_path / "real-identify.yaml"
    m.write_text(yaml.safe_dump({"name": "real-identify", "profile": "realistic", "controller": "adrc-gpc",
                                 "segments": [{"type": "takeoff", "altitude": 2.0, "speed": 1.0, "settle": 2.0},
                                              {"type": "excite", "duration": 43.0, "settle": 3.0, "amplitude": 0.01,
                                               "thrust_amplitude": 0.2, "band": [0.8, 10.0]},
                                              {"type": "land", "speed": 0.5, "timeout": 10.0}]}))
    res = _identify(load_vehicle_config("realistic"), str(m))
    assert res["thrust"]["params"][0] == pytest.approx(1.0, rel=0.03)
    for axis in ("roll", "pitch"):
        K, wn = res[axis]["params"][:2]
        assert 0.8 < K < 1.2 and wn > 5.0


@pytest.mark.parametrize("argv, words", [
    (["identify", "/nonexistent/run"], "no such run folder"),
    (["identify", str(ROOT / "companion/missions/step.yaml")], "--window"),
    (["identify", str(ROOT / "companion/missions/step.yaml"), "--window", "5,1", "--band", "1,2"], "LO < HI"),
])
def test_identify_refuses_bad_input_in_one_line(capsys, argv, words):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert words in err and "\n" not in err and "Traceback" not in err


