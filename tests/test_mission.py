"""Mission YAML: schema, validation errors, the paper's experiments as missions, the reference timeline."""
from __future__ import annotations

import math

import pytest
import yaml

from companion.control.schema import ConfigError
from companion.experiment import load_experiment_spec
from companion.flightplan import load_flight_plan
from companion.mission import (Circle, ExperimentSegment, Land, Pose, Takeoff, Timeline, Waypoints, build_mission,
                               load_mission, mission_experiment, shipped_missions)
from companion.reference import reference_at


def write(tmp_path, data, name="m.yaml"):
    p = tmp_path / name
    p.write_text(yaml.safe_dump(data) if not isinstance(data, str) else data)
    return p


def test_shipped_missions_load():
    names = shipped_missions()
    for n in ("setpoint", "disturbance", "circle", "square"):
        assert n in names
        m = load_mission(n)
        assert m.name == n
        assert m.segments


@pytest.mark.parametrize("name", ["setpoint", "disturbance", "circle"])
def test_paper_missions_take_conditions_from_the_experiment(name):
    m = load_mission(name)
    assert m.experiment == name and m.profile == "paper" and m.limits is None
    exp = mission_experiment(m)
    assert exp == load_experiment_spec(name)
    # The mission's reference over the experiment window is the experiment's, sample for sample.
    tl = Timeline(m, Pose(*exp.conditions["initial_position"], 0.0), exp)
    assert tl.total() == pytest.approx(exp.duration)
    T = exp.controller_params().T
    for k in range(0, int(exp.duration / T), 97):
        t = k * T
        assert tl.at(t)[1] == reference_at(exp.reference, t)


def test_vehicle_conditions_are_not_a_mission_key(tmp_path):
    p = write(tmp_path, {"experiment": "setpoint", "noise": {"position_power": 1e-6},
                         "segments": [{"type": "experiment"}]})
    with pytest.raises(ConfigError) as e:
        load_mission(str(p))
    assert "noise" in str(e.value) and "unknown key" in str(e.value) and str(p) in str(e.value)


@pytest.mark.parametrize("segments, key, words", [
    ([{"type": "hold", "duration": -1.0}], "segments[0].duration", "out of range"),
    ([{"type": "hold", "duration": 0}], "segments[0].duration", "out of range"),
    ([{"type": "circle", "center": [0, 0, 1], "radius": 0.0, "omega": 1.0, "duration": 5}],
     "segments[0].radius", "out of range"),
    ([{"type": "circle", "center": [0, 0, 1], "radius": 1.0, "omega": 0.0, "duration": 5}],
     "segments[0].omega", "nonzero"),
    ([{"type": "spiral", "duration": 3}], "segments[0].type", "unknown segment type"),
    ([{"duration": 3}], "segments[0].type", "missing"),
    ([{"type": "hold", "duration": 3, "colour": "red"}], "segments[0].colour", "unknown key"),
    ([{"type": "hold", "duration": "long"}], "segments[0].duration", "expected a number"),
    ([{"type": "step", "position": [1, 2], "duration": 3}], "segments[0].position", "3 values"),
    ([{"type": "waypoints", "points": []}], "segments[0].points", "at least one"),
    ([{"type": "land"}, {"type": "hold", "duration": 1}], "segments[0].type", "last segment"),
    ([{"type": "hold", "duration": 1}, {"type": "takeoff", "altitude": 2}], "segments[1].type", "first segment"),
    ([{"type": "experiment"}], "segments[0].type", "needs the mission key"),
    ([], "segments", "non-empty"),
])
def test_bad_segments_name_file_key_and_problem(tmp_path, segments, key, words):
    p = write(tmp_path, {"name": "bad", "segments": segments})
    with pytest.raises(ConfigError) as e:
        load_mission(str(p))
    msg = str(e.value)
    assert "\n" not in msg
    assert msg.startswith(str(p)) and key in msg and words in msg, msg


def test_bad_header_values(tmp_path):
    seg = [{"type": "hold", "duration": 1}]
    for data, key in (({"controller": "lqr", "segments": seg}, "controller"),
                      ({"limits": {"thrust": [0.5, 0.2]}, "segments": seg}, "limits.thrust"),
                      ({"limits": {"tilt_max": 2.0}, "segments": seg}, "limits.tilt_max"),
                      ({"control": {"attitude": {"gpc": {"lamda": 1.0}}}, "segments": seg},
                       "control.attitude.gpc.lamda")):
        p = write(tmp_path, data)
        with pytest.raises(ConfigError) as e:
            load_mission(str(p))
        assert key in str(e.value) and str(p) in str(e.value), str(e.value)
    # The experiment a mission names is looked up when the flight is planned, and named in the error.
    p = write(tmp_path, {"experiment": "no-such-experiment", "segments": seg})
    with pytest.raises(ConfigError) as e:
        load_flight_plan(str(p))
    assert str(e.value).startswith(str(p)) and "experiment" in str(e.value) and "no-such-experiment" in str(e.value)
    p = write(tmp_path, "segments: [ {type: hold, duration: 1 ", name="broken.yaml")
    with pytest.raises(ConfigError) as e:
        load_mission(str(p))
    assert "invalid YAML" in str(e.value)
    with pytest.raises(ConfigError):
        load_mission("no-such-mission")


def test_square_timeline_and_speeds():
    m = load_mission("square")
    assert isinstance(m.segments[0], Takeoff) and isinstance(m.segments[-1], Land)
    tl = Timeline(m, Pose(0.0, 0.0, 0.0, 0.0))
    assert tl.total() is None                     # the land ends on an event
    # Takeoff climbs at its speed, then settles.
    to = m.segments[0]
    assert tl.at(0.5)[1][2] == pytest.approx(0.5 * to.speed)
    assert tl.at(to.altitude / to.speed + 0.1)[1][2] == pytest.approx(to.altitude)
    wp: Waypoints = m.segments[1]
    t1 = tl.t0[1]
    # Along the square at the commanded speed: the reference moves speed * dt per dt.
    a, b = tl.at(t1 + 0.7)[1], tl.at(t1 + 0.9)[1]
    assert math.dist(a[:3], b[:3]) == pytest.approx(0.2 * wp.speed, rel=1e-9)
    assert tl.at(t1 + tl.length[1] - 1e-6)[1][:3] == pytest.approx(wp.points[-1])
    # Yaw segment sets psi, then the land keeps it and descends; finishing it shifts nothing after.
    i_land = len(m.segments) - 1
    tland = tl.t0[i_land]
    assert tl.at(tland - 0.1)[1][3] == pytest.approx(m.segments[2].psi)
    assert tl.at(tland + 1.0)[1][2] == pytest.approx(2.0 - m.segments[-1].speed)
    assert tl.at(tland + 100.0)[1][2] == pytest.approx(-m.segments[-1].below)
    assert tl.index_at(tland + 100.0) == i_land
    tl.finish_segment(i_land, tland + 5.0)
    assert tl.total() == pytest.approx(tland + 5.0)
    assert tl.index_at(tland + 5.0) == len(m.segments)


def test_segment_references(tmp_path):
    p = write(tmp_path, {"name": "all", "profile": "realistic", "segments": [
        {"type": "hold", "duration": 1.0, "position": [0, 0, 1]},
        {"type": "circle", "center": [0, 0, 1], "radius": 2.0, "omega": 0.5, "duration": 4.0},
        {"type": "figure8", "center": [1, 1, 1], "radius": 1.0, "omega": 1.0, "duration": 6.0, "psi": 0.3},
        {"type": "step", "position": [3, 3, 3], "duration": 2.0},
        {"type": "yaw", "psi": -1.0, "duration": 1.0},
    ]})
    m = load_mission(str(p))
    tl = Timeline(m, Pose(0.0, 0.0, 1.0, 0.2))
    assert tl.total() == pytest.approx(14.0)
    assert tl.at(0.5)[1] == (0, 0, 1, 0.2)            # psi kept from the start
    c: Circle = m.segments[1]
    for tau in (0.0, 1.3, 3.9):
        x, y, z, _ = tl.at(1.0 + tau)[1]
        assert math.hypot(x, y) == pytest.approx(c.radius)
        assert math.atan2(y, x) == pytest.approx(math.remainder(c.omega * tau, 2 * math.pi), abs=1e-9)
    x, y, z, psi = tl.at(5.0 + math.pi / 2)[1]         # a quarter of the eight: x at +R, y back at 0
    assert (x, y, psi) == pytest.approx((2.0, 1.0, 0.3))
    assert tl.at(11.5)[1] == (3, 3, 3, 0.3)
    assert tl.at(13.5)[1] == (3, 3, 3, -1.0)
    assert tl.index_at(14.0) == len(m.segments)


def test_build_mission_is_pure_and_experiment_segment_duration():
    m = build_mission({"name": "short", "experiment": "setpoint", "profile": "paper", "limits": None,
                       "segments": [{"type": "experiment", "duration": 2.5}]}, "inline")
    assert isinstance(m.segments[0], ExperimentSegment)
    exp = mission_experiment(m)
    assert Timeline(m, Pose(1, 1, 1, 0), exp).total() == 2.5
